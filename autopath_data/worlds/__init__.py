"""Worlds: 2D obstacle maps (procedural and imported), footprints, collision checks, export."""

from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import DEFAULT_RESOLUTION, World

__all__ = ["DEFAULT_RESOLUTION", "Footprint", "World"]
