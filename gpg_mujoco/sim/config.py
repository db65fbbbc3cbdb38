"""Plain configuration dataclasses for the disk-robot world, loaded from TOML.

Everything that changes the physics, the sensing or the reward of a task lives here, so a
task is fully described by one `WorldConfig` (the `tasks/*.toml` files are just these fields).
Validation happens once, in `__post_init__`, and names the offending parameter.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gpg_mujoco.sim.relay import MAX_ROBOTS as RELAY_MAX_ROBOTS

DYNAMICS = ("point_mass", "single_integrator")
# How a goal claim assigns a neighbourhood (sim/claims.py): closest pair first, or the least
# summed squared distance (CAPT's cost).
CLAIM_COSTS = ("greedy", "squared")
# Whose claims an exchange compares (sim/claims.py): the movers within two hops of the claims'
# neighbourhood graph; every mover, as if the claims were relayed through the swarm within the
# step; or two hops and beyond them the claims relayed hop by hop (sim/relay.py).
CLAIM_REACHES = ("two_hops", "swarm", "relay")
# The WorldConfig fields of goal claims (`claims.py`): off together at their defaults.
CLAIM_FIELDS = ("goal_claims", "claim_cost", "claim_hand_off", "claim_rounds", "claim_seat_speed",
                "claim_reach")
MAX_ACTUATOR_FORCE = 1e9  # N; MuJoCo zeroes a control above mjMAXVAL = 1e10 with a warning


class ConfigError(ValueError):
    """A configuration value is outside its allowed range."""


def _require(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


# A million control steps is over 13 hours of simulated time at the default 50 ms control
# step: longer is a typo (1e9), and would run for hours before anything failed.
MAX_EPISODE_STEPS = 1_000_000


def is_integer(v: Any) -> bool:
    """An int or numpy integer, but not a bool (True is not a robot count)."""
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def is_number(v: Any) -> bool:
    """A real int/float (numpy ones included), but not a bool or a string."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def is_finite_number(v: Any) -> bool:
    return is_number(v) and math.isfinite(v)


@dataclass(frozen=True)
class FormationSpec:
    """Where goals (or starts) are placed: a named formation and its parameters.

    `scale` is the formation's characteristic size in metres (box side, line length, circle
    radius, text height ...); `None` lets the world choose it from the robot density.
    """

    name: str = "random"
    scale: float | None = None
    center: tuple[float, ...] = (0.0, 0.0)
    params: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict[str, Any] | str | FormationSpec) -> FormationSpec:
        if isinstance(d, FormationSpec):
            return d
        if isinstance(d, str):
            return cls(name=d)
        _require(isinstance(d, Mapping), f"a formation must be a name or a table (name, scale, "
                                         f"center, ...), got {d!r}")
        d = dict(d)
        known = {"name", "scale", "center"}
        params = {k: v for k, v in d.items() if k not in known}
        extra = d.get("params", {})
        _require(isinstance(extra, Mapping),
                 f"formation params must be a table, got {extra!r}")
        params.update(extra)
        params.pop("params", None)
        raw = d.get("center", (0.0, 0.0))
        _require(isinstance(raw, list | tuple) and len(raw) in (2, 3)
                 and all(is_finite_number(c) for c in raw),
                 f"formation center must be a list of 2 (x, y) or 3 (x, y, z) finite numbers, "
                 f"got {raw!r}")
        center = tuple(float(c) for c in raw)
        return cls(name=d.get("name", "random"), scale=d.get("scale"), center=center,
                   params=params)


@dataclass(frozen=True)
class WorldConfig:
    """One task's physical world, sensing and reward.

    Units are SI. Actions are normalised: an action of norm 1 means `max_speed` (single
    integrator) or `max_accel` (point mass); longer action vectors saturate at norm 1, as a
    real actuator would.
    """

    n_robots: int = 5
    dim: int = 2                       # 2: disks on the floor; 3: point masses in a volume
    dynamics: str = "single_integrator"
    robot_radius: float = 0.1
    goal_radius: float = 0.15          # R of the paper's eq. (2): a goal is covered within R
    max_speed: float = 1.0             # m/s; the speed limit of both dynamics
    max_accel: float = 2.0             # m/s^2; point-mass actuator limit
    damping: float | None = None       # N s/m point-mass drag; None: top speed = max_speed
    robot_mass: float = 1.0
    velocity_gain: float = 50.0        # kv of the single-integrator velocity servo
    physics_timestep: float = 0.01
    control_substeps: int = 5          # control timestep = control_substeps * physics_timestep
    episode_steps: int = 200
    density: float = 0.5               # robots per m^dim: sets default formation scales
    n_obstacles: int = 0
    obstacle_radius: float = 0.25
    walls: bool = False
    arena_size: float | None = None    # side of the square arena (walls, obstacle area)
    sense_robots: int = 2              # M nearest other robots observed
    sense_goals: int = 2               # M nearest goals observed
    sense_obstacles: int = 0           # M nearest obstacles observed
    sense_range: float | None = None   # entities farther than this are masked out (zeroed)
    sense_clip: float | None = None    # relative vectors longer than this are shortened to it
    # Sensed goals skip markers taken by another robot (one within goal_radius): a robot sees
    # which goals are occupied, as a camera would. Lets dense swarms stop chasing taken goals.
    sense_free_goals: bool = False
    # Each sensed robot also shows its velocity relative to the observer: what a velocity
    # obstacle needs (who is closing in, how fast), which positions alone give only by
    # differencing over time. Appended after the other blocks, so older layouts are unchanged.
    sense_robot_velocities: bool = False
    # With sense_free_goals: k > 0 puts in the first goal slot the goal the robot claims in an
    # assignment of its k nearest free goals and k nearest robots not on a goal
    # (`claims.py`), the others by distance. A crowd then spreads over the goals it sees
    # instead of rushing the nearest few. 0: every slot by distance.
    goal_claims: int = 0
    claim_cost: str = "greedy"         # the assignment: "greedy" or "squared" (CAPT's cost)
    claim_hand_off: float = 0.0        # metres; > 0: a seated robot in a mover's way moves on
    claim_rounds: int = 1              # exchanges of claims between neighbours (1: none)
    claim_seat_speed: float = 0.0      # m/s; > 0: a robot on a goal keeps it only when slower
    claim_reach: str = "two_hops"      # whose claims an exchange compares (CLAIM_REACHES)
    degree: int = 2                    # communication graph: nearest robots besides self
    goals: FormationSpec = field(default_factory=FormationSpec)
    starts: FormationSpec = field(default_factory=FormationSpec)
    min_goal_separation: float | None = None    # default 2 * goal_radius + margin
    min_start_separation: float | None = None   # default 2 * robot_radius + margin
    collision_tolerance: float = 0.0   # in contact when centres are closer than 2r - tol
    reward: str = "coverage"           # "coverage" (eq. 2) or "shaped" (training only)
    collision_penalty: float = 1.0     # shaped reward: per collision onset
    # Shaped reward: per robot-step, times how hard the robot drives into the sensed
    # neighbours within `push_margin` (m) of contact (`reward.push_into_neighbours`). The
    # onset penalty charges a touch once, so a robot pressed into a jammed neighbour pays
    # nothing while the contact lasts; this charges the pressing itself.
    push_penalty: float = 0.0
    push_margin: float = 0.1
    # Seconds: also charge a commanded velocity that would touch a sensed robot within this
    # time (single integrator, whose action is a velocity, and sensed robot velocities, so
    # the charge stays within what the robot sees).
    push_headway: float = 0.0
    push_moving_speed: float = 0.0  # m/s: the headway charges only neighbours this fast
    seed: int = 0

    def __post_init__(self) -> None:
        for which in ("goals", "starts"):
            spec = getattr(self, which)
            if not isinstance(spec, FormationSpec):
                try:
                    spec = FormationSpec.from_dict(spec)
                except ConfigError as e:
                    raise ConfigError(f"{which}: {e}") from None
                object.__setattr__(self, which, spec)
        self._check_kinds()
        n = self.n_robots
        self._check_int("n_robots", 1, None)
        _require(is_integer(self.dim) and self.dim in (2, 3),
                 f"dim must be 2 or 3, got {self.dim!r}")
        self._check_int("control_substeps", 1, None)
        self._check_int("episode_steps", 1, MAX_EPISODE_STEPS,
                        why=" (a million control steps is already hours of simulated time)")
        self._check_int("n_obstacles", 0, None)
        self._check_int("seed", 0, None)
        self._check_int("sense_robots", 0, n - 1, symbolic="[0, n_robots - 1]")
        self._check_int("sense_goals", 1, n, symbolic="[1, n_robots]")
        self._check_int("sense_obstacles", 0, self.n_obstacles, symbolic="[0, n_obstacles]")
        self._check_int("degree", 0, n - 1, symbolic="[0, n_robots - 1]")
        _require(self.dim == 2 or (self.n_obstacles == 0 and not self.walls),
                 "obstacles and walls are 2-D only: set n_obstacles = 0 and walls = false "
                 "when dim = 3")
        for which in ("goals", "starts"):
            center = getattr(self, which).center
            _require(self.dim == 3 or len(center) == 2,
                     f"{which}.center must have 2 values (x, y) when dim = 2, got "
                     f"{list(center)}")
        _require(self.dynamics in DYNAMICS,
                 f"dynamics must be one of {DYNAMICS}, got {self.dynamics!r}")
        for name in ("robot_radius", "goal_radius", "max_speed", "max_accel", "robot_mass",
                     "velocity_gain", "physics_timestep", "density", "obstacle_radius"):
            v = getattr(self, name)
            _require(is_finite_number(v) and v > 0,
                     f"{name} must be a finite number > 0, got {v!r}")
        # MuJoCo treats a control above 1e10 as bad and silently zeroes it (robots would
        # freeze with no flag); a velocity servo's force is velocity_gain * mass * max_speed.
        force = self.robot_mass * (self.max_accel if self.dynamics == "point_mass" else
                                   self.velocity_gain * self.max_speed)
        _require(force < MAX_ACTUATOR_FORCE,
                 f"max_speed * velocity_gain * robot_mass (single integrator) or max_accel * "
                 f"robot_mass (point mass) must be below {MAX_ACTUATOR_FORCE:.0e} N, MuJoCo's "
                 f"bound on a control, got {force:.3g} (max_speed={self.max_speed!r}, "
                 f"max_accel={self.max_accel!r})")
        _require(self.damping is None or (is_finite_number(self.damping) and self.damping >= 0),
                 f"damping must be None or a finite number >= 0, got {self.damping!r}")
        for name in ("sense_range", "sense_clip"):
            v = getattr(self, name)
            _require(v is None or (is_finite_number(v) and v > 0),
                     f"{name} must be None or a finite number > 0, got {v!r}")
        for name in ("min_goal_separation", "min_start_separation"):
            v = getattr(self, name)
            _require(v is None or (is_finite_number(v) and v >= 0),
                     f"{name} must be None or a finite number >= 0 (metres), got {v!r}")
        _require(self.reward in ("coverage", "shaped"),
                 f"reward must be 'coverage' or 'shaped', got {self.reward!r}")
        _require(is_finite_number(self.collision_penalty) and self.collision_penalty >= 0,
                 f"collision_penalty must be a finite number >= 0 (charged per collision "
                 f"onset), got {self.collision_penalty!r}")
        _require(is_finite_number(self.push_penalty) and self.push_penalty >= 0,
                 f"push_penalty must be a finite number >= 0, got {self.push_penalty!r}")
        _require(is_finite_number(self.push_margin) and self.push_margin > 0,
                 f"push_margin must be a finite number > 0 (metres), got {self.push_margin!r}")
        _require(is_finite_number(self.push_headway) and self.push_headway >= 0,
                 f"push_headway must be a finite number >= 0 (seconds), "
                 f"got {self.push_headway!r}")
        _require(is_finite_number(self.push_moving_speed) and self.push_moving_speed >= 0,
                 f"push_moving_speed must be a finite number >= 0 (m/s), "
                 f"got {self.push_moving_speed!r}")
        _require(self.push_headway == 0 or self.dynamics == "single_integrator",
                 f"push_headway reads the action as a velocity: it needs dynamics "
                 f"'single_integrator', got {self.dynamics!r}")
        _require(is_integer(self.goal_claims) and 0 <= self.goal_claims <= 256,
                 f"goal_claims must be an integer in [0, 256] (0: off), got "
                 f"{self.goal_claims!r}")
        _require(self.goal_claims == 0 or self.sense_free_goals,
                 "goal_claims ranks the free goals: set sense_free_goals = true")
        _require(self.claim_cost in CLAIM_COSTS,
                 f"claim_cost must be one of {CLAIM_COSTS}, got {self.claim_cost!r}")
        _require(is_finite_number(self.claim_hand_off) and 0 <= self.claim_hand_off <= 5,
                 f"claim_hand_off must be a distance in [0, 5] m (0: off), got "
                 f"{self.claim_hand_off!r}")
        _require(is_integer(self.claim_rounds) and 1 <= self.claim_rounds <= 8,
                 f"claim_rounds must be an integer in [1, 8] (1: no exchange), got "
                 f"{self.claim_rounds!r}")
        _require(is_finite_number(self.claim_seat_speed) and 0 <= self.claim_seat_speed <= 100,
                 f"claim_seat_speed must be a speed in [0, 100] m/s (0: off), got "
                 f"{self.claim_seat_speed!r}")
        _require(self.claim_reach in CLAIM_REACHES,
                 f"claim_reach must be one of {CLAIM_REACHES}, got {self.claim_reach!r}")
        _require(self.claim_reach != "relay" or self.n_robots <= RELAY_MAX_ROBOTS,
                 f"claim_reach='relay' keeps an (N, N) table of heard claims: n_robots must be "
                 f"in [1, {RELAY_MAX_ROBOTS}] with it, got {self.n_robots}")
        _require(self.goal_claims > 0 or (self.claim_cost == "greedy"
                                          and self.claim_hand_off == 0
                                          and self.claim_rounds == 1
                                          and self.claim_seat_speed == 0
                                          and self.claim_reach == "two_hops"),
                 f"claim_cost={self.claim_cost!r}, claim_hand_off={self.claim_hand_off!r}, "
                 f"claim_rounds={self.claim_rounds!r}, claim_seat_speed="
                 f"{self.claim_seat_speed!r} and claim_reach={self.claim_reach!r} shape goal "
                 f"claims, which are off: set goal_claims > 0, or leave them at 'greedy', 0, "
                 f"1, 0 and 'two_hops'")
        _require(self.push_headway == 0 or self.sense_robot_velocities,
                 "push_headway needs the neighbours' velocities: set "
                 "sense_robot_velocities = true")
        if self.arena_size is not None:
            _require(is_finite_number(self.arena_size)
                     and self.arena_size > 4 * self.robot_radius,
                     f"arena_size must be None or a finite number > 4 * robot_radius = "
                     f"{4 * self.robot_radius:g}, got {self.arena_size!r}")
        _require(is_finite_number(self.collision_tolerance)
                 and 0 <= self.collision_tolerance < self.robot_radius,
                 f"collision_tolerance must be in [0, robot_radius) = [0, "
                 f"{self.robot_radius:g}), got {self.collision_tolerance!r}")

    def _check_kinds(self) -> None:
        """Integer, bool and string fields have their kind before any range is compared, so
        1.5 robots or a bool count is named here; numpy integers count and are stored as int.
        (Number fields are checked with their ranges.)"""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type == "int":
                if is_integer(v):
                    object.__setattr__(self, f.name, int(v))
            elif f.type == "bool":
                _require(isinstance(v, bool), f"{f.name} must be true or false, got {v!r}")
            elif f.type == "str":
                _require(isinstance(v, str), f"{f.name} must be a string, got {v!r}")

    def _check_int(self, name: str, lo: int, hi: int | None, *, symbolic: str = "",
                   why: str = "") -> None:
        v = getattr(self, name)
        allowed = f">= {lo}" if hi is None else f"in [{lo}, {hi:_}]"
        message = f"{name} must be an integer {allowed}{why}, got {v!r}"
        if symbolic:
            message = f"{name} must be in {symbolic} = [{lo}, {hi}] (an integer), got {v!r}"
        _require(is_integer(v) and v >= lo and (hi is None or v <= hi), message)

    # Derived quantities ---------------------------------------------------------------
    @property
    def control_timestep(self) -> float:
        return self.physics_timestep * self.control_substeps

    @property
    def drag(self) -> float:
        """Point-mass joint damping; by default it makes max_speed the terminal velocity."""
        if self.damping is not None:
            return float(self.damping)
        return self.robot_mass * self.max_accel / self.max_speed

    @property
    def action_limit(self) -> float:
        """Physical magnitude of a unit action (m/s or m/s^2)."""
        return self.max_speed if self.dynamics == "single_integrator" else self.max_accel

    @property
    def default_scale(self) -> float:
        """Side of a square (cube when dim = 3) holding n_robots at the configured density."""
        return (self.n_robots / self.density) ** (1.0 / self.dim)

    @property
    def arena(self) -> float:
        """Side of the square arena: explicit, or large enough for the default layouts."""
        if self.arena_size is not None:
            return float(self.arena_size)
        return 2.0 * self.default_scale + 4.0 * self.robot_radius

    @property
    def goal_separation(self) -> float:
        if self.min_goal_separation is not None:
            return float(self.min_goal_separation)
        return 2.0 * self.robot_radius + 0.05

    @property
    def start_separation(self) -> float:
        if self.min_start_separation is not None:
            return float(self.min_start_separation)
        return 2.0 * self.robot_radius + 0.05

    def replace(self, **changes: Any) -> WorldConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> WorldConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        _require(not unknown, f"unknown world parameter(s) {unknown}; allowed: {sorted(names)}")
        return cls(**d)


def load_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file as a dict; a missing, unreadable or malformed file is a ConfigError naming
    the file (and, for a syntax error, the line), not tomllib's bare message."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read it ({e.strerror or e})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise ConfigError(f"{path}: not a TOML text file (byte {e.start}, line {line}, is "
                          f"not UTF-8)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        message = str(e)  # "... (at line L, column C)", or "(at end of document)"
        if "line" not in message:
            message += f" (line {len(text.splitlines()) or 1}, the last)"
        raise ConfigError(f"{path}: invalid TOML: {message}") from None
