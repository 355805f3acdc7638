"""Shared solver vocabulary: the speed model, path geometry helpers and the batch result.

Units: metres, seconds, world frame. A path is ``[M, 2]`` points from start to goal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from autopath_data.config import check
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

# Status codes stored with results (and, for solved ones, in the dataset as solver ids).
OK = "ok"


@dataclass(frozen=True)
class SpeedModel:
    """NTFields/PC-Planner speed: S = v_max * clip(d - r, d_min, d_max) / d_max.

    ``d`` is the world SDF (m) at the robot centre and ``r`` the footprint's circumscribed
    radius, so S falls to ``v_max * d_min / d_max`` at contact. Speeds in m/s.
    """

    v_max: float = 1.0
    d_min: float = 0.02
    d_max: float = 0.3
    # uniform=True: S = v_max everywhere (pure shortest path; the cost is length / v_max).
    uniform: bool = False

    def __post_init__(self) -> None:
        check(self.v_max > 0, "v_max", f"must be > 0 m/s, got {self.v_max}")
        check(self.d_min > 0, "d_min", f"must be > 0 m, got {self.d_min}")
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
        """Travel time (s) of a path: the integral of ds / S (midpoint rule, ``spacing`` m)."""
        p = resample_by_spacing(path, spacing)
        if len(p) < 2:
            return 0.0
        mid = 0.5 * (p[1:] + p[:-1])
        ds = np.linalg.norm(np.diff(p, axis=0), axis=1)
        return float((ds / self.speed(world, footprint, mid)).sum())


def path_length(path: np.ndarray) -> float:
    """Length (m) of a polyline [M, 2]."""
    p = np.asarray(path, dtype=np.float64)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def arclength(path: np.ndarray) -> np.ndarray:
    """Cumulative arc length [M] (m) along a polyline [M, 2], starting at 0."""
    p = np.asarray(path, dtype=np.float64)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def resample_by_count(path: np.ndarray, count: int) -> np.ndarray:
    """``count`` points [count, 2] evenly spaced in arc length along the polyline (ends kept)."""
    p = np.asarray(path, dtype=np.float64)
    s = arclength(p)
    if s[-1] <= 0:
        return np.repeat(p[:1], count, axis=0)
    t = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])], 1)


def resample_by_spacing(path: np.ndarray, spacing: float) -> np.ndarray:
    """Points along the polyline at most ``spacing`` m apart (ends kept)."""
    p = np.asarray(path, dtype=np.float64)
    n = max(int(np.ceil(path_length(p) / spacing)) + 1, 2)
    return resample_by_count(p, n)


def turning_per_metre(path: np.ndarray) -> float:
    """Total absolute heading change divided by length (deg/m): a smoothness measure."""
    p = np.asarray(path, dtype=np.float64)
    d = np.diff(p, axis=0)
    d = d[np.linalg.norm(d, axis=1) > 1e-9]
    if len(d) < 2:
        return 0.0
    h = np.arctan2(d[:, 1], d[:, 0])
    dh = np.abs((np.diff(h) + np.pi) % (2 * np.pi) - np.pi)
    return float(np.degrees(dh.sum()) / max(path_length(p), 1e-9))


@dataclass
class PlanBatch:
    """Results of planning N queries. ``paths[i]`` is ``[M_i, 2]`` (empty ``[0, 2]`` if failed).

    ``status[i]`` is ``"ok"`` or a short failure code (``"unreachable"``, ``"timeout"``,
    ``"collision"``, ``"not_converged"``, ...); ``reason[i]`` a human-readable sentence.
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
            status=np.array(["not_run"] * n, dtype=object),
            reason=[""] * n,
            cost=np.full(n, np.inf),
            length=np.full(n, np.nan),
            min_clearance=np.full(n, np.nan),
            iterations=np.zeros(n, dtype=np.int64),
            seconds=np.zeros(n),
        )


class Solver(Protocol):
    """Anything that plans a batch of queries in one world for one footprint."""

    name: str

    def plan(
        self, world: World, starts: np.ndarray, goals: np.ndarray, footprint: Footprint
    ) -> PlanBatch: ...
