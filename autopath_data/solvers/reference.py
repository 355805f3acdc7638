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
- ``exact_path_metrics``: a polyline's travel time under the same speed model with the exact
  SDF (``World.exact_signed_distance``, brute force over the primitives), the midpoint rule
  at ``spacing`` (1 cm), its length and its minimum exact clearance (disc footprint; a box
  uses its circumscribed disc, as the speed model does).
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
import skfmm

from autopath_data.config import check, check_ranges
from autopath_data.geometry import cell_corners, grid_cell
from autopath_data.solvers.base import SpeedModel
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference settings: ``refine`` (grid ``world.resolution / refine``; or ``resolution``
    m when > 0), FMM ``order``, ``source_radius`` (fine cells), ``inside_bounds`` (the
    footprint must stay inside the bounds, as ``PathValidator`` requires) and ``spacing``
    (m, the exact-cost integration step)."""

    speed: SpeedModel = field(default_factory=SpeedModel)
    refine: int = 4
    resolution: float = 0.0
    order: int = 2
    source_radius: float = 1.5
    inside_bounds: bool = True
    spacing: float = 0.01

    def __post_init__(self) -> None:
        check(self.order in (1, 2), "order", f"must be 1 or 2, got {self.order}")
        check(1 <= self.refine <= 16, "refine", f"must be in 1..16, got {self.refine}")
        check(self.resolution >= 0, "resolution", f"must be >= 0 m, got {self.resolution}")
        check(
            0.5 <= self.source_radius <= 5,
            "source_radius",
            f"must be in [0.5, 5] cells, got {self.source_radius}",
        )
        check(self.spacing > 0, "spacing", f"must be > 0 m, got {self.spacing}")
        check_ranges(self, {"resolution": (0, 10), "spacing": (1e-4, 1)}, unit="m")


def exact_grid(world: World, resolution: float, footprint: Footprint, speed: SpeedModel) -> World:
    """The world's primitives on a grid of ``resolution`` m, SDF exact at every node within
    ``radius + d_max`` (>= 0.5 m) of a primitive (beyond it the speed is saturated)."""
    band = max(0.5, footprint.circumscribed_radius + speed.d_max + 2.0 * resolution)
    return World(
        bounds=world.bounds,
        circles=world.circles,
        boxes=world.boxes,
        polygons=world.polygons,
        resolution=resolution,
        family=world.family,
        seed=world.seed,
        params=world.params,
        exact_band=band,
    )


def exact_path_metrics(
    world: World,
    footprint: Footprint,
    speed: SpeedModel,
    paths: list[np.ndarray],
    spacing: float = 0.01,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Travel time (s), length (m) and minimum clearance (m) of each path under the EXACT SDF.

    The midpoint rule of ds / S at pieces of at most ``spacing`` m (as ``base.path_metrics``,
    but S from ``World.exact_signed_distance``); the clearance is the exact SDF minus the
    circumscribed radius, at the piece ends and midpoints. Paths of < 2 points: inf, NaN, NaN.
    """
    n = len(paths)
    cost = np.full(n, np.inf)
    length = np.full(n, np.nan)
    clear = np.full(n, np.nan)
    keep = [k for k in range(n) if len(paths[k]) >= 2]
    if not keep:
        return cost, length, clear
    r = footprint.circumscribed_radius
    a = np.concatenate([np.asarray(paths[k], np.float64)[:-1] for k in keep])
    b = np.concatenate([np.asarray(paths[k], np.float64)[1:] for k in keep])
    owner = np.concatenate([np.full(len(paths[k]) - 1, q) for q, k in enumerate(keep)])
    seg = b - a
    ds = np.linalg.norm(seg, axis=1)
    m = np.maximum(np.ceil(ds / spacing).astype(np.int64), 1)
    rep = np.repeat(np.arange(len(a)), m)
    first = np.cumsum(m) - m
    t = (np.arange(m.sum()) - np.repeat(first, m) + 0.5) / m[rep]
    mid = a[rep] + seg[rep] * t[:, None]
    d_mid = world.exact_signed_distance(mid)
    s = speed.speed_from_distance(d_mid, r)
    per_seg = np.bincount(rep, weights=(ds[rep] / m[rep]) / s, minlength=len(a))
    kk = np.asarray(keep)
    cost[kk] = np.bincount(owner, weights=per_seg, minlength=len(keep))
    length[kk] = np.bincount(owner, weights=ds, minlength=len(keep))
    ends = np.concatenate([a, b])
    d_end = world.exact_signed_distance(ends)
    c = np.full(len(keep), np.inf)
    np.minimum.at(c, owner[rep], d_mid - r)
    np.minimum.at(c, np.concatenate([owner, owner]), d_end - r)
    clear[kk] = c
    return cost, length, clear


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
            gx, gy = np.meshgrid(g.xs, g.ys)
            x0, y0, x1, y1 = world.bounds
            free &= (gx >= x0 + r) & (gx <= x1 - r) & (gy >= y0 + r) & (gy <= y1 - r)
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
        T = np.full(g.shape, np.inf)
        if (phi[self.free] < 0).any() and (phi[self.free] > 0).any():
            try:
                out = skfmm.travel_time(
                    np.ma.MaskedArray(phi, ~self.free),
                    self.speed_grid,
                    dx=g.resolution,
                    order=cfg.order,
                )
                mask = np.ma.getmaskarray(out)
                T = np.where(mask, np.inf, np.ma.getdata(out)).astype(np.float64)
                inner = (phi < 0) & self.free
                T[inner] = -T[inner]  # inside the source disc: time to its edge, negated
            except ValueError:
                pass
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
        num = np.zeros(len(starts))
        den = np.zeros(len(starts))
        for di, dj, wgt in (
            (0, 0, (1 - tx) * (1 - ty)),
            (1, 0, tx * (1 - ty)),
            (0, 1, (1 - tx) * ty),
            (1, 1, tx * ty),
        ):
            t = gf.T[j + dj, i + di]
            ok = np.isfinite(t)
            num += np.where(ok, wgt * np.where(ok, t, 0.0), 0.0)
            den += np.where(ok, wgt, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(den > 0, num / np.maximum(den, 1e-300), np.inf)
        zero = (den == 0) & np.isfinite(cell_corners(gf.T, i, j)).any(1)
        if zero.any():
            out[zero] = cell_corners(gf.T, i, j)[zero].min(1)
        return out + gf.offset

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
        return exact_path_metrics(
            self.world, self.footprint, self.config.speed, paths, self.config.spacing
        )[0]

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
