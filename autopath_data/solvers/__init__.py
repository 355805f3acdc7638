"""Expert path solvers: speed model, exact FMM reference, OMPL fallback, the validating chain.

``registry.register_solver(name, config_cls, factory)`` makes a solver nameable in recipes.
"""

from autopath_data.solvers.base import PlanBatch, Solver, SpeedModel
from autopath_data.solvers.chain import SolverChain
from autopath_data.solvers.fmm import FmmConfig, FmmSolver, path_metrics
from autopath_data.solvers.ompl_solver import OmplConfig, OmplSolver
from autopath_data.solvers.registry import (
    SOLVERS,
    SolverEntry,
    make_solver,
    register_solver,
    solver_entry,
)

__all__ = [
    "SOLVERS",
    "FmmConfig",
    "FmmSolver",
    "OmplConfig",
    "OmplSolver",
    "PlanBatch",
    "Solver",
    "SolverChain",
    "SolverEntry",
    "SpeedModel",
    "make_solver",
    "path_metrics",
    "register_solver",
    "solver_entry",
]
