"""Obstacle primitives and their exact signed distance (metres, world frame).

Pure vectorised functions: ``*_sdf(points[N, 2], params) -> [N]``, negative inside.
Boxes are centred at (x, y) with full side ``length`` along their own x axis, ``width``
along their y axis, rotated by ``yaw`` (rad). Polygons are simple (non-self-intersecting),
vertices in either winding order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np


@dataclass(frozen=True)
class Circle:
    x: float
    y: float
    r: float


@dataclass(frozen=True)
class Box:
    x: float
    y: float
    length: float
    width: float
    yaw: float = 0.0

    def corners(self) -> np.ndarray:
        """The 4 corners [4, 2], counter-clockwise."""
        return box_corners(np.array([[self.x, self.y, self.length, self.width, self.yaw]]))[0]


@dataclass(frozen=True)
class Polygon:
    vertices: tuple[tuple[float, float], ...]

    def as_array(self) -> np.ndarray:
        return np.asarray(self.vertices, dtype=np.float64)


def circle_sdf(p: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Signed distance of points ``p[N, 2]`` to circles ``c[N, 3]`` (row-wise) or ``c[3]``."""
    c = np.asarray(c, dtype=np.float64)
    return np.hypot(p[:, 0] - c[..., 0], p[:, 1] - c[..., 1]) - c[..., 2]


def box_sdf(p: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed distance of points ``p[N, 2]`` to boxes ``b[N, 5]`` or ``b[5]`` (x, y, l, w, yaw)."""
    b = np.asarray(b, dtype=np.float64)
    dx = p[:, 0] - b[..., 0]
    dy = p[:, 1] - b[..., 1]
    c, s = np.cos(b[..., 4]), np.sin(b[..., 4])
    lx = np.abs(c * dx + s * dy) - 0.5 * b[..., 2]
    ly = np.abs(-s * dx + c * dy) - 0.5 * b[..., 3]
    outside = np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))
    inside = np.minimum(np.maximum(lx, ly), 0.0)
    return outside + inside


def box_corners(b: np.ndarray) -> np.ndarray:
    """Corners [K, 4, 2] of boxes ``b[K, 5]``, counter-clockwise."""
    b = np.atleast_2d(np.asarray(b, dtype=np.float64))
    hl, hw = 0.5 * b[:, 2], 0.5 * b[:, 3]
    local = np.stack(
        [
            np.stack([hl, -hw], -1),
            np.stack([hl, hw], -1),
            np.stack([-hl, hw], -1),
            np.stack([-hl, -hw], -1),
        ],
        axis=1,
    )
    c, s = np.cos(b[:, 4])[:, None], np.sin(b[:, 4])[:, None]
    x = c * local[..., 0] - s * local[..., 1] + b[:, 0:1]
    y = s * local[..., 0] + c * local[..., 1] + b[:, 1:2]
    return np.stack([x, y], axis=-1)


def polygon_sdf(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Signed distance of points ``p[N, 2]`` to one simple polygon with vertices ``v[M, 2]``."""
    v = np.asarray(v, dtype=np.float64)
    a = v
    b = np.roll(v, -1, axis=0)
    e = b - a  # [M, 2]
    w = p[:, None, :] - a[None, :, :]  # [N, M, 2]
    ee = np.maximum((e * e).sum(-1), 1e-300)
    t = np.clip((w * e[None]).sum(-1) / ee[None], 0.0, 1.0)
    d = w - t[..., None] * e[None]
    dist = np.sqrt((d * d).sum(-1).min(axis=1))
    # crossing-number point-in-polygon test
    y = p[:, 1:2]
    cond = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = a[None, :, 0] + (y - a[None, :, 1]) * e[None, :, 0] / e[None, :, 1]
    crossings = (cond & (p[:, 0:1] < xint)).sum(axis=1)
    inside = (crossings % 2) == 1
    return np.where(inside, -dist, dist)


def ear_clip(poly: np.ndarray) -> np.ndarray:
    """Triangles [M-2, 3] (vertex indices) of a simple polygon [M, 2], CCW or CW."""
    area2 = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    idx = list(range(len(poly))) if area2 > 0 else list(range(len(poly)))[::-1]
    tris = []

    def cross(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    guard = 0
    while len(idx) > 3 and guard < 10 * len(poly) ** 2:
        guard += 1
        n = len(idx)
        for m in range(n):
            a, b, c = idx[m - 1], idx[m], idx[(m + 1) % n]
            pa, pb, pc = poly[a], poly[b], poly[c]
            if cross(pa, pb, pc) <= 1e-15:
                continue
            inside = any(
                cross(pa, pb, poly[q]) >= 0
                and cross(pb, pc, poly[q]) >= 0
                and cross(pc, pa, poly[q]) >= 0
                for q in idx
                if q not in (a, b, c)
            )
            if not inside:
                tris.append((a, b, c))
                idx.pop(m)
                break
        else:  # degenerate (collinear) remainder: fan it
            break
    for m in range(1, len(idx) - 1):
        tris.append((idx[0], idx[m], idx[m + 1]))
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def grid_to_boxes(occ: np.ndarray, origin: tuple[float, float], cell: float) -> np.ndarray:
    """Axis-aligned boxes [K, 5] covering the True cells of ``occ[ny, nx]`` (row = y).

    Cell ``[j, i]`` spans ``origin + (i, j) * cell`` to ``origin + (i + 1, j + 1) * cell``.
    Runs along each row are merged, then identical runs of consecutive rows, so a blob
    becomes a few rectangles (fewer primitives make the SDF build faster).
    """
    occ = np.asarray(occ, dtype=bool)
    ny, nx = occ.shape
    pad = np.zeros((ny, nx + 2), dtype=np.int8)
    pad[:, 1:-1] = occ
    d = np.diff(pad, axis=1)
    rows_s, cols_s = np.nonzero(d == 1)
    _, cols_e = np.nonzero(d == -1)
    rects: list[tuple[int, int, int, int]] = []  # (i0, i1, j0, j1) half-open
    active: dict[tuple[int, int], int] = {}
    bounds = np.searchsorted(rows_s, np.arange(ny + 1))
    for j in range(ny + 1):
        runs = set()
        if j < ny:
            a, b = bounds[j], bounds[j + 1]
            runs = set(zip(cols_s[a:b].tolist(), cols_e[a:b].tolist(), strict=True))
        for key in list(active):
            if key not in runs:
                rects.append((key[0], key[1], active.pop(key), j))
        for key in runs:
            active.setdefault(key, j)
    if not rects:
        return np.zeros((0, 5))
    r = np.asarray(sorted(rects, key=lambda q: (q[2], q[0])), dtype=np.float64)
    x0, y0 = origin
    return np.stack(
        [
            x0 + 0.5 * (r[:, 0] + r[:, 1]) * cell,
            y0 + 0.5 * (r[:, 2] + r[:, 3]) * cell,
            (r[:, 1] - r[:, 0]) * cell,
            (r[:, 3] - r[:, 2]) * cell,
            np.zeros(len(r)),
        ],
        1,
    )


# ------------------------------------------------------------------ per point (numba)
# The same arithmetic as circle_sdf / box_sdf / polygon_sdf, one point at a time, for kernels
# that evaluate a handful of primitives per point (World.signed_distance): the numpy versions
# spend more on the call than on the arithmetic there. No fastmath: the values equal theirs.
@nb.njit(cache=True)
def primitive_sdf_at(x, y, k, circles, boxes, vertices, first):
    """Signed distance of the point ``(x, y)`` to primitive ``k`` in World order: circles
    ``[C, 3]``, then boxes ``[B, 5]``, then polygons, polygon ``q``'s vertices being
    ``vertices[first[q]:first[q + 1]]``."""
    nc, nbox = circles.shape[0], boxes.shape[0]
    if k < nc:
        return math.hypot(x - circles[k, 0], y - circles[k, 1]) - circles[k, 2]
    if k < nc + nbox:
        b = boxes[k - nc]
        dx, dy = x - b[0], y - b[1]
        c, s = math.cos(b[4]), math.sin(b[4])
        lx = abs(c * dx + s * dy) - 0.5 * b[2]
        ly = abs(-s * dx + c * dy) - 0.5 * b[3]
        return math.hypot(max(lx, 0.0), max(ly, 0.0)) + min(max(lx, ly), 0.0)
    q = k - nc - nbox
    lo, hi = first[q], first[q + 1]
    best = np.inf
    crossings = 0
    for m in range(lo, hi):
        n = m + 1 if m + 1 < hi else lo
        ax, ay = vertices[m, 0], vertices[m, 1]
        ex, ey = vertices[n, 0] - ax, vertices[n, 1] - ay
        wx, wy = x - ax, y - ay
        ee = max(ex * ex + ey * ey, 1e-300)
        t = min(max((wx * ex + wy * ey) / ee, 0.0), 1.0)
        dx, dy = wx - t * ex, wy - t * ey
        best = min(best, dx * dx + dy * dy)
        if (ay > y) != (vertices[n, 1] > y) and x < ax + (y - ay) * ex / ey:
            crossings += 1
    dist = math.sqrt(best)
    return -dist if crossings % 2 == 1 else dist


@nb.njit(cache=True)
def point_sdf(x, y, origin, res, sdf, labels, circles, boxes, vertices, first):
    """World.signed_distance of the point ``(x, y)`` (m) from the world's tables (``origin``
    [2], ``res``, the node SDF ``sdf`` [ny, nx] and ``labels``, the primitives): the least
    :func:`primitive_sdf_at` over its cell's four nodes' nearest primitives, or the bilinear
    node SDF in a world without primitives. Cells as geometry.grid_cell clamps them."""
    ny, nx = sdf.shape
    fx = min(max((x - origin[0]) / res, 0.0), nx - 1.000001)  # geometry.CELL_TOP
    fy = min(max((y - origin[1]) / res, 0.0), ny - 1.000001)
    i, j = int(fx), int(fy)
    if circles.shape[0] + boxes.shape[0] + len(first) - 1 == 0:
        tx, ty = fx - i, fy - j
        return (sdf[j, i] * (1 - tx) * (1 - ty) + sdf[j, i + 1] * tx * (1 - ty)
                + sdf[j + 1, i] * (1 - tx) * ty + sdf[j + 1, i + 1] * tx * ty)  # fmt: skip
    d = np.inf
    for dj in range(2):
        for di in range(2):
            k = labels[j + dj, i + di]
            d = min(d, primitive_sdf_at(x, y, k, circles, boxes, vertices, first))
    return d


@nb.njit(cache=True)
def point_sdf_lower_bound(x, y, origin, res, sdf, band):
    """World.sdf_lower_bound of the point ``(x, y)`` (m): the nearest node's SDF, capped at
    ``band``, less the distance to that node."""
    ny, nx = sdf.shape
    fx = min(max((x - origin[0]) / res, 0.0), nx - 1.000001)
    fy = min(max((y - origin[1]) / res, 0.0), ny - 1.000001)
    i, j = int(fx), int(fy)
    if fx - i >= 0.5:
        i += 1
    if fy - j >= 0.5:
        j += 1
    near = min(sdf[j, i], band)
    return near - math.hypot(x - (origin[0] + res * i), y - (origin[1] + res * j))


@nb.njit(cache=True)
def points_sdf(p, origin, res, sdf, labels, circles, boxes, vertices, first):
    """[N] :func:`point_sdf` of the points ``p`` [N, 2]."""
    out = np.empty(len(p))
    for n in range(len(p)):
        out[n] = point_sdf(p[n, 0], p[n, 1], origin, res, sdf, labels, circles, boxes,
                           vertices, first)  # fmt: skip
    return out
