"""Goal and start layouts ("formations") for N robots.

A formation turns a `FormationSpec` into an (N, dim) array of positions that keeps every
pair at least `min_separation` apart (so goals can all be covered at once and starts are
collision-free), deterministically for a given `numpy.random.Generator`. Bad requests fail
fast with a `ConfigError` that names the parameter to change and the value that would work;
nothing loops unboundedly.

What `scale` (metres; `spec.scale`, else the caller's `default_scale`) means per formation,
and the optional `spec.params`:

- random:   side of the square the points are uniform in. The packing fraction
            n * (pi/4) * min_separation^2 / scale^2 must be <= MAX_RANDOM_PACKING.
- line:     length of the segment. params: angle (radians, 0 = along x), spacing
            (distance between neighbours; overrides scale).
- circle:   radius of the ring. params: radius (overrides scale), spacing (chord between
            neighbours; sets the radius), phase (radians of the first point, 0 = +x).
- grid:     near-square block, row-major from the top-left. params: spacing (default
            max(min_separation, scale / sqrt(n)), i.e. about a scale x scale block), cols.
- clusters: cluster centres are uniform in a square of side scale; each cluster is a
            sunflower (phyllotaxis) disk. params: n_clusters (default max(1, n // 10)),
            spacing (closest pair inside a cluster, default min_separation), max_spacing
            (mixed density: each cluster's spacing uniform in [spacing, max_spacing], drawn
            per layout). Clusters are kept 2 * spacing apart (edge to edge).
- text:     the word drawn with `gpg_mujoco.sim.font`, fitted into a square of side scale (its
            width is scale, or its cap height if it is taller than wide). params: text
            (default "GPG"; A-Z, 0-9, space, '-', '.', '!'; lower case is drawn as capitals),
            height (cap height; overrides scale), spacing (closest pair of points; sets the
            size), letter_spacing (gap between glyphs in em, default 0.25), letters (instead
            of text: a random word of that many letters A-Z, 1-12, a new one per draw).
- curve:    width of a random smooth curve drawn from the generator, a new one per draw: a
            closed star-shaped loop r(t) = 1 + sum_k a_k cos(k t + phi_k), or with
            closed = false an open arc of it (three quarters of the loop). params: closed
            (default true), modes (harmonics, 1-8, default 3), roughness (total relative
            amplitude in [0, 0.6], default 0.35), spacing (closest pair; sets the size).
- polygon:  width of a random star-shaped polygon, a new one per draw, points along its edges
            and one on every corner. params: sides (3-12, default 5), irregularity (relative
            jitter of the corner radii and angles in [0, 0.6], default 0.3), spacing.
- cube:     side of a cube whose 12 edges carry the points; always (n, 3). A 2-D centre is
            lifted to z = scale / 2 + 1.0 so the cube floats 1 m above the ground. params:
            spacing (closest pair of points; sets the side).

`spacing`, where accepted, is the distance between nearest points and overrides `scale`, so
a task can ask for "robots 0.5 m apart in a line" for any N. Points are centred on
`spec.center`; 2-D formations asked for dim=3 get z = center[2] (or 0 for a 2-D centre).
"""

from __future__ import annotations

import math
import string
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from gpg_mujoco.sim.config import ConfigError, FormationSpec
from gpg_mujoco.sim.font import LETTER_SPACING, sample_along_strokes, text_strokes

FORMATIONS: tuple[str, ...] = ("random", "line", "circle", "grid", "clusters", "text", "cube",
                                "curve", "polygon")

# Random sequential adsorption of disks jams near a covered fraction of 0.547; below 0.45 dart
# throwing still finishes in a few batches, so denser random layouts are refused up front.
MAX_RANDOM_PACKING = 0.45
CUBE_LIFT = 1.0          # metres between the ground and a cube with a 2-D centre
_TOL = 1e-9              # relative slack on min_separation for round-off (e.g. exact spacings)
_MAX_DRAWS_PER_POINT = 200  # dart-throwing budget: candidates drawn per requested point

# Every 2-D formation also takes `jitter` (metres: the whole formation is shifted by a uniform
# offset in [-jitter, jitter]^2) and `rotate` (true: turned by a uniform random angle about
# its centre): rigid motions, so a fixed layout becomes a distribution to train on.
# With dim = 3, `vertical = true` stands a 2-D formation up in the x-z plane (at y = centre
# y, its own y becoming height above centre z): letters on a wall, as the quadrotors draw.
_RIGID = frozenset({"jitter", "rotate", "vertical"})
_PARAMS: dict[str, frozenset[str]] = {
    "random": frozenset(),
    "line": frozenset({"angle", "spacing"}),
    "circle": frozenset({"radius", "spacing", "phase"}),
    "grid": frozenset({"spacing", "cols"}),
    "clusters": frozenset({"n_clusters", "spacing", "max_spacing"}),
    "text": frozenset({"text", "letters", "height", "spacing", "letter_spacing"}),
    "cube": frozenset({"spacing"}),
    "curve": frozenset({"closed", "modes", "roughness", "spacing"}),
    "polygon": frozenset({"sides", "irregularity", "spacing"}),
}


# Helpers -----------------------------------------------------------------------------------
def _ceil(x: float, digits: int = 4) -> float:
    """x rounded up to `digits` significant digits: a printed bound that really suffices."""
    if not math.isfinite(x) or x <= 0:
        return x
    q = 10.0 ** (math.floor(math.log10(x)) - digits + 1)
    return math.ceil(x / q * (1 - 1e-12)) * q


def _fmt(x: float) -> str:
    return f"{_ceil(x):.6g}"


def _number(params: dict[str, Any], key: str, default: float | None = None, *,
            positive: bool = True) -> float | None:
    """A finite float parameter (> 0 if `positive`), or `default` when absent."""
    v = params.get(key, default)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        raise ConfigError(f"formation parameter {key} must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v) or (positive and v <= 0):
        raise ConfigError(f"formation parameter {key} must be a finite number"
                          f"{' > 0' if positive else ''}, got {v!r}")
    return v


def _integer(params: dict[str, Any], key: str, default: int, lo: int, hi: int) -> int:
    v = params.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or not lo <= v <= hi:
        raise ConfigError(f"formation parameter {key} must be an integer in [{lo}, {hi}], "
                          f"got {v!r}")
    return int(v)


def _spacing(params: dict[str, Any], sep: float) -> float | None:
    """The `spacing` parameter, refused when it is below the required separation."""
    s = _number(params, "spacing")
    if s is not None and s < sep * (1 - _TOL):
        raise ConfigError(f"spacing={s:g} is below min_separation={sep:g}; "
                          f"set spacing >= {sep:g}")
    return s


def _closest_pair(points: np.ndarray) -> tuple[float, int, int]:
    """Smallest pairwise distance and its indices (inf, -1, -1 for fewer than 2 points)."""
    if len(points) < 2:
        return math.inf, -1, -1
    d, idx = cKDTree(points).query(points, k=2)
    i = int(np.argmin(d[:, 1]))
    j = int(idx[i, 1])
    return float(d[i, 1]), min(i, j), max(i, j)


def _rotation(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _dart_throw(n: int, side: float, sep: float,
                rng: np.random.Generator, dim: int = 2) -> np.ndarray | None:
    """n points uniform in a centred square, pairwise >= sep apart; None if out of budget.

    Vectorised random sequential adsorption: each batch of candidates is checked against
    the accepted points with a k-d tree, and of two clashing candidates the later one is
    dropped. At most `_MAX_DRAWS_PER_POINT * n` candidates are drawn.
    """
    half = side / 2
    if sep <= 0 or n == 1:
        return rng.uniform(-half, half, size=(n, dim))
    pts = np.zeros((0, dim))
    budget = _MAX_DRAWS_PER_POINT * n + 1000
    while len(pts) < n and budget > 0:
        need = n - len(pts)
        m = min(max(4 * need, 32), budget)  # small batches: small episodes reset often
        budget -= m
        cand = rng.uniform(-half, half, size=(m, dim))
        if len(pts):
            d, _ = cKDTree(pts).query(cand, distance_upper_bound=sep)
            cand = cand[d >= sep]
        if len(cand) > 1:
            pairs = cKDTree(cand).query_pairs(sep, output_type="ndarray")
            if len(pairs):
                keep = np.ones(len(cand), dtype=bool)
                keep[pairs.max(axis=1)] = False
                cand = cand[keep]
        pts = np.concatenate([pts, cand[:need]])
    return pts if len(pts) == n else None


# Formations (2-D ones return (n, 2) centred at the origin; cube returns (n, 3)) ------------
def _random(n: int, scale: float, params: dict[str, Any], rng: np.random.Generator,
            sep: float) -> np.ndarray:
    area = math.pi / 4 * sep**2
    fraction = n * area / scale**2
    if fraction > MAX_RANDOM_PACKING:
        n_max = int(MAX_RANDOM_PACKING * scale**2 / area)
        scale_min = math.sqrt(n * area / MAX_RANDOM_PACKING)
        raise ConfigError(
            f"random formation: {n} points min_separation={sep:g} apart in a square of side "
            f"scale={scale:g} fill {fraction:.3f} of it (max {MAX_RANDOM_PACKING}); need "
            f"scale >= {_fmt(scale_min)}, n <= {n_max}, or a smaller min_separation")
    pts = _dart_throw(n, scale, sep, rng)
    if pts is None:  # pragma: no cover - the packing bound makes this practically unreachable
        raise ConfigError(f"random formation: could not place {n} points min_separation="
                          f"{sep:g} apart in a square of side scale={scale:g}; raise scale")
    return pts


def _random_volume(n: int, scale: float, rng: np.random.Generator, sep: float) -> np.ndarray:
    """3-D random: uniform in a cube of side `scale`, same fail-fast packing rule as 2-D."""
    volume = math.pi / 6 * sep**3
    fraction = n * volume / scale**3
    limit = 0.3  # random sequential packing of spheres jams near 0.38
    if fraction > limit:
        scale_min = (n * volume / limit) ** (1 / 3)
        raise ConfigError(
            f"random formation (3-D): {n} points min_separation={sep:g} apart in a cube of side "
            f"scale={scale:g} fill {fraction:.3f} of it (max {limit}); need scale >= "
            f"{_fmt(scale_min)} or a smaller min_separation")
    pts = _dart_throw(n, scale, sep, rng, dim=3)
    if pts is None:  # pragma: no cover - the packing bound makes this practically unreachable
        raise ConfigError(f"random formation (3-D): could not place {n} points; raise scale")
    return pts


def _line(n: int, scale: float, params: dict[str, Any], rng: np.random.Generator,
          sep: float) -> np.ndarray:
    angle = _number(params, "angle", 0.0, positive=False)
    spacing = _spacing(params, sep)
    length = (n - 1) * spacing if spacing is not None else scale
    if n > 1 and length / (n - 1) < sep * (1 - _TOL):
        raise ConfigError(f"line of length {length:g} cannot hold {n} points {sep:g} apart; "
                          f"need scale >= {_fmt((n - 1) * sep)}")
    t = np.linspace(-length / 2, length / 2, n) if n > 1 else np.zeros(1)
    return np.stack([t, np.zeros(n)], axis=1) @ _rotation(angle).T


def _circle(n: int, scale: float, params: dict[str, Any], rng: np.random.Generator,
            sep: float) -> np.ndarray:
    phase = _number(params, "phase", 0.0, positive=False)
    radius = _number(params, "radius")
    spacing = _spacing(params, sep)
    which = "radius" if radius is not None else "scale"
    if radius is None:
        radius = spacing / (2 * math.sin(math.pi / n)) if spacing and n > 1 else scale
    if n > 1:
        chord = 2 * radius * math.sin(math.pi / n)
        if chord < sep * (1 - _TOL):
            need = sep / (2 * math.sin(math.pi / n))
            raise ConfigError(f"circle of radius {radius:g} cannot hold {n} points {sep:g} "
                              f"apart; need {which} >= {_fmt(need)}")
    a = phase + 2 * math.pi * np.arange(n) / n
    return radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def _grid(n: int, scale: float, params: dict[str, Any], rng: np.random.Generator,
          sep: float) -> np.ndarray:
    spacing = _spacing(params, sep)
    if spacing is None:
        spacing = max(sep, scale / math.sqrt(n))
    cols = min(_integer(params, "cols", math.ceil(math.sqrt(n)), 1, 10**9), n)
    rows = math.ceil(n / cols)
    idx = np.arange(n)
    x = (idx % cols - (cols - 1) / 2) * spacing
    y = ((rows - 1) / 2 - idx // cols) * spacing
    return np.stack([x, y], axis=1)


@lru_cache(maxsize=64)
def _unit_sunflower(m: int) -> tuple[np.ndarray, float]:
    """Vogel's spiral of m points (radius sqrt(k + 1/2)) and its closest-pair distance."""
    k = np.arange(m)
    r = np.sqrt(k + 0.5)
    a = k * math.pi * (3 - math.sqrt(5))  # golden angle
    pts = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    pts.setflags(write=False)
    return pts, _closest_pair(pts)[0]


def _clusters(n: int, scale: float, params: dict[str, Any], rng: np.random.Generator,
              sep: float) -> np.ndarray:
    k = _integer(params, "n_clusters", max(1, n // 10), 1, n)
    spacing = _spacing(params, sep)
    if spacing is None:
        spacing = sep if sep > 0 else 0.25 * scale / math.sqrt(n)
    # Mixed density: each cluster's spacing drawn uniformly in [spacing, max_spacing], so one
    # layout holds tight and loose groups.
    widest = _number(params, "max_spacing", spacing)
    if widest < spacing:
        raise ConfigError(f"formation parameter max_spacing must be >= spacing = {spacing:g}, "
                          f"got {widest:g}")
    sizes = [n // k + (c < n % k) for c in range(k)]
    spacings = rng.uniform(spacing, widest, k) if widest > spacing else np.full(k, spacing)
    disks: list[np.ndarray] = []
    for m, gap_c in zip(sizes, spacings, strict=True):
        unit, d1 = _unit_sunflower(m)
        disks.append(np.zeros((1, 2)) if m == 1 else unit * (gap_c / d1 * (1 + _TOL)))
    radius = max(float(np.linalg.norm(d, axis=1).max()) for d in disks)
    gap = 2 * radius + 2 * spacing  # centre-to-centre distance of two clusters
    fraction = k * math.pi / 4 * gap**2 / scale**2
    centres = None if fraction > MAX_RANDOM_PACKING else _dart_throw(k, scale, gap, rng)
    if centres is None:
        scale_min = math.sqrt(k * math.pi / 4 * gap**2 / MAX_RANDOM_PACKING)
        raise ConfigError(
            f"clusters formation: {k} clusters of radius {radius:.3g} (spacing {spacing:g}) "
            f"do not fit {gap:.3g} apart in a square of side scale={scale:g}; need scale >= "
            f"{_fmt(scale_min)}, or fewer n_clusters, or a smaller spacing")
    return np.concatenate([centres[c] + disk for c, disk in enumerate(disks)])


def _linear_size(kind: str, unit_points: np.ndarray, n: int, sep: float,
                 params: dict[str, Any], fixed: float | None, fixed_name: str,
                 default: float, default_factor: float) -> float:
    """Size factor for layouts linear in their size (text, cube), checked against sep.

    `unit_points` is the layout at size 1, so its closest pair d1 gives every bound in closed
    form: `spacing` sets size = spacing / d1, and size >= sep / d1 is required.
    """
    d1 = _closest_pair(unit_points)[0]
    spacing = _spacing(params, sep)
    if spacing is not None and n > 1:
        return spacing / d1 * (1 + _TOL)
    size, name, factor = (fixed, fixed_name, 1.0) if fixed is not None else (
        default / default_factor, "scale", default_factor)
    if d1 * size < sep * (1 - _TOL):
        if d1 == 0:  # pragma: no cover - would mean coincident strokes in the layout
            raise ConfigError(f"{kind} formation cannot keep {n} points apart")
        raise ConfigError(
            f"{kind} formation of {name} {size * factor:g} cannot hold {n} points {sep:g} "
            f"apart (closest pair {d1 * size:.3g}); need {name} >= "
            f"{_fmt(sep / d1 * factor)} or fewer robots")
    return size


def _text(n: int, scale: float, params: dict[str, Any], rng: np.random.Generator,
          sep: float) -> np.ndarray:
    if "letters" in params:  # a random word per seed: letters drawn uniformly from A-Z
        if "text" in params:
            raise ConfigError("formation parameters text and letters are exclusive: give a "
                              "text, or a number of random letters")
        count = _integer(params, "letters", 4, 1, 12)
        text = "".join(rng.choice(list(string.ascii_uppercase), count))
    else:
        text = params.get("text", "GPG")
    letter_spacing = _number(params, "letter_spacing", LETTER_SPACING, positive=False)
    strokes = text_strokes(text, 1.0, letter_spacing)
    allpts = np.concatenate(strokes)
    width = float(np.ptp(allpts[:, 0]))
    unit = sample_along_strokes(strokes, n)
    height = _linear_size("text", unit, n, sep, params, _number(params, "height"), "height",
                          scale, max(1.0, width))
    return unit * height


def _cube_edges() -> list[np.ndarray]:
    """The 12 edges of the unit cube centred at the origin, as 2-point polylines."""
    v = [np.array([x, y, z]) - 0.5 for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8)
             if np.abs(v[a] - v[b]).sum() == 1]
    return [np.stack([v[a], v[b]]) for a, b in edges]


def _cube(n: int, scale: float, params: dict[str, Any], sep: float) -> tuple[np.ndarray, float]:
    """Points on the edges of a cube centred at the origin, and the cube's side."""
    unit = sample_along_strokes(_cube_edges(), n)
    side = _linear_size("cube", unit, n, sep, params, None, "scale", scale, 1.0)
    return unit * side, side


def _flag(params: dict[str, Any], key: str, default: bool) -> bool:
    v = params.get(key, default)
    if not isinstance(v, bool):
        raise ConfigError(f"formation parameter {key} must be true or false, got {v!r}")
    return v


def _unit_width(points: np.ndarray) -> np.ndarray:
    """A polyline centred on its bounding box and scaled to width (or height) 1."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (points - (lo + hi) / 2) / float((hi - lo).max())


def _curve(n: int, scale: float, params: dict[str, Any], rng: np.random.Generator,
           sep: float) -> np.ndarray:
    closed = _flag(params, "closed", True)
    modes = _integer(params, "modes", 3, 1, 8)
    roughness = _number(params, "roughness", 0.35, positive=False)
    if not 0.0 <= roughness <= 0.6:  # a radius that stays > 0.4: the loop never folds back
        raise ConfigError(f"formation parameter roughness must be in [0, 0.6], got {roughness}")
    k = np.arange(2, modes + 2)
    amp = rng.dirichlet(np.ones(modes)) * roughness * rng.choice([-1.0, 1.0], modes)
    phase = rng.uniform(0, 2 * math.pi, modes)
    t = np.linspace(0, 2 * math.pi * (1.0 if closed else 0.75), 721)
    r = 1.0 + (amp[:, None] * np.cos(k[:, None] * t + phase[:, None])).sum(0)
    unit = _unit_width(np.stack([r * np.cos(t), r * np.sin(t)], axis=1))
    if closed:
        unit[-1] = unit[0]  # a closed polyline is sampled uniformly around
    pts = sample_along_strokes([unit], n)
    return pts * _linear_size("curve", pts, n, sep, params, None, "scale", scale, 1.0)


def _polygon(n: int, scale: float, params: dict[str, Any], rng: np.random.Generator,
             sep: float) -> np.ndarray:
    sides = _integer(params, "sides", 5, 3, 12)
    irregular = _number(params, "irregularity", 0.3, positive=False)
    if not 0.0 <= irregular <= 0.6:
        raise ConfigError(f"formation parameter irregularity must be in [0, 0.6], got "
                          f"{irregular}")
    step = 2 * math.pi / sides  # corner angles jittered by less than half a step: star-shaped
    a = rng.uniform(0, 2 * math.pi) + step * (np.arange(sides)
                                              + rng.uniform(-irregular, irregular, sides) / 2)
    r = 1.0 + rng.uniform(-irregular, irregular, sides)
    corners = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    unit = _unit_width(np.concatenate([corners, corners[:1]]))
    pts = sample_along_strokes([unit], n)
    return pts * _linear_size("polygon", pts, n, sep, params, None, "scale", scale, 1.0)


_BUILDERS = {"random": _random, "line": _line, "circle": _circle, "grid": _grid,
             "clusters": _clusters, "text": _text, "curve": _curve, "polygon": _polygon}


# Public API ----------------------------------------------------------------------------------
def sample_formation(spec: FormationSpec, n: int, *, rng: np.random.Generator,
                     min_separation: float, default_scale: float, dim: int = 2) -> np.ndarray:
    """(n, dim) float64 positions of formation `spec`, pairwise >= min_separation apart.

    `spec.scale` (else `default_scale`) sizes the formation as the module docstring says;
    the cube is always (n, 3). Raises ConfigError, naming the parameter to change, for
    unknown names or parameters and for layouts that cannot keep the separation.
    """
    if not isinstance(spec, FormationSpec):
        spec = FormationSpec.from_dict(spec)
    if spec.name not in FORMATIONS:
        raise ConfigError(f"unknown formation {spec.name!r}; choose one of {FORMATIONS}")
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ConfigError(f"n (number of robots) must be an integer >= 1, got {n!r}")
    n = int(n)
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if dim not in (2, 3):
        raise ConfigError(f"dim must be 2 or 3, got {dim!r}")
    sep = float(min_separation)
    if not (math.isfinite(sep) and sep >= 0):
        raise ConfigError(f"min_separation must be a finite number >= 0, got {min_separation!r}")
    scale = spec.scale if spec.scale is not None else default_scale
    if isinstance(scale, bool) or not isinstance(scale, int | float | np.integer | np.floating) \
            or not (math.isfinite(scale) and scale > 0):
        which = "scale" if spec.scale is not None else "default_scale"
        raise ConfigError(f"{spec.name} formation: {which} must be a finite number > 0, "
                          f"got {scale!r}")
    scale = float(scale)
    center = np.asarray(spec.center, dtype=np.float64)
    if center.shape not in ((2,), (3,)) or not np.isfinite(center).all():
        raise ConfigError(f"{spec.name} formation: center must be 2 or 3 finite numbers, "
                          f"got {spec.center!r}")
    params = dict(spec.params)
    unknown = sorted(set(params) - _PARAMS[spec.name] - _RIGID)
    if unknown:
        raise ConfigError(f"unknown parameter(s) {unknown} for formation {spec.name!r}; "
                          f"allowed: {sorted(_PARAMS[spec.name] | _RIGID)}")
    jitter = _number(params, "jitter", 0.0, positive=False)
    rotate = params.pop("rotate", False)
    vertical = params.pop("vertical", False)
    if not isinstance(vertical, bool) or (vertical and (dim != 3 or spec.name in
                                                        ("cube", "random"))):
        raise ConfigError(f"formation parameter vertical must be true or false, and true only "
                          f"for 2-D drawings (not cube/random) with dim = 3; got {vertical!r} "
                          f"for {spec.name!r} with dim = {dim}")
    params.pop("jitter", None)
    if jitter is None or jitter < 0:
        raise ConfigError(f"formation parameter jitter must be >= 0, got {jitter!r}")
    if not isinstance(rotate, bool):
        raise ConfigError(f"formation parameter rotate must be true or false, got {rotate!r}")
    if (jitter or rotate) and (spec.name == "cube" or (dim == 3 and not vertical)):
        raise ConfigError("formation parameters jitter and rotate are 2-D only; remove them "
                          f"from the {spec.name!r} formation with dim = {dim}")

    if dim == 2 and len(center) == 3 and spec.name != "cube":  # a cube is always 3-D
        raise ConfigError(f"{spec.name} formation: center must have 2 values (x, y) when "
                          f"dim = 2, got {list(spec.center)}")
    if spec.name == "random" and dim == 3:
        pts = _random_volume(n, scale, rng, sep)
        pts = pts + (center if len(center) == 3 else np.append(center, 0.0))
    elif spec.name == "cube":
        pts, side = _cube(n, scale, params, sep)
        pts = pts + (center if len(center) == 3 else np.append(center, side / 2 + CUBE_LIFT))
    else:
        pts = _BUILDERS[spec.name](n, scale, params, rng, sep)
        if rotate:  # rigid motions keep every separation
            pts = pts @ _rotation(float(rng.uniform(0.0, 2 * math.pi))).T
        if jitter:
            pts = pts + rng.uniform(-jitter, jitter, size=2)
        z = center[2] if len(center) == 3 else 0.0
        if vertical:
            pts = np.stack([pts[:, 0] + center[0], np.full(n, center[1]), pts[:, 1] + z], 1)
        else:
            pts = pts + center[:2]
            if dim == 3:
                pts = np.concatenate([pts, np.full((n, 1), z)], axis=1)
    d, i, j = _closest_pair(pts)
    if d < sep * (1 - _TOL):  # pragma: no cover - every builder guarantees this already
        raise ConfigError(f"{spec.name} formation: points {i} and {j} are {d:.4g} apart, "
                          f"closer than min_separation={sep:g}; increase scale or spacing")
    return np.ascontiguousarray(pts, dtype=np.float64)


def validate_positions(positions: Any, n: int, min_separation: float, name: str = "positions",
                       dim: int = 2) -> np.ndarray:
    """User-given positions as an (n, dim) float64 copy, checked like a formation's output.

    Raises ConfigError naming `name` for a wrong shape, non-finite entries, or two points
    closer than `min_separation` (reporting the pair and their distance).
    """
    try:
        arr = np.array(positions, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{name} must be an ({n}, {dim}) array of numbers: {e}") from None
    if arr.shape != (n, dim):
        raise ConfigError(f"{name} must have shape (n, {dim}) = ({n}, {dim}), got {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if len(bad):
        raise ConfigError(f"{name} has non-finite values in row(s) {bad[:10].tolist()}")
    d, i, j = _closest_pair(arr)
    if d < float(min_separation) * (1 - _TOL):
        raise ConfigError(f"{name}: points {i} and {j} are {d:.4g} apart, closer than "
                          f"min_separation={min_separation:g}")
    return arr
