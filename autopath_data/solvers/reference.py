"""Independent optimality reference: travel time on a finer grid with the exact SDF.

What it computes (units: metres, seconds, world frame):

- ``exact_grid(world, h, footprint, speed)``: a :class:`World` of the same primitives at
  resolution ``h``. Its SDF is exact at every node (to float32) wherever it matters for the
  speed model: ``World`` evaluates every primitive within ``exact_band`` of a node exactly,
  and the band is set to ``radius + d_max`` (at least 0.5 m); a node outside it is farther
  than that from every primitive, where the speed is ``v_max`` whatever the exact distance.
- :class:`Reference` per world: for each goal, scikit-fmm ``travel_time`` (second order) on
  that grid (``refine`` x finer than the world's, default 4x) from a disc of
  ``source_radius`` cells around the goal, speed ``SpeedModel.speed_from_distance`` of the
  exact node SDF, nodes with exact clearance < 0 and (``inside_bounds``) nodes closer than
  the footprint's circumscribed radius to the bounds masked. ``T_ref(start)`` is the bilinear
  interpolation over the reached corners of the start's cell plus the time across the source
  disc (``source_radius * h / S(goal)``, S from the exact SDF at the goal).
- ``exact_path_metrics(world, footprint, paths, config)``: a polyline's travel time under the
  same speed model with the exact SDF (``World.exact_signed_distance``, brute force over the
  primitives), the midpoint rule at ``spacing`` (1 cm), its length and its minimum exact
  clearance (disc footprint; a box uses its circumscribed disc, as the speed model does).
- ``ratio = exact cost / T_ref``: the per-path optimality ratio.

What ``T_ref`` is: an estimate of the continuous optimum T* of the exact model (clearance >= 0,
inside the bounds), *not* a certified lower bound. Its errors, all O(h): the FMM scheme
(second order where T is smooth, first order at the source, at kinks of T and along the
masked boundary, where it overestimates), the staircased free set (a passage narrower than
about one fine cell for the robot's centre, i.e. clearance below ~h/2 = 5 mm at 4x, can be
closed: T_ref then overestimates), and the speed taken between nodes by the scheme. Measured
(tests/test_reference.py; benchmarks/optimality.py, docs/solvers.md "Optimality"): empty world
T_ref / (|s - g| / v) - 1 in [-0.0001, +0.0053] at 4x; a disc obstacle's tangent-arc-tangent
optimum within +0.61 % at 4x, +0.32 % at 8x; on 2,500 queries of the packaged recipes the 4x
T_ref lies above the 8x one by a median 0.03-0.6 %, p95 <= 1.9 %, max 3.7 % (thin gaps open
at 8x only). So a ratio slightly below 1 is the reference's discretisation error; score
against 8x where 1 % matters.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from autopath_data.config import check_settings, setting
from autopath_data.geometry import finite_bilinear, grid_cell, nodes_in_bounds, split_polylines
from autopath_data.solvers.base import SpeedModel, travel_times
from autopath_data.solvers.fmm import travel_time
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference settings: ``refine`` (grid ``world.resolution / refine``; or ``resolution``
    m when > 0), FMM ``order``, ``source_radius`` (fine cells), ``inside_bounds`` (the
    footprint must stay inside the bounds, as ``PathValidator`` requires) and ``spacing``
    (m, the exact-cost integration step)."""

    speed: SpeedModel = field(default_factory=SpeedModel)
    refine: int = setting(4, ge=1, le=16)
    resolution: float = setting(0.0, ge=0, le=10, unit="m")
    order: int = setting(2, choices=(1, 2))
    source_radius: float = setting(1.5, ge=0.5, le=5, unit="cells")
    inside_bounds: bool = True
    spacing: float = setting(0.01, ge=1e-4, le=1, unit="m")

    def __post_init__(self) -> None:
        check_settings(self)


def exact_grid(world: World, resolution: float, footprint: Footprint, speed: SpeedModel) -> World:
    """The world's primitives on a grid of ``resolution`` m, SDF exact at every node within
    ``radius + d_max`` (>= 0.5 m) of a primitive (beyond it the speed is saturated)."""
    band = max(0.5, footprint.circumscribed_radius + speed.d_max + 2.0 * resolution)
    return world.regrid(resolution, band)


def exact_path_metrics(
    world: World,
    footprint: Footprint,
    paths: list[np.ndarray],
    config: ReferenceConfig | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Travel time (s), length (m) and minimum clearance (m) of each path under the EXACT SDF.

    The midpoint rule of ds / S (``base.travel_times``) at pieces of at most
    ``config.spacing`` m, S of ``config.speed`` from ``World.exact_signed_distance``; the
    clearance is the exact SDF minus the circumscribed radius, at the piece ends and
    midpoints. Paths of < 2 points: inf, NaN, NaN.
    """
    cfg = config or ReferenceConfig()
    n = len(paths)
    clear = np.full(n, np.nan)
    pc = split_polylines(paths, cfg.spacing)
    if pc is None:
        return np.full(n, np.inf), clear.copy(), clear
    r = footprint.circumscribed_radius
    d_mid = world.exact_signed_distance(pc.mid)
    cost = travel_times(pc, cfg.speed.speed_from_distance(d_mid, r))
    d_end = world.exact_signed_distance(np.concatenate([pc.a, pc.b]))
    c = np.full(len(pc.keep), np.inf)
    np.minimum.at(c, pc.owner[pc.rep], d_mid - r)
    np.minimum.at(c, np.concatenate([pc.owner, pc.owner]), d_end - r)
    clear[pc.keep] = c
    return cost, pc.lengths(), clear


@dataclass
class GoalField:
    """One reference solve: ``T`` [ny, nx] (s, inf where unreachable) on the reference grid."""

    goal: np.ndarray
    T: np.ndarray
    offset: float


class Reference:
    """The reference optimum of one world for one footprint (``ReferenceConfig``).

    ``time(starts, goals)`` -> T_ref [N] (s; inf where the reference finds no feasible path),
    ``cost(paths)`` -> exact costs [N] (s), ``ratio(paths, starts, goals)`` -> cost / T_ref.
    The fine grid is built once (~0.2-0.6 s for a 10 x 10 m world at 0.01 m); each unique goal
    costs one FMM solve (~0.1-0.25 s at 10^6 nodes).
    """

    def __init__(self, world: World, footprint: Footprint, config: ReferenceConfig | None = None):
        self.config = cfg = config or ReferenceConfig()
        self.world = world
        self.footprint = footprint
        h = cfg.resolution if cfg.resolution > 0 else world.resolution / cfg.refine
        self.grid = g = exact_grid(world, h, footprint, cfg.speed)
        r = footprint.circumscribed_radius
        sdf = g.sdf.astype(np.float64)
        free = sdf >= r
        if cfg.inside_bounds:
            free &= nodes_in_bounds(g.xs, g.ys, world.bounds, r)
        self.free = free
        self.speed_grid = cfg.speed.speed_from_distance(sdf, r)
        self._fields: dict[bytes, GoalField] = {}

    @property
    def resolution(self) -> float:
        return self.grid.resolution

    def field(self, goal: np.ndarray) -> GoalField:
        """The reference solve towards ``goal`` [2] (cached per goal)."""
        goal = np.asarray(goal, dtype=np.float64).reshape(2)
        key = goal.tobytes()
        if key in self._fields:
            return self._fields[key]
        cfg, g = self.config, self.grid
        rho = cfg.source_radius * g.resolution
        gx, gy = np.meshgrid(g.xs, g.ys)
        phi = np.hypot(gx - goal[0], gy - goal[1]) - rho
        T = travel_time(phi, self.free, self.speed_grid, g.resolution, cfg.order)
        d_goal = self.world.exact_signed_distance(goal[None])
        s_goal = float(
            self.config.speed.speed_from_distance(d_goal, self.footprint.circumscribed_radius)[0]
        )
        gf = GoalField(goal=goal, T=T, offset=rho / s_goal)
        if len(self._fields) >= 64:
            self._fields.clear()
        self._fields[key] = gf
        return gf

    def _at(self, gf: GoalField, starts: np.ndarray) -> np.ndarray:
        g = self.grid
        i, j, tx, ty = grid_cell(starts, g.origin, g.resolution, g.shape)
        return finite_bilinear(gf.T, i, j, tx, ty) + gf.offset

    def time(self, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """T_ref [N] (s) of each query (starts/goals [N, 2]); one solve per unique goal."""
        starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
        out = np.full(len(starts), np.inf)
        if len(starts) == 0:
            return out
        uniq, inv = np.unique(goals, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        for k, goal in enumerate(uniq):
            sel = np.nonzero(inv == k)[0]
            out[sel] = self._at(self.field(goal), starts[sel])
        return out

    def cost(self, paths: list[np.ndarray]) -> np.ndarray:
        """Exact travel time [N] (s) of each path (``exact_path_metrics``)."""
        return exact_path_metrics(self.world, self.footprint, paths, self.config)[0]

    def ratio(
        self, paths: list[np.ndarray], starts: np.ndarray, goals: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ratio, exact cost, T_ref) [N] of each path against its query's reference."""
        t_ref = self.time(starts, goals)
        cost = self.cost(paths)
        with np.errstate(invalid="ignore", divide="ignore"):
            return cost / t_ref, cost, t_ref


def tangent_arc_length(start, goal, centre, radius: float) -> float:
    """Shortest path length (m) from ``start`` to ``goal`` around a disc of ``radius`` at
    ``centre`` (both ends outside it): the straight segment if it clears the disc, else
    tangent-arc-tangent. For validating references against a hand-computed optimum."""
    s = np.asarray(start, np.float64) - np.asarray(centre, np.float64)
    g = np.asarray(goal, np.float64) - np.asarray(centre, np.float64)
    a, b = float(np.linalg.norm(s)), float(np.linalg.norm(g))
    if a < radius or b < radius:
        raise ValueError("both ends must lie outside the disc")
    d = g - s
    t = float(np.clip(-(s @ d) / max(d @ d, 1e-300), 0.0, 1.0))
    if np.linalg.norm(s + t * d) >= radius:
        return float(np.linalg.norm(d))
    theta = float(np.arccos(np.clip(s @ g / (a * b), -1.0, 1.0)))
    arc = theta - np.arccos(radius / a) - np.arccos(radius / b)
    return float(np.sqrt(a * a - radius**2) + np.sqrt(b * b - radius**2) + radius * arc)
