"""Quadrotor task configuration: a 3-D `WorldConfig` (sensing, reward, formations, action scale)
plus the airframe, inner loop, take-off and disturbance parameters.

Defaults that belong to the airframe (tilt limit, rotor lag) come from the preset unless a
task sets them. A task table in `tasks/quadrotors.toml` mixes both kinds of keys;
`QuadrotorConfig.from_dict` sends each key to its owner and rejects unknown ones. The embedded
WorldConfig always has dim = 3 and dynamics = "point_mass", so the observation layout and the
meaning of an action (`action * max_accel`, m/s^2) are exactly those of the 3-D point-mass world.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from gpg_mujoco.quadrotor.model import ACTUATIONS, PRESETS
from gpg_mujoco.sim.config import ConfigError, WorldConfig

GOAL_PLANES = ("horizontal", "vertical")


def _require(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def _default_world() -> WorldConfig:
    return WorldConfig(dim=3, dynamics="point_mass", physics_timestep=0.002,
                       control_substeps=50)


@dataclass(frozen=True)
class QuadrotorConfig:
    """Everything a quadrotor task needs. `world.physics_timestep` is the physics (inner-loop)
    period and `world.control_timestep` the policy period (default 500 Hz / 10 Hz)."""

    world: WorldConfig = field(default_factory=_default_world)
    preset: str = "crazyflie"          # model.PRESETS
    actuation: str = "wrench"          # model.ACTUATIONS: "wrench" (numpy rotors -> xfrc),
    #                                    "rotors" (MuJoCo rotor actuators), "orientation" (lumped)
    max_tilt_deg: float | None = None  # converter tilt limit; None: the preset's
    rotor_tau: float | None = None     # s, rotor lag; None: the preset's
    acceleration_lead: float = 0.0     # s: lead a command change by this response delay (off)
    velocity_feedback: bool = True     # inner loop closes on velocity along the command's ramp
    terminal_velocity: bool = False    # plan each period for its end velocity v_0 + a T
    #                                    (replaces velocity_feedback; see world._terminal_accel)
    terminal_return: float | None = None  # s: the plan returns to the command this long before
    #                                    the period's end; None: the preset's
    rotor_lag_compensation: bool = True  # rotors commanded through their lag (slew-limited)
    aero_drag: bool = True             # the preset's published drag model
    ground_effect: bool = False        # gym-pybullet-drones' ground effect, per rotor
    downwash: bool = False             # gym-pybullet-drones' downwash from vehicles above
    air_density: float = 1.225         # kg/m^3: scales rotor thrust and torque and drag
    crash_tilt_deg: float = 80.0       # tilt beyond this after take-off is a crash
    point_mass_drag: bool = True       # command a = u a_max - (a_max / v_max) v, as the
    #                                    point-mass world's drag does (policy transfer)
    latency: int = 0                   # observation delay, in control steps
    air_drag: float = 0.0              # extra linear drag, N s/m per robot
    gust_std: float = 0.0              # wind gusts: stationary std of the force / weight ratio
    gust_tau: float = 1.0              # s, correlation time of the gusts (Ornstein-Uhlenbeck)
    takeoff_altitude: float = 1.0      # m, hover height at hand-over
    takeoff_tolerance: float = 0.05    # m and m/s: hand-over when all robots are this close
    takeoff_timeout: float = 15.0      # s; hand-over happens anyway (reported) after this
    takeoff_speed: float = 1.0         # m/s climb speed limit of the scripted take-off
    pad_jitter: float = 0.0            # m, uniform random x-y offset of each ground pad
    goal_plane: str = "horizontal"     # where 2-D goal formations go: horizontal at center z,
    #                                    or the vertical x-z plane (the "W")
    min_goal_altitude: float = 0.5     # goals are lifted so none is lower than this
    n_columns: int = 0                 # vertical column obstacles (not sensed: a hit is a crash)
    column_radius: float = 0.2
    column_height: float = 8.0
    arena_spacing: float = 60.0        # distance between the B arenas of one model

    def __post_init__(self) -> None:
        if not isinstance(self.world, WorldConfig):
            object.__setattr__(self, "world", WorldConfig.from_dict(dict(self.world)))
        w = self.world
        _require(w.dim == 3, f"quadrotor worlds are 3-D: world.dim must be 3, got {w.dim}")
        _require(w.dynamics == "point_mass",
                 f"quadrotor actions are accelerations: dynamics must be 'point_mass', got "
                 f"{w.dynamics!r}")
        _require(self.preset in PRESETS,
                 f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        _require(self.actuation in ACTUATIONS,
                 f"actuation must be one of {ACTUATIONS}, got {self.actuation!r}")
        if self.max_tilt_deg is None:
            object.__setattr__(self, "max_tilt_deg", PRESETS[self.preset].max_tilt_deg)
        if self.rotor_tau is None:
            object.__setattr__(self, "rotor_tau", PRESETS[self.preset].rotor_tau)
        _require(isinstance(self.rotor_tau, int | float) and 0 <= self.rotor_tau <= 1,
                 f"rotor_tau must be in [0, 1] s, got {self.rotor_tau!r}")
        _require(isinstance(self.air_density, int | float) and 0.1 <= self.air_density <= 2,
                 f"air_density must be in [0.1, 2] kg/m^3, got {self.air_density!r}")
        _require(isinstance(self.acceleration_lead, int | float)
                 and 0 <= self.acceleration_lead < w.control_timestep / 2,
                 f"acceleration_lead must be in [0, control_timestep / 2 = "
                 f"{w.control_timestep / 2}) s, got {self.acceleration_lead!r}")
        if self.terminal_return is None:
            object.__setattr__(self, "terminal_return", PRESETS[self.preset].terminal_return)
        _require(isinstance(self.terminal_return, int | float)
                 and not isinstance(self.terminal_return, bool)
                 and 0 <= self.terminal_return < w.control_timestep,
                 f"terminal_return must be in [0, control_timestep = {w.control_timestep}) s, "
                 f"got {self.terminal_return!r}")
        for name in ("velocity_feedback", "terminal_velocity", "rotor_lag_compensation",
                     "aero_drag", "ground_effect", "downwash"):
            _require(isinstance(getattr(self, name), bool),
                     f"{name} must be true or false, got {getattr(self, name)!r}")
        _require(isinstance(self.max_tilt_deg, int | float) and 0 < self.max_tilt_deg < 90,
                 f"max_tilt_deg must be in (0, 90), got {self.max_tilt_deg}")
        _require(self.max_tilt_deg < self.crash_tilt_deg <= 180,
                 f"crash_tilt_deg must be in (max_tilt_deg, 180], got {self.crash_tilt_deg}")
        _require(isinstance(self.latency, int) and self.latency >= 0,
                 f"latency must be an integer >= 0 (control steps), got {self.latency!r}")
        for name in ("air_drag", "gust_std", "pad_jitter"):
            _require(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("gust_tau", "takeoff_tolerance", "takeoff_timeout", "takeoff_speed",
                     "column_radius", "column_height", "arena_spacing"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v > 0, f"{name} must be a finite number > 0, got {v}")
        _require(self.takeoff_altitude > 2 * w.robot_radius,
                 f"takeoff_altitude must be > 2 * robot_radius = {2 * w.robot_radius}, got "
                 f"{self.takeoff_altitude}")
        _require(self.goal_plane in GOAL_PLANES,
                 f"goal_plane must be one of {GOAL_PLANES}, got {self.goal_plane!r}")
        _require(self.min_goal_altitude > w.robot_radius,
                 f"min_goal_altitude must be > robot_radius, got {self.min_goal_altitude}")
        _require(isinstance(self.n_columns, int) and self.n_columns >= 0,
                 f"n_columns must be an integer >= 0, got {self.n_columns!r}")

    @property
    def max_tilt(self) -> float:
        return math.radians(self.max_tilt_deg)

    @property
    def crash_tilt(self) -> float:
        return math.radians(self.crash_tilt_deg)

    # The fields a training loop reads off any task config (a WorldConfig has them too).
    @property
    def n_robots(self) -> int:
        return self.world.n_robots

    @property
    def episode_steps(self) -> int:
        return self.world.episode_steps

    @property
    def dim(self) -> int:
        return 3

    def replace(self, **changes: Any) -> QuadrotorConfig:
        """Copy with changes; WorldConfig fields may be given directly too."""
        own = {f.name for f in dataclasses.fields(self)}
        world = {k: v for k, v in changes.items() if k not in own}
        mine = {k: v for k, v in changes.items() if k in own}
        if world:
            mine["world"] = dataclasses.replace(mine.get("world", self.world), **world)
        return dataclasses.replace(self, **mine)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> QuadrotorConfig:
        """Split a flat table into quadrotor fields and WorldConfig fields."""
        own = {f.name for f in dataclasses.fields(cls)} - {"world"}
        world_names = {f.name for f in dataclasses.fields(WorldConfig)}
        unknown = sorted(set(d) - own - world_names)
        _require(not unknown, f"unknown quadrotor task parameter(s) {unknown}; allowed: "
                              f"{sorted(own | world_names)}")
        world = {"dim": 3, "dynamics": "point_mass", "physics_timestep": 0.002,
                 "control_substeps": 50}
        world.update({k: v for k, v in d.items() if k in world_names})
        return cls(world=WorldConfig.from_dict(world), **{k: v for k, v in d.items()
                                                          if k in own})

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out.update(out.pop("world"))
        return out
