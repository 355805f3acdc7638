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

Encoding (:meth:`PolarActionSpace.encode`), batched over segments: the expert segment is
resampled at ``count`` points p_j evenly spaced in arc length; the start places P_i on the
segment at arc-length fraction i / n (so P_n is the segment's end); projected
Levenberg-Marquardt steps in the a_norm domain then minimise ``sum_j |C(t_j) - p_j|^2`` with
the fixed pairing ``t_j = n j / (count - 1)``. The spline's speed is not uniform in t, so that
pairing overstates the error on sharply turning segments: those still poorly fitted (paired
max > ``refit_max`` or mean > ``refit_mean``) get ``rounds`` rounds of parameter correction
(each p_j re-paired to its foot point on the decoded curve by Newton steps, end points pinned
to t = 0 and t = n, parameters kept non-decreasing) followed by LM steps on the
tangent-distance objective ``(n_j . e_j)^2 + (w_t t_j . e_j)^2`` (e_j = C(t_j) - p_j, n_j / t_j
the unit normal / tangent at the foot point, w_t = 0.5), which lets points slide along the
curve; the refit is kept only where it lowers the max distance. a_norm is kept in
[-1 + margin, 1 - margin] so ``z = atanh(a_norm)`` is finite.

Round-trip distance (:func:`round_trip_distances`, used by tests and the benchmark): the expert
polyline resampled at 128 points evenly in arc length, the decoded spline at 256 parameters;
d_e = each expert sample's distance to the decoded polyline, d_d = each decoded sample's
distance to the expert polyline; ``mean = (mean d_e + mean d_d) / 2``,
``max = max(max d_e, max d_d)`` (the discrete Hausdorff distance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from scipy.interpolate import CubicSpline

from autopath_data.config import check
from autopath_data.geometry import point_polyline_distance, segment_offset
from autopath_data.geometry import resample_polylines as resample_segments


@dataclass(frozen=True)
class PolarActionSpace:
    """n polar control points in the cone [theta_min, theta_max] (rad), radii up to r_max (m)."""

    n: int = 6
    r_max: float = 4.0
    theta_min: float = -math.pi / 2
    theta_max: float = math.pi / 2
    margin: float = 1e-4
    refit_max: float = 0.025
    refit_mean: float = 0.01

    def __post_init__(self) -> None:
        check(self.n >= 1, "n", f"must be >= 1, got {self.n}")
        check(self.r_max > 0, "r_max", f"must be > 0 m, got {self.r_max}")
        check(
            -math.pi <= self.theta_min < self.theta_max <= math.pi,
            "theta_max",
            f"need -pi <= theta_min < theta_max <= pi, got [{self.theta_min}, {self.theta_max}]",
        )
        check(0 < self.margin < 0.5, "margin", f"must be in (0, 0.5), got {self.margin}")
        check(self.refit_max > 0, "refit_max", f"must be > 0 m, got {self.refit_max}")
        check(self.refit_mean > 0, "refit_mean", f"must be > 0 m, got {self.refit_mean}")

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
        self,
        segments,
        count: int = 32,
        iterations: int = 6,
        return_residual: bool = False,
        rounds: int = 5,
    ):
        """a_norm [B, 2n] best reproducing expert segments in F_s that start at the origin.

        ``segments``: an array [B, M, 2] or a list of [M_i, 2] polylines (M_i >= 2);
        ``iterations`` LM steps with the fixed pairing, then ``rounds`` correction rounds for
        the poorly fitted ones (module docstring). With ``return_residual`` also returns
        (mean [B], max [B]) distances (m) and ``inside`` [B] (the start was inside the
        manifold, see :meth:`from_points`). The distances are those of the expert samples to
        their paired decoded points (an upper bound on both directions at the samples); for
        refitted segments the max also covers 2 ``count`` decoded samples against the expert
        polyline, since re-pairing leaves the curve between foot points unchecked.
        """
        target = resample_segments(segments, count)
        start = resample_segments(segments, self.n + 1)[:, 1:]
        a, inside = self.from_points(start)
        a = self.refine(a, target, iterations)
        d = np.linalg.norm(self.path(a, count) - target, axis=-1)
        mean, mx = d.mean(-1), d.max(-1)
        poor = np.nonzero((mx > self.refit_max) | (mean > self.refit_mean))[0]
        if rounds > 0 and len(poor):
            a_p, mean_p, max_p = self._refit(a[poor], target[poor], rounds)
            better = max_p < mx[poor]
            sel = poor[better]
            a[sel], mean[sel], mx[sel] = a_p[better], mean_p[better], max_p[better]
        if not return_residual:
            return a
        return a, mean, mx, inside

    def _refit(self, a: np.ndarray, target: np.ndarray, rounds: int):
        """Parameter correction + tangent-distance LM on a subset: (a, mean, max) (m)."""
        n = self.n
        count = target.shape[1]
        t = np.tile(np.linspace(0.0, n, count), (len(a), 1))
        lam = np.full(len(a), 1e-3)
        for _ in range(rounds):
            t = self._project(a, target, t)
            a, lam = self._tdm_steps(a, target, t, lam, steps=2, w_t=0.5)
        t = self._project(a, target, t)
        d = np.linalg.norm(_curve(n, self.decode(a), t)[0] - target, axis=-1)
        # The curve between foot points is unchecked by d: decoded samples at 2 count
        # parameters against the expert polyline's pieces near their foot-point index.
        tau = np.linspace(0.0, n, 2 * count)
        dense = np.matmul(self.weights(2 * count), self.decode(a))  # [B, 2 count, 2]
        j = np.empty((len(a), len(tau)), np.int64)
        for b in range(len(a)):
            j[b] = np.searchsorted(t[b], tau)
        back = np.full(j.shape, np.inf)
        rows = np.arange(len(a))[:, None]
        for off in (-2, -1, 0, 1):
            k = np.clip(j + off, 0, count - 2)
            e = segment_offset(dense, target[rows, k], target[rows, k + 1])
            back = np.minimum(back, e[..., 0] ** 2 + e[..., 1] ** 2)
        return a, d.mean(-1), np.maximum(d.max(-1), np.sqrt(back.max(-1)))

    def _project(self, a: np.ndarray, target: np.ndarray, t: np.ndarray, newton: int = 2):
        """Foot-point parameters [B, M] of target on the decoded curves (ends pinned)."""
        n = self.n
        ctrl = self.decode(a)
        for _ in range(newton):
            c, d1, d2 = _curve(n, ctrl, t)
            e = c - target
            f = (e * d1).sum(-1)
            speed2 = (d1**2).sum(-1)
            den = speed2 + (e * d2).sum(-1)
            den = np.where(den > 1e-9, den, speed2 + 1e-9)
            t = np.clip(t - f / den, 0.0, n)
            t[:, 0], t[:, -1] = 0.0, n
            t = np.maximum.accumulate(t, 1)
        return t

    def _tdm_steps(self, a, target, t, lam, steps: int, w_t: float):
        """LM on the tangent-distance objective at fixed foot points t (batched)."""
        n = self.n
        b, m = t.shape
        w = _basis(n, t)  # [B, M, n]
        d1 = _curve(n, self.decode(a), t)[1]
        tan = d1 / np.maximum(np.linalg.norm(d1, axis=-1, keepdims=True), 1e-12)
        rot = np.stack([np.stack([-tan[..., 1], tan[..., 0]], -1), w_t * tan], -2)  # [B,M,2,2]
        wf = np.concatenate([w, w], -1)

        def residual(a_):
            e = np.matmul(w, self.decode(a_)) - target
            return np.matmul(rot, e[..., None])[..., 0]  # [B, M, 2]

        res = residual(a)
        cost = (res**2).sum((1, 2))
        for _ in range(steps):
            dp = self._dpoint(a)  # [B, 2n, 2]
            jac = (np.matmul(rot, dp.transpose(0, 2, 1)[:, None]) * wf[:, :, None, :]).reshape(
                b, 2 * m, 2 * n
            )
            jtj = np.matmul(jac.transpose(0, 2, 1), jac)
            g = np.matmul(jac.transpose(0, 2, 1), res.reshape(b, 2 * m, 1))[..., 0]
            a, res, cost, lam = self._lm_step(a, res, cost, lam, jtj, g, residual)
        return a, lam

    def _lm_step(self, a, res, cost, lam, jtj, g, residual):
        """One projected Levenberg-Marquardt step, batched over B: damp J^T J [B, 2n, 2n] by
        ``lam`` [B] (Marquardt scaling), step against the gradient J^T r ``g`` [B, 2n], clip into
        the manifold, keep the step where the residual (``residual(a) -> [B, M, 2]``; ``res``,
        ``cost`` its current value and squared sum) falls (then lam x 0.3, else x 4).
        Returns (a, res, cost, lam)."""
        lim = 1.0 - self.margin
        diag = np.diagonal(jtj, axis1=1, axis2=2)
        lhs = jtj + (lam[:, None] * (diag + 1e-6))[..., None] * np.eye(self.dim)
        cand = np.clip(a + np.linalg.solve(lhs, -g[..., None])[..., 0], -lim, lim)
        res_c = residual(cand)
        cost_c = (res_c**2).sum((1, 2))
        ok = cost_c < cost
        a = np.where(ok[:, None], cand, a)
        res = np.where(ok[:, None, None], res_c, res)
        cost = np.where(ok, cost_c, cost)
        lam = np.where(ok, lam * 0.3, lam * 4.0)
        return a, res, cost, lam

    def _dpoint(self, a: np.ndarray) -> np.ndarray:
        """dP_i / da_k [B, 2n, 2] for k over (r_1..r_n, theta_1..theta_n)."""
        r, th = self.polar(a)
        c, s = np.cos(th), np.sin(th)
        half_th = 0.5 * (self.theta_max - self.theta_min)
        return np.concatenate(
            [
                np.stack([c, s], -1) * (0.5 * self.r_bounds)[:, None],
                np.stack([-s, c], -1) * (r * half_th)[..., None],
            ],
            1,
        )

    def refine(self, a: np.ndarray, target: np.ndarray, iterations: int = 10) -> np.ndarray:
        """Projected Levenberg-Marquardt on ``|W P(a) - target|^2``, batched (a [B, 2n])."""
        count = target.shape[1]
        w = self.weights(count)
        a = self.clip(np.asarray(a, dtype=np.float64).copy())
        if len(a) == 0 or iterations == 0:
            return a
        gram = w.T @ w  # J^T J = (W^T W per block) * (dP_k . dP_l): no [B, count, 2n] Jacobian
        gram2 = np.tile(gram, (2, 2))

        def residual(a_):
            return np.matmul(w, self.decode(a_)) - target  # [B, count, 2]

        res = residual(a)
        cost = (res**2).sum((1, 2))
        lam = np.full(len(a), 1e-3)
        for _ in range(iterations):
            dp = self._dpoint(a)  # [B, 2n, 2]: dP_i / da_k for k over (r_i, theta_i)
            jtj = gram2 * np.matmul(dp, dp.transpose(0, 2, 1))
            wtr = np.matmul(w.T, res)  # [B, n, 2]
            g = (dp * np.concatenate([wtr, wtr], 1)).sum(-1)
            a, res, cost, lam = self._lm_step(a, res, cost, lam, jtj, g, residual)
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


@lru_cache(maxsize=16)
def _coefficients(n: int) -> np.ndarray:
    # Per-interval cubic coefficients [4, n, n] of the natural spline's basis (origin dropped).
    t = np.arange(n + 1, dtype=np.float64)
    return CubicSpline(t, np.eye(n + 1), bc_type="natural").c[:, :, 1:].copy()


def _basis(n: int, t: np.ndarray) -> np.ndarray:
    """Decoder weights [..., n] at parameters t [...] in [0, n]: C(t) = W(t) @ P."""
    c = _coefficients(n).transpose(1, 2, 0)  # [interval, n, 4]
    k = np.clip(np.floor(t).astype(np.int64), 0, n - 1)
    u = (t - k)[..., None]
    powers = np.stack([u**3, u**2, u, np.ones_like(u)], -1)  # [..., 1, 4]
    return (c[k] * powers).sum(-1)


def _curve(n: int, ctrl: np.ndarray, t: np.ndarray):
    """Points, 1st and 2nd t-derivatives [B, M, 2] of ctrl [B, n, 2] at parameters t [B, M]."""
    q = np.matmul(_coefficients(n).reshape(4 * n, n), ctrl).reshape(len(ctrl), 4, n, 2)
    k = np.clip(np.floor(t).astype(np.int64), 0, n - 1)
    u = (t - k)[..., None]
    rows = np.arange(len(ctrl))[:, None]
    c0, c1, c2, c3 = (q[rows, m, k] for m in range(4))  # per-interval cubic coefficients
    pt = ((c0 * u + c1) * u + c2) * u + c3
    return pt, (3.0 * c0 * u + 2.0 * c1) * u + c2, 6.0 * c0 * u + 2.0 * c1


def round_trip_distances(
    space: PolarActionSpace, a_norm: np.ndarray, segments
) -> tuple[np.ndarray, np.ndarray]:
    """(mean [B], max [B]) symmetric distances (m) of decode(a_norm) to expert segments.

    Expert polylines resampled at 128 points evenly in arc length, decoded splines at 256
    parameters; d_e = expert samples to the decoded polyline, d_d = decoded samples to the
    expert polyline; mean = (mean d_e + mean d_d) / 2, max = max(max d_e, max d_d).
    """
    exp = resample_segments(segments, 128)
    dec = space.path(np.asarray(a_norm, dtype=np.float64).reshape(len(exp), -1), 256)
    d_e, d_d = point_polyline_distance(exp, dec), point_polyline_distance(dec, exp)
    return 0.5 * (d_e.mean(-1) + d_d.mean(-1)), np.maximum(d_e.max(-1), d_d.max(-1))
