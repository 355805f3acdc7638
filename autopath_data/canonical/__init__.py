"""canonical: simulated LiDAR, goal-aligned SDF, polar action manifold, training pairs."""

from autopath_data.canonical.action import PolarActionSpace, resample_segments
from autopath_data.canonical.config import CanonicalConfig, LidarConfig, SdfCodec
from autopath_data.canonical.lidar import Lidar, world_elements
from autopath_data.canonical.pairs import (
    FLAG_FIT,
    FLAG_OUTSIDE_CONE,
    FLAG_TOO_LONG,
    sample_pairs,
    sample_pairs_batch,
)
from autopath_data.canonical.sdf import canonical_sdf, frame_points, map_sdf

__all__ = [
    "CanonicalConfig", "FLAG_FIT", "FLAG_OUTSIDE_CONE", "FLAG_TOO_LONG", "Lidar", "LidarConfig",
    "PolarActionSpace", "SdfCodec", "canonical_sdf", "frame_points", "map_sdf",
    "resample_segments", "sample_pairs", "sample_pairs_batch", "world_elements",
]  # fmt: skip
