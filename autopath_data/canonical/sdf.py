"""The goal-aligned SDF D_t: rotate, crop, rasterise, signed Euclidean distance transform.

``canonical_sdf`` (mode ``lidar``, the paper): robot-frame points are rotated into F_s by
``R(-psi)`` (``psi`` = the goal direction in the robot frame; 0 when ``goal_aligned`` is
False), points in the window mark their cell occupied (a cell ``[i, i+1) x [j, j+1)`` of the
half-open tiling; LiDAR points are surface samples, so only hit cells are occupied and the
region behind them stays free, the paper's simple version), then an exact two-pass (Felzenszwalb)
EDT gives, in metres:

* a free cell: the distance from its centre to the nearest occupied cell's centre (> 0);
* an occupied cell: minus the distance from its centre to the nearest free cell's centre.

No half-cell shift is applied: a surface passing through an occupied cell lies within half a
cell (along its normal) of that cell's centre, so free values are within h/2 of the distance
to the surface. A window with no occupied cell reads ``hi`` everywhere. Values are clipped
to the codec range [lo, hi]. Arrays are [N, ny, nx] float32 (row = y), cell centres as in
:meth:`CanonicalConfig.cell_centres`.

``map_sdf`` (mode ``map``, ablations): the world's SDF (``World.interpolate_sdf``: bilinear
interpolation of the exact values at the world's grid nodes; fast, off by at most
``resolution / sqrt(2)`` on medial ridges and in thin obstacles) sampled at the cell centres
placed in the world, clipped the same way; space outside the world's bounds counts as
occupied (the signed distance to the bounds box caps the value), like the walls around it.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from autopath_data.canonical.config import CanonicalConfig
from autopath_data.worlds.world import World

_BIG = 1e20


@nb.njit(cache=True)
def _edt_1d(f, n, v, z, out, cap):
    # Felzenszwalb & Huttenlocher: squared distance transform of sampled function f[0:n],
    # exact wherever it is <= cap; only the parabolas with f[q] <= cap enter the lower
    # envelope (the others cannot give a value <= cap), so elsewhere it may read more (_BIG
    # when no parabola enters). The values are integers, exact in float64.
    k = -1
    for q in range(n):
        fq = f[q]
        if fq > cap:
            continue
        if k < 0:
            k = 0
            v[0] = q
            z[0] = -_BIG
            z[1] = _BIG
            continue
        s = ((fq + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
        while s <= z[k]:
            k -= 1
            s = ((fq + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = _BIG
    if k < 0:
        for q in range(n):
            out[q] = _BIG
        return
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        out[q] = (q - v[k]) * (q - v[k]) + f[v[k]]


@nb.njit(cache=True)
def _sq_edt(mask, tmp, f, v, z, col, out, cap):
    # out[j, i] = squared distance (cells) from (j, i) to the nearest True of mask[ny, nx],
    # exact where it is <= cap (callers clip larger values away), else > cap (huge, >= 1e19,
    # when mask has no True). Pass 1 runs down the columns with per-column state and pass 2
    # along the rows, so every access is contiguous.
    ny, nx = mask.shape
    last = v[:nx]  # scratch: last True row per column
    for i in range(nx):
        last[i] = -1
    for j in range(ny):
        for i in range(nx):
            if mask[j, i]:
                last[i] = j
            tmp[j, i] = (j - last[i]) if last[i] >= 0 else _BIG
    for i in range(nx):
        last[i] = -1
    for j in range(ny - 1, -1, -1):
        for i in range(nx):
            if mask[j, i]:
                last[i] = j
            if last[i] >= 0 and last[i] - j < tmp[j, i]:
                tmp[j, i] = last[i] - j
    for j in range(ny):
        for i in range(nx):
            t = tmp[j, i]
            f[i] = t * t if t < _BIG else _BIG
        _edt_1d(f, nx, v, z, col, cap)
        for i in range(nx):
            out[j, i] = col[i]


@nb.njit(cache=True)
def _raster_sdf(pts, cpsi, spsi, x0, y0, h, ny, nx, lo, hi, out):
    n_pose, n_pts = pts.shape[0], pts.shape[1]
    occ = np.zeros((ny, nx), np.bool_)
    free = np.empty((ny, nx), np.bool_)
    tmp = np.empty((ny, nx))
    m = max(nx, ny)
    f = np.empty(m)
    v = np.empty(m, np.int64)
    z = np.empty(m + 1)
    col = np.empty(m)
    d_out = np.empty((ny, nx))
    d_in = np.empty((ny, nx))
    # squared distances (cells) beyond which h * sqrt(d) is clipped to hi (outside) or lo
    # (inside) for certain: the EDTs need be exact only up to them
    cap_out = (math.ceil(max(hi, 0.0) / h) + 1.0) ** 2
    cap_in = (math.ceil(max(-lo, 0.0) / h) + 1.0) ** 2
    for n in range(n_pose):
        occ[:, :] = False
        c, s = cpsi[n], spsi[n]
        count = 0
        for b in range(n_pts):
            x, y = pts[n, b, 0], pts[n, b, 1]
            if not (x == x and y == y):  # NaN: no return
                continue
            xs = c * x + s * y  # R(-psi) p
            ys = -s * x + c * y
            fi = (xs - x0) / h
            fj = (ys - y0) / h
            if fi >= 0.0 and fj >= 0.0 and fi < nx and fj < ny:
                occ[int(fj), int(fi)] = True
                count += 1
        if count == 0:
            out[n, :, :] = hi
            continue
        _sq_edt(occ, tmp, f, v, z, col, d_out, cap_out)
        inner = False  # an occupied cell with no free 4-neighbour needs the inside EDT
        for j in range(ny):
            for i in range(nx):
                free[j, i] = not occ[j, i]
                if occ[j, i] and not inner:
                    if (i > 0 and not occ[j, i - 1]) or (i < nx - 1 and not occ[j, i + 1]):
                        continue
                    if (j > 0 and not occ[j - 1, i]) or (j < ny - 1 and not occ[j + 1, i]):
                        continue
                    inner = True
        if inner:
            _sq_edt(free, tmp, f, v, z, col, d_in, cap_in)
        for j in range(ny):
            for i in range(nx):
                if occ[j, i]:
                    dd = -h * (math.sqrt(d_in[j, i]) if inner else 1.0)
                else:
                    dd = h * math.sqrt(d_out[j, i])
                out[n, j, i] = min(max(dd, lo), hi)


def _frame_psi(psi, n: int, config: CanonicalConfig) -> np.ndarray:
    if not config.goal_aligned:
        return np.zeros(n)
    return np.broadcast_to(np.asarray(psi, dtype=np.float64).reshape(-1), (n,)).copy()


def canonical_sdf(points_robot, psi, config: CanonicalConfig) -> np.ndarray:
    """Goal-aligned SDF [N, ny, nx] float32 (m) from robot-frame points [N, B, 2] (NaN = none).

    ``points_robot`` may also be a list of [B_i, 2] arrays; ``psi[N]`` (rad) is the goal
    direction in the robot frame (ignored, i.e. 0, when ``config.goal_aligned`` is False).
    """
    if isinstance(points_robot, (list, tuple)):
        b = max((len(p) for p in points_robot), default=0)
        pts = np.full((len(points_robot), b, 2), np.nan)
        for k, p in enumerate(points_robot):
            pts[k, : len(p)] = np.asarray(p, dtype=np.float64).reshape(-1, 2)
    else:
        pts = np.asarray(points_robot, dtype=np.float64)
        if pts.ndim == 2:
            pts = pts[None]
    pts = np.ascontiguousarray(pts)
    n = pts.shape[0]
    ang = _frame_psi(psi, n, config)
    ny, nx = config.grid
    out = np.empty((n, ny, nx), dtype=np.float32)
    x0, y0 = config.window[0], config.window[1]
    _raster_sdf(pts, np.cos(ang), np.sin(ang), x0, y0, config.cell, ny, nx,
                config.codec.lo, config.codec.hi, out)  # fmt: skip
    return out


def frame_points(poses: np.ndarray, psi, config: CanonicalConfig) -> np.ndarray:
    """World coordinates [N, ny, nx, 2] of the cell centres of each pose's window."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    ang = p[:, 2] + _frame_psi(psi, len(p), config)
    xs, ys = config.cell_centres()
    gx, gy = np.meshgrid(xs, ys)
    c, s = np.cos(ang)[:, None, None], np.sin(ang)[:, None, None]
    wx = p[:, 0, None, None] + c * gx - s * gy
    wy = p[:, 1, None, None] + s * gx + c * gy
    return np.stack([wx, wy], -1)


def bounds_sdf(bounds, points: np.ndarray) -> np.ndarray:
    """Signed distance (m) [N] of world points [N, 2] to the outside of the box ``bounds``
    (x0, y0, x1, y1): > 0 inside (the distance to the nearest edge), < 0 outside (minus the
    Euclidean distance to the box): space outside the world is an obstacle."""
    x0, y0, x1, y1 = (float(v) for v in bounds)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    dx = np.maximum(x0 - p[:, 0], p[:, 0] - x1)  # > 0 outside along x
    dy = np.maximum(y0 - p[:, 1], p[:, 1] - y1)
    outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
    inside = -np.maximum(dx, dy)
    return np.where((dx > 0) | (dy > 0), -outside, inside)


def map_sdf(world: World, poses: np.ndarray, psi, config: CanonicalConfig) -> np.ndarray:
    """``map`` mode: the world SDF at the window cell centres, [N, ny, nx] float32 (m), clipped.

    Space outside the world's bounds is occupied, like a wall around it: the value is the
    smaller of the world's SDF and the signed distance to the bounds (``bounds_sdf``), so a
    window that reaches past the edge reads negative there instead of a clamped edge value.
    """
    fp = frame_points(poses, psi, config)
    pts = fp.reshape(-1, 2)
    d = np.minimum(world.interpolate_sdf(pts), bounds_sdf(world.bounds, pts))
    d = d.reshape(fp.shape[:-1])
    return np.clip(d, config.codec.lo, config.codec.hi).astype(np.float32)
