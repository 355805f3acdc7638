"""The robot's LiDAR in closed loop: the dataset's ray caster, seeing pedestrians too.

The canonical transform's :class:`~autopath_data.canonical.lidar.Lidar` traces a world's
analytic elements (circles and segments). Here the pedestrians' discs are appended to the
world's circles and the same compiled kernel traces the lot, so static obstacles are seen
exactly as in the data and pedestrians as discs of their radius. Ranges are float32 (m) in
the robot frame, beam k at ``LidarConfig.angles()[k]``, ``inf`` = no return; noise and
dropout as configured (they need an ``rng``).
"""

from __future__ import annotations

import math

import numpy as np

from autopath_data.canonical.config import LidarConfig
from autopath_data.canonical.lidar import Lidar
from autopath_data.worlds.world import World


class CrowdLidar:
    """A planar LiDAR (``config``) that sees the world and a set of moving discs."""

    def __init__(self, config: LidarConfig | None = None):
        self.lidar = Lidar(config)
        self.angles = self.lidar.angles  # [B] rad, robot frame
        self._cos, self._sin = np.cos(self.angles), np.sin(self.angles)

    def scan(
        self,
        world: World,
        pose: np.ndarray,
        discs: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Ranges [B] float32 (m) from the world pose (x, y, yaw), seeing ``world`` and the
        discs [P, 3] (x, y, radius; m, world frame)."""
        return self.lidar.scan(world, np.asarray(pose, np.float64).reshape(1, 3), rng,
                               discs=discs)[0]  # fmt: skip

    def points_world(self, ranges: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """World-frame hit points [H, 2] of the finite ranges of one scan from ``pose``."""
        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        ok = np.isfinite(r)
        x, y, yaw = (float(v) for v in np.asarray(pose).reshape(3))
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly = r[ok] * self._cos[ok], r[ok] * self._sin[ok]
        return np.stack([x + c * lx - s * ly, y + s * lx + c * ly], 1)
