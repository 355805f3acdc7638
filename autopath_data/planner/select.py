"""Feasibility, the selection cost and the behaviour when nothing is feasible (robot frame).

A refined trajectory is **feasible** when, after its projection, no point is more than
``obstacle_tol`` (m) from the constraint set's obstacle part (the distance the projection would
still move it out of an inflated scan point; the fixed first point is exempt), and its speed
and acceleration exceed ``v_max`` / ``a_max`` by at most ``speed_tol`` / ``accel_tol``, and
(``optimizer.visibility``) no point after the first is unseen (:class:`~.priest.Visibility`).
The optimiser works on the scan thinned to one point per ``voxel``; the planner confirms the
feasible candidates against every scan point (same tolerance).

The **selection cost** (:class:`~autopath_data.planner.config.CostConfig`, lower is better)::

    J = goal * |p(T) - g| / rho                         progress to the nominal goal g
      + smooth * mean_t |a_t|^2 / a_max^2               smoothness
      + clearance * mean_t max(0, 1 - c_t / safe)       clearance c_t (m) beyond the inflation
      + speed * mean_t ((|v_t| - v_nom) / v_nom)^2       nominal speed
      + residual * r / sqrt(N)                           PRIEST's residual norm r (m)
      + unseen * (fraction of points the scan did not see)   behind seen surfaces
      + consistency * mean_t |p_t - q_t| / rho           the last plan q, shifted to now

The chosen trajectory is the feasible one of least J. When none is feasible ``plan`` returns
(``PlannerConfig.on_infeasible``): ``"stop"`` a braking trajectory (:func:`braking`),
``"least_violating"`` the candidate of least residual, or ``"keep_last"`` the previous plan
shifted to now if it is still feasible against the new scan (else braking).

With ``PlannerConfig.retime`` the chosen trajectory is driven again along its own path as fast
as ``v_nominal`` and ``a_max`` allow (:func:`retime_along`) and replaces the chosen one when it
passes the same checks (``Planner``).

The **consistency** term (:func:`plan_deviation`) ties a cycle to the last one: q is the
previous cycle's chosen trajectory (when it was a plan, not a braking fallback) read at the
same absolute times, held at its end beyond it. Without it the choice may flip from one side
of a pedestrian to the other between cycles (the plan's direction 1.2 s ahead changed by
12.7 deg per cycle on average in successful crowd55 episodes), and a unicycle that has to
turn before it can leave sideways then never leaves (docs/evaluation.md).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from autopath_data.planner.config import CostConfig, OptimizerConfig, PlatformConfig
from autopath_data.planner.priest import ObstacleSet, Projected, Visibility


def plan_deviation(pos: np.ndarray, times: np.ndarray, last: np.ndarray | None,
                   shift: float) -> np.ndarray:  # fmt: skip
    """[C] mean distance (m) over the points after the first between trajectories ``pos``
    [T, C, 2] at ``times`` [T] (s from now) and the last plan ``last`` [T, 2] (same frame,
    sampled at ``times`` from ``shift`` s ago), read at the same absolute times (``times +
    shift`` on its clock, held at its end beyond it); zeros without a last plan."""
    if last is None or pos.shape[0] < 2:
        return np.zeros(pos.shape[1])
    t = np.asarray(times, dtype=np.float64)
    q = np.stack([np.interp(t + shift, t, last[:, 0]), np.interp(t + shift, t, last[:, 1])], -1)
    d = np.hypot(pos[1:, :, 0] - q[1:, None, 0], pos[1:, :, 1] - q[1:, None, 1])
    return d.mean(0)


def point_clearance(
    pos: np.ndarray, obstacles: ObstacleSet | None, reach: float, distance: bool = True
):
    """(metric [N, C], distance [N, C] m) of trajectory points [N, C, 2]: the ellipse metric
    and the Euclidean distance to the nearest scan point within ``reach`` (inf beyond)."""
    shape = pos.shape[:2]
    if obstacles is None or not len(obstacles):
        return np.full(shape, np.inf), np.full(shape, np.inf)
    m, _, d = obstacles.query(pos.reshape(-1, 2), reach, distance)
    return m.reshape(shape), d.reshape(shape)


def trajectory_costs(
    proj: Projected,
    goal: np.ndarray,
    rho: float,
    obstacles: ObstacleSet | None,
    platform: PlatformConfig,
    cost: CostConfig,
    visibility: Visibility | None = None,
) -> np.ndarray:
    """The selection cost J [C] of a projected batch (see the module docstring)."""
    pos, vel, acc = proj.pos, proj.vel, proj.acc
    n = pos.shape[0]
    inner = min(platform.inflation)
    # Only a metric m < 1 + safe / inner gives a clearance c_t = (m - 1) inner < safe, i.e. a
    # cost; farther points read inf (c_t = safe, no cost).
    if obstacles is None or not len(obstacles):
        m = np.full(pos.shape[:2], np.inf)
    else:
        lim = 1.0 + cost.safe_distance / inner
        m = obstacles.metric_below(pos.reshape(-1, 2), lim).reshape(pos.shape[:2])
    clr = np.where(np.isfinite(m), (m - 1.0) * inner, cost.safe_distance)
    j_goal = np.hypot(*(pos[-1] - np.asarray(goal)[None]).T) / max(rho, 1e-6)
    j_smooth = (acc[..., 0] ** 2 + acc[..., 1] ** 2).mean(0) / platform.a_max**2
    j_clear = np.maximum(0.0, 1.0 - clr[1:] / cost.safe_distance).mean(0)
    speed = np.sqrt(vel[..., 0] ** 2 + vel[..., 1] ** 2)
    j_speed = (((speed - platform.v_nominal) / platform.v_nominal) ** 2).mean(0)
    j_unseen = unseen_points(pos, visibility).mean(0) if visibility is not None else 0.0
    return (
        cost.unseen * j_unseen
        + cost.goal * j_goal
        + cost.smooth * j_smooth
        + cost.clearance * j_clear
        + cost.speed * j_speed
        + cost.residual * proj.residual / np.sqrt(n)
    )


def unseen_points(pos: np.ndarray, visibility: Visibility | None) -> np.ndarray:
    """bool [N, C]: trajectory points [N, C, 2] the scan did not see (the first never)."""
    if visibility is None:
        return np.zeros(pos.shape[:2], bool)
    u = visibility.unseen(pos)
    u[0] = False
    return u


def start_depth(points: np.ndarray, inflation: tuple[float, float]) -> float:
    """How deep (m) the robot's own position, the robot-frame origin, lies inside the nearest
    inflated scan point of ``points`` [B, 2] (robot frame; 0 when outside every one). Only
    the points within the larger semi-axis can contain it, so only those are indexed."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    reach = max(inflation)
    near = p[np.isfinite(p).all(1)]
    near = near[np.hypot(near[:, 0], near[:, 1]) < reach]
    if not len(near):
        return 0.0
    m, _ = point_clearance(
        np.zeros((1, 1, 2)), ObstacleSet(near, inflation, 0.0, reach), reach, False
    )
    return float(max(0.0, (1.0 - float(m.min())) * min(inflation)))


def obstacle_tolerance(opt: OptimizerConfig, depth0: float) -> float:
    """The obstacle tolerance (m) of this cycle: ``obstacle_tol``, or with ``escape`` the start's
    own depth ``depth0`` when that is larger (see :class:`OptimizerConfig`)."""
    return max(opt.obstacle_tol, depth0) if opt.escape else opt.obstacle_tol


def feasible_mask(
    proj: Projected,
    opt: OptimizerConfig,
    visibility: Visibility | None = None,
    obstacle_tol: float | None = None,
) -> np.ndarray:
    """bool [C]: obstacle push <= ``obstacle_tol`` (default ``opt.obstacle_tol``), speed /
    acceleration excess within tolerance, and (with ``visibility``) no unseen point."""
    tol = opt.obstacle_tol if obstacle_tol is None else obstacle_tol
    ok = (
        (proj.push <= tol)
        & (proj.speed_excess <= opt.speed_tol)
        & (proj.accel_excess <= opt.accel_tol)
    )
    if visibility is not None:
        ok &= ~unseen_points(proj.pos, visibility).any(0)
    return ok


def braking(times: np.ndarray, v0: np.ndarray, a_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(positions [T, 2], velocities [T, 2]) of braking at ``a_max`` from velocity ``v0`` [2]
    (robot frame, from the origin) along its direction, then standing still."""
    v0 = np.asarray(v0, dtype=np.float64)
    speed = float(np.hypot(*v0))
    t = np.asarray(times, dtype=np.float64)
    if speed < 1e-9:
        return np.zeros((len(t), 2)), np.zeros((len(t), 2))
    u = v0 / speed
    t_stop = speed / a_max
    tc = np.minimum(t, t_stop)
    s = speed * tc - 0.5 * a_max * tc**2
    v = np.maximum(speed - a_max * t, 0.0)
    return s[:, None] * u, v[:, None] * u


def back_off(
    times: np.ndarray, v0: float, a_max: float, speed: float, length: float, dt: float = 0.005
) -> tuple[np.ndarray, np.ndarray]:
    """(positions [T, 2], velocities [T, 2]) of backing straight off along -x (robot frame,
    from the origin, heading +x): from the signed speed ``v0`` (m/s along x), at most
    ``a_max`` m/s^2, towards -``speed`` m/s, slowing in time to stand still ``length`` m
    behind the start (integrated every ``dt`` s, then sampled at ``times``)."""
    t = np.asarray(times, dtype=np.float64)
    n = max(int(math.ceil(float(t[-1]) / dt)), 1) if len(t) else 1
    x = np.zeros(n + 1)
    v = np.zeros(n + 1)
    x[0], v[0] = 0.0, float(v0)
    dv = a_max * dt
    for k in range(n):
        left = max(length + x[k], 0.0)  # distance still allowed backwards
        target = -min(speed, math.sqrt(2.0 * a_max * left))
        v[k + 1] = min(max(target, v[k] - dv), v[k] + dv)
        x[k + 1] = x[k] + 0.5 * (v[k] + v[k + 1]) * dt
    grid = dt * np.arange(n + 1)
    xs = np.interp(t, grid, x)
    vs = np.interp(t, grid, v)
    zero = np.zeros_like(xs)
    return np.stack([xs, zero], 1), np.stack([vs, zero], 1)


def retrace_length(trail: np.ndarray, limit: float, tol: float, step: float = 0.01) -> float:
    """How far (m, up to ``limit``) the robot may back straight off along -x (robot frame)
    and stay within ``tol`` m of ``trail`` [N, 2], the polyline of its own earlier positions
    (same frame, oldest first): ground its footprint has already covered, so free of static
    obstacles even where the LiDAR's blind sector hides them. 0 without a trail."""
    p = np.asarray(trail, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2 or limit <= 0:
        return 0.0
    s = np.arange(0.0, limit + 0.5 * step, step)
    q = np.stack([-s, np.zeros_like(s)], 1)
    a, b = p[:-1], p[1:]
    ab = b - a
    den = np.maximum((ab**2).sum(1), 1e-12)
    u = np.clip((((q[:, None] - a[None]) * ab[None]).sum(2)) / den[None], 0.0, 1.0)
    d = np.hypot(*(q[:, None] - (a[None] + u[..., None] * ab[None])).transpose(2, 0, 1)).min(1)
    bad = np.flatnonzero(d > tol)
    if not len(bad):
        return float(min(s[-1], limit))
    return float(s[bad[0] - 1]) if bad[0] > 0 else 0.0


def retime_along(
    pos: np.ndarray,
    times: np.ndarray,
    v0: float,
    v_target: np.ndarray | float,
    a_max: float,
    ds: float = 0.005,
) -> tuple[np.ndarray, np.ndarray] | None:
    """(positions [T, 2], velocities [T, 2]) of driving along the geometry of the trajectory
    ``pos`` [T, 2] (robot frame, from its first point) as fast as ``v_target`` m/s allows (a
    number, or one per point of ``pos``: the speed wanted where the trajectory is then),
    starting at ``v0`` m/s, with the total acceleration (along the path and ``v^2 kappa``
    across it) at most ``a_max`` m/s^2, and standing still at the path's end; sampled at
    ``times`` [T] (s from now). The path is cut every ``ds`` m and the speed profile is the
    classic forward / backward pass over it. None when the path is shorter than ``ds``."""
    p = np.asarray(pos, dtype=np.float64).reshape(-1, 2)
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    seg = np.hypot(*np.diff(p, axis=0).T)
    s_pts = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(s_pts[-1])
    if length < ds or len(p) < 3:
        return None
    keep = np.concatenate([[True], seg > 1e-9])  # repeated points have no direction
    s_pts, p = s_pts[keep], p[keep]
    want = np.broadcast_to(np.asarray(v_target, dtype=np.float64), (len(pos),))[keep]
    n = max(int(math.ceil(length / ds)), 2)
    s = np.linspace(0.0, length, n + 1)
    h = length / n
    q = np.stack([np.interp(s, s_pts, p[:, 0]), np.interp(s, s_pts, p[:, 1])], -1)
    d = np.gradient(q, h, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    # curvature over +-2 cm, so the polyline's kinks between samples do not read as turns
    w = max(int(round(0.02 / h)), 1)
    idx = np.arange(n + 1)
    lo, hi = np.maximum(idx - w, 0), np.minimum(idx + w, n)
    kappa = np.abs(heading[hi] - heading[lo]) / np.maximum(s[hi] - s[lo], 1e-12)
    vlim = np.minimum(np.interp(s, s_pts, want), np.sqrt(a_max / np.maximum(kappa, 1e-12)))
    v = _speed_profile(vlim, kappa, h, max(float(v0), 0.0), float(a_max))
    dt = 2.0 * h / np.maximum(v[:-1] + v[1:], 1e-9)
    t_s = np.concatenate([[0.0], np.cumsum(dt)])
    at = np.interp(t - t[0], t_s, s)  # beyond the end: standing at it
    out = np.stack([np.interp(at, s_pts, p[:, 0]), np.interp(at, s_pts, p[:, 1])], -1)
    u = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]
    speed = np.interp(at, s, v)
    vel = speed[:, None] * np.stack([np.interp(at, s, u[:, 0]), np.interp(at, s, u[:, 1])], -1)
    return out, vel


@nb.njit(cache=True)
def _speed_profile(vlim, kappa, h, v0, a_max):
    """Speeds at the points of a path cut every ``h`` m: at most ``vlim``, 0 at the end, ``v0``
    at the start, with the acceleration along the path what ``a_max`` leaves beside the
    ``v^2 kappa`` across it (backward pass: able to slow down; forward: to speed up)."""
    n = len(vlim) - 1
    v = vlim.copy()
    v[n] = 0.0
    for k in range(n - 1, -1, -1):
        a = math.sqrt(max(a_max * a_max - (v[k + 1] * v[k + 1] * kappa[k + 1]) ** 2, 0.0))
        v[k] = min(v[k], math.sqrt(v[k + 1] * v[k + 1] + 2.0 * a * h))
    v[0] = v0  # the robot's speed now, whatever the path allows
    for k in range(n):
        a = math.sqrt(max(a_max * a_max - (v[k] * v[k] * kappa[k]) ** 2, 0.0))
        v[k + 1] = min(v[k + 1], math.sqrt(v[k] * v[k] + 2.0 * a * h))
    return v
