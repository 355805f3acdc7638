"""The PC-Planner-style time-field network, its grid lookups and training sampler, and the
trained field of one world (:class:`TrainedField`).

Everything here works in the world's *unit box*: ``u = (q - (xmin, ymin)) / L`` with
``L = max(width, height)`` (m), and time in units of ``L / v_max`` (s), so the free-space
speed is 1 and the field of empty space is exactly ``T = |us - ug|`` when ``tau = 1``.

Model (NTFields / P-NTFields): ``T(us, ug) = |us - ug| / tau``, ``tau = sigmoid(0.1 y)``,
``y = head([smax(f(us), f(ug)), smin(f(us), f(ug))])`` with ``f`` an MLP over random Fourier
features of the point. The smooth max/min make ``T`` symmetric in its two ends.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numba as nb
import numpy as np
import torch
from torch import nn

from autopath_data.solvers.neural.config import NetworkConfig

# Sharpness of the smooth max/min of the two ends' features (per feature unit): their gap
# from the true max/min is at most log(2) / 10 ~ 0.07, and the gradients stay smooth.
SMOOTH_BETA = 10.0


# A grid encoding's initial features: uniform in +-GRID_INIT (instant-NGP's 1e-4).
GRID_INIT = 1e-4


def grid_resolutions(cfg: NetworkConfig) -> list[int]:
    """Cells per unit-box side of each grid level: geometric from ``grid_min`` to
    ``grid_max``."""
    n = cfg.grid_levels
    if n == 1:
        return [cfg.grid_max]
    ratio = (cfg.grid_max / cfg.grid_min) ** (1.0 / (n - 1))
    return [int(round(cfg.grid_min * ratio**k)) for k in range(n)]


class GridEncoding(nn.Module):
    """Multi-resolution dense feature grids over the unit box ``[0, 1]^2``: level ``k`` is a
    ``(R_k + 1)^2`` node table of ``F`` features, bilinear at the point. The interpolation is
    written with gathers (``index_select``), so ``grad_u`` of the features is twice
    differentiable in the tables (the Eikonal loss's double backward); points outside the box
    are clamped to its border cells (a linear extrapolation of the border cell)."""

    def __init__(self, cfg: NetworkConfig, gen: torch.Generator) -> None:
        super().__init__()
        self.res = grid_resolutions(cfg)
        self.features = cfg.grid_features
        self.tables = nn.ParameterList(
            nn.Parameter(
                (torch.rand((r + 1) ** 2, cfg.grid_features, generator=gen) * 2 - 1) * GRID_INIT
            )
            for r in self.res
        )

    @property
    def dim(self) -> int:
        return len(self.res) * self.features

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        """Features ``[B, levels * F]`` at unit-box points ``u`` ``[B, 2]``."""
        out = []
        for r, table in zip(self.res, self.tables, strict=True):
            x = u * r
            i0 = torch.floor(x.detach()).clamp(0, r - 1)
            t = x - i0  # in [0, 1] inside the box; its gradient is r per unit
            i0 = i0.long()
            base = i0[:, 1] * (r + 1) + i0[:, 0]
            idx = torch.stack([base, base + 1, base + r + 1, base + r + 2], 0).reshape(-1)
            v = table.index_select(0, idx).reshape(4, len(u), -1)
            tx, ty = t[:, :1], t[:, 1:]
            bottom = v[0] + tx * (v[1] - v[0])
            top = v[2] + tx * (v[3] - v[2])
            out.append(bottom + ty * (top - bottom))
        return torch.cat(out, -1)


class TimeFieldNet(nn.Module):
    """Symmetric travel-time field over pairs of unit-box points ``[B, 2]``."""

    def __init__(self, cfg: NetworkConfig, seed: int) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(seed)
        self.encoding = cfg.encoding
        self.grid_lr_factor = cfg.grid_lr_factor
        if cfg.encoding == "grid":
            self.grid = GridEncoding(cfg, gen)
            enc_dim = self.grid.dim
        else:
            # Fixed (not trained) Fourier basis, B ~ scale * N(0, 1): P-NTFields.
            basis = cfg.fourier_scale * torch.randn(2, cfg.frequencies, generator=gen)
            self.register_buffer("B", basis)
            enc_dim = 2 * cfg.frequencies
        act = {"elu": nn.ELU, "silu": nn.SiLU}[cfg.activation]
        width = cfg.width
        dims = [2 + enc_dim] + [width] * cfg.layers
        enc: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            enc += [nn.Linear(a, b), act()]
        self.encoder = nn.Sequential(*enc)
        self.head = nn.Sequential(nn.Linear(2 * width, width), act(), nn.Linear(width, 1))
        self.beta = SMOOTH_BETA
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

    def param_groups(self, weight_decay: float) -> list[dict]:
        """AdamW's groups: the grid tables (if any) at ``grid_lr_factor`` x the lr and no
        weight decay, the rest at the lr with ``weight_decay``; ``lr_factor`` per group."""
        grid = list(self.grid.parameters()) if self.encoding == "grid" else []
        ids = {id(p) for p in grid}
        rest = [p for p in self.parameters() if id(p) not in ids]
        groups = [{"params": rest, "weight_decay": weight_decay, "lr_factor": 1.0}]
        if grid:
            groups.append({"params": grid, "weight_decay": 0.0, "lr_factor": self.grid_lr_factor})
        return groups

    def encode(self, u: torch.Tensor) -> torch.Tensor:
        if self.encoding == "grid":
            return self.encoder(torch.cat([u - 0.5, self.grid(u)], -1))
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
        return dist(us, ug) / self.tau(us, ug)


def _time_grad(model: TimeFieldNet, us: torch.Tensor, ug: torch.Tensor):
    def total(a: torch.Tensor, b: torch.Tensor):
        t = model.time(a, b)
        return t.sum(), t

    (gs, gg), (_, t) = torch.func.grad_and_value(total, argnums=(0, 1), has_aux=True)(us, ug)
    return t, gs, gg


class LazyCompile:
    """``torch.compile(fn, dynamic=True)``, built on first use and shared by every caller in
    the process. After a compile or compiled call that fails (no C++ compiler, an
    unsupported device) it warns once and returns None from then on: the caller runs
    ``fn``'s eager equivalent."""

    def __init__(self, fn, what: str) -> None:
        self.fn = fn
        self.what = what
        self.compiled = None
        self.failed = False

    def __call__(self, *args):
        if self.failed:
            return None
        if self.compiled is None:
            self.compiled = torch.compile(self.fn, dynamic=True)
        try:
            return self.compiled(*args)
        except Exception as exc:  # noqa: BLE001 - any compiler failure: fall back to eager
            self.failed = True
            warnings.warn(f"torch.compile of {self.what} failed, running eagerly: {exc}",
                          RuntimeWarning, stacklevel=3)  # fmt: skip
            return None


TIME_GRAD = LazyCompile(_time_grad, "the time field")


def time_and_grad(
    model: TimeFieldNet, us: torch.Tensor, ug: torch.Tensor, compiled: bool = False
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(T [B], dT/dus [B, 2], dT/dug [B, 2])`` at the unit-box pairs ``us``, ``ug`` (the
    model's parameters frozen, as :class:`TrainedField` holds them). ``compiled``: through
    ``torch.compile`` (:data:`TIME_GRAD`: one graph per network shape and process, batch size
    dynamic; the first call compiles, ~10-30 s on one CPU core; then ~3x faster steps on CPU,
    docs/benchmarks.md); the same values up to float32 rounding, not bit for bit."""
    if compiled:
        got = TIME_GRAD(model, us, ug)
        if got is not None:
            return got
    xa = us.detach().clone().requires_grad_(True)
    xb = ug.detach().clone().requires_grad_(True)
    with torch.enable_grad():
        t = model.time(xa, xb)
        gs, gg = torch.autograd.grad(t.sum(), [xa, xb])
    return t.detach(), gs, gg


def dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Euclidean distance of the rows of ``a`` and ``b`` ``[B, 2]``, smoothed at 0."""
    return torch.sqrt(((a - b) ** 2).sum(-1) + 1e-12)


def grid_lookup(grid: torch.Tensor, axy: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Bilinear lookup ``[B, C]`` of a node grid ``[1, C, ny, nx]`` at unit-box points ``u``
    ``[B, 2]``; ``axy`` ``[2]``: the unit -> grid_sample's [-1, 1] factors (border padding)."""
    g = torch.stack([u[:, 0] * axy[0] - 1.0, u[:, 1] * axy[1] - 1.0], -1)
    return nn.functional.grid_sample(
        grid, g[None, None], mode="bilinear", padding_mode="border", align_corners=True
    )[0, :, 0].T


@nb.njit(cache=True, fastmath=True)
def node_cell(ny: int, nx: int, px: float, py: float):
    """The bilinear cell of a ``[ny, nx]`` node grid at node coordinates ``px, py`` as
    grid_sample (border padding, align_corners=True) takes it: ``(ix, iy, fx, fy, inx,
    iny)``, the lower node, the fractions, and 1.0 / 0.0 where the coordinate is strictly
    inside / clamped to the border (where the lookup's derivative is zero). For the numba
    kernels of the descent and the relaxation."""
    inx = 1.0 if 0.0 < px < nx - 1 else 0.0
    iny = 1.0 if 0.0 < py < ny - 1 else 0.0
    px = min(max(px, 0.0), nx - 1.0)
    py = min(max(py, 0.0), ny - 1.0)
    ix = min(int(math.floor(px)), nx - 2)
    iy = min(int(math.floor(py)), ny - 2)
    return ix, iy, px - ix, py - iy, inx, iny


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
        self.axy = torch.tensor([self.ax, self.ay], device=device)
        self.origin = origin

    def __call__(self, u: torch.Tensor) -> torch.Tensor:
        out = grid_lookup(self.grid, self.axy, u)
        return out[:, 0] if self.channels == 0 else out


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


@dataclass
class TrainedField:
    """A trained model for one world + footprint, with its unit-box frame: ``lo`` (m) the
    world's lower-left corner and ``scale`` its longer side ``L`` (m); lookups on the SDF grid
    at unit-box points: ``clearance`` (SDF minus the circumscribed radius, unit),
    ``clearance_grad`` (``[B, 3]``: that clearance and its gradient), ``speed`` (the target
    speed, 1 in free space); ``box_lo`` / ``box_hi``: unit-box limits of the footprint's
    centre (the bounds shrunk by its radius). ``train_seconds`` / ``final_loss``: of its
    training (also when loaded from the cache, ``trained`` False)."""

    model: TimeFieldNet
    lo: np.ndarray
    scale: float
    clearance: GridSpeed
    speed: GridSpeed
    clearance_grad: GridSpeed
    train_seconds: float
    trained: bool
    final_loss: float
    box_lo: torch.Tensor
    box_hi: torch.Tensor

    @property
    def device(self) -> torch.device:
        return self.box_lo.device

    def to_unit(self, q: np.ndarray) -> np.ndarray:
        """World points ``[..., 2]`` (m) in the unit box (float64)."""
        return (q - self.lo) / self.scale

    def unit_tensor(self, q: np.ndarray) -> torch.Tensor:
        """World points ``[N, 2]`` (m) as unit-box float32 points on the field's device."""
        return torch.as_tensor(self.to_unit(q), dtype=torch.float32, device=self.device)

    def to_world(self, pu: np.ndarray, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """A unit-box path ``[M, 2]`` in metres, with the exact ``start`` and ``goal`` as ends."""
        p = pu * self.scale + self.lo
        p[0], p[-1] = start, goal
        return p
