"""The solver registry: one entry per solver a recipe may name in ``[solver] chain``.

``register_solver(name, config_cls, factory)`` adds a solver (or use it as a class decorator:
``@register_solver("mine", MineConfig)``). A recipe then takes a ``[solver.<name>]`` table
of ``config_cls`` keys and may name ``<name>`` in its chain; nothing else needs editing.
``config_cls`` and ``factory`` may be lazy ``"module:attribute"`` strings, resolved on first
use, so heavy imports (torch) happen only when the solver is used. ``make_solver(name,
mapping, field)`` builds one from its table (bad keys raise ConfigError under ``field``).

Capabilities of an entry: ``needs_torch`` (the unit fixes torch's thread count before the
solver runs, so float reductions do not depend on the number of workers).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from autopath_data.config import build
from autopath_data.errors import ConfigError

# Keys of the recipe's [solver] table that are not solver names.
RESERVED = ("chain", "speed", "validation")


def _load(ref: Any) -> Any:
    """``ref`` itself, or the attribute a ``"module:attribute"`` string names."""
    if not isinstance(ref, str):
        return ref
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


@dataclass(frozen=True)
class SolverEntry:
    """A registered solver: its config dataclass, ``factory(config) -> Solver``, capabilities.

    ``config`` / ``factory`` are the objects or lazy ``"module:attribute"`` strings.
    """

    name: str
    config: type | str
    factory: Callable[[Any], Any] | str
    needs_torch: bool = False
    description: str = ""

    @property
    def config_cls(self) -> type:
        """The config dataclass (imports a lazy entry's module on first use)."""
        cls = _load(self.config)
        object.__setattr__(self, "config", cls)
        return cls

    def make(self, config: Any) -> Any:
        """The solver for a built ``config``."""
        factory = _load(self.factory)
        object.__setattr__(self, "factory", factory)
        return factory(config)

    def takes_speed(self) -> bool:
        """True when the config has a ``speed`` field (it then gets ``[solver.speed]``)."""
        return any(f.name == "speed" for f in dataclasses.fields(self.config_cls))


SOLVERS: dict[str, SolverEntry] = {}


def register_solver(
    name: str,
    config: type | str,
    factory: Callable[[Any], Any] | str | None = None,
    *,
    needs_torch: bool = False,
    description: str = "",
    replace: bool = False,
) -> Any:
    """Register solver ``name``; returns its :class:`SolverEntry`.

    Without ``factory`` it returns a decorator that registers the decorated class (or
    function) as the factory and gives it back unchanged. ValueError for a name already
    registered (unless ``replace``) or one of the reserved ``[solver]`` keys.
    """
    if factory is None:

        def decorate(obj: Any) -> Any:
            register_solver(
                name,
                config,
                obj,
                needs_torch=needs_torch,
                description=description,
                replace=replace,
            )
            return obj

        return decorate
    if not name or name in RESERVED:
        raise ValueError(f"solver name {name!r} is empty or reserved ({', '.join(RESERVED)})")
    if name in SOLVERS and not replace:
        raise ValueError(f"solver {name!r} is already registered")
    entry = SolverEntry(name, config, factory, needs_torch=needs_torch, description=description)
    SOLVERS[name] = entry
    return entry


def unregister_solver(name: str) -> None:
    """Remove solver ``name`` (no error if it is not registered)."""
    SOLVERS.pop(name, None)


def solver_entry(name: str, field: str = "solver.chain") -> SolverEntry:
    """The entry of a registered solver; ConfigError(field, "unknown solver ...") if none."""
    entry = SOLVERS.get(name)
    if entry is None:
        raise ConfigError(field, f"unknown solver {name!r} (known: {', '.join(sorted(SOLVERS))})")
    return entry


def solver_config(
    name: str,
    mapping: Mapping[str, Any] | None = None,
    field: str | None = None,
    speed: Mapping[str, Any] | None = None,
) -> Any:
    """Solver ``name``'s typed config from its table; a non-empty shared ``speed`` table goes in
    as ``speed`` when the config takes one and the table does not set its own."""
    entry = solver_entry(name)
    table = dict(mapping or {})
    if speed and "speed" not in table and entry.takes_speed():
        table["speed"] = dict(speed)
    return build(entry.config_cls, table, field or f"solver.{name}")


def make_solver(
    name: str, mapping: Mapping[str, Any] | None = None, field: str | None = None
) -> Any:
    """Build solver ``name`` from its config table; bad keys raise ConfigError under ``field``."""
    return solver_entry(name).make(solver_config(name, mapping, field))


# ------------------------------------------------------------------ the built-in solvers
# One line per solver; this order (neural, fmm, ompl) is the order of their tables in a
# resolved recipe (dataset metadata), so new solvers go after these.
register_solver(
    "neural",
    "autopath_data.solvers.neural:NeuralConfig",
    "autopath_data.solvers.neural:NeuralTimeField",
    needs_torch=True,
    description="PC-Planner-style neural time field (trained per world, cached)",
)
register_solver(
    "fmm",
    "autopath_data.solvers.fmm:FmmConfig",
    "autopath_data.solvers.fmm:FmmSolver",
    description="exact grid Eikonal solver (scikit-fmm)",
)
register_solver(
    "ompl",
    "autopath_data.solvers.ompl_solver:OmplConfig",
    "autopath_data.solvers.ompl_solver:OmplSolver",
    description="OMPL sampling-based fallback, one problem per query",
)
