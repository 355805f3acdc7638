"""Planning a run as shard-sized work units.

A run of ``n_paths`` paths is ``n_shards = ceil(n_paths / paths_per_shard)`` units. Unit ``u``
holds paths ``[u * paths_per_shard, min((u + 1) * paths_per_shard, n_paths))`` (the last unit
holds the remainder) and their ``paths_per_unit * poses_per_path`` pairs. Each unit draws from
exactly one world. Everything random in a unit derives only from ``(root seed, u)`` (its queries)
and ``(root seed, world index)`` (its world), never from the worker count or the executor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopath_data.config import check

# spawn_key prefixes keep the world and query streams of one root seed apart.
_WORLD_STREAM = 0
_QUERY_STREAM = 1


def world_seed(root: int, world_index: int) -> int:
    """The seed (int, < 2**63) of world ``world_index`` of a run with root seed ``root``."""
    ss = np.random.SeedSequence(root, spawn_key=(_WORLD_STREAM, world_index))
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def unit_rng(root: int, unit: int) -> np.random.Generator:
    """The generator for every query / pose draw of unit ``unit``."""
    return np.random.default_rng(np.random.SeedSequence(root, spawn_key=(_QUERY_STREAM, unit)))


@dataclass(frozen=True)
class RunPlan:
    """How ``n_paths`` paths split into units and worlds.

    ``paths_per_world > 0`` gives each world ``paths_per_world`` paths (a whole number of
    shards); otherwise the units are spread evenly over ``min(worlds, n_shards)`` worlds.
    """

    n_paths: int
    paths_per_shard: int
    poses_per_path: int
    worlds: int = 1
    paths_per_world: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        check(self.n_paths > 0, "paths", f"must be > 0, got {self.n_paths}")
        check(
            self.paths_per_shard > 0,
            "run.paths_per_shard",
            f"must be > 0, got {self.paths_per_shard}",
        )
        check(
            self.poses_per_path > 0,
            "canonical.poses_per_path",
            f"must be > 0, got {self.poses_per_path}",
        )
        check(self.worlds > 0, "run.worlds", f"must be > 0, got {self.worlds}")
        check(
            self.paths_per_world >= 0,
            "run.paths_per_world",
            f"must be >= 0, got {self.paths_per_world}",
        )
        check(
            self.paths_per_world % self.paths_per_shard == 0,
            "run.paths_per_world",
            f"must be a multiple of run.paths_per_shard ({self.paths_per_shard}), "
            f"got {self.paths_per_world}",
        )
        check(0 <= self.seed < 2**63, "seed", f"must be in [0, 2**63), got {self.seed}")

    @property
    def n_shards(self) -> int:
        return math.ceil(self.n_paths / self.paths_per_shard)

    @property
    def n_pairs(self) -> int:
        return self.n_paths * self.poses_per_path

    @property
    def n_worlds(self) -> int:
        if self.paths_per_world:
            return math.ceil(self.n_shards / (self.paths_per_world // self.paths_per_shard))
        return min(self.worlds, self.n_shards)

    def paths_in_unit(self, unit: int) -> int:
        self._check_unit(unit)
        return min(self.paths_per_shard, self.n_paths - unit * self.paths_per_shard)

    def path_offset(self, unit: int) -> int:
        """Global index of the unit's first path."""
        self._check_unit(unit)
        return unit * self.paths_per_shard

    def world_of_unit(self, unit: int) -> int:
        """Index of the one world unit ``unit`` draws its paths from (contiguous blocks)."""
        self._check_unit(unit)
        if self.paths_per_world:
            return unit // (self.paths_per_world // self.paths_per_shard)
        return unit * self.n_worlds // self.n_shards

    def units_of_world(self, world: int) -> list[int]:
        return [u for u in range(self.n_shards) if self.world_of_unit(u) == world]

    def world_seed(self, world: int) -> int:
        return world_seed(self.seed, world)

    def unit_rng(self, unit: int) -> np.random.Generator:
        return unit_rng(self.seed, unit)

    def _check_unit(self, unit: int) -> None:
        if not 0 <= unit < self.n_shards:
            raise IndexError(f"unit {unit} out of range [0, {self.n_shards})")
