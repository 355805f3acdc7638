"""Worlds: 2D obstacle maps (procedural and imported), footprints, collision checks, export.

``families.register_family(name, config_cls, builder)`` makes a family nameable in recipes
(``FAMILIES``, ``make_world`` and ``register_family`` are also importable from here).
"""

from typing import Any

from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import DEFAULT_RESOLUTION, World

_FAMILY_API = ("FAMILIES", "Family", "make_world", "register_family")

__all__ = ["DEFAULT_RESOLUTION", "Footprint", "World", *_FAMILY_API]


def __getattr__(name: str) -> Any:
    # The family registry imports every builder (scipy, the BARN and ROS importers): load it
    # only when asked for.
    if name in _FAMILY_API:
        from autopath_data.worlds import families

        return getattr(families, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
