"""Generation recipes: typed, validated TOML files in ``generators/`` (one per family).

A recipe names the world family and its params, how the run splits into worlds and shards,
the footprint, the query sampler, the solver chain and each solver's settings, the canonical
parameters and the storage settings. It is resolved once, by :meth:`Recipe.resolve` (or
``load_recipe(name_or_path, overrides)``), into one frozen :class:`Recipe` whose every section
is typed: ``--set key=value`` overrides are applied, each table is validated by its owner's
config class (a bad key fails before any work starts with a :class:`ConfigError` naming the
dotted key) and, for a run of ``n_paths`` paths, the :class:`RunPlan` is made. The driver, the
work units and the dataset metadata all read that object; ``Recipe.to_table()`` is its
resolved TOML-like form (every default filled in), stored in the dataset metadata.

The ``[solver]`` tables come from the solver registry (``solvers.registry.register_solver``)
and ``world.family`` from the family registry (``worlds.families.register_family``): a new
solver or family is nameable in a recipe without editing this module.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, is_dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from autopath_data.canonical.config import CanonicalConfig
from autopath_data.config import (
    apply_overrides,
    build,
    check,
    check_keys,
    check_range,
    check_settings,
    coerce,
    fields_from,
    read_toml,
    setting,
    to_dict,
)
from autopath_data.dataset.writer import StorageConfig
from autopath_data.errors import ConfigError
from autopath_data.pipeline.plan import (
    MAX_SEED,
    RunPlan,
    check_paths,
    check_run_shape,
    check_shard_size,
    exact_shards,
)
from autopath_data.queries import QueryConfig
from autopath_data.solvers.base import SpeedModel
from autopath_data.solvers.registry import RESERVED, SOLVERS, solver_config, solver_entry
from autopath_data.worlds.families import family_entry, make_world
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import MAX_RESOLUTION, MIN_RESOLUTION, World

if TYPE_CHECKING:
    from autopath_data.canonical.config import CanonicalConfig

MAX_PATH_POINTS = 10**4  # storage.path_points
MAX_FOOTPRINT = 10.0  # m, footprint radius / length / width

RECIPE_SUFFIX = ".toml"
MAX_RECIPE_BYTES = 1 << 20  # a recipe is a small text file; refuse anything larger unread

DEFAULT_CHAIN = ("neural", "ompl")


@dataclass(frozen=True)
class WorldSection:
    """``[world]``: the family (``worlds.families.FAMILIES``), its params, the grid resolution (m).

    ``params`` is the ``[world.params]`` table as written until the recipe is resolved, then
    the family's typed config. ``seeds = "derived"``: world i's seed derives from (root seed,
    i); ``"index"``: it is ``seed_offset + i`` (importers whose seed selects a stored world,
    e.g. BARN 0..299).
    """

    family: str = "random_dense"
    params: Any = field(default_factory=dict)
    resolution: float = 0.04
    seeds: Literal["derived", "index"] = "derived"
    seed_offset: int = 0

    def __post_init__(self) -> None:
        check(bool(self.family), "family", "must not be empty")
        check(
            isinstance(self.params, Mapping) or is_dataclass(self.params),
            "params",
            f"expected a table, got {self.params!r}",
        )
        check(
            self.seeds in ("derived", "index"),
            "seeds",
            f"must be 'derived' or 'index', got {self.seeds!r}",
        )
        check(self.seed_offset >= 0, "seed_offset", f"must be >= 0, got {self.seed_offset}")
        check(self.resolution > 0, "resolution", f"must be > 0 m, got {self.resolution}")
        check_range(self.resolution, "resolution", MIN_RESOLUTION, MAX_RESOLUTION, unit="m")
        check_range(self.seed_offset, "seed_offset", 0, MAX_SEED, hi_open=True)


@dataclass(frozen=True)
class RunSection:
    """``[run]``: how paths split into worlds and shard-sized work units.

    ``worlds``: number of distinct worlds (units spread evenly over them), unless
    ``paths_per_world > 0`` (then each world gets that many paths, a multiple of
    ``paths_per_shard``). ``starts_per_goal``: queries sharing one goal (one FMM solve).
    ``oversample``: queries drawn per needed path in a unit's first round; later rounds draw
    replacements until the unit's count is exact, at most ``max_rounds`` rounds.
    ``threads``: torch / BLAS threads per unit (fixed so results do not depend on workers).
    The sizes and the seed are checked by :func:`plan.check_run_shape` (as :class:`RunPlan`
    checks them).
    """

    worlds: int = 1
    paths_per_world: int = 0
    paths_per_shard: int = 1000
    seed: int = 0
    starts_per_goal: int = setting(100, ge=1, le=10**5)
    oversample: float = setting(1.2, ge=1, le=100)
    max_rounds: int = setting(12, ge=1, le=1000)
    threads: int = setting(1, ge=1, le=1024)

    def __post_init__(self) -> None:
        check_run_shape(self.paths_per_shard, self.worlds, self.paths_per_world, self.seed)
        check_settings(self)


@dataclass(frozen=True)
class ValidationSection:
    """``[solver.validation]``: the independent fcl check every candidate path must pass.

    ``start_tol`` / ``goal_tol`` (m): allowed distance of the path's ends from the query;
    ``spacing`` (m): pose spacing of a box footprint's sweep (None = automatic);
    ``clearance``: compute the exact fcl minimum clearance (stored as paths/min_clearance);
    ``resample`` (m): candidate paths are resampled to this spacing before the check.
    ``cost_resolution`` (m): the stored ``paths/cost`` is computed on an exact-SDF grid of this
    resolution (``SolverChain.cost_resolution``; 0, the default: on the world's bilinear grid).
    ``reference_time``: store ``paths/reference_time``, the chain's per-query reference optimum
    (see docs/solvers.md, "Optimality"; off by default: no such array).
    ``max_optimality_ratio``: with ``reference_time``, a path whose stored cost exceeds this
    multiple of its reference optimum is rejected (``suboptimal`` in the run's rejects) and
    replaced by a new query; 0 (default) keeps every path.
    ``fallback_invalid``: a query whose path fails the check goes to the next solver of the
    chain (true, default); false: only queries a solver could not plan go on, and one whose
    planned path fails the check is dropped (``invalid``) and replaced by a new query.
    """

    start_tol: float = setting(1e-6, ge=0, le=1, unit="m")
    goal_tol: float = setting(1e-6, ge=0, le=1, unit="m")
    spacing: float | None = setting(None, ge=1e-3, le=10, unit="m")  # None: automatic
    clearance: bool = True
    resample: float = setting(0.05, ge=1e-3, le=10, unit="m")
    cost_resolution: float = setting(0.0, ge=0, le=1, unit="m")
    reference_time: bool = False
    max_optimality_ratio: float = setting(0.0, ge=0, le=100)
    fallback_invalid: bool = True

    def __post_init__(self) -> None:
        check_settings(self)
        check(
            self.max_optimality_ratio == 0 or self.max_optimality_ratio >= 1,
            "max_optimality_ratio",
            f"must be 0 (off) or >= 1, got {self.max_optimality_ratio}",
        )
        check(
            self.max_optimality_ratio == 0 or self.reference_time,
            "max_optimality_ratio",
            "needs solver.validation.reference_time = true (the ratio is against it)",
        )
        check(
            self.cost_resolution == 0 or self.cost_resolution >= 0.002,
            "cost_resolution",
            f"must be 0 (the world's grid) or >= 0.002 m, got {self.cost_resolution}",
        )


@dataclass(frozen=True)
class SolverSection:
    """``[solver]``: the chain (tried in order, each candidate fcl-validated; default: the neural
    time field, then OMPL; the packaged recipes name FMM first for throughput), one table per
    registered solver (``solvers.registry.SOLVERS``), ``speed`` (SpeedModel, shared: put into
    every solver table that does not set its own) and ``validation`` (the fcl validator).

    ``configs``: the typed config of every solver in the chain or given a table (others:
    :meth:`config` builds their defaults on demand, without importing them before).
    ``tables`` / ``speed_table``: those tables as written, for :meth:`Recipe.to_table`.
    """

    chain: tuple[str, ...] = DEFAULT_CHAIN
    configs: dict[str, Any] = field(default_factory=dict)
    speed: SpeedModel | None = None
    validation: ValidationSection = field(default_factory=ValidationSection)
    tables: dict[str, dict[str, Any]] = field(default_factory=dict)
    speed_table: dict[str, Any] = field(default_factory=dict)

    def config(self, name: str) -> Any:
        """Solver ``name``'s typed config (ConfigError for an unknown solver)."""
        if name in self.configs:
            return self.configs[name]

        return solver_config(name, self.tables.get(name), f"solver.{name}", self.speed_table)

    def make_solvers(self) -> list[Any]:
        """The chain's solvers, in order, each built from its config by its registry entry."""

        return [solver_entry(name).make(self.configs[name]) for name in self.chain]

    @property
    def needs_torch(self) -> bool:
        """True when a solver of the chain runs on torch (its registry entry says so)."""

        return any(solver_entry(name).needs_torch for name in self.chain)


@dataclass(frozen=True)
class Recipe:
    """A whole recipe, resolved: every section typed and validated (see the module docstring).

    ``world.params``: the family's config; ``queries``: QueryConfig; ``solver``:
    :class:`SolverSection`; ``canonical``: CanonicalConfig; ``storage``: the dataset's
    StorageConfig. ``plan``: the :class:`RunPlan` of a run (world seeds, shards), when the
    recipe was resolved with ``n_paths`` (``run.paths_per_shard`` is then the plan's: a run
    smaller than one shard is one short shard); None otherwise.
    """

    description: str
    world: WorldSection
    run: RunSection
    footprint: Footprint
    queries: QueryConfig
    solver: SolverSection
    canonical: CanonicalConfig
    storage: StorageConfig
    plan: RunPlan | None = None

    @classmethod
    def resolve(
        cls,
        table: Mapping[str, Any],
        overrides: Sequence[str] = (),
        n_paths: int | None = None,
        seed: int | None = None,
    ) -> Recipe:
        """Resolve a raw recipe table: apply ``key=value`` ``overrides`` (then ``seed`` as
        ``run.seed``), validate every table, and, given ``n_paths``, plan a run of at least that
        many paths (whole shards). Raises ConfigError naming the dotted key."""
        overrides = list(overrides)
        if seed is not None:
            overrides.append(f"run.seed={int(seed)}")
        return _resolve(apply_overrides(dict(table), overrides), n_paths)

    def to_table(self) -> dict[str, Any]:
        """The recipe as plain TOML/JSON-able data with every default filled in (the dataset
        metadata's ``recipe``; ``--resume`` compares it). Resolving it again gives this recipe."""
        s = self.solver
        return {
            "description": self.description,
            "world": to_dict(self.world),
            "run": to_dict(self.run),
            "footprint": to_dict(self.footprint),
            "queries": to_dict(self.queries),
            "solver": {
                "chain": list(s.chain),
                **{name: to_dict(t) for name, t in s.tables.items()},
                "speed": to_dict(s.speed_table),
                "validation": to_dict(s.validation),
            },
            "canonical": to_dict(self.canonical),
            "storage": to_dict(self.storage),
        }

    def _planned(self) -> RunPlan:
        if self.plan is None:
            raise ValueError("this recipe was resolved without n_paths: it has no run plan")
        return self.plan

    def world_seed(self, w: int) -> int:
        """The seed of the run's world ``w`` (``world.seeds`` says how it is made)."""
        return self._planned().world_seed(w)

    def make_world(self, w: int) -> World:
        """The run's world ``w``, built from the family's config and its seed."""

        ws = self.world
        return make_world(ws.family, ws.params, self.world_seed(w), ws.resolution)


# ---------------------------------------------------------------- finding recipes
def recipe_dirs() -> list[Path]:
    """Where recipes live: ``autopath_data/recipes``, a link to the repository's ``generators/``
    (wheels carry the files themselves)."""
    pkg = Path(__file__).resolve().parent.parent
    return [d for d in (pkg / "recipes",) if d.is_dir()]


def list_recipes() -> dict[str, Path]:
    """Recipe name -> file, the first directory of :func:`recipe_dirs` winning."""
    out: dict[str, Path] = {}
    for d in recipe_dirs():
        for p in sorted(d.glob(f"*{RECIPE_SUFFIX}")):
            out.setdefault(p.stem, p)
    return dict(sorted(out.items()))


def looks_like_path(name_or_path: str | Path) -> bool:
    """True when a recipe argument names a file rather than a packaged recipe: a ``Path``, a
    ``*.toml`` name, or text with a path separator (``./paper``, ``/x/paper``, ``a/b``)."""
    if isinstance(name_or_path, Path):
        return True
    text = str(name_or_path)
    seps = {"/", os.sep} | ({os.altsep} if os.altsep else set())
    return text.endswith(RECIPE_SUFFIX) or any(c in text for c in seps)


def find_recipe(name_or_path: str | Path) -> Path:
    """A recipe file from a name (``paper``) or a path to a TOML file.

    A packaged recipe name wins over a same-named file or folder in the working directory
    unless the argument looks like a path (:func:`looks_like_path`: ``./paper``, ``*.toml``).
    """
    text = str(name_or_path)
    if looks_like_path(name_or_path):
        p = Path(text).expanduser()
        if p.is_dir():
            raise ConfigError("recipe", f"{text} is a directory, not a recipe file")
        if not p.is_file():
            raise ConfigError("recipe", f"no such recipe file: {text}")
        return p
    known = list_recipes()
    if text in known:
        return known[text]
    p = Path(text)
    if p.is_file():  # a recipe file without the .toml suffix in the working directory
        return p
    raise ConfigError("recipe", f"unknown recipe {text!r} (known: {', '.join(known) or 'none'})")


def read_recipe_table(name_or_path: str | Path) -> dict[str, Any]:
    """The raw TOML table of a recipe. ConfigError("recipe", ...) naming the file when it is
    missing, unreadable, larger than MAX_RECIPE_BYTES, not UTF-8 text or not valid TOML."""
    return read_toml(find_recipe(name_or_path), "recipe", MAX_RECIPE_BYTES, "recipe file")


def describe(name_or_path: str | Path) -> str:
    """The recipe's one-line ``description`` (empty if it has none)."""
    lines = str(read_recipe_table(name_or_path).get("description", "")).strip().splitlines()
    return lines[0] if lines else ""


# ---------------------------------------------------------------- resolving
def _parse_solver(value: Any, field_name: str) -> SolverSection:
    """The ``[solver]`` table as written: its keys are ``chain``, ``speed``, ``validation``
    and the registered solvers' names; nothing is built from the solver tables yet."""

    raw = coerce(value, dict[str, Any], field_name)
    check_keys(raw, [*RESERVED, *SOLVERS], field_name)
    chain = coerce(raw.get("chain", list(DEFAULT_CHAIN)), tuple[str, ...], f"{field_name}.chain")
    tables = {
        name: coerce(raw.get(name, {}), dict[str, Any], f"{field_name}.{name}") for name in SOLVERS
    }
    speed = coerce(raw.get("speed", {}), dict[str, Any], f"{field_name}.speed")
    validation = coerce(raw.get("validation", {}), ValidationSection, f"{field_name}.validation")
    check(len(chain) > 0, f"{field_name}.chain", "must name at least one solver")
    check(
        len(set(chain)) == len(chain),
        f"{field_name}.chain",
        f"names a solver twice: {list(chain)}",
    )
    return SolverSection(chain=chain, validation=validation, tables=tables, speed_table=speed)


# Top-level tables: how each is type-checked as written.
_SECTIONS: dict[str, Any] = {
    "description": lambda v, f: coerce(v, str, f),
    "world": lambda v, f: coerce(v, WorldSection, f),
    "run": lambda v, f: coerce(v, RunSection, f),
    "footprint": lambda v, f: coerce(v, Footprint, f),
    "queries": lambda v, f: coerce(v, dict[str, Any], f),
    "solver": _parse_solver,
    "canonical": lambda v, f: coerce(v, dict[str, Any], f),
    "storage": lambda v, f: coerce(v, dict[str, Any], f),
}


def _resolve(data: dict[str, Any], n_paths: int | None) -> Recipe:
    # 1. every table type-checked as written (unknown keys and wrong types first)
    check_keys(data, _SECTIONS, "")
    raw = {key: _SECTIONS[key](value, key) for key, value in data.items()}
    world: WorldSection = raw.get("world", WorldSection())
    run: RunSection = raw.get("run", RunSection())
    footprint: Footprint = raw.get("footprint", Footprint())
    solver: SolverSection = raw["solver"] if "solver" in raw else _parse_solver({}, "solver")

    # 2. the tables owned by other stages, by their own config classes
    family = family_entry(world.family)
    world = replace(world, params=family.parse(world.params, "world.params"))
    family.check_grid(world.params, world.resolution, "world.resolution")
    for name in ("radius", "length", "width"):
        check_range(
            getattr(footprint, name), f"footprint.{name}", 0, MAX_FOOTPRINT, lo_open=True, unit="m"
        )
    check_range(footprint.yaw, "footprint.yaw", -10.0, 10.0, unit="rad")
    queries = build(QueryConfig, raw.get("queries"), "queries")
    canonical = build(CanonicalConfig, raw.get("canonical"), "canonical")
    cells = int(canonical.grid[0]) * int(canonical.grid[1])
    check_shard_size(run.paths_per_shard, canonical.poses_per_path, cells)
    storage = build(StorageConfig, raw.get("storage"), "storage")
    check_range(storage.path_points, "storage.path_points", 2, MAX_PATH_POINTS)

    # 3. the solvers' configs: the chain's, and any other given a table (a typo there is still
    # a typo); each solver is also constructed once (and dropped) so that a setting only its
    # constructor refuses (e.g. a CUDA device) fails now, not in a worker
    for i, name in enumerate(solver.chain):
        solver_entry(name, f"solver.chain[{i}]")
    configs: dict[str, Any] = {}
    for name in (*solver.chain, *(n for n, t in solver.tables.items() if t)):
        if name not in configs:
            table = solver.tables[name]
            configs[name] = solver_config(name, table, f"solver.{name}", solver.speed_table)
            solver_entry(name).make(configs[name])
    speed = build(SpeedModel, solver.speed_table, "solver.speed")
    solver = replace(solver, configs=configs, speed=speed)

    # 4. the run plan
    plan = None
    if n_paths is not None:
        check_paths(n_paths, "paths")
        # The store holds whole shards: shards are made as large as the recipe asks that
        # still store exactly n_paths.
        pps = exact_shards(n_paths, run.paths_per_shard, run.paths_per_world)
        run = replace(run, paths_per_shard=pps)
        plan = fields_from(  # worlds, paths_per_world and seed: the [run] section's
            RunPlan,
            run,
            n_paths=n_paths,
            paths_per_shard=pps,
            poses_per_path=canonical.poses_per_path,
            seed_mode=world.seeds,
            seed_offset=world.seed_offset,
        )
    return Recipe(
        description=raw.get("description", ""),
        world=world,
        run=run,
        footprint=footprint,
        queries=queries,
        solver=solver,
        canonical=canonical,
        storage=storage,
        plan=plan,
    )


def load_recipe(
    name_or_path: str | Path,
    overrides: Sequence[str] = (),
    n_paths: int | None = None,
    seed: int | None = None,
) -> Recipe:
    """Read a recipe (name or path) and resolve it (:meth:`Recipe.resolve`)."""
    return Recipe.resolve(read_recipe_table(name_or_path), overrides, n_paths, seed)
