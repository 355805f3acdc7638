"""Planning a run as shard-sized work units.

A run of ``n_paths`` paths is ``n_shards = ceil(n_paths / paths_per_shard)`` units. Unit ``u``
holds paths ``[u * paths_per_shard, min((u + 1) * paths_per_shard, n_paths))`` (the last unit
holds the remainder) and their ``paths_per_unit * poses_per_path`` pairs. Each unit draws from
exactly one world. Everything random in a unit derives only from ``(root seed, u)`` (its queries)
and ``(root seed, world index)`` (its world), never from the worker count or the executor.

The run's shape (``[run]`` sizes and seed, shard size) is checked here once, by
:func:`check_run_shape` and :func:`check_shard_size`, for both the recipe and the plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from autopath_data.config import check, check_range
from autopath_data.dataset.metadata import MAX_SHARD_SDF_BYTES  # one limit, the store's
from autopath_data.errors import ConfigError

# Bounds of a run (docs/reliability.md, "Bounded inputs"): checked before any work is planned,
# so that a huge ``--paths`` or ``poses_per_path`` fails at once instead of hanging.
MAX_PATHS = 10**9  # paths per run (--paths)
MAX_PATHS_PER_SHARD = 10**6  # run.paths_per_shard
MAX_POSES_PER_PATH = 10**4  # canonical.poses_per_path
MAX_PAIRS_PER_SHARD = 10**6  # paths_per_shard * poses_per_path (one unit is held in memory)
MAX_WORLDS = 10**7  # run.worlds
MAX_SEED = 2**63  # seeds are in [0, 2**63)


def check_paths(n_paths: int, field: str = "--paths") -> None:
    """ConfigError(field, "must be > 0, got X") for n <= 0, ConfigError(field, "must be in
    [1, 1_000_000_000], got X") unless 1 <= n <= MAX_PATHS (or not a number)."""
    if isinstance(n_paths, (int, float)) and not isinstance(n_paths, bool) and n_paths <= 0:
        raise ConfigError(field, f"must be > 0, got {n_paths}")
    check_range(n_paths, field, 1, MAX_PATHS)


def check_run_shape(paths_per_shard: int, worlds: int, paths_per_world: int, seed: int) -> None:
    """The ``[run]`` sizes and root seed: ConfigError naming ``run.<key>`` unless
    ``paths_per_shard`` in [1, MAX_PATHS_PER_SHARD], ``worlds`` in [1, MAX_WORLDS],
    ``paths_per_world`` in [0, MAX_PATHS] and a multiple of ``paths_per_shard``, and ``seed``
    in [0, 2**63)."""
    check(worlds > 0, "run.worlds", f"must be > 0, got {worlds}")
    check(paths_per_world >= 0, "run.paths_per_world", f"must be >= 0, got {paths_per_world}")
    check(paths_per_shard > 0, "run.paths_per_shard", f"must be > 0, got {paths_per_shard}")
    check(
        paths_per_world % paths_per_shard == 0,
        "run.paths_per_world",
        f"must be a multiple of paths_per_shard ({paths_per_shard}), got {paths_per_world}",
    )
    check(0 <= seed < MAX_SEED, "run.seed", f"must be in [0, 2**63), got {seed}")
    check_range(worlds, "run.worlds", 1, MAX_WORLDS)
    check_range(paths_per_world, "run.paths_per_world", 0, MAX_PATHS)
    check_range(paths_per_shard, "run.paths_per_shard", 1, MAX_PATHS_PER_SHARD)


def check_shard_size(paths_per_shard: int, poses_per_path: int, sdf_cells: int = 0) -> None:
    """ConfigError("run.paths_per_shard", ...) when one shard (held whole in memory by its
    unit) would hold more than MAX_PAIRS_PER_SHARD pairs or, given the canonical SDF's
    ``sdf_cells`` per pair, more than MAX_SHARD_SDF_BYTES SDF bytes."""
    pairs = paths_per_shard * poses_per_path
    of = f" of {sdf_cells:_} SDF bytes each" if sdf_cells else ""
    limit = f" and {MAX_SHARD_SDF_BYTES:_} SDF bytes" if sdf_cells else ""
    check(
        pairs <= MAX_PAIRS_PER_SHARD and pairs * sdf_cells <= MAX_SHARD_SDF_BYTES,
        "run.paths_per_shard",
        f"{paths_per_shard} paths x {poses_per_path} poses = {pairs:_} pairs per shard{of}; "
        f"a shard must hold at most {MAX_PAIRS_PER_SHARD:_} pairs{limit}",
    )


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
    """How ``n_paths`` paths split into units and worlds, and each world's seed.

    ``paths_per_world > 0`` gives each world ``paths_per_world`` paths (a whole number of
    shards); otherwise the units are spread evenly over ``min(worlds, n_shards)`` worlds.
    ``seed_mode = "derived"`` (``world.seeds``): world w's seed derives from (``seed``, w);
    ``"index"``: it is ``seed_offset + w`` (importers whose seed selects a stored world,
    e.g. BARN 0..299).
    """

    n_paths: int
    paths_per_shard: int
    poses_per_path: int
    worlds: int = 1
    paths_per_world: int = 0
    seed: int = 0
    seed_mode: Literal["derived", "index"] = "derived"
    seed_offset: int = 0

    def __post_init__(self) -> None:
        check_paths(self.n_paths, "paths")
        check_run_shape(self.paths_per_shard, self.worlds, self.paths_per_world, self.seed)
        check(
            self.poses_per_path > 0,
            "canonical.poses_per_path",
            f"must be > 0, got {self.poses_per_path}",
        )
        check_range(self.poses_per_path, "canonical.poses_per_path", 1, MAX_POSES_PER_PATH)
        check_shard_size(self.paths_per_shard, self.poses_per_path)
        check(
            self.seed_mode in ("derived", "index"),
            "world.seeds",
            f"must be 'derived' or 'index', got {self.seed_mode!r}",
        )
        check_range(self.seed_offset, "world.seed_offset", 0, MAX_SEED, hi_open=True)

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
        """The seed world ``world`` is built from (``seed_mode`` says how)."""
        if self.seed_mode == "index":
            return self.seed_offset + world
        return world_seed(self.seed, world)

    def world_seeds(self) -> list[int]:
        """Every world's seed, in world order (stored in the dataset metadata)."""
        return [self.world_seed(w) for w in range(self.n_worlds)]

    def unit_rng(self, unit: int) -> np.random.Generator:
        return unit_rng(self.seed, unit)

    def _check_unit(self, unit: int) -> None:
        if not 0 <= unit < self.n_shards:
            raise IndexError(f"unit {unit} out of range [0, {self.n_shards})")


def exact_shards(n_paths: int, paths_per_shard: int, paths_per_world: int = 0) -> int:
    """Shard size that stores exactly ``n_paths``: the largest divisor of ``n_paths`` (and of
    ``paths_per_world`` when set, so no shard straddles two worlds) not above
    ``paths_per_shard``. ConfigError("--paths") when that would make shards ten times smaller
    than asked (e.g. a prime count), naming the nearest counts that split evenly."""
    base = math.gcd(n_paths, paths_per_world) if paths_per_world else n_paths
    cap = min(paths_per_shard, base)
    best = 1
    for d in range(1, math.isqrt(base) + 1):
        if base % d == 0:
            for q in (d, base // d):
                if best < q <= cap:
                    best = q
    if best * 10 < min(paths_per_shard, n_paths):
        unit = math.gcd(paths_per_shard, paths_per_world) if paths_per_world else paths_per_shard
        lo, hi = (n_paths // unit) * unit, -(-n_paths // unit) * unit
        near = " or ".join(f"{v:_}" for v in dict.fromkeys((lo, hi)) if v > 0)
        raise ConfigError(
            "--paths",
            f"{n_paths:_} paths do not split into whole shards of about {paths_per_shard:_} "
            f"(run.paths_per_shard{', run.paths_per_world' if paths_per_world else ''}); "
            f"use a multiple of {unit:_}, e.g. {near}",
        )
    return best
