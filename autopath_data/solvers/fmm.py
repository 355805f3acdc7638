"""Exact grid Eikonal reference: scikit-fmm travel time from each goal, gradient-descent paths.

One second-order FMM solve per unique goal serves every start towards it. T is the travel
time (s) on the world's grid nodes from a small disc around the goal, with speed
``SpeedModel.speed_grid`` and the non-traversable nodes (SDF below the footprint's
circumscribed radius plus ``margin``, and, with ``inside_bounds``, nodes closer than that
radius to the world bounds) masked as obstacles. Paths descend T by sub-cell steps, vectorised
over all starts of a goal. Units: metres, seconds, world frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import skfmm
from scipy import ndimage

from autopath_data.config import check, check_ranges
from autopath_data.geometry import cell_corners, grid_cell
from autopath_data.solvers.base import (  # path_metrics: also importable from here
    PlanBatch,
    SpeedModel,
    Status,
    path_metrics,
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
    """

    speed: SpeedModel = field(default_factory=SpeedModel)
    order: int = 2
    step: float = 0.5
    max_step: float = 1.0
    clearance_gain: float = 0.5
    max_steps: int = 0
    goal_tol: float = 0.0
    source_radius: float = 1.0
    snap: float = 4.0
    margin: float = 0.0
    inside_bounds: bool = True
    cost_spacing: float = 0.01

    def __post_init__(self) -> None:
        check(self.order in (1, 2), "order", f"must be 1 or 2, got {self.order}")
        check(0 < self.step <= 1.0, "step", f"must be in (0, 1] cells, got {self.step}")
        check(
            self.max_step >= self.step,
            "max_step",
            f"must be >= step ({self.step}), got {self.max_step}",
        )
        check(
            self.clearance_gain >= 0, "clearance_gain", f"must be >= 0, got {self.clearance_gain}"
        )
        check(self.max_steps >= 0, "max_steps", f"must be >= 0 (0 = auto), got {self.max_steps}")
        check(self.goal_tol >= 0, "goal_tol", f"must be >= 0 m (0 = 2 cells), got {self.goal_tol}")
        check(
            0.5 <= self.source_radius <= 5,
            "source_radius",
            f"must be in [0.5, 5] cells, got {self.source_radius}",
        )
        check(self.snap >= 0, "snap", f"must be >= 0 cells, got {self.snap}")
        check(self.margin >= 0, "margin", f"must be >= 0 m, got {self.margin}")
        check(self.cost_spacing > 0, "cost_spacing", f"must be > 0 m, got {self.cost_spacing}")
        check_ranges(
            self,
            {"max_step": (0, 100, "(]"), "clearance_gain": (0, 100), "snap": (0, 1000)},
            unit="cells",
        )
        check_ranges(self, {"max_steps": (0, 10**7)})
        check_ranges(
            self,
            {"goal_tol": (0, 10), "margin": (0, 10), "cost_spacing": (1e-4, 10)},
            unit="m",
        )


@dataclass
class TimeField:
    """One FMM solve: ``T`` [ny, nx] travel time (s, inf where unreachable) and descent tables."""

    goal: np.ndarray
    T: np.ndarray
    reachable: np.ndarray
    table: np.ndarray  # [ny*nx, 6]: filled T, dT/dx, dT/dy, SDF, dSDF/dx, dSDF/dy
    offset: float  # s, travel time from the source disc edge to the goal itself


def bilinear(world: World, table: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear interpolation [N, C] of a node table [ny*nx, C] at world points [N, 2]."""
    nx = world.nx
    i, j, tx, ty = grid_cell(points, world.origin, world.resolution, world.shape)
    tx, ty = tx[:, None], ty[:, None]
    b = j * nx + i
    v0 = table[b] * (1 - tx) + table[b + 1] * tx
    v1 = table[b + nx] * (1 - tx) + table[b + nx + 1] * tx
    return v0 * (1 - ty) + v1 * ty


class FmmSolver:
    """Exact grid Eikonal solver (scikit-fmm ``travel_time``), a reference and a fast 2D option."""

    name = NAME

    def __init__(self, config: FmmConfig | None = None):
        self.config = config or FmmConfig()

    # ------------------------------------------------------------------ fields
    def _free_mask(self, world: World, footprint: Footprint) -> np.ndarray:
        r = footprint.circumscribed_radius
        free = world.sdf >= r + self.config.margin
        if self.config.inside_bounds:
            gx, gy = np.meshgrid(world.xs, world.ys)
            x0, y0, x1, y1 = world.bounds
            free &= (gx >= x0 + r) & (gx <= x1 - r) & (gy >= y0 + r) & (gy <= y1 - r)
        return free

    def _solve(
        self,
        world: World,
        goal: np.ndarray,
        footprint: Footprint,
        free: np.ndarray,
        speed_grid: np.ndarray,
    ) -> TimeField:
        cfg = self.config
        res = world.resolution
        rho = cfg.source_radius * res
        gx, gy = np.meshgrid(world.xs, world.ys)
        phi = np.hypot(gx - goal[0], gy - goal[1]) - rho
        T = np.full(world.shape, np.inf)
        if (phi[free] < 0).any() and (phi[free] > 0).any():
            try:
                out = skfmm.travel_time(
                    np.ma.MaskedArray(phi, ~free), speed_grid, dx=res, order=cfg.order
                )
                mask = np.ma.getmaskarray(out)
                T = np.where(mask, np.inf, np.ma.getdata(out)).astype(np.float64)
                # Inside the source disc skfmm gives the (positive) time to its edge; negate it so
                # T keeps falling towards the goal.
                inner = (phi < 0) & free
                T[inner] = -T[inner]
            except ValueError:
                pass
        reach = np.isfinite(T)
        filled = T.copy()
        if reach.any() and not reach.all():
            # Unreachable nodes get their nearest reachable node's T plus a mild ramp: the
            # gradient points out of obstacles, yet stays tangential along a boundary that the
            # optimal path hugs (a steep ramp makes the descent zigzag there); steps that still
            # cross the boundary are projected back in `_descend`.
            dist, idx = ndimage.distance_transform_edt(~reach, sampling=res, return_indices=True)
            slope = 1.0 / self.config.speed.v_max
            filled[~reach] = T[idx[0], idx[1]][~reach] + slope * dist[~reach]
        elif not reach.any():
            filled[:] = 0.0
        dty, dtx = np.gradient(filled, res)
        sdf = world.sdf.astype(np.float64)
        dsy, dsx = np.gradient(sdf, res)
        table = np.stack([filled, dtx, dty, sdf, dsx, dsy], -1).reshape(-1, 6)
        # Time from the goal to the disc edge: rho times the mean slowness over the disc nodes.
        disc = (phi < 0) & free
        slow = (
            1.0 / speed_grid[disc]
            if disc.any()
            else 1.0 / self.config.speed.speed(world, footprint, goal[None])
        )
        return TimeField(
            goal=goal, T=T, reachable=reach, table=table, offset=rho * float(np.mean(slow))
        )

    def time_field(self, world: World, goal: np.ndarray, footprint: Footprint) -> np.ndarray:
        """Travel time T [ny, nx] (s) from every grid node to ``goal`` [2]; inf where unreachable.

        Exact up to the source disc: T(node) + ``source_radius * resolution / S(goal)``
        approximates the time to the goal point itself (what ``optimal_cost`` returns).
        """
        free = self._free_mask(world, footprint)
        sg = self.config.speed.speed_grid(world, footprint)
        tf = self._solve(world, np.asarray(goal, dtype=np.float64).reshape(2), footprint, free, sg)
        return tf.T

    def optimal_cost(
        self, world: World, starts: np.ndarray, goals: np.ndarray, footprint: Footprint
    ) -> np.ndarray:
        """FMM travel time [N] (s) of each query (inf if unreachable): the optimum reference."""
        starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
        free = self._free_mask(world, footprint)
        sg = self.config.speed.speed_grid(world, footprint)
        out = np.full(len(starts), np.inf)
        uniq, inv = np.unique(goals, axis=0, return_inverse=True)
        for g, goal in enumerate(uniq):
            sel = np.nonzero(inv.reshape(-1) == g)[0]
            tf = self._solve(world, goal, footprint, free, sg)
            ok = self._start_reachable(world, tf, starts[sel])
            out[sel] = np.where(ok, self._start_time(world, tf, starts[sel]), np.inf)
        return out

    @staticmethod
    def _start_time(world: World, tf: TimeField, starts: np.ndarray) -> np.ndarray:
        """T at starts [K, 2] (s), bilinear over the reached corners of each cell only."""
        i, j, tx, ty = grid_cell(starts, world.origin, world.resolution, world.shape)
        num = np.zeros(len(starts))
        den = np.zeros(len(starts))
        for di, dj, wgt in (
            (0, 0, (1 - tx) * (1 - ty)),
            (1, 0, tx * (1 - ty)),
            (0, 1, (1 - tx) * ty),
            (1, 1, tx * ty),
        ):
            t = tf.T[j + dj, i + di]
            ok = np.isfinite(t)
            num += np.where(ok, wgt * np.where(ok, t, 0.0), 0.0)
            den += np.where(ok, wgt, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(den > 0, num / np.maximum(den, 1e-300), np.inf)
        # A start exactly on a reached node of zero weight elsewhere: fall back to the nearest.
        zero = (den == 0) & cell_corners(tf.reachable, i, j).any(1)
        if zero.any():
            out[zero] = cell_corners(tf.T, i, j)[zero].min(1)
        return out + tf.offset

    @staticmethod
    def _start_reachable(world: World, tf: TimeField, starts: np.ndarray) -> np.ndarray:
        """True where at least one corner of the start's grid cell is reached by the FMM."""
        i, j, _, _ = grid_cell(starts, world.origin, world.resolution, world.shape)
        return cell_corners(tf.reachable, i, j).any(1)

    # ---------------------------------------------------------------- descent
    def _descend(self, world: World, tf: TimeField, starts: np.ndarray, radius: float):
        """Gradient descent on T from each start [K, 2]; returns (paths, steps, converged)."""
        cfg = self.config
        res, nx, ny = world.resolution, world.nx, world.ny
        goal = tf.goal
        tol = cfg.goal_tol if cfg.goal_tol > 0 else 2.0 * res
        h_min, h_max = cfg.step * res, cfg.max_step * res
        max_steps = cfg.max_steps or int(8 * (nx + ny) / cfg.step)
        lo = np.array([world.xs[0], world.ys[0]])
        hi = np.array([world.xs[-1], world.ys[-1]])
        if cfg.inside_bounds:
            lo, hi = lo + radius, hi - radius
        k = len(starts)
        P = starts.astype(np.float64).copy()
        ids = np.arange(k)
        steps = np.zeros(k, dtype=np.int64)
        done = np.zeros(k, dtype=bool)
        rec_ids = [ids]
        rec_pts = [P.copy()]
        dgoal = np.linalg.norm(P - goal, axis=1)
        act = dgoal > tol
        done[~act] = True
        P, ids = P[act], ids[act]
        Tfull = tf.table[:, :1]
        nb = np.array([[-1, -1], [0, -1], [1, -1], [-1, 0], [1, 0], [-1, 1], [0, 1], [1, 1]])
        snap = cfg.snap * res
        need = radius + cfg.margin
        fr = np.linspace(0.0, 1.0, 6)[1:-1]
        for _ in range(max_steps):
            if len(ids) == 0:
                break
            dg = np.linalg.norm(P - goal, axis=1)
            near = np.nonzero(dg <= snap)[0]
            if len(near):
                seg = P[near, None, :] + (goal - P[near, None, :]) * fr[None, :, None]
                clear = bilinear(world, tf.table[:, 3:], seg.reshape(-1, 2)).reshape(len(near), -1)
                fin = near[(clear >= need).all(1)]
                if len(fin):
                    done[ids[fin]] = True
                    keep = np.ones(len(ids), dtype=bool)
                    keep[fin] = False
                    P, ids, dg = P[keep], ids[keep], dg[keep]
                    if len(ids) == 0:
                        break
            v = bilinear(world, tf.table, P)
            t0, g, sdf = v[:, 0], v[:, 1:3], v[:, 3]
            gn = np.linalg.norm(g, axis=1)
            h = np.clip(cfg.clearance_gain * (sdf - radius), h_min, h_max)
            h = np.minimum(h, np.maximum(dg - 0.5 * tol, h_min))
            good = gn > 1e-12
            d = np.where(good[:, None], -g / np.where(good, gn, 1.0)[:, None], 0.0)
            Pn = P + h[:, None] * d
            # Project steps that leave the free space back onto its boundary (along grad SDF).
            sv = bilinear(world, tf.table[:, 3:], Pn)
            deficit = need - sv[:, 0]
            inside = deficit > 0
            if inside.any():
                gs = sv[inside, 1:]
                gs /= np.maximum(np.linalg.norm(gs, axis=1), 1e-12)[:, None]
                Pn[inside] += deficit[inside, None] * gs
            Pn = np.clip(Pn, lo, hi)
            tn = bilinear(world, Tfull, Pn)[:, 0]
            bad = ~good | ~(tn < t0)
            if bad.any():
                # Degenerate gradient or no descent: move to the lowest of the 8 neighbour nodes.
                pb = P[bad]
                ci = np.clip(np.rint((pb[:, 0] - lo[0]) / res).astype(np.int64), 0, nx - 1)
                cj = np.clip(np.rint((pb[:, 1] - lo[1]) / res).astype(np.int64), 0, ny - 1)
                ni = np.clip(ci[:, None] + nb[None, :, 0], 0, nx - 1)
                nj = np.clip(cj[:, None] + nb[None, :, 1], 0, ny - 1)
                tv = Tfull[nj * nx + ni, 0]
                best = np.argmin(tv, axis=1)
                r = np.arange(len(pb))
                cand = np.stack([world.xs[ni[r, best]], world.ys[nj[r, best]]], 1)
                moved = tv[r, best] < t0[bad]
                newp = np.where(moved[:, None], cand, pb)
                Pn[bad] = newp
                stuck = np.zeros(len(P), dtype=bool)
                stuck[np.nonzero(bad)[0][~moved]] = True
            else:
                stuck = np.zeros(len(P), dtype=bool)
            steps[ids] += 1
            live = ~stuck
            rec_ids.append(ids[live])
            rec_pts.append(Pn[live])
            arrived = live & (np.linalg.norm(Pn - goal, axis=1) <= tol)
            done[ids[arrived]] = True
            keep = live & ~arrived
            P, ids = Pn[keep], ids[keep]
        all_ids = np.concatenate(rec_ids)
        all_pts = np.concatenate(rec_pts)
        order = np.argsort(all_ids, kind="stable")
        counts = np.bincount(all_ids, minlength=k)
        chunks = np.split(all_pts[order], np.cumsum(counts)[:-1])
        paths = [
            np.concatenate([c, goal[None]]) if done[q] else np.zeros((0, 2))
            for q, c in enumerate(chunks)
        ]
        return paths, steps, done

    # ------------------------------------------------------------------- plan
    def plan(
        self, world: World, starts: np.ndarray, goals: np.ndarray, footprint: Footprint
    ) -> PlanBatch:
        """Plan N queries (starts/goals [N, 2], m); one FMM solve per unique goal."""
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
        free = self._free_mask(world, footprint)
        sg = cfg.speed.speed_grid(world, footprint)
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
        for g, goal in enumerate(uniq):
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
                tf = self._solve(world, goal, footprint, free, sg)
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
        batch.seconds += setup / n
        batch.extra["fmm_time"] = fmm_time
        batch.extra["goal_solves"] = len(uniq)
        return batch
