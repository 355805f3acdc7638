"""Candidate paths: samples of the Stage I prior (decoded by the polar action manifold) and the
hand-crafted Bern-Samp baseline. Every path is returned in the robot frame (m), starting at
the robot.

Prior: one batched forward pass over the K canonical states gives (mu, log sigma) per goal;
goal k draws ``counts[k]`` latent samples ``a = tanh(mu + sigma eps)`` with a torch generator
(``GaussianPathPrior.sample``), the mean path is ``tanh(mu)`` (``mean_action``). Actions are
decoded in F_s by ``PolarActionSpace.path`` and rotated by ``R(psi_k)`` into the robot frame.

Bern-Samp (paper Sec. IV-C): in the nominal goal's frame the straight segment (0, 0) -> (rho, 0)
has order-n Bernstein coefficients ``c_j = (j rho / n, 0)``; the inner coefficients get
Gaussian perturbations correlated across indices by an RBF kernel, tangential standard
deviation ``tangent * rho`` and normal ``normal * rho``; the end points stay fixed.
"""

from __future__ import annotations

import numpy as np
import torch

from autopath_data.canonical.action import PolarActionSpace
from autopath_data.planner.bernstein import bernstein
from autopath_data.planner.config import BernSampConfig


def rotate(points: np.ndarray, angle) -> np.ndarray:
    """Points [..., M, 2] rotated by ``angle`` (rad; scalar or [...] broadcast per row)."""
    a = np.asarray(angle, dtype=np.float64)[..., None]
    c, s = np.cos(a), np.sin(a)
    x, y = points[..., 0], points[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], -1)


def prior_state(
    sdf: np.ndarray,
    rho: float,
    prev: np.ndarray | None,
    dim: int,
    device,
    goal_bearing: np.ndarray | None = None,
) -> dict:
    """The model's state dict for K canonical SDFs [K, ny, nx] (m), one goal range (m), an
    optional previous action [2n] (zeros when None) and, for a prior with a goal-direction
    input, the goals' bearings [K] (rad) in their canonical frames (0 when goal-aligned)."""
    k = sdf.shape[0]
    prev_t = torch.zeros((k, dim), dtype=torch.float32)
    if prev is not None:
        prev_t[:] = torch.as_tensor(np.asarray(prev, dtype=np.float32).reshape(1, dim))
    state = {
        "sdf": torch.from_numpy(np.ascontiguousarray(sdf, dtype=np.float32))[:, None].to(device),
        "rho": torch.full((k,), float(rho), dtype=torch.float32, device=device),
        "prev_action": prev_t.to(device),
    }
    if goal_bearing is not None:
        b = np.asarray(goal_bearing, dtype=np.float64).reshape(k)
        gd = np.stack([np.cos(b), np.sin(b)], -1).astype(np.float32)
        state["goal_direction"] = torch.from_numpy(gd).to(device)
    return state


@torch.inference_mode()
def sample_prior(
    model, state: dict, counts: np.ndarray, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """(a_norm [C, 2n], goal index [C]) with ``counts[k]`` samples of goal k (C = sum)."""
    counts = np.asarray(counts, dtype=np.int64)
    m = int(counts.max())
    dev = state["sdf"].device
    gen = torch.Generator(device=dev).manual_seed(int(seed))
    a = model.sample(state, m, generator=gen).float().cpu().numpy()  # [K, m, 2n]
    keep = np.arange(m)[None] < counts[:, None]
    goal = np.broadcast_to(np.arange(len(counts))[:, None], keep.shape)
    return a[keep].astype(np.float64), goal[keep].copy()


@torch.inference_mode()
def mean_prior(model, state: dict) -> np.ndarray:
    """tanh(mu) [K, 2n] of each state."""
    return model.mean_action(state).float().cpu().numpy().astype(np.float64)


def decode_paths(
    space: PolarActionSpace, a_norm: np.ndarray, psi: np.ndarray, count: int
) -> np.ndarray:
    """Robot-frame paths [C, count, 2] (m) of actions [C, 2n] in the frames of goal directions
    ``psi`` [C] (rad). ``space.path`` as one broadcast matrix product (its einsum is ~20x
    slower on 110 paths)."""
    return rotate(np.matmul(space.weights(count), space.decode(a_norm)), psi)


def bern_samp_paths(
    rho: float,
    psi: float,
    count: int,
    samples: int,
    order: int,
    config: BernSampConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Bern-Samp candidate paths [samples, count, 2] (robot frame, m) towards the nominal goal
    at range ``rho`` and direction ``psi``."""
    n = int(order)
    j = np.arange(n + 1)
    inner = j[1:-1]
    d = inner[:, None] - inner[None]
    cov = np.exp(-0.5 * (d / config.length_scale) ** 2)
    chol = np.linalg.cholesky(cov + 1e-9 * np.eye(len(inner)))
    z = rng.standard_normal((samples, 2, len(inner)))
    dev = z @ chol.T  # [S, 2, n - 1] correlated across indices
    coeff = np.zeros((samples, n + 1, 2))
    coeff[..., 0] = j * rho / n
    coeff[:, 1:-1, 0] += config.tangent * rho * dev[:, 0]
    coeff[:, 1:-1, 1] += config.normal * rho * dev[:, 1]
    basis = bernstein(n, np.linspace(0.0, 1.0, count))
    return rotate(np.matmul(basis, coeff), psi)
