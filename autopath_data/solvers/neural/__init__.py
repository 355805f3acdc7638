"""The PC-Planner-style neural time-field solver, one module per job.

A network ``T(qs, qg)`` is trained per (world, footprint, config) to satisfy the Eikonal
equation ``|grad T| = 1 / S`` of the shared :class:`~autopath_data.solvers.base.SpeedModel`
(:mod:`.model`, :mod:`.train`: training and the weight cache), then paths come from stepping
both ends down the field, ``q <- q - step * S^2 grad_q T``, until they meet (:mod:`.descent`);
colliding paths get PC-Planner's jump-point repair, and every path a relaxation
(:mod:`.repair`). :class:`NeuralTimeField` (:mod:`.solver`) is the Solver; its settings are
:class:`NeuralConfig` (:mod:`.config`: ``network``, ``training``, ``planning``, ``repair``).

Units: metres and seconds in the world frame at the interface; internally the unit box
(:mod:`.model`). Runs on the CPU, or CUDA when ``device="auto"`` finds it.
"""

from autopath_data.solvers.neural.config import (
    FORMAT_VERSION,
    NetworkConfig,
    NeuralConfig,
    PlanningConfig,
    RepairConfig,
    TrainingConfig,
)
from autopath_data.solvers.neural.descent import Descent, descend, path_collision
from autopath_data.solvers.neural.model import TrainedField
from autopath_data.solvers.neural.repair import jump_points, relax
from autopath_data.solvers.neural.solver import NeuralTimeField
from autopath_data.solvers.neural.train import cache_path, default_cache_dir, trained_field

__all__ = [
    "FORMAT_VERSION",
    "Descent",
    "NetworkConfig",
    "NeuralConfig",
    "NeuralTimeField",
    "PlanningConfig",
    "RepairConfig",
    "TrainedField",
    "TrainingConfig",
    "cache_path",
    "default_cache_dir",
    "descend",
    "jump_points",
    "path_collision",
    "relax",
    "trained_field",
]
