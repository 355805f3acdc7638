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

from autopath_data.config import check_settings, setting
from autopath_data.geometry import grid_cell, resample_by_count, scalar_bilinear
from autopath_data.solvers.base import (
    PlanBatch,
    ProgressCallback,
    SpeedModel,
    Status,
    path_metrics,
    reporter,
)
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
Objective = Literal["travel_time", "length_clearance"]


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

    Travel-time optimisation (issue 13; the defaults keep the datasets made before it):
    ``optimise`` > 0 relaxes each simplified path for that many iterations against its travel
    time under ``speed`` (:func:`relax_travel_time`: deterministic gradient steps on the exact
    SDF sampled at ``optimise_resolution`` m, the exact clearance of every point kept >=
    ``optimise_margin``); the relaxed path replaces the planner's only when its travel time
    on the exact SDF is lower and every chord stays clear. ``restarts`` > 1 plans the query
    that many times (seeds ``query_seed(seed + k, start, goal)``), relaxes each and keeps the
    cheapest: the planner's first homotopy class is often a long way round.
    ``exact_validity``: the validity checker (and the objective) read the exact-SDF grid at
    ``optimise_resolution`` instead of the world's grid, whose bilinear SDF underestimates
    clearance between obstacles and, with ``margin``, closes passages the footprint fits.
    """

    planner: PlannerName = setting("RRTConnect", choices=PLANNERS)
    objective: Objective = setting("travel_time", choices=get_args(Objective))
    iterations: int = setting(20_000, ge=1, le=10**9)
    time_budget: float = setting(30.0, gt=0, le=3600, unit="s")
    simplify: bool = True
    smooth: bool = False
    resolution: float = setting(0.005, gt=0, le=0.1)
    margin: float = setting(0.01, ge=0, le=10, unit="m")
    clearance_weight: float = setting(0.05, ge=0, le=100, unit="m")
    cost_step: float = setting(0.05, ge=1e-4, le=10, unit="m")
    speed: SpeedModel = field(default_factory=SpeedModel)
    seed: int = setting(0, ge=0, lt=2**31)  # OMPL's RNG takes a 32-bit seed
    log_level: Literal["error", "warn", "info"] = "error"
    optimise: int = setting(0, ge=0, le=10**5)
    optimise_spacing: float = setting(0.05, ge=1e-3, le=1, unit="m")
    optimise_margin: float = setting(0.01, ge=0, le=1, unit="m")
    optimise_resolution: float = setting(0.01, ge=1e-3, le=1, unit="m")
    restarts: int = setting(1, ge=1, le=100)
    exact_validity: bool = False

    def __post_init__(self) -> None:
        check_settings(self)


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


def exact_sdf_grid(world: World, resolution: float, band: float) -> World:
    """The world's primitives on a ``resolution`` m grid whose SDF is exact at every node
    nearer than ``band`` to an obstacle (``World``'s ``exact_band``)."""
    return world.regrid(resolution, max(band, world.exact_band))


def _sdf_and_gradient(grid: World, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear SDF [N] (m) and its gradient [N, 2] on ``grid``'s nodes at points [N, 2]."""
    i, j, tx, ty = grid_cell(p, grid.origin, grid.resolution, grid.shape)
    g = grid.sdf
    v00, v10 = g[j, i].astype(np.float64), g[j, i + 1].astype(np.float64)
    v01, v11 = g[j + 1, i].astype(np.float64), g[j + 1, i + 1].astype(np.float64)
    d = v00 * (1 - tx) * (1 - ty) + v10 * tx * (1 - ty) + v01 * (1 - tx) * ty + v11 * tx * ty
    gx = ((v10 - v00) * (1 - ty) + (v11 - v01) * ty) / grid.resolution
    gy = ((v01 - v00) * (1 - tx) + (v11 - v10) * tx) / grid.resolution
    return d, np.stack([gx, gy], 1)


def exact_travel_time(
    world: World, radius: float, speed: SpeedModel, path: np.ndarray, spacing: float = 0.01
) -> tuple[float, float]:
    """(travel time s, minimum clearance m) of a path on the exact SDF
    (``World.exact_signed_distance``, brute force: for the few fallback paths only): midpoint
    rule of ds / S at pieces <= ``spacing`` m; the clearance at the piece midpoints and the
    vertices (circumscribed disc of ``radius``)."""
    p = np.asarray(path, dtype=np.float64)
    if len(p) < 2:
        return math.inf, math.nan
    seg = np.diff(p, axis=0)
    ds = np.linalg.norm(seg, axis=1)
    m = np.maximum(np.ceil(ds / spacing).astype(np.int64), 1)
    rep = np.repeat(np.arange(len(seg)), m)
    first = np.cumsum(m) - m
    t = (np.arange(m.sum()) - np.repeat(first, m) + 0.5) / m[rep]
    mid = p[:-1][rep] + seg[rep] * t[:, None]
    d = world.exact_signed_distance(np.concatenate([mid, p]))
    s = speed.speed_from_distance(d[: len(mid)], radius)
    return float(np.sum(ds[rep] / m[rep] / s)), float(d.min() - radius)


def relax_travel_time(
    grid: World,
    radius: float,
    speed: SpeedModel,
    path: np.ndarray,
    iterations: int,
    spacing: float = 0.05,
    margin: float = 0.01,
    lo: np.ndarray | None = None,
    hi: np.ndarray | None = None,
) -> np.ndarray:
    """Lower a path's travel time by deterministic gradient steps; returns the new path.

    The path is resampled evenly (ends fixed) and its interior points move down the gradient
    of the trapezoid travel time ``sum |dq| (1/S(q_k) + 1/S(q_k+1)) / 2``, S the speed model
    of the SDF on ``grid`` (bilinear, with its gradient), each step scaled by the local
    slowness (a length-like step) and capped at 0.3 of the point spacing. Coarse to fine:
    the first 40 % of the iterations at 4 x ``spacing``, the next 30 % at 2 x, the rest at
    ``spacing`` (a local step only diffuses along the path: a coarse level straightens it in
    few steps). For the first 70 % of the iterations the speed's lower clip is 0.005 m
    instead of ``d_min``, so points in the flat slow band next to obstacles are pushed out of
    it (the true model's clip leaves no gradient there); then the true model. After each
    step a point closer than ``margin`` to an obstacle is pushed back along the SDF gradient,
    and points stay in ``[lo, hi]``; every 10 steps (and at each level) the path is
    resampled evenly again. No randomness.
    """
    p = np.asarray(path, dtype=np.float64)
    if len(p) < 2 or iterations <= 0:
        return p
    v, dmin, dmax = speed.v_max, speed.d_min, speed.d_max
    a, b = p[0].copy(), p[-1].copy()
    lo = np.full(2, -np.inf) if lo is None else np.asarray(lo, dtype=np.float64)
    hi = np.full(2, np.inf) if hi is None else np.asarray(hi, dtype=np.float64)
    switch = int(0.7 * iterations)
    level_end = (int(0.4 * iterations), int(0.7 * iterations), iterations)
    level_h = (4.0 * spacing, 2.0 * spacing, spacing)

    def even(q: np.ndarray, h: float) -> np.ndarray:
        length = float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum())
        return resample_by_count(q, max(int(np.ceil(length / h)) + 1, 3))

    q = p
    level = -1
    for it in range(iterations):
        while level < 2 and (level < 0 or it >= level_end[level]):
            level += 1
            h = level_h[level]
            q = even(q, h)
        eps = 0.005 if it < switch else dmin
        d, gd = _sdf_and_gradient(grid, q)
        c = d - radius
        if speed.uniform:
            sig = np.full(len(q), 1.0 / v)
            gs = np.zeros_like(q)
        else:
            cc = np.clip(c, eps, dmax)
            sig = dmax / (v * cc)
            active = (c > eps) & (c < dmax)
            # d sigma / dq = -sigma^2 dS/dq, dS/dq = v / d_max * grad d inside the active band.
            gs = np.where(active[:, None], -(sig**2)[:, None] * (v / dmax) * gd, 0.0)
        seg = np.diff(q, axis=0)
        ell = np.maximum(np.linalg.norm(seg, axis=1), 1e-12)
        u = seg / ell[:, None]
        w = 0.5 * (sig[:-1] + sig[1:])
        grad = (
            w[:-1, None] * u[:-1]
            - w[1:, None] * u[1:]
            + 0.5 * (ell[:-1] + ell[1:])[:, None] * gs[1:-1]
        )
        step = -0.5 * h * grad / sig[1:-1, None]
        sn = np.linalg.norm(step, axis=1)
        step *= np.minimum(1.0, 0.3 * h / np.maximum(sn, 1e-12))[:, None]
        inner = q[1:-1] + step
        for _ in range(2):
            di, gi = _sdf_and_gradient(grid, inner)
            deficit = margin - (di - radius)
            bad = deficit > 0
            if not bad.any():
                break
            gn = np.maximum(np.linalg.norm(gi[bad], axis=1), 1e-12)
            inner[bad] += (deficit[bad] / gn)[:, None] * (gi[bad] / gn[:, None])
        inner = np.clip(inner, lo, hi)
        q = np.concatenate([a[None], inner, b[None]])
        if (it + 1) % 10 == 0:
            q = even(q, h)
    q = even(q, level_h[-1])
    q[0], q[-1] = a, b
    return q


class OmplSolver:
    """OMPL fallback: one planning problem per query, each with ``time_budget`` seconds."""

    name = NAME

    def __init__(self, config: OmplConfig | None = None):
        self.config = config or OmplConfig()

    def _grid(self, world: World, footprint: Footprint) -> World:
        """The exact-SDF grid the relaxation reads (cached for the latest world)."""
        cfg = self.config
        band = footprint.circumscribed_radius + cfg.speed.d_max + 2.0 * cfg.optimise_resolution
        key = (id(world), world.content_hash, cfg.optimise_resolution, band)
        cache = getattr(self, "_grid_cache", None)
        if cache is None or cache[0] != key:
            cache = (key, exact_sdf_grid(world, cfg.optimise_resolution, band))
            self._grid_cache = cache
        return cache[1]

    def _optimised(
        self,
        world: World,
        footprint: Footprint,
        path: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> tuple[np.ndarray, float]:
        """(path, exact travel time): the relaxed path where it is cheaper and clear, else the
        planner's own (an invalid planner path costs inf, so a clear relaxed one wins)."""
        cfg = self.config
        r = footprint.circumscribed_radius
        cost0, clear0 = exact_travel_time(world, r, cfg.speed, path)
        if not clear0 >= 0:
            cost0 = math.inf
        if cfg.optimise <= 0:
            return path, cost0
        relaxed = relax_travel_time(
            self._grid(world, footprint),
            r,
            cfg.speed,
            path,
            cfg.optimise,
            cfg.optimise_spacing,
            cfg.optimise_margin,
            lo,
            hi,
        )
        cost1, clear1 = exact_travel_time(world, r, cfg.speed, relaxed)
        if clear1 >= 0.5 * cfg.optimise_margin and cost1 < cost0:
            return relaxed, cost1
        return path, cost0

    def plan(
        self,
        world: World,
        starts: np.ndarray,
        goals: np.ndarray,
        footprint: Footprint,
        progress: ProgressCallback | None = None,
    ) -> PlanBatch:
        """Plan N queries (starts/goals [N, 2], m) one by one; ``progress`` hears ``("ompl",
        queries done, N)``."""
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
        # The validity's hot path: the world's SDF grid, or (exact_validity) the exact-SDF grid.
        vg = self._grid(world, footprint) if cfg.exact_validity else world
        sdf = scalar_bilinear(vg.sdf, vg.origin, vg.resolution)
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
        bounds_lo, bounds_hi = np.array([x0 + r, y0 + r]), np.array([x1 - r, y1 - r])
        paths: list[np.ndarray] = []
        solved: list[int] = []
        report = reporter(progress)
        for q in range(n):
            report("ompl", q, n)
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
            best: np.ndarray | None = None
            best_cost = math.inf
            states = 0
            fail = ""
            for k in range(cfg.restarts):
                # Reseed, then build the planner: every RNG it and the simplifier draw from
                # starts from this query's seed, whatever ran before in this process. (OMPL
                # logs that the seed changes after generation started: that is the point, so
                # quiet it here.)
                ou.setLogLevel(ou.LogLevel.LOG_NONE)
                ou.RNG.setSeed(query_seed(cfg.seed + k, starts[q], goals[q]))
                ou.setLogLevel(level[cfg.log_level])
                ss.clear()
                ss.setPlanner(getattr(og, cfg.planner)(si))
                a, b = space.allocState(), space.allocState()
                a[0], a[1], b[0], b[1] = sx, sy, gx, gy
                ss.setStartAndGoalStates(a, b)
                calls = [0]
                deadline = time.perf_counter() + cfg.time_budget

                def stop(calls=calls, deadline=deadline) -> bool:
                    calls[0] += 1
                    # The clock is read rarely: only the safety cap depends on it.
                    return calls[0] > cfg.iterations or (
                        calls[0] % 256 == 0 and time.perf_counter() > deadline
                    )

                status = ss.solve(ob.PlannerTerminationCondition(stop))
                if not ss.haveExactSolutionPath():
                    capped = calls[0] <= cfg.iterations
                    fail = (
                        f"{cfg.planner}: no exact solution in "
                        + (
                            f"{cfg.time_budget:g} s (safety cap)"
                            if capped
                            else f"{cfg.iterations} iterations"
                        )
                        + f" ({status.asString()})"
                    )
                    continue
                path = ss.getSolutionPath()
                if cfg.simplify:
                    ss.getPathSimplifier().simplifyMax(path)
                if cfg.smooth:
                    ss.getPathSimplifier().smoothBSpline(path, 3)
                m = path.getStateCount()
                p = np.array(
                    [[path.getState(i)[0], path.getState(i)[1]] for i in range(m)],
                    dtype=np.float64,
                )
                p[0] = starts[q]
                if np.linalg.norm(p[-1] - goals[q]) <= 1e-6:
                    p[-1] = goals[q]
                else:
                    p = np.concatenate([p, goals[q][None]])
                if cfg.optimise > 0 or cfg.restarts > 1:
                    p, c = self._optimised(world, footprint, p, bounds_lo, bounds_hi)
                else:
                    c = 0.0
                if best is None or c < best_cost:
                    best, best_cost, states = p, c, m
            if best is None:
                batch.status[q] = Status.TIMEOUT
                batch.reason[q] = fail
                batch.seconds[q] = time.perf_counter() - t0
                continue
            paths.append(best)
            solved.append(q)
            batch.paths[q] = best
            batch.status[q] = Status.OK
            batch.iterations[q] = states
            batch.seconds[q] = time.perf_counter() - t0
        report("ompl", n, n)
        if solved:
            cost, length, clear = path_metrics(world, footprint, cfg.speed, paths)
            # Whatever the planning objective, the stored cost is the travel time under the
            # shared speed model, so costs compare across solvers.
            idx = np.asarray(solved)
            batch.cost[idx], batch.length[idx], batch.min_clearance[idx] = cost, length, clear
        batch.extra["planner"] = cfg.planner
        return batch
