"""FmmSolver: straight lines in empty space, consistency with T, unreachable queries, BARN."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopath_data.errors import ConfigError
from autopath_data.solvers.base import OK, SpeedModel, path_length
from autopath_data.solvers.fmm import FmmConfig, FmmSolver, path_metrics
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

DISC = Footprint(radius=0.2)


@pytest.fixture(scope="module")
def cluttered() -> World:
    rng = np.random.default_rng(3)
    circles = np.c_[rng.uniform(0.5, 5.5, (14, 2)), rng.uniform(0.15, 0.45, 14)]
    boxes = np.array([[3.0, 3.0, 1.6, 0.3, 0.4]])
    return World(bounds=(0, 0, 6, 6), circles=circles, boxes=boxes, resolution=0.04)


def _lattice_queries(
    world: World, n: int, seed: int, min_dist: float
) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals on free nodes (clearance >= 0.1 m), ``min_dist`` m apart, 4 goals."""
    rng = np.random.default_rng(seed)
    jj, ii = np.nonzero(DISC.free_grid(world, margin=0.1))
    pts = np.c_[world.xs[ii], world.ys[jj]]
    goals = pts[rng.choice(len(pts), 4, replace=False)]
    s = pts[rng.choice(len(pts), 4 * n)]
    g = np.repeat(goals, len(s) // 4, axis=0)
    keep = np.linalg.norm(s - g, axis=1) >= min_dist
    return s[keep], g[keep]


def test_empty_world_speed_is_vmax() -> None:
    w = World(bounds=(0, 0, 4, 4), resolution=0.05)
    sm = SpeedModel(v_max=1.5)
    assert np.allclose(sm.speed_grid(w, DISC), 1.5)


def test_empty_space_straight_segment() -> None:
    w = World(bounds=(0, 0, 4, 4), resolution=0.05)
    v = 1.5
    solver = FmmSolver(FmmConfig(speed=SpeedModel(v_max=v)))
    starts = np.array([[0.5, 0.5], [3.5, 0.6], [0.7, 3.3], [2.0, 0.4]])
    goals = np.tile([[2.7, 2.9]], (4, 1))
    b = solver.plan(w, starts, goals, DISC)
    assert list(b.status) == [OK] * 4
    assert b.extra["goal_solves"] == 1
    for q in range(4):
        p = b.paths[q]
        assert np.array_equal(p[0], starts[q]) and np.array_equal(p[-1], goals[q])
        d = goals[q] - starts[q]
        u = d / np.linalg.norm(d)
        off = np.abs((p[:, 0] - starts[q, 0]) * u[1] - (p[:, 1] - starts[q, 1]) * u[0])
        assert off.max() < w.resolution  # FMM direction bias: under one cell over 3 m
        straight = np.linalg.norm(d) / v
        assert b.cost[q] == pytest.approx(straight, rel=0.01)
        assert b.length[q] == pytest.approx(np.linalg.norm(d), rel=0.01)
        assert b.extra["fmm_time"][q] == pytest.approx(straight, rel=0.01)


def test_travel_time_along_path_matches_fmm(cluttered: World) -> None:
    starts, goals = _lattice_queries(cluttered, 60, seed=0, min_dist=1.0)
    b = FmmSolver().plan(cluttered, starts, goals, DISC)
    ok = b.ok
    assert ok.sum() >= 100 and set(b.status[~ok]) <= {"unreachable"}
    rel = b.cost[ok] / b.extra["fmm_time"][ok] - 1.0
    # Grid error of T itself (~0.5 % median at 0.04 m) dominates; one outlier seen at 2.05 %.
    assert (np.abs(rel) <= 0.02).mean() >= 0.98
    assert np.abs(rel).max() < 0.03
    assert np.median(np.abs(rel)) < 0.01
    # optimal_cost is the same reference, computed without descent.
    oc = FmmSolver().optimal_cost(cluttered, starts, goals, DISC)
    assert np.allclose(oc[ok], b.extra["fmm_time"][ok])


def test_results_consistent(cluttered: World) -> None:
    starts, goals = _lattice_queries(cluttered, 20, seed=1, min_dist=0.5)
    b = FmmSolver().plan(cluttered, starts, goals, DISC)
    assert len(b) == len(starts) and (b.seconds > 0).all()
    for q in range(len(b)):
        if b.status[q] == OK:
            assert b.length[q] == pytest.approx(path_length(b.paths[q]), rel=1e-9)
            assert b.cost[q] >= b.length[q] / 1.0 - 1e-9  # never faster than v_max
            assert b.min_clearance[q] > 0.0
            assert b.iterations[q] > 0
        else:
            assert len(b.paths[q]) == 0 and b.reason[q]


def test_unreachable_detected_before_descent() -> None:
    wall = np.array([[2.0, 2.0, 0.2, 4.2, 0.0]])  # splits the world along x = 2
    w = World(bounds=(0, 0, 4, 4), boxes=wall, resolution=0.05)
    starts = np.array([[0.8, 1.0], [0.8, 3.0], [1.9, 2.0], [0.8, 2.0]])
    goals = np.array([[3.2, 3.0], [3.2, 1.0], [3.2, 2.0], [0.6, 3.5]])
    b = FmmSolver().plan(w, starts, goals, DISC)
    assert list(b.status) == ["unreachable", "unreachable", "unreachable", OK]
    assert "infinite" in b.reason[0] and "start not free" in b.reason[2]
    assert b.iterations[0] == 0 and len(b.paths[0]) == 0 and np.isinf(b.extra["fmm_time"][0])
    assert np.isinf(FmmSolver().time_field(w, goals[0], DISC)[40, 16])  # a node left of the wall


def test_bad_config_raises() -> None:
    with pytest.raises(ConfigError, match="order"):
        FmmConfig(order=3)
    with pytest.raises(ConfigError, match="max_step"):
        FmmConfig(step=0.5, max_step=0.2)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(0.3, 3.7), st.floats(0.3, 3.7)), min_size=2, max_size=6))
def test_path_metrics_match_reference(points) -> None:
    w = World(bounds=(0, 0, 4, 4), circles=np.array([[2.0, 2.0, 0.5]]), resolution=0.05)
    p = np.asarray(points)
    sm = SpeedModel()
    cost, length, clear = path_metrics(w, DISC, sm, [p], spacing=0.005)
    assert length[0] == pytest.approx(path_length(p), abs=1e-9)
    # The cost against the trapezoid rule of 1 / S on 20 000 samples per segment (independent
    # of the midpoint pieces); SpeedModel.path_cost is the same integrator, one path at a time.
    ref_cost = 0.0
    for a, b in zip(p[:-1], p[1:], strict=True):
        slow = 1.0 / sm.speed(w, DISC, np.linspace(a, b, 20_000))
        ref_cost += np.linalg.norm(b - a) / 19_999 * (slow.sum() - 0.5 * (slow[0] + slow[-1]))
    assert cost[0] == pytest.approx(ref_cost, rel=2e-3, abs=1e-9)
    assert sm.path_cost(w, DISC, p, spacing=0.005) == cost[0]
    uniform = SpeedModel(v_max=2.0, uniform=True)
    assert uniform.path_cost(w, DISC, p) == pytest.approx(path_length(p) / 2.0, rel=1e-12)
    # Both are samples of one function f (the disc's clearance on the bilinear SDF grid) along
    # the path. f is sqrt(2)-Lipschitz (each grid difference is <= one cell), so a sampling at
    # spacing h finds the true minimum m* to within sqrt(2) h / 2, from above:
    #   m* <= clear <= m* + sqrt(2) * 0.005 / 2,  m* <= ref <= m* + sqrt(2) * h_ref / 2.
    dense = np.concatenate([np.linspace(a, b, 20_000) for a, b in zip(p[:-1], p[1:], strict=True)])
    h_ref = max(np.linalg.norm(b - a) for a, b in zip(p[:-1], p[1:], strict=True)) / 19_999
    ref = DISC.clearance(w, dense, exact=False).min()
    lip = np.sqrt(2.0)
    assert ref - lip * h_ref / 2 - 1e-9 <= clear[0] <= ref + lip * 0.005 / 2 + 1e-9


def test_barn_uniform_no_longer_than_reference() -> None:
    from autopath_data.worlds.barn import BarnConfig, barn_reference_path, build_barn

    solver = FmmSolver(FmmConfig(speed=SpeedModel(uniform=True)))
    for i in (0, 60, 150):
        w = build_barn(BarnConfig(), i, 0.04)
        ref = barn_reference_path(i)
        b = solver.plan(w, ref[:1], ref[-1:], DISC)
        assert b.status[0] == OK
        assert b.length[0] <= path_length(ref)
        assert b.cost[0] == pytest.approx(b.length[0], rel=1e-6)  # uniform: cost = length / v_max


# ----------------------------------------------------------- optimality settings (issue 13)
RECOMMENDED = dict(refine=4, exact_sdf=True, strict_bounds=True, margin=0.0, max_step=4.0)


def test_optimality_settings_default_off() -> None:
    cfg = FmmConfig()
    assert (cfg.refine, cfg.exact_sdf, cfg.strict_bounds) == (1, False, False)
    with pytest.raises(ConfigError, match="refine"):
        FmmConfig(refine=0)


def test_narrow_gap_open_with_exact_sdf_on_a_finer_grid() -> None:
    # Two discs leave 12 mm of clearance for the 0.2 m disc at (2, 2.02), midway between two
    # rows of the 0.04 m grid. Uniform speed: the straight line (2.8 m) is the optimum. The
    # world's grid (bilinear) closes the gap, so the legacy settings go round a disc; the
    # exact SDF on the 4x grid keeps it open.
    y, c = 2.02, 0.5 + 0.2 + 0.012
    w = World(bounds=(0, 0, 4, 4), circles=np.array([[2.0, y + c, 0.5], [2.0, y - c, 0.5]]))
    s, g = np.array([[0.6, y]]), np.array([[3.4, y]])
    sm = SpeedModel(uniform=True)
    legacy = FmmSolver(FmmConfig(speed=sm, margin=0.02)).plan(w, s, g, DISC)
    new = FmmSolver(FmmConfig(speed=sm, **RECOMMENDED)).plan(w, s, g, DISC)
    assert legacy.status[0] == OK and legacy.length[0] > 3.2  # round a disc
    assert new.status[0] == OK and new.length[0] == pytest.approx(2.8, rel=0.005)
    assert new.extra["fmm_time"][0] == pytest.approx(2.8, rel=0.005)
    from autopath_data.worlds.collision import PathValidator

    ok, why, chk = PathValidator(w, DISC).validate(new.paths[0], s[0], g[0])
    assert ok, why
    assert 0.0 < chk.min_clearance <= 0.012 + 1e-6


def test_exact_sdf_grid_is_the_primitives_sdf() -> None:
    w = World(bounds=(0, 0, 3, 3), circles=np.array([[1.5, 1.5, 0.4]]), resolution=0.04)
    g = FmmSolver(FmmConfig(refine=4, exact_sdf=True)).grid(w, DISC)
    assert g.resolution == pytest.approx(0.01) and g.shape == (301, 301)
    gx, gy = np.meshgrid(g.xs, g.ys)
    exact = np.hypot(gx - 1.5, gy - 1.5) - 0.4
    near = exact < 0.6
    assert np.abs(g.sdf[near] - exact[near]).max() < 1e-6
    up = FmmSolver(FmmConfig(refine=2)).grid(w, DISC)  # the world's grid, upsampled
    assert up.shape == (151, 151) and np.allclose(up.sdf[::2, ::2], w.sdf, atol=1e-6)


def test_strict_bounds_keeps_barn_paths_inside() -> None:
    # BARN world 0's grid ends at x = 0.52 m, past its bound x = 0.5 m; these starts sit
    # within 0.03 m of the bound shrunk by the radius (x <= 0.3 m). The legacy descent clips
    # to the last node shrunk (0.32 m) and leaves the bounds; strict_bounds does not.
    from autopath_data.worlds.barn import BarnConfig, build_barn
    from autopath_data.worlds.collision import PathValidator

    w = build_barn(BarnConfig(), 0, 0.04)
    assert w.xs[-1] > w.bounds[2]
    s = np.array([[0.285, 4.993], [0.237, 5.973], [0.26, -0.061]])
    g = np.array([[-1.811, 8.067], [-0.628, 9.16], [-0.628, 9.16]])
    v = PathValidator(w, DISC)
    sm = SpeedModel()
    legacy = FmmSolver(FmmConfig(speed=sm, margin=0.02)).plan(w, s, g, DISC)
    assert any(not w.in_bounds(p, 0.2).all() for p in legacy.paths)
    for cfg in (FmmConfig(speed=sm, margin=0.02, strict_bounds=True), FmmConfig(**RECOMMENDED)):
        b = FmmSolver(cfg).plan(w, s, g, DISC)
        assert list(b.status) == [OK] * 3
        for q in range(3):
            assert w.in_bounds(b.paths[q], 0.2).all()
            assert v.validate(b.paths[q], s[q], g[q])[0]


def test_recommended_settings_near_optimal_in_clutter(cluttered: World) -> None:
    # Against the independent reference (8x, exact SDF): every path within 3 %, and
    # collision-free under fcl.
    from autopath_data.solvers.reference import Reference, ReferenceConfig
    from autopath_data.worlds.collision import PathValidator

    starts, goals = _lattice_queries(cluttered, 15, seed=4, min_dist=1.5)
    b = FmmSolver(FmmConfig(**RECOMMENDED)).plan(cluttered, starts, goals, DISC)
    ok = b.ok
    assert ok.sum() >= 20 and set(b.status[~ok]) <= {"unreachable"}
    ref = Reference(cluttered, DISC, ReferenceConfig(refine=8))
    idx = np.nonzero(ok)[0]
    ratio, _, _ = ref.ratio([b.paths[q] for q in idx], starts[idx], goals[idx])
    assert np.median(ratio) < 1.01 and ratio.max() < 1.03
    v = PathValidator(cluttered, DISC)
    assert all(v.validate(b.paths[q], starts[q], goals[q])[0] for q in idx)
