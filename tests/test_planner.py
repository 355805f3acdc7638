"""The online planner (autopath_data.planner): goals, canonical states, projection, the whole
cycle (rotation equivariance, a corridor, determinism, fallbacks), configs and the CLI.

A tiny Stage I prior is trained here in seconds (synthetic pairs, a 4-channel CNN)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fixtures import synthetic_worlds, train_tiny_prior

from autopath_data.canonical import CanonicalConfig, Lidar, sample_pairs
from autopath_data.errors import AutoPathError, ConfigError, DatasetError
from autopath_data.planner import Planner, PlannerConfig, RobotState
from autopath_data.planner import cli as plan_cli
from autopath_data.planner.bernstein import BernsteinBasis
from autopath_data.planner.config import PROFILES, CostConfig, OptimizerConfig, PlatformConfig
from autopath_data.planner.goals import (
    canonical_states,
    provisional_directions,
    spread_candidates,
)
from autopath_data.planner.priest import (
    ObstacleSet,
    Projection,
    Visibility,
    blind_sector_points,
    initial_conditions,
)
from autopath_data.planner.select import (
    back_off,
    braking,
    plan_deviation,
    retime_along,
    retrace_length,
)
from autopath_data.worlds.world import World

BOUNDS = (-6.0, -6.0, 6.0, 6.0)
LIDAR = Lidar()


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    """A tiny prior's checkpoint (trained for 30 steps on synthetic pairs, ~2 s)."""
    return train_tiny_prior(tmp_path_factory.mktemp("prior"))


def _scan(world: World, pose) -> np.ndarray:
    return LIDAR.scan(world, np.asarray(pose, dtype=np.float64)[None])[0]


def _rotate_world(world: World, angle: float) -> World:
    c, s = math.cos(angle), math.sin(angle)
    R = np.array([[c, -s], [s, c]])
    circles = world.circles.copy()
    circles[:, :2] = circles[:, :2] @ R.T
    boxes = world.boxes.copy()
    boxes[:, :2] = boxes[:, :2] @ R.T
    boxes[:, 4] += angle
    return World(world.bounds, circles=circles, boxes=boxes)


SCENE = World(
    BOUNDS,
    circles=[[1.6, 0.3, 0.3], [0.8, -1.3, 0.25], [-1.5, 1.0, 0.4], [2.5, -0.9, 0.3]],
    boxes=[[1.2, 1.6, 1.0, 0.3, 0.4], [-0.5, -2.5, 2.0, 0.3, -0.2], [3.4, 0.8, 0.3, 1.5, 0.0]],
)


# ------------------------------------------------------------------------------ goals
def test_candidates_spread_over_goals_and_the_nominal_direction_comes_first():
    counts = spread_candidates(110, 20)
    assert counts.sum() == 110 and sorted(set(counts.tolist())) == [5, 6]
    # the nominal goal (0) and its 9 nearest neighbours in angle draw 6
    assert set(np.flatnonzero(counts == 6).tolist()) == {0, 1, 2, 3, 4, 5, 16, 17, 18, 19}
    assert spread_candidates(110, 1).tolist() == [110]
    psi = provisional_directions(0.3, 20)
    assert psi[0] == pytest.approx(0.3)
    assert np.allclose(np.diff(np.unwrap(psi)), 2 * math.pi / 20)


def test_canonical_states_are_the_datasets_own_sdf():
    """The planner's K canonical SDFs equal the stored pairs' (same rasterisation, EDT and
    codec), for the pose, goal direction and LiDAR of each pair."""
    world = synthetic_worlds(1, seed=4)[0]
    cfg = CanonicalConfig(poses_per_path=6)
    path = np.stack([np.linspace(0.4, 3.6, 60), np.linspace(0.5, 3.4, 60)], -1)
    pairs, _ = sample_pairs(world, path, np.random.default_rng(0), cfg)
    assert len(pairs["sdf"]) >= 3
    for k in range(len(pairs["sdf"])):
        pose = pairs["pose"][k].astype(np.float64)
        pts = LIDAR.points(_scan(world, pose)[None])[0].astype(np.float64)
        psi = float(pairs["frame_yaw"][k]) - pose[2]
        mine = canonical_states(pts, np.array([psi, psi + 1.0]), cfg)
        stored = cfg.codec.decode(pairs["sdf"][k])
        assert np.abs(mine[0] - stored).max() < 1e-6


def test_canonical_sdf_is_the_exact_clipped_edt():
    """The canonical SDF (whose EDTs stop at the clip range) equals scipy's exact EDT of the
    same occupancy, clipped: free cells the distance to the nearest occupied centre, occupied
    ones minus the distance to the nearest free centre (blobs with inner cells, sparse points
    far apart so that rows read hi), for two codec ranges."""
    from dataclasses import replace

    from scipy.ndimage import distance_transform_edt

    from autopath_data.canonical import SdfCodec, canonical_sdf

    rng = np.random.default_rng(7)
    for codec in (SdfCodec(), SdfCodec(lo=-2.0, hi=0.5, quantum=0.01)):
        cfg = replace(CanonicalConfig(), codec=codec)
        ny, nx = cfg.grid
        xs, ys = cfg.cell_centres()
        for k in range(6):
            occ = np.zeros((ny, nx), bool)
            if k % 2:  # blobs: occupied cells with no free neighbour
                for _ in range(3):
                    j, i = rng.integers(0, ny - 12), rng.integers(0, nx - 12)
                    occ[j : j + rng.integers(3, 12), i : i + rng.integers(3, 12)] = True
            occ.flat[rng.choice(occ.size, 4 + 30 * (k % 3), replace=False)] = True
            jj, ii = np.nonzero(occ)
            pts = np.stack([xs[ii], ys[jj]], -1)[None]  # cell centres in F_s (psi = 0)
            d = canonical_sdf(pts, np.zeros(1), cfg)[0]
            exact = np.where(occ, -distance_transform_edt(occ), distance_transform_edt(~occ))
            exact = np.clip(cfg.cell * exact, codec.lo, codec.hi).astype(np.float32)
            assert np.array_equal(d, exact)


# ------------------------------------------------------------------------- projection
def _visible_scene(world: World):
    ranges = _scan(world, [0.0, 0.0, 0.0])
    pts = LIDAR.points(ranges[None])[0].astype(np.float64)
    vis = Visibility(ranges, 270.0, 0.25, 30.0, 10.0, 0.6)
    return pts[np.isfinite(pts).all(1)], vis


@pytest.mark.parametrize(
    "world",
    [
        World(BOUNDS, circles=[[1.2, 0.1, 0.2]]),  # a disc across the seeds
        World(BOUNDS, boxes=[[1.5, 0.6, 4.0, 0.1, 0.0], [1.5, -0.6, 4.0, 0.1, 0.0]]),  # corridor
        World(BOUNDS, boxes=[[1.5, -1.0, 0.1, 1.6, 0.0], [1.5, 1.3, 0.1, 1.4, 0.0]]),  # a gap
    ],
)
def test_projection_brings_violations_below_tolerance(world):
    """Seeds that cross the inflated scan points and exceed v_max (0.6 m/s against 0.5) are
    projected, in the default 13 steps, to trajectories within every tolerance; the initial
    state is met exactly."""
    basis = BernsteinBasis()
    plat, opt = PlatformConfig(), OptimizerConfig()
    pts, vis = _visible_scene(world)
    obs = ObstacleSet(pts, plat.inflation, opt.voxel, opt.obstacle_range)
    t = basis.times
    seeds = [np.stack([v * t, a * np.sin(np.pi * t / 4)], -1) for v in (0.4, 0.6) for a in (0, 0.4)]
    cb = np.stack([basis.fit(s) for s in seeds], 1)
    before = Projection(basis, plat, opt).run(cb, initial_conditions(0.3, 0.0), obs, 0, vis)
    assert before.push.max() > opt.obstacle_tol and before.speed_excess.max() > 0.05
    res = Projection(basis, plat, opt).run(cb, initial_conditions(0.3, 0.0), obs, 13, vis)
    assert (res.push <= opt.obstacle_tol).all()
    assert (res.speed_excess <= opt.speed_tol).all()
    assert (res.accel_excess <= opt.accel_tol).all()
    assert np.allclose(res.pos[0], 0.0, atol=1e-9)
    assert np.allclose(res.vel[0], [0.3, 0.0], atol=1e-9)
    m, _, _ = obs.query(res.pos[1:].reshape(-1, 2))
    assert m.min() >= 1.0 - opt.obstacle_tol / min(plat.inflation)


def test_obstacle_targets_lie_on_the_inflated_ellipse():
    """A point inside one inflated scan point (semi-axes 0.4 x 0.2) moves onto that ellipse
    along the ray from the scan point: ((x - ox) / a)^2 + ((y - oy) / b)^2 = 1."""
    obs = ObstacleSet(np.array([[1.0, 0.5]]), (0.4, 0.2), 0.0, 5.0)
    q = np.array([[1.1, 0.55], [0.9, 0.45], [2.0, 2.0]])
    m, tgt, d = obs.query(q, reach=3.0)
    assert m[0] == pytest.approx(math.hypot(0.1 / 0.4, 0.05 / 0.2))
    for k in (0, 1):
        u = (tgt[k] - [1.0, 0.5]) / [0.4, 0.2]
        assert np.hypot(*u) == pytest.approx(1.0)
        assert np.cross(tgt[k] - [1.0, 0.5], q[k] - [1.0, 0.5]) == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(tgt[2], q[2]) and d[2] == pytest.approx(math.hypot(1.0, 1.5))


def _brute_metric(q: np.ndarray, pts: np.ndarray, a: float, b: float):
    """(metric [M], index [M]) of the nearest scan point in the ellipse metric, first on ties."""
    m2 = ((q[:, None, 0] - pts[None, :, 0]) / a) ** 2 + ((q[:, None, 1] - pts[None, :, 1]) / b) ** 2
    return np.sqrt(m2.min(1)), m2.argmin(1)


def test_ellipse_lists_give_the_exact_metric_below_their_limit():
    """ObstacleSet.metric_below (the fine-cell ellipse lists) equals a brute-force nearest
    point in the ellipse metric wherever that is below the limit, and reads the fill value
    elsewhere; random clustered points, semi-axes 0.4 x 0.2, queries on points, near them,
    far away and NaN."""
    rng = np.random.default_rng(3)
    pts = np.concatenate([rng.uniform(-3, 3, (150, 2)), 1.0 + 0.05 * rng.standard_normal((50, 2))])
    obs = ObstacleSet(pts, (0.4, 0.2), 0.0, 5.0)
    q = np.concatenate([rng.uniform(-4, 4, (3000, 2)), pts[:20], pts[:40] + 0.01,
                        [[np.nan, 0.0], [9.0, 9.0]]])  # fmt: skip
    ref, _ = _brute_metric(q, obs.points, 0.4, 0.2)
    for limit, fill in ((1.0, 1.0), (2.3, np.inf)):
        got = obs.metric_below(q, limit, fill)
        below = ref < limit  # False for NaN
        assert below.sum() > 300
        assert np.allclose(got[below], ref[below], rtol=0, atol=1e-12)
        assert np.all(got[~below] == fill)


def test_projection_targets_are_pull_then_the_nearest_ellipse_then_clipping():
    """The fused target kernel equals its parts done one after the other with the plain
    numpy / bucket-search code: unseen points pulled back along their bearing (numpy
    arctan2 beams), then moved onto the ellipse of the nearest scan point (ObstacleSet.query),
    the first point kept, velocities and accelerations clipped to their norm bounds."""
    basis, plat, opt = BernsteinBasis(), PlatformConfig(), OptimizerConfig()
    pts, vis = _visible_scene(SCENE)
    obs = ObstacleSet(pts, plat.inflation, opt.voxel, opt.obstacle_range)
    proj = Projection(basis, plat, opt)
    rng = np.random.default_rng(1)
    N, C = basis.points, 40
    pva = rng.uniform(-3, 3, (3 * N, 2, C))
    pva[N:] *= 0.5  # speeds and accelerations around the bounds
    z = proj.targets(pva, obs, vis)
    pos = np.transpose(pva[1:N], (0, 2, 1)).reshape(-1, 2)
    b = np.arctan2(pos[:, 1], pos[:, 0])
    k = np.floor((b - vis.ang0) / vis.res).astype(np.int64)
    inside = (k >= 0) & (k < len(vis.r_vis))
    lim = np.where(inside, vis.r_vis[np.clip(k, 0, len(vis.r_vis) - 1)], vis.blind_range)
    r = np.hypot(pos[:, 0], pos[:, 1])
    f = np.where(r > lim, np.maximum(lim - proj.pull_margin, 0.0) / r, 1.0)
    _, want, _ = obs.query(pos * f[:, None], distance=False)
    got = np.transpose(z[1:N], (0, 2, 1)).reshape(-1, 2)
    assert (r > lim).sum() > 100 and not np.allclose(want, pos)
    assert np.allclose(got, want, rtol=0, atol=1e-12)
    assert np.array_equal(z[0], pva[0])
    for blk, bound in ((1, plat.v_max), (2, plat.a_max)):
        v = pva[blk * N : (blk + 1) * N]
        n = np.hypot(v[:, 0], v[:, 1])[:, None]
        assert np.allclose(z[blk * N : (blk + 1) * N], v * np.minimum(1.0, bound / n), atol=1e-15)


def test_unseen_beams_match_arctan2_at_the_beam_edges():
    """Visibility.unseen (a polynomial atan2 with an exact fallback near beam edges) picks the
    beam floor((arctan2(y, x) - ang0) / res) for points exactly on, and 1e-9 rad around, the
    edges, and for random points, with the ranges alternating across beams."""
    ranges = np.where(np.arange(1080) % 2 == 0, 1.0, 3.0)
    vis = Visibility(ranges, 270.0, 0.25, 30.0, 0.0, 0.6)
    edges = vis.ang0 + vis.res * np.arange(1081)
    ang = np.concatenate([edges, edges + 1e-9, edges - 1e-9,
                          np.random.default_rng(0).uniform(-np.pi, np.pi, 5000)])  # fmt: skip
    q = 2.0 * np.stack([np.cos(ang), np.sin(ang)], -1)
    k = np.floor((np.arctan2(q[:, 1], q[:, 0]) - vis.ang0) / vis.res).astype(np.int64)
    lim = np.where((k >= 0) & (k < 1080), vis.r_vis[np.clip(k, 0, 1079)], 0.6)
    assert np.array_equal(vis.unseen(q), 2.0 > lim)


def test_blind_sector_arc_and_braking():
    arc = blind_sector_points(270.0, 0.6, 0.05)
    bearing = np.degrees(np.arctan2(arc[:, 1], arc[:, 0]))
    assert np.allclose(np.hypot(arc[:, 0], arc[:, 1]), 0.6)
    assert (np.abs(bearing) >= 135.0 - 1e-9).all() and len(arc) > 10
    assert len(blind_sector_points(360.0, 0.6, 0.05)) == 0
    t = np.linspace(0, 4, 50)
    p, v = braking(t, np.array([0.4, 0.0]), 1.0)  # stops after 0.4 s, 0.08 m
    assert np.allclose(p[-1], [0.08, 0.0]) and np.allclose(v[-1], 0.0)
    assert (np.diff(p[:, 0]) >= -1e-15).all()


def test_back_off_profile_and_the_room_behind_by_hand():
    """From a standstill at 1 m/s^2 towards -0.3 m/s: -0.3 m/s after 0.3 s, 0.045 m back;
    then 0.3 m/s, 0.255 m back at 1 s; it stands still 1 m back (slowing from 0.3 m/s takes
    the last 0.045 m). From 0.4 m/s forwards it first brakes 0.08 m ahead. The room behind:
    a straight 1 m trail gives 1 m (plus the tolerance's step), limited by ``limit``; a trail
    that came in at 90 deg gives only the tolerance."""
    t = np.array([0.0, 0.3, 1.0, 4.0])
    p, v = back_off(t, 0.0, 1.0, 0.3, 1.0, dt=0.001)
    assert np.allclose(p[:, 1], 0.0) and np.allclose(v[:, 1], 0.0)
    np.testing.assert_allclose(p[:, 0], [0.0, -0.045, -0.255, -1.0], atol=2e-3)
    np.testing.assert_allclose(v[:, 0], [0.0, -0.3, -0.3, 0.0], atol=2e-3)
    p, v = back_off(np.linspace(0, 4, 401), 0.4, 1.0, 0.3, 0.5, dt=0.001)
    assert p[:, 0].max() == pytest.approx(0.08, abs=2e-3) and p[-1, 0] == pytest.approx(
        -0.5, abs=2e-3
    )
    straight = np.stack([np.linspace(-1.0, 0.0, 11), np.zeros(11)], 1)
    assert retrace_length(straight, 2.0, 0.02) == pytest.approx(1.02, abs=0.011)
    assert retrace_length(straight, 0.4, 0.02) == pytest.approx(0.4)
    side = np.stack([np.zeros(11), np.linspace(-1.0, 0.0, 11)], 1)
    assert retrace_length(side, 2.0, 0.02) == pytest.approx(0.02, abs=1e-9)
    assert retrace_length(straight[-1:], 2.0, 0.02) == 0.0  # no trail yet


# -------------------------------------------------------------------------- the cycle
def test_rotating_world_robot_and_goal_rotates_the_plan(ckpt):
    """Same seed, the whole scene rotated by 0.7 rad about the origin: the plan (trajectory,
    goals, candidates) is the rotated plan."""
    angle = 0.7
    R = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    pose, goal = np.array([0.2, -0.1, 0.4]), np.array([3.0, 0.9])
    rpose = np.array([*(R @ pose[:2]), pose[2] + angle])
    a = Planner.from_checkpoint(ckpt).plan(_scan(SCENE, pose), RobotState(*pose, v=0.2), goal, 5)
    rot = _rotate_world(SCENE, angle)
    b = Planner.from_checkpoint(ckpt).plan(
        _scan(rot, rpose), RobotState(*rpose, v=0.2), R @ goal, seed=5
    )
    assert a.feasible and b.feasible and a.chosen == b.chosen
    for name in ("positions", "goals", "candidates", "refined"):
        assert np.abs(getattr(a, name) @ R.T - getattr(b, name)).max() < 1e-6, name
    assert np.abs(a.velocities @ R.T - b.velocities).max() < 1e-6


@pytest.mark.parametrize("method", ["autopath", "bern-samp", "ng-only"])
def test_a_corridor_gives_a_feasible_trajectory_through_it(ckpt, method):
    """A 1.2 m wide, 8 m long corridor along x, the goal 3 m ahead: the chosen trajectory is
    feasible, within the limits, collision-free against the world and moves down the
    corridor."""
    world = World(BOUNDS, boxes=[[1.0, 0.6, 8.0, 0.1, 0.0], [1.0, -0.6, 8.0, 0.1, 0.0]])
    pose = np.array([-2.0, 0.0, 0.0])
    cfg = PlannerConfig(method=method)
    pl = Planner(None, cfg) if method == "bern-samp" else Planner.from_checkpoint(ckpt, cfg)
    res = pl.plan(_scan(world, pose), RobotState(*pose, v=0.3), np.array([1.0, 0.0]))
    assert res.feasible and res.fallback is None
    assert world.signed_distance(res.positions).min() > cfg.platform.footprint_radius
    assert np.hypot(*res.velocities.T).max() <= cfg.platform.v_max + cfg.optimizer.speed_tol
    assert res.positions[-1, 0] - pose[0] > 0.5
    assert res.clearance > 0 and np.isfinite(res.cost)


@pytest.mark.parametrize("method", ["autopath", "bern-samp"])
def test_a_robot_inside_its_margin_escapes_without_coming_closer(ckpt, method):
    """The robot 0.025 m inside its inflation (0.2 m disc + margin) from a wall, beyond the
    0.02 m tolerance, driving along it: with the fixed tolerance nothing is feasible; with
    ``escape`` the chosen trajectory never comes closer than the robot is and is back
    within the tolerance after ``escape_time``."""
    world = World(BOUNDS, boxes=[[1.0, 0.6, 8.0, 0.1, 0.0], [1.0, -0.6, 8.0, 0.1, 0.0]])
    margin = PlannerConfig().platform.margin
    pose = np.array([-2.0, 0.55 - (0.2 + margin - 0.025), 0.0])
    st, goal = RobotState(*pose, v=0.2), np.array([1.0, 0.0])
    res = {}
    for escape in (False, True):
        cfg = PlannerConfig.from_dict({"method": method, "optimizer": {"escape": escape}})
        pl = Planner(None, cfg) if method == "bern-samp" else Planner.from_checkpoint(ckpt, cfg)
        res[escape] = pl.plan(_scan(world, pose), st, goal)
    assert not res[False].feasible and res[False].fallback == "stop"
    r = res[True]
    assert r.feasible and r.fallback is None
    sdf = world.signed_distance(r.positions) - 0.2
    start = float(world.signed_distance(pose[None, :2])[0]) - 0.2
    assert start == pytest.approx(margin - 0.025)
    assert sdf.min() >= start - 1e-3  # never closer (scan points sample the wall's surface)
    late = r.times >= r.times[0] + cfg.optimizer.escape_time - 1e-9
    assert sdf[late].min() >= margin - 0.02 - 1e-3  # margin minus the tolerance


def test_seeds_timed_at_the_nominal_speed_give_trajectories_near_it():
    """An empty world, the goal 3 m ahead: Bern-Samp's ~3 m seeds timed over the whole 4 s
    horizon (the paper's t_i = T s_i / S) ask 0.75 m/s of a 0.5 m/s robot, and the refined
    trajectory covers far less than the speed limit allows; timed at ``v_nominal`` (0.45 m/s,
    default) it covers at least 90 % of ``v_nominal * T`` = 1.8 m."""
    world = World(BOUNDS)
    ranges = _scan(world, [0.0, 0.0, 0.0])
    run = {}
    for timing in ("horizon", "nominal"):
        cfg = PlannerConfig.from_dict({"method": "bern-samp", "seed_timing": timing})
        res = Planner(None, cfg).plan(ranges, RobotState(0.0, 0.0, 0.0, v=0.3), np.array([3.0, 0]))
        assert res.feasible
        run[timing] = np.hypot(*np.diff(res.positions, axis=0).T).sum()
    v_nom, horizon = PlannerConfig().platform.v_nominal, PlannerConfig().horizon
    assert run["nominal"] >= 0.9 * v_nom * horizon
    assert run["horizon"] < 0.8 * v_nom * horizon


def test_retime_along_a_line_and_an_arc_by_hand():
    """A straight plan at 0.2 m/s, 0.8 m long, retimed from 0.2 m/s towards 0.45 m/s at
    a_max = 1: s(t) = 0.2 t + t^2 / 2 up to 0.45 m/s at 0.25 s, then 0.45 t - 0.03125, braking
    at 1 m/s^2 to stand at 0.8 m. On a 0.2 m arc with a_max = 0.5 the steady speed is
    sqrt(a_max R) = 0.316 m/s, and the points stay on the arc."""
    t = np.linspace(0.0, 4.0, 50)
    p, v = retime_along(np.stack([0.2 * t, 0 * t], 1), t, 0.2, 0.45, 1.0)
    t_brake = (0.8 - 0.45**2 / 2 + 0.03125) / 0.45  # where the braking starts
    tb = np.minimum(t - t_brake, 0.45)
    s = np.where(
        t < 0.25,
        0.2 * t + t**2 / 2,
        np.where(t < t_brake, 0.45 * t - 0.03125, 0.45 * t_brake - 0.03125 + 0.45 * tb - tb**2 / 2),
    )
    assert np.abs(p[:, 0] - s).max() < 3e-3 and np.abs(p[:, 1]).max() == 0.0
    ds = np.where(t < 0.25, 0.2 + t, np.where(t < t_brake, 0.45, 0.45 - tb))
    assert np.abs(np.hypot(*v.T) - ds).max() < 0.01
    R, a_max = 0.2, 0.5
    th = np.linspace(0.0, 1.5 * np.pi, 50)
    arc = np.stack([R * np.sin(th), R * (1 - np.cos(th))], 1)
    p, v = retime_along(arc, t, 0.0, 0.45, a_max)
    assert np.abs(np.hypot(p[:, 0], p[:, 1] - R) - R).max() < 1e-3
    speed = np.hypot(*v.T)
    assert speed.max() == pytest.approx(math.sqrt(a_max * R), rel=0.05)
    acc = np.gradient(v, t, axis=0)
    assert np.hypot(*acc.T).max() <= a_max * 1.1
    assert retime_along(np.zeros((50, 2)), t, 0.0, 0.45, 1.0) is None


def test_retiming_drives_a_slow_plan_at_the_nominal_speed_and_keeps_it_feasible():
    """The paper's seed timing gives Bern-Samp slow trajectories in a corridor; with
    ``retime`` the chosen one is driven along the same path as fast as v_nominal and a_max
    allow (its wiggles slow it): farther in the first second, on the same polyline, within
    the limits, clear of the walls. The refinement itself is unchanged."""
    world = World(BOUNDS, boxes=[[1.0, 0.6, 8.0, 0.1, 0.0], [1.0, -0.6, 8.0, 0.1, 0.0]])
    pose = np.array([-2.0, 0.0, 0.0])
    ranges = _scan(world, pose)
    res = {}
    for retime in (False, True):
        cfg = PlannerConfig.from_dict(
            {"method": "bern-samp", "seed_timing": "horizon", "retime": retime}
        )
        res[retime] = Planner(None, cfg).plan(ranges, RobotState(*pose, v=0.3), np.array([1.0, 0]))
    a, b = res[False], res[True]
    assert a.feasible and b.feasible and not a.retimed and b.retimed
    assert np.array_equal(a.refined, b.refined) and a.chosen == b.chosen
    first = a.times <= 1.0 + 1e-9
    run = [np.hypot(*np.diff(r.positions[first], axis=0).T).sum() for r in (a, b)]
    assert run[1] > run[0] + 0.05, run
    # the same path: every retimed point on the chosen trajectory's polyline
    q, d = a.positions[:-1], np.diff(a.positions, axis=0)
    u = np.clip((((b.positions[:, None] - q[None]) * d[None]).sum(2)) / (d**2).sum(1), 0, 1)
    off = np.hypot(*(b.positions[:, None] - q[None] - u[..., None] * d[None]).transpose(2, 0, 1))
    assert off.min(1).max() < 1e-6
    plat = cfg.platform
    assert world.signed_distance(b.positions).min() > plat.footprint_radius
    assert np.hypot(*b.velocities.T).max() <= plat.v_max + cfg.optimizer.speed_tol
    acc = np.gradient(b.velocities, b.times, axis=0)
    assert np.hypot(*acc.T).max() <= plat.a_max + cfg.optimizer.accel_tol


def test_mean_method_follows_the_prior_mean_at_the_nominal_speed(ckpt):
    world = World(BOUNDS, boxes=[[1.0, 0.9, 8.0, 0.1, 0.0], [1.0, -0.9, 8.0, 0.1, 0.0]])
    pose = np.array([-2.0, 0.0, 0.0])
    res = Planner.from_checkpoint(ckpt, PlannerConfig(method="mean")).plan(
        _scan(world, pose), RobotState(*pose), np.array([1.0, 0.0])
    )
    assert res.candidates.shape[0] == 1 and res.goals.shape == (1, 2)
    step = np.hypot(*np.diff(res.positions, axis=0).T)
    dt = res.times[1] - res.times[0]
    assert step.max() <= 0.45 * dt + 1e-9  # v_nominal
    assert res.a_latent is not None and res.a_latent.shape == (12,)


def test_results_are_deterministic_for_a_seed(ckpt):
    pose, goal = np.array([0.0, 0.0, 0.2]), np.array([2.5, 1.0])
    ranges = _scan(SCENE, pose)
    runs = []
    for _ in range(2):
        pl = Planner.from_checkpoint(ckpt)
        runs.append([pl.plan(ranges, RobotState(*pose), goal) for _ in range(2)])
    for a, b in zip(runs[0], runs[1], strict=True):
        assert np.array_equal(a.positions, b.positions) and np.array_equal(a.refined, b.refined)
    assert not np.array_equal(runs[0][0].candidates, runs[0][1].candidates)  # cycle 0 != 1
    pl = Planner.from_checkpoint(ckpt)
    again = pl.plan(ranges, RobotState(*pose), goal, seed=0)
    assert np.array_equal(again.positions, runs[0][0].positions)  # cycle 0 = seed 0
    pl.reset()
    assert np.array_equal(pl.plan(ranges, RobotState(*pose), goal).positions, again.positions)


def test_plan_deviation_reads_the_last_plan_at_the_same_absolute_times():
    """Hand-computed: the last plan drives along x at 0.5 m/s over 4 s (50 points), 0.1 s ago."""
    t = np.linspace(0.0, 4.0, 50)
    last = np.stack([0.5 * t, np.zeros(50)], -1)
    same = np.stack([0.5 * np.minimum(t + 0.1, 4.0), np.zeros(50)], -1)  # held at its end
    beside = same + [0.0, 0.3]
    # the old plan again: 0.05 m behind at points 1-47, then 0.5 x (4 - t_48) = 0.5 x 4 / 49
    # at point 48 (its time + 0.1 s is past the end, held) and 0 at the last point
    d = plan_deviation(np.stack([same, beside, last], 1), t, last, 0.1)
    assert np.allclose(d, [0.0, 0.3, (47 * 0.05 + 0.5 * 4 / 49) / 49], atol=1e-12)
    assert np.array_equal(plan_deviation(np.stack([same], 1), t, None, 0.1), [0.0])


def test_consistency_keeps_the_next_cycle_near_the_last_plan(ckpt):
    """Open space; the goal turns 90 deg between two cycles 0.1 s apart. With the consistency
    term the second plan stays nearer the first; without a last plan (the first cycle, and
    after reset) the term changes nothing."""
    ranges = _scan(World(BOUNDS), [0.0, 0.0, 0.0])
    st = RobotState(0.0, 0.0, 0.0, v=0.3)
    t = np.linspace(0.0, 4.0, 50)
    devs, firsts = [], []
    for w in (0.0, 50.0):
        pl = Planner.from_checkpoint(ckpt, PlannerConfig(cost=CostConfig(consistency=w)))
        for _ in range(2):  # the second pass: after reset() the last plan is forgotten
            pl.reset()
            a = pl.plan(ranges, st, np.array([2.5, 0.0]), t=0.0)
            b = pl.plan(ranges, st, np.array([0.0, 2.5]), t=0.1)
            firsts.append(a.positions)
        assert a.feasible and b.feasible
        devs.append(float(plan_deviation(b.positions[:, None], t, a.positions, 0.1)[0]))
    assert all(np.array_equal(f, firsts[0]) for f in firsts)
    assert devs[1] < 0.5 * devs[0], devs


def test_boxed_in_robot_falls_back_to_braking(ckpt):
    """A ring of obstacles 0.22 m around the robot (inside its 0.25 m inflation): no feasible
    trajectory; "stop" brakes
    along the current velocity, "least_violating" returns a refined candidate."""
    ang = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    ring = np.stack([0.32 * np.cos(ang), 0.32 * np.sin(ang), np.full(24, 0.1)], -1)
    world = World(BOUNDS, circles=ring)
    ranges = _scan(world, [0.0, 0.0, 0.0])
    st = RobotState(0.0, 0.0, 0.0, v=0.3)
    res = Planner.from_checkpoint(ckpt).plan(ranges, st, np.array([2.0, 0.0]))
    assert not res.feasible and res.fallback == "stop" and res.a_latent is None
    assert np.allclose(res.positions[-1], [0.045, 0.0]) and np.allclose(res.velocities[-1], 0)
    cfg = PlannerConfig(on_infeasible="least_violating")
    lv = Planner.from_checkpoint(ckpt, cfg).plan(ranges, st, np.array([2.0, 0.0]))
    assert not lv.feasible and lv.fallback == "least_violating"
    assert any(np.allclose(lv.positions, r) for r in lv.refined)


# ---------------------------------------------------------------------------- configs
def test_config_from_toml_profiles_and_one_line_errors(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('method = "ng-only"\nprofile = "quadruped"\n[platform]\nv_max = 0.9\n'
                 "[optimizer]\ninner = 7\n")  # fmt: skip
    cfg = PlannerConfig.from_toml(f)
    assert cfg.method == "ng-only" and cfg.optimizer.inner == 7 and cfg.effective_goals == 1
    assert cfg.platform.v_max == 0.9
    assert cfg.platform.semi_axes == PROFILES["quadruped"].semi_axes  # the profile's, merged
    assert PlannerConfig(profile="quadruped").platform == PROFILES["quadruped"]
    bad = [
        ({"optimizer": {"inner": 0}}, "optimizer.inner"),
        ({"optimizer": {"elites": 200}}, "optimizer.elites"),
        ({"method": "rrt"}, "method"),
        ({"profile": "drone"}, "profile"),
        ({"platform": {"v_nominal": 2.0}}, "platform.v_nominal"),
        ({"cost": {"goal": -1}}, "cost.goal"),
        ({"bogus": 1}, "bogus"),
        ({"horizon": float("nan")}, "horizon"),
    ]
    for table, field in bad:
        with pytest.raises(ConfigError) as e:
            PlannerConfig.from_dict(table)
        assert e.value.field == field and "\n" not in str(e.value)
    f.write_text("method = [")
    with pytest.raises(ConfigError, match="not valid TOML"):
        PlannerConfig.from_toml(f)
    with pytest.raises(ConfigError, match="cannot read"):
        PlannerConfig.from_toml(tmp_path / "missing.toml")


def test_bad_inputs_and_checkpoints_are_one_line_errors(tmp_path, ckpt):
    with pytest.raises(ConfigError, match="needs a prior"):
        Planner(None, PlannerConfig())
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    for path in (junk, tmp_path / "none.pt"):
        with pytest.raises(DatasetError) as e:
            Planner.from_checkpoint(path)
        assert "\n" not in str(e.value)
    n4 = PlannerConfig.from_dict({"canonical": {"action": {"n": 4}}})
    with pytest.raises(ConfigError, match="canonical.action.n"):
        Planner.from_checkpoint(ckpt, n4)
    pl = Planner(None, PlannerConfig(method="bern-samp"))
    with pytest.raises(ConfigError, match="ranges"):
        pl.plan(np.ones(10), RobotState(0, 0, 0), np.array([1.0, 0.0]))
    with pytest.raises(ConfigError, match="goal"):
        pl.plan(np.ones(1080), RobotState(0, 0, 0), np.array([np.nan, 0.0]))
    with pytest.raises(AutoPathError, match="state.v"):
        RobotState(0, 0, 0, v=float("inf"))


# -------------------------------------------------------------------------------- CLI
def test_cli_show_and_bench(tmp_path, ckpt, capsys):
    out = tmp_path / "plan.png"
    args = ["show", "--ckpt", str(ckpt), "--world", "random_dense", "--seed", "1",
            "--pose", "5,5,0", "--goal", "7,5", "--out", str(out), "--json"]  # fmt: skip
    assert plan_cli.main(args) == 0
    import json

    rep = json.loads(capsys.readouterr().out)
    assert out.stat().st_size > 10_000 and rep["method"] == "autopath"
    assert set(rep["timings_ms"]) >= {"canonical", "prior", "optimise", "total"}
    args = ["bench", "--world", "random_dense", "--method", "bern-samp", "--cycles", "2",
            "--warmup", "0", "--json"]  # fmt: skip
    assert plan_cli.main(args) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["bern-samp"]["cycles"] == 2 and "feasible_fraction" in rep["bern-samp"]


def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys):
    base = ["show", "--world", "random_dense", "--pose", "1,1,0", "--goal", "2,2",
            "--out", str(tmp_path / "x.png")]  # fmt: skip
    cases = [
        base + ["--ckpt", str(tmp_path / "missing.pt")],
        ["show", "--world", "random_dense", "--pose", "1,1", "--goal", "2,2", "--out", "x.png",
         "--method", "bern-samp"],
        base + ["--method", "rrt"],
        base + ["--method", "bern-samp", "--set", "optimizer.inner=0"],
        ["show", "--world", "atlantis", "--pose", "1,1,0", "--goal", "2,2", "--out", "x.png",
         "--method", "bern-samp"],
        ["bench", "--method", "bern-samp", "--cycles", "1"],
    ]  # fmt: skip
    for argv in cases:
        assert plan_cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("autopath-plan"), err
        assert "error:" in err[0]
