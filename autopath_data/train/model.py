"""The Gaussian path prior pi_theta(a | s) of the paper (Stage I model).

A small CNN encodes the goal-aligned SDF (metres, [B, 1, 105, 105]); an MLP on the CNN
features concatenated with [rho (m), prev_action (a_norm, [2n])] (and, with
``PriorConfig.goal_direction``, the goal direction (cos, sin) in the canonical frame: the
non-goal-aligned ablation's goal input, ``samples/goal_direction``) gives the mean and the
log-std of a diagonal Gaussian over the latent ``z`` in R^2n; the action is
``a_norm = tanh(z)`` in (-1, 1)^2n, layout ``[r_1..r_n, theta_1..theta_n]``, decoded to a path
in the canonical frame by :class:`autopath_data.canonical.PolarActionSpace`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from autopath_data.config import check, check_settings, setting

LOG_2 = math.log(2.0)
LOG_2PI = math.log(2.0 * math.pi)
#: float32 a_norm is clipped to +-(1 - ATANH_EPS) before atanh; atanh(1 - 1e-6) ~ 7.25.
ATANH_EPS = 1e-6


@dataclass(frozen=True)
class PriorConfig:
    """Architecture of :class:`GaussianPathPrior`.

    ``n``: control points (action dim 2n); ``grid``: SDF side in cells; ``channels``: conv
    widths, each conv has stride 2; ``features``: CNN feature size; ``hidden``: MLP width
    (``layers`` hidden layers); ``log_std_min/max``: log-std range (soft clamp);
    ``sdf_scale`` (m) and ``rho_scale`` (m): input normalisation divisors.
    ``goal_direction``: the state also holds ``goal_direction`` [B, 2] (cos, sin), fed to the
    MLP beside rho (the trainer sets it when the dataset stores that field).
    """

    n: int = setting(6, ge=1, le=64)
    grid: int = setting(105, ge=8, le=1024)
    channels: tuple[int, ...] = setting((8, 16, 32, 64), ge=1, le=2**16)
    features: int = setting(256, ge=1, le=2**16)
    hidden: int = setting(256, ge=1, le=2**16)
    layers: int = setting(2, ge=1, le=64)
    log_std_min: float = setting(-7.0, ge=-30, le=30)
    log_std_max: float = setting(2.0, ge=-30, le=30)
    sdf_scale: float = setting(1.0, gt=0, le=100, unit="m")
    rho_scale: float = setting(4.0, gt=0, le=100, unit="m")
    goal_direction: bool = False

    def __post_init__(self) -> None:
        check_settings(self)
        check(len(self.channels) >= 1, "channels", "needs at least one conv layer")
        check(
            self.log_std_min < self.log_std_max,
            "log_std_min",
            f"must be < log_std_max ({self.log_std_min} >= {self.log_std_max})",
        )

    @property
    def action_dim(self) -> int:
        return 2 * self.n


def tanh_log_det(z: torch.Tensor) -> torch.Tensor:
    """log |d tanh(z) / dz| = log(1 - tanh(z)^2), elementwise, stable for large |z|."""
    return 2.0 * (LOG_2 - z - F.softplus(-2.0 * z))


def safe_atanh(a_norm: torch.Tensor) -> torch.Tensor:
    """atanh of a_norm clipped inside (-1, 1)."""
    return torch.atanh(a_norm.clamp(-1.0 + ATANH_EPS, 1.0 - ATANH_EPS))


def gaussian_log_prob(z: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Diagonal Gaussian log-density of z, summed over the last dim."""
    u = (z - mean) * torch.exp(-log_std)
    return (-0.5 * u * u - log_std - 0.5 * LOG_2PI).sum(-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Entropy of the diagonal Gaussian over z (nats), summed over the last dim."""
    return (log_std + 0.5 * (1.0 + LOG_2PI)).sum(-1)


def tanh_gaussian_log_prob(
    a_norm: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor
) -> torch.Tensor:
    """log pi(a_norm) of a tanh-squashed diagonal Gaussian: log N(z) - sum log(1 - tanh^2 z)."""
    z = safe_atanh(a_norm)
    return gaussian_log_prob(z, mean, log_std) - tanh_log_det(z).sum(-1)


class SdfEncoder(nn.Module):
    """Strided conv stack over the SDF, then flatten -> linear -> ``features``."""

    def __init__(self, cfg: PriorConfig):
        super().__init__()
        convs: list[nn.Module] = []
        c_in, side = 1, cfg.grid
        for i, c in enumerate(cfg.channels):
            k = 5 if i == 0 else 3
            convs += [nn.Conv2d(c_in, c, k, stride=2, padding=k // 2), nn.SiLU()]
            c_in, side = c, (side + 2 * (k // 2) - k) // 2 + 1
        self.convs = nn.Sequential(*convs)
        # Flatten keeps where the obstacles are; global pooling would throw that away.
        self.fc = nn.Linear(c_in * side * side, cfg.features)

    def forward(self, sdf: torch.Tensor) -> torch.Tensor:
        return F.silu(self.fc(self.convs(sdf).flatten(1)))


class GaussianPathPrior(nn.Module):
    """pi_theta(a | s) = tanh_* N(mu(s), diag(sigma(s)^2)) over a_norm in (-1, 1)^2n.

    State: dict with ``sdf`` float32 [B, 1, H, W] (m), ``rho`` float32 [B] (m) and
    ``prev_action`` float32 [B, 2n] (a_norm); with ``config.goal_direction`` also
    ``goal_direction`` float32 [B, 2] (cos, sin of the goal's bearing in the canonical frame).
    """

    def __init__(self, config: PriorConfig | None = None, action_space=None):
        super().__init__()
        self.config = cfg = config or PriorConfig()
        self.encoder = SdfEncoder(cfg)
        extra = 2 if cfg.goal_direction else 0
        dims = [cfg.features + 1 + extra + cfg.action_dim] + [cfg.hidden] * cfg.layers
        mlp: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            mlp += [nn.Linear(a, b), nn.SiLU()]
        self.mlp = nn.Sequential(*mlp)
        self.head = nn.Linear(cfg.hidden, 2 * cfg.action_dim)
        # Start near the centre of the manifold with a broad but not saturating spread.
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)
        self._action_space = action_space

    # -- distribution ------------------------------------------------------------------
    def forward(self, state: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, log_std) of z, each [B, 2n]; log_std soft-clamped to the config range."""
        cfg = self.config
        sdf = state["sdf"]
        if sdf.dim() == 3:
            sdf = sdf.unsqueeze(1)
        feats = self.encoder(sdf / cfg.sdf_scale)
        rho = state["rho"].reshape(-1, 1).to(feats.dtype) / cfg.rho_scale
        prev = state["prev_action"].to(feats.dtype)
        parts = [feats, rho, prev]
        if cfg.goal_direction:
            parts.insert(2, state["goal_direction"].reshape(-1, 2).to(feats.dtype))
        out = self.head(self.mlp(torch.cat(parts, dim=-1)))
        mean, raw = out.float().chunk(2, dim=-1)
        return mean, self._squash_log_std(raw)

    def _squash_log_std(self, raw: torch.Tensor) -> torch.Tensor:
        # Smooth clamp into [log_std_min, log_std_max]: keeps a gradient near the bounds;
        # raw = 0 gives log_std = 0 (when 0 is inside the range).
        lo, hi = self.config.log_std_min, self.config.log_std_max
        mid, half = 0.5 * (hi + lo), 0.5 * (hi - lo)
        c = math.atanh(max(-0.999, min(0.999, -mid / half)))
        return mid + half * torch.tanh(raw / half + c)

    @torch.no_grad()
    def init_output(self, mean: torch.Tensor, log_std: torch.Tensor) -> None:
        """Set the head's bias so that a zero-weight head outputs (mean, log_std) [2n]: the
        prior starts at a given state-independent Gaussian (Stage I: the data's marginal)."""
        lo, hi = self.config.log_std_min, self.config.log_std_max
        mid, half = 0.5 * (hi + lo), 0.5 * (hi - lo)
        c = math.atanh(max(-0.999, min(0.999, -mid / half)))
        u = ((log_std.float().cpu() - mid) / half).clamp(-0.99, 0.99)
        raw = half * (torch.atanh(u) - c)
        bias = torch.cat([mean.float().cpu(), raw]).to(self.head.bias)
        self.head.bias.copy_(bias)

    def log_prob(self, state: dict[str, torch.Tensor], a_norm: torch.Tensor) -> torch.Tensor:
        """log pi(a_norm | s) [B], with the tanh change of variables (a-space density)."""
        mean, log_std = self(state)
        return tanh_gaussian_log_prob(a_norm.float(), mean, log_std)

    def log_prob_z(self, state: dict[str, torch.Tensor], z: torch.Tensor) -> torch.Tensor:
        """log N(z | mu(s), sigma(s)) [B], the latent-space density."""
        mean, log_std = self(state)
        return gaussian_log_prob(z.float(), mean, log_std)

    def entropy(self, state: dict[str, torch.Tensor]) -> torch.Tensor:
        """Gaussian entropy of z [B] (the documented proxy for the tanh-Gaussian's)."""
        return gaussian_entropy(self(state)[1])

    @torch.no_grad()
    def sample(
        self,
        state: dict[str, torch.Tensor],
        m: int,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """``m`` actions per state: a_norm [B, m, 2n]."""
        mean, log_std = self(state)
        eps = torch.randn(
            (mean.shape[0], m, mean.shape[1]),
            generator=generator,
            device=mean.device,
            dtype=mean.dtype,
        )
        return torch.tanh(mean.unsqueeze(1) + eps * log_std.exp().unsqueeze(1))

    @torch.no_grad()
    def mean_action(self, state: dict[str, torch.Tensor]) -> torch.Tensor:
        """tanh(mu(s)): a_norm [B, 2n]."""
        return torch.tanh(self(state)[0])

    # -- decoding ----------------------------------------------------------------------
    @property
    def action_space(self):
        if self._action_space is None:
            from autopath_data.canonical.action import PolarActionSpace

            self._action_space = PolarActionSpace(n=self.config.n)
        return self._action_space

    @action_space.setter
    def action_space(self, space) -> None:
        self._action_space = space

    def decode(self, a_norm: torch.Tensor, count: int = 64) -> torch.Tensor:
        """Paths [..., count, 2] (m, canonical frame) through ``PolarActionSpace.path_torch``."""
        return self.action_space.path_torch(a_norm, count)
