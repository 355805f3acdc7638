"""Shared solver vocabulary: the speed model, statuses, path costs and the batch result.

Units: metres, seconds, world frame. A path is ``[M, 2]`` points from start to goal. The
polyline helpers (``path_length``, ``arclength``, ``resample_by_count``,
``resample_by_spacing``, ``turning_per_metre``) live in :mod:`autopath_data.geometry` and are
re-exported here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol

import numpy as np

from autopath_data.config import check, check_settings, setting
from autopath_data.geometry import (  # noqa: F401 (re-exported: the solvers' path helpers)
    PolylinePieces,
    arclength,
    path_length,
    resample_by_count,
    resample_by_spacing,
    split_polylines,
    turning_per_metre,
)
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World


class Status(StrEnum):
    """Per-query result codes of ``PlanBatch.status``; a ``str`` subclass, so each member equals
    (and prints as) its value: ``Status.OK == "ok"``."""

    OK = "ok"
    NOT_RUN = "not_run"  # no solver has tried it yet
    UNREACHABLE = "unreachable"  # an end not free / out of bounds, or no free connection
    INVALID_QUERY = "invalid_query"  # an end not free for the footprint (neural)
    TIMEOUT = "timeout"  # no solution within the time budget (OMPL)
    NOT_CONVERGED = "not_converged"  # the descent did not reach the goal
    COLLISION = "collision"  # the path collides and repair failed (neural)
    INVALID = "invalid"  # the chain's fcl validation rejected the path
    UNSOLVED = "unsolved"  # the chain ran out of solvers


OK = Status.OK


@dataclass(frozen=True)
class SpeedModel:
    """NTFields/PC-Planner speed: S = v_max * clip(d - r, d_min, d_max) / d_max.

    ``d`` is the world SDF (m) at the robot centre and ``r`` the footprint's circumscribed
    radius, so S falls to ``v_max * d_min / d_max`` at contact. Speeds in m/s.
    """

    v_max: float = setting(1.0, gt=0, le=100, unit="m/s")
    d_min: float = setting(0.02, gt=0, le=10, unit="m")
    d_max: float = setting(0.3, gt=0, le=100, unit="m")
    # uniform=True: S = v_max everywhere (pure shortest path; the cost is length / v_max).
    uniform: bool = False

    def __post_init__(self) -> None:
        check_settings(self)
        check(self.d_max > self.d_min, "d_max", f"must be > d_min ({self.d_min}), got {self.d_max}")

    def speed_from_distance(self, d: np.ndarray, radius: float) -> np.ndarray:
        if self.uniform:
            return np.full(np.shape(d), self.v_max, dtype=np.float64)
        return self.v_max * np.clip(np.asarray(d) - radius, self.d_min, self.d_max) / self.d_max

    def speed(self, world: World, footprint: Footprint, points: np.ndarray) -> np.ndarray:
        """Speed [N] (m/s) at world points [N, 2], from the bilinearly interpolated SDF grid
        (the same field the grid solvers see)."""
        return self.speed_from_distance(
            world.interpolate_sdf(points), footprint.circumscribed_radius
        )

    def speed_grid(self, world: World, footprint: Footprint) -> np.ndarray:
        """Speed on the world's grid nodes [ny, nx] (m/s)."""
        return self.speed_from_distance(
            world.sdf.astype(np.float64), footprint.circumscribed_radius
        )

    def path_cost(
        self, world: World, footprint: Footprint, path: np.ndarray, spacing: float = 0.01
    ) -> float:
        """Travel time (s) of one path [M, 2]: :func:`path_metrics`'s cost (0 for M < 2)."""
        if len(path) < 2:
            return 0.0
        return float(path_metrics(world, footprint, self, [path], spacing, clearance=False)[0][0])


def path_metrics(
    world: World,
    footprint: Footprint,
    speed: SpeedModel,
    paths: list[np.ndarray],
    spacing: float = 0.01,
    clearance: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Travel time (s), length (m) and minimum clearance (m) of each path, vectorised.

    :func:`travel_times` with the speed of the bilinear SDF grid (``SpeedModel.path_cost``
    is its single-path form): each segment is split into pieces of at most ``spacing`` m, the
    cost is the midpoint rule of ds / S, the clearance the footprint's clearance on that grid
    at the piece ends (heading = segment direction for a box); NaN when ``clearance`` is
    False (callers that have an exact fcl clearance skip it). Paths of fewer than 2 points:
    inf, NaN, NaN.
    """
    n = len(paths)
    clear = np.full(n, np.nan)
    pc = split_polylines(paths, spacing)
    if pc is None:
        return np.full(n, np.inf), clear.copy(), clear
    cost = travel_times(pc, speed.speed(world, footprint, pc.mid))
    if not clearance:
        return cost, pc.lengths(), clear
    # Clearance at the piece ends (the midpoints shifted by half a piece, plus the last point).
    rep, seg = pc.rep, pc.seg
    ends = np.concatenate([pc.a[rep] + seg[rep] * (pc.t - 0.5 / pc.m[rep])[:, None], pc.b])
    end_owner = np.concatenate([pc.owner[rep], pc.owner])
    if footprint.kind == "disc":
        c = footprint.clearance(world, ends, exact=False)
    else:
        yaw = np.arctan2(seg[:, 1], seg[:, 0])
        yaw = np.concatenate([yaw[rep], yaw])
        c = footprint.clearance(world, np.concatenate([ends, yaw[:, None]], 1), exact=False)
    out = np.full(len(pc.keep), np.inf)
    np.minimum.at(out, end_owner, c)
    clear[pc.keep] = out
    return cost, pc.lengths(), clear


def travel_times(pieces: PolylinePieces, speed: np.ndarray) -> np.ndarray:
    """Travel time [n] (s) of each polyline of ``pieces``: the one cost integrator.

    The midpoint rule of ds / S, with ``speed`` [P] (m/s) at the piece midpoints
    (``pieces.mid``); inf for a polyline of fewer than 2 points.
    """
    cost = np.full(pieces.n, np.inf)
    cost[pieces.keep] = pieces.per_polyline(pieces.piece / speed)
    return cost


@dataclass
class PlanBatch:
    """Results of planning N queries. ``paths[i]`` is ``[M_i, 2]`` (empty ``[0, 2]`` if failed).

    ``status[i]`` is a :class:`Status` (``"ok"`` or a short failure code: ``"unreachable"``,
    ``"timeout"``, ``"collision"``, ``"not_converged"``, ...); ``reason[i]`` a sentence.
    Costs are travel times (s) under the solver's speed model, lengths in m, clearances in m
    (signed, footprint accounted), ``iterations`` solver-specific, ``seconds`` wall time per query
    (batch time shared evenly where the solver is batched).
    """

    solver: str
    paths: list[np.ndarray]
    status: np.ndarray
    reason: list[str]
    cost: np.ndarray
    length: np.ndarray
    min_clearance: np.ndarray
    iterations: np.ndarray
    seconds: np.ndarray
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.paths)

    @property
    def ok(self) -> np.ndarray:
        return self.status == OK

    @classmethod
    def empty(cls, solver: str, n: int) -> PlanBatch:
        return cls(
            solver=solver,
            paths=[np.zeros((0, 2)) for _ in range(n)],
            status=np.array([Status.NOT_RUN] * n, dtype=object),
            reason=[""] * n,
            cost=np.full(n, np.inf),
            length=np.full(n, np.nan),
            min_clearance=np.full(n, np.nan),
            iterations=np.zeros(n, dtype=np.int64),
            seconds=np.zeros(n),
        )


# A solver's progress while it plans: ``progress(phase, done, total)``, ``done <= total``
# rising within a phase. Phases: ``train``, ``descend``, ``repair``, ``relax`` (neural),
# ``ompl`` (queries), ``fmm`` (goals). A side channel: it never changes a result.
ProgressCallback = Callable[[str, int, int], None]


class _Reporter:
    """A progress callback that cannot fail its caller: the first exception it raises
    switches it off."""

    def __init__(self, fn: ProgressCallback | None) -> None:
        self.fn = fn

    def __call__(self, phase: str, done: int, total: int) -> None:
        if self.fn is None:
            return
        try:
            self.fn(phase, int(done), int(total))
        except Exception:  # progress never fails a plan
            self.fn = None


def reporter(progress: ProgressCallback | None) -> ProgressCallback:
    """``progress`` made safe to call (a no-op for None; exceptions switch it off)."""
    return progress if isinstance(progress, _Reporter) else _Reporter(progress)


class Solver(Protocol):
    """Anything that plans a batch of queries in one world for one footprint. ``progress``
    (optional, keyword): a :data:`ProgressCallback`; the chain passes it only to solvers whose
    ``plan`` takes it."""

    name: str

    def plan(
        self,
        world: World,
        starts: np.ndarray,
        goals: np.ndarray,
        footprint: Footprint,
        progress: ProgressCallback | None = None,
    ) -> PlanBatch: ...
