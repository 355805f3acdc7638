"""The evaluation robot: exact unicycle arcs, chord sagitta, limits, pure pursuit, the
command shield."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopath_data.evaluate.config import RobotConfig, TrackerConfig
from autopath_data.evaluate.robot import (
    PurePursuit,
    PursuitRollout,
    RobotState,
    Unicycle,
    arc_points,
    braking_arc,
    chord_count,
    integrate,
)

finite = dict(allow_nan=False, allow_infinity=False)


def _circle(x, y, yaw, v, w, t):
    """The textbook closed form: centre (x - R sin yaw, y + R cos yaw), R = v / w."""
    r = v / w
    return (
        x + r * (math.sin(yaw + w * t) - math.sin(yaw)),
        y - r * (math.cos(yaw + w * t) - math.cos(yaw)),
        yaw + w * t,
    )


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-10, 10, **finite),
    y=st.floats(-10, 10, **finite),
    yaw=st.floats(-math.pi, math.pi, **finite),
    v=st.floats(0.0, 0.5, **finite),
    w=st.floats(0.05, 2.0, **finite) | st.floats(-2.0, -0.05, **finite),
    t=st.floats(0.0, 5.0, **finite),
)
def test_constant_command_is_the_closed_form_arc(x, y, yaw, v, w, t):
    got = integrate(x, y, yaw, v, w, t)
    want = _circle(x, y, yaw, v, w, t)
    assert np.allclose(got, want, atol=1e-12, rtol=0)


def test_straight_line_and_small_omega_limit():
    x, y, th = integrate(1.0, 2.0, 0.3, 0.5, 0.0, 4.0)
    assert np.allclose([x, y, th], [1 + 2 * math.cos(0.3), 2 + 2 * math.sin(0.3), 0.3], atol=1e-15)
    # omega -> 0 is continuous (no 1/omega blow-up)
    a = integrate(0.0, 0.0, 0.0, 0.5, 1e-12, 1.0)
    assert np.allclose(a, (0.5, 0.0, 1e-12), atol=1e-12)


def test_periods_compose_exactly():
    """Ten 0.1 s periods at a constant command land where one 1 s arc lands."""
    rb = RobotConfig(acc_max=100, alpha_max=100)
    robot = Unicycle(rb)
    s = RobotState(0.0, 0.0, 0.0)
    for _ in range(10):
        s, *_ = robot.step(s, 0.4, 1.3)
    x, y, th = _circle(0.0, 0.0, 0.0, 0.4, 1.3, 1.0)
    assert np.allclose([s.x, s.y, s.yaw], [x, y, th], atol=1e-12)


def test_chords_keep_their_sagitta_below_tolerance():
    s = RobotState(0.0, 0.0, 0.0)
    for v, w in [(0.5, 2.0), (0.5, 0.1), (0.05, 2.0), (0.5, 0.0)]:
        pts, ts, sag = arc_points(s, v, w, 0.1, 1e-4)
        assert sag <= 1e-4 + 1e-15
        assert len(pts) == chord_count(v, w, 0.1, 1e-4) + 1
        # every arc point at fine time steps is within the sagitta of the chord polyline
        fine = np.linspace(0, 0.1, 400)
        fx, fy, _ = integrate(0.0, 0.0, 0.0, v, w, fine)
        a, b = pts[:-1], pts[1:]
        d = b - a
        q = np.stack([fx, fy], 1)
        u = np.clip(
            ((q[:, None] - a[None]) * d[None]).sum(-1) / np.maximum((d * d).sum(1), 1e-30), 0, 1
        )
        foot = a[None] + u[..., None] * d[None]
        dist = np.hypot(*(q[:, None] - foot).transpose(2, 0, 1)).min(1)
        assert dist.max() <= sag + 1e-12


def test_limits_window_and_bounds():
    rb = RobotConfig()
    robot = Unicycle(rb)
    s = RobotState(0, 0, 0, v=0.0, omega=0.0)
    assert robot.limit(s, 5.0, 5.0) == pytest.approx((0.1, 0.3))  # acc 1 m/s^2, 3 rad/s^2
    s = RobotState(0, 0, 0, v=0.5, omega=2.0)
    assert robot.limit(s, 5.0, 5.0) == pytest.approx((0.5, 2.0))  # velocity bounds
    assert robot.limit(s, float("nan"), 0.0)[0] == pytest.approx(0.4)


def test_pure_pursuit_turns_towards_the_path():
    pp = PurePursuit(TrackerConfig(), RobotConfig())
    s = RobotState(0.0, 0.0, 0.0)
    path = np.stack([np.linspace(0, 3, 31), np.full(31, 0.5)], 1)  # a line to the left
    v, w = pp.follow(s, path, 0.5)
    assert v > 0 and w > 0
    behind = np.stack([np.linspace(0, -3, 31), np.zeros(31)], 1)
    v, w = pp.follow(s, behind, 0.5)
    assert v == 0.0 and abs(w) > 0  # turn on the spot


def test_trajectory_speed_is_read_speed_preview_ahead():
    """A straight trajectory along the heading whose speed ramps v(t) = 0.1 + 0.5 t: the
    command is v(speed_preview) (0.35 m/s at the default 0.5 s, 0.15 m/s at 0.1 s), capped
    at v_max."""
    t = np.linspace(0.0, 4.0, 41)
    speed = 0.1 + 0.5 * t
    x = 0.1 * t + 0.25 * t**2
    pos = np.stack([x, np.zeros_like(t)], -1)
    vel = np.stack([speed, np.zeros_like(t)], -1)
    state = RobotState(0.0, 0.0, 0.0, v=0.1)
    robot = RobotConfig()
    for preview, want in ((0.5, 0.35), (0.1, 0.15), (2.0, robot.v_max)):
        tracker = PurePursuit(TrackerConfig(speed_preview=preview), robot)
        v, w = tracker.follow_trajectory(state, t, pos, vel)
        assert v == pytest.approx(want, abs=1e-9) and w == pytest.approx(0.0, abs=1e-9)
    assert TrackerConfig().speed_preview == 0.5


def test_braking_arc_is_one_period_then_the_stopping_distance():
    """v = 0.4 m/s, acc_max 1 m/s^2, dt 0.1 s: 0.04 m + 0.4^2 / 2 = 0.12 m, on the circle of
    radius v / omega through the start (textbook closed form at unit speed)."""
    robot = RobotConfig()
    s = RobotState(1.0, 2.0, 0.3)
    arc = braking_arc(s, 0.4, 0.0, robot)
    end = np.array([1.0 + 0.12 * math.cos(0.3), 2.0 + 0.12 * math.sin(0.3)])
    assert arc[-1] == pytest.approx(end, abs=1e-12)
    assert np.hypot(*np.diff(np.vstack([s.xy, arc]), axis=0).T).max() <= 0.02 + 1e-12
    arc = braking_arc(s, 0.4, 1.0, robot)
    x, y, _ = _circle(1.0, 2.0, 0.3, 1.0, 1.0 / 0.4, 0.12)
    assert arc[-1] == pytest.approx([x, y], abs=1e-12)
    assert len(braking_arc(s, 0.0, 1.5, robot)) == 0  # turning on the spot


def _wall_ranges(distance: float, bearing: float = 0.0) -> np.ndarray:
    """The default scan (robot frame) of an infinite wall ``distance`` m away, facing the
    robot, its normal at ``bearing`` rad."""
    from autopath_data.evaluate.sensor import CrowdLidar

    a = CrowdLidar().angles - bearing
    with np.errstate(divide="ignore"):
        r = np.where(np.cos(a) > 1e-6, distance / np.cos(a), np.inf)
    return np.where(r <= 30.0, r, np.inf).astype(np.float32)


def test_shield_stops_a_command_into_a_wall_but_not_one_along_or_away_from_it():
    from autopath_data.evaluate.methods import CommandShield
    from autopath_data.evaluate.sensor import CrowdLidar

    robot = RobotConfig()
    shield = CommandShield(0.005, robot, CrowdLidar())
    s = RobotState(0.0, 0.0, 0.0, v=0.1)
    ahead = _wall_ranges(0.2 + 0.03)  # 3 cm ahead: braking from 0.2 m/s needs 4 cm
    assert not shield.safe(s, 0.2, 0.0, ahead)
    assert shield.safe(RobotState(0.0, 0.0, 0.0), 0.05, 0.0, ahead)  # 1 cm: stops short
    assert shield.safe(s, 0.0, 2.0, ahead)  # turning on the spot
    side = _wall_ranges(0.2 + 0.003, bearing=math.pi / 2)  # 3 mm to the left, inside 5 mm
    assert shield.safe(s, 0.2, 0.0, side)  # along it: no closer than now
    assert shield.safe(s, 0.2, -1.0, side)  # turning away from it
    assert not shield.safe(s, 0.2, 1.0, side)  # turning into it
    assert shield.safe(s, 0.5, 0.0, np.full_like(ahead, np.inf))  # nothing seen


def test_turn_only_turns_towards_the_carrot():
    pp = PurePursuit(TrackerConfig(), RobotConfig())
    s = RobotState(0.0, 0.0, 0.0)
    path = np.stack([np.linspace(0, 3, 31), np.full(31, 0.5)], 1)
    v, w = pp.follow(s, path, 0.5, turn_only=True)
    assert v == 0.0 and w > 0


def test_back_off_speed_is_the_plans_signed_speed_ahead_and_the_robot_reverses():
    """A back-off plan (velocities backwards along the heading) gives its speed
    ``speed_preview`` s ahead with a minus sign, whatever the heading; a robot with
    ``v_min`` = -0.3 reverses under it, one ``acc_max * dt`` step per period, and is clipped
    at -0.3."""
    tracker, robot = TrackerConfig(speed_preview=0.5), RobotConfig(v_min=-0.3)
    pp = PurePursuit(tracker, robot)
    t = np.linspace(0.0, 2.0, 21)
    speed = -np.minimum(t, 0.4)  # -0.4 m/s after 0.4 s
    for yaw in (0.0, 2.0):
        heading = np.array([math.cos(yaw), math.sin(yaw)])
        vel = speed[:, None] * heading
        v = pp.back_off_speed(RobotState(0.0, 0.0, yaw), t, np.zeros((21, 2)), vel)
        assert v == pytest.approx(-0.4)
    uni, s = Unicycle(robot), RobotState(0.0, 0.0, 0.0)
    got = []
    for _ in range(5):
        v, w = uni.limit(s, -0.4, 0.0)
        s, *_ = uni.step(s, v, w)
        got.append(s.v)
    np.testing.assert_allclose(got, [-0.1, -0.2, -0.3, -0.3, -0.3], atol=1e-12)
    assert s.x == pytest.approx(-0.1 * (0.1 + 0.2 + 0.3 + 0.3 + 0.3))


def test_pursuit_rollout_is_pure_pursuit_stepped_by_the_unicycle():
    """The batch rollout equals the scalar tracker and the robot's limits, period by period,
    on a held plan (the speed read ``speed_preview`` s ahead of each period's own time),
    interpolated to the trajectory's times."""
    tracker, robot = TrackerConfig(), RobotConfig()
    rollout = PursuitRollout(tracker, robot)
    uni = Unicycle(robot)
    rng = np.random.default_rng(0)
    times = np.linspace(0.0, 4.0, 50)
    tt = times[:, None, None]
    for _ in range(20):
        c = 4
        bend = rng.normal(0.0, 0.3, (c, 2))
        pos = tt * np.array([0.3, 0.0]) + 0.2 * tt**2 * bend[None] + 0.01 * tt**3
        vel = np.gradient(pos, times, axis=0)
        v0, w0 = rng.uniform(0.0, 0.5), rng.uniform(-1.0, 1.0)
        got = rollout(times, pos, vel, v0, w0, 1.0)
        k = int(np.searchsorted(times, 1.0, side="right"))
        assert got.shape == (k, c, 2)
        for j in range(c):
            s = RobotState(0.0, 0.0, 0.0, v0, w0)
            pts = [s.xy]
            for step in range(10):
                pp = PurePursuit(TrackerConfig(speed_preview=0.5 + step * robot.dt), robot)
                v, w = uni.limit(s, *pp.follow_trajectory(s, times, pos[:, j], vel[:, j]))
                s = uni.step(s, v, w)[0]
                pts.append(s.xy)
            pts = np.asarray(pts)
            tr = robot.dt * np.arange(len(pts))
            want = np.stack([np.interp(times[:k], tr, pts[:, i]) for i in range(2)], 1)
            np.testing.assert_allclose(got[:, j], want, atol=1e-12)


def test_pursuit_rollout_turns_on_the_spot_before_a_sideways_trajectory():
    """From a standstill, a trajectory leaving at 90 deg to the heading: the plan is 0.3 m
    away after 1 s; the unicycle first turns ((pi / 2 - 1 rad) at <= 2 rad/s) and is still
    within 0.2 m of its start."""
    times = np.linspace(0.0, 4.0, 50)
    pos = np.stack([np.zeros_like(times), 0.3 * times], -1)[:, None]
    vel = np.stack([np.zeros_like(times), np.full_like(times, 0.3)], -1)[:, None]
    got = PursuitRollout(TrackerConfig(), RobotConfig())(times, pos, vel, 0.0, 0.0, 1.0)
    k = len(got)
    assert np.hypot(*pos[k - 1, 0]) > 0.28
    assert np.hypot(*got[-1, 0]) < 0.2
    assert np.hypot(*got[2, 0]) < 1e-9  # still turning at t ~ 0.16 s
