"""planner: the paper's online planner (Sec. III-E) over a Stage I prior.

Multi-goal sampling on the circle of radius rho, goal-aligned canonical states by the
dataset's own code path, prior samples decoded by the polar action manifold, order-10
Bernstein seeds, a PRIEST-like refinement (CEM elites + fixed-KKT projection) under a platform
constraint set, and selection. ``Planner(prior_or_None, config).plan(ranges, state, goal)``.
"""

from autopath_data.planner.config import (
    PROFILES,
    BernSampConfig,
    CostConfig,
    OptimizerConfig,
    PlannerConfig,
    PlatformConfig,
)
from autopath_data.planner.planner import Planner, PlanResult, RobotState

__all__ = [
    "PROFILES", "BernSampConfig", "CostConfig", "OptimizerConfig", "PlanResult", "Planner",
    "PlannerConfig", "PlatformConfig", "RobotState",
]  # fmt: skip
