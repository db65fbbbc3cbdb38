"""Formations keep robots apart, are reproducible, and refuse impossible layouts quickly."""

from __future__ import annotations

import math
import re
import string
import time

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from gpg_mujoco.sim.config import ConfigError, FormationSpec
from gpg_mujoco.sim.font import GLYPH_WIDTHS, GLYPHS, SUPPORTED, sample_along_strokes, text_strokes
from gpg_mujoco.sim.formations import FORMATIONS, sample_formation, validate_positions

SEP = 0.25
NS = (1, 2, 5, 50, 500)


def closest(p: np.ndarray) -> float:
    return float(cKDTree(p).query(p, k=2)[0][:, 1].min()) if len(p) > 1 else math.inf


def sample(name: str, n: int, seed: int = 0, sep: float = SEP, scale: float | None = None,
           default_scale: float | None = None, dim: int = 2, **params) -> np.ndarray:
    center = params.pop("center", (0.0, 0.0))
    spec = FormationSpec(name=name, scale=scale, center=center, params=params)
    return sample_formation(spec, n, rng=np.random.default_rng(seed), min_separation=sep,
                            default_scale=default_scale or math.sqrt(n / 0.5), dim=dim)


def roomy_scale(name: str, n: int) -> float:
    """A scale at which n robots SEP apart fit the formation."""
    return {"line": n * SEP + 1, "circle": n * SEP / 3 + 1, "text": 0.12 * n + 5,
            "clusters": 1.5 * math.sqrt(n / 0.5) + 2, "curve": n * SEP / 1.5 + 1,
            "polygon": n * SEP / 1.5 + 1}.get(name, math.sqrt(n / 0.5) + 1)


# A hang guard, not a speed claim: these take ~0.1 s; a rejection loop that never ends takes
# forever. The bound is loose so a loaded CI machine cannot fail it.
HANG_S = 10.0


def needed(message: str, key: str = "scale") -> float:
    m = re.search(rf"need {key} >= ([0-9.e+-]+)", message)
    assert m, message
    return float(m.group(1))


def timed_error(name: str, n: int, **kw) -> str:
    t0 = time.perf_counter()
    with pytest.raises(ConfigError) as e:
        sample(name, n, **kw)
    assert time.perf_counter() - t0 < HANG_S
    return str(e.value)


# Separation, shape, determinism -----------------------------------------------------------
@pytest.mark.parametrize("name", FORMATIONS)
@pytest.mark.parametrize("n", NS)
def test_every_formation_keeps_separation(name: str, n: int) -> None:
    p = sample(name, n, scale=roomy_scale(name, n))
    assert p.shape == (n, 3 if name == "cube" else 2)
    assert p.dtype == np.float64 and np.isfinite(p).all()
    assert closest(p) >= SEP * (1 - 1e-9)


@pytest.mark.parametrize("name", FORMATIONS)
@pytest.mark.parametrize("n", (5, 50))
def test_default_scale_works_for_moderate_n(name: str, n: int) -> None:
    if name == "line" and n == 50:  # 50 robots 0.25 apart need 12.25 m, default is 10 m
        assert "need scale >= 12.25" in timed_error(name, n)
        return
    assert closest(sample(name, n)) >= SEP * (1 - 1e-9)


@pytest.mark.parametrize("name", FORMATIONS)
def test_same_seed_same_layout(name: str) -> None:
    a = sample(name, 50, seed=3, scale=roomy_scale(name, 50))
    b = sample(name, 50, seed=3, scale=roomy_scale(name, 50))
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", ("random", "clusters", "curve", "polygon"))
def test_different_seeds_differ(name: str) -> None:
    assert not np.allclose(sample(name, 50, seed=1), sample(name, 50, seed=2))


def test_random_is_uniform_in_its_square() -> None:
    p = sample("random", 500, scale=40.0, center=(3.0, -2.0))
    assert np.all(np.abs(p - (3.0, -2.0)) <= 20.0)
    assert np.all(np.ptp(p, axis=0) > 35.0)


def test_random_20000_robots_finishes() -> None:
    n = 20000
    t0 = time.perf_counter()
    p = sample("random", n, scale=math.sqrt(n / 0.5))
    assert time.perf_counter() - t0 < HANG_S
    assert p.shape == (n, 2) and closest(p) >= SEP


def test_random_near_max_packing_finishes() -> None:
    n, frac = 2000, 0.44
    side = math.sqrt(n * math.pi / 4 * SEP**2 / frac)
    t0 = time.perf_counter()
    assert closest(sample("random", n, scale=side)) >= SEP
    assert time.perf_counter() - t0 < HANG_S


# Geometry of each formation ---------------------------------------------------------------
def test_line_is_even_centred_and_rotated() -> None:
    p = sample("line", 5, scale=4.0, angle=math.pi / 2, center=(1.0, 2.0))
    np.testing.assert_allclose(p[:, 0], 1.0, atol=1e-12)
    np.testing.assert_allclose(p[:, 1], [0.0, 1.0, 2.0, 3.0, 4.0], atol=1e-12)


def test_circle_points_lie_at_the_radius() -> None:
    p = sample("circle", 40, scale=3.0, center=(1.0, -1.0))
    np.testing.assert_allclose(np.linalg.norm(p - (1.0, -1.0), axis=1), 3.0)
    q = sample("circle", 40, scale=3.0, radius=5.0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 5.0)


def test_grid_is_a_compact_block() -> None:
    p = sample("grid", 100, scale=1.0)  # tiny scale: spacing falls back to min_separation
    assert closest(p) == pytest.approx(SEP)
    assert np.ptp(p[:, 0]) == pytest.approx(9 * SEP)
    np.testing.assert_allclose(p.mean(axis=0), 0.0, atol=1e-12)
    q = sample("grid", 100, scale=20.0)
    assert closest(q) == pytest.approx(2.0)


def test_clusters_form_separate_groups() -> None:
    p = sample("clusters", 100, scale=30.0, n_clusters=7)
    pairs = cKDTree(p).query_pairs(2 * SEP * 0.99, output_type="ndarray")
    from scipy.sparse import coo_matrix
    adj = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(100, 100))
    assert connected_components(adj, directed=False)[0] == 7


def test_cube_points_lie_on_its_edges() -> None:
    side, n = 8.0, 200
    p = sample("cube", n, scale=side, center=(1.0, 2.0, 3.0))
    assert p.shape == (n, 3)
    off = np.abs(p - (1.0, 2.0, 3.0))
    # on an edge: two coordinates at +-side/2, the third within the cube
    on_face = np.isclose(off, side / 2, atol=1e-9)
    assert np.all(on_face.sum(axis=1) >= 2) and np.all(off <= side / 2 + 1e-9)
    edge_dist = np.sort(np.abs(off - side / 2), axis=1)[:, :2].max(axis=1)
    assert edge_dist.max() < 1e-9


def test_cube_with_2d_centre_floats_above_ground() -> None:
    p = sample("cube", 100, scale=4.0, center=(0.5, 0.5))
    assert p.shape == (100, 3)
    assert p[:, 2].min() == pytest.approx(1.0)
    assert p[:, 2].max() == pytest.approx(5.0)


def test_2d_formations_in_3d() -> None:
    p = sample("circle", 10, scale=2.0, dim=3)
    assert p.shape == (10, 3) and np.all(p[:, 2] == 0.0)
    q = sample("grid", 10, dim=3, center=(0.0, 0.0, 1.5))
    assert np.all(q[:, 2] == 1.5)


def test_text_fits_its_square_and_is_centred() -> None:
    p = sample("text", 200, scale=30.0, text="HELLO 2026", center=(5.0, 5.0))
    assert np.ptp(p[:, 0]) <= 30.0 + 1e-9 and np.ptp(p[:, 1]) <= 30.0
    assert np.ptp(p[:, 0]) > 25.0
    box_mid = (p.min(axis=0) + p.max(axis=0)) / 2
    np.testing.assert_allclose(box_mid, 5.0, atol=0.5)
    h = sample("text", 10, text="I", height=3.0)
    assert np.ptp(h[:, 1]) <= 3.0 + 1e-9 and np.ptp(h[:, 1]) > 2.5


@pytest.mark.parametrize("name", ("line", "circle", "grid", "text", "cube", "curve", "polygon"))
def test_spacing_sets_the_closest_pair(name: str) -> None:
    p = sample(name, 60, spacing=0.4)
    assert closest(p) == pytest.approx(0.4, rel=1e-6)


@pytest.mark.parametrize("starts,goals,n", [
    ({"name": "line", "spacing": 0.5}, {"name": "circle", "spacing": 0.6}, 30),
    ({"name": "grid", "spacing": 0.5}, {"name": "text", "text": "GPG", "spacing": 0.4}, 100),
    ({"name": "grid", "spacing": 0.4}, {"name": "clusters"}, 100),
])
def test_task_style_specs(starts: dict, goals: dict, n: int) -> None:
    for d in (starts, goals):
        spec = FormationSpec.from_dict(d)
        p = sample_formation(spec, n, rng=np.random.default_rng(0), min_separation=SEP,
                             default_scale=math.sqrt(n / 0.5))
        assert p.shape == (n, 2) and closest(p) >= SEP


# Bad requests fail fast, and say what would work ------------------------------------------
@pytest.mark.parametrize("name,n,scale", [
    ("random", 500, 2.0), ("line", 50, 2.0), ("circle", 500, 1.0), ("text", 500, 1.0),
    ("cube", 500, 0.5), ("clusters", 500, 1.0), ("text", 20000, 1.0), ("random", 20000, 5.0),
])
def test_infeasible_layouts_fail_fast_with_a_working_bound(name: str, n: int,
                                                           scale: float) -> None:
    msg = timed_error(name, n, scale=scale)
    assert "scale" in msg
    fixed = needed(msg)
    if n <= 500:
        assert closest(sample(name, n, scale=fixed)) >= SEP * (1 - 1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_random_shapes_are_new_every_draw_and_hold_any_spacing(seed: int) -> None:
    """Curves and polygons are drawn from the generator (a family of unseen shapes, not one),
    keep every spacing down to the separation, and an open curve has two far ends."""
    for name, params in (("curve", {}), ("curve", {"closed": False, "modes": 6}),
                         ("polygon", {"sides": 3 + seed})):
        p = sample(name, 80, seed=seed, spacing=SEP, **params)
        assert closest(p) == pytest.approx(SEP, rel=1e-6)
        assert not np.allclose(p, sample(name, 80, seed=seed + 10, spacing=SEP, **params))
    closed = sample("curve", 80, seed=seed, spacing=SEP)
    gaps = np.linalg.norm(np.diff(closed, axis=0, append=closed[:1]), axis=1)
    assert gaps.max() < 1.5 * SEP          # a loop: neighbours along it, the last to the first
    opened = sample("curve", 80, seed=seed, spacing=SEP, closed=False)
    assert np.linalg.norm(opened[-1] - opened[0]) > 5 * SEP


@pytest.mark.parametrize("name,params,key", [
    ("curve", {"roughness": 0.9}, "roughness"), ("curve", {"modes": 0}, "modes"),
    ("curve", {"closed": "yes"}, "closed"), ("polygon", {"sides": 2}, "sides"),
    ("polygon", {"irregularity": -0.1}, "irregularity"),
    ("clusters", {"spacing": 0.5, "max_spacing": 0.3}, "max_spacing"),
    ("text", {"letters": 0}, "letters"), ("text", {"letters": 3, "text": "AB"}, "letters"),
])
def test_bad_random_shape_parameters_name_themselves(name: str, params: dict, key: str) -> None:
    assert key in timed_error(name, 20, **params)


@pytest.mark.parametrize("seed", range(3))
def test_random_words_are_new_every_draw(seed: int) -> None:
    """`letters` draws a word per layout: the same seed gives the same word, another seed
    (almost surely) another, and the word keeps the spacing."""
    a = sample("text", 120, seed=seed, letters=4, spacing=SEP)
    np.testing.assert_array_equal(a, sample("text", 120, seed=seed, letters=4, spacing=SEP))
    assert closest(a) == pytest.approx(SEP, rel=1e-6)
    assert not np.allclose(a, sample("text", 120, seed=seed + 10, letters=4, spacing=SEP))


def test_mixed_clusters_hold_tight_and_loose_groups() -> None:
    """With max_spacing each cluster gets its own spacing in [spacing, max_spacing]: tight and
    loose groups in one layout, none closer than `spacing`."""
    p = sample("clusters", 120, seed=1, scale=40.0, n_clusters=6, spacing=SEP,
               max_spacing=3 * SEP)
    groups = p.reshape(6, 20, 2)  # clusters are laid out one after the other
    inner = np.array([closest(g) for g in groups])
    assert np.all(inner >= SEP * (1 - 1e-9)) and np.all(inner <= 3 * SEP * (1 + 1e-9))
    assert inner.max() > 1.5 * inner.min()
    assert closest(p) >= SEP * (1 - 1e-9)
    plain = sample("clusters", 120, seed=1, scale=40.0, n_clusters=6, spacing=SEP)
    assert np.ptp([closest(g) for g in plain.reshape(6, 20, 2)]) < 1e-9  # one spacing


def test_line_message_names_the_length() -> None:
    msg = timed_error("line", 50, scale=2.0)
    assert "line of length 2" in msg and "50 points" in msg and "need scale >= 12.25" in msg


def test_text_height_bound() -> None:
    msg = timed_error("text", 300, text="GPG", height=1.0)
    assert closest(sample("text", 300, text="GPG", height=needed(msg, "height"))) >= SEP


@pytest.mark.parametrize("name", ("line", "circle", "grid", "text", "cube", "clusters", "curve",
                                  "polygon"))
def test_spacing_below_separation_is_refused(name: str) -> None:
    assert "spacing" in timed_error(name, 20, spacing=0.1)


def test_unknown_formation_lists_choices() -> None:
    with pytest.raises(ConfigError) as e:
        sample("spiral", 5)
    assert all(f in str(e.value) for f in FORMATIONS)


def test_unknown_parameter_is_refused() -> None:
    with pytest.raises(ConfigError, match="angel"):
        sample("line", 5, angel=1.0)


@pytest.mark.parametrize("n", (0, -3, 2.5, True))
def test_bad_n(n) -> None:
    with pytest.raises(ConfigError, match="n "):
        sample("random", n, default_scale=10.0)


@pytest.mark.parametrize("kw", [dict(scale=0.0), dict(scale=-1.0), dict(scale=math.inf),
                                dict(sep=-1.0), dict(center=(0.0,)), dict(dim=4),
                                dict(n_clusters=0), dict(text=5)])
def test_bad_arguments(kw: dict) -> None:
    name = "clusters" if "n_clusters" in kw else "text" if "text" in kw else "random"
    with pytest.raises(ConfigError):
        sample(name, 10, **kw)


def test_unsupported_characters_list_the_supported_ones() -> None:
    with pytest.raises(ConfigError) as e:
        sample("text", 10, text="GPG?")
    assert "'?'" in str(e.value) and "ABC" in str(e.value)


# validate_positions ----------------------------------------------------------------------------
def test_validate_positions_accepts_and_copies() -> None:
    raw = [[0, 0], [1, 0], [0, 1]]
    p = validate_positions(raw, 3, 0.5, name="goals")
    assert p.dtype == np.float64 and p.shape == (3, 2)
    q = validate_positions(np.zeros((1, 3)), 1, 0.5, dim=3)
    assert q.shape == (1, 3)


def test_validate_positions_wrong_shape() -> None:
    with pytest.raises(ConfigError, match=r"goals.*\(3, 2\).*\(2, 2\)"):
        validate_positions(np.zeros((2, 2)), 3, 0.1, name="goals")
    with pytest.raises(ConfigError, match="starts"):
        validate_positions("abc", 3, 0.1, name="starts")


def test_validate_positions_non_finite() -> None:
    p = np.array([[0.0, 0.0], [np.nan, 1.0], [2.0, 2.0]])
    with pytest.raises(ConfigError, match=r"starts.*\[1\]"):
        validate_positions(p, 3, 0.1, name="starts")


def test_validate_positions_too_close() -> None:
    p = np.array([[0.0, 0.0], [5.0, 5.0], [0.1, 0.0]])
    with pytest.raises(ConfigError, match=r"goals: points 0 and 2 are 0\.1 apart"):
        validate_positions(p, 3, 0.25, name="goals")


# Font --------------------------------------------------------------------------------------
def test_font_covers_letters_and_digits_inside_their_boxes() -> None:
    for c in string.ascii_uppercase + string.digits:
        assert c in GLYPHS and GLYPHS[c], c
        pts = np.concatenate(GLYPHS[c])
        assert pts.min() >= -1e-9 and pts[:, 1].max() <= 1 + 1e-9, c
        assert pts[:, 0].max() <= GLYPH_WIDTHS[c] + 1e-9, c
        assert 0.3 <= GLYPH_WIDTHS[c] <= 0.9, c
        length = sum(np.linalg.norm(np.diff(s, axis=0), axis=1).sum() for s in GLYPHS[c])
        assert length > 1.0, c
    assert " " in SUPPORTED and GLYPHS[" "] == []


def test_text_strokes_are_centred_and_scaled() -> None:
    strokes = text_strokes("gpg", 2.0)  # lower case is drawn as capitals
    pts = np.concatenate(strokes)
    np.testing.assert_allclose((pts.min(axis=0) + pts.max(axis=0)) / 2, 0.0, atol=1e-12)
    assert np.ptp(pts[:, 1]) == pytest.approx(2.0)
    with pytest.raises(ConfigError, match="supported"):
        text_strokes("A#", 1.0)
    with pytest.raises(ConfigError):
        text_strokes("   ", 1.0)


def _distance_to_polylines(p: np.ndarray, lines: list[np.ndarray]) -> np.ndarray:
    best = np.full(len(p), np.inf)
    for line in lines:
        for a, b in zip(line[:-1], line[1:], strict=True):
            ab = b - a
            u = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
            best = np.minimum(best, np.linalg.norm(a + u[:, None] * ab - p, axis=1))
    return best


@pytest.mark.parametrize("n", (0, 1, 3, 17, 200))
def test_sample_along_strokes_lies_on_strokes(n: int) -> None:
    strokes = text_strokes("HELLO 2026", 1.0)
    p = sample_along_strokes(strokes, n)
    assert p.shape == (n, 2)
    if n:
        assert _distance_to_polylines(p, strokes).max() < 1e-9


def test_sample_along_a_segment_is_even() -> None:
    p = sample_along_strokes([np.array([[0.0, 0.0], [1.0, 0.0]])], 4)
    np.testing.assert_allclose(np.sort(p[:, 0]), [0.125, 0.375, 0.625, 0.875])


def test_sampling_puts_a_point_on_corners_and_junctions() -> None:
    strokes = text_strokes("T", 1.0)
    p = sample_along_strokes(strokes, 21)
    junction = strokes[1][0]  # the stem starts on the bar
    assert np.linalg.norm(p - junction, axis=1).min() < 1e-12
    # every letter sampled densely keeps a closest pair of a good fraction of the spacing
    strokes = text_strokes(SUPPORTED.strip(), 1.0)
    total = sum(np.linalg.norm(np.diff(s, axis=0), axis=1).sum() for s in strokes)
    n = 2000
    assert closest(sample_along_strokes(strokes, n)) > 0.4 * total / n


def test_jitter_and_rotate_are_rigid_and_seeded():
    from scipy.spatial.distance import pdist

    spec = FormationSpec.from_dict({"name": "grid", "spacing": 0.6, "jitter": 1.0,
                                    "rotate": True})
    plain = sample_formation(FormationSpec.from_dict({"name": "grid", "spacing": 0.6}), 12,
                             rng=np.random.default_rng(0), min_separation=0.3,
                             default_scale=2.0)
    a = sample_formation(spec, 12, rng=np.random.default_rng(0), min_separation=0.3,
                         default_scale=2.0)
    b = sample_formation(spec, 12, rng=np.random.default_rng(1), min_separation=0.3,
                         default_scale=2.0)
    np.testing.assert_allclose(np.sort(pdist(a)), np.sort(pdist(plain)), atol=1e-9)
    assert not np.allclose(a, b)
    again = sample_formation(spec, 12, rng=np.random.default_rng(0), min_separation=0.3,
                             default_scale=2.0)
    np.testing.assert_array_equal(a, again)
    assert np.abs(a.mean(0) - plain.mean(0)).max() <= 1.0 + 1e-9
    with pytest.raises(ConfigError, match="jitter"):
        sample_formation(FormationSpec.from_dict({"name": "cube", "jitter": 0.5}), 12,
                         rng=np.random.default_rng(0), min_separation=0.3, default_scale=2.0,
                         dim=3)


def test_vertical_drawing_stands_in_the_xz_plane():
    spec = FormationSpec.from_dict({"name": "text", "text": "W", "vertical": True,
                                    "center": [1.0, 2.0, 3.0]})
    pts = sample_formation(spec, 20, rng=np.random.default_rng(0), min_separation=0.3,
                           default_scale=4.0, dim=3)
    assert pts.shape == (20, 3)
    np.testing.assert_allclose(pts[:, 1], 2.0)
    assert np.ptp(pts[:, 2]) > 1.0
    with pytest.raises(ConfigError, match="vertical"):
        sample_formation(spec, 20, rng=np.random.default_rng(0), min_separation=0.3,
                         default_scale=4.0, dim=2)


def test_unseen_tasks_draw_a_new_shape_per_episode_clear_of_the_starts() -> None:
    """The task table's unseen formations: every episode another shape, the start block clear
    of the goals (1 m or more) and inside the arena's walls, at the default N."""
    from gpg_mujoco import suite
    from gpg_mujoco.sim.world import DiskWorld
    from gpg_mujoco.tasks import task_config

    assert {t for _, t in suite.UNSEEN} == {"block_to_curve", "block_to_polygon",
                                            "block_to_random_word", "block_to_mixed_clusters"}
    for _, name in suite.UNSEEN:
        cfg = task_config("disks", name)
        world = DiskWorld(cfg, batch_size=4, seed=0)
        world.reset()
        goals, starts = world.goals, world.positions
        assert not np.allclose(goals[0], goals[1])
        gap = np.linalg.norm(starts[:, :, None] - goals[:, None], axis=-1).min()
        assert gap > 1.0, name
        half = cfg.arena / 2 - cfg.robot_radius
        assert np.abs(np.concatenate([goals, starts])).max() < half, name
