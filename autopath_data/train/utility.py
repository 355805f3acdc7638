"""The risk-sensitive trajectory utility U(s, tau) of Stage II (paper Sec. III-D2, Table
"Utility terms"), term by term, batched in numpy.

``U = u_succ + sum_j lambda_j u_j``, j in {safe, len, curv_var, len_var, temp}, every shaping
term squashed by ``phi(x; alpha, beta) = tanh(beta x / (alpha + eps))`` (x >= 0, eps = 1e-6):

- ``u_succ`` in {0, 1}: the executed path reaches the local goal (its end within
  ``goal_tol`` m of the goal in F_s) and the footprint swept along it in the world is
  collision-free and inside the bounds (decided by the caller, :mod:`contexts`, with the
  package's exact fcl check);
- ``u_safe = -phi(CVaR_eta[m_i])``, ``m_i = max(0, c_clr - D_t(q_i))``: D_t the signed
  distance (m) of the map inflated by the footprint (``SDF - inflation``), q_i points along
  tau evenly spaced in arc length, ``safe_spacing`` x the map resolution apart;
- ``u_len = -phi(delta_L)``, ``delta_L = max(L - rho, 0) / (max(rho, rho_min) + eps)``;
- ``u_curv_var = -phi(delta_kappa)``, ``delta_kappa = (1 / (N - 3)) sum_i |kappa_{i+1} -
  kappa_i|`` over the N - 2 discrete curvatures of the N shape points;
- ``u_len_var = -phi(delta_l)``, ``delta_l = ((1 / (N - 1)) sum_i |d_{i+1} - d_i|) /
  (mean(d) + eps)`` over the N - 1 segment lengths d_i of the shape points;
- ``u_temp = -phi(||a_t - a_{t-1}||_2)``.

Choices where the paper is silent (each is a :class:`UtilityConfig` value; docs/training.md
"Stage II" lists them beside the paper's words):

- u_safe's (alpha, beta, lambda) = (0.6, 1.0, 1.0): alpha = c_clr, so a CVaR margin of the
  whole clearance (the worst tenth of the path touching the inflated map) gives phi =
  tanh(1) = 0.76 and half of it tanh(0.5) = 0.46; with alpha = c_clr / 2 the term saturates
  (phi > 0.96) on most paths of the paper's dense worlds, whose gaps are narrower than
  2 (c_clr + radius) = 1.6 m. lambda 1 sits inside the paper's other weights (0.98-1.78).
- The shape points: N = ``shape_points`` = 32 points of the decoded spline at parameters evenly
  spaced in [0, n] (the decoder's own sampling, so ``u_len_var`` sees the spline's uneven
  speed; evenly spaced in arc length every d_i would be equal and the term void).
- The discrete curvature (``curvature = "menger"``): the signed Menger curvature
  ``kappa_i = 2 cross(q_i - q_{i-1}, q_{i+1} - q_i) / (|q_i - q_{i-1}| |q_{i+1} - q_i|
  |q_{i+1} - q_{i-1}|)`` (1/m), exactly 1/R for three points on a circle of radius R, signed
  so that a zig-zag's alternating turns count; ``"turning"``: the signed turning angle over the
  mean of the two adjacent segment lengths.
- ``delta_l``: the paper's 1 / (N - 1) normalisation is kept as written although there are
  N - 2 differences of the N - 1 segment lengths.
- L: the length of the decoded spline (512 samples evenly in the spline parameter).
- a_{t-1}: the state's previous action, in the normalised space a_norm (``temp_space =
  "normalised"``, the space the state carries) or the latent z = atanh(a_norm)
  (``"latent"``); without a previous action (the first trial of a route, a_{t-1} = 0 in the
  state) u_temp is 0 (``temp_without_previous = "skip"``) or scored against 0 (``"zero"``).
- CVaR_eta of the margins: the mean of their worst eta fraction, the boundary sample weighted
  fractionally (Rockafellar-Uryasev for equally weighted samples; :func:`cvar`).
- The inflation: the footprint's circumscribed radius (``inflation = None``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from autopath_data.config import check, check_range

TERMS = ("safe", "len", "curv_var", "len_var", "temp")


@dataclass(frozen=True)
class TermConfig:
    """One shaping term: squashing ``alpha`` (the statistic's unit), ``beta``, weight
    ``weight`` (the paper's lambda_j) and ``enabled`` (false: the ablation without it)."""

    alpha: float
    beta: float
    weight: float
    enabled: bool = True

    def __post_init__(self) -> None:
        check_range(self.alpha, "alpha", 0, 1e6)
        check_range(self.beta, "beta", 0, 1e6)
        check_range(self.weight, "weight", 0, 1e6)
        check(
            isinstance(self.enabled, bool),
            "enabled",
            f"must be true or false, got {self.enabled!r}",
        )


def _term(alpha: float, beta: float, weight: float):
    return field(default_factory=lambda: TermConfig(alpha, beta, weight))


@dataclass(frozen=True)
class UtilityConfig:
    """Every constant of U. Paper values: c_clr 0.6 m, eta 0.10, rho_min 0.8 m, eps 1e-6, and
    (alpha, beta, lambda) for len, curv_var, len_var, temp; the rest are documented choices
    (module docstring). Lengths in m."""

    safe: TermConfig = _term(0.6, 1.0, 1.0)
    len: TermConfig = _term(0.15, 0.74, 1.59)
    curv_var: TermConfig = _term(0.36, 0.56, 0.98)
    len_var: TermConfig = _term(0.0409, 0.96, 1.34)
    temp: TermConfig = _term(0.32, 0.82, 1.78)
    success_weight: float = 1.0
    eps: float = 1e-6
    c_clr: float = 0.6
    cvar_eta: float = 0.10
    rho_min: float = 0.8
    safe_spacing: float = 0.04  # x the map resolution (m)
    safe_sdf: Literal["map", "state"] = "map"
    inflation: float | None = None  # m; None: the footprint's circumscribed radius
    shape_points: int = 32
    length_points: int = 512
    curvature: Literal["menger", "turning"] = "menger"
    temp_space: Literal["normalised", "latent"] = "normalised"
    temp_without_previous: Literal["skip", "zero"] = "skip"
    goal_tol: float = 0.2

    def __post_init__(self) -> None:
        check_range(self.success_weight, "success_weight", 0, 1e6)
        check_range(self.eps, "eps", 0, 1, lo_open=True)
        check_range(self.c_clr, "c_clr", 0, 100, unit="m")
        check_range(self.cvar_eta, "cvar_eta", 0, 1, lo_open=True)
        check_range(self.rho_min, "rho_min", 0, 100, unit="m")
        check_range(self.safe_spacing, "safe_spacing", 1e-4, 100, lo_open=True)
        if self.inflation is not None:
            check_range(self.inflation, "inflation", 0, 10, unit="m")
        check_range(self.shape_points, "shape_points", 4, 10**4)
        check_range(self.length_points, "length_points", 2, 10**5)
        check_range(self.goal_tol, "goal_tol", 0, 10, lo_open=True, unit="m")
        for name, allowed in (
            ("safe_sdf", ("map", "state")),
            ("curvature", ("menger", "turning")),
            ("temp_space", ("normalised", "latent")),
            ("temp_without_previous", ("skip", "zero")),
        ):
            v = getattr(self, name)
            check(v in allowed, name, f"must be one of {list(allowed)}, got {v!r}")

    def term(self, name: str) -> TermConfig:
        check(name in TERMS, "term", f"unknown utility term {name!r} (known: {', '.join(TERMS)})")
        return getattr(self, name)

    @property
    def active(self) -> tuple[str, ...]:
        """The shaping terms that enter U (enabled, weight > 0)."""
        return tuple(t for t in TERMS if self.term(t).enabled and self.term(t).weight > 0)


# -- the pieces --------------------------------------------------------------------------
def phi(x, alpha: float, beta: float, eps: float = 1e-6) -> np.ndarray:
    """The squashing function tanh(beta x / (alpha + eps)) of a statistic x >= 0."""
    return np.tanh(beta * np.asarray(x, dtype=np.float64) / (alpha + eps))


def cvar(values, eta: float, mask=None) -> np.ndarray:
    """Upper-tail CVaR_eta [B] of each row of ``values`` [B, M] (or [M] -> scalar): the mean
    of the worst (largest) eta fraction of the row's samples, equally weighted; with k =
    eta * n the i-th largest (i = 0, 1, ..) weighs clip(k - i, 0, 1) / k, so the boundary
    sample counts fractionally (k < 1: the maximum). ``mask`` [B, M] marks the valid samples
    (ragged rows); a row without any is 0."""
    v = np.asarray(values, dtype=np.float64)
    scalar = v.ndim == 1
    v = np.atleast_2d(v)
    m = np.ones(v.shape, bool) if mask is None else np.atleast_2d(np.asarray(mask, bool))
    n = m.sum(-1)
    srt = -np.sort(-np.where(m, v, -np.inf), axis=-1)  # descending, invalid last
    k = eta * n
    i = np.arange(v.shape[-1])
    w = np.clip(k[:, None] - i[None], 0.0, 1.0)
    out = np.where(w > 0, w * np.where(np.isfinite(srt), srt, 0.0), 0.0).sum(-1)
    out = np.where(n > 0, out / np.maximum(k, 1e-300), 0.0)
    return out[0] if scalar else out


def resample_by_spacing(paths, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points evenly spaced in arc length, ``ceil(L / spacing) + 1`` per path (ends kept),
    of polylines [B, M, 2]: (points [B, K, 2] padded with each path's end, mask [B, K])."""
    p = np.asarray(paths, dtype=np.float64)
    d = np.linalg.norm(np.diff(p, axis=1), axis=-1)
    s = np.concatenate([np.zeros((len(p), 1)), np.cumsum(d, 1)], 1)
    total = s[:, -1]
    counts = np.maximum(np.ceil(total / spacing).astype(np.int64) + 1, 2)
    k = int(counts.max()) if len(p) else 2
    j = np.arange(k)[None]
    frac = np.minimum(j / np.maximum(counts[:, None] - 1, 1), 1.0)
    t = frac * total[:, None]
    off = np.cumsum(np.concatenate([[0.0], total[:-1] + 1.0]))[:, None]
    sf, tf = (s + off).ravel(), (t + off).ravel()
    x = np.interp(tf, sf, p[..., 0].ravel()).reshape(len(p), k)
    y = np.interp(tf, sf, p[..., 1].ravel()).reshape(len(p), k)
    return np.stack([x, y], -1), j < counts[:, None]


def polyline_length(points) -> np.ndarray:
    """Length [B] (m) of polylines [B, M, 2]."""
    p = np.asarray(points, dtype=np.float64)
    return np.linalg.norm(np.diff(p, axis=-2), axis=-1).sum(-1)


def segment_lengths(points) -> np.ndarray:
    """d_i = |q_{i+1} - q_i| [B, N - 1] (m) of points [B, N, 2]."""
    return np.linalg.norm(np.diff(np.asarray(points, dtype=np.float64), axis=-2), axis=-1)


def discrete_curvature(points, kind: str = "menger", eps: float = 1e-9) -> np.ndarray:
    """Signed discrete curvature [B, N - 2] (1/m) at the interior points of [B, N, 2].

    ``menger``: 2 cross(u, v) / (|u| |v| |u + v|), u = q_i - q_{i-1}, v = q_{i+1} - q_i (1/R on
    a circle of radius R, 0 on a line); ``turning``: the signed angle from u to v over the mean
    of |u| and |v|. Lengths below ``eps`` are clamped to it."""
    q = np.asarray(points, dtype=np.float64)
    u = q[..., 1:-1, :] - q[..., :-2, :]
    v = q[..., 2:, :] - q[..., 1:-1, :]
    cross = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    nu = np.maximum(np.linalg.norm(u, axis=-1), eps)
    nv = np.maximum(np.linalg.norm(v, axis=-1), eps)
    if kind == "menger":
        nw = np.maximum(np.linalg.norm(u + v, axis=-1), eps)
        return 2.0 * cross / (nu * nv * nw)
    if kind == "turning":
        dot = (u * v).sum(-1)
        return np.arctan2(cross, dot) / (0.5 * (nu + nv))
    raise ValueError(f"unknown curvature {kind!r}")


def curvature_variation(points, kind: str = "menger") -> np.ndarray:
    """delta_kappa [B] = (1 / (N - 3)) sum_i |kappa_{i+1} - kappa_i| (1/m), N >= 4 points."""
    k = discrete_curvature(points, kind)
    n = np.asarray(points).shape[-2]
    return np.abs(np.diff(k, axis=-1)).sum(-1) / (n - 3)


def segment_length_variation(points, eps: float = 1e-6) -> np.ndarray:
    """delta_l [B] = ((1 / (N - 1)) sum_i |d_{i+1} - d_i|) / (mean d + eps) (unitless)."""
    d = segment_lengths(points)
    n = np.asarray(points).shape[-2]
    return (np.abs(np.diff(d, axis=-1)).sum(-1) / (n - 1)) / (d.mean(-1) + eps)


def excess_length(length, rho, rho_min: float = 0.8, eps: float = 1e-6) -> np.ndarray:
    """delta_L [B] = max(L - rho, 0) / (max(rho, rho_min) + eps) (unitless)."""
    length = np.asarray(length, dtype=np.float64)
    rho = np.asarray(rho, dtype=np.float64)
    return np.maximum(length - rho, 0.0) / (np.maximum(rho, rho_min) + eps)


def clearance_margins(distance, c_clr: float = 0.6) -> np.ndarray:
    """m_i = max(0, c_clr - D_t(q_i)) (m) of distances D_t [B, K] of the inflated map."""
    return np.maximum(0.0, c_clr - np.asarray(distance, dtype=np.float64))


def action_change(action, prev_action, space: str = "normalised") -> np.ndarray:
    """||a_t - a_{t-1}||_2 [B] in a_norm (``normalised``) or in z = atanh(a_norm)."""
    a = np.asarray(action, dtype=np.float64)
    b = np.asarray(prev_action, dtype=np.float64)
    if space == "latent":
        lim = 1.0 - 1e-6
        a, b = np.arctanh(np.clip(a, -lim, lim)), np.arctanh(np.clip(b, -lim, lim))
    return np.linalg.norm(a - b, axis=-1)


# -- U -----------------------------------------------------------------------------------
@dataclass
class UtilityTerms:
    """Per-trial values [B]: the statistics (``stats``: ``cvar_margin`` m, ``delta_L``,
    ``delta_kappa`` 1/m, ``delta_l``, ``action_change``, ``length`` m, ``goal_error`` m), the
    terms (``terms``: ``succ`` and each u_j, unweighted, 0 when disabled) and ``U``."""

    stats: dict[str, np.ndarray]
    terms: dict[str, np.ndarray]
    U: np.ndarray

    def means(self) -> dict[str, float]:
        """Batch means of U, every term (``u_<name>``) and statistic."""
        out = {"U": float(np.mean(self.U)) if len(self.U) else math.nan}
        out |= {f"u_{k}": float(np.mean(v)) if len(v) else math.nan for k, v in self.terms.items()}
        out |= {k: float(np.mean(v)) if len(v) else math.nan for k, v in self.stats.items()}
        return out


def score(
    cfg: UtilityConfig,
    *,
    success,
    shape_points,
    length,
    rho,
    distance,
    distance_mask=None,
    action,
    prev_action,
    has_prev=None,
    goal_error=None,
) -> UtilityTerms:
    """U and its terms for B trials.

    ``success`` [B] bool; ``shape_points`` [B, N, 2] (m, F_s; the decoded spline at N
    parameters); ``length`` [B] (m, L); ``rho`` [B] (m); ``distance`` [B, K] (m, D_t at the q_i,
    ``distance_mask`` [B, K] for ragged rows); ``action`` / ``prev_action`` [B, 2n] (a_norm);
    ``has_prev`` [B] bool (default: all true).
    """
    eps = cfg.eps
    success = np.asarray(success, bool)
    b = len(success)
    has_prev = np.ones(b, bool) if has_prev is None else np.asarray(has_prev, bool)
    stats = {
        "cvar_margin": cvar(clearance_margins(distance, cfg.c_clr), cfg.cvar_eta, distance_mask),
        "delta_L": excess_length(length, rho, cfg.rho_min, eps),
        "delta_kappa": curvature_variation(shape_points, cfg.curvature),
        "delta_l": segment_length_variation(shape_points, eps),
        "action_change": action_change(action, prev_action, cfg.temp_space),
        "length": np.asarray(length, dtype=np.float64),
    }
    if goal_error is not None:
        stats["goal_error"] = np.asarray(goal_error, dtype=np.float64)
    source = {
        "safe": "cvar_margin",
        "len": "delta_L",
        "curv_var": "delta_kappa",
        "len_var": "delta_l",
        "temp": "action_change",
    }
    terms = {"succ": success.astype(np.float64)}
    total = cfg.success_weight * terms["succ"]
    for name in TERMS:
        t = cfg.term(name)
        u = -phi(stats[source[name]], t.alpha, t.beta, eps)
        if name == "temp" and cfg.temp_without_previous == "skip":
            u = np.where(has_prev, u, 0.0)
        terms[name] = u
        if t.enabled:
            total = total + t.weight * u
    return UtilityTerms(stats, terms, total)


__all__ = [
    "TERMS",
    "TermConfig",
    "UtilityConfig",
    "UtilityTerms",
    "action_change",
    "clearance_margins",
    "curvature_variation",
    "cvar",
    "discrete_curvature",
    "excess_length",
    "phi",
    "polyline_length",
    "resample_by_spacing",
    "score",
    "segment_length_variation",
    "segment_lengths",
]
