"""Bernstein polynomial trajectories: basis matrices, the least-squares seed fit.

A trajectory of order n over the horizon [0, T] is ``x(t) = sum_j c_j B_j,n(t / T)`` with
``B_j,n(u) = C(n, j) u^j (1 - u)^(n - j)``; one coefficient column per coordinate, so a 2D
trajectory is ``P @ c`` with ``c`` [n + 1, 2]. Derivatives use the exact identity
``B'_j,n = n (B_j-1,n-1 - B_j,n-1)`` (divided by T per time derivative), so ``Pdot @ c`` and
``Pddot @ c`` are the velocity (m/s) and acceleration (m/s^2). Properties used elsewhere:
``x(0) = c_0``, ``x(T) = c_n``.

Seeds (paper Eq. arc_time): a path's N points are re-parameterised by arc length and placed
at ``t_i = T s_i / S`` (S: the path's length, or the length of the part that is seeded,
``PlannerConfig.seed_timing``); with the points resampled evenly in arc length the times are
the fixed grid ``t_i = T i / (N - 1)``, so the least-squares fit is one constant matrix
``F = pinv(P)`` [n + 1, N] for every candidate (:class:`BernsteinBasis.fit`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from math import comb

import numpy as np


def bernstein(order: int, u: np.ndarray) -> np.ndarray:
    """Bernstein basis values [len(u), order + 1] at u in [0, 1] (order 0 is all ones)."""
    u = np.asarray(u, dtype=np.float64).reshape(-1, 1)
    j = np.arange(order + 1)
    binom = np.array([comb(order, k) for k in j], dtype=np.float64)
    return binom * u**j * (1.0 - u) ** (order - j)


def bernstein_matrices(
    order: int, times: np.ndarray, horizon: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P, Pdot, Pddot) [len(times), order + 1]: position, velocity and acceleration bases at
    ``times`` (s) of a trajectory over [0, ``horizon``] s."""
    n = int(order)
    u = np.asarray(times, dtype=np.float64) / float(horizon)
    p = bernstein(n, u)
    m = len(u)
    if n >= 1:
        b1 = bernstein(n - 1, u)
        d = np.zeros((m, n + 1))
        d[:, 1:] += b1
        d[:, :-1] -= b1
        d *= n / horizon
    else:
        d = np.zeros((m, 1))
    if n >= 2:
        b2 = bernstein(n - 2, u)
        dd = np.zeros((m, n + 1))
        dd[:, 2:] += b2
        dd[:, 1:-1] -= 2.0 * b2
        dd[:, :-2] += b2
        dd *= n * (n - 1) / horizon**2
    else:
        dd = np.zeros((m, n + 1))
    return p, d, dd


@dataclass(frozen=True)
class BernsteinBasis:
    """The order-``order`` basis on ``points`` evenly spaced times over [0, ``horizon``] s."""

    order: int = 10
    points: int = 50
    horizon: float = 4.0

    @cached_property
    def times(self) -> np.ndarray:
        """The time grid [points] (s)."""
        return np.linspace(0.0, self.horizon, self.points)

    @cached_property
    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P, Pdot, Pddot) [points, order + 1]."""
        return bernstein_matrices(self.order, self.times, self.horizon)

    @cached_property
    def fit_matrix(self) -> np.ndarray:
        """The least-squares fit F [order + 1, points]: coefficients = F @ samples."""
        return np.linalg.pinv(self.matrices[0])

    def fit(self, samples: np.ndarray) -> np.ndarray:
        """Least-squares coefficients [..., order + 1, d] of samples [..., points, d] taken at
        :attr:`times`."""
        s = np.asarray(samples, dtype=np.float64)
        return np.matmul(self.fit_matrix, s)  # broadcast over [...]; einsum is ~20x slower

    def evaluate(self, coeffs: np.ndarray, derivative: int = 0) -> np.ndarray:
        """Trajectory [..., points, d] (or its 1st / 2nd time derivative) of coeffs
        [..., order + 1, d]."""
        m = self.matrices[derivative]
        return np.matmul(m, np.asarray(coeffs, dtype=np.float64))


def resample_by_arclength(paths: np.ndarray, count: int,
                          reach: float | None = None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Polylines [C, M, 2] resampled at ``count`` points evenly spaced in arc length, over the
    whole path or, with ``reach`` (m), over its first ``min(reach, S)`` m.

    Returns (points [C, count, 2], lengths [C] m: S, or min(reach, S)). A path of zero length
    gives ``count`` copies of its first point. Vectorised: all rows are interpolated in one
    ``np.interp`` call on one global arc-length axis (each row offset past the previous one).
    """
    p = np.asarray(paths, dtype=np.float64)
    c, m, _ = p.shape
    seg = np.hypot(*np.moveaxis(np.diff(p, axis=1), -1, 0))  # [C, M - 1]
    s = np.concatenate([np.zeros((c, 1)), np.cumsum(seg, axis=1)], axis=1)  # [C, M]
    length = s[:, -1].copy()
    if reach is not None:
        length = np.minimum(length, float(reach))
    gap = float(s[:, -1].max(initial=0.0)) + 1.0
    off = np.arange(c)[:, None] * gap
    # A row with repeated points keeps a strictly increasing axis by a tiny ramp.
    xp = (s + off + np.arange(m)[None] * 1e-12).ravel()
    target = (np.linspace(0.0, 1.0, count)[None] * length[:, None] + off).ravel()
    target = target + np.repeat(np.linspace(0, (m - 1) * 1e-12, count)[None], c, 0).ravel()
    out = np.empty((c, count, 2))
    out[..., 0] = np.interp(target, xp, p[..., 0].ravel()).reshape(c, count)
    out[..., 1] = np.interp(target, xp, p[..., 1].ravel()).reshape(c, count)
    return out, length
