"""Expert path solvers: speed model, exact FMM reference, OMPL fallback, the validating chain."""

from autopath_data.solvers.base import PlanBatch, Solver, SpeedModel
from autopath_data.solvers.chain import SolverChain
from autopath_data.solvers.fmm import FmmConfig, FmmSolver, path_metrics
from autopath_data.solvers.ompl_solver import OmplConfig, OmplSolver
from autopath_data.solvers.registry import SOLVERS, make_solver

__all__ = [
    "SOLVERS",
    "FmmConfig",
    "FmmSolver",
    "OmplConfig",
    "OmplSolver",
    "PlanBatch",
    "Solver",
    "SolverChain",
    "SpeedModel",
    "make_solver",
    "path_metrics",
]
