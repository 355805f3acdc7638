"""Fixing and improving descended paths: PC-Planner's jump-point repair, stitching,
shortcuts and a relaxation.

Jump points (:func:`jump_points`): a colliding path's query is split at via points near its
first collision; both halves are descended and the cheapest free join wins. Where no via
frees both halves, the best half-free splits are kept and their missing halves are repaired
the same way, one level deeper, ``repair.depth`` levels in all. Stitching (:func:`stitch`):
a query routed through the points of the batch's accepted paths. Shortcuts
(:func:`shortcuts`): detours cut by free straight segments. Relaxation (:func:`relax`):
gradient steps on the travel time of every path (not in PC-Planner). Units: metres, world
frame, except where a name says *unit* (the field's unit box).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from autopath_data.geometry import path_length, resample_by_count, resample_by_spacing
from autopath_data.solvers.base import (
    PlanBatch,
    ProgressCallback,
    SpeedModel,
    Status,
    path_metrics,
    reporter,
)
from autopath_data.solvers.neural.config import NeuralConfig
from autopath_data.solvers.neural.descent import (
    CHECK_SPACING_M,
    descend,
    path_collision,
    paths_free,
    poses,
    segments_free,
)
from autopath_data.solvers.neural.model import TrainedField, node_cell
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

# The first via round's radius around the first collision (unit: a fraction of the world's
# longer side L), times ``repair.growth`` each round: 0.1 L, tuned with the growth (docs).
VIA_RADIUS = 0.1
# The relaxation's Adam learning rate (unit per step, Adam's step is about its lr): 0.002 L,
# so ``repair.relax_iters`` = 150 steps move a point by at most about 0.3 L.
RELAX_LR = 0.002
# Adam's other settings (torch's defaults), and when the relaxation lets a path go: checked
# every RELAX_CHECK iterations from RELAX_FREEZE_AFTER on, a path whose objective fell by
# less than RELAX_TOL of itself since the last check (on the recipe's shard the median path
# has made 99 % of its 150 iterations' gain by step 50, the 90th percentile 97 %; 25 % fewer
# path-iterations).
RELAX_BETAS = (0.9, 0.999)
RELAX_EPS = 1e-8
RELAX_CHECK = 25
RELAX_FREEZE_AFTER = 50
RELAX_TOL = 1e-3
# Paths relaxed per call of the relaxation's kernel (a progress report after each).
RELAX_REPORT = 64


def accept(
    out: PlanBatch,
    i: int,
    path: np.ndarray,
    clearance: float,
    world: World,
    footprint: Footprint,
    speed: SpeedModel,
    cost: float | None = None,
) -> None:
    """Store ``path`` as query ``i``'s result (status OK, ``cost`` under ``speed``: computed
    when None; ``clearance`` m, NaN where the solver fills it in at the end)."""
    out.paths[i] = path
    out.status[i], out.reason[i] = Status.OK, ""
    out.cost[i] = speed.path_cost(world, footprint, path) if cost is None else cost
    out.length[i] = path_length(path)
    out.min_clearance[i] = clearance


def improve(out: PlanBatch, i: int, path: np.ndarray, cost: float) -> None:
    """Replace accepted query ``i``'s path by a cheaper free ``path`` of ``cost`` (s); its
    status and reason stay, its clearance is left to the solver's final pass (NaN)."""
    out.paths[i], out.cost[i] = path, cost
    out.length[i], out.min_clearance[i] = path_length(path), np.nan


def path_costs(
    world: World, footprint: Footprint, speed: SpeedModel, paths: list[np.ndarray],
    which: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """``speed.path_cost`` [N] (s) of the paths where ``which`` [N] (bool), in one pass (the
    same values); inf elsewhere."""
    cost = np.full(len(paths), np.inf)
    k = np.flatnonzero(which)
    if len(k):
        sel = [paths[j] for j in k]
        c = path_metrics(world, footprint, speed, sel, clearance=False)[0]
        cost[k] = np.where([len(p) < 2 for p in sel], 0.0, c)
    return cost


# ------------------------------------------------------------------ jump points
@dataclass
class _Split:
    """A via point that freed one half of a query: ``half`` (m) is free, from the query's
    start to ``via`` when ``side_a``, else from ``via`` to its goal; ``score`` = the half's
    exact cost plus the field's time for the missing half (s)."""

    score: float
    via: np.ndarray
    half: np.ndarray
    side_a: bool


@dataclass
class _Level:
    """One level of the repair: the queries ``a[i] -> b[i]`` whose paths ``failed[i]``
    collide, what its via rounds freed (``found``: ``{i: (path, note)}``), and the missing
    halves handed down (``sub[m] = (i, free half, side_a)``; ``direct``: ``{m: path}`` of
    those whose descended missing half came out free)."""

    a: np.ndarray
    b: np.ndarray
    failed: dict[int, np.ndarray]
    found: dict[int, tuple[np.ndarray, str]] = field(default_factory=dict)
    sub: list[tuple[int, np.ndarray, bool]] = field(default_factory=list)
    direct: dict[int, np.ndarray] = field(default_factory=dict)


class _Repair:
    """The jump-point repair of one solve (one world, footprint, field and via generator)."""

    def __init__(self, world, footprint, fld: TrainedField, cfg: NeuralConfig, rng) -> None:
        self.world, self.footprint, self.fld, self.cfg, self.rng = world, footprint, fld, cfg, rng

    def free(self, path: np.ndarray) -> bool:
        return path_collision(self.world, self.footprint, path)[1] < 0

    def free_many(self, paths: list[np.ndarray]) -> np.ndarray:
        return paths_free(self.world, self.footprint, paths)

    def cost(self, path: np.ndarray) -> float:
        return self.cfg.speed.path_cost(self.world, self.footprint, path)

    def descend(self, a: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
        """Descended paths ``a[j] -> b[j]`` (m, exact ends), without boundary following: the
        via points are there to get round the obstacles, and following in every via descent
        made the repair several times slower (docs/benchmarks.md)."""
        f = self.fld
        plan = dataclasses.replace(self.cfg.planning, follow_steps=0)
        paths_u = descend(f, f.to_unit(a), f.to_unit(b), plan).paths
        return [f.to_world(p, a[j], b[j]) for j, p in enumerate(paths_u)]

    def stretch(self, path: np.ndarray) -> tuple[np.ndarray, float]:
        """(centre, radius floor) (m) of the first colliding stretch of ``path``: its middle
        and 0.75x its length, so a via point can clear an obstacle hit head-on."""
        _, first, p = path_collision(self.world, self.footprint, path)
        clr = self.footprint.clearance(self.world, poses(p))
        last = first
        while last + 1 < len(p) and clr[last + 1] < 0:
            last += 1
        return 0.5 * (p[first] + p[last]), 0.75 * float(np.linalg.norm(p[last] - p[first]))

    def via_rounds(self, level: _Level, keep_splits: bool, report) -> dict[int, list[_Split]]:
        """Rounds of ``repair.vias[r]`` via points around each query's first collision (radius
        ``VIA_RADIUS * growth**r`` L, at least the stretch's floor), clearance > d_min; the
        cheapest free join of a round goes into ``level.found``. Returns, per query still
        colliding, the splits with one free half (``keep_splits``: else none)."""
        cfg, rep, f, w, fp = self.cfg, self.cfg.repair, self.fld, self.world, self.footprint
        a, b = level.a, level.b
        todo = list(level.failed)
        stretch = {i: self.stretch(level.failed[i]) for i in todo}
        splits: dict[int, list[_Split]] = {}
        for round_, k in enumerate(rep.vias):
            if not todo:
                break
            radius_u = VIA_RADIUS * rep.growth**round_
            vias, owner = [], []
            for i in todo:
                centre, floor = stretch[i]
                rad = max(radius_u * f.scale, floor)
                cand = centre + self.rng.uniform(-1, 1, size=(8 * k, 2)) * rad
                ok = w.in_bounds(cand, fp.circumscribed_radius) & (
                    fp.clearance(w, cand) > cfg.speed.d_min
                )
                cand = cand[ok][:k]
                vias.append(cand)
                owner += [i] * len(cand)
            if not owner:
                continue
            v = np.concatenate(vias, 0)
            own = np.asarray(owner)
            # Both halves of every via in one descent and one clearance lookup.
            nv = len(own)
            both = self.descend(np.concatenate([a[own], v]), np.concatenate([v, b[own]]))
            first_halves, second_halves = both[:nv], both[nv:]
            free = self.free_many(both)
            best: dict[int, tuple[float, np.ndarray]] = {}
            halves = []  # (query, via, free half, side_a, the missing half's far end)
            for j, i in enumerate(own):
                pa, pb = first_halves[j], second_halves[j]
                fa, fb = bool(free[j]), bool(free[nv + j])
                if fa and fb:
                    path = np.concatenate([pa, pb[1:]], 0)
                    cost = self.cost(path)
                    if i not in best or cost < best[i][0]:
                        best[i] = (cost, path)
                elif (fa or fb) and keep_splits:
                    halves.append((i, v[j], pa if fa else pb, fa, b[i] if fa else a[i]))
            for i, (_, path) in best.items():
                level.found[i] = (path, f"a jump point ({k} candidates)")
            if halves:
                # Score a split by its free half's exact cost plus the field's estimate of
                # the missing half.
                far = np.stack([h[4] for h in halves])
                vv = np.stack([h[1] for h in halves])
                with torch.no_grad():
                    t = f.model.time(f.unit_tensor(vv), f.unit_tensor(far))
                est = t.cpu().numpy().astype(np.float64) * f.scale / cfg.speed.v_max
                for (i, via, half, side_a, _), e in zip(halves, est, strict=True):
                    if i not in best:
                        split = _Split(self.cost(half) + float(e), via, half, side_a)
                        splits.setdefault(i, []).append(split)
            todo = [i for i in todo if i not in best]
            report(len(level.failed) - len(todo))
        return {i: splits.get(i, []) for i in todo}

    def beam(self, level: _Level, splits: dict[int, list[_Split]]) -> tuple[list, list]:
        """Each query's ``repair.beam`` best splits (their vias at least ``VIA_RADIUS / 4`` L
        apart, so the beam is not one split) into ``level.sub``; returns the missing halves'
        ends (lists of starts and goals, m)."""
        spread = 0.25 * VIA_RADIUS * self.fld.scale
        sa, sb = [], []
        for i, cands in splits.items():
            kept: list[np.ndarray] = []
            for s in sorted(cands, key=lambda x: x.score):
                if len(kept) == self.cfg.repair.beam:
                    break
                if any(np.linalg.norm(s.via - u) < spread for u in kept):
                    continue
                kept.append(s.via)
                level.sub.append((i, s.half, s.side_a))
                sa.append(s.via if s.side_a else level.a[i])
                sb.append(level.b[i] if s.side_a else s.via)
        return sa, sb

    def join(self, level: _Level, deeper: dict[int, tuple[np.ndarray, str]]) -> None:
        """Join each kept split's free half with its missing half (descended free, or repaired
        one level down: ``deeper``); the cheapest free whole per query goes into
        ``level.found``."""
        joined: dict[int, tuple[float, np.ndarray, str]] = {}
        for m, (i, half, side_a) in enumerate(level.sub):
            if m in level.direct:
                rest, note = level.direct[m], "a jump point"
            elif m in deeper:
                rest, note = deeper[m][0], deeper[m][1].replace("a jump point", "jump points")
            else:
                continue
            path = np.concatenate([half, rest[1:]] if side_a else [rest, half[1:]], 0)
            if not self.free(path):
                continue
            cost = self.cost(path)
            if i not in joined or cost < joined[i][0]:
                joined[i] = (cost, path, note)
        for i, (_, path, note) in joined.items():
            level.found[i] = (path, f"{note}, then one more (split)")


def jump_points(
    world: World,
    footprint: Footprint,
    fld: TrainedField,
    starts: np.ndarray,
    goals: np.ndarray,
    failed: dict[int, np.ndarray],
    cfg: NeuralConfig,
    rng: np.random.Generator,
    progress: ProgressCallback | None = None,
) -> dict[int, tuple[np.ndarray, str]]:
    """Free paths for the queries ``starts[i] -> goals[i]`` (m) whose descended path
    ``failed[i]`` collides: ``{i: (path, note)}`` (see the module docstring; via points drawn
    from ``rng``). ``progress`` hears ``("repair", queries freed by the top level's rounds,
    len(failed))``, and the whole count at the end."""
    rp = _Repair(world, footprint, fld, cfg, rng)
    report = reporter(progress)
    total = len(failed)
    report("repair", 0, total)
    # Down: each level's via rounds; the missing halves of its best splits are descended, and
    # those still colliding are the next level's queries.
    levels = [_Level(starts, goals, failed)]
    depth = cfg.repair.depth
    while True:
        level = levels[-1]
        top = len(levels) == 1
        splits = rp.via_rounds(
            level, depth > 0, (lambda d: report("repair", d, total)) if top else (lambda d: None)
        )
        sa, sb = rp.beam(level, splits)
        if not level.sub:
            break
        sa, sb = np.stack(sa), np.stack(sb)
        failed_below: dict[int, np.ndarray] = {}
        rest = rp.descend(sa, sb)
        for m, (p, ok) in enumerate(zip(rest, rp.free_many(rest), strict=True)):
            if ok:
                level.direct[m] = p
            else:
                failed_below[m] = p
        levels.append(_Level(sa, sb, failed_below))
        depth -= 1
    # Up: join each level's splits with what the level below freed.
    deeper: dict[int, tuple[np.ndarray, str]] = {}
    for level in reversed(levels):
        rp.join(level, deeper)
        deeper = level.found
    report("repair", total, total)
    return deeper


# ------------------------------------------------------------------ stitching
# ``repair.stitch``: the accepted paths' points, one per STITCH_CELL_M square cell, are the
# nodes of a graph whose edges are free straight segments at most STITCH_LINK_M long; a query
# still colliding joins its ends to the nodes within STITCH_END_M (m) by free segments and
# takes the graph's quickest route (edge time: length over the speed at its midpoint).
STITCH_CELL_M = 0.2
STITCH_LINK_M = 0.6
STITCH_END_M = 1.5


def stitch(
    world: World,
    footprint: Footprint,
    out: PlanBatch,
    todo: list[int],
    starts: np.ndarray,
    goals: np.ndarray,
    speed: SpeedModel,
) -> dict[int, np.ndarray]:
    """Routes (m) for the queries ``todo`` (``starts[i] -> goals[i]``) through the points of
    the batch's accepted paths (see STITCH_*): ``{i: path}`` for those the graph connects.
    A query's route depends on the other queries' paths, so on its batch."""
    ok = np.flatnonzero(out.status == Status.OK)
    if not len(ok) or not todo:
        return {}
    pts = np.concatenate([resample_by_spacing(out.paths[i], 0.5 * STITCH_CELL_M) for i in ok])
    cell = np.floor((pts - np.asarray(world.origin)) / STITCH_CELL_M).astype(np.int64)
    _, first = np.unique(cell, axis=0, return_index=True)
    nodes = pts[np.sort(first)]
    n, m = len(nodes), len(todo)
    # One end node per start and per distinct goal (a recipe's queries share their goals), so
    # that one Dijkstra per goal serves all its queries.
    ug, inv = np.unique(goals[todo], axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    ends = np.concatenate([starts[todo], ug])
    allp = np.concatenate([nodes, ends])
    tree = cKDTree(nodes)
    pairs = tree.query_pairs(STITCH_LINK_M, output_type="ndarray")
    near = tree.query_ball_point(ends, STITCH_END_M)
    a = np.concatenate([pairs[:, 0], np.repeat(np.arange(n, len(allp)), [len(x) for x in near])])
    b = np.concatenate([pairs[:, 1], np.concatenate([np.asarray(x, dtype=np.int64) for x in near])])
    a, b = a.astype(np.int64), b.astype(np.int64)
    free = segments_free(world, footprint, allp[a], allp[b])
    a, b = a[free], b[free]
    length = np.linalg.norm(allp[a] - allp[b], axis=1)
    t = length / speed.speed(world, footprint, 0.5 * (allp[a] + allp[b])) + 1e-9
    graph = coo_matrix((t, (a, b)), shape=(len(allp), len(allp))).tocsr()
    dist, pred = dijkstra(
        graph, directed=False, indices=np.arange(n + m, len(allp)), return_predecessors=True
    )
    found: dict[int, np.ndarray] = {}
    for k, q in enumerate(todo):
        j, v = inv[k], n + k  # the query's goal (a Dijkstra source) and its start node
        if not np.isfinite(dist[j, v]):
            continue
        route = [v]
        while route[-1] != n + m + j:
            route.append(int(pred[j, route[-1]]))
        path = allp[route].copy()
        path[0], path[-1] = starts[q], goals[q]
        found[int(q)] = path
    return found


# ------------------------------------------------------------------ shortcuts
def shortcut(world: World, footprint: Footprint, path: np.ndarray) -> np.ndarray:
    """``path`` (m) with its detours cut: :func:`shortcuts` of one path."""
    return shortcuts(world, footprint, [path])[0]


def shortcuts(world: World, footprint: Footprint, paths: list[np.ndarray]) -> list[np.ndarray]:
    """Each path (m) with its detours cut: from each kept point, the farthest of the points
    ``2^k`` ahead (and the last) that a free straight segment reaches (the SDF check of
    :func:`~.descent.path_collision`), pushed on by bisection towards the next candidate,
    is the next; where none is, the next point. On the path resampled every
    ``descent.CHECK_SPACING_M``; the ends are kept exactly. The paths advance in lockstep, so
    each round's segments of all of them are checked in one clearance lookup; a path's result
    does not depend on the others (every sample is checked on its own)."""
    pts = []
    for path in paths:
        p = resample_by_spacing(path, CHECK_SPACING_M)
        p[0], p[-1] = path[0], path[-1]
        pts.append(p)
    keep = [[0] for _ in pts]
    at = [0] * len(pts)  # each path's last kept point
    todo = [j for j, p in enumerate(pts) if len(p) > 1]  # paths looking for their next point
    bisect: dict[int, list[int]] = {}  # path -> [lo (free), hi (not free)]

    def advance(j: int, i: int) -> None:
        at[j] = i
        keep[j].append(i)
        if i < len(pts[j]) - 1:
            todo.append(j)

    while todo or bisect:
        if todo:
            now = todo[:]
            todo.clear()
            cands, a, b = [], [], []
            for j in now:
                p, i, m = pts[j], at[j], len(pts[j])
                ahead = i + 2 ** np.arange(int(np.log2(m - 1 - i)) + 1)
                cand = np.unique(np.append(ahead[ahead < m - 1], m - 1))[::-1]  # farthest first
                cands.append(cand)
                a.append(np.repeat(p[i : i + 1], len(cand), 0))
                b.append(p[cand])
            free = segments_free(world, footprint, np.concatenate(a), np.concatenate(b))
            parts = np.split(free, np.cumsum([len(c) for c in cands])[:-1])
            for j, cand, f in zip(now, cands, parts, strict=True):
                if not f.any():
                    advance(j, at[j] + 1)
                    continue
                k = int(np.argmax(f))
                lo, hi = int(cand[k]), int(cand[k - 1]) if k > 0 else int(cand[k])
                if hi - lo > 1:
                    bisect[j] = [lo, hi]
                else:
                    advance(j, lo)
        if bisect:  # one bisection step of every path between two candidates
            now_b = list(bisect)
            mids = [(bisect[j][0] + bisect[j][1]) // 2 for j in now_b]
            a = np.stack([pts[j][at[j]] for j in now_b])
            b = np.stack([pts[j][mid] for j, mid in zip(now_b, mids, strict=True)])
            free = segments_free(world, footprint, a, b)
            for j, mid, f in zip(now_b, mids, free, strict=True):
                bisect[j][0 if f else 1] = mid
                if bisect[j][1] - bisect[j][0] <= 1:
                    advance(j, bisect.pop(j)[0])
    return [p[k] for p, k in zip(pts, keep, strict=True)]


def shortcut_accepted(
    world: World, footprint: Footprint, out: PlanBatch, speed: SpeedModel
) -> None:
    """Replace each accepted path of ``out`` by its :func:`shortcuts` where that is free and
    cheaper under ``speed`` (exact cost)."""
    idx = [int(i) for i in np.flatnonzero(out.status == Status.OK) if len(out.paths[i]) >= 3]
    cuts = shortcuts(world, footprint, [out.paths[i] for i in idx])
    costs = path_costs(world, footprint, speed, cuts, paths_free(world, footprint, cuts))
    for i, cut, cost in zip(idx, cuts, costs, strict=True):
        if cost < out.cost[i]:
            improve(out, i, cut, cost)


# ------------------------------------------------------------------ relaxation
# Where a segment's slowness is sampled (fractions of it; the mean is taken): its midpoint.
# Three samples (1/6, 1/2, 5/6) gave the same stored ratios on the recipe's shard for 2.6x
# the relaxation's time.
RELAX_SAMPLES = (0.5,)


@nb.njit(cache=True, fastmath=True)
def _lookup2(grid, px, py):
    """Bilinear values of the two channels of a node grid ``[2, ny, nx]`` at node coordinates
    ``px, py`` and their derivatives in px and py, ``(v0, v1, v0x, v1x, v0y, v1y)``: clamped
    to the border with zero derivative outside (grid_sample's border padding,
    align_corners=True)."""
    ix, iy, fx, fy, inx, iny = node_cell(grid.shape[1], grid.shape[2], px, py)
    a00, a10 = grid[0, iy, ix], grid[0, iy, ix + 1]
    a01, a11 = grid[0, iy + 1, ix], grid[0, iy + 1, ix + 1]
    b00, b10 = grid[1, iy, ix], grid[1, iy, ix + 1]
    b01, b11 = grid[1, iy + 1, ix], grid[1, iy + 1, ix + 1]
    v0 = (1 - fy) * ((1 - fx) * a00 + fx * a10) + fy * ((1 - fx) * a01 + fx * a11)
    v1 = (1 - fy) * ((1 - fx) * b00 + fx * b10) + fy * ((1 - fx) * b01 + fx * b11)
    v0x = inx * ((1 - fy) * (a10 - a00) + fy * (a11 - a01))
    v1x = inx * ((1 - fy) * (b10 - b00) + fy * (b11 - b01))
    v0y = iny * ((1 - fx) * (a01 - a00) + fx * (a11 - a10))
    v1y = iny * ((1 - fx) * (b01 - b00) + fx * (b11 - b10))
    return v0, v1, v0x, v1x, v0y, v1y


@nb.njit(cache=True, fastmath=True)
def _relax_pass(q, grid, consts, samples, g, ln):
    """The relaxation's objective of one path ``q`` ``[K, 2]`` (unit, ends included) and, into
    ``g`` ``[K, 2]``, its gradient in every point (by hand; ``ln`` ``[K - 1]``: scratch):
    the travel time ``sum_j |d_j| * mean_s slow(q_j + w_s d_j)`` over the segments ``d_j``
    (``w_s`` = ``samples``), ``slow = 1 / S + consts[2] * relu(consts[3] - C)`` with the speed
    ``S`` and clearance ``C`` (unit) bilinear on ``grid`` ``[2, ny, nx]`` (``consts[:2]``:
    grid_sample's unit -> [-1, 1] factors), plus the even-spacing term
    ``sum_j (|d_j| - mean |d|)^2 * K / sum |d|`` (the last factor held constant)."""
    k_pts = q.shape[0]
    sx = consts[0] * (grid.shape[2] - 1) / 2.0  # unit -> node coordinates
    sy = consts[1] * (grid.shape[1] - 1) / 2.0
    pen, margin = consts[2], consts[3]
    ns = len(samples)
    total = 0.0
    for j in range(k_pts - 1):
        ln[j] = math.sqrt((q[j + 1, 0] - q[j, 0]) ** 2 + (q[j + 1, 1] - q[j, 1]) ** 2 + 1e-12)
        total += ln[j]
    mean = total / (k_pts - 1)
    spread_w = k_pts / total  # detached in the objective: a constant
    g[:] = 0.0
    cost = 0.0
    spread = 0.0
    for j in range(k_pts - 1):
        dx, dy = q[j + 1, 0] - q[j, 0], q[j + 1, 1] - q[j, 1]
        slow = 0.0
        for s in range(ns):
            w = samples[s]
            sp, cl, spx, clx, spy, cly = _lookup2(
                grid, (q[j, 0] + w * dx) * sx, (q[j, 1] + w * dy) * sy
            )
            # slowness 1 / S plus the penetration penalty below the margin, and its gradient
            hit = pen if cl < margin else 0.0
            slow += (1.0 / sp + hit * (margin - cl)) / ns
            gx = (-spx / (sp * sp) - hit * clx) * sx * ln[j] / ns
            gy = (-spy / (sp * sp) - hit * cly) * sy * ln[j] / ns
            g[j, 0] += (1 - w) * gx
            g[j, 1] += (1 - w) * gy
            g[j + 1, 0] += w * gx
            g[j + 1, 1] += w * gy
        cost += ln[j] * slow
        spread += (ln[j] - mean) ** 2 * spread_w
        dl = (slow + 2.0 * spread_w * (ln[j] - mean)) / ln[j]
        g[j, 0] -= dl * dx
        g[j, 1] -= dl * dy
        g[j + 1, 0] += dl * dx
        g[j + 1, 1] += dl * dy
    return cost + spread


@nb.njit(cache=True, fastmath=True)
def _relax_paths(q, grid, consts, samples, lo, hi, iters, lr, b1, b2, eps, check, after, tol):
    """The relaxation of :func:`relax` on the CPU, in place on ``q`` ``[N, K, 2]`` (unit, ends
    fixed): Adam on each path's interior points until ``iters`` iterations or its check
    (every ``check`` from ``after`` on) finds its objective fell by less than ``tol``
    (relative). Paths are independent (Adam is per coordinate), so each runs alone, in
    cache. Returns the iterations [N] each path ran."""
    n, k_pts = q.shape[0], q.shape[1]
    ran = np.zeros(n, dtype=np.int64)
    g = np.empty((k_pts, 2))
    m1 = np.empty((k_pts, 2))
    m2 = np.empty((k_pts, 2))
    ln = np.empty(k_pts - 1)
    for i in range(n):
        p = q[i]
        m1[:] = 0.0
        m2[:] = 0.0
        before = np.inf
        for it in range(iters):
            now = _relax_pass(p, grid, consts, samples, g, ln)  # the objective after step `it`
            if it > 0 and it % check == 0:
                if it >= after and not (before - now > tol * now):
                    break
                before = now
            t = it + 1
            c1 = lr / (1 - b1**t)
            c2 = 1.0 / math.sqrt(1 - b2**t)
            for j in range(1, k_pts - 1):
                for d in range(2):
                    m1[j, d] = b1 * m1[j, d] + (1 - b1) * g[j, d]
                    m2[j, d] = b2 * m2[j, d] + (1 - b2) * g[j, d] * g[j, d]
                    x = p[j, d] - c1 * m1[j, d] / (math.sqrt(m2[j, d]) * c2 + eps)
                    p[j, d] = min(max(x, lo[d]), hi[d])
            ran[i] = t
    return ran


def relax(
    world: World,
    footprint: Footprint,
    fld: TrainedField,
    out: PlanBatch,
    failed: dict[int, np.ndarray],
    cfg: NeuralConfig,
    progress: ProgressCallback | None = None,
) -> None:
    """Lower the travel time of accepted paths by gradient steps on their resampled interior
    points (ends fixed; :func:`_relax_pass`: the cost ``sum |dq| / S`` with ``S`` bilinear on
    the SDF grid at RELAX_SAMPLES of each segment, a small even-spacing term, and a
    penetration penalty below ``planning.clamp_margin_m`` that pushes colliding stretches out
    of obstacles). A relaxed path replaces an accepted one only when it is collision-free and
    its exact cost is lower; ``failed`` ({index: colliding path}) are repaired this way when
    they come out free. The gradient is written by hand and each path relaxed on its own on
    the CPU (:func:`_relax_paths`, numba, float64; the batched autograd it replaces took 2.6x
    as long on a recipe shard), whatever the field's device. ``progress`` hears ``("relax",
    paths done, paths)``."""
    rep, sm = cfg.repair, cfg.speed
    ok = out.status == Status.OK
    idx = [i for i in range(len(out.status)) if ok[i] and len(out.paths[i]) > 1]
    idx += [i for i in failed if not ok[i]]
    if not idx:
        return
    report = reporter(progress)
    k = rep.relax_points
    src = [out.paths[i] if ok[i] else failed[i] for i in idx]
    q = fld.to_unit(np.stack([resample_by_count(p, k) for p in src]))
    # The speed and clearance grids as two channels of one lookup (the same node values).
    grid = torch.cat([fld.speed.grid, fld.clearance.grid], 1)[0].cpu().numpy().astype(np.float64)
    consts = np.array(
        [fld.speed.ax, fld.speed.ay, 100.0 * fld.scale / sm.d_max,  # extra slowness per unit
         cfg.planning.clamp_margin_m / fld.scale],  # of penetration below this clearance
    )  # fmt: skip
    lo = fld.box_lo.cpu().numpy().astype(np.float64)
    hi = fld.box_hi.cpu().numpy().astype(np.float64)
    report("relax", 0, len(q))
    for s0 in range(0, len(q), RELAX_REPORT):
        _relax_paths(q[s0 : s0 + RELAX_REPORT], grid, consts, np.array(RELAX_SAMPLES), lo, hi,
                     rep.relax_iters, RELAX_LR, *RELAX_BETAS, RELAX_EPS, RELAX_CHECK,
                     RELAX_FREEZE_AFTER, RELAX_TOL)  # fmt: skip
        report("relax", min(s0 + RELAX_REPORT, len(q)), len(q))
    paths = [fld.to_world(q[j], src[j][0], src[j][-1]) for j in range(len(idx))]
    free = paths_free(world, footprint, paths)
    costs = path_costs(world, footprint, sm, paths, free)
    for i, path, ok_i, cost in zip(idx, paths, free, costs, strict=True):
        if not ok_i:
            continue
        if out.status[i] != Status.OK:
            accept(out, i, path, np.nan, world, footprint, sm, cost)
            out.reason[i] = "repaired by relaxing the colliding path"
        elif cost < out.cost[i]:
            improve(out, i, path, cost)
