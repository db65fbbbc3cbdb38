"""A small hand-made single-line stroke font, and even sampling of points along strokes.

The `text` formation writes a word with robots, so it needs glyphs made of lines (not outlines)
and points spread evenly along them. Glyphs live in an em box: baseline y = 0, cap height
y = 1, x from 0 to `GLYPH_WIDTHS[c]`. They are drawn so that strokes never cross and never
touch tangentially: strokes meet only at their ends, or one ends on another, at angles of at
least ~30 degrees. Points sampled by arc length then stay apart at junctions too, so the
closest pair of a sampled word is a fixed fraction of the arc-length spacing.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from gpg_mujoco.sim.config import ConfigError

Point = tuple[float, float]

LETTER_SPACING = 0.25  # default gap between glyphs, in em (units of the text height)
SPACE_WIDTH = 0.35     # advance of ' ', in em


def _arc(cx: float, cy: float, rx: float, ry: float, a0: float, a1: float,
         step: float = 10.0) -> list[Point]:
    """Points on an ellipse arc from angle a0 to a1 (degrees; a1 < a0 runs clockwise)."""
    k = max(2, math.ceil(abs(a1 - a0) / step))
    t = np.radians(np.linspace(a0, a1, k + 1))
    return [(cx + rx * math.cos(a), cy + ry * math.sin(a)) for a in t]


def _waist(x: float, y: float) -> tuple[Point, Point, float, Point, float]:
    """Waist point, and centre and radius of two bowls touching y = 1 and y = 0, whose
    tangents from the waist leave at +-45 degrees.

    Used by B, 3 and 8: their bowls meet at a corner, not tangentially (which would put
    sampled points almost on top of each other).
    """
    s2 = math.sqrt(2.0)
    r_top, r_bot = (1.0 - y) / (1.0 + s2), y / (1.0 + s2)
    return (x, y), (x, y + r_top * s2), r_top, (x, y - r_bot * s2), r_bot


def _build() -> tuple[dict[str, list[list[Point]]], dict[str, float]]:
    g: dict[str, list[list[Point]]] = {}
    w: dict[str, float] = {}

    def add(ch: str, width: float, *strokes: list[Point]) -> None:
        g[ch] = [list(s) for s in strokes]
        w[ch] = width

    # Letters --------------------------------------------------------------------------
    add("A", 0.62, [(0, 0), (0.31, 1), (0.62, 0)], [(0.1085, 0.35), (0.5115, 0.35)])
    j, cu, ru, cl, rl = _waist(0.3, 0.59)
    add("B", 0.56,
        [(0, 0), (0, 1), *_arc(*cu, ru, ru, 90, -45), j, *_arc(*cl, rl, rl, 45, -90), (0, 0)],
        [(0, 0.59), j])
    add("C", 0.6, _arc(0.32, 0.5, 0.32, 0.5, 45, 315))
    add("D", 0.6, [(0, 0), (0, 1), (0.25, 1), *_arc(0.25, 0.5, 0.35, 0.5, 90, -90)[1:],
                   (0, 0)])
    add("E", 0.55, [(0.55, 1), (0, 1), (0, 0), (0.55, 0)], [(0, 0.5), (0.44, 0.5)])
    add("F", 0.55, [(0.55, 1), (0, 1), (0, 0)], [(0, 0.5), (0.42, 0.5)])
    add("G", 0.64, [*_arc(0.32, 0.5, 0.32, 0.5, 45, 360), (0.36, 0.5)])
    add("H", 0.6, [(0, 0), (0, 1)], [(0.6, 0), (0.6, 1)], [(0, 0.5), (0.6, 0.5)])
    add("I", 0.36, [(0, 1), (0.36, 1)], [(0, 0), (0.36, 0)], [(0.18, 1), (0.18, 0)])
    add("J", 0.5, [(0.5, 1), (0.5, 0.26), *_arc(0.25, 0.26, 0.25, 0.26, 0, -180)[1:]])
    add("K", 0.6, [(0, 0), (0, 1)], [(0.6, 1), (0, 0.35)],
        [(0.2, 0.35 + 0.65 / 3), (0.6, 0)])
    add("L", 0.55, [(0, 1), (0, 0), (0.55, 0)])
    add("M", 0.8, [(0, 0), (0, 1), (0.4, 0.35), (0.8, 1), (0.8, 0)])
    add("N", 0.6, [(0, 0), (0, 1), (0.6, 0), (0.6, 1)])
    add("O", 0.66, _arc(0.33, 0.5, 0.33, 0.5, 90, 450))
    add("P", 0.57, [(0, 0), (0, 1), (0.3, 1), *_arc(0.3, 0.76, 0.27, 0.24, 90, -90)[1:],
                    (0, 0.52)])
    q = _arc(0.33, 0.52, 0.33, 0.48, 90, 450)
    add("Q", 0.68, q, [q[22], (0.68, 0.0)])  # the tail leaves the bowl at -50 degrees
    add("R", 0.6, [(0, 0), (0, 1), (0.3, 1), *_arc(0.3, 0.76, 0.27, 0.24, 90, -90)[1:],
                   (0, 0.52)], [(0.3, 0.52), (0.6, 0)])
    add("S", 0.6, [*_arc(0.3, 0.75, 0.28, 0.25, 25, 270),
                   *_arc(0.3, 0.25, 0.3, 0.25, 90, -155)[1:]])
    add("T", 0.6, [(0, 1), (0.6, 1)], [(0.3, 1), (0.3, 0)])
    add("U", 0.6, [(0, 1), (0, 0.3), *_arc(0.3, 0.3, 0.3, 0.3, 180, 360)[1:], (0.6, 1)])
    add("V", 0.62, [(0, 1), (0.31, 0), (0.62, 1)])
    add("W", 0.84, [(0, 1), (0.21, 0), (0.42, 0.62), (0.63, 0), (0.84, 1)])
    add("X", 0.6, [(0, 0), (0.3, 0.5)], [(0, 1), (0.3, 0.5)], [(0.6, 0), (0.3, 0.5)],
        [(0.6, 1), (0.3, 0.5)])
    add("Y", 0.6, [(0, 1), (0.3, 0.5)], [(0.6, 1), (0.3, 0.5)], [(0.3, 0.5), (0.3, 0)])
    add("Z", 0.6, [(0, 1), (0.6, 1), (0, 0), (0.6, 0)])

    # Digits ---------------------------------------------------------------------------
    add("0", 0.54, _arc(0.27, 0.5, 0.27, 0.5, 90, 450))
    add("1", 0.5, [(0.08, 0.8), (0.28, 1), (0.28, 0)], [(0.03, 0), (0.5, 0)])
    add("2", 0.6, [*_arc(0.3, 0.7, 0.29, 0.3, 155, -40), (0, 0), (0.6, 0)])
    j, cu, ru, cl, rl = _waist(0.29, 0.56)
    add("3", 0.55, [*_arc(*cu, ru, ru, 150, -45), j, *_arc(*cl, rl, rl, 45, -150)])
    add("4", 0.62, [(0.46, 0), (0.46, 1), (0, 0.3), (0.46, 0.3)], [(0.46, 0.3), (0.62, 0.3)])
    add("5", 0.6, [(0.55, 1), (0.12, 1), *_arc(0.3, 0.32, 0.3, 0.32, 125, -150)])
    p6 = (0.3 + 0.3 * math.cos(math.radians(135)), 0.3 + 0.3 * math.sin(math.radians(135)))
    r6 = (1.0 - p6[1]) / math.sin(math.radians(100))
    add("6", 0.6, _arc(0.3, 0.3, 0.3, 0.3, 135, 495),
        _arc(p6[0] + r6, p6[1], r6, r6, 180, 100))
    add("7", 0.6, [(0, 1), (0.6, 1), (0.2, 0)])
    j, cu, ru, cl, rl = _waist(0.3, 0.59)
    add("8", 0.55, [j, *_arc(*cu, ru, ru, -45, 225), j], [j, *_arc(*cl, rl, rl, 45, -225), j])
    add("9", 0.6, *[[(0.6 - x, 1.0 - y) for x, y in s] for s in g["6"]])

    # Punctuation ----------------------------------------------------------------------
    add("-", 0.4, [(0.04, 0.45), (0.4, 0.45)])
    add(".", 0.12, [(0.06, 0), (0.06, 0.1)])
    add("!", 0.12, [(0.06, 0.3), (0.06, 1)], [(0.06, 0), (0.06, 0.1)])
    add(" ", SPACE_WIDTH)
    return g, w


_RAW, GLYPH_WIDTHS = _build()
GLYPHS: dict[str, list[np.ndarray]] = {
    c: [np.asarray(s, dtype=np.float64) for s in strokes] for c, strokes in _RAW.items()}
SUPPORTED = "".join(sorted(GLYPHS))


def text_strokes(text: str, height: float, spacing: float = LETTER_SPACING) -> list[np.ndarray]:
    """Polylines of `text` with cap height `height`, centred (ink bounding box) at the origin.

    `spacing` is the gap between glyphs in em. Lower-case letters are drawn as capitals.
    """
    if not isinstance(text, str):
        raise ConfigError(f"text must be a string, got {text!r}")
    text = text.upper()
    bad = sorted({c for c in text if c not in GLYPHS})
    if bad:
        raise ConfigError(f"text {text!r} has unsupported character(s) {bad}; "
                          f"supported: {SUPPORTED!r}")
    if not (math.isfinite(height) and height > 0):
        raise ConfigError(f"text height must be a finite number > 0, got {height!r}")
    if not (math.isfinite(spacing) and spacing >= 0):
        raise ConfigError(f"letter spacing must be a finite number >= 0, got {spacing!r}")
    strokes: list[np.ndarray] = []
    x = 0.0
    for c in text:
        strokes.extend(s + (x, 0.0) for s in GLYPHS[c])
        x += GLYPH_WIDTHS[c] + spacing
    if not strokes:
        raise ConfigError(f"text {text!r} has nothing to draw")
    allpts = np.concatenate(strokes)
    mid = (allpts.min(axis=0) + allpts.max(axis=0)) / 2
    return [(s - mid) * height for s in strokes]


_PHASES = (0.5, 0.25, 0.75, 0.125, 0.375, 0.625, 0.875)  # comb offsets tried, in spacings
_SHARP_TURN = math.radians(45)  # vertices turning more than this get a point of their own


def _on_polyline(q: np.ndarray, p: np.ndarray, cum: np.ndarray, eps: float,
                 skip: tuple[int, ...] = ()) -> list[float]:
    """Arc positions along polyline p (cumulative lengths cum) where point q lies on it."""
    a, b = p[:-1], p[1:]
    ab = b - a
    den = np.maximum((ab * ab).sum(axis=1), 1e-300)
    u = np.clip(((q - a) * ab).sum(axis=1) / den, 0.0, 1.0)
    dist = np.linalg.norm(a + u[:, None] * ab - q, axis=1)
    hit = dist <= eps
    hit[list(skip)] = False
    return [float(cum[k] + u[k] * (cum[k + 1] - cum[k])) for k in np.flatnonzero(hit)]


def _pieces(lines: list[np.ndarray], cums: list[np.ndarray], pin_points: bool,
            eps: float) -> tuple[list[np.ndarray], list[tuple[int, float, float, bool, bool]]]:
    """Pins (junctions and sharp corners) and the pieces of strokes between them.

    A piece is (line index, start and end arc positions, start pinned, end pinned); a closed
    polyline without pins is one piece with neither end pinned, sampled around.
    """
    closed = [len(p) > 2 and np.linalg.norm(p[0] - p[-1]) <= eps for p in lines]
    lo = np.array([p.min(axis=0) for p in lines]) - eps
    hi = np.array([p.max(axis=0) for p in lines]) + eps

    def near(q: np.ndarray) -> np.ndarray:  # lines whose bounding box holds q
        return np.flatnonzero(np.all((lo <= q) & (q <= hi), axis=1))

    pins: list[np.ndarray] = []

    def add_pin(q: np.ndarray) -> None:
        if all(np.linalg.norm(q - r) > eps for r in pins):
            pins.append(q)

    if pin_points:
        for li, p in enumerate(lines):
            d = np.diff(p, axis=0)
            if closed[li]:
                d = np.concatenate([d[-1:], d])  # turn at the start of a loop too
                verts = p[:-1]
            else:
                verts = p[1:-1]
            if len(d) > 1:
                u, v = d[:-1], d[1:]
                cos = (u * v).sum(axis=1) / np.maximum(
                    np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-300)
                for k in np.flatnonzero(cos < math.cos(_SHARP_TURN)):
                    add_pin(verts[k])
            if not closed[li]:  # an end touching any stroke (itself included) is a junction
                for end, seg in ((p[0], 0), (p[-1], len(p) - 2)):
                    if any(_on_polyline(end, lines[qi], cums[qi], eps,
                                        (seg,) if qi == li else ()) for qi in near(end)):
                        add_pin(end)
    on_line: list[list[np.ndarray]] = [[] for _ in lines]
    for q in pins:
        for li in near(q):
            on_line[li].append(q)
    pieces = []
    for li, (p, cum) in enumerate(zip(lines, cums, strict=True)):
        length = float(cum[-1])
        cuts = sorted(t for q in on_line[li] for t in _on_polyline(q, p, cum, eps))
        cuts = [t for k, t in enumerate(cuts) if k == 0 or t - cuts[k - 1] > eps]
        if closed[li]:
            if not cuts:
                pieces.append((li, 0.0, length, False, False))
                continue
            if cuts[-1] >= length - eps and cuts[0] <= eps:
                cuts.pop()
            bounds = [*cuts, cuts[0] + length]
            pieces += [(li, a, b, True, True) for a, b in zip(bounds[:-1], bounds[1:],
                                                              strict=True)]
            continue
        starts_pinned = bool(cuts) and cuts[0] <= eps
        ends_pinned = bool(cuts) and cuts[-1] >= length - eps
        inner = [t for t in cuts if eps < t < length - eps]
        bounds = [0.0, *inner, length]
        for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
            pieces.append((li, a, b, k > 0 or starts_pinned,
                           k < len(bounds) - 2 or ends_pinned))
    return pins, [pc for pc in pieces if pc[2] - pc[1] > eps]


def _allocate(lengths: np.ndarray, pinned_ends: np.ndarray, n: int) -> np.ndarray:
    """Points per piece maximising the smallest spacing (a D'Hondt apportionment).

    A piece of length l with m points and e pinned ends has spacing l / (m + e/2); each new
    point goes where the spacing is currently largest, so short pieces never crowd their
    points while long ones stay sparse.
    """
    half = pinned_ends / 2.0
    total = lengths.sum()
    counts = np.maximum(np.floor(n * lengths / total) - 2, 0).astype(np.int64)
    counts = np.minimum(counts, n)
    while counts.sum() > n:  # pragma: no cover - the floor start never overshoots
        counts[np.argmax(counts)] -= 1
    with np.errstate(divide="ignore"):
        for _ in range(n - int(counts.sum())):
            counts[np.argmax(lengths / (counts + half))] += 1
    return counts


def _closest(points: np.ndarray) -> float:
    return float(cKDTree(points).query(points, k=2)[0][:, 1].min()) if len(points) > 1 else 0.0


def _sample_evenly(lines: list[np.ndarray], cums: list[np.ndarray], n: int) -> np.ndarray:
    """n points one arc spacing apart along all strokes laid end to end.

    Of a few phases of that comb, the one whose closest pair is largest is kept, so stroke
    ends that meet do not both get a point.
    """
    offsets = np.concatenate([[0.0], np.cumsum([c[-1] for c in cums])])
    best, best_d = None, -1.0
    for phase in _PHASES:
        t = (np.arange(n) + phase) * (offsets[-1] / n)
        which = np.clip(np.searchsorted(offsets, t, side="right") - 1, 0, len(lines) - 1)
        out = np.zeros((n, lines[0].shape[1]))
        for li in np.unique(which):
            sel = which == li
            p, cum = lines[li], cums[li]
            out[sel] = np.stack([np.interp(t[sel] - offsets[li], cum, p[:, k])
                                 for k in range(p.shape[1])], axis=1)
        d = _closest(out)
        if d > best_d * (1 + 1e-9):
            best, best_d = out, d
    return best


def sample_along_strokes(polylines: list[np.ndarray], n: int) -> np.ndarray:
    """n points spread evenly by arc length along the polylines (any dimension).

    Junctions (a stroke end touching a stroke) and sharp corners each get exactly one point,
    and the pieces of stroke between them get evenly spaced points (their number chosen by
    D'Hondt on the lengths); a free stroke end lies half a spacing beyond its last point and
    a closed polyline (first point == last) is sampled uniformly around. Points near a
    junction are thus about a spacing apart on every branch, never nearly coincident. With
    fewer than two points per junction, points are spread evenly along all strokes instead.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ConfigError(f"n must be an integer >= 0, got {n!r}")
    lines = [np.asarray(p, dtype=np.float64) for p in polylines]
    if not lines or any(p.ndim != 2 or len(p) < 2 for p in lines):
        raise ConfigError("strokes must be a non-empty list of (k >= 2, dim) polylines")
    dim = lines[0].shape[1]
    cums = [np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
            for p in lines]
    if n == 0:
        return np.zeros((0, dim))
    if not sum(c[-1] for c in cums) > 0:
        raise ConfigError("strokes have zero total length")
    allpts = np.concatenate(lines)
    eps = 1e-7 * max(float(np.ptp(allpts, axis=0).max()), 1e-300)
    pins, pieces = _pieces(lines, cums, True, eps)
    if 2 * len(pins) > n:  # too few points to spend on junctions: spread them over the text
        return _sample_evenly(lines, cums, n)
    lengths = np.array([b - a for _, a, b, _, _ in pieces])
    ends = np.array([ps + pe for *_, ps, pe in pieces], dtype=np.float64)
    out = [np.asarray(pins).reshape(-1, dim)]
    for (li, a, b, ps, pe), m in zip(pieces, _allocate(lengths, ends, n - len(pins)),
                                     strict=True):
        if m == 0:
            continue
        h = (b - a) / (m + (ps + pe) / 2)
        t = a + (h if ps else h / 2) + h * np.arange(m)  # a pinned end is one spacing away
        p, cum = lines[li], cums[li]
        t = np.mod(t, cum[-1])  # pieces of a loop may wrap past its start
        out.append(np.stack([np.interp(t, cum, p[:, k]) for k in range(dim)], axis=1))
    return np.concatenate(out)
