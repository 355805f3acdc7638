"""The 300 real BARN Challenge worlds (Daffan/the-barn-challenge, MIT; see data/LICENSE-BARN.md).

World frame as in the challenge: obstacle cylinders (radius 0.075 m) on a 0.15 m lattice,
x in [-4.5, 0] m, y in [0, ~9.6] m; the robot starts at ``BARN_START`` and drives to
``BARN_GOAL`` 10 m ahead, past the obstacle field. The world index is the family's seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

from autopath_data.config import check
from autopath_data.errors import ConfigError, WorldError
from autopath_data.worlds.world import World

BARN_N_WORLDS = 300
BARN_RADIUS = 0.075
BARN_CELL = 0.15
BARN_START = (-2.25, 3.0, 1.57)  # x, y (m), yaw (rad)
BARN_GOAL = (-2.25, 13.0)
BARN_TEST_WORLDS = tuple(range(0, BARN_N_WORLDS, 6))  # the challenge's 50 test worlds
BARN_X_RANGE = (-4.5, 0.0)
BARN_Y_MAX = 15.0


@lru_cache(maxsize=1)
def _data() -> dict[str, np.ndarray]:
    ref = resources.files("autopath_data.worlds") / "data" / "barn_static_300.npz"
    try:
        with resources.as_file(ref) as path, np.load(path) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:  # a broken install
        raise WorldError(f"cannot read the packaged BARN data {ref}: {e}") from None


def _index(i: int) -> int:
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < BARN_N_WORLDS:
        raise ConfigError("seed", f"BARN world index must be in 0..{BARN_N_WORLDS - 1}, got {i!r}")
    return int(i)


def barn_cylinders(i: int) -> np.ndarray:
    """Cylinder centres [K, 2] (m, world frame) of BARN world ``i``; radius ``BARN_RADIUS``."""
    d, i = _data(), _index(i)
    off = d["cylinder_offsets"]
    return d["cylinder_xy"][off[i] : off[i + 1]].astype(np.float64)


def barn_reference_path(i: int) -> np.ndarray:
    """The challenge's A* reference path [M, 2] of world ``i`` in metres (world frame).

    Cells (x, y) of the 30 x 30 grid map to ``X = 0.15 x - 0.075 - 4.5``, ``Y = 0.15 y +
    0.075 + 5``; consecutive duplicate cells are dropped.
    """
    d, i = _data(), _index(i)
    off = d["path_offsets"]
    rc = d["path_rc"][off[i] : off[i + 1]].astype(np.float64)
    xy = np.stack([rc[:, 0] * BARN_CELL - 0.075 - 4.5, rc[:, 1] * BARN_CELL + 0.075 + 5.0], 1)
    keep = np.ones(len(xy), dtype=bool)
    keep[1:] = np.any(np.diff(xy, axis=0) != 0, axis=1)
    return xy[keep]


@dataclass(frozen=True)
class BarnConfig:
    """BARN importer. ``margin`` (m) of free space around the obstacle field's x range and
    below y = 0; the bounds reach y = ``BARN_Y_MAX`` so start and goal lie inside."""

    margin: float = 0.5

    def __post_init__(self) -> None:
        check(0 <= self.margin <= 10, "margin", f"must be in [0, 10] m, got {self.margin}")


def barn_bounds(margin: float = 0.5) -> tuple[float, float, float, float]:
    return (BARN_X_RANGE[0] - margin, -margin, BARN_X_RANGE[1] + margin, BARN_Y_MAX)


def build_barn(cfg: BarnConfig, seed: int, resolution: float) -> World:
    """BARN world number ``seed`` (0..299) as circles of radius 0.075 m."""
    xy = barn_cylinders(seed)
    circles = np.concatenate([xy, np.full((len(xy), 1), BARN_RADIUS)], 1)
    return World(barn_bounds(cfg.margin), circles=circles, resolution=resolution)
