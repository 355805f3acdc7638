"""Solver chain: each solver in turn plans the still-unsolved queries; only validated paths stay.

Every candidate path is resampled to ``spacing`` m and checked by the independent fcl
``PathValidator`` (inside the bounds, ends at start and goal, collision-free for the
footprint); an invalid one falls through to the next solver. Queries whose ends are not free
or lie in different free components of the footprint's grid are reported ``unreachable``
and never given to a solver. Units: metres, seconds, world frame.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from autopath_data.config import check
from autopath_data.geometry import resample_by_spacing
from autopath_data.solvers.base import (
    PlanBatch,
    ProgressCallback,
    Solver,
    SpeedModel,
    Status,
    path_metrics,
    reporter,
)
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World


def _default_factory(world: World, footprint: Footprint) -> Any:
    from autopath_data.worlds.collision import PathValidator

    return PathValidator(world, footprint)


def _takes_progress(solver: Any) -> bool:
    """True when ``solver.plan`` takes a ``progress`` keyword (or ``**kwargs``)."""
    try:
        params = inspect.signature(solver.plan).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == "progress" or p.kind is p.VAR_KEYWORD for p in params)


def _reject_kind(reason: str) -> str:
    """A validator's rejection sentence as a short key (``per_solver[k]["rejected"]``)."""
    for key, kind in (
        ("out of bounds", "out_of_bounds"),
        ("collision", "collision"),
        ("start off", "start_off"),
        ("goal off", "goal_off"),
    ):
        if key in reason:
            return kind
    return "other"


class SolverChain:
    """Try ``solvers`` in order on the unsolved queries; keep only fcl-validated paths.

    ``validator``: an object with ``validate(path, start, goal) -> (ok, reason, PathCheck)``
    bound to one world (as the pipeline builds it), or a factory ``(world, footprint) ->
    validator`` (default: ``PathValidator(world, footprint)``). ``speed``: the model under
    which stored costs are recomputed for the resampled paths (default: the first solver's
    ``config.speed``, else ``SpeedModel()``). ``cost_resolution`` (m): 0 (default, as before)
    computes those costs on the world's SDF grid (bilinear, which underestimates clearance on
    ridges between obstacles by up to half a cell, ~2 cm at 0.04 m); > 0 on a grid of that
    resolution whose SDF is exact at its nodes (the same primitives; 0.01 m: within ~5 mm).

    ``extra``: ``solver_index`` [N] (who solved each query, -1 none), ``per_solver`` (per
    solver: attempted, valid, seconds, ``rejected`` counts by kind: ``out_of_bounds``,
    ``collision``, ``start_off``, ``goal_off``, ``other``) and ``reference_time`` [N] (s): the
    travel time at the start of the first solver batch that reports one
    (``extra["fmm_time"]``, the FMM's T at the start, inf where none); with the FMM's
    ``refine = 4``, ``exact_sdf``, ``margin = 0`` that is the 4x exact-SDF optimum of
    ``solvers.reference`` for every query the FMM reached, whichever solver stored the path.

    ``fallback_invalid``: True (default) hands a query whose path failed the fcl check on to
    the next solver; False hands on only the queries a solver could not plan, and a planned
    path that fails the check leaves its query ``INVALID`` (the pipeline draws a new one).
    """

    name = "chain"

    def __init__(
        self,
        solvers: Sequence[Solver],
        validator: Any | Callable[[World, Footprint], Any] | None = None,
        spacing: float = 0.05,
        speed: SpeedModel | None = None,
        cost_resolution: float = 0.0,
        fallback_invalid: bool = True,
    ):
        check(len(solvers) > 0, "solver.chain", "needs at least one solver")
        check(spacing > 0, "spacing", f"must be > 0 m, got {spacing}")
        check(cost_resolution >= 0, "cost_resolution", f"must be >= 0 m, got {cost_resolution}")
        self.cost_resolution = float(cost_resolution)
        self.fallback_invalid = bool(fallback_invalid)
        self._cost_grid: tuple[Any, World] | None = None
        self.solvers = list(solvers)
        self.validator = validator if validator is not None else _default_factory
        self.spacing = float(spacing)
        if speed is None:
            speed = next(
                (
                    s.config.speed
                    for s in self.solvers
                    if hasattr(getattr(s, "config", None), "speed")
                ),
                None,
            )
        self.speed = speed or SpeedModel()
        self._cache: tuple[int, Footprint, Any] | None = None

    def _validator(self, world: World, footprint: Footprint) -> Any:
        if hasattr(self.validator, "validate") and not isinstance(self.validator, type):
            return self.validator
        if self._cache is None or self._cache[0] != id(world) or self._cache[1] != footprint:
            self._cache = (id(world), footprint, self.validator(world, footprint))
        return self._cache[2]

    def _cost_world(self, world: World, footprint: Footprint) -> World:
        """The world whose SDF grid the stored costs are computed on (see cost_resolution)."""
        if self.cost_resolution <= 0:
            return world
        band = footprint.circumscribed_radius + self.speed.d_max + 2 * self.cost_resolution
        key = (id(world), world.content_hash, self.cost_resolution, band)
        if self._cost_grid is None or self._cost_grid[0] != key:
            grid = self._solver_grid(world, footprint, band)  # a solver's own, if the same
            if grid is None:
                grid = world.regrid(self.cost_resolution, max(band, world.exact_band))
            self._cost_grid = (key, grid)
        return self._cost_grid[1]

    def _solver_grid(self, world: World, footprint: Footprint, band: float) -> World | None:
        """A solver's exact-SDF grid of ``world`` at ``cost_resolution`` whose exact band covers
        ``band`` (the FMM's with ``refine``, ``exact_sdf``: the same nodes and values), so the
        cost grid is not built twice; None when no solver has one."""
        for s in self.solvers:
            grid_of = getattr(s, "grid", None)
            cfg = getattr(s, "config", None)
            if grid_of is None or not getattr(cfg, "exact_sdf", False):
                continue
            g = grid_of(world, footprint)
            if (
                isinstance(g, World)
                and g is not world
                and abs(g.resolution - self.cost_resolution) < 1e-12
                and g.exact_band >= band
            ):
                return g
        return None

    def plan(
        self,
        world: World,
        starts: np.ndarray,
        goals: np.ndarray,
        footprint: Footprint,
        labels: np.ndarray | None = None,
        progress: ProgressCallback | None = None,
    ) -> PlanBatch:
        """Plan N queries (starts/goals [N, 2], m). ``labels``: precomputed ``free_components``.
        ``progress``: ``(phase, done, total)`` from each solver whose ``plan`` takes it (see
        ``base.ProgressCallback``); it never changes the result and its exceptions are
        ignored."""
        starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
        n = len(starts)
        out = PlanBatch.empty(self.name, n)
        solver_index = np.full(n, -1, dtype=np.int64)
        per_solver = [
            {
                "name": getattr(s, "name", type(s).__name__),
                "attempted": 0,
                "valid": 0,
                "seconds": 0.0,
                "rejected": {},
            }
            for s in self.solvers
        ]
        reference_time = np.full(n, np.inf)
        have_reference = np.zeros(n, dtype=bool)
        out.extra.update(
            solver_index=solver_index, per_solver=per_solver, reference_time=reference_time
        )
        if n == 0:
            return out
        t0 = time.perf_counter()
        if labels is None:
            labels = footprint.free_components(world)
        cs = footprint.component_of(world, starts, labels)
        cg = footprint.component_of(world, goals, labels)
        reasons: list[list[str]] = [[] for _ in range(n)]
        for q in range(n):
            why = ""
            if cs[q] == 0:
                why = "start not free for the footprint"
            elif cg[q] == 0:
                why = "goal not free for the footprint"
            elif cs[q] != cg[q]:
                why = "start and goal lie in different free components"
            if why:
                out.status[q], out.reason[q] = Status.UNREACHABLE, why
        remaining = np.nonzero(out.status != Status.UNREACHABLE)[0]
        out.seconds[:] = (time.perf_counter() - t0) / n
        validator = self._validator(world, footprint) if len(remaining) else None
        report = reporter(progress) if progress is not None else None
        for k, solver in enumerate(self.solvers):
            if len(remaining) == 0:
                break
            stats = per_solver[k]
            t1 = time.perf_counter()
            kw = {"progress": report} if report is not None and _takes_progress(solver) else {}
            b = solver.plan(world, starts[remaining], goals[remaining], footprint, **kw)
            stats["attempted"] += len(remaining)
            out.seconds[remaining] += np.asarray(b.seconds, dtype=np.float64)
            t_ref = b.extra.get("fmm_time")
            if t_ref is not None:
                new = ~have_reference[remaining]
                reference_time[remaining[new]] = np.asarray(t_ref, dtype=np.float64)[new]
                have_reference[remaining] = True
            t2 = time.perf_counter()
            good_q, good_p, checks = [], [], []
            for m, q in enumerate(remaining):
                if b.status[m] != Status.OK:
                    out.status[q] = b.status[m]
                    reasons[q].append(f"{stats['name']}: {b.status[m]} ({b.reason[m]})")
                    continue
                path = resample_by_spacing(b.paths[m], self.spacing)
                ok, why, chk = validator.validate(path, starts[q], goals[q])
                if not ok:
                    kind = _reject_kind(why)
                    stats["rejected"][kind] = stats["rejected"].get(kind, 0) + 1
                    out.status[q] = Status.INVALID
                    reasons[q].append(f"{stats['name']}: invalid: {why}")
                    continue
                good_q.append(q)
                good_p.append(path)
                checks.append(chk)
                solver_index[q] = k
            if good_q:
                fcl_clear = [getattr(c, "min_clearance", None) for c in checks]
                need_sdf = not all(c is not None and np.isfinite(c) for c in fcl_clear)
                cost_world = self._cost_world(world, footprint)
                cost, length, clear = path_metrics(
                    cost_world, footprint, self.speed, good_p, clearance=need_sdf
                )
                for j, q in enumerate(good_q):
                    m = int(np.nonzero(remaining == q)[0][0])
                    out.paths[q] = good_p[j]
                    out.status[q] = Status.OK
                    out.reason[q] = ""
                    out.cost[q], out.length[q] = cost[j], length[j]
                    fcl_c = getattr(checks[j], "min_clearance", None)
                    out.min_clearance[q] = (
                        fcl_c if fcl_c is not None and np.isfinite(fcl_c) else clear[j]
                    )
                    out.iterations[q] = b.iterations[m]
            stats["valid"] += len(good_q)
            out.seconds[remaining] += (time.perf_counter() - t2) / len(remaining)
            stats["seconds"] += time.perf_counter() - t1
            passed_on = solver_index[remaining] < 0
            if not self.fallback_invalid:
                passed_on &= out.status[remaining] != Status.INVALID
            remaining = remaining[passed_on]
        for q in np.nonzero(solver_index < 0)[0]:
            out.reason[q] = "; ".join(reasons[q]) or out.reason[q] or "no solver ran"
            if out.status[q] == Status.NOT_RUN:
                out.status[q] = Status.UNSOLVED
        return out
