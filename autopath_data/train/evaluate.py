"""Evaluate a Stage I prior on held-out worlds: NLL and geometric checks in the canonical frame.

For every held-out pair the paths are checked against the pair's own stored canonical SDF
(decoded, metres), bilinearly sampled along the path: a path *collides* when the SDF falls
below ``collision_margin`` (m) at any path point inside the SDF window (points outside the
window are unknown and not counted). The margin is the robot's footprint (its circumscribed
radius, from the dataset metadata) unless set: the path is the robot centre's. The local goal
is at (rho, 0) in the canonical frame.
Reported beside each other: the prior's mean path (tanh(mu)), the best of M sampled paths
(collision-free if any sample is; among those, the one closest to the goal), the stored expert
action decoded the same way (a data sanity check) and the straight segment (0, 0) -> (rho, 0).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Subset

from autopath_data.config import build, check, check_settings, setting
from autopath_data.errors import ConfigError
from autopath_data.train.model import GaussianPathPrior
from autopath_data.train.stage1 import (
    eval_loader,
    marginal_gaussian_nll,
    state_of,
    validation_nll,
)
from autopath_data.worlds.footprint import Footprint


@dataclass(frozen=True)
class SdfWindow:
    """The canonical SDF grid: ``shape`` (ny, nx) cells tiling x in ``x`` and y in ``y`` (m);
    a value belongs to its cell centre and arrays are [ny, nx] (row = y)."""

    x: tuple[float, float] = (0.0, 4.2)
    y: tuple[float, float] = (-2.1, 2.1)
    shape: tuple[int, int] = (105, 105)

    def __post_init__(self) -> None:
        check(self.x[1] > self.x[0], "window.x", f"needs x1 > x0, got {self.x}")
        check(self.y[1] > self.y[0], "window.y", f"needs y1 > y0, got {self.y}")
        check(min(self.shape) >= 2, "window.shape", f"needs >= 2 cells a side, got {self.shape}")

    @classmethod
    def from_metadata(cls, meta: Mapping[str, Any]) -> SdfWindow:
        g = (meta.get("canonical") or {}).get("grid") or {}
        d = cls()
        return cls(tuple(g.get("x", d.x)), tuple(g.get("y", d.y)), tuple(g.get("shape", d.shape)))

    def sample(self, sdf: torch.Tensor, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Bilinear SDF at ``points`` [B, K, 2] (m) from ``sdf`` [B, 1, ny, nx]:
        (values [B, K], inside [B, K] bool)."""
        ny, nx = self.shape
        hx = (self.x[1] - self.x[0]) / nx
        hy = (self.y[1] - self.y[0]) / ny
        # Pixel coordinates of cell centres run 0 .. n-1; map them to [-1, 1] (align_corners).
        col = (points[..., 0] - self.x[0]) / hx - 0.5
        row = (points[..., 1] - self.y[0]) / hy - 0.5
        inside = (col >= -0.5) & (col <= nx - 0.5) & (row >= -0.5) & (row <= ny - 0.5)
        grid = torch.stack([col / (nx - 1) * 2 - 1, row / (ny - 1) * 2 - 1], dim=-1)
        v = F.grid_sample(
            sdf.float(),
            grid.unsqueeze(1).float(),
            mode="bilinear",
            padding_mode="border",
            align_corners=True,
        )
        return v[:, 0, 0], inside


@dataclass(frozen=True)
class EvalConfig:
    """``collision_margin`` (m): a path point collides when SDF < margin (None: the dataset's
    footprint, its circumscribed radius); ``samples``: M; ``path_points``: points per decoded
    path; ``max_pairs``: held-out pairs checked (0: all)."""

    collision_margin: float | None = setting(None, ge=-10, le=10, unit="m")
    samples: int = setting(16, ge=1, le=10**4)
    path_points: int = setting(64, ge=2, le=10**4)
    max_pairs: int = setting(2000, ge=0, le=10**7)
    batch_size: int = setting(256, ge=1, le=2**20)
    seed: int = setting(0, ge=0, lt=2**63)
    use_prev_action: bool = False

    def __post_init__(self) -> None:
        check_settings(self)


def footprint_radius(metadata: Mapping[str, Any]) -> float:
    """The dataset's robot footprint (metadata ``footprint``): its circumscribed radius (m)."""
    fp = metadata.get("footprint")
    if not isinstance(fp, Mapping):
        raise ConfigError("footprint", "the dataset metadata names no footprint")
    return float(build(Footprint, dict(fp), field="footprint").circumscribed_radius)


def straight_paths(rho: torch.Tensor, count: int) -> torch.Tensor:
    """The segment (0, 0) -> (rho, 0) in the canonical frame: [B, count, 2] (m)."""
    t = torch.linspace(0.0, 1.0, count, device=rho.device, dtype=torch.float32)
    x = rho.float().reshape(-1, 1) * t
    return torch.stack([x, torch.zeros_like(x)], dim=-1)


def path_checks(
    window: SdfWindow, sdf: torch.Tensor, paths: torch.Tensor, rho: torch.Tensor, margin: float
) -> dict[str, torch.Tensor]:
    """Per path ([B, K, 2] or [B, M, K, 2]): ``collide`` (bool), ``min_sdf`` (m, inside the
    window; +inf when none inside), ``end_error`` (m, |end - (rho, 0)|), ``outside`` (fraction
    of points outside the window)."""
    shape = paths.shape[:-2]
    b, k = paths.shape[0], paths.shape[-2]
    flat = paths.reshape(b, -1, 2)
    v, inside = window.sample(sdf, flat)
    v = torch.where(inside, v, torch.full_like(v, math.inf)).reshape(*shape, k)
    inside = inside.reshape(*shape, k)
    min_sdf = v.min(-1).values
    goal = torch.zeros(*shape, 2, device=paths.device)
    goal[..., 0] = rho.float().reshape(b, *([1] * (len(shape) - 1)))
    return {
        "collide": min_sdf < margin,
        "min_sdf": min_sdf,
        "end_error": torch.linalg.norm(paths[..., -1, :] - goal, dim=-1),
        "outside": 1.0 - inside.float().mean(-1),
    }


@torch.no_grad()
def evaluate_prior(
    model: GaussianPathPrior,
    val,
    window: SdfWindow | None = None,
    cfg: EvalConfig | None = None,
    device: str | torch.device = "cpu",
    train=None,
    footprint_radius: float | None = None,
) -> dict[str, Any]:
    """Validation NLL and geometric checks on ``val`` (a pair dataset); ``train`` adds the
    marginal-Gaussian NLL baseline. ``footprint_radius`` (m): the dataset's robot (see
    ``footprint_radius``), the collision margin unless ``cfg`` sets one. Returns a flat dict of
    floats (rates in [0, 1], m)."""
    cfg = cfg or EvalConfig()
    if cfg.collision_margin is None and footprint_radius is None:
        raise ConfigError(
            "eval.collision_margin", "not set and no footprint given (pass footprint_radius)"
        )
    margin = float(cfg.collision_margin if cfg.collision_margin is not None else footprint_radius)
    window = window or SdfWindow()
    device = torch.device(device)
    model = model.to(device).eval()
    loader = eval_loader(val, cfg.batch_size)
    report: dict[str, Any] = {}
    nll = validation_nll(model, loader, device, cfg.use_prev_action)
    report["val_nll"] = nll["nll"]
    report["val_nll_z"] = nll["nll_z"]
    if train is not None:
        c = model.config
        report["marginal_nll"] = marginal_gaussian_nll(train, val, (c.log_std_min, c.log_std_max))[
            "nll"
        ]
    gen = torch.Generator(device=device)
    gen.manual_seed(cfg.seed)
    geo = val
    if cfg.max_pairs and len(val) > cfg.max_pairs:  # a seeded subset spread over all worlds
        pick = np.random.default_rng(cfg.seed).permutation(len(val))[: cfg.max_pairs]
        geo = Subset(val, np.sort(pick).tolist())
    acc: dict[str, float] = {}
    n = 0
    m, kp = cfg.samples, cfg.path_points
    for batch in eval_loader(geo, cfg.batch_size):
        state = state_of(batch, device, cfg.use_prev_action)
        sdf, rho = state["sdf"], state["rho"]
        b = rho.shape[0]
        checks = {
            "mean": path_checks(
                window, sdf, model.decode(model.mean_action(state), kp), rho, margin
            ),
            "straight": path_checks(window, sdf, straight_paths(rho, kp), rho, margin),
            "expert": path_checks(
                window,
                sdf,
                model.decode(batch["action"].to(device).float(), kp),
                rho,
                margin,
            ),
        }
        samp = model.sample(state, m, generator=gen)  # [B, M, 2n]
        sc = path_checks(window, sdf, model.decode(samp, kp), rho, margin)
        free = ~sc["collide"]
        any_free = free.any(-1)
        err = torch.where(free, sc["end_error"], torch.full_like(sc["end_error"], math.inf))
        best_err = torch.where(any_free, err.min(-1).values, sc["end_error"].min(-1).values)
        rows = {
            "best_of_m_collision": (~any_free).float(),
            "best_of_m_end_error": best_err,
            "sample_collision": sc["collide"].float().mean(-1),
        }
        for name, c in checks.items():
            rows[f"{name}_collision"] = c["collide"].float()
            rows[f"{name}_end_error"] = c["end_error"]
            rows[f"{name}_min_sdf"] = c["min_sdf"].clamp(max=10.0)
            rows[f"{name}_outside"] = c["outside"]
        for k, v in rows.items():
            acc[k] = acc.get(k, 0.0) + float(v.double().sum())
        n += b
    report.update({k: v / max(n, 1) for k, v in acc.items()})
    report["pairs_checked"] = n
    report["samples"] = m
    report["collision_margin"] = margin
    report["mean_collision_free"] = 1.0 - report.get("mean_collision", 1.0)
    report["beats_straight"] = bool(
        report.get("mean_collision", 1.0) < report.get("straight_collision", 0.0)
    )
    return report


def format_report(report: Mapping[str, Any]) -> str:
    """A fixed-width table: one row per path kind (collision rate, end error, min SDF)."""
    lines = []
    if "val_nll" in report:
        line = f"validation NLL {report['val_nll']:.3f} nats/pair (a_norm space)"
        if "marginal_nll" in report:
            line += f"; marginal Gaussian {report['marginal_nll']:.3f}"
        lines.append(line)
    lines.append(
        f"{report.get('pairs_checked', 0)} held-out pairs, margin "
        f"{report.get('collision_margin', 0):.3f} m, M = {report.get('samples', 0)}"
    )
    lines.append(f"{'path':<12}{'collision':>10}{'end err m':>11}{'min sdf m':>11}{'outside':>9}")
    for name, label in (
        ("mean", "prior mean"),
        ("best_of_m", "best of M"),
        ("straight", "straight"),
        ("expert", "expert"),
    ):
        if f"{name}_collision" not in report:
            continue
        ms = report.get(f"{name}_min_sdf")
        out = report.get(f"{name}_outside")
        lines.append(
            f"{label:<12}{report[f'{name}_collision']:>10.3f}{report[f'{name}_end_error']:>11.3f}"
            + (f"{ms:>11.3f}" if ms is not None else f"{'-':>11}")
            + (f"{out:>9.3f}" if out is not None else f"{'-':>9}")
        )
    return "\n".join(lines)
