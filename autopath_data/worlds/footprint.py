"""Robot footprints: a disc or a box, their free-pose test and free-space components.

Poses are ``[N, 3]`` (x, y, yaw) in the world frame (m, rad); positions ``[N, 2]`` are
accepted where yaw does not matter (the disc). A box footprint is centred on the pose with
full side ``length`` along the robot's heading and ``width`` across it, turned by an extra
``yaw`` (rad) relative to the heading.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import ndimage

from autopath_data.config import check
from autopath_data.worlds.world import World


@dataclass(frozen=True)
class Footprint:
    """A robot footprint. ``kind="disc"`` uses ``radius``; ``kind="box"`` uses length/width/yaw."""

    kind: Literal["disc", "box"] = "disc"
    radius: float = 0.2
    length: float = 0.5
    width: float = 0.4
    yaw: float = 0.0

    def __post_init__(self) -> None:
        check(self.kind in ("disc", "box"), "kind", f"must be 'disc' or 'box', got {self.kind!r}")
        check(self.radius > 0, "radius", f"must be > 0 m, got {self.radius}")
        check(self.length > 0, "length", f"must be > 0 m, got {self.length}")
        check(self.width > 0, "width", f"must be > 0 m, got {self.width}")

    @property
    def circumscribed_radius(self) -> float:
        """Radius (m) of the smallest centred disc containing the footprint."""
        return (
            self.radius if self.kind == "disc" else 0.5 * float(np.hypot(self.length, self.width))
        )

    @property
    def inscribed_radius(self) -> float:
        """Radius (m) of the largest centred disc inside the footprint."""
        return self.radius if self.kind == "disc" else 0.5 * min(self.length, self.width)

    def sample_points(self, poses: np.ndarray, spacing: float = 0.02) -> np.ndarray:
        """Points [N, P, 2] on the footprint outline at ``spacing`` m, world frame.

        For a disc, P = 1 (its centre; distances are offset by the radius instead).
        """
        poses = np.asarray(poses, dtype=np.float64)
        if self.kind == "disc":
            return poses[:, None, :2]
        hl, hw = 0.5 * self.length, 0.5 * self.width
        nl = max(int(np.ceil(self.length / spacing)), 1)
        nw = max(int(np.ceil(self.width / spacing)), 1)
        tl = np.linspace(-hl, hl, nl + 1)
        tw = np.linspace(-hw, hw, nw + 1)
        local = np.concatenate(
            [
                np.stack([tl, np.full_like(tl, -hw)], 1),
                np.stack([tl, np.full_like(tl, hw)], 1),
                np.stack([np.full_like(tw, -hl), tw], 1),
                np.stack([np.full_like(tw, hl), tw], 1),
            ]
        )
        yaw = (poses[:, 2] if poses.shape[1] > 2 else np.zeros(len(poses))) + self.yaw
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        x = poses[:, 0:1] + c * local[None, :, 0] - s * local[None, :, 1]
        y = poses[:, 1:2] + s * local[None, :, 0] + c * local[None, :, 1]
        return np.stack([x, y], -1)

    def clearance(self, world: World, poses: np.ndarray, exact: bool = True) -> np.ndarray:
        """Signed clearance [N] (m) of the footprint at poses, from the world's SDF grid.

        Disc: SDF(centre) - radius. Box: the minimum SDF over its outline samples (negative
        when the outline cuts an obstacle; a box fully containing a small obstacle is caught
        by the fcl check, not here). ``exact=False`` uses the bilinear grid
        (``World.interpolate_sdf``): several times faster, within ``resolution / sqrt(2)``.
        """
        sdf = world.signed_distance if exact else world.interpolate_sdf
        poses = np.asarray(poses, dtype=np.float64)
        if self.kind == "disc":
            return sdf(poses[:, :2]) - self.radius
        pts = self.sample_points(poses, spacing=min(0.02, world.resolution))
        d = sdf(pts.reshape(-1, 2)).reshape(pts.shape[:2])
        return d.min(axis=1)

    def is_free(self, world: World, poses: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """True [N] where the footprint at each pose is in the bounds and clear by ``margin`` m."""
        poses = np.asarray(poses, dtype=np.float64)
        if self.kind == "disc":
            inside = world.in_bounds(poses[:, :2], margin=self.radius)
        else:  # every outline point (the corners included) inside the bounds
            pts = self.sample_points(poses, spacing=max(self.length, self.width))
            inside = world.in_bounds(pts.reshape(-1, 2)).reshape(pts.shape[:2]).all(1)
        return inside & (self.clearance(world, poses) >= margin)

    def free_grid(self, world: World, margin: float = 0.0) -> np.ndarray:
        """Bool grid [ny, nx]: nodes where the footprint fits at any yaw (conservative, box)."""
        return world.sdf >= self.circumscribed_radius + margin

    def free_components(self, world: World, margin: float = 0.0) -> np.ndarray:
        """Label grid [ny, nx] (int32) of 4-connected free components; 0 = not free."""
        labels, _ = ndimage.label(self.free_grid(world, margin))
        return labels.astype(np.int32)

    def component_of(
        self, world: World, points: np.ndarray, labels: np.ndarray | None = None
    ) -> np.ndarray:
        """Component label [N] of the grid node nearest to each point [N, 2] (0 = not free)."""
        if labels is None:
            labels = self.free_components(world)
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        i = np.clip(
            np.rint((p[:, 0] - world.bounds[0]) / world.resolution).astype(int), 0, world.nx - 1
        )
        j = np.clip(
            np.rint((p[:, 1] - world.bounds[1]) / world.resolution).astype(int), 0, world.ny - 1
        )
        return labels[j, i]
