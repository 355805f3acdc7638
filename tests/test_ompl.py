"""OmplSolver: straight lines in empty space, cluttered success rate, validity, unreachable."""

from __future__ import annotations

import numpy as np
import pytest

from autopath_data.errors import ConfigError
from autopath_data.solvers.base import OK, SpeedModel, path_length
from autopath_data.solvers.ompl_solver import OmplConfig, OmplSolver
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

DISC = Footprint(radius=0.2)


def test_empty_space_straight_after_simplify() -> None:
    w = World(bounds=(0, 0, 4, 4), resolution=0.05)
    v = 1.2
    s = OmplSolver(OmplConfig(iterations=5000, speed=SpeedModel(v_max=v)))
    starts = np.array([[0.5, 0.5], [3.5, 0.6]])
    goals = np.array([[3.3, 3.1], [0.6, 3.4]])
    b = s.plan(w, starts, goals, DISC)
    assert list(b.status) == [OK, OK]
    for q in range(2):
        d = np.linalg.norm(goals[q] - starts[q])
        assert np.array_equal(b.paths[q][0], starts[q]) and np.array_equal(b.paths[q][-1], goals[q])
        assert b.cost[q] == pytest.approx(d / v, rel=0.01)
        assert b.length[q] == pytest.approx(path_length(b.paths[q]))


def test_cluttered_solves_reachable_queries() -> None:
    rng = np.random.default_rng(5)
    circles = np.c_[rng.uniform(0.3, 4.7, (12, 2)), rng.uniform(0.1, 0.35, 12)]
    w = World(bounds=(0, 0, 5, 5), circles=circles, resolution=0.05)
    labels = DISC.free_components(w, margin=0.03)
    jj, ii = np.nonzero(labels == np.bincount(labels[labels > 0]).argmax())
    pts = np.c_[w.xs[ii], w.ys[jj]]
    pts = pts[w.in_bounds(pts, margin=0.25)]  # the whole disc inside the bounds
    pts = pts[rng.choice(len(pts), 40, replace=False)]
    starts, goals = pts[:20], pts[20:]
    b = OmplSolver(OmplConfig(iterations=5000)).plan(w, starts, goals, DISC)
    assert b.ok.mean() >= 0.99
    assert (b.min_clearance[b.ok] >= 0.0).all()  # SDF-based, margin 0.01 m in validity
    for q in np.nonzero(b.ok)[0]:
        dense = np.concatenate(
            [np.linspace(a, c, 50) for a, c in zip(b.paths[q][:-1], b.paths[q][1:], strict=True)]
        )
        assert (w.signed_distance(dense) >= 0.2).all()
    assert np.isfinite(b.cost[b.ok]).all() and (b.cost[b.ok] >= b.length[b.ok] - 1e-9).all()


def test_unreachable_and_timeout() -> None:
    wall = np.array([[2.0, 2.0, 0.2, 4.2, 0.0]])
    w = World(bounds=(0, 0, 4, 4), boxes=wall, resolution=0.05)
    starts = np.array([[1.95, 1.0], [0.8, 1.0]])
    goals = np.array([[3.2, 3.0], [3.2, 3.0]])
    b = OmplSolver(OmplConfig(iterations=50)).plan(w, starts, goals, DISC)
    assert b.status[0] == "unreachable" and "start not free" in b.reason[0]
    assert b.status[1] == "timeout" and "no exact solution" in b.reason[1]
    assert len(b.paths[1]) == 0 and np.isinf(b.cost[1])


def test_length_clearance_objective_and_bad_config() -> None:
    w = World(bounds=(0, 0, 4, 4), circles=np.array([[2.0, 2.0, 0.5]]), resolution=0.05)
    cfg = OmplConfig(planner="RRTstar", objective="length_clearance", iterations=300)
    b = OmplSolver(cfg).plan(w, np.array([[0.5, 2.0]]), np.array([[3.5, 2.0]]), DISC)
    assert b.status[0] == OK and b.length[0] > 3.0
    with pytest.raises(ConfigError, match="planner"):
        OmplConfig(planner="PRM")  # its roadmap thread deadlocks on the Python checker
    with pytest.raises(ConfigError, match="time_budget"):
        OmplConfig(time_budget=0.0)


@pytest.mark.parametrize("planner", ["RRTConnect", "RRT"])
def test_queries_are_reproducible_in_any_order(planner) -> None:
    """Each query reseeds OMPL from (seed, start, goal) and stops on an iteration count: the
    same query gives the same path whatever was planned before it in this process."""
    w = World(bounds=(0, 0, 4, 4), circles=np.array([[2.0, 2.0, 0.6]]), resolution=0.05)
    starts = np.array([[0.5, 0.5], [0.5, 3.5], [3.5, 0.6]])
    goals = np.array([[3.5, 3.5], [3.5, 0.5], [0.6, 3.4]])
    solver = OmplSolver(OmplConfig(planner=planner, iterations=1500))
    a = solver.plan(w, starts, goals, DISC)
    b = solver.plan(w, starts[::-1], goals[::-1], DISC)
    c = solver.plan(w, starts[1:2], goals[1:2], DISC)
    assert list(a.status) == [OK] * 3
    for q in range(3):
        assert np.array_equal(a.paths[q], b.paths[2 - q])
    assert np.array_equal(a.paths[1], c.paths[0])
    other = OmplSolver(OmplConfig(planner=planner, iterations=1500, seed=1))
    d = other.plan(w, starts, goals, DISC)
    assert any(not np.array_equal(a.paths[q], d.paths[q]) for q in range(3))


# ------------------------------------------------ travel-time optimisation (issue 13)
def test_optimisation_defaults_off() -> None:
    cfg = OmplConfig()
    assert (cfg.optimise, cfg.restarts, cfg.exact_validity) == (0, 1, False)
    with pytest.raises(ConfigError, match="restarts"):
        OmplConfig(restarts=0)


def test_relaxation_straightens_in_empty_space() -> None:
    from autopath_data.solvers.ompl_solver import exact_sdf_grid, relax_travel_time

    w = World(bounds=(0, 0, 4, 4), resolution=0.04)
    sm = SpeedModel(uniform=True)
    zigzag = np.array([[0.5, 0.5], [1.5, 2.5], [2.0, 0.8], [3.5, 3.5]])
    grid = exact_sdf_grid(w, 0.01, 0.5)
    a = relax_travel_time(grid, 0.2, sm, zigzag, 200)
    b = relax_travel_time(grid, 0.2, sm, zigzag, 200)
    assert np.array_equal(a, b)  # no randomness
    assert np.array_equal(a[0], zigzag[0]) and np.array_equal(a[-1], zigzag[-1])
    assert path_length(a) == pytest.approx(np.hypot(3.0, 3.0), rel=0.005)


def test_relaxation_leaves_the_slow_band_along_a_wall() -> None:
    # A path hugging a long wall at 0.02 m clearance (S = v d_min / d_max, 3 m in 45 s). Hand
    # bounds on the optimum: >= 3 m / v_max = 3 s; <= the path that rises straight to 0.3 m
    # clearance, runs at v_max and comes down: 3 s + 2 (d_max / v) ln(0.3 / 0.02) = 4.62 s.
    from autopath_data.solvers.ompl_solver import (
        exact_sdf_grid,
        exact_travel_time,
        relax_travel_time,
    )

    wall = np.array([[2.0, 1.0, 4.4, 0.2, 0.0]])  # top face at y = 1.1, beyond both ends
    w = World(bounds=(0, 0, 4, 3), boxes=wall, resolution=0.04)
    sm = SpeedModel()
    hug = np.array([[0.5, 1.32], [3.5, 1.32]])
    t0, c0 = exact_travel_time(w, 0.2, sm, hug)
    assert t0 == pytest.approx(45.0, rel=1e-6) and c0 == pytest.approx(0.02, abs=1e-9)
    relaxed = relax_travel_time(exact_sdf_grid(w, 0.01, 0.5), 0.2, sm, hug, 300)
    t1, c1 = exact_travel_time(w, 0.2, sm, relaxed)
    assert 3.0 <= t1 <= 3.0 + 2 * 0.3 * np.log(15.0)
    assert c1 >= 0.01 - 1e-9


def test_optimised_ompl_is_cheaper_valid_and_reproducible() -> None:
    from autopath_data.worlds.collision import PathValidator

    rng = np.random.default_rng(7)
    circles = np.c_[rng.uniform(0.5, 4.5, (10, 2)), rng.uniform(0.15, 0.35, 10)]
    w = World(bounds=(0, 0, 5, 5), circles=circles, resolution=0.04)
    labels = DISC.free_components(w, margin=0.03)
    jj, ii = np.nonzero(labels == np.bincount(labels[labels > 0]).argmax())
    pts = np.c_[w.xs[ii], w.ys[jj]]
    pts = pts[w.in_bounds(pts, margin=0.25)]
    pts = pts[rng.choice(len(pts), 12, replace=False)]
    starts, goals = pts[:6], pts[6:]
    plain = OmplSolver(OmplConfig(iterations=3000)).plan(w, starts, goals, DISC)
    cfg = OmplConfig(iterations=3000, optimise=100, restarts=2, exact_validity=True)
    opt = OmplSolver(cfg).plan(w, starts, goals, DISC)
    again = OmplSolver(cfg).plan(w, starts[::-1], goals[::-1], DISC)
    assert plain.ok.all() and opt.ok.all()
    assert (opt.cost <= plain.cost * 1.001).all() and opt.cost.sum() < 0.9 * plain.cost.sum()
    v = PathValidator(w, DISC)
    for q in range(6):
        assert v.validate(opt.paths[q], starts[q], goals[q])[0]
        assert np.array_equal(opt.paths[q], again.paths[5 - q])
