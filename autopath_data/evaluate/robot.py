"""The robot: exact unicycle kinematics under TurtleBot2-like limits, and a pure-pursuit tracker.

Frames and units: world frame, metres, seconds, radians; yaw measured from +x, counter-
clockwise. A command (v, omega) is held for one control period, so the robot moves along an
exact circular arc of radius v / omega (a straight segment when omega = 0); :func:`integrate`
is that closed form, written with the chord (length ``v t sinc(omega t / 2)`` at the mid-arc
heading) so that it stays exact and stable as omega -> 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopath_data.evaluate.config import RobotConfig, TrackerConfig
from autopath_data.geometry import wrap_angle

MAX_CHORDS = 256


@dataclass(frozen=True)
class RobotState:
    """The robot's pose (x, y m; yaw rad, world frame) and the velocity (v m/s, omega rad/s)
    it held over the last control period (zero at the start of an episode)."""

    x: float
    y: float
    yaw: float
    v: float = 0.0
    omega: float = 0.0

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])

    @property
    def velocity(self) -> np.ndarray:
        """World-frame velocity [2] (m/s)."""
        return self.v * np.array([math.cos(self.yaw), math.sin(self.yaw)])


def _sinc_half(th: np.ndarray) -> np.ndarray:
    """sin(th / 2) / (th / 2), 1 at 0."""
    return np.sinc(np.asarray(th) / (2 * math.pi))


def integrate(x, y, yaw, v, omega, t):
    """Pose (x, y, yaw) after moving for ``t`` s at constant (v, omega) from (x, y, yaw);
    broadcasts over array arguments."""
    th = np.asarray(omega) * t
    chord = np.asarray(v) * t * _sinc_half(th)
    mid = np.asarray(yaw) + 0.5 * th
    return x + chord * np.cos(mid), y + chord * np.sin(mid), yaw + th


def chord_count(v: float, omega: float, t: float, tol: float) -> int:
    """Chords needed so that each one's sagitta (its largest distance to the arc) is <= tol."""
    th = abs(omega * t)
    if th < 1e-12 or abs(v) < 1e-12:
        return 1
    r = abs(v / omega)
    if r <= tol:
        return 1  # turning on the spot: the whole arc lies within tol of the centre
    half = math.acos(1.0 - tol / r)  # half the angle of a chord with sagitta tol
    return int(min(max(math.ceil(th / (2 * half)), 1), MAX_CHORDS))


def arc_points(state: RobotState, v: float, omega: float, t: float, tol: float):
    """Points [K + 1, 2] on the arc at equal time steps, their times [K + 1] (s) and the
    largest sagitta (m) of the K chords joining them (<= tol unless K hit MAX_CHORDS)."""
    k = chord_count(v, omega, t, tol)
    ts = np.linspace(0.0, t, k + 1)
    xs, ys, _ = integrate(state.x, state.y, state.yaw, v, omega, ts)
    th = abs(omega * t) / k
    sag = abs(v / omega) * (1 - math.cos(0.5 * th)) if abs(omega) > 1e-12 else 0.0
    return np.stack([xs, ys], 1), ts, float(sag)


def command_window(v, omega, v0, omega0, config: RobotConfig):
    """Commands (v, omega) clipped to the acceleration window around the held velocity
    (v0, omega0), then to the velocity bounds; broadcasts over arrays (finite inputs)."""
    dv, dw = config.acc_max * config.dt, config.alpha_max * config.dt
    v = np.minimum(np.maximum(v, v0 - dv), v0 + dv)
    omega = np.minimum(np.maximum(omega, omega0 - dw), omega0 + dw)
    v = np.minimum(np.maximum(v, config.v_min), config.v_max)
    omega = np.minimum(np.maximum(omega, -config.omega_max), config.omega_max)
    return v, omega


class Unicycle:
    """Limits and one control period of the robot (see :class:`RobotConfig`)."""

    def __init__(self, config: RobotConfig):
        self.config = config

    def limit(self, state: RobotState, v: float, omega: float) -> tuple[float, float]:
        """The command (v, omega) clipped to the acceleration window around the state's
        velocity, then to the velocity bounds. NaN commands become a stop."""
        v = 0.0 if not math.isfinite(v) else float(v)
        omega = 0.0 if not math.isfinite(omega) else float(omega)
        v, omega = command_window(v, omega, state.v, state.omega, self.config)
        return float(v), float(omega)

    def step(self, state: RobotState, v: float, omega: float):
        """Apply (v, omega) (already limited) for one period: the new state, the arc's points
        [K + 1, 2], their times [K + 1] and the chords' largest sagitta."""
        c = self.config
        pts, ts, sag = arc_points(state, v, omega, c.dt, c.arc_tol)
        x, y, yaw = integrate(state.x, state.y, state.yaw, v, omega, c.dt)
        new = RobotState(float(x), float(y), float(wrap_angle(float(yaw))), float(v), float(omega))
        return new, pts, ts, sag


def braking_arc(
    state: RobotState, v: float, omega: float, config: RobotConfig, step: float = 0.02
) -> np.ndarray:
    """Centre points [K, 2] (world frame, m, every <= ``step`` m, the start excluded) of the
    path the robot covers when it holds the (limited) command (v, omega) for one period and
    then brakes at ``acc_max`` to a stop along the same curvature; empty when v <= 0 (a
    turn on the spot keeps a disc where it is)."""
    if not v > 0:
        return np.zeros((0, 2))
    length = v * config.dt + v * v / (2.0 * config.acc_max)
    s = np.linspace(0.0, length, max(int(math.ceil(length / step)), 1) + 1)[1:]
    # unit speed along arc length: curvature omega / v
    xs, ys, _ = integrate(state.x, state.y, state.yaw, 1.0, omega / v, s)
    return np.stack([xs, ys], 1)


# ---------------------------------------------------------------------- tracking
def _arc_length(path: np.ndarray) -> np.ndarray:
    d = np.hypot(*np.diff(path, axis=0).T) if len(path) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(d)])


def point_along(path: np.ndarray, s: float) -> np.ndarray:
    """The point at arc length ``s`` (m) along the polyline ``path`` [M, 2] (clamped)."""
    cum = _arc_length(path)
    if len(path) == 1 or cum[-1] <= 0:
        return path[-1].copy()
    s = min(max(s, 0.0), cum[-1])
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(path) - 2))
    seg = cum[i + 1] - cum[i]
    u = 0.0 if seg <= 0 else (s - cum[i]) / seg
    return path[i] + u * (path[i + 1] - path[i])


class PurePursuit:
    """Pure pursuit of a path for a unicycle (see :class:`TrackerConfig`)."""

    def __init__(self, config: TrackerConfig, robot: RobotConfig):
        self.config = config
        self.robot = robot

    def follow(
        self,
        state: RobotState,
        path: np.ndarray,
        speed: float,
        lookahead: float | None = None,
        turn_only: bool = False,
    ) -> tuple[float, float]:
        """(v, omega) to follow ``path`` [M, 2] (world frame, starting near the robot) at
        ``speed`` m/s, the carrot ``lookahead`` m ahead (default: from the speed, see
        :class:`TrackerConfig`); a stop when the path is empty. ``turn_only``: v = 0, turning
        towards the carrot."""
        c = self.config
        p = np.asarray(path, dtype=np.float64).reshape(-1, 2)
        if len(p) == 0 or not np.isfinite(p).all():
            return 0.0, 0.0
        # start from the path point nearest the robot
        d = np.hypot(p[:, 0] - state.x, p[:, 1] - state.y)
        p = p[int(np.argmin(d)) :]
        look = (
            min(max(abs(speed) * c.lookahead_time, c.lookahead_min), c.lookahead_max)
            if lookahead is None
            else float(lookahead)
        )
        target = point_along(p, look)
        dx, dy = target[0] - state.x, target[1] - state.y
        dist = math.hypot(dx, dy)
        if dist < 1e-3:
            return 0.0, 0.0
        alpha = float(wrap_angle(math.atan2(dy, dx) - state.yaw))
        if turn_only or abs(alpha) > c.turn_in_place:
            return 0.0, c.k_turn * alpha
        v = max(speed, 0.0) * max(math.cos(alpha), 0.0)
        omega = 2.0 * v * math.sin(alpha) / max(dist, 1e-6)
        if v < 1e-3:
            omega = c.k_turn * alpha if dist > 0.05 else 0.0
        return v, omega

    def follow_trajectory(
        self,
        state: RobotState,
        times: np.ndarray,
        positions: np.ndarray,
        velocities: np.ndarray,
        turn_only: bool = False,
    ) -> tuple[float, float]:
        """(v, omega) to track a time-parametrised trajectory (times [T] s, positions and
        velocities [T, 2] world frame): the speed is the trajectory's ``speed_preview`` s ahead,
        the geometry is pursued as a path (``turn_only``: see :meth:`follow`)."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        vel = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
        if len(t) == 0 or len(vel) != len(t):
            return 0.0, 0.0
        t_ref = t[0] + self.config.speed_preview
        speed = float(
            np.interp(t_ref, t, np.hypot(vel[:, 0], vel[:, 1]), left=np.nan, right=np.nan)
        )
        if not math.isfinite(speed):
            speed = float(np.hypot(*vel[-1]))
        return self.follow(state, positions, min(speed, self.robot.v_max), turn_only=turn_only)

    def back_off_speed(self, state: RobotState, times: np.ndarray, positions: np.ndarray,
                       velocities: np.ndarray) -> float:  # fmt: skip
        """The signed speed (m/s, < 0 backwards) of a straight back-off trajectory (the
        planner's ``"back_off"`` fallback) ``speed_preview`` s ahead, along the heading."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        vel = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
        if len(t) == 0 or len(vel) != len(t):
            return 0.0
        along = vel[:, 0] * math.cos(state.yaw) + vel[:, 1] * math.sin(state.yaw)
        return float(np.interp(t[0] + self.config.speed_preview, t, along))


class PursuitRollout:
    """What the robot will do with each of C planned trajectories: :class:`PurePursuit` and
    :class:`Unicycle` run forward in closed form, vectorised over the batch.

    The planner hands its candidates in its own frame (robot at the origin, heading +x);
    each is tracked as :meth:`PurePursuit.follow_trajectory` tracks the chosen one (carrot
    from the nearest point, the trajectory's speed ``speed_preview`` s ahead, turning on the
    spot beyond ``turn_in_place``), held for ``horizon`` s without replanning, under the
    robot's limits, one control period at a time. The result is where the robot would be,
    at the trajectory's own times: a trajectory that leaves sideways from a standstill puts
    the robot there only after it has turned on the spot. The shield is not modelled.
    """

    def __init__(self, tracker: TrackerConfig, robot: RobotConfig):
        self.tracker = tracker
        self.robot = robot

    def __call__(self, times: np.ndarray, pos: np.ndarray, vel: np.ndarray, v: float,
                 omega: float, horizon: float) -> np.ndarray:  # fmt: skip
        """Positions [T', C, 2] (the robot's frame at t = 0, m) at the ``times`` [T] (s) up to
        ``horizon`` (T' of them) when the robot, moving at (``v``, ``omega``), tracks the
        trajectories ``pos`` / ``vel`` [T, C, 2] (m, m/s, that frame)."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        p = np.asarray(pos, dtype=np.float64)
        k = int(np.searchsorted(t, horizon, side="right"))
        n_t, n_c = p.shape[:2]
        if k == 0 or n_c == 0:
            return np.zeros((k, n_c, 2))
        c, r = self.tracker, self.robot
        dt = r.dt
        steps = max(int(math.ceil((t[k - 1] - t[0]) / dt - 1e-9)), 0)
        seg = np.hypot(*np.diff(p, axis=0).transpose(2, 0, 1))  # [T-1, C]
        cum = np.concatenate([np.zeros((1, n_c)), np.cumsum(seg, 0)], 0)  # [T, C]
        speed = np.hypot(vel[..., 0], vel[..., 1])  # [T, C]
        cols = np.arange(n_c)
        x = np.zeros(n_c)
        y = np.zeros(n_c)
        yaw = np.zeros(n_c)
        vv = np.full(n_c, float(v))
        ww = np.full(n_c, float(omega))
        out = [np.stack([x, y], 1)]
        for j in range(steps):
            # the trajectory's speed speed_preview s ahead (its last one beyond the end)
            tj = t[0] + j * dt + c.speed_preview
            i = int(np.clip(np.searchsorted(t, tj, side="right") - 1, 0, n_t - 2))
            u = min(max((tj - t[i]) / (t[i + 1] - t[i]), 0.0), 1.0) if tj <= t[-1] else 1.0
            sp = np.minimum((1 - u) * speed[i] + u * speed[i + 1], r.v_max)
            look = np.clip(sp * c.lookahead_time, c.lookahead_min, c.lookahead_max)
            near = np.argmin((p[..., 0] - x) ** 2 + (p[..., 1] - y) ** 2, 0)  # [C]
            s = np.minimum(cum[near, cols] + look, cum[-1])
            idx = np.clip((cum <= s[None]).sum(0) - 1, 0, n_t - 2)
            s0, s1 = cum[idx, cols], cum[idx + 1, cols]
            f = np.where(s1 > s0, (s - s0) / np.where(s1 > s0, s1 - s0, 1.0), 0.0)[:, None]
            target = p[idx, cols] + f * (p[idx + 1, cols] - p[idx, cols])
            dx, dy = target[:, 0] - x, target[:, 1] - y
            dist = np.hypot(dx, dy)
            alpha = wrap_angle(np.arctan2(dy, dx) - yaw)
            v_cmd = sp * np.maximum(np.cos(alpha), 0.0)
            w_cmd = 2.0 * v_cmd * np.sin(alpha) / np.maximum(dist, 1e-6)
            creep = v_cmd < 1e-3
            w_cmd = np.where(creep, np.where(dist > 0.05, c.k_turn * alpha, 0.0), w_cmd)
            spin = np.abs(alpha) > c.turn_in_place
            v_cmd = np.where(spin, 0.0, v_cmd)
            w_cmd = np.where(spin, c.k_turn * alpha, w_cmd)
            here = dist < 1e-3
            v_cmd = np.where(here, 0.0, v_cmd)
            w_cmd = np.where(here, 0.0, w_cmd)
            vv, ww = command_window(v_cmd, w_cmd, vv, ww, r)  # Unicycle.limit
            x, y, yaw = integrate(x, y, yaw, vv, ww, dt)
            out.append(np.stack([x, y], 1))
        roll = np.asarray(out)  # [steps + 1, C, 2] at t[0] + j dt
        tr = t[0] + dt * np.arange(len(roll))
        tq = t[:k]
        j = np.clip(np.searchsorted(tr, tq, side="right") - 1, 0, max(len(roll) - 2, 0))
        if len(roll) == 1:
            return np.repeat(roll, k, 0)
        g = np.clip((tq - tr[j]) / dt, 0.0, 1.0)[:, None, None]
        return (1 - g) * roll[j] + g * roll[j + 1]
