"""Pure planar geometry shared by the worlds, solvers, canonical pairs and the pipeline.

Plain numpy functions, no state. Units: metres. Points and polylines are ``[..., 2]`` in
whatever frame the caller uses (the world frame for grids and expert paths, F_s for action
segments); results are in the same frame. Grids follow :mod:`autopath_data.worlds.world`:
nodes ``x_i = x0 + i * resolution``, ``y_j = y0 + j * resolution``, arrays ``[ny, nx]``
(row = y). Each function keeps the floating-point operations of the copies it replaced, so
the datasets are unchanged bit for bit (``chord_deviation`` now shares ``segment_offset``'s
order: within 2e-15 m of before); check any change with ``benchmarks/same_arrays.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba as nb
import numpy as np

# A point at or past the last node is clamped to this far (in cells) below it, so that it lies
# in the last cell and its corners ``i + 1`` / ``j + 1`` exist.
CELL_TOP = 1.000001
# Squared segment lengths (m^2) below this count as a point in the projections.
_TINY_SQ = 1e-18


def norm(v: np.ndarray) -> np.ndarray:
    """Euclidean length [...] of vectors [..., 2] (last axis): ``np.linalg.norm(v, axis=-1)``'s
    operations, without its per-call overhead (the solvers call it per step and per path)."""
    return np.sqrt(np.add.reduce(v * v, axis=-1))


# ----------------------------------------------------------------------- grids
def grid_cell(
    points: np.ndarray, origin: tuple[float, float], resolution: float, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cell of each point [N, 2] on a grid of ``shape`` (ny, nx) with node 0 at ``origin``.

    Returns ``(i, j, tx, ty)`` [N]: the cell's lower-left node (column i, row j, int64) and
    the fractional position in it (in [0, 1)). Points outside the grid are clamped onto its
    border cells, so ``i + 1 < nx`` and ``j + 1 < ny`` always hold.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    ny, nx = shape
    # minimum/maximum: np.clip's result, without its per-call overhead (this runs per step)
    fx = np.minimum(np.maximum((p[:, 0] - origin[0]) / resolution, 0.0), nx - CELL_TOP)
    fy = np.minimum(np.maximum((p[:, 1] - origin[1]) / resolution, 0.0), ny - CELL_TOP)
    i = fx.astype(np.int64)  # fx >= 0: truncation is floor
    j = fy.astype(np.int64)
    return i, j, fx - i, fy - j


def nodes_in_bounds(
    xs: np.ndarray, ys: np.ndarray, bounds: tuple[float, float, float, float], margin: float
) -> np.ndarray:
    """[ny, nx] bool: the grid nodes ``xs`` x ``ys`` (m) inside ``bounds`` (xmin, ymin, xmax,
    ymax) shrunk by ``margin`` m."""
    gx, gy = np.meshgrid(xs, ys)
    x0, y0, x1, y1 = bounds
    return (gx >= x0 + margin) & (gx <= x1 - margin) & (gy >= y0 + margin) & (gy <= y1 - margin)


def cell_corners(grid: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Values [N, 4] of ``grid`` [ny, nx] at the corners (i, j), (i+1, j), (i, j+1), (i+1, j+1)."""
    return np.stack([grid[j, i], grid[j, i + 1], grid[j + 1, i], grid[j + 1, i + 1]], 1)


def finite_bilinear(
    grid: np.ndarray, i: np.ndarray, j: np.ndarray, tx: np.ndarray, ty: np.ndarray
) -> np.ndarray:
    """Bilinear interpolation [N] of ``grid`` [ny, nx] over the *finite* corners of each cell
    (``i, j, tx, ty`` from :func:`grid_cell`), their weights renormalised.

    Where every finite corner has weight 0 (a point on a node whose finite neighbours lie
    opposite), the smallest finite corner; +inf where no corner is finite. For travel-time
    fields, whose unreached nodes are inf.
    """
    num = np.zeros(len(i))
    den = np.zeros(len(i))
    for di, dj, wgt in (
        (0, 0, (1 - tx) * (1 - ty)),
        (1, 0, tx * (1 - ty)),
        (0, 1, (1 - tx) * ty),
        (1, 1, tx * ty),
    ):
        v = grid[j + dj, i + di]
        ok = np.isfinite(v)
        num += np.where(ok, wgt * np.where(ok, v, 0.0), 0.0)
        den += np.where(ok, wgt, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(den > 0, num / np.maximum(den, 1e-300), np.inf)
    corners = cell_corners(grid, i, j)
    zero = (den == 0) & np.isfinite(corners).any(1)
    if zero.any():
        out[zero] = corners[zero].min(1)
    return out


def scalar_bilinear(
    grid: np.ndarray, origin: tuple[float, float], resolution: float
) -> Callable[[float, float], float]:
    """``f(x, y) -> float``: ``grid`` [ny, nx] bilinear at one point, in plain Python floats.

    For per-point callbacks (OMPL's validity checker), where numpy's call overhead dominates.
    Clamped like :func:`grid_cell`; the cell is found as ``(x - x0) * (1 / resolution)``.
    """
    ny, nx = grid.shape
    x0, y0 = origin[0], origin[1]
    inv = 1.0 / resolution
    xtop, ytop = nx - CELL_TOP, ny - CELL_TOP
    g = np.asarray(grid, dtype=np.float64).ravel().tolist()

    def f(x: float, y: float) -> float:
        fx = min(max((x - x0) * inv, 0.0), xtop)
        fy = min(max((y - y0) * inv, 0.0), ytop)
        i, j = int(fx), int(fy)
        tx, ty = fx - i, fy - j
        b = j * nx + i
        v0 = g[b] + (g[b + 1] - g[b]) * tx
        v1 = g[b + nx] + (g[b + nx + 1] - g[b + nx]) * tx
        return v0 + (v1 - v0) * ty

    return f


# ---------------------------------------------------------------- angles, frames
def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped into [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def to_frame(v: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Vectors v [..., M, 2] (world frame, m) expressed in the frame rotated by ``yaw`` [...]
    (rad, world): ``R(-yaw) v``. Subtract the frame's origin first for points."""
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], -1)


# ------------------------------------------------------------------- polylines
def path_length(path: np.ndarray) -> float:
    """Length (m) of a polyline [M, 2]."""
    p = np.asarray(path, dtype=np.float64)
    return float(norm(np.diff(p, axis=0)).sum()) if len(p) > 1 else 0.0


def arclength(path: np.ndarray) -> np.ndarray:
    """Cumulative arc length [M] (m) along a polyline [M, 2], starting at 0."""
    p = np.asarray(path, dtype=np.float64)
    return np.concatenate([[0.0], np.cumsum(norm(np.diff(p, axis=0)))])


def resample_by_count(path: np.ndarray, count: int) -> np.ndarray:
    """``count`` points [count, 2] evenly spaced in arc length along the polyline (ends kept)."""
    p = np.ascontiguousarray(path, dtype=np.float64).reshape(-1, 2)
    if not len(p):
        return p.copy()
    return _resample(p, _arclength(p), int(count))


def resample_by_spacing(path: np.ndarray, spacing: float) -> np.ndarray:
    """Points along the polyline at most ``spacing`` m apart (ends kept)."""
    p = np.ascontiguousarray(path, dtype=np.float64).reshape(-1, 2)
    if not len(p):
        return p.copy()
    s = _arclength(p)
    return _resample(p, s, max(int(np.ceil(s[-1] / spacing)) + 1, 2))


# The two resamplers above run per path in the solvers' loops (~10^4 calls a shard), where
# numpy's per-call overhead was most of their cost: the same arithmetic (np.cumsum of the
# segment lengths, np.linspace's i * (S / (n - 1)), np.interp) in numba, bit for bit.
@nb.njit(cache=True)
def _arclength(p):
    s = np.empty(len(p))
    s[0] = 0.0
    for k in range(1, len(p)):
        dx, dy = p[k, 0] - p[k - 1, 0], p[k, 1] - p[k - 1, 1]
        s[k] = s[k - 1] + np.sqrt(dx * dx + dy * dy)
    return s


@nb.njit(cache=True)
def _resample(p, s, count):
    total = s[-1]
    out = np.empty((count, 2))
    if total <= 0:
        for i in range(count):
            out[i, 0], out[i, 1] = p[0, 0], p[0, 1]
        return out
    t = np.empty(count)
    step = total / (count - 1) if count > 1 else total
    for i in range(count):
        t[i] = i * step
    if count > 1:
        t[count - 1] = total
    out[:, 0] = np.interp(t, s, p[:, 0])
    out[:, 1] = np.interp(t, s, p[:, 1])
    return out


def resample_polylines(polylines, count: int) -> np.ndarray:
    """Polylines (an array [B, M, 2] or a list of [M_i, 2]) resampled to [B, count, 2], evenly
    in arc length, ends kept: :func:`resample_by_count` batched (its floating-point rounding
    differs, so the two are not interchangeable for stored data)."""
    if isinstance(polylines, np.ndarray) and polylines.ndim == 3:
        seg = polylines.astype(np.float64, copy=False)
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
    out = np.empty((len(polylines), count, 2))
    for k, seg in enumerate(polylines):
        out[k] = resample_polylines(np.asarray(seg, dtype=np.float64)[None], count)[0]
    return out


def turning_per_metre(path: np.ndarray) -> float:
    """Total absolute heading change divided by length (deg/m): a smoothness measure."""
    p = np.asarray(path, dtype=np.float64)
    d = np.diff(p, axis=0)
    d = d[np.linalg.norm(d, axis=1) > 1e-9]
    if len(d) < 2:
        return 0.0
    h = np.arctan2(d[:, 1], d[:, 0])
    dh = np.abs(wrap_angle(np.diff(h)))
    return float(np.degrees(dh.sum()) / max(path_length(p), 1e-9))


@dataclass(frozen=True)
class PolylinePieces:
    """``n`` polylines cut into pieces of at most ``spacing`` m (:func:`split_polylines`).

    ``keep`` [K]: indices of the polylines with >= 2 points; their segments ``a`` -> ``b``
    [S, 2] (``seg = b - a``, lengths ``ds`` [S], ``owner`` [S]: the position in ``keep``);
    segment s is cut into ``m[s]`` equal pieces, piece p of segment ``rep[p]`` with its
    midpoint at parameter ``t[p]`` in (0, 1), i.e. at ``mid[p]`` [P, 2].
    """

    n: int
    keep: np.ndarray
    a: np.ndarray
    b: np.ndarray
    seg: np.ndarray
    ds: np.ndarray
    owner: np.ndarray
    m: np.ndarray
    rep: np.ndarray
    t: np.ndarray
    mid: np.ndarray

    @property
    def piece(self) -> np.ndarray:
        """Length [P] (m) of each piece."""
        return self.ds[self.rep] / self.m[self.rep]

    def per_polyline(self, piece_values: np.ndarray) -> np.ndarray:
        """Sum [K] of per-piece values over each kept polyline (by segment, then polyline)."""
        per_seg = np.bincount(self.rep, weights=piece_values, minlength=len(self.a))
        return np.bincount(self.owner, weights=per_seg, minlength=len(self.keep))

    def lengths(self) -> np.ndarray:
        """Length [n] (m) of each polyline (NaN for one of fewer than 2 points)."""
        out = np.full(self.n, np.nan)
        out[self.keep] = np.bincount(self.owner, weights=self.ds, minlength=len(self.keep))
        return out


def split_polylines(polylines, spacing: float) -> PolylinePieces | None:
    """Every segment of the polylines (a list of [M_i, 2]) cut into ``ceil(length / spacing)``
    (at least 1) equal pieces; None when no polyline has 2 points."""
    keep = [k for k in range(len(polylines)) if len(polylines[k]) >= 2]
    if not keep:
        return None
    a = np.concatenate([polylines[k][:-1] for k in keep]).astype(np.float64)
    b = np.concatenate([polylines[k][1:] for k in keep]).astype(np.float64)
    owner = np.concatenate([np.full(len(polylines[k]) - 1, q) for q, k in enumerate(keep)])
    seg = b - a
    ds = norm(seg)
    m = np.maximum(np.ceil(ds / spacing).astype(np.int64), 1)
    rep = np.repeat(np.arange(len(a)), m)
    first = np.cumsum(m) - m
    t = (np.arange(m.sum()) - np.repeat(first, m) + 0.5) / m[rep]
    mid = a[rep] + seg[rep] * t[:, None]
    return PolylinePieces(len(polylines), np.asarray(keep), a, b, seg, ds, owner, m, rep, t, mid)


def segment_offset(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Vector [..., 2] from the point of segment a-b nearest to p to p (all broadcast [..., 2]).

    A segment shorter than 1e-9 m counts as its end ``a``.
    """
    ab = b - a
    q = p - a
    u = np.minimum(np.maximum((q * ab).sum(-1) / np.maximum((ab * ab).sum(-1), _TINY_SQ), 0.0), 1.0)
    return q - u[..., None] * ab


def point_polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance [..., M] (m) of each point [..., M, 2] to the polyline [..., K, 2] (K >= 1).

    Leading dimensions broadcast: one polyline per batch row, or one for all points.
    """
    p = np.asarray(points, dtype=np.float64)
    line = np.asarray(line, dtype=np.float64)
    if line.shape[-2] == 1:
        return norm(p - line)
    a, b = line[..., None, :-1, :], line[..., None, 1:, :]
    return norm(segment_offset(p[..., :, None, :], a, b)).min(-1)


def chord_deviation(path: np.ndarray, points: np.ndarray) -> float:
    """Largest distance (m) of a polyline's vertices [M, 2] from the chords of its resampling.

    ``points`` [K, 2] (K >= 2) lie on ``path`` at evenly spaced arc length
    (:func:`resample_by_count`); vertex m is measured against the chord of the arc-length
    interval that holds it. Every point of the resampled polyline is then within this distance
    of ``path`` (each chord's normal line through a chord point meets the sub-path it
    replaces), so a path validated with clearance c keeps its resampling collision-free
    whenever the deviation is below c.
    """
    path = np.asarray(path, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    s = arclength(path)
    t = np.linspace(0.0, s[-1], len(points))
    k = np.minimum(np.maximum(np.searchsorted(t, s, side="right") - 1, 0), len(points) - 2)
    return float(norm(segment_offset(path, points[k], points[k + 1])).max())
