"""Bidirectional descent down a trained time field, and the SDF check of its paths.

Both ends of every query step ``q <- q - step * S^2 grad_q T`` towards each other (the start
end down ``T(., goal end)``, the goal end down ``T(start end, .)``) until they meet; all ends
of a batch move in one forward/backward pass per step. Units: the field's unit box inside,
metres for :func:`path_collision`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from autopath_data.geometry import resample_by_spacing
from autopath_data.solvers.base import ProgressCallback, reporter
from autopath_data.solvers.neural.config import PlanningConfig
from autopath_data.solvers.neural.model import TrainedField
from autopath_data.worlds.footprint import Footprint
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


class Descent(NamedTuple):
    """Descended paths: ``paths[i]`` ``[M_i, 2]`` (unit box, start end to goal end, the two
    ends' tracks joined where they met or stopped), ``met[i]`` (the ends met within
    ``MEET_STEPS`` steps) and ``iterations[i]`` (steps until they met or stopped)."""

    paths: list[np.ndarray]
    met: np.ndarray
    iterations: np.ndarray


def descend(
    field: TrainedField,
    starts_unit: np.ndarray,
    goals_unit: np.ndarray,
    cfg: PlanningConfig,
    progress: ProgressCallback | None = None,
) -> Descent:
    """Descend from the unit-box ends ``starts_unit`` / ``goals_unit`` ``[N, 2]`` in batches of
    ``cfg.batch_queries``: a query stops when its ends are within ``MEET_STEPS`` steps, after
    ``cfg.max_steps`` steps, or when their gap has not closed by half a step for
    ``cfg.stall_steps`` steps. ``progress`` hears ``("descend", queries stopped, N)``."""
    dev = field.device
    step = min(STEP, cfg.max_step_m / field.scale)
    meet = MEET_STEPS * step
    margin = cfg.clamp_margin_m / field.scale
    slide = cfg.slide_m / field.scale
    report = reporter(progress)
    total = len(starts_unit)
    report("descend", 0, total)
    out_paths: list[np.ndarray] = []
    met_all, it_all = [], []
    for s0 in range(0, total, cfg.batch_queries):
        sl = slice(s0, s0 + cfg.batch_queries)
        a = torch.as_tensor(starts_unit[sl], dtype=torch.float32, device=dev)
        b = torch.as_tensor(goals_unit[sl], dtype=torch.float32, device=dev)
        n = len(a)
        ha, hb = [a.clone()], [b.clone()]
        active = torch.ones(n, dtype=torch.bool, device=dev)
        met_at = torch.full((n,), -1, dtype=torch.long, device=dev)
        best = _norm(a - b)
        since = torch.zeros(n, dtype=torch.long, device=dev)
        done0 = best < meet
        met_at[done0] = 0
        active &= ~done0
        for k in range(1, cfg.max_steps + 1):
            if not bool(active.any()):
                break
            if progress is not None and k % REPORT_STEPS == 0:
                report("descend", s0 + n - int(active.sum()), total)
            idx = active.nonzero()[:, 0]
            xa = a[idx].clone().requires_grad_(True)
            xb = b[idx].clone().requires_grad_(True)
            with torch.enable_grad():
                t = field.model.time(xa, xb)
                ga, gb = torch.autograd.grad(t.sum(), [xa, xb])
            # Both ends in one batch: the per-step cost is mostly op overhead.
            nab = _move(
                torch.cat([xa.detach(), xb.detach()]),
                torch.cat([ga, gb]),
                field,
                step,
                MIN_STEP_FRACTION,
                margin,
                slide,
            )
            na, nb = nab[: len(idx)], nab[len(idx) :]
            a = a.index_put((idx,), na)
            b = b.index_put((idx,), nb)
            ha.append(a.clone())
            hb.append(b.clone())
            gap = _norm(na - nb)
            now = gap < meet
            met_at[idx[now]] = k
            active[idx[now]] = False
            if cfg.stall_steps:
                # Ends whose gap has not shrunk by half a step for stall_steps steps are
                # stuck in a dip of the field: stop them (repair takes over).
                better = gap < best[idx] - 0.5 * step
                best[idx] = torch.where(better, gap, best[idx])
                since[idx] = torch.where(better, torch.zeros_like(since[idx]), since[idx] + 1)
                active &= since < cfg.stall_steps
        ha_np = torch.stack(ha).cpu().numpy().astype(np.float64)
        hb_np = torch.stack(hb).cpu().numpy().astype(np.float64)
        m = met_at.cpu().numpy()
        last = len(ha) - 1
        for i in range(n):
            k = m[i] if m[i] >= 0 else last
            out_paths.append(np.concatenate([ha_np[: k + 1, i], hb_np[k::-1, i]], 0))
        met_all.append(m >= 0)
        it_all.append(np.where(m >= 0, m, last))
        report("descend", s0 + n, total)
    if not out_paths:
        return Descent([], np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64))
    return Descent(out_paths, np.concatenate(met_all), np.concatenate(it_all))


def path_collision(
    world: World, footprint: Footprint, path: np.ndarray, spacing: float = CHECK_SPACING_M
) -> tuple[float, int, np.ndarray]:
    """(minimum clearance m, index of the first colliding or out-of-bounds sample or -1, the
    samples) of a path ``[M, 2]`` (m) resampled every ``spacing`` m, on the world's SDF."""
    p = resample_by_spacing(path, spacing)
    clr, bad = _check_samples(world, footprint, poses(p))
    first = np.nonzero(bad)[0]
    return float(clr.min()), int(first[0]) if len(first) else -1, p


def paths_free(
    world: World, footprint: Footprint, paths: list[np.ndarray], spacing: float = CHECK_SPACING_M
) -> np.ndarray:
    """``[len(paths)]`` bool: :func:`path_collision` finds no colliding sample, for many paths
    (m) in one clearance lookup (the same samples and test, so the same answers)."""
    if not paths:
        return np.zeros(0, dtype=bool)
    pts = [resample_by_spacing(p, spacing) for p in paths]
    _, bad = _check_samples(world, footprint, np.concatenate([poses(p) for p in pts], 0))
    starts = np.cumsum([0] + [len(p) for p in pts[:-1]])
    return np.add.reduceat(bad.astype(np.int64), starts) == 0


def _check_samples(world: World, footprint: Footprint, ps: np.ndarray):
    """(clearance [M] m, bad [M]) of poses ``[M, 3]``: bad = colliding or out of the bounds
    shrunk by the footprint's circumscribed radius."""
    clr = footprint.clearance(world, ps)
    inside = world.in_bounds(ps[:, :2], margin=footprint.circumscribed_radius)
    return clr, (clr < 0) | ~inside


def poses(p: np.ndarray) -> np.ndarray:
    """Points ``[M, 2]`` with the heading of the segment each one starts: ``[M, 3]``."""
    d = np.diff(p, axis=0, append=p[-1:] + (p[-1:] - p[-2:-1] if len(p) > 1 else 0))
    return np.concatenate([p, np.arctan2(d[:, 1], d[:, 0])[:, None]], 1)


def _norm(x: torch.Tensor) -> torch.Tensor:
    return torch.sqrt((x**2).sum(-1))


def _move(
    x: torch.Tensor,
    g: torch.Tensor,
    field: TrainedField,
    step: float,
    floor: float,
    margin: float,
    slide: float = 0.0,
) -> torch.Tensor:
    """One descent step ``x - step * S^2 grad T``, its length clipped to [floor*step, step];
    where the clearance is below ``slide`` (unit, 0 = off) the step's component into the
    obstacle (against the clearance gradient) is removed first, so an end slides along the
    obstacle's face instead of pressing into it;
    kept inside the bounds shrunk by the footprint radius and pushed out of obstacles to a
    clearance of ``margin`` (unit) along the clearance gradient (bilinear on the node
    gradients of the grid), up to 3 Newton steps."""
    s = field.speed(x)
    d = (s * s)[:, None] * g
    if slide > 0:
        cg = field.clearance_grad(x)
        n = cg[:, 1:] / _norm(cg[:, 1:]).clamp_min(1e-9)[:, None]
        # The step is -d: it goes into the obstacle where d . n > 0.
        into = (d * n).sum(-1)
        near = (cg[:, 0] < slide) & (into > 0)
        d = d - torch.where(near, into, torch.zeros_like(into))[:, None] * n
    ln = _norm(d)
    target = ln.clamp(min=floor, max=1.0) * step
    nx = x - d * (target / ln.clamp_min(1e-12))[:, None]
    nx = torch.maximum(torch.minimum(nx, field.box_hi), field.box_lo)
    if margin <= 0:
        return nx
    for _ in range(3):
        cg = field.clearance_grad(nx)
        c, grad = cg[:, 0], cg[:, 1:]
        low = c < margin
        if not bool(low.any()):
            break
        gn = _norm(grad).clamp_min(0.5)
        push = torch.where(low, (margin - c) / (gn * gn), torch.zeros_like(c))
        nx = nx + push[:, None] * grad
        nx = torch.maximum(torch.minimum(nx, field.box_hi), field.box_lo)
    return nx
