"""Bidirectional descent down a trained time field, and the SDF check of its paths.

Both ends of every query step ``q <- q - step * S^2 grad_q T`` towards each other (the start
end down ``T(., goal end)``, the goal end down ``T(start end, .)``) until they meet; all ends
of a batch move in one forward/backward pass per step. Units: the field's unit box inside,
metres for :func:`path_collision`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np
import torch

from autopath_data.geometry import resample_by_spacing
from autopath_data.solvers.base import ProgressCallback, reporter
from autopath_data.solvers.neural.config import PlanningConfig
from autopath_data.solvers.neural.model import TrainedField, node_cell, time_and_grad
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.primitives import point_sdf, point_sdf_lower_bound
from autopath_data.worlds.world import World

# A progress report every this many descent steps (the count of finished queries).
REPORT_STEPS = 10
# The descent step (unit: a fraction of the world's longer side L), capped at
# ``planning.max_step_m``: the cap (0.08 m) is what acts on every world over 2.7 m.
STEP = 0.03
# Each step is at least this fraction of STEP (dimensionless), so ends on a flat stretch of
# the field still move.
MIN_STEP_FRACTION = 0.25
# The two ends meet when they are within this many steps (dimensionless); a straight
# segment joins them.
MEET_STEPS = 2.0
# Paths are checked on the SDF at this spacing (m): a tenth of the 0.2 m footprint radius of
# the recipes; the chain re-checks every stored path with fcl.
CHECK_SPACING_M = 0.02
# Poses per SDF lookup in the collision checks (a bound on the lookup's temporaries).
CHECK_CHUNK = 65536
# The free / colliding checks (paths_free, segments_free) skip the exact SDF of a pose whose
# clearance World.sdf_lower_bound proves to exceed this (m): a float32 rounding guard for the
# grid's node values, so the answers are those of the exact test.
SURE_MARGIN_M = 1e-5
# Boundary following (``planning.follow_steps`` > 0): a query whose gap has not closed for
# FOLLOW_AFTER steps puts each end that presses into an obstacle (the descent direction at
# least FOLLOW_ENTER_COS into its face, clearance below the slide band or FOLLOW_HOLD_M) on
# the obstacle's boundary, on the side whose FOLLOW_PROBE-step trace along it ends at the
# lower field time to the other end; it follows the boundary at FOLLOW_HOLD_M (m) beyond the
# footprint and leaves when the descent no longer presses in (cosine below FOLLOW_LEAVE_COS)
# and the query's time is a step below its time at the start of the follow, or after
# ``follow_steps`` steps; at most FOLLOW_TRIES follows per end.
FOLLOW_AFTER = 5
FOLLOW_ENTER_COS = 0.5
FOLLOW_LEAVE_COS = 0.2
FOLLOW_HOLD_M = 0.1
FOLLOW_PROBE = 15
FOLLOW_TRIES = 3
# Newton steps of the push out of obstacles after each move.
CLAMP_NEWTON = 3


class Descent(NamedTuple):
    """Descended paths: ``paths[i]`` ``[M_i, 2]`` (unit box, start end to goal end, the two
    ends' tracks joined where they met or stopped), ``met[i]`` (the ends met within
    ``MEET_STEPS`` steps), ``iterations[i]`` (steps until they met or stopped) and
    ``first_side[i]`` ``[2]`` (start end, goal end: the side, +1 counter-clockwise or -1, of
    the end's first boundary follow, 0 if it never followed)."""

    paths: list[np.ndarray]
    met: np.ndarray
    iterations: np.ndarray
    first_side: np.ndarray


def descend(
    field: TrainedField,
    starts_unit: np.ndarray,
    goals_unit: np.ndarray,
    cfg: PlanningConfig,
    progress: ProgressCallback | None = None,
    first_side: np.ndarray | None = None,
) -> Descent:
    """Descend from the unit-box ends ``starts_unit`` / ``goals_unit`` ``[N, 2]`` in batches of
    ``cfg.batch_queries``: a query stops when its ends are within ``MEET_STEPS`` steps, after
    ``cfg.max_steps`` steps, or when their gap has not closed by half a step for
    ``cfg.stall_steps`` steps. ``first_side`` ``[N, 2]`` (+-1, 0 = the probe chooses): the
    side of each end's first boundary follow (``cfg.follow_steps``), as
    :attr:`Descent.first_side` reports it. ``progress`` hears ``("descend", queries stopped,
    N)``."""
    dev = field.device
    step = min(STEP, cfg.max_step_m / field.scale)
    meet = MEET_STEPS * step
    margin = cfg.clamp_margin_m / field.scale
    slide = cfg.slide_m / field.scale
    hold = FOLLOW_HOLD_M / field.scale
    kern = _Steps(field, step, margin, slide, hold)
    report = reporter(progress)
    total = len(starts_unit)
    report("descend", 0, total)
    out_paths: list[np.ndarray] = []
    met_all, it_all, side_all = [], [], []
    for s0 in range(0, total, cfg.batch_queries):
        sl = slice(s0, s0 + cfg.batch_queries)
        a = torch.as_tensor(starts_unit[sl], dtype=torch.float32, device=dev)
        b = torch.as_tensor(goals_unit[sl], dtype=torch.float32, device=dev)
        n = len(a)
        a0, b0 = a.cpu().numpy().astype(np.float64), b.cpu().numpy().astype(np.float64)
        # Each step's new positions of the active queries only (memory ~ the steps each query
        # took, not the batch times the slowest one's).
        rec_i, rec_a, rec_b = [], [], []
        active = torch.ones(n, dtype=torch.bool, device=dev)
        met_at = torch.full((n,), -1, dtype=torch.long, device=dev)
        best = _norm(a - b)
        since = torch.zeros(n, dtype=torch.long, device=dev)
        done0 = best < meet
        met_at[done0] = 0
        active &= ~done0
        # Boundary following, per end (a ends, then b ends): side +-1 (0 = descending), the
        # query's time when the follow began, steps followed, follows begun.
        side = torch.zeros(2 * n, device=dev)
        forced = torch.zeros(2 * n, device=dev)  # then the first side taken
        if first_side is not None:
            fs = np.asarray(first_side, dtype=np.float32)[sl]
            forced = torch.as_tensor(np.concatenate([fs[:, 0], fs[:, 1]]), device=dev)
        t_hit = torch.zeros(2 * n, device=dev)
        f_steps = torch.zeros(2 * n, dtype=torch.long, device=dev)
        tries = torch.zeros(2 * n, dtype=torch.long, device=dev)
        for k in range(1, cfg.max_steps + 1):
            if not bool(active.any()):
                break
            if progress is not None and k % REPORT_STEPS == 0:
                report("descend", s0 + n - int(active.sum()), total)
            idx = active.nonzero()[:, 0]
            xa, xb = a[idx], b[idx]
            t, ga, gb = time_and_grad(field.model, xa, xb, cfg.compile)
            # Both ends in one batch: the per-step cost is mostly op overhead.
            x = torch.cat([xa, xb])
            g = torch.cat([ga, gb])
            nab, cg, sp = kern.move(x, g)
            if cfg.follow_steps:
                ends = torch.cat([idx, idx + n])
                following = _follow(
                    field, kern, x, g, cg, sp, nab, t.detach().repeat(2), ends,
                    since[idx].repeat(2), side, forced, t_hit, f_steps, tries, cfg.follow_steps,
                    step, max(slide, hold) + step,
                )  # fmt: skip
                busy = following[: len(idx)] | following[len(idx) :]
            na, nb = nab[: len(idx)], nab[len(idx) :]
            a = a.index_put((idx,), na)
            b = b.index_put((idx,), nb)
            rec_i.append(idx)
            rec_a.append(na)
            rec_b.append(nb)
            gap = _norm(na - nb)
            now = gap < meet
            met_at[idx[now]] = k
            active[idx[now]] = False
            if cfg.stall_steps or cfg.follow_steps:
                # Ends whose gap has not shrunk by half a step for stall_steps steps are
                # stuck in a dip of the field: stop them (repair takes over); after
                # FOLLOW_AFTER such steps they may follow a boundary, which may widen the
                # gap: while a follow lasts the gap is the new best.
                better = gap < best[idx] - 0.5 * step
                if cfg.follow_steps:
                    better |= busy
                best[idx] = torch.where(better, gap, best[idx])
                since[idx] = torch.where(better, torch.zeros_like(since[idx]), since[idx] + 1)
                if cfg.stall_steps:
                    active &= since < cfg.stall_steps
        m = met_at.cpu().numpy()
        last = len(rec_i)
        if rec_i:
            rows = torch.cat(rec_i).cpu().numpy()
            order = np.argsort(rows, kind="stable")  # by query, each in step order
            pa = torch.cat(rec_a).cpu().numpy().astype(np.float64)[order]
            pb = torch.cat(rec_b).cpu().numpy().astype(np.float64)[order]
            count = np.bincount(rows, minlength=n)
        else:
            pa = pb = np.zeros((0, 2))
            count = np.zeros(n, dtype=np.int64)
        first = np.cumsum(count) - count
        for i in range(n):
            # A query stops moving when it stops: its ends' positions after that are its last.
            sa = pa[first[i] : first[i] + count[i]]
            sb = pb[first[i] : first[i] + count[i]]
            out_paths.append(np.concatenate([a0[i : i + 1], sa, sb[::-1], b0[i : i + 1]], 0))
        met_all.append(m >= 0)
        it_all.append(np.where(m >= 0, m, last))
        taken = np.where(tries.cpu().numpy() > 0, forced.cpu().numpy(), 0).astype(np.int8)
        side_all.append(np.stack([taken[:n], taken[n:]], 1))
        report("descend", s0 + n, total)
    if not out_paths:
        z = np.zeros(0, dtype=np.int64)
        return Descent([], z.astype(bool), z, np.zeros((0, 2), np.int8))
    return Descent(
        out_paths, np.concatenate(met_all), np.concatenate(it_all), np.concatenate(side_all)
    )


def _follow(field, kern, x, g, cg, sp, nx, t_end, ends, since, side, forced, t_hit, f_steps,
            tries, budget, step, near) -> torch.Tensor:  # fmt: skip
    """Boundary following of one descent step, in place: ``x`` / ``g`` ``[E, 2]`` the ends
    (unit box) and their time gradients, ``cg`` / ``sp`` the clearance lookup and speed there
    (``_Steps.move``), ``nx`` their descended positions (overwritten for
    the ends that follow), ``t_end`` [E] their query's time, ``ends`` [E] their indices into
    the per-end state ``side``, ``forced`` (the first follow's side: given, or set here),
    ``t_hit``, ``f_steps``, ``tries``, ``since`` [E] their query's stall count (see the
    FOLLOW_* constants). Returns [E] bool: following now."""
    c = cg[:, 0]
    nrm = cg[:, 1:] / _norm(cg[:, 1:]).clamp_min(1e-9)[:, None]
    d = (sp**2)[:, None] * g  # the step is -d
    press = (d * nrm).sum(-1) / _norm(d).clamp_min(1e-12)
    s = side[ends]
    done = (s != 0) & (
        ((press < FOLLOW_LEAVE_COS) & (t_end < t_hit[ends] - step)) | (f_steps[ends] >= budget)
    )
    s = torch.where(done, torch.zeros_like(s), s)
    half = len(x) // 2

    def partner(v: torch.Tensor) -> torch.Tensor:  # each end's value at its query's other end
        return torch.cat([v[half:], v[:half]])

    enter = (
        (s == 0) & (since >= FOLLOW_AFTER) & (c < near) & (press > FOLLOW_ENTER_COS)
        & (tries[ends] < FOLLOW_TRIES)
    )  # fmt: skip
    if bool(enter.any()):
        e = enter.nonzero()[:, 0]
        other = partner(x)[e]
        # Trace FOLLOW_PROBE steps along the boundary both ways; the side whose trace ends
        # nearer the other end (by the field's time) wins.
        both = torch.cat([x[e], x[e]])
        sign = torch.cat(
            [torch.ones(len(e), device=x.device), -torch.ones(len(e), device=x.device)]
        )
        both = kern.probe(both, sign)
        with torch.no_grad():
            tt = field.model.time(both, torch.cat([other, other]))
        s[e] = torch.where(tt[: len(e)] <= tt[len(e) :], 1.0, -1.0)
        # Both ends of a query following at once go round in opposite senses (in the same
        # sense round one obstacle they would chase each other): a goal end entering with
        # or after its start end takes the other sense.
        s[half:] = torch.where(enter[half:] & (s[:half] != 0), -s[:half], s[half:])
        first = tries[ends[e]] == 0
        given = forced[ends[e]]
        s[e] = torch.where(first & (given != 0), given, s[e])
        forced[ends[e]] = torch.where(first, s[e], given)
        t_hit[ends[e]] = t_end[e]
        f_steps[ends[e]] = 0
        tries[ends[e]] += 1
    side[ends] = s
    fol = s != 0
    if bool(fol.any()):
        f = fol.nonzero()[:, 0]
        nx[f] = kern.boundary(x[f], s[f], cg[f])
        f_steps[ends[f]] += 1
    return fol


def path_collision(
    world: World, footprint: Footprint, path: np.ndarray, spacing: float = CHECK_SPACING_M
) -> tuple[float, int, np.ndarray]:
    """(minimum clearance m, index of the first colliding or out-of-bounds sample or -1, the
    samples) of a path ``[M, 2]`` (m) resampled every ``spacing`` m, on the world's SDF."""
    p = resample_by_spacing(path, spacing)
    clr, bad = _check_samples(world, footprint, poses(p))
    first = np.nonzero(bad)[0]
    return float(clr.min()), int(first[0]) if len(first) else -1, p


def paths_collision(
    world: World, footprint: Footprint, paths: list[np.ndarray], spacing: float = CHECK_SPACING_M
) -> tuple[np.ndarray, np.ndarray]:
    """(minimum clearance [N] m, first colliding sample [N] or -1) of :func:`path_collision`
    for many paths (m) in one clearance lookup: the same samples and values."""
    if not paths:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    pts = [resample_by_spacing(p, spacing) for p in paths]
    clr, bad = _check_samples(world, footprint, np.concatenate([poses(p) for p in pts], 0))
    count = np.array([len(p) for p in pts])
    starts = np.cumsum(count) - count
    low = np.minimum.reduceat(clr, starts)
    hit = np.flatnonzero(bad)
    owner = np.searchsorted(starts, hit, side="right") - 1
    first = np.full(len(paths), -1, dtype=np.int64)
    # the first bad sample of each path: hits are in order, so the first of each owner
    u, at = np.unique(owner, return_index=True)
    first[u] = hit[at] - starts[u]
    return low, first


def paths_free(
    world: World, footprint: Footprint, paths: list[np.ndarray], spacing: float = CHECK_SPACING_M
) -> np.ndarray:
    """``[len(paths)]`` bool: :func:`path_collision` finds no colliding sample, for many paths
    (m) in one clearance lookup (the same samples and test, so the same answers)."""
    if not paths:
        return np.zeros(0, dtype=bool)
    pts = [resample_by_spacing(p, spacing) for p in paths]
    bad = _bad_samples(world, footprint, np.concatenate([poses(p) for p in pts], 0))
    starts = np.cumsum([0] + [len(p) for p in pts[:-1]])
    return np.add.reduceat(bad.astype(np.int64), starts) == 0


def segments_free(
    world: World,
    footprint: Footprint,
    a: np.ndarray,
    b: np.ndarray,
    spacing: float = CHECK_SPACING_M,
) -> np.ndarray:
    """``[K]`` bool: the straight segments ``a[k] -> b[k]`` (m) are free, by the test of
    :func:`paths_free` (samples at most ``spacing`` apart, ends included), segment by segment
    in numba (:func:`_trace_segments`). The samples are visited in order, sphere tracing
    style: a sample whose clearance ``World.sdf_lower_bound`` proves to exceed the
    footprint's circumscribed radius by ``r`` > ``SURE_MARGIN_M`` also proves every sample
    within ``r - SURE_MARGIN_M`` after it (the SDF is 1-Lipschitz), which is skipped; the
    others get the exact test (``Footprint.clearance`` on ``World.signed_distance``, point by
    point). So the same answers with a fraction of the lookups."""
    a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 2)
    b = np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 2)
    if not len(a):
        return np.zeros(0, dtype=bool)
    rc = footprint.circumscribed_radius
    # The bounds shrunk by rc are convex: both ends inside puts every sample inside.
    free = world.in_bounds(a, margin=rc) & world.in_bounds(b, margin=rc)
    if footprint.kind == "disc":
        local, radius = np.zeros((1, 2)), footprint.radius
    else:  # Footprint.clearance's outline samples in the body frame (a pose turning them by 0)
        pose = np.array([[0.0, 0.0, -footprint.yaw]])
        local, radius = footprint.sample_points(pose, min(0.02, world.resolution))[0], 0.0
    _trace_segments(a, b, spacing, free, local, radius, footprint.yaw, rc, SURE_MARGIN_M,
                    footprint.kind == "disc", *world.sdf_tables)  # fmt: skip
    return free


@nb.njit(cache=True)
def _trace_segments(a, b, spacing, free, local, radius, fyaw, rc, sure, disc, origin, res, sdf,
                    labels, circles, boxes, vertices, first, band):  # fmt: skip
    """:func:`segments_free`'s tracing, in place on ``free`` (False where a sample collides):
    the footprint's clearance at a pose is the least ``point_sdf`` over its body-frame
    points ``local`` turned by the heading plus ``fyaw``, less ``radius`` (a disc: its centre
    and its radius, with no turning)."""
    for k in range(len(a)):
        if not free[k]:
            continue
        dx, dy = b[k, 0] - a[k, 0], b[k, 1] - a[k, 1]
        length = math.hypot(dx, dy)
        last = max(int(math.ceil(length / spacing)), 1)  # samples 0..last
        gap = max(length / last, 1e-12)
        c, s = 1.0, 0.0
        if not disc:
            yaw = math.atan2(dy, dx) + fyaw
            c, s = math.cos(yaw), math.sin(yaw)
        cur = 0
        while cur <= last:
            t = cur / last
            x, y = a[k, 0] + t * dx, a[k, 1] + t * dy
            room = point_sdf_lower_bound(x, y, origin, res, sdf, band) - rc - sure
            if room <= 0:
                clr = np.inf
                for m in range(len(local)):
                    px = x + c * local[m, 0] - s * local[m, 1]
                    py = y + s * local[m, 0] + c * local[m, 1]
                    d = point_sdf(px, py, origin, res, sdf, labels, circles, boxes, vertices,
                                  first)  # fmt: skip
                    clr = min(clr, d - radius)
                if clr < 0:
                    free[k] = False
                    break
                cur += 1
            else:
                # samples j gaps past a proven one, j * gap < room, are proven too: skipped
                cur += 1 + min(int(math.ceil(room / gap)) - 1, last)


def _check_samples(world: World, footprint: Footprint, ps: np.ndarray):
    """(clearance [M] m, bad [M]) of poses ``[M, 3]``: bad = colliding or out of the bounds
    shrunk by the footprint's circumscribed radius. In chunks of ``CHECK_CHUNK`` poses, so the
    SDF's temporaries stay small however many paths are checked at once."""
    clr = np.concatenate(
        [
            footprint.clearance(world, ps[k : k + CHECK_CHUNK])
            for k in range(0, len(ps), CHECK_CHUNK)
        ]
        or [np.zeros(0)]
    )
    inside = world.in_bounds(ps[:, :2], margin=footprint.circumscribed_radius)
    return clr, (clr < 0) | ~inside


def _bad_samples(world: World, footprint: Footprint, ps: np.ndarray) -> np.ndarray:
    """``bad`` [M] of poses ``[M, 3]``, the same as :func:`_check_samples`'s: poses that
    ``World.sdf_lower_bound`` at the centre, less the circumscribed radius, proves clear by
    more than ``SURE_MARGIN_M`` skip the exact SDF (every footprint sample lies within that
    radius of the centre, and the SDF is 1-Lipschitz)."""
    rc = footprint.circumscribed_radius
    bad = ~world.in_bounds(ps[:, :2], margin=rc)
    for k in range(0, len(ps), CHECK_CHUNK):
        c = ps[k : k + CHECK_CHUNK]
        rest = np.flatnonzero(world.sdf_lower_bound(c[:, :2]) - rc <= SURE_MARGIN_M)
        if len(rest):
            bad[k + rest] |= footprint.clearance(world, c[rest]) < 0
    return bad


def poses(p: np.ndarray) -> np.ndarray:
    """Points ``[M, 2]`` with the heading of the segment each one starts: ``[M, 3]``."""
    d = np.diff(p, axis=0, append=p[-1:] + (p[-1:] - p[-2:-1] if len(p) > 1 else 0))
    return np.concatenate([p, np.arctan2(d[:, 1], d[:, 0])[:, None]], 1)


def _norm(x: torch.Tensor) -> torch.Tensor:
    return torch.sqrt((x**2).sum(-1))


@nb.njit(cache=True, fastmath=True)
def _look(grid, x0, x1, sx, sy):
    """Bilinear ``(clearance, its gradient x, y, speed)`` of the descent's node grid ``[4, ny,
    nx]`` at the unit-box point ``(x0, x1)`` (``sx``, ``sy``: unit -> node coordinates),
    clamped to the border like grid_sample's border padding (align_corners=True)."""
    ix, iy, fx, fy, _, _ = node_cell(grid.shape[1], grid.shape[2], x0 * sx, x1 * sy)
    w00, w10, w01, w11 = (1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy
    return (
        w00 * grid[0, iy, ix] + w10 * grid[0, iy, ix + 1]
        + w01 * grid[0, iy + 1, ix] + w11 * grid[0, iy + 1, ix + 1],
        w00 * grid[1, iy, ix] + w10 * grid[1, iy, ix + 1]
        + w01 * grid[1, iy + 1, ix] + w11 * grid[1, iy + 1, ix + 1],
        w00 * grid[2, iy, ix] + w10 * grid[2, iy, ix + 1]
        + w01 * grid[2, iy + 1, ix] + w11 * grid[2, iy + 1, ix + 1],
        w00 * grid[3, iy, ix] + w10 * grid[3, iy, ix + 1]
        + w01 * grid[3, iy + 1, ix] + w11 * grid[3, iy + 1, ix + 1],
    )  # fmt: skip


@nb.njit(cache=True, fastmath=True)
def _clamp(x0, x1, grid, geo):
    """A point kept inside the box (``geo[7:9]`` low, ``geo[9:11]`` high) and, where the
    margin ``geo[4]`` (unit) > 0, pushed out of obstacles to that clearance along the
    clearance gradient, up to CLAMP_NEWTON Newton steps."""
    x0 = min(max(x0, geo[7]), geo[9])
    x1 = min(max(x1, geo[8]), geo[10])
    margin = geo[4]
    if margin <= 0:
        return x0, x1
    for _ in range(CLAMP_NEWTON):
        c, gx, gy, _sp = _look(grid, x0, x1, geo[0], geo[1])
        if c >= margin:
            break
        gn = max(math.sqrt(gx * gx + gy * gy), 0.5)
        push = (margin - c) / (gn * gn)
        x0 = min(max(x0 + push * gx, geo[7]), geo[9])
        x1 = min(max(x1 + push * gy, geo[8]), geo[10])
    return x0, x1


@nb.njit(cache=True, fastmath=True)
def _boundary_step(x0, x1, side, c, gx, gy, grid, geo):
    """One step of ``geo[2]`` (unit) along the nearest obstacle's boundary, counter-clockwise
    round it for ``side`` +1, drawn back towards a clearance of ``geo[6]`` (unit); ``c``,
    ``gx``, ``gy``: the clearance and its gradient at the point."""
    step = geo[2]
    gn = max(math.sqrt(gx * gx + gy * gy), 1e-9)
    n0, n1 = gx / gn, gy / gn
    pull = 0.5 * min(max((geo[6] - c) / step, -1.0), 1.0)
    u0, u1 = -n1 * side + pull * n0, n0 * side + pull * n1
    un = max(math.sqrt(u0 * u0 + u1 * u1), 1e-12)
    return _clamp(x0 + step * u0 / un, x1 + step * u1 / un, grid, geo)


@nb.njit(cache=True, fastmath=True)
def _move(x, g, grid, geo, nx, cg, sp):
    """One descent step ``x - step * S^2 grad T`` of the points ``x`` ``[B, 2]`` (unit; ``g``
    their time gradients; ``geo`` = sx, sy, step, floor, margin, slide, hold, box), its
    length clipped to [floor*step, step]; where the clearance is below ``slide`` (0 = off)
    the step's component into the obstacle (against the clearance gradient) is removed
    first, so an end slides along the obstacle's face instead of pressing into it; then
    :func:`_clamp`. Writes the new points into ``nx``, the clearance lookup at ``x`` into
    ``cg`` ``[B, 3]`` and the speed into ``sp`` ``[B]``."""
    step, floor, slide = geo[2], geo[3], geo[5]
    for i in range(len(x)):
        c, gx, gy, s = _look(grid, x[i, 0], x[i, 1], geo[0], geo[1])
        cg[i, 0], cg[i, 1], cg[i, 2], sp[i] = c, gx, gy, s
        d0, d1 = s * s * g[i, 0], s * s * g[i, 1]
        gn = max(math.sqrt(gx * gx + gy * gy), 1e-9)
        n0, n1 = gx / gn, gy / gn
        into = d0 * n0 + d1 * n1  # the step is -d: it goes into the obstacle where > 0
        if slide > 0 and c < slide and into > 0:
            d0, d1 = d0 - into * n0, d1 - into * n1
        ln = math.sqrt(d0 * d0 + d1 * d1)
        f = min(max(ln, floor), 1.0) * step / max(ln, 1e-12)
        nx[i, 0], nx[i, 1] = _clamp(x[i, 0] - d0 * f, x[i, 1] - d1 * f, grid, geo)


@nb.njit(cache=True, fastmath=True)
def _boundary(x, side, cg, grid, geo, out):
    """:func:`_boundary_step` of every point ``x`` ``[B, 2]`` (``side`` [B], ``cg`` [B, 3]
    their clearance lookup) into ``out``."""
    for i in range(len(x)):
        out[i, 0], out[i, 1] = _boundary_step(
            x[i, 0], x[i, 1], side[i], cg[i, 0], cg[i, 1], cg[i, 2], grid, geo
        )


@nb.njit(cache=True, fastmath=True)
def _probe(x, side, grid, geo, out):
    """FOLLOW_PROBE :func:`_boundary_step` steps from each point ``x`` ``[B, 2]`` into
    ``out``."""
    for i in range(len(x)):
        x0, x1 = x[i, 0], x[i, 1]
        for _ in range(FOLLOW_PROBE):
            c, gx, gy, _sp = _look(grid, x0, x1, geo[0], geo[1])
            x0, x1 = _boundary_step(x0, x1, side[i], c, gx, gy, grid, geo)
        out[i, 0], out[i, 1] = x0, x1


class _Steps:
    """The descent's geometric steps for one field (:func:`_move`, :func:`_boundary`,
    :func:`_probe`: numba, on the CPU, on the field's clearance, clearance gradient and speed
    node grids), on torch tensors of the field's device. Written per point: the batched
    torch ops they replace cost more in overhead than in arithmetic (a 1,000-query plan's
    probes 1.1 s)."""

    def __init__(self, field: TrainedField, step, margin, slide, hold):
        if field.speed.channels or field.clearance_grad.channels != 3:
            raise ValueError("the field's speed grid must have one channel, its clearance three")
        cgrid, sgrid = field.clearance_grad.grid[0], field.speed.grid[0]
        self.grid = torch.cat([cgrid, sgrid]).cpu().numpy().astype(np.float64)
        ny, nx = self.grid.shape[1:]
        lo, hi = field.box_lo.cpu().numpy(), field.box_hi.cpu().numpy()
        self.geo = np.array(
            [field.speed.ax * (nx - 1) / 2, field.speed.ay * (ny - 1) / 2,  # unit -> node
             step, MIN_STEP_FRACTION, margin, slide, hold, *lo, *hi], dtype=np.float64,
        )  # fmt: skip
        self.device = field.device

    def _np(self, t: torch.Tensor) -> np.ndarray:
        return t.detach().cpu().numpy().astype(np.float64)

    def _torch(self, a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.float32, device=self.device)

    def move(self, x, g):
        """(new points, clearance lookup ``[B, 3]``, speed ``[B]``) of :func:`_move`."""
        xn = self._np(x)
        nx, cg, sp = np.empty_like(xn), np.empty((len(xn), 3)), np.empty(len(xn))
        _move(xn, self._np(g), self.grid, self.geo, nx, cg, sp)
        return self._torch(nx), self._torch(cg), self._torch(sp)

    def boundary(self, x, side, cg):
        xn = self._np(x)
        out = np.empty_like(xn)
        _boundary(xn, self._np(side), self._np(cg), self.grid, self.geo, out)
        return self._torch(out)

    def probe(self, x, side):
        xn = self._np(x)
        out = np.empty_like(xn)
        _probe(xn, self._np(side), self.grid, self.geo, out)
        return self._torch(out)
