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
from autopath_data.canonical.lidar import _cast, world_elements
from autopath_data.errors import ConfigError
from autopath_data.worlds.world import World


class CrowdLidar:
    """A planar LiDAR (``config``) that sees the world and a set of moving discs."""

    def __init__(self, config: LidarConfig | None = None):
        self.config = config if config is not None else LidarConfig()
        self.angles = self.config.angles()
        self._cos, self._sin = np.cos(self.angles), np.sin(self.angles)

    @property
    def beams(self) -> int:
        return self.config.beams

    def scan(
        self,
        world: World,
        pose: np.ndarray,
        discs: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Ranges [B] float32 (m) from the world pose (x, y, yaw), seeing ``world`` and the
        discs [P, 3] (x, y, radius; m, world frame)."""
        cfg = self.config
        p = np.asarray(pose, dtype=np.float64).reshape(3)
        circ, seg = world_elements(world)
        if discs is not None and len(discs):
            circ = np.ascontiguousarray(
                np.concatenate([circ, np.asarray(discs, dtype=np.float64).reshape(-1, 3)], 0)
            )
        out = np.empty((1, cfg.beams), dtype=np.float64)
        _cast(p[0:1].copy(), p[1:2].copy(), p[2:3].copy(), circ, seg,
              math.radians(-0.5 * cfg.fov_deg), math.radians(cfg.resolution_deg),
              cfg.beams, cfg.range_min, cfg.range_max, np.zeros(1), False,
              np.zeros(4), out)  # fmt: skip
        r = out[0]
        if cfg.noise_std > 0 or cfg.dropout > 0:
            if rng is None:
                raise ConfigError("sensor.lidar", "noise_std / dropout need an rng")
            hit = np.isfinite(r)
            if cfg.noise_std > 0:
                noisy = r + rng.normal(0.0, cfg.noise_std, r.shape)
                r = np.where(hit, np.clip(noisy, cfg.range_min, cfg.range_max), r)
            if cfg.dropout > 0:
                r = r.copy()
                r[rng.random(r.shape) < cfg.dropout] = np.inf
        return r.astype(np.float32)

    def points_world(self, ranges: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """World-frame hit points [H, 2] of the finite ranges of one scan from ``pose``."""
        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        ok = np.isfinite(r)
        x, y, yaw = (float(v) for v in np.asarray(pose).reshape(3))
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly = r[ok] * self._cos[ok], r[ok] * self._sin[ok]
        return np.stack([x + c * lx - s * ly, y + s * lx + c * ly], 1)
