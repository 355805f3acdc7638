"""Solver registry for recipes: ``make_solver(name, mapping, field)``.

``SOLVERS[name]`` is ``(ConfigClass, SolverClass)``, or a lazy ``"module:Config,Solver"``
string resolved on first use (so heavy imports such as torch happen only when needed).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from autopath_data.config import build
from autopath_data.errors import ConfigError
from autopath_data.solvers.fmm import FmmConfig, FmmSolver
from autopath_data.solvers.ompl_solver import OmplConfig, OmplSolver

SOLVERS: dict[str, tuple[type, type] | str] = {
    "fmm": (FmmConfig, FmmSolver),
    "ompl": (OmplConfig, OmplSolver),
    # Further solvers: one line each, eager tuple or lazy "module:ConfigClass,SolverClass".
    "neural": "autopath_data.solvers.neural:NeuralConfig,NeuralTimeField",
}


def solver_classes(name: str) -> tuple[type, type]:
    """(ConfigClass, SolverClass) of a registered solver; ConfigError naming solver.chain."""
    entry = SOLVERS.get(name)
    if entry is None:
        raise ConfigError(
            "solver.chain", f"unknown solver {name!r} (known: {', '.join(sorted(SOLVERS))})"
        )
    if isinstance(entry, str):
        module, names = entry.split(":")
        cfg_name, solver_name = names.split(",")
        mod = importlib.import_module(module)
        entry = (getattr(mod, cfg_name), getattr(mod, solver_name))
        SOLVERS[name] = entry
    return entry


def make_solver(
    name: str, mapping: Mapping[str, Any] | None = None, field: str | None = None
) -> Any:
    """Build solver ``name`` from its config table; bad keys raise ConfigError under ``field``."""
    cfg_cls, solver_cls = solver_classes(name)
    config = build(cfg_cls, dict(mapping or {}), field or f"solver.{name}")
    return solver_cls(config)
