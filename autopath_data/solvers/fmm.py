"""Grid Eikonal solver: scikit-fmm travel time from each goal, gradient-descent paths.

One second-order FMM solve per unique goal serves every start towards it. T is the travel
time (s) on the world's grid nodes (or, with ``refine`` > 1, on a finer grid; with
``exact_sdf``, on nodes whose SDF is the primitives' exact distance) from a small disc around
the goal, with speed ``SpeedModel.speed_from_distance`` of that SDF and the non-traversable
nodes (SDF below the footprint's circumscribed radius plus ``margin``, and, with
``inside_bounds``, nodes closer than that radius to the world bounds) masked as obstacles.
Paths descend T by sub-cell steps, vectorised over all starts of a goal. Units: metres,
seconds, world frame.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numba as nb
import numpy as np
import skfmm
from scipy import ndimage

from autopath_data.config import check, check_settings, setting
from autopath_data.geometry import (
    CELL_TOP,
    cell_corners,
    finite_bilinear,
    grid_cell,
    nodes_in_bounds,
)
from autopath_data.solvers.base import (  # path_metrics: also importable from here
    PlanBatch,
    ProgressCallback,
    SpeedModel,
    Status,
    path_metrics,
    reporter,
)
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

NAME = "fmm"


@dataclass(frozen=True)
class FmmConfig:
    """FMM solver settings.

    ``step`` / ``max_step``: descent step bounds in grid cells (the step grows with clearance,
    ``clearance_gain`` x (SDF - radius), between the two). ``max_steps``: descent step cap
    (0 = automatic from the grid size). ``goal_tol``: m, descent stops this close to the goal
    (0 = 2 cells); ``source_radius``: radius of the goal disc in cells. ``snap``: within this
    many cells of the goal, the descent finishes straight when that segment is clear (the
    gradient of T is least accurate near the source). ``margin``: extra clearance (m)
    required of the masked free space.

    Optimality settings (issue 13; every default keeps the datasets made before them):

    - ``refine``: solve on a grid ``refine`` x finer than the world's (the descent steps,
      ``source_radius``, ``snap`` and ``goal_tol``'s default stay in cells of that grid).
    - ``exact_sdf``: the speed, the free mask and the descent's SDF come from the exact SDF at
      the solve's nodes (the world's primitives evaluated there) instead of the world's grid
      (bilinearly upsampled when ``refine`` > 1), which underestimates clearance on ridges
      between obstacles and, with ``margin``, closes gaps the footprint fits through.
    - ``strict_bounds``: the descent stays in the true bounds shrunk by the footprint's
      radius (without it, in the grid's first/last node shrunk, which can lie past the bounds:
      BARN's grid ends at y = 15.02 m > 15 m), and its no-descent fallback moves to the lowest
      neighbour of the node nearest the point (without it: of a node ``radius`` below-left).
    - ``margin`` = 0 is the exact model's own constraint (clearance >= 0); the fcl validation
      still rejects a path that grazes an obstacle between its points.

    Recommended for the recipes (benchmarks/optimality.py, docs/solvers.md "Optimality"):
    ``refine = 4``, ``exact_sdf = true``, ``strict_bounds = true``, ``margin = 0.0``,
    ``max_step = 4.0`` (the same longest step in metres as ``refine = 1``).
    """

    speed: SpeedModel = field(default_factory=SpeedModel)
    order: int = setting(2, choices=(1, 2))
    step: float = setting(0.5, gt=0, le=1, unit="cells")
    max_step: float = setting(1.0, gt=0, le=100, unit="cells")
    clearance_gain: float = setting(0.5, ge=0, le=100, unit="cells")
    max_steps: int = setting(0, ge=0, le=10**7)
    goal_tol: float = setting(0.0, ge=0, le=10, unit="m")
    source_radius: float = setting(1.0, ge=0.5, le=5, unit="cells")
    snap: float = setting(4.0, ge=0, le=1000, unit="cells")
    margin: float = setting(0.0, ge=0, le=10, unit="m")
    inside_bounds: bool = True
    cost_spacing: float = setting(0.01, ge=1e-4, le=10, unit="m")
    refine: int = setting(1, ge=1, le=8)
    exact_sdf: bool = False
    strict_bounds: bool = False

    def __post_init__(self) -> None:
        check_settings(self)
        check(
            self.max_step >= self.step,
            "max_step",
            f"must be >= step ({self.step}), got {self.max_step}",
        )


@dataclass
class TimeField:
    """One FMM solve: ``T`` [ny, nx] travel time (s, inf where unreachable) and descent tables."""

    goal: np.ndarray
    T: np.ndarray
    reachable: np.ndarray
    table: np.ndarray  # [ny*nx, 3]: filled T, dT/dx, dT/dy
    sdf_table: np.ndarray  # [ny*nx, 3]: SDF, dSDF/dx, dSDF/dy (shared by every goal)
    offset: float  # s, travel time from the source disc edge to the goal itself
    grid: World | SolveGrid | None = None  # the nodes T lives on (None: the world's)


@dataclass
class SolveGrid:
    """The nodes a solve runs on (``refine`` > 1 or ``exact_sdf``; otherwise the world itself
    serves): nodes ``xs`` x ``ys`` (m), ``sdf`` [ny, nx] (m) at them."""

    xs: np.ndarray
    ys: np.ndarray
    resolution: float
    sdf: np.ndarray

    @property
    def origin(self) -> tuple[float, float]:
        return float(self.xs[0]), float(self.ys[0])

    @property
    def nx(self) -> int:
        return len(self.xs)

    @property
    def ny(self) -> int:
        return len(self.ys)

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.ys), len(self.xs)


def solve_grid(world: World, refine: int, exact: bool, band: float) -> World | SolveGrid:
    """The grid one FMM solve runs on: the world itself (``refine`` 1, grid SDF), the same
    primitives on a ``refine`` x finer grid with the SDF exact at its nodes (``exact``: a
    ``World`` whose ``exact_band`` is ``band``, so that every node nearer than ``band`` to an
    obstacle holds the exact distance), or the world's grid SDF bilinearly upsampled."""
    if refine == 1 and not exact:
        return world
    res = world.resolution / refine
    if exact:
        return world.regrid(res, max(band, world.exact_band))
    xs = world.xs[0] + res * np.arange((world.nx - 1) * refine + 1)
    ys = world.ys[0] + res * np.arange((world.ny - 1) * refine + 1)
    gx, gy = np.meshgrid(xs, ys)
    sdf = world.interpolate_sdf(np.stack([gx.ravel(), gy.ravel()], 1)).reshape(gx.shape)
    return SolveGrid(xs=xs, ys=ys, resolution=res, sdf=sdf)


def travel_time(
    phi: np.ndarray, free: np.ndarray, speed: np.ndarray, dx: float, order: int
) -> np.ndarray:
    """scikit-fmm travel time [ny, nx] (s) from the zero contour of ``phi`` [ny, nx] (the
    source disc's edge, ``phi < 0`` inside) through the ``free`` nodes at ``speed`` (m/s);
    inf where unreached. Inside the source disc skfmm gives the (positive) time to its edge:
    it is negated there, so that T keeps falling towards the goal."""
    T = np.full(phi.shape, np.inf)
    if (phi[free] < 0).any() and (phi[free] > 0).any():
        try:
            out = skfmm.travel_time(np.ma.MaskedArray(phi, ~free), speed, dx=dx, order=order)
            mask = np.ma.getmaskarray(out)
            T = np.where(mask, np.inf, np.ma.getdata(out)).astype(np.float64)
            inner = (phi < 0) & free
            T[inner] = -T[inner]
        except ValueError:
            pass
    return T


def cells(world: World | SolveGrid, points: np.ndarray):
    """``(b, tx, ty, nx)`` of world points [N, 2]: flat index of each cell's lower-left node
    and the fractional position in it [N, 1] (for :func:`gather`)."""
    i, j, tx, ty = grid_cell(points, world.origin, world.resolution, world.shape)
    return j * world.nx + i, tx[:, None], ty[:, None], world.nx


def gather(table: np.ndarray, cell) -> np.ndarray:
    """Bilinear interpolation [N, C] of a node table [ny*nx, C] at the ``cells`` of points."""
    b, tx, ty, nx = cell
    v0 = table[b] * (1 - tx) + table[b + 1] * tx
    v1 = table[b + nx] * (1 - tx) + table[b + nx + 1] * tx
    return v0 * (1 - ty) + v1 * ty


def bilinear(world: World | SolveGrid, table: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear interpolation [N, C] of a node table [ny*nx, C] at world points [N, 2]
    (``world``: any grid with ``nx``, ``origin``, ``resolution``, ``shape``)."""
    return gather(table, cells(world, points))


# ------------------------------------------------------------------ descent kernel
# The gradient descent on T, compiled: one query at a time (queries do not interact), with the
# floating-point operations of the batched numpy steps it replaced, so that the stored paths
# are the same bit for bit (benchmarks/same_arrays.py) at a fraction of the Python overhead.
@nb.njit(cache=True, inline="always")
def _cell(x, y, ox, oy, res, nx, ny):
    # geometry.grid_cell for one point: flat lower-left node, fractions in the cell
    fx = min(max((x - ox) / res, 0.0), nx - CELL_TOP)
    fy = min(max((y - oy) / res, 0.0), ny - CELL_TOP)
    i = np.int64(fx)
    j = np.int64(fy)
    return j * nx + i, fx - i, fy - j


@nb.njit(cache=True, inline="always")
def _lerp(table, c, b, tx, ty, nx):
    # gather() for column c of one point
    v0 = table[b, c] * (1 - tx) + table[b + 1, c] * tx
    v1 = table[b + nx, c] * (1 - tx) + table[b + nx + 1, c] * tx
    return v0 * (1 - ty) + v1 * ty


@nb.njit(cache=True)
def _push(buf, n, x, y):
    if n >= buf.shape[0]:
        grown = np.empty((2 * buf.shape[0], 2))
        grown[:n] = buf[:n]
        buf = grown
    buf[n, 0] = x
    buf[n, 1] = y
    return buf, n + 1


@nb.njit(cache=True)
def _descend_kernel(starts, goal, table, sdf_table, grid, xs, ys, max_steps, par, box, fr):
    """Descent of each start [K, 2] on the T table; ``grid`` = (origin x, origin y, cell m),
    ``par`` = (tol, h_min, h_max, snap, need, clearance_gain, radius) in m, ``box`` = the
    step's lower / upper clip and the fallback's node origin (x, y each), ``fr`` the snap
    segment's test fractions. Returns the recorded points [P, 2], each query's first row and
    count in them, its steps and whether it converged."""
    ox, oy, res = grid[0], grid[1], grid[2]
    nx, ny = xs.shape[0], ys.shape[0]
    tol, h_min, h_max, snap, need, gain, radius = par[:7]
    gxg, gyg = goal[0], goal[1]
    k = starts.shape[0]
    steps = np.zeros(k, np.int64)
    done = np.zeros(k, np.bool_)
    first = np.zeros(k, np.int64)
    counts = np.zeros(k, np.int64)
    buf = np.empty((64 * k + 64, 2))
    n = 0
    for q in range(k):
        px, py = starts[q, 0], starts[q, 1]
        first[q] = n
        buf, n = _push(buf, n, px, py)
        dx, dy = px - gxg, py - gyg
        if not math.sqrt(dx * dx + dy * dy) > tol:
            done[q] = True
            counts[q] = n - first[q]
            continue
        for _ in range(max_steps):
            dx, dy = px - gxg, py - gyg
            dg = math.sqrt(dx * dx + dy * dy)
            if dg <= snap:  # finish straight when the segment to the goal is clear
                clear = True
                for f in range(fr.shape[0]):
                    b, tx, ty = _cell(px + (gxg - px) * fr[f], py + (gyg - py) * fr[f],
                                      ox, oy, res, nx, ny)  # fmt: skip
                    for c in range(3):  # as before: the SDF's gradient columns too
                        if not _lerp(sdf_table, c, b, tx, ty, nx) >= need:
                            clear = False
                if clear:
                    done[q] = True
                    break
            b, tx, ty = _cell(px, py, ox, oy, res, nx, ny)
            t0 = _lerp(table, 0, b, tx, ty, nx)
            gx = _lerp(table, 1, b, tx, ty, nx)
            gy = _lerp(table, 2, b, tx, ty, nx)
            sdf = _lerp(sdf_table, 0, b, tx, ty, nx)
            gn = math.sqrt(gx * gx + gy * gy)
            h = min(max(gain * (sdf - radius), h_min), h_max)
            h = min(h, max(dg - 0.5 * tol, h_min))
            good = gn > 1e-12
            ux, uy = (-gx / gn, -gy / gn) if good else (0.0, 0.0)
            x, y = px + h * ux, py + h * uy
            # a step that leaves the free space is projected back onto it (along grad SDF)
            b, tx, ty = _cell(x, y, ox, oy, res, nx, ny)
            deficit = need - _lerp(sdf_table, 0, b, tx, ty, nx)
            if deficit > 0:
                sx = _lerp(sdf_table, 1, b, tx, ty, nx)
                sy = _lerp(sdf_table, 2, b, tx, ty, nx)
                m = max(math.sqrt(sx * sx + sy * sy), 1e-12)
                x += deficit * (sx / m)
                y += deficit * (sy / m)
            x = min(max(x, box[0]), box[2])
            y = min(max(y, box[1]), box[3])
            b, tx, ty = _cell(x, y, ox, oy, res, nx, ny)
            tn = _lerp(table, 0, b, tx, ty, nx)
            steps[q] += 1
            if not good or not tn < t0:
                # degenerate gradient or no descent: the lowest of the 8 neighbour nodes
                ci = min(max(np.int64(np.rint((px - box[4]) / res)), 0), nx - 1)
                cj = min(max(np.int64(np.rint((py - box[5]) / res)), 0), ny - 1)
                best, bi, bj = np.inf, -1, -1
                for oj in range(-1, 2):
                    for oi in range(-1, 2):
                        if oi == 0 and oj == 0:
                            continue
                        ni = min(max(ci + oi, 0), nx - 1)
                        nj = min(max(cj + oj, 0), ny - 1)
                        tv = table[nj * nx + ni, 0]
                        if bi < 0 or tv < best:
                            best, bi, bj = tv, ni, nj
                if not best < t0:
                    break  # stuck: not converged
                x, y = xs[bi], ys[bj]
            buf, n = _push(buf, n, x, y)
            px, py = x, y
            dx, dy = px - gxg, py - gyg
            if math.sqrt(dx * dx + dy * dy) <= tol:
                done[q] = True
                break
        counts[q] = n - first[q]
    return buf[:n], first, counts, steps, done


class FmmSolver:
    """Exact grid Eikonal solver (scikit-fmm ``travel_time``), a reference and a fast 2D option."""

    name = NAME

    def __init__(self, config: FmmConfig | None = None):
        self.config = config or FmmConfig()

    # ------------------------------------------------------------------ fields
    def grid(self, world: World, footprint: Footprint) -> World | SolveGrid:
        """The nodes this solver's FMM runs on for ``world`` (cached for the latest world)."""
        cfg = self.config
        if cfg.refine == 1 and not cfg.exact_sdf:
            return world
        band = footprint.circumscribed_radius + cfg.speed.d_max + 2.0 * world.resolution
        key = (id(world), world.content_hash, cfg.refine, cfg.exact_sdf, band)
        cache = getattr(self, "_grid_cache", None)
        if cache is None or cache[0] != key:
            cache = (key, solve_grid(world, cfg.refine, cfg.exact_sdf, band))
            self._grid_cache = cache
        return cache[1]

    def _free_mask(self, world: World, footprint: Footprint, grid=None) -> np.ndarray:
        g = world if grid is None else grid
        r = footprint.circumscribed_radius
        free = g.sdf >= r + self.config.margin
        if self.config.inside_bounds:
            free &= nodes_in_bounds(g.xs, g.ys, world.bounds, r)
        return free

    def _speed_grid(self, world: World, footprint: Footprint, grid=None) -> np.ndarray:
        if grid is None or grid is world:
            return self.config.speed.speed_grid(world, footprint)
        return self.config.speed.speed_from_distance(
            np.asarray(grid.sdf, dtype=np.float64), footprint.circumscribed_radius
        )

    def _nearest_reached(self, reach: np.ndarray, res: float):
        """For the unreached nodes (a mask): the flat index of the nearest reached node and
        the distance to it (m). The reached set is the goal's free component, the same for
        every goal in it, so the transform is cached for the latest reached set."""
        cache = getattr(self, "_edt_cache", None)
        if cache is not None and cache[0] == res and np.array_equal(cache[1], reach):
            return cache[2]
        dist, idx = ndimage.distance_transform_edt(~reach, sampling=res, return_indices=True)
        unreach = ~reach
        src = np.ravel_multi_index((idx[0][unreach], idx[1][unreach]), reach.shape)
        out = (unreach, src, dist[unreach])
        self._edt_cache = (res, reach.copy(), out)
        return out

    def _sdf_table(self, g: World | SolveGrid) -> np.ndarray:
        """[ny*nx, 3] SDF and its gradient on the solve's nodes (cached for the latest grid)."""
        cache = getattr(self, "_sdf_cache", None)
        if cache is None or cache[0] is not g:
            sdf = g.sdf.astype(np.float64)
            dsy, dsx = np.gradient(sdf, g.resolution)
            cache = (g, np.stack([sdf, dsx, dsy], -1).reshape(-1, 3))
            self._sdf_cache = cache
        return cache[1]

    def _solve(
        self,
        world: World,
        goal: np.ndarray,
        footprint: Footprint,
        free: np.ndarray,
        speed_grid: np.ndarray,
        grid: World | SolveGrid | None = None,
    ) -> TimeField:
        cfg = self.config
        g = world if grid is None else grid
        res = g.resolution
        rho = cfg.source_radius * res
        if g is world:
            gx, gy = np.meshgrid(g.xs, g.ys)
            phi = np.hypot(gx - goal[0], gy - goal[1]) - rho
        else:
            # Only the signed distance near the source disc matters to skfmm (it initialises
            # the nodes next to the zero contour from it; elsewhere only the sign): evaluate it
            # in a window round the goal, +1 elsewhere (tested equal to the full field).
            k = int(np.ceil(cfg.source_radius)) + 4
            i0 = int(np.floor((goal[0] - g.xs[0]) / res))
            j0 = int(np.floor((goal[1] - g.ys[0]) / res))
            ia, ib = max(i0 - k, 0), min(i0 + k + 2, g.nx)
            ja, jb = max(j0 - k, 0), min(j0 + k + 2, g.ny)
            phi = np.ones(g.shape)
            if ia < ib and ja < jb:
                wx, wy = np.meshgrid(g.xs[ia:ib], g.ys[ja:jb])
                phi[ja:jb, ia:ib] = np.hypot(wx - goal[0], wy - goal[1]) - rho
        T = travel_time(phi, free, speed_grid, res, cfg.order)
        reach = np.isfinite(T)
        filled = T.copy()
        if reach.any() and not reach.all():
            # Unreachable nodes get their nearest reachable node's T plus a mild ramp: the
            # gradient points out of obstacles, yet stays tangential along a boundary that the
            # optimal path hugs (a steep ramp makes the descent zigzag there); steps that still
            # cross the boundary are projected back in `_descend`.
            unreach, src, dist = self._nearest_reached(reach, res)
            slope = 1.0 / self.config.speed.v_max
            filled[unreach] = T.ravel()[src] + slope * dist
        elif not reach.any():
            filled[:] = 0.0
        dty, dtx = np.gradient(filled, res)
        table = np.stack([filled, dtx, dty], -1).reshape(-1, 3)
        # Time from the goal to the disc edge: rho times the mean slowness over the disc nodes.
        disc = (phi < 0) & free
        slow = (
            1.0 / speed_grid[disc]
            if disc.any()
            else 1.0 / self.config.speed.speed(world, footprint, goal[None])
        )
        return TimeField(
            goal=goal,
            T=T,
            reachable=reach,
            table=table,
            sdf_table=self._sdf_table(g),
            offset=rho * float(np.mean(slow)),
            grid=None if g is world else g,
        )

    def time_field(self, world: World, goal: np.ndarray, footprint: Footprint) -> np.ndarray:
        """Travel time T [ny, nx] (s) from every grid node to ``goal`` [2]; inf where unreachable.

        Exact up to the source disc: T(node) + ``source_radius * resolution / S(goal)``
        approximates the time to the goal point itself (what ``optimal_cost`` returns).
        """
        g = self.grid(world, footprint)
        free = self._free_mask(world, footprint, g)
        sg = self._speed_grid(world, footprint, g)
        goal = np.asarray(goal, dtype=np.float64).reshape(2)
        return self._solve(world, goal, footprint, free, sg, g).T

    def optimal_cost(
        self, world: World, starts: np.ndarray, goals: np.ndarray, footprint: Footprint
    ) -> np.ndarray:
        """FMM travel time [N] (s) of each query (inf if unreachable) on this solver's grid.

        The solver's own optimum; the independent reference the benchmarks score against is
        :mod:`autopath_data.solvers.reference` (a finer grid, the exact SDF)."""
        starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
        grid = self.grid(world, footprint)
        free = self._free_mask(world, footprint, grid)
        sg = self._speed_grid(world, footprint, grid)
        out = np.full(len(starts), np.inf)
        uniq, inv = np.unique(goals, axis=0, return_inverse=True)
        for g, goal in enumerate(uniq):
            sel = np.nonzero(inv.reshape(-1) == g)[0]
            tf = self._solve(world, goal, footprint, free, sg, grid)
            ok = self._start_reachable(world, tf, starts[sel])
            out[sel] = np.where(ok, self._start_time(world, tf, starts[sel]), np.inf)
        return out

    @staticmethod
    def _start_time(world: World, tf: TimeField, starts: np.ndarray) -> np.ndarray:
        """T at starts [K, 2] (s), bilinear over the reached corners of each cell only."""
        g = world if tf.grid is None else tf.grid
        i, j, tx, ty = grid_cell(starts, g.origin, g.resolution, g.shape)
        return finite_bilinear(tf.T, i, j, tx, ty) + tf.offset

    @staticmethod
    def _start_reachable(world: World, tf: TimeField, starts: np.ndarray) -> np.ndarray:
        """True where at least one corner of the start's grid cell is reached by the FMM."""
        g = world if tf.grid is None else tf.grid
        i, j, _, _ = grid_cell(starts, g.origin, g.resolution, g.shape)
        return cell_corners(tf.reachable, i, j).any(1)

    # ---------------------------------------------------------------- descent
    def _descend(self, world: World, tf: TimeField, starts: np.ndarray, radius: float):
        """Gradient descent on T from each start [K, 2]; returns (paths, steps, converged)."""
        cfg = self.config
        grd = world if tf.grid is None else tf.grid
        res, nx, ny = grd.resolution, grd.nx, grd.ny
        goal = tf.goal
        tol = cfg.goal_tol if cfg.goal_tol > 0 else 2.0 * res
        h_min, h_max = cfg.step * res, cfg.max_step * res
        max_steps = cfg.max_steps or int(8 * (nx + ny) / cfg.step)
        lo = np.array([grd.xs[0], grd.ys[0]])
        hi = np.array([grd.xs[-1], grd.ys[-1]])
        if cfg.strict_bounds:
            x0, y0, x1, y1 = world.bounds
            lo, hi = np.maximum(lo, [x0, y0]), np.minimum(hi, [x1, y1])
        if cfg.inside_bounds:
            lo, hi = lo + radius, hi - radius
        # Index origin of the no-descent fallback's nearest node: the grid's node 0 (without
        # strict_bounds, ``lo``, which is off by the radius: kept for the datasets made so).
        node0 = np.array([grd.xs[0], grd.ys[0]]) if cfg.strict_bounds else lo
        ox, oy = grd.origin
        buf, first, counts, steps, done = _descend_kernel(
            np.ascontiguousarray(starts, dtype=np.float64),
            np.asarray(goal, dtype=np.float64),
            tf.table,
            tf.sdf_table,
            (float(ox), float(oy), float(res)),
            np.asarray(grd.xs, dtype=np.float64),
            np.asarray(grd.ys, dtype=np.float64),
            int(max_steps),
            np.array(
                [tol, h_min, h_max, cfg.snap * res, radius + cfg.margin, cfg.clearance_gain, radius]
            ),
            np.concatenate([lo, hi, node0]).astype(np.float64),
            np.linspace(0.0, 1.0, 6)[1:-1],
        )
        paths = [
            np.concatenate([buf[first[q] : first[q] + counts[q]], goal[None]])
            if done[q]
            else np.zeros((0, 2))
            for q in range(len(starts))
        ]
        return paths, steps, done

    # ------------------------------------------------------------------- plan
    def plan(
        self,
        world: World,
        starts: np.ndarray,
        goals: np.ndarray,
        footprint: Footprint,
        progress: ProgressCallback | None = None,
    ) -> PlanBatch:
        """Plan N queries (starts/goals [N, 2], m); one FMM solve per unique goal.
        ``progress`` hears ``("fmm", goals done, unique goals)``."""
        cfg = self.config
        starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
        n = len(starts)
        batch = PlanBatch.empty(NAME, n)
        fmm_time = np.full(n, np.inf)
        if n == 0:
            batch.extra["fmm_time"] = fmm_time
            return batch
        t_all = time.perf_counter()
        grid = self.grid(world, footprint)
        free = self._free_mask(world, footprint, grid)
        sg = self._speed_grid(world, footprint, grid)
        r = footprint.circumscribed_radius
        need = r + cfg.margin
        margin_b = r if cfg.inside_bounds else 0.0
        sd_s = world.signed_distance(starts)
        sd_g = world.signed_distance(goals)
        in_s = world.in_bounds(starts, margin_b)
        in_g = world.in_bounds(goals, margin_b)
        setup = time.perf_counter() - t_all
        uniq, inv = np.unique(goals, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        report = reporter(progress)
        for g, goal in enumerate(uniq):
            report("fmm", g, len(uniq))
            t0 = time.perf_counter()
            sel = np.nonzero(inv == g)[0]
            fail = {}
            for q in sel:
                if not in_g[q]:
                    fail[q] = f"goal {goals[q].round(3).tolist()} out of bounds - {margin_b:.2f} m"
                elif sd_g[q] < need:
                    fail[q] = f"goal not free: SDF {sd_g[q]:.3f} m < required {need:.3f} m"
                elif not in_s[q]:
                    fail[q] = (
                        f"start {starts[q].round(3).tolist()} out of bounds - {margin_b:.2f} m"
                    )
                elif sd_s[q] < need:
                    fail[q] = f"start not free: SDF {sd_s[q]:.3f} m < required {need:.3f} m"
            todo = np.array([q for q in sel if q not in fail], dtype=np.int64)
            if len(todo):
                tf = self._solve(world, goal, footprint, free, sg, grid)
                ok = self._start_reachable(world, tf, starts[todo])
                for q in todo[~ok]:
                    fail[q] = "no free path from start to goal (FMM time infinite)"
                todo = todo[ok]
            for q, why in fail.items():
                batch.status[q] = Status.UNREACHABLE
                batch.reason[q] = why
            if len(todo):
                fmm_time[todo] = self._start_time(world, tf, starts[todo])
                paths, steps, conv = self._descend(world, tf, starts[todo], r)
                cost, length, clear = path_metrics(
                    world, footprint, cfg.speed, paths, cfg.cost_spacing
                )
                for m, q in enumerate(todo):
                    batch.iterations[q] = steps[m]
                    if conv[m]:
                        batch.paths[q] = paths[m]
                        batch.status[q] = Status.OK
                        batch.cost[q] = cost[m]
                        batch.length[q] = length[m]
                        batch.min_clearance[q] = clear[m]
                    else:
                        batch.status[q] = Status.NOT_CONVERGED
                        batch.reason[q] = f"descent did not reach the goal in {steps[m]} steps"
            batch.seconds[sel] = (time.perf_counter() - t0) / len(sel)
        report("fmm", len(uniq), len(uniq))
        batch.seconds += setup / n
        batch.extra["fmm_time"] = fmm_time
        batch.extra["goal_solves"] = len(uniq)
        return batch
