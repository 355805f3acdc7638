"""Training the time field of one world, and the on-disk weight cache.

:func:`trained_field` gives a world's :class:`~.model.TrainedField`: from the cache
``{cache_dir}/{world hash}-{footprint hash}-{NeuralConfig.training_key()}.pt`` or by training
now (:func:`train_field`, the physics-informed loop). Training is seeded from
``training.seed``, the world's content hash and the footprint (:func:`field_seed`), so it is
bit-identical on one machine and thread count.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from autopath_data.errors import WorldError
from autopath_data.solvers.base import ProgressCallback, reporter
from autopath_data.solvers.neural.config import NeuralConfig, TrainingConfig
from autopath_data.solvers.neural.model import (
    GridSpeed,
    Sampler,
    TimeFieldNet,
    TrainedField,
    dist,
)
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

# Training draws its pairs from this many points drawn uniformly over the world.
POOL_POINTS = 200_000
# Fixed training constants (*unit*: a fraction of the world's longer side L), the values of
# the tuned solver (docs/solvers.md "NeuralTimeField").
# AdamW's decoupled weight decay (dimensionless, per step times the lr).
WEIGHT_DECAY = 0.1
# The cosine lr decay ends at this fraction of ``training.lr`` (dimensionless).
LR_FINAL_FACTOR = 0.1
# P-NTFields' viscosity gamma (unit^2, times lap tau): small, a regulariser of the field only.
VISCOSITY = 0.001
# The Laplacian's finite-difference step h (unit): 1 % of L, below the speed band's width.
LAPLACE_H = 0.01
# Leading fraction of each batch that also gets the Laplacian and the hinge (extra passes).
AUX_FRACTION = 0.25
# PC-Planner's hinge: its weight in the loss (dimensionless) and the longest rollout (unit).
HINGE_WEIGHT = 0.08
HINGE_LENGTH = 0.05
# Fraction of the goals drawn within NEAR_GOAL_RADIUS (unit) of the start: short queries.
NEAR_GOAL_FRACTION = 0.3
NEAR_GOAL_RADIUS = 0.15
# The reload guard's lr multiplier after going back to the last good state (dimensionless).
RELOAD_LR_FACTOR = 0.7


def default_cache_dir() -> Path:
    """``$AUTOPATH_CACHE/neural`` if set, else ``~/.cache/autopath-data/neural``."""
    root = os.environ.get("AUTOPATH_CACHE")
    return Path(root) / "neural" if root else Path.home() / ".cache" / "autopath-data" / "neural"


def cache_path(cfg: NeuralConfig, world: World, footprint: Footprint) -> Path:
    """Where the weights of ``world`` + ``footprint`` under ``cfg`` are cached."""
    root = Path(cfg.cache_dir).expanduser() if cfg.cache_dir else default_cache_dir()
    fp = hashlib.sha256(
        json.dumps(dataclasses.asdict(footprint), sort_keys=True).encode()
    ).hexdigest()[:8]
    return root / f"{world.content_hash}-{fp}-{cfg.training_key()}.pt"


def field_seed(cfg: NeuralConfig, world: World, footprint: Footprint) -> int:
    """The 32-bit seed of one world's field (``training.seed``, world hash, footprint)."""
    h = hashlib.sha256(f"{cfg.training.seed}:{world.content_hash}:{footprint}".encode())
    return int.from_bytes(h.digest()[:4], "little")


def trained_field(
    cfg: NeuralConfig,
    world: World,
    footprint: Footprint,
    device: torch.device,
    progress: ProgressCallback | None = None,
) -> TrainedField:
    """The world's field on ``device``: its weights from the cache (``cfg.cache``) or trained
    now (and then cached); ``progress`` hears the training (:func:`train_field`)."""
    lo = np.asarray(world.bounds[:2], dtype=np.float64)
    scale = float(max(world.bounds[2] - world.bounds[0], world.bounds[3] - world.bounds[1]))
    r = footprint.circumscribed_radius
    clear = world.sdf.astype(np.float64) - r
    sm = cfg.speed
    speed_grid = sm.speed_grid(world, footprint) / sm.v_max  # unit-box speed, 1 when free
    clear_fn = GridSpeed(clear / scale, world.origin, world.resolution, scale, device)
    gy, gx = np.gradient(clear, world.resolution)  # d clearance / d q = per unit, too
    clear_grad = GridSpeed(
        np.stack([clear / scale, gx, gy]), world.origin, world.resolution, scale, device
    )
    speed_fn = GridSpeed(speed_grid, world.origin, world.resolution, scale, device)
    target_fn = speed_fn
    if cfg.training.obstacle_speed > 0:
        slow = np.where(clear < 0, cfg.training.obstacle_speed, speed_grid)
        target_fn = GridSpeed(slow, world.origin, world.resolution, scale, device)
    seed = field_seed(cfg, world, footprint)
    model = TimeFieldNet(cfg.network, seed).to(device)
    path = cache_path(cfg, world, footprint)
    trained = False
    if cfg.cache and path.exists():
        blob = torch.load(path, map_location=device, weights_only=True)
        model.load_state_dict(blob["state"])
        result = TrainResult(float(blob["train_seconds"]), float(blob["final_loss"]))
    else:
        sampler = _sampler(world, r, scale, lo, sm.d_max, device, seed)
        gen = sampler.gen
        model.train()
        result = train_field(model, sampler, target_fn, cfg.training, gen, clear_fn, progress)
        trained = True
        if cfg.cache:
            _save(path, model, result)
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    margin = (r + 1e-6) / scale
    ext = np.array([world.bounds[2] - world.bounds[0], world.bounds[3] - world.bounds[1]]) / scale
    box_lo = torch.full((2,), margin, dtype=torch.float32, device=device)
    box_hi = torch.as_tensor(ext - margin, dtype=torch.float32, device=device)
    return TrainedField(
        model=model,
        lo=lo,
        scale=scale,
        clearance=clear_fn,
        speed=speed_fn,
        clearance_grad=clear_grad,
        train_seconds=result.seconds,
        trained=trained,
        final_loss=result.final_loss,
        box_lo=box_lo,
        box_hi=box_hi,
    )


def _sampler(world, radius, scale, lo, d_max, device, seed) -> Sampler:
    """The training pairs' sampler over a pool of uniform points (WorldError: no free space)."""
    gen = torch.Generator().manual_seed(seed + 1)
    rng = np.random.default_rng(seed)
    w, h = world.bounds[2] - world.bounds[0], world.bounds[3] - world.bounds[1]
    pts = rng.uniform([0, 0], [w, h], size=(POOL_POINTS, 2)) + lo
    d = world.signed_distance(pts) - radius
    pts_u = (pts - lo) / scale
    sampler = Sampler(d / scale, pts_u, 0.0, d_max / scale, (w / scale, h / scale), device, gen)
    if len(sampler.free) == 0:
        raise WorldError("neural solver: the world has no free space for the footprint")
    return sampler


def _save(path: Path, model: TimeFieldNet, result: TrainResult) -> None:
    """Write the weights atomically (a temporary file, then a rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    torch.save(
        {
            "state": model.state_dict(),
            "train_seconds": result.seconds,
            "final_loss": result.final_loss,
            "losses": result.losses,
        },
        tmp,
    )
    os.replace(tmp, path)


@dataclass
class TrainResult:
    """A training run: wall ``seconds``, the last kept epoch's mean loss, every kept epoch's
    loss and how often the reload guard went back."""

    seconds: float
    final_loss: float
    losses: list[float] = field(default_factory=list)
    reloads: int = 0


def train_field(
    model: TimeFieldNet,
    sampler: Sampler,
    speed_fn,
    s: TrainingConfig,
    gen: torch.Generator,
    clearance_fn,
    progress: ProgressCallback | None = None,
) -> TrainResult:
    """Fit ``model`` so that ``1 / |grad T|`` matches the target speed at both ends.

    ``speed_fn(u) -> [B]`` is the target speed in unit-box units (1 in free space).
    Loss per end (NTFields): ``|1 - sqrt(Sv / S*)| + |1 - sqrt(S* / Sv)|`` with the viscous
    speed ``Sv = 1 / (|grad T| + gamma * lap tau)`` (P-NTFields; the Laplacian by a central
    difference along one random direction, a Hutchinson-style unbiased estimate scaled by the
    dimension 2), the progressive target ``S* = alpha S + (1 - alpha)``, and PC-Planner's
    hinge terms on a point ``w`` a short step down the field from the start. ``progress``
    hears ``("train", steps done, s.steps)`` about every 1 % of the steps.
    """
    dev = sampler.device
    opt = torch.optim.AdamW(model.param_groups(WEIGHT_DECAY), lr=s.lr)
    t0 = time.perf_counter()
    losses: list[float] = []
    prev_epoch = math.inf
    prev_alpha = epoch_alpha = s.alpha_start
    saved = (copy.deepcopy(model.state_dict()), copy.deepcopy(opt.state_dict()))
    reloads = 0
    lr = s.lr
    acc, acc_n = 0.0, 0
    h = LAPLACE_H
    report = reporter(progress)
    every = max(1, s.steps // 100)
    report("train", 0, s.steps)
    for it in range(s.steps):
        frac = it / max(s.steps - 1, 1)
        alpha = min(1.0, s.alpha_start + (1.0 - s.alpha_start) * frac / max(s.alpha_ramp, 1e-9))
        # Cosine decay of the learning rate towards lr * LR_FINAL_FACTOR.
        cur_lr = lr * (
            LR_FINAL_FACTOR + (1 - LR_FINAL_FACTOR) * 0.5 * (1 + math.cos(math.pi * frac))
        )
        for g in opt.param_groups:
            g["lr"] = cur_lr * g["lr_factor"]
        us, ug = sampler.draw(
            s.batch, s.band_fraction, NEAR_GOAL_FRACTION, NEAR_GOAL_RADIUS, clearance_fn
        )
        n = len(us)
        na = max(1, int(round(n * AUX_FRACTION)))  # pairs that also get viscosity + hinge
        ang = torch.rand(na, generator=gen).to(dev) * (2 * math.pi)
        v = torch.stack([torch.cos(ang), torch.sin(ang)], -1) * h
        us.requires_grad_(True)
        ug.requires_grad_(True)
        a_s, a_g = us[:na].detach(), ug[:na].detach()
        f = model.encode(torch.cat([us, ug, a_s + v, a_s - v, a_g + v, a_g - v], 0))
        fs, fg = f[:n], f[n : 2 * n]
        fsp, fsm, fgp, fgm = f[2 * n :].split(na)
        tau0 = model.tau_from_features(fs, fg)
        T = dist(us, ug) / tau0
        gs, gg = torch.autograd.grad(T.sum(), [us, ug], create_graph=True)
        fa_s, fa_g = fs[:na], fg[:na]
        taus = model.tau_from_features(
            torch.cat([fsp, fsm, fa_s, fa_s], 0), torch.cat([fa_g, fa_g, fgp, fgm], 0)
        ).split(na)
        t0a = tau0[:na]
        # 2 * second difference along a random unit direction: E[.] = Laplacian in 2D.
        zeros = torch.zeros(n - na, device=dev)
        lap_s = torch.cat([2.0 * (taus[0] + taus[1] - 2 * t0a) / (h * h), zeros])
        lap_g = torch.cat([2.0 * (taus[2] + taus[3] - 2 * t0a) / (h * h), zeros])
        with torch.no_grad():
            s_s = alpha * speed_fn(us) + (1 - alpha)
            s_g = alpha * speed_fn(ug) + (1 - alpha)
        loss = 0.0
        for grad, lap, star in ((gs, lap_s, s_s), (gg, lap_g, s_g)):
            inv = torch.sqrt((grad**2).sum(-1) + 1e-12) + VISCOSITY * lap
            sv = 1.0 / inv.clamp_min(1e-3)
            r = torch.sqrt(sv / star)
            loss = loss + (1 - r).abs() + (1 - 1 / r).abs()
        loss = loss.mean()
        with torch.no_grad():
            g_a = gs[:na]
            dirn = g_a / torch.sqrt((g_a**2).sum(-1, keepdim=True) + 1e-12)
            length = torch.rand(na, generator=gen).to(dev) * torch.clamp(
                dist(a_s, a_g), max=HINGE_LENGTH
            )
            w = a_s - length[:, None] * dirn
        fw = model.encode(w)
        ta = T[:na]
        t_sw = dist(a_s, w) / model.tau_from_features(fa_s, fw)
        t_wg = dist(w, a_g) / model.tau_from_features(fw, fa_g)
        hinge = torch.relu(t_sw - ta) + torch.relu(t_wg - ta)
        loss = loss + HINGE_WEIGHT * hinge.mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        acc += float(loss.detach())
        acc_n += 1
        if acc_n == 1:
            epoch_alpha = alpha  # the target's scaling at the epoch's first step
        if acc_n == s.epoch_steps or it == s.steps - 1:
            epoch = acc / acc_n
            acc, acc_n = 0.0, 0
            # Reload guard (NTFields): a jump in the epoch loss means a bad update; go back.
            # While alpha still rises the target itself gets harder and the loss rises with
            # it, so losses are compared only between epochs run wholly at alpha = 1.
            comparable = epoch_alpha >= 1.0 and prev_alpha >= 1.0
            prev_alpha = epoch_alpha
            if not math.isfinite(epoch) or (comparable and epoch > s.reload_factor * prev_epoch):
                model.load_state_dict(saved[0])
                opt.load_state_dict(saved[1])
                lr *= RELOAD_LR_FACTOR
                reloads += 1
            else:
                prev_epoch = epoch
                losses.append(epoch)
                saved = (copy.deepcopy(model.state_dict()), copy.deepcopy(opt.state_dict()))
        if (it + 1) % every == 0 or it == s.steps - 1:
            report("train", it + 1, s.steps)
        if s.max_seconds > 0 and time.perf_counter() - t0 > s.max_seconds:
            break
    return TrainResult(
        time.perf_counter() - t0, losses[-1] if losses else math.nan, losses, reloads
    )
