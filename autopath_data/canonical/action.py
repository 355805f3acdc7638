"""The geometry-aware polar action manifold and its spline decoder (frame F_s, metres).

``a_norm`` (layout ``[r_1..r_n, theta_1..theta_n]``, each in [-1, 1]) maps to control points
``r_i = r_i_max (a + 1) / 2`` with ``r_i_max = i r_max / (n + 1)`` and
``theta_i = theta_min + (theta_max - theta_min)(a + 1) / 2``, ``P_i = r_i (cos, sin)(theta_i)``.

Spline: a *natural* cubic spline (zero second derivative at both ends) through
``P_0 = (0, 0), P_1, .., P_n`` with the *uniform* parameter ``t_i = i``, sampled at ``count``
parameters evenly spaced in [0, n]. Uniform knots match the manifold, whose control points are
radially ordered at roughly equal spacing, and make the decoder one constant linear map
``path = W[count, n] @ P`` (the origin's column drops out): the numpy and torch decoders
share ``W`` and are exact, differentiable and batched.

Encoding: the expert segment is resampled at ``count`` points evenly spaced in arc length
(point j pairs with parameter ``t_j``); the start places P_i on the segment at arc-length
fraction i / n (so P_n is the segment's end), then projected Levenberg-Marquardt steps in
the a_norm domain minimise the squared distances between paired points, batched over all
segments. a_norm is kept in [-1 + margin, 1 - margin] so ``z = atanh(a_norm)`` is finite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.interpolate import CubicSpline

from autopath_data.config import check


@dataclass(frozen=True)
class PolarActionSpace:
    """n polar control points in the cone [theta_min, theta_max] (rad), radii up to r_max (m)."""

    n: int = 6
    r_max: float = 4.0
    theta_min: float = -math.pi / 2
    theta_max: float = math.pi / 2
    margin: float = 1e-4

    def __post_init__(self) -> None:
        check(self.n >= 1, "n", f"must be >= 1, got {self.n}")
        check(self.r_max > 0, "r_max", f"must be > 0 m, got {self.r_max}")
        check(
            -math.pi <= self.theta_min < self.theta_max <= math.pi,
            "theta_max",
            f"need -pi <= theta_min < theta_max <= pi, got [{self.theta_min}, {self.theta_max}]",
        )
        check(0 < self.margin < 0.5, "margin", f"must be in (0, 0.5), got {self.margin}")

    @property
    def dim(self) -> int:
        """Length of a_norm (2n)."""
        return 2 * self.n

    @property
    def reach(self) -> float:
        """The largest radius of the last control point, n / (n + 1) r_max (m)."""
        return self.n * self.r_max / (self.n + 1)

    @cached_property
    def r_bounds(self) -> np.ndarray:
        """r_i_max = i r_max / (n + 1), [n] (m)."""
        return np.arange(1, self.n + 1) * self.r_max / (self.n + 1)

    def weights(self, count: int) -> np.ndarray:
        """The decoder's linear map W [count, n] (float64): path = W @ control_points."""
        return _spline_weights(self.n, int(count))

    # ----------------------------------------------------------------- decode
    def polar(self, a_norm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(r [..., n] m, theta [..., n] rad) of a_norm [..., 2n]."""
        a = np.asarray(a_norm, dtype=np.float64)
        self._check_dim(a)
        r = self.r_bounds * 0.5 * (a[..., : self.n] + 1.0)
        th = self.theta_min + (self.theta_max - self.theta_min) * 0.5 * (a[..., self.n :] + 1.0)
        return r, th

    def decode(self, a_norm: np.ndarray) -> np.ndarray:
        """Control points [..., n, 2] in F_s (m) of a_norm [..., 2n]."""
        r, th = self.polar(a_norm)
        return np.stack([r * np.cos(th), r * np.sin(th)], -1)

    def path(self, a_norm: np.ndarray, count: int = 32) -> np.ndarray:
        """The decoded spline [..., count, 2] in F_s (m), from the origin to P_n."""
        return np.einsum("cn,...nd->...cd", self.weights(count), self.decode(a_norm))

    def path_torch(self, a_norm, count: int = 32):
        """torch twin of :meth:`path` (same math, differentiable, dtype/device of the input)."""
        import torch

        a = a_norm
        self._check_dim(a)
        rb = torch.as_tensor(self.r_bounds, dtype=a.dtype, device=a.device)
        r = rb * 0.5 * (a[..., : self.n] + 1.0)
        th = self.theta_min + (self.theta_max - self.theta_min) * 0.5 * (a[..., self.n :] + 1.0)
        pts = torch.stack([r * torch.cos(th), r * torch.sin(th)], -1)
        w = torch.as_tensor(self.weights(count), dtype=a.dtype, device=a.device)
        return torch.einsum("cn,...nd->...cd", w, pts)

    # ----------------------------------------------------------------- encode
    def from_points(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """a_norm [..., 2n] of control points [..., n, 2], clipped into the manifold.

        Also returns ``inside`` [...]: whether every point was inside the manifold (radius
        <= r_i_max and angle in the cone, to 1e-9) before clipping.
        """
        p = np.asarray(points, dtype=np.float64)
        r = np.hypot(p[..., 0], p[..., 1])
        th = np.arctan2(p[..., 1], p[..., 0])
        ar = 2.0 * r / self.r_bounds - 1.0
        at = 2.0 * (th - self.theta_min) / (self.theta_max - self.theta_min) - 1.0
        at = np.where(r > 1e-12, at, 0.0)
        a = np.concatenate([ar, at], -1)
        inside = np.all((a >= -1 - 1e-9) & (a <= 1 + 1e-9), -1)
        return self.clip(a), inside

    def clip(self, a_norm: np.ndarray) -> np.ndarray:
        """a_norm clipped to [-1 + margin, 1 - margin]."""
        lim = 1.0 - self.margin
        return np.clip(a_norm, -lim, lim)

    def encode(
        self, segments, count: int = 32, iterations: int = 10, return_residual: bool = False
    ):
        """a_norm [B, 2n] best reproducing expert segments in F_s that start at the origin.

        ``segments``: an array [B, M, 2] or a list of [M_i, 2] polylines (M_i >= 2). With
        ``return_residual`` also returns (mean [B], max [B]) distances (m) between the decoded
        and the expert points paired by parameter, and ``inside`` [B] (the start was inside
        the manifold, see :meth:`from_points`).
        """
        target = resample_segments(segments, count)
        start = resample_segments(segments, self.n + 1)[:, 1:]
        a, inside = self.from_points(start)
        a = self.refine(a, target, iterations)
        if not return_residual:
            return a
        d = np.linalg.norm(self.path(a, count) - target, axis=-1)
        return a, d.mean(-1), d.max(-1), inside

    def refine(self, a: np.ndarray, target: np.ndarray, iterations: int = 10) -> np.ndarray:
        """Projected Levenberg-Marquardt on ``|W P(a) - target|^2``, batched (a [B, 2n])."""
        n = self.n
        count = target.shape[1]
        w = self.weights(count)
        lim = 1.0 - self.margin
        a = self.clip(np.asarray(a, dtype=np.float64).copy())
        if len(a) == 0 or iterations == 0:
            return a
        half_rb = 0.5 * self.r_bounds
        half_th = 0.5 * (self.theta_max - self.theta_min)

        gram = w.T @ w  # J^T J = (W^T W per block) * (dP_k . dP_l): no [B, count, 2n] Jacobian
        gram2 = np.tile(gram, (2, 2))

        def residual(a_):
            return np.matmul(w, self.decode(a_)) - target  # [B, count, 2]

        res = residual(a)
        cost = (res**2).sum((1, 2))
        lam = np.full(len(a), 1e-3)
        eye = np.eye(2 * n)
        for _ in range(iterations):
            r, th = self.polar(a)
            c, s = np.cos(th), np.sin(th)
            dp = np.concatenate(
                [
                    np.stack([c, s], -1) * half_rb[:, None],
                    np.stack([-s, c], -1) * (r * half_th)[..., None],
                ],
                1,
            )  # [B, 2n, 2]: dP_i / da_k for k over (r_i, theta_i)
            jtj = gram2 * np.matmul(dp, dp.transpose(0, 2, 1))
            wtr = np.matmul(w.T, res)  # [B, n, 2]
            g = (dp * np.concatenate([wtr, wtr], 1)).sum(-1)
            diag = np.diagonal(jtj, axis1=1, axis2=2)
            lhs = jtj + (lam[:, None] * (diag + 1e-6))[..., None] * eye
            step = np.linalg.solve(lhs, -g[..., None])[..., 0]
            cand = np.clip(a + step, -lim, lim)
            res_c = residual(cand)
            cost_c = (res_c**2).sum((1, 2))
            ok = cost_c < cost
            a = np.where(ok[:, None], cand, a)
            res = np.where(ok[:, None, None], res_c, res)
            cost = np.where(ok, cost_c, cost)
            lam = np.where(ok, lam * 0.3, lam * 4.0)
        return a

    def _check_dim(self, a) -> None:
        if a.shape[-1] != self.dim:
            from autopath_data.errors import ConfigError

            raise ConfigError("a_norm", f"last axis must be 2n = {self.dim}, got {a.shape[-1]}")


def _spline_weights(n: int, count: int) -> np.ndarray:
    return _weights_cached(n, count).copy()


_WEIGHTS: dict[tuple[int, int], np.ndarray] = {}


def _weights_cached(n: int, count: int) -> np.ndarray:
    key = (n, count)
    if key not in _WEIGHTS:
        t = np.arange(n + 1, dtype=np.float64)
        spline = CubicSpline(t, np.eye(n + 1), bc_type="natural")
        _WEIGHTS[key] = spline(np.linspace(0.0, n, count))[:, 1:]
    return _WEIGHTS[key]


def resample_segments(segments, count: int) -> np.ndarray:
    """Resample polylines (array [B, M, 2] or list of [M_i, 2]) to [B, count, 2] by arc length."""
    if isinstance(segments, np.ndarray) and segments.ndim == 3:
        seg = segments.astype(np.float64, copy=False)
        d = np.linalg.norm(np.diff(seg, axis=1), axis=-1)
        s = np.concatenate([np.zeros((len(seg), 1)), np.cumsum(d, 1)], 1)
        total = s[:, -1:]
        t = np.linspace(0.0, 1.0, count)[None] * total  # [B, count]
        # Flattened interpolation: offset each row's arc length so rows never mix.
        off = np.cumsum(np.concatenate([[0.0], total[:-1, 0] + 1.0]))[:, None]
        sf, tf = (s + off).ravel(), (t + off).ravel()
        x = np.interp(tf, sf, seg[..., 0].ravel()).reshape(len(seg), count)
        y = np.interp(tf, sf, seg[..., 1].ravel()).reshape(len(seg), count)
        return np.stack([x, y], -1)
    out = np.empty((len(segments), count, 2))
    for k, seg in enumerate(segments):
        out[k] = resample_segments(np.asarray(seg, dtype=np.float64)[None], count)[0]
    return out
