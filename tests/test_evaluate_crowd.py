"""Social-force pedestrians: pysocialforce loaded cleanly, our vectorised obstacle force equal
to the library's, speeds, flowing goals, determinism."""

from __future__ import annotations

import importlib.util
import io
import logging
import math
import os

import numpy as np
import pytest

if importlib.util.find_spec("pysocialforce") is None:  # importing it writes ./file.log
    pytest.skip("pysocialforce is not installed", allow_module_level=True)

from autopath_data.evaluate.config import CrowdConfig, load_suite_config  # noqa: E402
from autopath_data.evaluate.crowd import (  # noqa: E402
    Crowd,
    _make_simulator_class,
    load_pysocialforce,
    obstacle_lines,
    outline_points,
)
from autopath_data.evaluate.suites import build_world  # noqa: E402
from autopath_data.worlds.world import World  # noqa: E402


def test_import_leaves_no_file_and_no_debug_root_logger(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    root = logging.getLogger()
    level, handlers = root.level, list(root.handlers)
    load_pysocialforce()
    assert not (tmp_path / "file.log").exists()
    assert root.level == level and list(root.handlers) == handlers
    assert logging.getLogger("numba").getEffectiveLevel() >= logging.WARNING
    assert os.getcwd() == str(tmp_path)


def test_vectorised_obstacle_force_equals_the_library():
    psf = load_pysocialforce()
    world = build_world(load_suite_config("crowd35"), 0)
    rng = np.random.default_rng(1)
    n = 40
    st = np.zeros((n, 6))
    st[:, 0], st[:, 1] = rng.uniform(0.3, 19.7, n), rng.uniform(0.3, 9.7, n)
    st[:, 2:4] = rng.normal(0, 1, (n, 2))
    st[:, 4], st[:, 5] = rng.uniform(0, 20, n), rng.uniform(0, 10, n)
    cfg = "agent_radius = 0.3\nstep_width = 0.1\n[scene]\nenable_group = false\n"
    lines = obstacle_lines(world)
    ref = psf.Simulator(st.copy(), obstacles=lines, config_file=io.StringIO(cfg))
    fast = _make_simulator_class(psf)(st.copy(), obstacles=lines, config_file=io.StringIO(cfg))
    f_ref, f_fast = ref.forces[2].get_force(), fast.forces[2].get_force()
    assert type(ref.forces[2]).__name__ == "ObstacleForce"
    assert np.abs(f_ref).max() > 1.0  # some pedestrians are near walls
    assert np.allclose(f_fast, f_ref, atol=1e-9, rtol=1e-12)
    ref.step(5)
    fast.step(5)
    assert np.allclose(fast.peds.state, ref.peds.state, atol=1e-9)


def _social(psf, st, robot_scale):
    cfg = "agent_radius = 0.3\nstep_width = 0.1\n[scene]\nenable_group = false\n"
    sim = _make_simulator_class(psf, robot_scale)(st.copy(), config_file=io.StringIO(cfg))
    return sim.forces[1]


def test_robot_scaled_social_force_is_pedsims_robot_term():
    """Scale 1: the library's SocialForce to the last bit of its formula (our copy, forced on);
    scale 5 (libpedsim's robotPosDiffScalingFactor): a robot 2 m away (the last agent) pushes a
    pedestrian exactly as a pedestrian 0.4 m away with the same velocity does (hand-built
    pairs), and the force between two pedestrians is unchanged."""
    psf = load_pysocialforce()
    rng = np.random.default_rng(3)
    st = np.zeros((12, 6))
    st[:, 0:2] = rng.uniform(0, 6, (12, 2))
    st[:, 2:4] = rng.normal(0, 1, (12, 2))
    st[:, 4:6] = rng.uniform(0, 6, (12, 2))
    lib = _social(psf, st, 1.0)
    assert type(lib).__name__ == "SocialForce"
    ours = _make_simulator_class(psf, 5.0)(st.copy()).forces[1]
    assert type(ours).__name__ == "RobotScaledSocialForce"
    ours.robot_scale = 1.0
    np.testing.assert_allclose(ours.get_force(), lib.get_force(), rtol=1e-12, atol=1e-14)

    def pair(other_xy, scale):  # pedestrian at the origin walking +x, the other standing
        two = np.array([[0.0, 0.0, 1.0, 0.0, 5.0, 0.0], [*other_xy, 0.0, 0.0, 9.0, 9.0]])
        return _social(psf, two, scale).get_force()[0]

    near = pair((0.4 * 0.8, 0.4 * 0.6), 1.0)  # a pedestrian 0.4 m away, 37 deg to the left
    robot = pair((2.0 * 0.8, 2.0 * 0.6), 5.0)  # the robot 2 m away in the same direction
    assert np.abs(near).max() > 0.05
    np.testing.assert_allclose(robot, near, rtol=1e-12)
    far = pair((2.0 * 0.8, 2.0 * 0.6), 1.0)
    assert np.hypot(*robot) > 4 * np.hypot(*far)  # exp(-(2 - 0.4) / B), B ~ 1 m here
    three = np.array([[0.0, 0.0, 1.0, 0.0, 5.0, 0.0], [0.32, 0.24, 0.0, 0.0, 9.0, 9.0],
                      [100.0, 100.0, 0.0, 0.0, 0.0, 0.0]])  # fmt: skip
    f1, f5 = _social(psf, three, 1.0).get_force(), _social(psf, three, 5.0).get_force()
    assert np.abs(f1[:2]).max() > 0.05  # the two pedestrians push each other as before (the
    np.testing.assert_allclose(f5[:2], f1[:2], rtol=1e-12)  # robot, 141 m / 5 away: nil)


def test_outline_points_are_the_librarys_obstacle_points():
    """The static map the planner's social prediction gets: exactly the points pysocialforce
    samples from the same lines (short edges give none, in both)."""
    psf = load_pysocialforce()
    world = build_world(load_suite_config("crowd55"), 3)
    cfg = "agent_radius = 0.3\nstep_width = 0.1\n[scene]\nenable_group = false\n"
    st = np.array([[1.0, 1.0, 0.0, 0.0, 2.0, 2.0]])
    ref = psf.Simulator(st, obstacles=obstacle_lines(world), config_file=io.StringIO(cfg))
    lib = np.concatenate([np.asarray(o, float).reshape(-1, 2) for o in ref.get_obstacles()])
    ours = outline_points(world)
    assert len(ours) > 500
    np.testing.assert_array_equal(ours, lib)


def test_an_obstacle_edge_shorter_than_the_point_spacing_is_skipped():
    """pysocialforce samples a line into length / step_width points, so a 4 cm box edge gives
    an empty (0,) array, on which the library's own obstacle force fails (crowd55 episode 27
    failed so); ours skips it: the same force as the library's without those edges."""
    psf = load_pysocialforce()
    world = World((0.0, 0.0, 10.0, 10.0), boxes=[[5.0, 5.0, 0.04, 2.0, 0.0]])
    st = np.zeros((3, 6))
    st[:, 0], st[:, 1] = [4.8, 5.2, 5.0], [5.0, 5.5, 6.05]
    st[:, 4], st[:, 5] = 9.0, 9.0
    cfg = "agent_radius = 0.3\nstep_width = 0.1\n[scene]\nenable_group = false\n"
    lines = obstacle_lines(world)
    fast = _make_simulator_class(psf)(st.copy(), obstacles=lines, config_file=io.StringIO(cfg))
    assert any(np.asarray(o).size == 0 for o in fast.forces[2].scene.get_obstacles())
    long = [ln for ln in lines if math.hypot(ln[1] - ln[0], ln[3] - ln[2]) > 0.1]
    assert len(long) == 2
    ref = psf.Simulator(st.copy(), obstacles=long, config_file=io.StringIO(cfg))
    f_ref, f_fast = ref.forces[2].get_force(), fast.forces[2].get_force()
    assert np.abs(f_ref).max() > 0.1
    assert np.allclose(f_fast, f_ref, atol=1e-9, rtol=1e-12)


def _crowd(seed: int, n: int = 20, **kw) -> Crowd:
    world = build_world(load_suite_config("crowd35"), 0)
    cfg = CrowdConfig(pedestrians=n, **kw)
    return Crowd(world, cfg, 0.1, np.random.default_rng(seed), robot_xy=np.array([2.0, 5.0]))


def test_speeds_step_and_determinism():
    a, b = _crowd(3), _crowd(3)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.speeds, b.speeds)
    # desired speeds are the library's caps (max_speeds), from N(1.2, 0.26) clipped
    assert np.allclose(a.sim.peds.max_speeds[: a.n], a.speeds)
    assert a.sim.peds.step_width == pytest.approx(0.1)
    for _ in range(30):
        for c in (a, b):
            c.step(np.array([2.0, 5.0]), np.array([0.3, 0.0]))
    assert np.array_equal(a.positions, b.positions)
    sp = np.hypot(*a.velocities.T)
    assert np.all(sp <= a.speeds + 1e-9)  # never above its desired speed
    assert sp.mean() > 0.5  # walking, not stuck
    assert a.robot_agent and a.sim.peds.state.shape[0] == a.n + 1


def test_goals_keep_the_crowd_flowing():
    c = _crowd(5, n=10)
    for _ in range(150):
        c.step(np.array([2.0, 5.0]), np.zeros(2))
    assert max(len(g) for g in c.goal_log) >= 2  # someone reached a goal and got a new one
    assert c.world.in_bounds(c.positions).all()


def test_speed_distribution():
    c = _crowd(7, n=200)
    assert abs(c.speeds.mean() - 1.2) < 0.05 and abs(c.speeds.std() - 0.26) < 0.04


def test_flows_walk_back_and_forth_between_their_streams_ends():
    """``flows = 3``: three streams whose ends are free and at least ``goal_min_distance``
    apart where the world allows; pedestrian i only ever heads for an end of stream i mod 3,
    and a pedestrian that reached one end turns back to the other; the same seed gives the
    same streams and walks."""
    c = _crowd(11, n=12, flows=3)
    assert c.flows.shape == (3, 2, 2)
    assert (c.world.signed_distance(c.flows.reshape(-1, 2)) >= c.radius).all()
    assert (np.hypot(*(c.flows[:, 0] - c.flows[:, 1]).T) >= 4.0).all()
    for _ in range(200):
        c.step(np.array([2.0, 5.0]), np.zeros(2))
    turned = 0
    for i, log in enumerate(c.goal_log):
        ends = c.flows[i % 3]
        for g in log:
            assert np.min(np.hypot(*(ends - np.asarray(g)).T)) < 1e-12
        turned += sum(not np.allclose(a, b) for a, b in zip(log[:-1], log[1:], strict=True))
    assert turned >= 3  # pedestrians reached an end and walked back
    d = _crowd(11, n=12, flows=3)
    for _ in range(200):
        d.step(np.array([2.0, 5.0]), np.zeros(2))
    assert np.array_equal(c.flows, d.flows) and np.array_equal(c.positions, d.positions)
