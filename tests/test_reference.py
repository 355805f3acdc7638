"""The optimality reference (solvers/reference.py) against hand-computed optima, and the
chain's reference time. Hand-computed: straight lines in empty space, tangent-arc-tangent
round a disc, constant speed along a wall, a straight line through a narrow gap."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopath_data.solvers.base import SpeedModel
from autopath_data.solvers.chain import SolverChain
from autopath_data.solvers.fmm import FmmConfig, FmmSolver
from autopath_data.solvers.reference import (
    Reference,
    ReferenceConfig,
    exact_grid,
    exact_path_metrics,
    tangent_arc_length,
)
from autopath_data.worlds.collision import PathValidator
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

DISC = Footprint(radius=0.2)


def test_tangent_arc_length_hand_computed() -> None:
    # Ends (-2, 0) and (2, 0) round the unit disc: two tangents of length sqrt(3) and the arc
    # between the tangent points, pi - 2 * acos(1/2) = pi / 3.
    assert tangent_arc_length((-2, 0), (2, 0), (0, 0), 1.0) == pytest.approx(
        2 * math.sqrt(3) + math.pi / 3, rel=1e-12
    )
    # A segment that clears the disc is its own shortest path.
    assert tangent_arc_length((-2, 1.5), (2, 1.5), (0, 0), 1.0) == pytest.approx(4.0)


def test_empty_world_is_distance_over_speed() -> None:
    w = World(bounds=(0, 0, 6, 6), resolution=0.04)
    ref = Reference(w, DISC, ReferenceConfig(speed=SpeedModel(v_max=1.5)))
    assert ref.resolution == pytest.approx(0.01)
    rng = np.random.default_rng(0)
    starts = rng.uniform(0.3, 5.7, (200, 2))
    goals = np.tile([[3.01, 2.93]], (200, 1))
    exact = np.linalg.norm(starts - goals, axis=1) / 1.5
    rel = ref.time(starts, goals) / exact - 1.0
    # Measured at 4x: -0.0001 .. +0.0053, median +0.0005 (the scheme overestimates slightly).
    assert np.abs(rel).max() < 0.008 and abs(np.median(rel)) < 0.002


def test_disc_obstacle_tangent_arc_tangent() -> None:
    # Uniform speed: the optimum is the shortest path for the robot centre round the disc of
    # radius R + r = 1.0 m.
    w = World(bounds=(0, 0, 6, 6), circles=np.array([[3.0, 3.0, 0.8]]), resolution=0.04)
    rng = np.random.default_rng(1)
    ang = rng.uniform(0.6 * np.pi, 1.4 * np.pi, 60)
    rad = rng.uniform(1.3, 2.6, 60)
    starts = np.c_[3 + rad * np.cos(ang), 3 + rad * np.sin(ang)]
    goals = np.tile([[4.9, 3.1]], (60, 1))
    exact = np.array(
        [tangent_arc_length(a, b, (3, 3), 1.0) for a, b in zip(starts, goals, strict=True)]
    )
    errs = {}
    for refine in (4, 8):
        ref = Reference(w, DISC, ReferenceConfig(speed=SpeedModel(uniform=True), refine=refine))
        errs[refine] = ref.time(starts, goals) / exact - 1.0
    # Measured: 4x within -0.0003 .. +0.0061, 8x within -0.0002 .. +0.0032 (converging).
    assert np.abs(errs[4]).max() < 0.01 and np.abs(errs[8]).max() < 0.005
    assert np.median(np.abs(errs[8])) < np.median(np.abs(errs[4]))


Y_GAP = 2.02  # midway between two rows of the 0.04 m grid


def _gap_world(clearance: float) -> World:
    """Two discs (R = 0.5) above and below the line y = Y_GAP leaving ``clearance`` for the
    0.2 m disc footprint at (2, Y_GAP) (the gap's narrowest point, on the medial ridge)."""
    c = 0.5 + 0.2 + clearance
    circles = np.array([[2.0, Y_GAP + c, 0.5], [2.0, Y_GAP - c, 0.5]])
    return World(bounds=(0, 0, 4, 4), circles=circles, resolution=0.04)


def test_narrow_gap_is_open_in_the_reference() -> None:
    # 12 mm of clearance on the ridge: the straight line is feasible and optimal (uniform
    # speed), so T_ref is its length. The world's 0.04 m grid underestimates the clearance on
    # the ridge (bilinear between nodes off the ridge).
    w = _gap_world(0.012)
    s, g = np.array([[0.6, Y_GAP]]), np.array([[3.4, Y_GAP]])
    ref = Reference(w, DISC, ReferenceConfig(speed=SpeedModel(uniform=True)))
    assert ref.time(s, g)[0] == pytest.approx(2.8, rel=0.01)
    ridge = np.array([[2.0, Y_GAP]])
    assert w.exact_signed_distance(ridge)[0] - 0.2 == pytest.approx(0.012)
    assert w.interpolate_sdf(ridge)[0] - 0.2 < 0.0  # the grid closes it


def test_exact_grid_is_exact_at_nodes() -> None:
    rng = np.random.default_rng(2)
    circles = np.c_[rng.uniform(0.5, 3.5, (8, 2)), rng.uniform(0.1, 0.3, 8)]
    boxes = np.array([[2.0, 2.0, 1.0, 0.2, 0.3]])
    w = World(bounds=(0, 0, 4, 4), circles=circles, boxes=boxes, resolution=0.04)
    g = exact_grid(w, 0.01, DISC, SpeedModel())
    jj, ii = np.nonzero(np.ones(g.shape, dtype=bool))
    pick = rng.choice(len(jj), 5000, replace=False)
    p = np.c_[g.xs[ii[pick]], g.ys[jj[pick]]]
    exact = w.exact_signed_distance(p)
    near = exact < 0.2 + 0.3  # where the speed model reads the distance
    assert np.abs(g.sdf[jj[pick], ii[pick]][near] - exact[near]).max() < 1e-6
    # Farther out the speed is saturated: the stored value is never below that distance.
    assert (g.sdf[jj[pick], ii[pick]][~near] >= 0.5 - 1e-6).all()


def test_exact_path_metrics_constant_speed_along_a_wall() -> None:
    # A straight path parallel to a long wall at 0.1 m clearance: S = v * 0.1 / d_max, so the
    # travel time is L * d_max / (v * 0.1); the clearance is 0.1 m.
    wall = np.array([[2.0, 1.0, 3.8, 0.2, 0.0]])  # top face at y = 1.1
    w = World(bounds=(0, 0, 4, 4), boxes=wall, resolution=0.04)
    sm = SpeedModel(v_max=1.2, d_min=0.02, d_max=0.3)
    path = np.array([[0.5, 1.4], [2.0, 1.4], [3.5, 1.4]])
    cost, length, clear = exact_path_metrics(w, DISC, [path], ReferenceConfig(speed=sm))
    assert length[0] == pytest.approx(3.0)
    assert cost[0] == pytest.approx(3.0 * 0.3 / (1.2 * 0.1), rel=1e-9)
    assert clear[0] == pytest.approx(0.1, abs=1e-9)


def test_exact_cost_on_a_ridge_below_the_grid_cost() -> None:
    # On the ridge of the gap the bilinear grid underestimates the clearance (slower speed,
    # higher cost); the exact cost is the analytic integral along the straight line.
    w = _gap_world(0.012)
    sm = SpeedModel()
    path = np.array([[1.5, Y_GAP], [2.5, Y_GAP]])
    cost, _, clear = exact_path_metrics(w, DISC, [path], ReferenceConfig(speed=sm, spacing=0.001))
    xs = np.linspace(1.5, 2.5, 200_001)
    d = np.hypot(xs - 2.0, 0.712) - 0.5 - 0.2
    analytic = np.trapezoid(1.0 / sm.speed_from_distance(d + 0.2, 0.2), xs)
    assert cost[0] == pytest.approx(analytic, rel=1e-4)
    assert clear[0] == pytest.approx(0.012, abs=1e-6)
    assert sm.path_cost(w, DISC, path, spacing=0.001) > cost[0]


def test_chain_reports_the_fmm_time_as_reference() -> None:
    # With the FMM on the 4x exact grid, margin 0, the chain's reference_time is that grid's
    # optimum; on the gap world the straight line (uniform speed) is both.
    w = _gap_world(0.05)
    fmm = FmmSolver(
        FmmConfig(
            speed=SpeedModel(uniform=True),
            refine=4,
            exact_sdf=True,
            strict_bounds=True,
            max_step=4.0,
        )
    )
    chain = SolverChain([fmm], PathValidator)
    s, g = np.array([[0.6, Y_GAP], [0.6, 0.6]]), np.array([[3.4, Y_GAP], [3.4, 3.4]])
    b = chain.plan(w, s, g, DISC)
    assert list(b.status) == ["ok", "ok"]
    ref = Reference(w, DISC, ReferenceConfig(speed=SpeedModel(uniform=True)))
    t = b.extra["reference_time"]
    assert t[0] == pytest.approx(2.8, rel=0.01)
    assert np.allclose(t, ref.time(s, g), rtol=0.005)
    assert b.extra["per_solver"][0]["rejected"] == {}
