"""The PC-Planner-style time-field network and its physics-informed training loop.

Everything here works in the world's *unit box*: ``u = (q - (xmin, ymin)) / L`` with
``L = max(width, height)`` (m), and time in units of ``L / v_max`` (s), so the free-space
speed is 1 and the field of empty space is exactly ``T = |us - ug|`` when ``tau = 1``.

Model (NTFields / P-NTFields): ``T(us, ug) = |us - ug| / tau``, ``tau = sigmoid(0.1 y)``,
``y = head([smax(f(us), f(ug)), smin(f(us), f(ug))])`` with ``f`` an MLP over random Fourier
features of the point. The smooth max/min make ``T`` symmetric in its two ends.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn


class TimeFieldNet(nn.Module):
    """Symmetric travel-time field over pairs of unit-box points ``[B, 2]``."""

    def __init__(
        self,
        frequencies: int,
        fourier_scale: float,
        width: int,
        layers: int,
        activation: str,
        smooth_beta: float,
        seed: int,
    ) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(seed)
        # Fixed (not trained) Fourier basis, B ~ scale * N(0, 1): P-NTFields.
        self.register_buffer("B", fourier_scale * torch.randn(2, frequencies, generator=gen))
        act = {"elu": nn.ELU, "silu": nn.SiLU}[activation]
        dims = [2 + 2 * frequencies] + [width] * layers
        enc: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            enc += [nn.Linear(a, b), act()]
        self.encoder = nn.Sequential(*enc)
        self.head = nn.Sequential(nn.Linear(2 * width, width), act(), nn.Linear(width, 1))
        self.beta = float(smooth_beta)
        with torch.no_grad():
            for m in self.modules():
                if isinstance(m, nn.Linear):
                    bound = math.sqrt(6.0 / (m.in_features + m.out_features))
                    m.weight.uniform_(-bound, bound, generator=gen)
                    m.bias.zero_()
            # Start near free space (tau = sigmoid(3) ~ 0.95): training carves slow regions
            # out of a field that is already a straight-line metric.
            self.head[-1].weight.mul_(0.1)
            self.head[-1].bias.fill_(30.0)

    def encode(self, u: torch.Tensor) -> torch.Tensor:
        proj = (2.0 * math.pi) * (u @ self.B)
        return self.encoder(torch.cat([u - 0.5, torch.sin(proj), torch.cos(proj)], -1))

    def tau_from_features(self, fs: torch.Tensor, fg: torch.Tensor) -> torch.Tensor:
        b = self.beta
        # Smooth max/min: max(a, b) + softplus(-beta |a - b|) / beta, and its mirror.
        soft = nn.functional.softplus(-b * (fs - fg).abs()) / b
        hi = torch.maximum(fs, fg) + soft
        lo = torch.minimum(fs, fg) - soft
        y = self.head(torch.cat([hi, lo], -1))[..., 0]
        return torch.sigmoid(0.1 * y)

    def tau(self, us: torch.Tensor, ug: torch.Tensor) -> torch.Tensor:
        f = self.encode(torch.cat([us, ug], 0))
        return self.tau_from_features(f[: len(us)], f[len(us) :])

    def time(self, us: torch.Tensor, ug: torch.Tensor) -> torch.Tensor:
        """Travel time ``[B]`` in units of ``L / v_max``."""
        return _dist(us, ug) / self.tau(us, ug)


def _dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.sqrt(((a - b) ** 2).sum(-1) + 1e-12)


class GridSpeed:
    """Bilinear lookup of a node grid ``[ny, nx]`` (-> ``[B]``) or of ``C`` stacked grids
    ``[C, ny, nx]`` (-> ``[B, C]``, one lookup for all) at unit-box points, on a torch device."""

    def __init__(
        self,
        grid: np.ndarray,
        origin: tuple[float, float],
        res: float,
        scale: float,
        device: torch.device,
    ) -> None:
        g = np.ascontiguousarray(grid)
        self.channels = 0 if g.ndim == 2 else g.shape[0]
        g = g[None] if g.ndim == 2 else g
        ny, nx = g.shape[-2:]
        self.grid = torch.as_tensor(g, dtype=torch.float32, device=device)[None]
        # unit -> grid_sample's [-1, 1] over node centres (align_corners=True).
        self.ax = scale / (res * (nx - 1)) * 2.0
        self.ay = scale / (res * (ny - 1)) * 2.0
        self.origin = origin

    def __call__(self, u: torch.Tensor) -> torch.Tensor:
        g = torch.stack([u[:, 0] * self.ax - 1.0, u[:, 1] * self.ay - 1.0], -1)
        out = nn.functional.grid_sample(
            self.grid, g[None, None], mode="bilinear", padding_mode="border", align_corners=True
        )[0, :, 0]
        return out[0] if self.channels == 0 else out.T


@dataclass
class TrainSettings:
    """Training hyper-parameters (see ``NeuralConfig`` for meanings and units)."""

    steps: int
    batch: int
    lr: float
    weight_decay: float
    viscosity: float
    laplace_h: float
    aux_fraction: float
    hinge_weight: float
    hinge_length: float
    alpha_start: float
    alpha_ramp: float
    band_fraction: float
    near_goal_fraction: float
    near_goal_radius: float
    epoch_steps: int
    reload_factor: float
    reload_lr_factor: float
    lr_final_factor: float
    max_seconds: float


@dataclass
class TrainResult:
    seconds: float
    final_loss: float
    losses: list[float] = field(default_factory=list)
    reloads: int = 0


class Sampler:
    """Start/goal pairs for training: starts mostly in the speed band (the rest uniform over
    the box), goals uniform in free space or within a radius of the start."""

    def __init__(
        self,
        clearance_u: np.ndarray,
        pts_u: np.ndarray,
        d_lo: float,
        d_hi: float,
        extent: tuple[float, float],
        device: torch.device,
        gen: torch.Generator,
    ) -> None:
        free = clearance_u > 0
        band = free & (clearance_u <= d_hi)
        self.free = torch.as_tensor(pts_u[free], dtype=torch.float32, device=device)
        self.any = torch.as_tensor(pts_u, dtype=torch.float32, device=device)
        band_pts = pts_u[band] if band.sum() >= 16 else pts_u[free]
        self.band = torch.as_tensor(band_pts, dtype=torch.float32, device=device)
        self.extent = extent
        self.gen = gen
        self.device = device

    def _pick(self, pool: torch.Tensor, n: int) -> torch.Tensor:
        i = torch.randint(len(pool), (n,), generator=self.gen, device="cpu").to(self.device)
        return pool[i]

    def draw(
        self, n: int, band_fraction: float, near_fraction: float, near_radius: float, clearance_fn
    ) -> tuple[torch.Tensor, torch.Tensor]:
        nb = int(round(n * band_fraction))
        # Non-band starts are uniform over the whole box, obstacles included, so the field
        # also learns the low speed inside obstacles (never a shortcut through them).
        us = torch.cat([self._pick(self.band, nb), self._pick(self.any, n - nb)], 0)
        ug = self._pick(self.free, n)
        nn_ = int(round(n * near_fraction))
        if nn_:
            ang = torch.rand(nn_, generator=self.gen).to(self.device) * (2 * math.pi)
            rad = torch.rand(nn_, generator=self.gen).to(self.device) * near_radius
            cand = us[:nn_] + rad[:, None] * torch.stack([torch.cos(ang), torch.sin(ang)], -1)
            inside = ((cand >= 0) & (cand <= torch.tensor(self.extent, device=self.device))).all(-1)
            ok = inside & (clearance_fn(cand) > 0)
            ug[:nn_] = torch.where(ok[:, None], cand, ug[:nn_])
        return us, ug


def train_field(
    model: TimeFieldNet,
    sampler: Sampler,
    speed_fn,
    s: TrainSettings,
    gen: torch.Generator,
    clearance_fn,
) -> TrainResult:
    """Fit ``model`` so that ``1 / |grad T|`` matches the target speed at both ends.

    ``speed_fn(u) -> [B]`` is the target speed in unit-box units (1 in free space).
    Loss per end (NTFields): ``|1 - sqrt(Sv / S*)| + |1 - sqrt(S* / Sv)|`` with the viscous
    speed ``Sv = 1 / (|grad T| + gamma * lap tau)`` (P-NTFields; the Laplacian by a central
    difference along one random direction, a Hutchinson-style unbiased estimate scaled by the
    dimension 2), the progressive target ``S* = alpha S + (1 - alpha)``, and PC-Planner's
    hinge terms on a point ``w`` a short step down the field from the start.
    """
    dev = sampler.device
    opt = torch.optim.AdamW(model.parameters(), lr=s.lr, weight_decay=s.weight_decay)
    t0 = time.perf_counter()
    losses: list[float] = []
    prev_epoch = math.inf
    prev_alpha = epoch_alpha = s.alpha_start
    saved = (copy.deepcopy(model.state_dict()), copy.deepcopy(opt.state_dict()))
    reloads = 0
    lr = s.lr
    acc, acc_n = 0.0, 0
    h = s.laplace_h
    for it in range(s.steps):
        frac = it / max(s.steps - 1, 1)
        alpha = min(1.0, s.alpha_start + (1.0 - s.alpha_start) * frac / max(s.alpha_ramp, 1e-9))
        # Cosine decay of the learning rate towards lr * lr_final_factor.
        cur_lr = lr * (
            s.lr_final_factor + (1 - s.lr_final_factor) * 0.5 * (1 + math.cos(math.pi * frac))
        )
        for g in opt.param_groups:
            g["lr"] = cur_lr
        us, ug = sampler.draw(
            s.batch, s.band_fraction, s.near_goal_fraction, s.near_goal_radius, clearance_fn
        )
        n = len(us)
        na = max(1, int(round(n * s.aux_fraction)))  # pairs that also get viscosity + hinge
        ang = torch.rand(na, generator=gen).to(dev) * (2 * math.pi)
        v = torch.stack([torch.cos(ang), torch.sin(ang)], -1) * h
        us.requires_grad_(True)
        ug.requires_grad_(True)
        a_s, a_g = us[:na].detach(), ug[:na].detach()
        f = model.encode(torch.cat([us, ug, a_s + v, a_s - v, a_g + v, a_g - v], 0))
        fs, fg = f[:n], f[n : 2 * n]
        fsp, fsm, fgp, fgm = f[2 * n :].split(na)
        tau0 = model.tau_from_features(fs, fg)
        T = _dist(us, ug) / tau0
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
            inv = torch.sqrt((grad**2).sum(-1) + 1e-12) + s.viscosity * lap
            sv = 1.0 / inv.clamp_min(1e-3)
            r = torch.sqrt(sv / star)
            loss = loss + (1 - r).abs() + (1 - 1 / r).abs()
        loss = loss.mean()
        if s.hinge_weight > 0:
            with torch.no_grad():
                g_a = gs[:na]
                dirn = g_a / torch.sqrt((g_a**2).sum(-1, keepdim=True) + 1e-12)
                length = torch.rand(na, generator=gen).to(dev) * torch.clamp(
                    _dist(a_s, a_g), max=s.hinge_length
                )
                w = a_s - length[:, None] * dirn
            fw = model.encode(w)
            ta = T[:na]
            t_sw = _dist(a_s, w) / model.tau_from_features(fa_s, fw)
            t_wg = _dist(w, a_g) / model.tau_from_features(fw, fa_g)
            hinge = torch.relu(t_sw - ta) + torch.relu(t_wg - ta)
            loss = loss + s.hinge_weight * hinge.mean()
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
                lr *= s.reload_lr_factor
                reloads += 1
            else:
                prev_epoch = epoch
                losses.append(epoch)
                saved = (copy.deepcopy(model.state_dict()), copy.deepcopy(opt.state_dict()))
        if s.max_seconds > 0 and time.perf_counter() - t0 > s.max_seconds:
            break
    return TrainResult(
        time.perf_counter() - t0, losses[-1] if losses else math.nan, losses, reloads
    )
