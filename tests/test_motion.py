"""Moving obstacles from scans (autopath_data.planner.motion): blobs, tracks, prediction and the
planner's checks against predicted pedestrians. Scans come from the package's ray caster
(``CrowdLidar``) over worlds whose geometry the tests set, so expected centres and velocities
are the scene's own."""

from __future__ import annotations

import importlib.util
import io
import math

import numpy as np
import pytest
from fixtures import train_tiny_prior

from autopath_data.canonical import Lidar
from autopath_data.errors import ConfigError
from autopath_data.evaluate.sensor import CrowdLidar
from autopath_data.planner import Planner, PlannerConfig, RobotState
from autopath_data.planner.motion import (
    MotionConfig,
    MotionTracker,
    Movers,
    SocialPrediction,
    blobs,
    dynamic_cost,
    dynamic_ok,
    fit_circles,
    obstacle_force,
    predicted_gap,
    social_force,
    social_rollout,
)
from autopath_data.worlds.world import World

BOUNDS = (-8.0, -8.0, 8.0, 8.0)
SENSOR = CrowdLidar()
LIDAR = Lidar()
WALL = World(BOUNDS, boxes=[[3.0, 0.0, 0.1, 6.0, 0.0]])  # a wall 3 m ahead, 6 m long


def _points(world, pose, discs=None):
    d = None if discs is None else np.asarray(discs, float)
    ranges = SENSOR.scan(world, np.asarray(pose, float), d)
    return LIDAR.points(ranges[None])[0].astype(np.float64), ranges


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return train_tiny_prior(tmp_path_factory.mktemp("prior"))


def test_a_pedestrian_in_front_of_a_wall_is_one_blob_at_its_centre():
    """A 0.3 m disc 1.5 m ahead of the robot, before a long wall: one blob, centred within
    5 cm of the disc's centre, radius about the disc's; the wall is no blob."""
    pts, _ = _points(WALL, (0.0, 0.0, 0.0), [[1.5, 0.4, 0.3]])
    c, r, _ = blobs(pts, MotionConfig())
    assert len(c) == 1
    assert np.hypot(*(c[0] - [1.5, 0.4])) < 0.05
    assert r[0] == pytest.approx(0.3, abs=0.05)


def test_a_wall_piece_between_two_pedestrians_is_not_a_blob():
    """Two discs 1 m ahead leave a 0.5 m piece of the wall visible between them: its ends are
    hidden behind nearer bodies, so only the two discs are blobs."""
    discs = [[1.0, 0.35, 0.2], [1.0, -0.35, 0.2]]
    pts, _ = _points(WALL, (0.0, 0.0, 0.0), discs)
    c, _, _ = blobs(pts, MotionConfig())
    assert len(c) == 2
    assert np.allclose(np.sort(c[:, 1]), [-0.35, 0.35], atol=0.05)
    assert (c[:, 0] < 1.5).all()


def test_fit_circles_recovers_arcs_and_rejects_a_line():
    """Two segments at once: 40 points on a 60 deg arc of the circle (1.5, 0.4) r 0.3, then 30
    on a 20 deg arc of (-2, 1) r 0.5: centres and radii to 1e-9, residuals ~0; a straight run
    of points gets an infinite radius; a curve off a circle a residual."""
    a = np.linspace(-2.6, -1.55, 40)
    b = np.linspace(0.1, 0.45, 30)
    p = np.concatenate([
        np.column_stack([1.5 + 0.3 * np.cos(a), 0.4 + 0.3 * np.sin(a)]),
        np.column_stack([-2.0 + 0.5 * np.cos(b), 1.0 + 0.5 * np.sin(b)]),
    ])  # fmt: skip
    seg = np.repeat([0, 1], [40, 30])
    c, r, rms = fit_circles(p, seg)
    assert np.allclose(c, [[1.5, 0.4], [-2.0, 1.0]], atol=1e-9)
    assert np.allclose(r, [0.3, 0.5], atol=1e-9)
    assert (rms < 1e-9).all()
    line = np.column_stack([np.linspace(0, 1, 20), 2.0 + np.linspace(0, 1, 20)])
    _, r_line, _ = fit_circles(line, np.zeros(20, np.int64))
    assert r_line[0] > 1e6
    x = np.linspace(-0.3, 0.3, 40)
    _, _, rms_p = fit_circles(np.column_stack([x, x**2 * 3 + x**4 * 40]), np.zeros(40, np.int64))
    assert rms_p[0] > 0.005


def test_a_partly_hidden_pedestrian_is_a_blob_with_the_circle_fit():
    """A disc (2, 0.45) r 0.3 behind another (1, 0) r 0.3: one of its ends is hidden behind
    the nearer disc, so the chord rule (``shape = "chord"``) drops it; the fitted circle finds
    it within 1 cm, with its radius."""
    pts, _ = _points(WALL, (0.0, 0.0, 0.0), [[1.0, 0.0, 0.3], [2.0, 0.45, 0.3]])
    c, _, _ = blobs(pts, MotionConfig(shape="chord"))
    assert len(c) == 1 and np.hypot(*(c[0] - [1.0, 0.0])) < 0.05
    c, r, label = blobs(pts, MotionConfig())
    assert len(c) == 2
    k = int(np.argmax(c[:, 0]))
    assert np.hypot(*(c[k] - [2.0, 0.45])) < 0.01
    assert r[k] == pytest.approx(0.3, abs=0.01)
    assert (label == k).sum() >= 5


def test_a_track_coasts_through_a_short_occlusion():
    """A walker at (0.8, -0.6) m/s tracked for 6 scans, then unseen for 2: it is still a
    mover, at its predicted place (3 cm), with no beams; seen again it keeps its track (a
    mover at once, where a new track needs four scans). With ``coast = 0`` it is gone."""
    v_true = np.array([0.8, -0.6])
    empty = World(BOUNDS)
    pose = (0.0, 0.0, 0.0)

    def run(cfg, hidden):
        tr, out = MotionTracker(cfg), []
        for k in range(9):
            ped = np.array([2.0, 1.5]) + v_true * 0.1 * k
            pts, _ = _points(empty, pose, None if k in hidden else [[*ped, 0.3]])
            out.append((tr.update(pts, pose, 0.1 * k), ped))
        return out

    out = run(MotionConfig(), hidden={6, 7})
    for k in (6, 7):
        mv, ped = out[k]
        assert len(mv) == 1 and not mv.beams.any()
        assert np.hypot(*(mv.centres[0] - ped)) < 0.03
    mv, ped = out[8]
    assert len(mv) == 1 and mv.beams.any() and np.hypot(*(mv.centres[0] - ped)) < 0.03
    assert [len(m) for m, _ in run(MotionConfig(coast=0), hidden={6, 7})[6:]] == [0, 0, 0]


def test_the_tracker_recovers_a_constant_velocity_and_ignores_a_static_pillar():
    """A disc walking at (0.8, -0.6) m/s and a static pillar, seen at 10 Hz by a robot that
    drives at 0.4 m/s and turns: after 6 scans the walker's estimated velocity is within
    0.1 m/s of the truth (world frame), the pillar is no mover."""
    pillar = World(BOUNDS, circles=[[2.0, -1.5, 0.3]])
    tr = MotionTracker()
    v_true = np.array([0.8, -0.6])
    for k in range(7):
        t = 0.1 * k
        pose = (0.4 * t, 0.0, 0.05 * k)
        ped = np.array([2.5, 1.5]) + v_true * t
        pts, _ = _points(pillar, pose, [[*ped, 0.3]])
        movers = tr.update(pts, pose, t)
    assert len(movers) == 1
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rot = np.array([[c, -s], [s, c]])
    v_world = rot @ movers.velocities[0]
    assert np.hypot(*(v_world - v_true)) < 0.1
    centre_world = np.array(pose[:2]) + rot @ movers.centres[0]
    assert np.hypot(*(centre_world - ped)) < 0.06
    tr.reset()
    assert len(tr.update(pts, pose, 1.0)) == 0  # a new track has no velocity yet


def test_predicted_gap_and_checks_by_hand():
    """A mover at (2, 0) walking at -1 m/s along x, radius 0.3, and a robot disc of 0.2 m
    standing at the origin: the gap at t is 2 - t - 0.5 (hand-computed)."""
    times = np.linspace(0.0, 4.0, 41)
    mv = Movers(np.array([[2.0, 0.0]]), np.array([[-1.0, 0.0]]), np.array([0.3]))
    pos = np.zeros((41, 1, 2))
    gap = predicted_gap(pos, times, mv, 0.2, horizon=1.0)
    assert gap.shape == (11, 1)
    assert np.allclose(gap[:, 0], 1.5 - times[:11])
    assert dynamic_ok(gap, 0.6)[0] == False  # noqa: E712 - the gap falls to 0.5 < 0.6
    assert dynamic_ok(gap, 0.5)[0] == True  # noqa: E712
    # already closer than the margin: a trajectory may stay as close as now, not closer
    assert dynamic_ok(np.array([[0.05], [0.06], [0.05]]), 0.1)[0]
    assert not dynamic_ok(np.array([[0.05], [0.04]]), 0.1)[0]
    # a margin per point (margin_growth): 0.5 m at 1 s is kept for 0.45 + 0.05 t, not for
    # 0.45 + 0.06 t (0.51 m at 1 s)
    assert dynamic_ok(gap, 0.45 + 0.05 * times[1:11] + 1e-12)[0]
    assert not dynamic_ok(gap, 0.45 + 0.06 * times[1:11])[0]
    assert np.allclose(dynamic_cost(gap, 1.0), np.maximum(0, 1 - gap[1:, 0]).mean())
    # the closest pass (cost_reduce = "max"): the gap's smallest value 0.5 m at 1 s, 1 - 0.5
    assert np.isclose(dynamic_cost(gap, 1.0, "max")[0], 0.5)
    assert np.isclose(dynamic_cost(gap, 0.4, "max")[0], 0.0)  # never within 0.4 m
    none = predicted_gap(pos, times, Movers.empty(), 0.2, 1.0)
    assert np.isinf(none).all()


def test_motion_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="motion.gap"):
        PlannerConfig.from_dict({"motion": {"gap": -1.0}})
    with pytest.raises(ConfigError, match="motion.shape"):
        PlannerConfig.from_dict({"motion": {"shape": "square"}})
    with pytest.raises(ConfigError, match="motion.coast"):
        PlannerConfig.from_dict({"motion": {"coast": -1}})
    with pytest.raises(ConfigError, match="motion.colour"):
        PlannerConfig.from_dict({"motion": {"colour": 1}})
    with pytest.raises(ConfigError, match="motion.prediction"):
        PlannerConfig.from_dict({"motion": {"prediction": "social"}})
    with pytest.raises(ConfigError, match="motion.social.gamma"):
        PlannerConfig.from_dict({"motion": {"social": {"gamma": 0.0}}})
    with pytest.raises(ConfigError, match="motion.social.tau"):
        PlannerConfig.from_dict({"motion": {"social": {"tau": 0.5}}})


# ---------------------------------------------------------------- social-force prediction
needs_psf = pytest.mark.skipif(
    importlib.util.find_spec("pysocialforce") is None, reason="pysocialforce is not installed"
)


def _library_sim(pos, vel, goal, obstacles=None, v0=1.0):
    """pysocialforce's own simulator (groups off, 10 Hz, 0.3 m agents, desired speed v0)."""
    from autopath_data.evaluate.crowd import load_pysocialforce  # its side effects undone

    psf = load_pysocialforce()
    conf = io.StringIO("step_width = 0.1\nagent_radius = 0.3\n[scene]\nenable_group = false\n")
    sim = psf.Simulator(np.concatenate([pos, vel, goal], 1), obstacles=obstacles,
                        config_file=conf)  # fmt: skip
    sim.peds.initial_speeds = np.full(len(pos), v0) / sim.peds.max_speed_multiplier
    sim.peds.max_speeds = np.full(len(pos), v0)
    return sim


def _library_continuation(sim, walking):
    """Step ``sim`` while ``walking(positions)``; then (positions, velocities from the last
    step) there and the library's own positions 1 s (10 steps) later."""
    hist = [sim.peds.state[:, :2].copy()]
    while walking(hist[-1]):
        sim.step_once()
        hist.append(sim.peds.state[:, :2].copy())
    p, v = hist[-1], (hist[-1] - hist[-2]) / 0.1
    for _ in range(10):
        sim.step_once()
    return p, v, sim.peds.state[:, :2]


@needs_psf
def test_social_and_obstacle_forces_equal_pysocialforces():
    """The prediction's forces are the library's: its SocialForce on 12 random agents, its
    ObstacleForce (threshold 3 m past the 0.3 m disc) from two walls."""
    rng = np.random.default_rng(0)
    pos, vel = rng.uniform(-2, 2, (12, 2)), rng.normal(0, 1, (12, 2))
    sim = _library_sim(pos, vel, pos + 5 * vel, obstacles=[(-2, 2, 0.5, 0.5), (1, 1, -2, 2)])
    social, obstacle = sim.forces[1], sim.forces[2]
    assert type(social).__name__ == "SocialForce" and type(obstacle).__name__ == "ObstacleForce"
    ours = social_force(pos, vel, pos, vel, SocialPrediction(), np.eye(12, dtype=bool))
    assert np.allclose(ours, social.get_force(), atol=1e-12, rtol=0)
    pts = np.vstack(sim.get_obstacles())
    reach = obstacle.config("threshold", 0.2) + 0.3
    ours = obstacle_force(pos, np.full(12, 0.3), pts, SocialPrediction(obstacle_reach=reach))
    assert np.abs(obstacle.get_force()).max() > 1.0  # some agents are near a wall
    assert np.allclose(ours, obstacle.get_force(), atol=1e-12, rtol=0)


def test_a_lone_mover_is_predicted_at_constant_velocity_and_interpolated():
    """Nothing near it: the social prediction is constant velocity (the force it feels now
    and later is zero); ``Movers.at`` interpolates between the grid's rows and continues at
    the last row's velocity past them (hand-computed)."""
    mv = Movers(np.array([[1.0, 2.0]]), np.array([[0.5, -1.0]]), np.array([0.3]))
    far = np.array([[40.0, 40.0]])
    sp = SocialPrediction(robot=False)
    out = social_rollout(mv, far, np.zeros(2), 1.0, sp)
    assert out.future.shape == (11, 1, 2) and out.step == 0.1
    t = np.array([0.0, 0.25, 1.0, 1.5])
    assert np.allclose(out.at(t), mv.at(t), atol=1e-12)
    grid = Movers(mv.centres, mv.velocities, mv.radii, future=np.array([[[0.0, 0.0]],
                  [[1.0, 0.0]], [[1.0, 2.0]]]), step=0.5)  # fmt: skip
    assert np.allclose(grid.at(np.array([0.25, 0.5, 0.75, 1.5]))[:, 0],
                       [[0.5, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 4.0]])  # fmt: skip


@needs_psf
def test_social_prediction_follows_the_library_where_constant_velocity_does_not():
    """Against pysocialforce's own continuation over 1 s, from states its simulation reached:
    a pedestrian nearing a wall on its way to a goal beyond it turns along the wall (constant
    velocity walks 0.6 m into it); two pedestrians meeting head-on sidestep each other."""
    pos, vel = np.array([[-3.0, 0.0]]), np.array([[1.0, 0.0]])
    sim = _library_sim(pos, vel, np.array([[6.0, 1.0]]), obstacles=[(2.0, 2.0, -0.3, 3.0)])
    p, v, truth = _library_continuation(sim, lambda q: q[0, 0] < 0.6)  # 1.4 m from the wall
    pts = np.vstack(sim.get_obstacles())
    pred = social_rollout(Movers(p, v, np.array([0.3])), pts, np.zeros(2), 1.0,
                          SocialPrediction(robot=False)).future[-1]  # fmt: skip
    assert np.hypot(*(pred - truth).T).max() < 0.1
    assert np.hypot(*(p + v - truth).T).min() > 0.5
    pos, vel = np.array([[0.0, 0.0], [8.0, 0.0]]), np.array([[1.0, 0.0], [-1.0, 0.0]])
    sim = _library_sim(pos, vel, pos + np.array([[30.0, 0.0], [-30.0, 0.0]]))
    p, v, truth = _library_continuation(sim, lambda q: np.hypot(*(q[1] - q[0])) > 3.0)
    pred = social_rollout(Movers(p, v, np.full(2, 0.3)), np.zeros((0, 2)), np.zeros(2), 1.0,
                          SocialPrediction(robot=False)).future[-1]  # fmt: skip
    err_sf, err_cv = np.hypot(*(pred - truth).T), np.hypot(*(p + v - truth).T)
    assert (err_sf < 0.5 * err_cv).all(), (err_sf, err_cv)


def _crossing(pl: Planner, disc_v=(0.0, 1.0)):
    """Feed a planner four scans (10 Hz) of a 0.3 m pedestrian walking across the robot's way (from
    (0.9, -1.6) at ``disc_v``), the robot at the origin facing +x, goal 3 m ahead; return the
    last plan and the pedestrian's true motion."""
    start, v = np.array([0.9, -1.6]), np.asarray(disc_v)
    empty = World(BOUNDS)
    res = None
    for k in range(4):
        t = 0.1 * k
        _, ranges = _points(empty, (0.0, 0.0, 0.0), [[*(start + v * t), 0.3]])
        res = pl.plan(ranges, RobotState(0.0, 0.0, 0.0, v=0.4), np.array([3.0, 0.0]), t=t)
    return res, start + v * 0.3, v


def test_the_planner_keeps_clear_of_a_crossing_pedestrian(ckpt):
    """With motion tracking (2 s horizon, 0.1 m margin) the chosen trajectory keeps its margin
    from the pedestrian's true future positions over the horizon; without it the same planner
    drives into the pedestrian's way."""
    cfg = PlannerConfig.from_dict({"motion": {"horizon": 2.0, "margin": 0.1}})
    res, now, v = _crossing(Planner.from_checkpoint(ckpt, cfg))
    assert res.movers.shape == (1, 5)
    truth = Movers(now[None], v[None], np.array([0.3]))
    gap = predicted_gap(res.positions[:, None], res.times, truth, 0.2, cfg.motion.horizon)
    assert gap.min() > cfg.motion.margin - 0.05  # the estimate's error
    off = PlannerConfig.from_dict({"motion": {"enabled": False, "horizon": 2.0}})
    blind, _, _ = _crossing(Planner.from_checkpoint(ckpt, off))
    assert len(blind.movers) == 0
    gap_off = predicted_gap(blind.positions[:, None], blind.times, truth, 0.2, cfg.motion.horizon)
    assert gap_off.min() < 0.0  # contact within the horizon


def test_a_retimed_plan_keeps_clear_of_a_crossing_pedestrian(ckpt):
    """``retime`` (default motion settings): the chosen trajectory, driven faster along its own
    path, is checked against the predicted pedestrian again and keeps the margin from its true
    future positions over the 1 s horizon; on average over the horizon it is farther along
    than the plan it came from."""
    plain, fast = (PlannerConfig.from_dict({"retime": r}) for r in (False, True))
    res0, now, v = _crossing(Planner.from_checkpoint(ckpt, plain))
    res1, _, _ = _crossing(Planner.from_checkpoint(ckpt, fast))
    assert res1.retimed and not res0.retimed and res1.chosen == res0.chosen
    truth = Movers(now[None], v[None], np.array([0.3]))
    gap = predicted_gap(res1.positions[:, None], res1.times, truth, 0.2, 1.0)
    assert gap[1:].min() > fast.motion.margin - 0.05  # the estimate's error
    ahead = [np.cumsum(np.hypot(*np.diff(r.positions, axis=0).T)).mean() for r in (res0, res1)]
    assert ahead[1] > ahead[0] + 1e-3, ahead  # farther on average over the 4 s


@pytest.fixture
def rollouts(monkeypatch):
    """The predicted futures [S + 1, M, 2] of every ``social_rollout`` the planner makes (a
    spy on the real function)."""
    import autopath_data.planner.planner as planner_module

    futures = []

    def spy(*args):
        out = social_rollout(*args)
        futures.append(out.future)
        return out

    monkeypatch.setattr(planner_module, "social_rollout", spy)
    return futures


def test_the_planner_keeps_clear_of_a_crossing_pedestrian_predicted_socially(ckpt, rollouts):
    """``prediction = "social_force"``: the planner predicts its movers with the social force
    model over the 2 s horizon (a spy on the real function), and the chosen trajectory keeps
    its margin from the pedestrian's true future positions."""
    cfg = PlannerConfig.from_dict({"motion": {"horizon": 2.0, "margin": 0.1,
                                              "prediction": "social_force"}})  # fmt: skip
    res, now, v = _crossing(Planner.from_checkpoint(ckpt, cfg))
    assert res.movers.shape == (1, 5) and res.feasible
    assert rollouts and rollouts[-1].shape == (21, 1, 2)
    truth = Movers(now[None], v[None], np.array([0.3]))
    gap = predicted_gap(res.positions[:, None], res.times, truth, 0.2, cfg.motion.horizon)
    assert gap.min() > cfg.motion.margin - 0.05  # the estimate's error


@needs_psf
def test_with_a_static_map_the_planner_predicts_a_pedestrian_stopping_at_a_wall(ckpt, rollouts):
    """A pedestrian walking at the wall 3 m ahead (from (1.6, 1) at 1 m/s along x): with the
    wall in the planner's static map the social prediction has it stop short of the wall;
    without a map it walks on as at constant velocity, its disc into the wall."""
    from autopath_data.evaluate.crowd import outline_points

    cfg = PlannerConfig.from_dict({"motion": {"prediction": "social_force"}})
    start, v = np.array([1.6, 1.0]), np.array([1.0, 0.0])
    ends = []
    for wall_map in (outline_points(WALL), None):
        pl = Planner.from_checkpoint(ckpt, cfg)
        pl.set_static_map(wall_map)
        rollouts.clear()
        for k in range(4):
            t = 0.1 * k
            _, ranges = _points(WALL, (0.0, 0.0, 0.0), [[*(start + v * t), 0.3]])
            pl.plan(ranges, RobotState(0.0, 0.0, 0.0, v=0.0), np.array([2.0, -1.0]), t=t)
        ends.append(rollouts[-1][-1, 0])
    with_map, without = ends
    assert with_map[0] + 0.3 < 2.95 - 0.1, with_map  # the wall's face is at x = 2.95
    assert without[0] + 0.3 > 2.95, without
    with pytest.raises(ConfigError, match="static_map"):
        pl.set_static_map(np.array([[0.0, np.nan]]))


def _oncoming(pl: Planner):
    """Four scans (10 Hz) of a 0.3 m pedestrian walking straight at the robot (from (2.6, 0) at
    -1 m/s), the robot at the origin facing +x at 0.4 m/s, goal 3 m ahead: the last plan and
    the pedestrian's true motion."""
    start, v = np.array([2.6, 0.0]), np.array([-1.0, 0.0])
    res = None
    for k in range(4):
        t = 0.1 * k
        _, ranges = _points(World(BOUNDS), (0.0, 0.0, 0.0), [[*(start + v * t), 0.3]])
        res = pl.plan(ranges, RobotState(0.0, 0.0, 0.0, v=0.4), np.array([3.0, 0.0]), t=t)
    return res, Movers((start + v * 0.3)[None], v[None], np.array([0.3]))


def test_a_longer_cost_horizon_gives_way_to_an_oncoming_pedestrian_early(ckpt):
    """An oncoming pedestrian that meets the robot only after the 1 s feasibility horizon: the
    default cost does not see it yet; with ``cost_horizon`` = 2.5 s the chosen plan keeps
    clearly farther from the pedestrian's true future positions over those 2.5 s."""
    plain = PlannerConfig.from_dict({"motion": {"margin": 0.05}})
    longer = PlannerConfig.from_dict({"motion": {"cost_horizon": 2.5}})
    res0, truth = _oncoming(Planner.from_checkpoint(ckpt, plain))
    res1, _ = _oncoming(Planner.from_checkpoint(ckpt, longer))
    assert res0.feasible and res1.feasible and len(res1.movers) == 1
    g0 = predicted_gap(res0.positions[:, None], res0.times, truth, 0.2, 2.5).min()
    g1 = predicted_gap(res1.positions[:, None], res1.times, truth, 0.2, 2.5).min()
    assert g1 > g0 + 0.1, (g0, g1)
    # at 1 s the conflict is still ahead: both plans keep the feasibility margin
    for r in (res0, res1):
        assert predicted_gap(r.positions[:, None], r.times, truth, 0.2, 1.0).min() > 0.05


def test_the_planner_checks_movers_against_its_executor(ckpt):
    """``executor``: the movers' gaps are measured on where the executor says the robot will
    be. An executor that returns the plan itself changes nothing, bit for bit; it is called
    with the batch (positions and velocities [T, C, 2]) and the robot's speed; the pursuit
    rollout's chosen trajectory, as the robot would drive it, keeps the margin from the
    pedestrian's true future positions."""
    from autopath_data.evaluate.config import RobotConfig, TrackerConfig
    from autopath_data.evaluate.robot import PursuitRollout

    cfg = PlannerConfig.from_dict({"motion": {"horizon": 2.0, "margin": 0.1}})
    calls = []

    def same(times, pos, vel, v, omega, horizon):
        calls.append((pos.shape, vel.shape, v, omega, horizon))
        return pos[: int(np.searchsorted(times, horizon, side="right"))]

    plain, _, _ = _crossing(Planner.from_checkpoint(ckpt, cfg))
    ident, _, _ = _crossing(Planner.from_checkpoint(ckpt, cfg, executor=same))
    np.testing.assert_array_equal(plain.positions, ident.positions)
    assert calls and all(p == w and p[-1] == 2 and v == 0.4 for p, w, v, _, _ in calls)
    assert {h for *_, h in calls} == {2.0}
    rollout = PursuitRollout(TrackerConfig(), RobotConfig())
    res, now, v = _crossing(Planner.from_checkpoint(ckpt, cfg, executor=rollout))
    truth = Movers(now[None], v[None], np.array([0.3]))
    times = res.times
    # the robot's frame at plan time: origin, heading +x (the scans were taken there)
    driven = rollout(times, res.positions[:, None], res.velocities[:, None], 0.4, 0.0, 2.0)
    gap = predicted_gap(driven, times, truth, 0.2, 2.0)
    assert gap.min() > cfg.motion.margin - 0.05


CORRIDOR = World(BOUNDS, boxes=[[0.0, 0.6, 12.0, 0.1, 0.0], [0.0, -0.6, 12.0, 0.1, 0.0]])


def _cornered(pl: Planner, came_from=(-1.0, 0.0)):
    """A 1.1 m corridor along x; the robot drove at 0.3 m/s from ``came_from`` to the origin
    (facing +x) while a 0.3 m pedestrian walks straight at it down the middle at -1 m/s, last
    seen 1.25 m ahead, too close for any forward plan or for braking to keep clear: the last
    plan and the pedestrian's true motion."""
    ped, v = np.array([1.25, 0.0]), np.array([-1.0, 0.0])
    start = np.asarray(came_from, float)
    res = None
    n = 11
    for k in range(n):
        t = 0.1 * k
        f = k / (n - 1)
        xy = (1 - f) * start
        yaw = math.atan2(-start[1], -start[0])
        if k == n - 1:
            yaw = 0.0
        p = ped - v * 0.1 * (n - 1 - k)
        _, ranges = _points(CORRIDOR, (*xy, yaw), [[*p, 0.3]])
        state = RobotState(float(xy[0]), float(xy[1]), yaw, v=0.3)
        res = pl.plan(ranges, state, np.array([3.0, 0.0]), t=t)
    return res, Movers(ped[None], v[None], np.array([0.3]))


def test_back_off_retreats_along_the_trail_from_an_oncoming_pedestrian(ckpt):
    """``motion.back_off``: cornered in a corridor by an oncoming pedestrian, the planner backs
    straight off along the way it came (x decreasing once it has braked, no sideways motion,
    within the set speed)
    and so keeps farther from the pedestrian's true path over the motion horizon than
    braking does; off by default; no farther than the trail where the robot did not come
    from behind (its blind sector is unknown ground)."""
    truth_h = 1.0
    res0, truth = _cornered(Planner.from_checkpoint(ckpt, PlannerConfig()))
    assert not res0.feasible and res0.fallback in ("stop", "evade")
    cfg = PlannerConfig.from_dict({"motion": {"back_off": 0.3}})
    res1, _ = _cornered(Planner.from_checkpoint(ckpt, cfg))
    assert res1.fallback == "back_off"
    x = res1.positions[:, 0] - res1.positions[0, 0]
    top = int(np.argmax(x))  # braking from 0.3 m/s first: at most 0.3^2 / (2 a_max) ahead
    assert x[top] <= 0.045 + 1e-3 and np.all(np.diff(x[top:]) <= 1e-9) and x[-1] < -0.1
    assert np.allclose(res1.positions[:, 1], res1.positions[0, 1])
    assert np.all(np.hypot(*res1.velocities.T)[5:] <= 0.3 + 1e-9)
    assert x[-1] >= -1.0 - 0.03  # no farther than the trail (plus its tolerance)
    g0 = predicted_gap(res0.positions[:, None], res0.times, truth, 0.2, truth_h).min()
    g1 = predicted_gap(res1.positions[:, None], res1.times, truth, 0.2, truth_h).min()
    assert g1 > g0 + 0.05, (g0, g1)
    # arriving from the side (a turn on the spot at the origin): nothing behind it is known,
    # so it backs off no farther than the tolerance around where it stands
    side, _ = _cornered(Planner.from_checkpoint(ckpt, cfg), came_from=(0.0, -0.3))
    behind = side.positions[0, 0] - side.positions[:, 0].min()
    assert side.fallback != "back_off" or behind <= cfg.motion.back_off_tolerance + 0.01
