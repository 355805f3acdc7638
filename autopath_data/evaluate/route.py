"""The global reference route and the nominal local goal advanced along it (Stage II protocol).

The route to a waypoint is the package's exact grid Eikonal path (:mod:`autopath_data.solvers.fmm`,
the expert that made the data) on the static map, for the robot's disc with ``margin`` m of
extra clearance (retried with none when no such path exists). When the waypoint cannot be
reached at all the route is the straight segment and ``reachable`` is False (the classical
methods then know there is no way; the learned planner still gets a local goal).

The nominal local goal is the route point ``rho`` m of arc length beyond the robot's
projection on the route, or with ``line_of_sight`` the farthest route point within that
distance that the robot's footprint could reach in a straight line on the static map. The
projection only moves forward, and only within a window ahead of the last one, so a route
that doubles back is not shortcut.

:class:`Replanner` decides when the route is planned again from the robot's position (off the
route, or no progress; see :class:`~autopath_data.evaluate.config.RouteConfig`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopath_data.evaluate.config import RouteConfig
from autopath_data.solvers.base import Status
from autopath_data.solvers.fmm import FmmConfig, FmmSolver
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

SEARCH_BACK = 0.5  # m of route behind the last projection searched for the robot
SEARCH_AHEAD = 2.0  # m ahead
SIGHT_STEP = 0.05  # m: line-of-sight candidates along the route and samples along a segment


@dataclass
class Route:
    """A polyline ``points`` [M, 2] (m, world frame) from the start to the waypoint."""

    points: np.ndarray
    reachable: bool = True
    margin: float = 0.0

    def __post_init__(self) -> None:
        p = np.asarray(self.points, dtype=np.float64).reshape(-1, 2)
        if len(p) == 1:
            p = np.concatenate([p, p])
        self.points = p
        seg = np.hypot(*np.diff(p, axis=0).T)
        self.cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.progress = 0.0  # arc length (m) of the robot's last projection
        self.offset = 0.0  # distance (m) of the robot from the route at its last projection

    @property
    def length(self) -> float:
        """Arc length (m)."""
        return float(self.cum[-1])

    def point_at(self, s: float) -> np.ndarray:
        """The point [2] at arc length ``s`` (clamped to the route)."""
        return self.points_at(np.array([s], dtype=np.float64))[0]

    def points_at(self, s: np.ndarray) -> np.ndarray:
        """The points [K, 2] at arc lengths ``s`` [K] (each clamped to the route)."""
        s = np.clip(np.asarray(s, dtype=np.float64).reshape(-1), 0.0, self.length)
        i = np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.points) - 2)
        seg = self.cum[i + 1] - self.cum[i]
        u = np.where(seg > 0, (s - self.cum[i]) / np.where(seg > 0, seg, 1.0), 0.0)
        return self.points[i] + u[:, None] * (self.points[i + 1] - self.points[i])

    def project(self, xy: np.ndarray) -> float:
        """Arc length of the route point nearest ``xy`` within the search window around the
        last projection; the projection never moves back. Updates ``progress``."""
        q = np.asarray(xy, dtype=np.float64).reshape(2)
        lo, hi = self.progress - SEARCH_BACK, self.progress + SEARCH_AHEAD
        i0 = max(int(np.searchsorted(self.cum, lo, side="right")) - 1, 0)
        i1 = min(int(np.searchsorted(self.cum, hi, side="left")) + 1, len(self.points) - 1)
        a, b = self.points[i0:i1], self.points[i0 + 1 : i1 + 1]
        if len(a) == 0:
            return self.progress
        d = b - a
        dd = np.maximum((d * d).sum(1), 1e-300)
        u = np.clip(((q - a) * d).sum(1) / dd, 0.0, 1.0)
        foot = a + u[:, None] * d
        dist = np.hypot(*(foot - q).T)
        k = int(np.argmin(dist))
        self.offset = float(dist[k])
        s = self.cum[i0 + k] + u[k] * np.sqrt(dd[k])
        self.progress = max(self.progress, float(s))
        return self.progress

    def local_goal(self, xy: np.ndarray, rho: float, sees=None) -> np.ndarray:
        """The nominal local goal [2]: ``rho`` m of route beyond the robot's projection; with
        ``sees`` (``sees(xy, points [K, 2]) -> bool [K]``), the farthest route point within
        that distance which ``sees`` clears (the rho point when it clears none)."""
        s0 = self.project(xy)
        goal = self.point_at(s0 + rho)
        if sees is None or bool(sees(xy, goal[None])[0]):
            return goal
        s_end = min(s0 + rho, self.length)
        ss = np.arange(s_end, s0, -SIGHT_STEP)[1:]
        if not len(ss):
            return goal
        cand = self.points_at(ss)
        ok = np.flatnonzero(sees(xy, cand))
        return cand[ok[0]] if len(ok) else goal

    def remaining(self) -> np.ndarray:
        """The route [M', 2] from the last projection on (its first point on the route)."""
        s = self.progress
        i = int(np.searchsorted(self.cum, s, side="right"))
        return np.concatenate([self.point_at(s)[None], self.points[i:]])


class RoutePlanner:
    """FMM routes in one world for a disc of ``radius`` m (solver state cached per world)."""

    def __init__(self, world: World, radius: float, config: RouteConfig):
        self.world = world
        self.footprint = Footprint("disc", radius=radius)
        self.config = config
        margins = [config.margin] + ([0.0] if config.margin > 0 else [])
        self._solvers = [FmmSolver(FmmConfig(margin=m)) for m in margins]

    def sees(self, xy: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Bool [K]: the footprint swept along the straight segment from ``xy`` [2] to each of
        ``points`` [K, 2] stays clear of the static map (SDF >= radius at samples every
        ``SIGHT_STEP`` m; the start itself is not checked)."""
        a = np.asarray(xy, dtype=np.float64).reshape(1, 2)
        b = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        n = max(int(np.ceil(np.hypot(*(b - a).T).max(initial=0.0) / SIGHT_STEP)), 1)
        u = np.linspace(0.0, 1.0, n + 1)[1:]
        pts = a[:, None, :] + u[None, :, None] * (b - a)[:, None, :]  # [K, n, 2]
        d = self.world.signed_distance(pts.reshape(-1, 2)).reshape(len(b), n)
        return (d >= self.footprint.radius).all(1)

    def route(self, start: np.ndarray, goal: np.ndarray) -> Route:
        """The route from ``start`` [2] to ``goal`` [2] (see the module docstring)."""
        s = np.asarray(start, dtype=np.float64).reshape(1, 2)
        g = np.asarray(goal, dtype=np.float64).reshape(1, 2)
        for solver in self._solvers:
            batch = solver.plan(self.world, s, g, self.footprint)
            if batch.status[0] == Status.OK and len(batch.paths[0]) >= 2:
                pts = np.asarray(batch.paths[0], dtype=np.float64)
                pts[0], pts[-1] = s[0], g[0]
                return Route(pts, reachable=True, margin=solver.config.margin)
        return Route(np.concatenate([s, g]), reachable=False)


class Replanner:
    """When to plan the route again (:class:`RouteConfig`'s ``replan_*`` triggers); ``due`` is
    asked once per control cycle after the route's projection was updated."""

    def __init__(self, config: RouteConfig):
        self.config = config
        self.restart(0.0, 0.0)

    def restart(self, t: float, progress: float) -> None:
        """A new route (or leg) starts at time ``t`` (s) with ``progress`` m done."""
        self.since = t  # last (re)plan
        self.mark_t, self.mark_s = t, progress  # the stall window's start

    def due(self, t: float, route: Route) -> str | None:
        """``"offset"`` / ``"stall"`` when the route should be planned again at time ``t``,
        else None."""
        c = self.config
        if route.progress - self.mark_s >= c.stall_distance:
            self.mark_t, self.mark_s = t, route.progress
        if t - self.since < c.replan_period - 1e-9:
            return None
        if c.replan_offset > 0 and route.offset > c.replan_offset:
            return "offset"
        if c.replan_stall > 0 and t - self.mark_t >= c.replan_stall - 1e-9:
            return "stall"
        return None
