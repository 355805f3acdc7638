"""Exact swept collision checks of one control period: robot disc vs obstacles and pedestrians.

Static obstacles: the robot's arc over the period is cut into chords whose sagitta is at most
``arc_tol`` (:func:`~autopath_data.evaluate.robot.arc_points`) and the package's python-fcl
check (:func:`~autopath_data.worlds.collision.check_path`) sweeps a disc of radius
``radius + sagitta`` along them: every point of the true swept disc lies inside that sweep,
so a contact anywhere between two control instants is caught (a grazing one included), and
the check is conservative by at most the sagitta (1e-4 m by default). Leaving the world's
bounds counts as a static collision.

Pedestrians: each moves in a straight line at constant velocity over the period (that is how
the social-force integrator moves them), the robot along the chords at constant speed, so
on each chord the robot-pedestrian offset is linear in time and its minimum norm has a
closed form (:func:`min_moving_distance`); contact when it is below the two radii (+ sagitta).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopath_data.worlds.collision import FclScene, check_path
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World


def min_moving_distance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray):
    """Smallest distance [...] between points moving linearly from a0 to a1 and from b0 to b1
    over the same time interval (arrays [..., 2]), and the time fraction [...] in [0, 1] where
    it occurs."""
    d0 = np.asarray(a0, dtype=np.float64) - np.asarray(b0, dtype=np.float64)
    dd = (np.asarray(a1, dtype=np.float64) - np.asarray(b1, dtype=np.float64)) - d0
    den = (dd * dd).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(den > 1e-300, -(d0 * dd).sum(-1) / np.where(den > 1e-300, den, 1.0), 0.0)
    u = np.clip(u, 0.0, 1.0)
    m = d0 + u[..., None] * dd
    return np.hypot(m[..., 0], m[..., 1]), u


@dataclass(frozen=True)
class StepCheck:
    """One period's verdict. ``kind``: None, ``"static"`` (an obstacle or the bounds) or
    ``"pedestrian"``; ``pedestrian``: the index of the pedestrian hit (-1 if none);
    ``ped_gap`` (m): the smallest distance between the robot's and any pedestrian's disc
    edges over the period (inf without pedestrians)."""

    kind: str | None
    pedestrian: int = -1
    ped_gap: float = float("inf")


class CollisionChecker:
    """Swept checks of a disc robot of ``radius`` m in ``world`` (fcl scene built once)."""

    def __init__(self, world: World, radius: float):
        self.world = world
        self.radius = float(radius)
        self.scene = FclScene.from_world(world)

    def static(self, points: np.ndarray, sagitta: float = 0.0) -> bool:
        """True when a disc of ``radius + sagitta`` swept along the polyline ``points`` [K, 2]
        meets an obstacle, or its centre comes closer than ``radius`` to the bounds."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if not self.world.in_bounds(p, margin=self.radius).all():
            return True
        fp = Footprint("disc", radius=self.radius + max(float(sagitta), 0.0))
        return bool(check_path(self.scene, p, fp).collision)

    def pedestrians(
        self,
        points: np.ndarray,
        times: np.ndarray,
        ped0: np.ndarray,
        ped1: np.ndarray,
        ped_radius: float,
        sagitta: float = 0.0,
    ) -> tuple[int, float]:
        """(index of a pedestrian met, -1 if none; smallest edge-to-edge gap in m) for the
        robot along ``points`` [K + 1, 2] at ``times`` [K + 1] (s, from 0 to the period) while
        each pedestrian moves linearly from ``ped0`` [P, 2] to ``ped1`` [P, 2]."""
        if ped0 is None or len(ped0) == 0:
            return -1, float("inf")
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        ts = np.asarray(times, dtype=np.float64).reshape(-1)
        p0, p1 = np.asarray(ped0, dtype=np.float64), np.asarray(ped1, dtype=np.float64)
        period = ts[-1] if ts[-1] > 0 else 1.0
        u = (ts / period)[:, None, None]  # [K + 1, 1, 1]
        ped_t = p0[None] + u * (p1 - p0)[None]  # pedestrians at each chord end [K + 1, P, 2]
        if len(pts) == 1:
            d = np.hypot(*(pts[0][None] - p0).T)[None]
        else:
            d, _ = min_moving_distance(pts[:-1, None], pts[1:, None], ped_t[:-1], ped_t[1:])
        per_ped = d.min(0)
        gap = per_ped - self.radius - ped_radius
        k = int(np.argmin(gap))
        hit = gap[k] < max(float(sagitta), 0.0)
        return (k if hit else -1), float(gap[k])

    def check(
        self,
        points: np.ndarray,
        times: np.ndarray,
        sagitta: float,
        ped0: np.ndarray | None = None,
        ped1: np.ndarray | None = None,
        ped_radius: float = 0.0,
    ) -> StepCheck:
        """Both checks for one control period (static first)."""
        k, gap = self.pedestrians(points, times, ped0, ped1, ped_radius, sagitta)
        if self.static(points, sagitta):
            return StepCheck("static", -1, gap)
        if k >= 0:
            return StepCheck("pedestrian", k, gap)
        return StepCheck(None, -1, gap)

    def clearance(self, xy: np.ndarray) -> float:
        """Static clearance (m) of the disc at ``xy`` (the SDF minus the radius)."""
        return float(self.world.signed_distance(np.asarray(xy).reshape(1, 2))[0] - self.radius)
