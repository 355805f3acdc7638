"""Generation recipes: typed, validated TOML files in ``generators/`` (one per family).

A recipe names the world family and its params, how the run splits into worlds and shards,
the footprint, the query sampler, the solver chain and each solver's settings, the canonical
parameters and the storage settings. ``load_recipe(name_or_path, overrides)`` reads it, applies
``--set key=value`` overrides and validates every table with its owner's config class, so a
bad key fails before any work starts with a :class:`ConfigError` naming the dotted key.
"""

from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from autopath_data.config import apply_overrides, build, check, to_dict
from autopath_data.errors import ConfigError
from autopath_data.worlds.footprint import Footprint

RECIPE_SUFFIX = ".toml"


@dataclass(frozen=True)
class WorldSection:
    """``[world]``: the family (``worlds.families.FAMILIES``), its params, the grid resolution (m).

    ``seeds = "derived"``: world i's seed derives from (root seed, i); ``"index"``: it is
    ``seed_offset + i`` (importers whose seed selects a stored world, e.g. BARN 0..299).
    """

    family: str = "random_dense"
    params: dict[str, Any] = field(default_factory=dict)
    resolution: float = 0.04
    seeds: Literal["derived", "index"] = "derived"
    seed_offset: int = 0

    def __post_init__(self) -> None:
        check(bool(self.family), "family", "must not be empty")
        check(
            self.seeds in ("derived", "index"),
            "seeds",
            f"must be 'derived' or 'index', got {self.seeds!r}",
        )
        check(self.seed_offset >= 0, "seed_offset", f"must be >= 0, got {self.seed_offset}")
        check(self.resolution > 0, "resolution", f"must be > 0 m, got {self.resolution}")


@dataclass(frozen=True)
class RunSection:
    """``[run]``: how paths split into worlds and shard-sized work units.

    ``worlds``: number of distinct worlds (units spread evenly over them), unless
    ``paths_per_world > 0`` (then each world gets that many paths, a multiple of
    ``paths_per_shard``). ``starts_per_goal``: queries sharing one goal (one FMM solve).
    ``oversample``: queries drawn per needed path in a unit's first round; later rounds draw
    replacements until the unit's count is exact, at most ``max_rounds`` rounds.
    ``threads``: torch / BLAS threads per unit (fixed so results do not depend on workers).
    """

    worlds: int = 1
    paths_per_world: int = 0
    paths_per_shard: int = 1000
    seed: int = 0
    starts_per_goal: int = 100
    oversample: float = 1.2
    max_rounds: int = 12
    threads: int = 1

    def __post_init__(self) -> None:
        check(self.worlds > 0, "worlds", f"must be > 0, got {self.worlds}")
        check(
            self.paths_per_world >= 0,
            "paths_per_world",
            f"must be >= 0, got {self.paths_per_world}",
        )
        check(
            self.paths_per_shard > 0, "paths_per_shard", f"must be > 0, got {self.paths_per_shard}"
        )
        check(
            self.paths_per_world % self.paths_per_shard == 0,
            "paths_per_world",
            f"must be a multiple of paths_per_shard ({self.paths_per_shard}), "
            f"got {self.paths_per_world}",
        )
        check(0 <= self.seed < 2**63, "seed", f"must be in [0, 2**63), got {self.seed}")
        check(
            self.starts_per_goal > 0, "starts_per_goal", f"must be > 0, got {self.starts_per_goal}"
        )
        check(self.oversample >= 1.0, "oversample", f"must be >= 1, got {self.oversample}")
        check(self.max_rounds > 0, "max_rounds", f"must be > 0, got {self.max_rounds}")
        check(self.threads > 0, "threads", f"must be > 0, got {self.threads}")


@dataclass(frozen=True)
class ValidationSection:
    """``[solver.validation]``: the independent fcl check every candidate path must pass.

    ``start_tol`` / ``goal_tol`` (m): allowed distance of the path's ends from the query;
    ``spacing`` (m): pose spacing of a box footprint's sweep (None = automatic);
    ``clearance``: compute the exact fcl minimum clearance (stored as paths/min_clearance);
    ``resample`` (m): candidate paths are resampled to this spacing before the check.
    """

    start_tol: float = 1e-6
    goal_tol: float = 1e-6
    spacing: float | None = None
    clearance: bool = True
    resample: float = 0.05

    def __post_init__(self) -> None:
        check(self.start_tol >= 0, "start_tol", f"must be >= 0 m, got {self.start_tol}")
        check(self.goal_tol >= 0, "goal_tol", f"must be >= 0 m, got {self.goal_tol}")
        check(
            self.spacing is None or self.spacing > 0,
            "spacing",
            f"must be > 0 m, got {self.spacing}",
        )
        check(self.resample > 0, "resample", f"must be > 0 m, got {self.resample}")


@dataclass(frozen=True)
class SolverSection:
    """``[solver]``: the chain (tried in order, each candidate fcl-validated; default: the neural
    time field, then OMPL; the packaged recipes name FMM first for throughput), per-solver tables,
    ``speed`` (SpeedModel, shared: put into every solver table that does not set its own) and
    ``validation`` (the fcl path validator's settings)."""

    chain: tuple[str, ...] = ("neural", "ompl")
    neural: dict[str, Any] = field(default_factory=dict)
    fmm: dict[str, Any] = field(default_factory=dict)
    ompl: dict[str, Any] = field(default_factory=dict)
    speed: dict[str, Any] = field(default_factory=dict)
    validation: ValidationSection = field(default_factory=ValidationSection)

    def __post_init__(self) -> None:
        check(len(self.chain) > 0, "chain", "must name at least one solver")
        check(
            len(set(self.chain)) == len(self.chain),
            "chain",
            f"names a solver twice: {list(self.chain)}",
        )


@dataclass(frozen=True)
class Recipe:
    """A whole recipe. Tables owned by other stages stay plain dicts here and are validated by
    their own config classes in :func:`validate_recipe` (``queries``: QueryConfig,
    ``canonical``: CanonicalConfig, ``storage``: the dataset's storage config, solver tables:
    ``solvers.registry.make_solver``)."""

    description: str = ""
    world: WorldSection = field(default_factory=WorldSection)
    run: RunSection = field(default_factory=RunSection)
    footprint: Footprint = field(default_factory=Footprint)
    queries: dict[str, Any] = field(default_factory=dict)
    solver: SolverSection = field(default_factory=SolverSection)
    canonical: dict[str, Any] = field(default_factory=dict)
    storage: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------- finding recipes
def recipe_dirs() -> list[Path]:
    """Where recipes live: the repo's ``generators/`` (editable install), then the packaged copy."""
    pkg = Path(__file__).resolve().parent.parent
    return [d for d in (pkg.parent / "generators", pkg / "recipes") if d.is_dir()]


def list_recipes() -> dict[str, Path]:
    """Recipe name -> file, the first directory of :func:`recipe_dirs` winning."""
    out: dict[str, Path] = {}
    for d in recipe_dirs():
        for p in sorted(d.glob(f"*{RECIPE_SUFFIX}")):
            out.setdefault(p.stem, p)
    return dict(sorted(out.items()))


def find_recipe(name_or_path: str | Path) -> Path:
    """A recipe file from a name (``paper``) or a path to a TOML file."""
    p = Path(name_or_path)
    if p.suffix == RECIPE_SUFFIX or p.exists():
        if not p.is_file():
            raise ConfigError("recipe", f"no such recipe file: {p}")
        return p
    known = list_recipes()
    if str(name_or_path) not in known:
        raise ConfigError(
            "recipe", f"unknown recipe {str(name_or_path)!r} (known: {', '.join(known) or 'none'})"
        )
    return known[str(name_or_path)]


def read_recipe_table(name_or_path: str | Path) -> dict[str, Any]:
    path = find_recipe(name_or_path)
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("recipe", f"{path} is not valid TOML: {e}") from None


def describe(name_or_path: str | Path) -> str:
    """The recipe's one-line ``description`` (empty if it has none)."""
    lines = str(read_recipe_table(name_or_path).get("description", "")).strip().splitlines()
    return lines[0] if lines else ""


# ---------------------------------------------------------------- building and validating
def build_recipe(table: dict[str, Any], overrides: list[str] | tuple[str, ...] = ()) -> Recipe:
    """Apply ``key=value`` overrides to a raw recipe table and build the typed :class:`Recipe`."""
    data = apply_overrides(copy.deepcopy(table), list(overrides))
    recipe = build(Recipe, data, "")
    validate_recipe(recipe)
    return recipe


def load_recipe(name_or_path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Recipe:
    return build_recipe(read_recipe_table(name_or_path), overrides)


def validate_recipe(recipe: Recipe) -> None:
    """Validate the tables owned by other stages with their own config classes.

    Raises :class:`ConfigError` naming the dotted key (unknown family, unknown solver, a bad
    canonical / queries / storage / solver setting).
    """
    from autopath_data.worlds.families import FAMILIES

    fam = recipe.world.family
    if fam not in FAMILIES:
        raise ConfigError(
            "world.family", f"unknown family {fam!r} (known: {', '.join(sorted(FAMILIES))})"
        )
    world_params_config(recipe)
    queries_config(recipe)
    canonical_config(recipe)
    storage_config(recipe)
    from autopath_data.solvers.registry import SOLVERS

    for i, name in enumerate(recipe.solver.chain):
        if name not in SOLVERS:
            raise ConfigError(
                f"solver.chain[{i}]",
                f"unknown solver {name!r} (known: {', '.join(sorted(SOLVERS))})",
            )
        solver_config(recipe, name)
    for name in ("neural", "fmm", "ompl"):  # a typo in an unused table is still a typo
        if name not in recipe.solver.chain and getattr(recipe.solver, name) and name in SOLVERS:
            solver_config(recipe, name)
    speed_config(recipe)


def world_params_config(recipe: Recipe) -> Any:
    """The family's typed params config (validates ``world.params``)."""
    from autopath_data.worlds.families import FAMILIES

    entry = FAMILIES[recipe.world.family]
    cfg_cls = getattr(entry, "config", None) or getattr(entry, "config_cls", None)
    if cfg_cls is None and isinstance(entry, tuple):
        cfg_cls = entry[0]
    if cfg_cls is None:
        return dict(recipe.world.params)
    return build(cfg_cls, recipe.world.params, "world.params")


def queries_config(recipe: Recipe) -> Any:
    from autopath_data.queries import QueryConfig

    return build(QueryConfig, recipe.queries, "queries")


def canonical_config(recipe: Recipe) -> Any:
    from autopath_data.canonical import CanonicalConfig

    return build(CanonicalConfig, recipe.canonical, "canonical")


def storage_config(recipe: Recipe) -> Any:
    from autopath_data.dataset.writer import StorageConfig

    return build(StorageConfig, recipe.storage, "storage")


def solver_table(recipe: Recipe, name: str) -> dict[str, Any]:
    """Solver ``name``'s table, with ``[solver.speed]`` filled in unless it sets its own."""
    table = copy.deepcopy(dict(getattr(recipe.solver, name, {}) or {}))
    if recipe.solver.speed and "speed" not in table:
        table["speed"] = dict(recipe.solver.speed)
    return table


def make_chain_solver(recipe: Recipe, name: str) -> Any:
    """Build solver ``name`` of the chain from its table (ConfigError names solver.<name>.<key>)."""
    from autopath_data.solvers.registry import make_solver

    return make_solver(name, solver_table(recipe, name), f"solver.{name}")


def solver_config(recipe: Recipe, name: str) -> Any:
    """Validate solver ``name``'s table by building the solver."""
    return make_chain_solver(recipe, name)


def validation_config(recipe: Recipe) -> ValidationSection:
    return recipe.solver.validation


def speed_config(recipe: Recipe) -> Any:
    from autopath_data.solvers.base import SpeedModel

    return build(SpeedModel, recipe.solver.speed, "solver.speed")


def resolved_dict(recipe: Recipe) -> dict[str, Any]:
    """The recipe as plain data with every default filled in (stored in the dataset metadata)."""
    out = to_dict(recipe)
    for key, fn in (
        ("queries", queries_config),
        ("canonical", canonical_config),
        ("storage", storage_config),
    ):
        try:
            out[key] = to_dict(fn(recipe))
        except ImportError:
            pass
    try:
        out["world"]["params"] = to_dict(world_params_config(recipe))
    except ImportError:
        pass
    return out
