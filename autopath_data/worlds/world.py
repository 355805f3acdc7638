"""The 2D world: obstacle primitives, their occupancy grid and signed distance field.

Frames and units: the world frame, metres. Grids are sampled at *nodes*
``x_i = xmin + i * resolution`` (i = 0 .. nx-1), ``y_j = ymin + j * resolution``, and stored
row-major as ``grid[j, i]`` (row = y). The SDF is positive in free space and negative inside
obstacles. Outside the obstacles it is the distance to the nearest primitive. Inside, it is
minus the depth into the deepest single primitive (exact for non-overlapping primitives, a
lower bound on depth otherwise). Within ``exact_band`` (0.5 m) of a primitive every node
holds the exact minimum over the primitives; farther out, the nearest of the 4 nearest circle
centres and of every box and polygon (in worlds with very many boxes: of the candidates of
the 3 x 3 nearest band nodes). Each node also records its nearest primitive, so that point
queries (``signed_distance``) are evaluated exactly against a handful of candidates.
The bounds are not obstacles: families that want walls add them as boxes.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from autopath_data.errors import WorldError
from autopath_data.geometry import grid_cell
from autopath_data.worlds.primitives import (
    box_corners,
    box_sdf,
    circle_sdf,
    points_sdf,
    polygon_sdf,
)

DEFAULT_RESOLUTION = 0.04
# Bounds on a world's grid (docs/reliability.md, "Bounded inputs"): checked from the bounds and
# the resolution before any grid is allocated (each node costs about 40 bytes while building).
MIN_RESOLUTION = 1e-3  # m
MAX_RESOLUTION = 10.0  # m
MAX_GRID_NODES = 10**8  # nx * ny
MAX_COORDINATE = 1e6  # m, |bounds| and |primitive coordinates|


def grid_shape(bounds: tuple[float, float, float, float], resolution: float) -> tuple[int, int]:
    """Grid shape (ny, nx) of ``bounds`` at ``resolution``, computed without allocating.

    WorldError unless the bounds are finite within +-MAX_COORDINATE m with xmax > xmin and
    ymax > ymin, the resolution is in [MIN_RESOLUTION, MAX_RESOLUTION] m and nx * ny <=
    MAX_GRID_NODES.
    """
    try:
        xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    except (TypeError, ValueError) as e:
        raise WorldError(
            f"bounds must be 4 numbers (xmin, ymin, xmax, ymax), got {bounds!r}"
        ) from e
    if not (np.isfinite([xmin, ymin, xmax, ymax]).all() and xmax > xmin and ymax > ymin):
        raise WorldError(f"bounds must be finite with xmax > xmin and ymax > ymin, got {bounds}")
    if max(abs(xmin), abs(ymin), abs(xmax), abs(ymax)) > MAX_COORDINATE:
        raise WorldError(f"bounds must lie within +-{MAX_COORDINATE:g} m, got {bounds}")
    try:
        res = float(resolution)
    except (TypeError, ValueError):
        res = float("nan")
    if not (np.isfinite(res) and MIN_RESOLUTION <= res <= MAX_RESOLUTION):
        raise WorldError(
            f"resolution must be in [{MIN_RESOLUTION:g}, {MAX_RESOLUTION:g}] m, got {resolution}"
        )
    nx = int(round((xmax - xmin) / res)) + 1
    ny = int(round((ymax - ymin) / res)) + 1
    if nx * ny > MAX_GRID_NODES:
        raise WorldError(
            f"grid of {nx} x {ny} = {nx * ny:_} nodes ({xmax - xmin:g} x {ymax - ymin:g} m at "
            f"{res:g} m) exceeds {MAX_GRID_NODES:_} nodes; use a coarser resolution or a "
            "smaller world"
        )
    return ny, nx


def _as2d(a: Any, cols: int) -> np.ndarray:
    arr = np.asarray(a if a is not None else np.zeros((0, cols)), dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, cols), dtype=np.float64)
    arr = arr.reshape(-1, cols)
    if not np.all(np.isfinite(arr)):
        raise WorldError(
            f"primitive parameters must be finite (got {arr.shape[0]} rows with NaN/Inf)"
        )
    return arr


@dataclass(eq=False)
class World:
    """A rectangular 2D world of obstacle primitives with its occupancy and SDF grids.

    ``circles[K, 3]``: (x, y, r); ``boxes[K, 5]``: (x, y, length, width, yaw);
    ``polygons``: list of ``[M, 2]`` vertex arrays. ``bounds``: (xmin, ymin, xmax, ymax) m.
    """

    bounds: tuple[float, float, float, float]
    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    polygons: list[np.ndarray] = field(default_factory=list)
    resolution: float = DEFAULT_RESOLUTION
    family: str = "custom"
    seed: int = 0
    params: dict[str, Any] = field(default_factory=dict)
    exact_band: float = 0.5

    def __post_init__(self) -> None:
        xmin, ymin, xmax, ymax = (float(v) for v in self.bounds)
        if not (np.isfinite([xmin, ymin, xmax, ymax]).all() and xmax > xmin and ymax > ymin):
            raise WorldError(
                f"bounds must be finite with xmax > xmin and ymax > ymin, got {self.bounds}"
            )
        if not (self.resolution > 0):
            raise WorldError(f"resolution must be > 0 m, got {self.resolution}")
        ny, nx = grid_shape((xmin, ymin, xmax, ymax), self.resolution)  # before any allocation
        self.bounds = (xmin, ymin, xmax, ymax)
        self.resolution = float(self.resolution)
        self.circles = _as2d(self.circles, 3)
        self.boxes = _as2d(self.boxes, 5)
        self.polygons = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in self.polygons]
        if not all(np.isfinite(p).all() for p in self.polygons):
            raise WorldError("polygon vertices must be finite (got NaN/Inf)")
        if not (np.isfinite(self.exact_band) and 0 <= self.exact_band <= 100):
            raise WorldError(f"exact_band must be in [0, 100] m, got {self.exact_band}")
        if np.any(self.circles[:, 2] <= 0) or np.any(self.boxes[:, 2:4] <= 0):
            raise WorldError("circle radii and box sides must be > 0")
        if any(len(p) < 3 for p in self.polygons):
            raise WorldError("a polygon needs at least 3 vertices")
        self.nx, self.ny = nx, ny
        self.xs = xmin + self.resolution * np.arange(self.nx)
        self.ys = ymin + self.resolution * np.arange(self.ny)
        self._build_grids()

    # ------------------------------------------------------------------ grids
    @property
    def _band_m(self) -> float:
        """Nodes nearer than this (m) to a primitive hold the exact least distance over all
        primitives (every primitive is evaluated that far around its bounding box)."""
        return max(2.0 * self.resolution, self.exact_band)

    @property
    def origin(self) -> tuple[float, float]:
        """World coordinates (x, y) of grid node [0, 0]."""
        return self.bounds[0], self.bounds[1]

    @property
    def shape(self) -> tuple[int, int]:
        """Grid shape (ny, nx)."""
        return self.ny, self.nx

    @property
    def n_primitives(self) -> int:
        return len(self.circles) + len(self.boxes) + len(self.polygons)

    def _primitive_bboxes(self) -> np.ndarray:
        """Axis-aligned bounding boxes [K, 4] (xmin, ymin, xmax, ymax), primitive order."""
        out = []
        c = self.circles
        if len(c):
            out.append(
                np.stack(
                    [c[:, 0] - c[:, 2], c[:, 1] - c[:, 2], c[:, 0] + c[:, 2], c[:, 1] + c[:, 2]], 1
                )
            )
        if len(self.boxes):
            cs = box_corners(self.boxes)
            out.append(np.concatenate([cs.min(1), cs.max(1)], 1))
        for p in self.polygons:
            out.append(np.concatenate([p.min(0), p.max(0)])[None])
        return np.concatenate(out, 0) if out else np.zeros((0, 4))

    def _primitive_sdf(self, k: int, pts: np.ndarray) -> np.ndarray:
        nc, nb = len(self.circles), len(self.boxes)
        if k < nc:
            return circle_sdf(pts, self.circles[k])
        if k < nc + nb:
            return box_sdf(pts, self.boxes[k - nc])
        return polygon_sdf(pts, self.polygons[k - nc - nb])

    def _labelled_sdf(self, pts: np.ndarray, kk: np.ndarray) -> np.ndarray:
        """Exact SDF of each point ``pts[n]`` to its own primitive ``kk[n]``."""
        d = np.empty(len(kk))
        nc, nb = len(self.circles), len(self.boxes)
        m = kk < nc
        d[m] = circle_sdf(pts[m], self.circles[kk[m]])
        m = (kk >= nc) & (kk < nc + nb)
        d[m] = box_sdf(pts[m], self.boxes[kk[m] - nc])
        for q in np.unique(kk[kk >= nc + nb]):
            m = kk == q
            d[m] = polygon_sdf(pts[m], self.polygons[q - nc - nb])
        return d

    def _window_sdf(self, k: int, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Exact SDF [len(ys), len(xs)] of primitive ``k`` on the node window ``xs`` x ``ys``."""
        nc, nb = len(self.circles), len(self.boxes)
        dx0 = xs[None, :]
        dy0 = ys[:, None]
        if k < nc:
            cx, cy, r = self.circles[k]
            return np.hypot(dx0 - cx, dy0 - cy) - r
        if k < nc + nb:
            bx, by, bl, bw, yaw = self.boxes[k - nc]
            c, s = np.cos(yaw), np.sin(yaw)
            dx, dy = dx0 - bx, dy0 - by
            lx = np.abs(c * dx + s * dy) - 0.5 * bl
            ly = np.abs(-s * dx + c * dy) - 0.5 * bw
            return np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0)) + np.minimum(
                np.maximum(lx, ly), 0.0
            )
        gx, gy = np.meshgrid(xs, ys)
        pts = np.stack([gx.ravel(), gy.ravel()], 1)
        return polygon_sdf(pts, self.polygons[k - nc - nb]).reshape(gx.shape)

    def _build_grids(self) -> None:
        res = self.resolution
        near = np.full((self.ny, self.nx), np.inf)
        label = np.full((self.ny, self.nx), -1, dtype=np.int64)
        margin = self._band_m
        x0, y0 = self.bounds[0], self.bounds[1]
        for k, (bx0, by0, bx1, by1) in enumerate(self._primitive_bboxes()):
            i0 = max(int(np.floor((bx0 - margin - x0) / res)), 0)
            i1 = min(int(np.ceil((bx1 + margin - x0) / res)) + 1, self.nx)
            j0 = max(int(np.floor((by0 - margin - y0) / res)), 0)
            j1 = min(int(np.ceil((by1 + margin - y0) / res)) + 1, self.ny)
            if i0 >= i1 or j0 >= j1:
                continue
            d = self._window_sdf(k, self.xs[i0:i1], self.ys[j0:j1])
            win = near[j0:j1, i0:i1]
            better = d < win
            win[better] = d[better]
            label[j0:j1, i0:i1][better] = k
        self.occupancy = near < 0
        sdf = near
        band = near < margin  # every primitive nearer than `margin` was evaluated here
        if band.all() or not band.any():
            if not band.any():
                sdf[:] = float(np.hypot(self.bounds[2] - x0, self.bounds[3] - y0))
        else:
            # Nodes farther than `margin` from every primitive.
            jj, ii = np.nonzero(~band)
            pts = np.stack([self.xs[ii], self.ys[jj]], 1)
            d = np.full(len(jj), np.inf)
            best = np.full(len(jj), -1, dtype=np.int64)
            nc = len(self.circles)
            n_other = len(self.boxes) + len(self.polygons)
            if n_other and len(pts) * n_other <= 1_500_000:
                # Few enough boxes and polygons: settle far nodes against every one of them.
                for k in range(nc, nc + n_other):
                    dk = self._primitive_sdf(k, pts)
                    better = dk < d
                    d[better] = dk[better]
                    best[better] = k
            elif n_other:
                # Many: the nearest primitives of the 3 x 3 band nodes nearest to this node;
                # one of them is the nearest unless two are equidistant to within a cell.
                idx = ndimage.distance_transform_edt(
                    ~band, return_distances=False, return_indices=True
                )
                cand = np.pad(label[idx[0], idx[1]], 1, mode="edge")
                for dj in (0, 1, 2):
                    for di in (0, 1, 2):
                        kk = cand[jj + dj, ii + di]
                        dk = self._labelled_sdf(pts, kk)
                        better = dk < d
                        d[better] = dk[better]
                        best[better] = kk[better]
            if len(self.circles):
                # Circles (often the many small ones, as in BARN) are settled exactly-enough by
                # their nearest centres; radii differ little within a world.
                dist, kk = cKDTree(self.circles[:, :2]).query(pts, k=min(4, nc))
                kk = kk.reshape(len(pts), -1)
                dk = dist.reshape(len(pts), -1) - self.circles[kk, 2]
                arg = dk.argmin(1)
                dk = dk[np.arange(len(pts)), arg]
                better = dk < d
                d[better] = dk[better]
                best[better] = kk[np.arange(len(pts)), arg][better]
            sdf[jj, ii] = d
            label[jj, ii] = best
        self.nearest_primitive = label
        self.sdf = sdf.astype(np.float32)

    # ---------------------------------------------------------------- queries
    def in_bounds(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """True where points [N, 2] lie inside the bounds shrunk by ``margin`` m."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        x0, y0, x1, y1 = self.bounds
        return (
            (p[:, 0] >= x0 + margin)
            & (p[:, 0] <= x1 - margin)
            & (p[:, 1] >= y0 + margin)
            & (p[:, 1] <= y1 - margin)
        )

    def regrid(self, resolution: float, exact_band: float) -> World:
        """The same primitives (and family, seed, params) on a grid of ``resolution`` m whose
        SDF is exact at every node nearer than ``exact_band`` m to a primitive."""
        return World(
            bounds=self.bounds,
            circles=self.circles,
            boxes=self.boxes,
            polygons=self.polygons,
            resolution=resolution,
            family=self.family,
            seed=self.seed,
            params=self.params,
            exact_band=exact_band,
        )

    def _cell(self, points: np.ndarray):
        """(i, j, tx, ty) of world points [N, 2] on the node grid (``geometry.grid_cell``)."""
        return grid_cell(points, self.origin, self.resolution, self.shape)

    def interpolate_sdf(self, points: np.ndarray) -> np.ndarray:
        """Bilinear interpolation [N] (m) of the SDF grid at world points [N, 2].

        Fast; exact at nodes, but on medial ridges and inside thin obstacles between nodes it
        can be off by up to ``resolution / sqrt(2)``. Clamped to the grid outside the bounds.
        """
        i, j, tx, ty = self._cell(points)
        g = self.sdf
        v00, v10, v01, v11 = g[j, i], g[j, i + 1], g[j + 1, i], g[j + 1, i + 1]
        out = v00 * (1 - tx) * (1 - ty) + v10 * tx * (1 - ty) + v01 * (1 - tx) * ty + v11 * tx * ty
        return out.astype(np.float64)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """SDF [N] (m) at world points [N, 2]: the best of the nearest primitives of the 4 nodes
        around each point, evaluated exactly (bilinear interpolation of those exact values where
        the grid holds no primitive). Outside the bounds the nearest cell is used.
        """
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        return points_sdf(p, *self.sdf_tables[:-1])

    @property
    def sdf_tables(self) -> tuple:
        """The arrays the numba point queries of ``worlds.primitives`` read (``point_sdf``,
        ``point_sdf_lower_bound``): origin [2], resolution, the node SDF [ny, nx] (float64),
        the nodes' nearest primitives, circles, boxes, every polygon's vertices in one array
        and where each starts [P + 1], and the exact band (m). Built once per world."""
        tables = self.__dict__.get("_sdf_tables")
        if tables is None:
            counts = [len(q) for q in self.polygons]
            verts = np.concatenate(self.polygons) if self.polygons else np.zeros((0, 2))
            tables = (
                np.asarray(self.origin, dtype=np.float64),
                self.resolution,
                self.sdf.astype(np.float64),
                np.ascontiguousarray(self.nearest_primitive, dtype=np.int64),
                np.ascontiguousarray(self.circles),
                np.ascontiguousarray(self.boxes),
                np.ascontiguousarray(verts, dtype=np.float64),
                np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                float(self._band_m),
            )
            self.__dict__["_sdf_tables"] = tables
        return tables

    def sdf_lower_bound(self, points: np.ndarray) -> np.ndarray:
        """A lower bound [N] (m) of the SDF at world points [N, 2] (the least signed distance
        over the primitives, as :meth:`exact_signed_distance`, so also of
        :meth:`signed_distance`): the nearest node's SDF, capped at the band where the grid is
        exact, less the distance to that node. Within the band a node holds that least
        distance exactly, beyond it every primitive is farther than the band, and the SDF is
        1-Lipschitz. Cheap: no primitive is evaluated."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        i, j, tx, ty = self._cell(p)
        i, j = i + (tx >= 0.5), j + (ty >= 0.5)  # the cell's node nearest the point
        near = np.minimum(self.sdf[j, i].astype(np.float64), self._band_m)
        return near - np.hypot(p[:, 0] - self.xs[i], p[:, 1] - self.ys[j])

    def sdf_gradient(self, points: np.ndarray) -> np.ndarray:
        """Gradient [N, 2] of the bilinear SDF at world points [N, 2] (unitless, dx and dy)."""
        i, j, tx, ty = self._cell(points)
        g = self.sdf.astype(np.float64)
        v00, v10, v01, v11 = g[j, i], g[j, i + 1], g[j + 1, i], g[j + 1, i + 1]
        gx = ((v10 - v00) * (1 - ty) + (v11 - v01) * ty) / self.resolution
        gy = ((v01 - v00) * (1 - tx) + (v11 - v10) * tx) / self.resolution
        return np.stack([gx, gy], 1)

    def exact_signed_distance(self, points: np.ndarray, chunk: int = 4096) -> np.ndarray:
        """Exact SDF [N] (m) to the union of primitives by brute force (for checks only)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        out = np.full(len(p), np.inf)
        for s in range(0, len(p), chunk):
            q = p[s : s + chunk]
            best = np.full(len(q), np.inf)
            if len(self.circles):
                d = np.hypot(
                    q[:, None, 0] - self.circles[None, :, 0],
                    q[:, None, 1] - self.circles[None, :, 1],
                )
                best = np.minimum(best, (d - self.circles[None, :, 2]).min(1))
            for b in self.boxes:
                best = np.minimum(best, box_sdf(q, b))
            for poly in self.polygons:
                best = np.minimum(best, polygon_sdf(q, poly))
            out[s : s + chunk] = best
        return out

    def occupied(self, points: np.ndarray) -> np.ndarray:
        """Exact occupancy [N] (bool) of world points [N, 2]: inside any primitive."""
        return self.exact_signed_distance(points) < 0

    def free_fraction(self) -> float:
        return float(1.0 - self.occupancy.mean())

    # ------------------------------------------------------------ identity/io
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays describing the world exactly (for storage and hashing)."""
        verts = np.concatenate(self.polygons, 0) if self.polygons else np.zeros((0, 2))
        offsets = np.cumsum([0] + [len(p) for p in self.polygons]).astype(np.int64)
        return {
            "bounds": np.asarray(self.bounds, dtype=np.float64),
            "resolution": np.asarray([self.resolution], dtype=np.float64),
            "circles": self.circles,
            "boxes": self.boxes,
            "polygon_vertices": verts,
            "polygon_offsets": offsets,
        }

    @classmethod
    def from_arrays(
        cls,
        arrays: dict[str, np.ndarray],
        family: str = "custom",
        seed: int = 0,
        params: dict[str, Any] | None = None,
    ) -> World:
        off = np.asarray(arrays["polygon_offsets"], dtype=np.int64)
        verts = np.asarray(arrays["polygon_vertices"], dtype=np.float64).reshape(-1, 2)
        polys = [verts[off[i] : off[i + 1]] for i in range(len(off) - 1)]
        return cls(
            bounds=tuple(np.asarray(arrays["bounds"], dtype=np.float64).tolist()),
            circles=arrays["circles"],
            boxes=arrays["boxes"],
            polygons=polys,
            resolution=float(np.asarray(arrays["resolution"]).reshape(-1)[0]),
            family=family,
            seed=seed,
            params=dict(params or {}),
        )

    @property
    def content_hash(self) -> str:
        """SHA-256 (hex, 16 chars) of the geometry, bounds and resolution: identifies a world."""
        h = hashlib.sha256()
        for k, v in self.to_arrays().items():
            h.update(k.encode())
            h.update(
                np.ascontiguousarray(
                    v, dtype=np.float64 if v.dtype.kind == "f" else np.int64
                ).tobytes()
            )
        return h.hexdigest()[:16]

    def describe(self) -> dict[str, Any]:
        return {
            "family": self.family,
            "seed": self.seed,
            "params": self.params,
            "bounds": list(self.bounds),
            "resolution": self.resolution,
            "shape": [self.ny, self.nx],
            "circles": len(self.circles),
            "boxes": len(self.boxes),
            "polygons": len(self.polygons),
            "free_fraction": round(self.free_fraction(), 4),
            "hash": self.content_hash,
        }

    def __repr__(self) -> str:
        return f"World({json.dumps(self.describe())})"
