"""OMPL 2.x sampling-based fallback solver on R^2 (the robot centre), with the SDF as validity.

The state space is ``RealVectorStateSpace(2)`` bounded by the world bounds shrunk by the
footprint's circumscribed radius; a state is valid where the world SDF (bilinear, m) is at
least that radius plus ``margin`` (conservative for a box, whose yaw is not planned).
Objectives: ``travel_time`` (the integral of ds / S under the shared SpeedModel) or
``length_clearance`` (the integral of 1 + clearance_weight / max(clearance, 0.01 m)).
Units: metres, seconds, world frame.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from autopath_data.config import check, check_ranges
from autopath_data.geometry import scalar_bilinear
from autopath_data.solvers.base import PlanBatch, SpeedModel, Status, path_metrics
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

NAME = "ompl"
# PRM / PRMstar / LazyPRM grow their roadmap in a second thread that calls the Python
# validity checker and deadlock on the GIL; FMT / BFMT need a sample count, not a time budget.
PlannerName = Literal[
    "RRTConnect",
    "RRT",
    "RRTstar",
    "InformedRRTstar",
    "BITstar",
    "SORRTstar",
    "AORRTC",
    "KPIECE1",
]
PLANNERS = get_args(PlannerName)


def query_seed(seed: int, start: np.ndarray, goal: np.ndarray) -> int:
    """OMPL's RNG seed for one query: a 32-bit hash of (seed, start, goal), never 0."""
    import hashlib

    h = hashlib.blake2b(digest_size=4)
    h.update(int(seed).to_bytes(8, "little"))
    h.update(np.asarray([start, goal], dtype="<f8").tobytes())
    return int.from_bytes(h.digest(), "little") or 1


@dataclass(frozen=True)
class OmplConfig:
    """OMPL settings.

    Reproducible by construction: each query reseeds OMPL's RNG from (``seed``, start, goal),
    and the planner stops after ``iterations`` planner iterations (termination-condition
    checks), not after a wall-clock time, so a query gives the same path in any process, worker
    count or machine load. ``time_budget`` (s) is only a safety cap: a query that reaches it is
    reported as a timeout (the one outcome that depends on the machine). ``simplify``: OMPL's
    ``simplifyMax`` (deterministic) on the solution. ``resolution``: motion check step as a
    fraction of the space extent, capped at half a grid cell.
    """

    planner: PlannerName = "RRTConnect"
    objective: Literal["travel_time", "length_clearance"] = "travel_time"
    iterations: int = 20_000
    time_budget: float = 30.0
    simplify: bool = True
    smooth: bool = False
    resolution: float = 0.005
    margin: float = 0.01
    clearance_weight: float = 0.05
    cost_step: float = 0.05
    speed: SpeedModel = field(default_factory=SpeedModel)
    seed: int = 0
    log_level: Literal["error", "warn", "info"] = "error"

    def __post_init__(self) -> None:
        check(
            self.planner in PLANNERS,
            "planner",
            f"must be one of {list(PLANNERS)}, got {self.planner!r}",
        )
        check(
            self.objective in ("travel_time", "length_clearance"),
            "objective",
            f"must be 'travel_time' or 'length_clearance', got {self.objective!r}",
        )
        check(self.time_budget > 0, "time_budget", f"must be > 0 s, got {self.time_budget}")
        check(
            0 < self.resolution <= 0.1, "resolution", f"must be in (0, 0.1], got {self.resolution}"
        )
        check(self.margin >= 0, "margin", f"must be >= 0 m, got {self.margin}")
        check(
            self.clearance_weight >= 0,
            "clearance_weight",
            f"must be >= 0 m, got {self.clearance_weight}",
        )
        check(self.cost_step > 0, "cost_step", f"must be > 0 m, got {self.cost_step}")
        check(self.seed >= 0, "seed", f"must be >= 0, got {self.seed}")
        check_ranges(self, {"time_budget": (0, 3600, "(]")}, unit="s")
        check_ranges(self, {"iterations": (1, 10**9)})
        check_ranges(
            self,
            {"margin": (0, 10), "clearance_weight": (0, 100), "cost_step": (1e-4, 10)},
            unit="m",
        )
        check_ranges(self, {"seed": (0, 2**31, "[)")})  # OMPL's RNG takes a 32-bit seed


def _import_ompl():
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    return ob, og, ou


def _make_objective(ob, si, cfg: OmplConfig, sdf: Callable[[float, float], float], radius: float):
    """A Python OptimizationObjective (motionCost/stateCost; the StateCostIntegral hook is dead)."""
    sp = cfg.speed
    step = cfg.cost_step
    if cfg.objective == "travel_time":
        lo, hi, scale = sp.d_min, sp.d_max, sp.v_max / sp.d_max
        uniform = sp.uniform

        def slowness(x: float, y: float) -> float:
            if uniform:
                return 1.0 / sp.v_max
            return 1.0 / (scale * min(max(sdf(x, y) - radius, lo), hi))

        floor = 1.0 / sp.v_max
    else:
        w = cfg.clearance_weight

        def slowness(x: float, y: float) -> float:
            return 1.0 + w / max(sdf(x, y) - radius, 0.01)

        floor = 1.0

    class _Objective(ob.OptimizationObjective):
        def stateCost(self, s):  # noqa: N802 (OMPL API)
            return ob.Cost(slowness(s[0], s[1]))

        def motionCost(self, s1, s2):  # noqa: N802
            x1, y1, x2, y2 = s1[0], s1[1], s2[0], s2[1]
            length = math.hypot(x2 - x1, y2 - y1)
            n = int(length / step) + 1
            tot = 0.0
            for k in range(n):
                t = (k + 0.5) / n
                tot += slowness(x1 + (x2 - x1) * t, y1 + (y2 - y1) * t)
            return ob.Cost(length * tot / n)

        def motionCostHeuristic(self, s1, s2):  # noqa: N802 (admissible: the fastest speed)
            return ob.Cost(floor * math.hypot(s2[0] - s1[0], s2[1] - s1[1]))

    return _Objective(si)


class OmplSolver:
    """OMPL fallback: one planning problem per query, each with ``time_budget`` seconds."""

    name = NAME

    def __init__(self, config: OmplConfig | None = None):
        self.config = config or OmplConfig()

    def plan(
        self, world: World, starts: np.ndarray, goals: np.ndarray, footprint: Footprint
    ) -> PlanBatch:
        """Plan N queries (starts/goals [N, 2], m) one by one."""
        cfg = self.config
        ob, og, ou = _import_ompl()
        level = {
            "error": ou.LogLevel.LOG_ERROR,
            "warn": ou.LogLevel.LOG_WARN,
            "info": ou.LogLevel.LOG_INFO,
        }
        ou.setLogLevel(level[cfg.log_level])
        starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
        n = len(starts)
        batch = PlanBatch.empty(NAME, n)
        if n == 0:
            return batch
        r = footprint.circumscribed_radius
        need = r + cfg.margin
        x0, y0, x1, y1 = world.bounds
        if x1 - x0 <= 2 * r or y1 - y0 <= 2 * r:
            for q in range(n):
                batch.status[q], batch.reason[q] = (
                    Status.UNREACHABLE,
                    "world narrower than the footprint",
                )
            return batch
        sdf = scalar_bilinear(world.sdf, world.origin, world.resolution)  # the validity's hot path
        space = ob.RealVectorStateSpace(2)
        bounds = ob.RealVectorBounds(2)
        bounds.setLow(0, x0 + r)
        bounds.setHigh(0, x1 - r)
        bounds.setLow(1, y0 + r)
        bounds.setHigh(1, y1 - r)
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)

        def valid(s) -> bool:
            return sdf(s[0], s[1]) >= need

        ss.setStateValidityChecker(valid)
        si = ss.getSpaceInformation()
        extent = math.hypot(x1 - x0 - 2 * r, y1 - y0 - 2 * r)
        si.setStateValidityCheckingResolution(min(cfg.resolution, 0.5 * world.resolution / extent))
        objective = _make_objective(ob, si, cfg, sdf, r)
        ss.setOptimizationObjective(objective)
        inb = world.in_bounds(starts, r), world.in_bounds(goals, r)
        paths: list[np.ndarray] = []
        solved: list[int] = []
        for q in range(n):
            t0 = time.perf_counter()
            (sx, sy), (gx, gy) = starts[q], goals[q]
            why = ""
            if not inb[1][q]:
                why = f"goal outside the bounds shrunk by {r:.3f} m"
            elif sdf(gx, gy) < need:
                why = f"goal not free: SDF {sdf(gx, gy):.3f} m < required {need:.3f} m"
            elif not inb[0][q]:
                why = f"start outside the bounds shrunk by {r:.3f} m"
            elif sdf(sx, sy) < need:
                why = f"start not free: SDF {sdf(sx, sy):.3f} m < required {need:.3f} m"
            if why:
                batch.status[q], batch.reason[q] = Status.UNREACHABLE, why
                batch.seconds[q] = time.perf_counter() - t0
                continue
            # Reseed, then build the planner: every RNG it and the simplifier draw from starts
            # from this query's seed, whatever ran before in this process. (OMPL logs that the
            # seed changes after generation started: that is the point, so quiet it here.)
            ou.setLogLevel(ou.LogLevel.LOG_NONE)
            ou.RNG.setSeed(query_seed(cfg.seed, starts[q], goals[q]))
            ou.setLogLevel(level[cfg.log_level])
            ss.clear()
            ss.setPlanner(getattr(og, cfg.planner)(si))
            a, b = space.allocState(), space.allocState()
            a[0], a[1], b[0], b[1] = sx, sy, gx, gy
            ss.setStartAndGoalStates(a, b)
            calls = [0]
            deadline = t0 + cfg.time_budget

            def stop(calls=calls, deadline=deadline) -> bool:
                calls[0] += 1
                # The clock is read rarely: only the safety cap depends on it.
                return calls[0] > cfg.iterations or (
                    calls[0] % 256 == 0 and time.perf_counter() > deadline
                )

            status = ss.solve(ob.PlannerTerminationCondition(stop))
            if not ss.haveExactSolutionPath():
                capped = calls[0] <= cfg.iterations
                batch.status[q] = Status.TIMEOUT
                batch.reason[q] = (
                    f"{cfg.planner}: no exact solution in "
                    + (
                        f"{cfg.time_budget:g} s (safety cap)"
                        if capped
                        else f"{cfg.iterations} iterations"
                    )
                    + f" ({status.asString()})"
                )
                batch.seconds[q] = time.perf_counter() - t0
                continue
            path = ss.getSolutionPath()
            if cfg.simplify:
                ss.getPathSimplifier().simplifyMax(path)
            if cfg.smooth:
                ss.getPathSimplifier().smoothBSpline(path, 3)
            m = path.getStateCount()
            p = np.array(
                [[path.getState(i)[0], path.getState(i)[1]] for i in range(m)], dtype=np.float64
            )
            p[0] = starts[q]
            if np.linalg.norm(p[-1] - goals[q]) <= 1e-6:
                p[-1] = goals[q]
            else:
                p = np.concatenate([p, goals[q][None]])
            paths.append(p)
            solved.append(q)
            batch.paths[q] = p
            batch.status[q] = Status.OK
            batch.iterations[q] = m
            batch.seconds[q] = time.perf_counter() - t0
        if solved:
            cost, length, clear = path_metrics(world, footprint, cfg.speed, paths)
            # Whatever the planning objective, the stored cost is the travel time under the
            # shared speed model, so costs compare across solvers.
            idx = np.asarray(solved)
            batch.cost[idx], batch.length[idx], batch.min_clearance[idx] = cost, length, clear
        batch.extra["planner"] = cfg.planner
        return batch
