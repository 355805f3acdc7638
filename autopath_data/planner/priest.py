"""A PRIEST-like optimiser over Bernstein coefficients: CEM elite sampling alternated with a
projection onto the constraints by a fixed KKT solve (robot frame, metres, seconds).

The structure follows PRIEST (Rastgar et al., "PRIEST: Projection guided sampling-based
optimization", its ``mpc_expert.py``); the code is ours. Per candidate, with trajectory
``p = P c``, velocity ``v = Pdot c``, acceleration ``a = Pddot c`` (``c`` [n + 1, 2]):

Projection (``inner`` steps, all candidates at once). The problem
``min 1/2 rho_proj |c - c_bar|^2  s.t.  A_eq c = b_eq,  p_t outside every inflated scan point,
|v_t| <= v_max, |a_t| <= a_max`` is split with auxiliary targets (PRIEST's polar (alpha, d)
form) and multipliers ``lam``: each step solves the equality-constrained least squares

    min_c  rho_proj/2 |c - c_bar|^2 - lam.c + rho_obs/2 |P c - b_obs|^2
           + rho_ineq/2 (|Pdot c - b_v|^2 + |Pddot c - b_a|^2)   s.t.  A_eq c = b_eq

whose KKT matrix does not change, so its inverse is computed once per config and a step is two
matrix products; then the targets are the projections of the new trajectory (``b_v`` =
``v`` clipped to norm ``v_max``, ``b_a`` likewise, ``b_obs`` = the point moved onto the
boundary of the most violated inflated ellipse, along the ray from that scan point: PRIEST's
``d >= 1`` clamp), the residuals ``r = (p - b_obs, v - b_v, a - b_a)`` update
``lam -= rho A^T r``. ``A_eq`` fixes the initial position, velocity and acceleration; the end
is free. The trajectory's first point (fixed by ``A_eq``) is exempt from the obstacle
targets, so a robot already inside an inflation can still plan its way out.

Elite sampling (``outer`` rounds): after a projection the ``elites`` candidates with the
smallest residual norm form the elite set; their cost (``select.trajectory_costs``) weights
them by ``exp(-(J - min J) / temperature)``; the coefficient mean and covariance are smoothed
``(1 - s) old + s new`` (the first "old" is the unweighted moments of the seeds); then
``upsample * (batch - elites)`` coefficient vectors are drawn from that Gaussian and the
``batch - elites`` with the smallest obstacle penalty ``sum_t max(0, 1 - m_t)`` (m_t: the
ellipse metric to the nearest scan point, every second time step) join the elites as the
next batch. The last round's projection gives the refined batch.

Obstacles (:class:`ObstacleSet`): the scan's hit points within ``obstacle_range``, thinned to
one per ``voxel`` cell, bucketed on a grid of cells as large as the larger inflated semi-axis;
a numba kernel finds each query point's nearest point in the ellipse metric
``m = |((x - o_x) / a, (y - o_y) / b)|`` (a violation is m < 1) and in metres.

Speed (one cycle runs 28 target evaluations of 110 x 50 points): only the points whose
ellipse contains a query point can move it, so the projection looks them up in *ellipse
lists* (:meth:`ObstacleSet.ellipse_lists`: per cell of a fine grid, side a quarter of the
smaller semi-axis, the scan points whose ellipse reaches into the cell; exact: every point
with m < 1 is in the list of the query's cell, and the list keeps the bucket order, so ties
break as in the bucket search). The same lists, for the ellipses scaled by ``limit``, give a
metric exact below ``limit`` (:meth:`ObstacleSet.metric_below`: the CEM penalty, the
clearance cost). The projection keeps the x and y coordinates in separate rows ([.., 2, C])
so that the kernel's loops over the candidates vectorise; the beam of a bearing comes from a
polynomial atan2 and falls back to libm's only within 1e-6 rad of a beam edge, so the beam is
the one ``floor((atan2(y, x) - ang0) / res)`` gives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from autopath_data.planner.bernstein import BernsteinBasis
from autopath_data.planner.config import OptimizerConfig, PlatformConfig


# ---------------------------------------------------------------------- obstacles
@nb.njit(cache=True)
def _query(q, ox, oy, start, x0, y0, inv_s, nx, ny, ia, ib, rings, want_dist, metric, target,
           dist):  # fmt: skip
    # Per query point: the smallest ellipse metric m over the scan points within `rings`
    # cells, the point moved onto that ellipse's boundary when m < 1 (else itself), and the
    # smallest Euclidean distance (inf when no point is within reach).
    inf = np.inf
    for k in range(q.shape[0]):
        px, py = q[k, 0], q[k, 1]
        metric[k] = inf
        dist[k] = inf
        target[k, 0] = px
        target[k, 1] = py
        if not (px == px and py == py):
            continue
        fx = min(max((px - x0) * inv_s, -2.0 - rings), nx + 1.0 + rings)
        fy = min(max((py - y0) * inv_s, -2.0 - rings), ny + 1.0 + rings)
        ci, cj = int(math.floor(fx)), int(math.floor(fy))
        best_m2, best_d2, best = inf, inf, -1
        for j in range(max(cj - rings, 0), min(cj + rings + 1, ny)):
            for i in range(max(ci - rings, 0), min(ci + rings + 1, nx)):
                c = j * nx + i
                for p in range(start[c], start[c + 1]):
                    dx = px - ox[p]
                    dy = py - oy[p]
                    u = dx * ia
                    w = dy * ib
                    m2 = u * u + w * w
                    if m2 < best_m2:
                        best_m2 = m2
                        best = p
                    if want_dist:
                        d2 = dx * dx + dy * dy
                        if d2 < best_d2:
                            best_d2 = d2
        if best < 0:
            continue
        m = math.sqrt(best_m2)
        metric[k] = m
        dist[k] = math.sqrt(best_d2) if want_dist else inf
        if m < 1.0:
            if m < 1e-12:  # on the scan point itself: leave along +x
                target[k, 0] = ox[best] + 1.0 / ia
                target[k, 1] = oy[best]
            else:
                target[k, 0] = ox[best] + (px - ox[best]) / m
                target[k, 1] = oy[best] + (py - oy[best]) / m


@nb.njit(cache=True)
def _ellipse_cells(ox, oy, a, b, x0, h, n):
    # (start [n * n + 1], index [E]): for each cell (row j, column i; side h from (x0, x0)) of
    # an n x n grid, the scan points, ascending, whose ellipse of semi-axes (a, b) reaches
    # into the cell (the nearest point of the cell, slightly enlarged, has metric < 1).
    m = ox.shape[0]
    ia, ib = 1.0 / a, 1.0 / b
    eps = 1e-9
    lim = 1.0 + 1e-9
    start = np.zeros(n * n + 1, np.int64)
    index = np.empty(0, np.int64)
    fill = np.empty(0, np.int64)
    for sweep in range(2):  # 0: count per cell, 1: fill
        if sweep == 1:
            for c in range(n * n):
                start[c + 1] += start[c]
            index = np.empty(start[n * n], np.int64)
            fill = start[:-1].copy()
        for p in range(m):
            px, py = ox[p], oy[p]
            i0 = max(int(math.floor((px - a - x0) / h - eps)), 0)
            i1 = min(int(math.floor((px + a - x0) / h + eps)), n - 1)
            j0 = max(int(math.floor((py - b - x0) / h - eps)), 0)
            j1 = min(int(math.floor((py + b - x0) / h + eps)), n - 1)
            for j in range(j0, j1 + 1):
                ylo = x0 + j * h - eps
                dy = max(ylo - py, py - (ylo + h + 2 * eps), 0.0) * ib
                for i in range(i0, i1 + 1):
                    xlo = x0 + i * h - eps
                    dx = max(xlo - px, px - (xlo + h + 2 * eps), 0.0) * ia
                    if dx * dx + dy * dy < lim:
                        c = j * n + i
                        if sweep == 0:
                            start[c + 1] += 1
                        else:
                            index[fill[c]] = p
                            fill[c] += 1
    return start, index


@nb.njit(cache=True)
def _metric_below(q, ox, oy, start, index, x0, inv_h, n, ia, ib, lim, fill, out):
    # out[k] = the ellipse metric (semi-axes 1 / ia, 1 / ib) of q[k] to its nearest scan point
    # where it is < lim, else fill. The candidates are the scan points whose ellipse scaled
    # by lim reaches q's cell (_ellipse_cells): every point with m < lim is among them.
    for k in range(q.shape[0]):
        px, py = q[k, 0], q[k, 1]
        fi = (px - x0) * inv_h
        fj = (py - x0) * inv_h
        best_m2 = np.inf
        if fi >= 0.0 and fj >= 0.0 and fi < n and fj < n:  # False for NaN
            c = int(fj) * n + int(fi)
            for e in range(start[c], start[c + 1]):
                p = index[e]
                u = (px - ox[p]) * ia
                w = (py - oy[p]) * ib
                m2 = u * u + w * w
                if m2 < best_m2:
                    best_m2 = m2
        m = math.sqrt(best_m2)
        out[k] = m if m < lim else fill


# The projection's targets z [3N, 2, C] of pva [3N, 2, C] (positions, velocities,
# accelerations; x and y rows per time step, so the loops over the candidates vectorise), in
# three kernels (one fused kernel takes LLVM several times longer to compile): positions t > 0
# pulled in front of the seen surface (_pull_rows, as _pull), then moved onto the boundary of
# their most violated inflated scan point (_push_rows, as _query); t = 0 is itself; velocities
# and accelerations clipped to their norm bounds (_clip_rows).
@nb.njit(cache=True)
def _pull_rows(pva, z, N, frac, r_vis, ang0, res, blind, full, margin):
    # z[t] = pva[t] for t < N, or, for t > 0 beyond the visible range lim of its bearing, the
    # point at range max(lim - margin, 0) on the same bearing. frac [C]: scratch.
    nv = r_vis.shape[0]
    inv_res = 1.0 / res
    tol = _ATAN_TOL * inv_res
    z[0] = pva[0]
    for t in range(1, N):
        px, py = pva[t, 0], pva[t, 1]
        zx, zy = z[t, 0], z[t, 1]
        _bearing_fraction(px, py, ang0, inv_res, frac)
        for c in range(px.shape[0]):
            x, y = px[c], py[c]
            r = math.sqrt(x * x + y * y)
            if r != 0.0 and r == r:
                i = _exact_bin(frac[c], x, y, ang0, res, tol)
                if full:
                    lim = r_vis[i % nv]
                elif 0 <= i < nv:
                    lim = r_vis[i]
                else:
                    lim = blind
                if r > lim:
                    f = max(lim - margin, 0.0) / r
                    x = x * f
                    y = y * f
            zx[c] = x
            zy[c] = y


@nb.njit(cache=True)
def _push_rows(z, N, cells, lx, ly, start, x0, inv_h, n, ia, ib):
    # z[t], 0 < t < N, moved onto the boundary of the nearest scan point's ellipse when inside
    # it: the nearest in the ellipse metric among the ellipse list of its cell (lx / ly /
    # start of ObstacleSet.ellipse_points; start[n * n] is an empty cell), the first on ties.
    # cells [C]: scratch.
    empty = n * n
    for t in range(1, N):
        zx, zy = z[t, 0], z[t, 1]
        for c in range(zx.shape[0]):
            fi = (zx[c] - x0) * inv_h
            fj = (zy[c] - x0) * inv_h
            inside = (fi >= 0.0) & (fj >= 0.0) & (fi < n) & (fj < n)  # False for NaN
            cells[c] = (int(fj) * n + int(fi)) if inside else empty
        for c in range(zx.shape[0]):
            x, y = zx[c], zy[c]
            cell = cells[c]
            best_m2, best = np.inf, -1
            for e in range(start[cell], start[cell + 1]):
                u = (x - lx[e]) * ia
                w = (y - ly[e]) * ib
                m2 = u * u + w * w
                if m2 < best_m2:
                    best_m2 = m2
                    best = e
            if best_m2 < 1.0:  # sqrt(m2) < 1
                m = math.sqrt(best_m2)
                if m < 1e-12:  # on the scan point itself: leave along +x
                    zx[c] = lx[best] + 1.0 / ia
                    zy[c] = ly[best]
                else:
                    zx[c] = lx[best] + (x - lx[best]) / m
                    zy[c] = ly[best] + (y - ly[best]) / m


@nb.njit(cache=True, error_model="numpy")
def _clip_rows(pva, z, N, v_max, a_max):
    # z[t] = pva[t] scaled down to norm <= v_max (N <= t < 2N) or a_max (2N <= t < 3N)
    for t in range(N, 3 * N):
        lim = v_max if t < 2 * N else a_max
        lim2 = lim * lim
        ax, ay = pva[t, 0], pva[t, 1]
        zx, zy = z[t, 0], z[t, 1]
        for c in range(ax.shape[0]):
            a, b = ax[c], ay[c]
            n2 = a * a + b * b
            f = lim / math.sqrt(n2)
            over = n2 > lim2
            zx[c] = a * f if over else a
            zy[c] = b * f if over else b


def blind_sector_points(fov_deg: float, radius: float, spacing: float) -> np.ndarray:
    """Virtual obstacle points [M, 2] (robot frame) on the arc of ``radius`` (m) across the
    LiDAR's blind sector (robot-frame bearings outside [-fov/2, fov/2]), ``spacing`` m apart:
    unseen space behind the robot counts as occupied beyond ``radius``. Empty for a 360 deg
    LiDAR or radius 0."""
    if fov_deg >= 360.0 or radius <= 0:
        return np.zeros((0, 2))
    half = math.radians(0.5 * fov_deg)
    span = 2.0 * math.pi - 2.0 * half
    count = max(2, int(math.ceil(span * radius / max(spacing, 1e-3))) + 1)
    ang = half + np.linspace(0.0, span, count)
    return radius * np.stack([np.cos(ang), np.sin(ang)], -1)


class ObstacleSet:
    """Scan points (robot frame) inflated to ellipses of semi-axes ``inflation`` (m).

    ``points`` [B, 2] (NaN: no return); points farther than ``max_range`` (m) are dropped and
    the rest thinned to the first point in each ``voxel`` (m) cell (0: keep all).
    """

    def __init__(self, points: np.ndarray, inflation: tuple[float, float], voxel: float,
                 max_range: float):  # fmt: skip
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        p = p[np.isfinite(p).all(1)]
        p = p[np.hypot(p[:, 0], p[:, 1]) <= max_range]
        if voxel > 0 and len(p):
            keys = np.floor(p / voxel).astype(np.int64)
            _, first = np.unique(keys[:, 0] * 1_000_003 + keys[:, 1], return_index=True)
            p = p[np.sort(first)]
        self.points = p
        self.a, self.b = float(inflation[0]), float(inflation[1])
        self.cell = max(self.a, self.b)
        r = max_range + self.cell
        self.x0 = self.y0 = -r
        self.n = int(math.ceil(2 * r / self.cell)) + 1
        ci = np.floor((p[:, 0] - self.x0) / self.cell).astype(np.int64)
        cj = np.floor((p[:, 1] - self.y0) / self.cell).astype(np.int64)
        cell = np.clip(cj, 0, self.n - 1) * self.n + np.clip(ci, 0, self.n - 1)
        order = np.argsort(cell, kind="stable")
        self.ox = np.ascontiguousarray(p[order, 0])
        self.oy = np.ascontiguousarray(p[order, 1])
        self.start = np.searchsorted(cell[order], np.arange(self.n * self.n + 1)).astype(np.int64)
        self._lists: dict = {}

    def __len__(self) -> int:
        return len(self.points)

    #: side of the cells of the ellipse lists, as a fraction of the smaller (scaled) semi-axis
    LIST_CELL = 0.25

    def ellipse_lists(self, scale: float = 1.0):
        """(x0, 1 / h, n, start, index): for each cell of side h = ``LIST_CELL`` x the smaller
        semi-axis x ``scale`` of an n x n grid from (x0, x0) (the bucket grid's square, grown
        by the larger scaled semi-axis: every scaled ellipse lies inside), the scan points
        (ascending, the bucket order) whose inflated ellipse, scaled by ``scale``, reaches
        into it (built on first use per scale)."""
        key = float(scale)
        if key not in self._lists:
            a, b = key * self.a, key * self.b
            h = self.LIST_CELL * min(a, b)
            x0 = self.x0 - max(key - 1.0, 0.0) * self.cell
            n = int(math.ceil(-2.0 * x0 / h)) + 1
            start, index = _ellipse_cells(self.ox, self.oy, a, b, x0, h, n)
            self._lists[key] = (x0, 1.0 / h, n, start, index)
        return self._lists[key]

    def ellipse_points(self):
        """(lx, ly, start'): the scan points of :meth:`ellipse_lists` (scale 1) laid out list
        after list (coordinates, m), ``start'`` with one more empty cell at index n * n."""
        if "points" not in self._lists:
            _, _, _, start, index = self.ellipse_lists()
            self._lists["points"] = (self.ox[index], self.oy[index],
                                     np.append(start, start[-1]))  # fmt: skip
        return self._lists["points"]

    def metric_below(self, q: np.ndarray, limit: float = 1.0, fill: float = np.inf):
        """The ellipse metric [M] of query points [M, 2] to their nearest scan point where it
        is < ``limit``, else ``fill``: exact where it matters for ``max(0, 1 - m)`` (limit 1,
        fill 1) or a clearance capped at ``limit`` (fill inf)."""
        qq = np.ascontiguousarray(np.asarray(q, dtype=np.float64).reshape(-1, 2))
        out = np.empty(len(qq))
        if not len(self):
            out[:] = fill
            return out
        x0, inv_h, n, start, index = self.ellipse_lists(limit)
        _metric_below(qq, self.ox, self.oy, start, index, x0, inv_h, n, 1.0 / self.a,
                      1.0 / self.b, float(limit), float(fill), out)  # fmt: skip
        return out

    def query(self, q: np.ndarray, reach: float | None = None, distance: bool = True):
        """(metric [M], target [M, 2], distance [M] m) for query points [M, 2]: the nearest
        scan point in the ellipse metric (m < 1: inside its inflation), the point moved onto
        that ellipse's boundary (itself when outside every ellipse), and the Euclidean distance
        to the nearest scan point (all inf unless ``distance``). Points farther than ``reach``
        (m; default: the inflation, enough for the metric and the target) read ``inf``."""
        qq = np.ascontiguousarray(np.asarray(q, dtype=np.float64).reshape(-1, 2))
        m = len(qq)
        metric, dist = np.empty(m), np.empty(m)
        target = np.empty((m, 2))
        rings = 1 if reach is None else max(1, int(math.ceil(reach / self.cell)))
        grid = (self.x0, self.y0, 1.0 / self.cell, self.n, self.n)
        _query(qq, self.ox, self.oy, self.start, *grid, 1.0 / self.a, 1.0 / self.b, rings,
               distance, metric, target, dist)  # fmt: skip
        return metric, target, dist


# atan(u) ~ u * sum_k _ATAN[k] u^2k on [0, 1] (least squares, max error 4.1e-8 rad)
_ATAN = (0.9999994367748424, -0.333301063526933, 0.19948504835655276, -0.13915779666833483,
         0.09656194591096665, -0.05606228170885572, 0.021945958606708033,
         -0.004073120782247857)  # fmt: skip
_ATAN_TOL = 1e-6  # rad: farther than this from a beam edge, the polynomial's bin is exact


@nb.njit(cache=True, error_model="numpy")
def _bearing_fraction(x, y, ang0, inv_res, out):
    # out[k] ~ (atan2(y[k], x[k]) - ang0) / res to _ATAN's 4.1e-8 rad, by the polynomial and
    # the octant (branch-free, so the loop vectorises); NaN where x = y = 0.
    c = _ATAN
    for k in range(x.shape[0]):
        xk, yk = x[k], y[k]
        ax, ay = abs(xk), abs(yk)
        u = min(ax, ay) / max(ax, ay)
        u2 = u * u
        p = c[0] + u2 * (c[1] + u2 * (c[2] + u2 * (c[3] + u2 * (c[4] + u2 * (c[5] + u2 * (
            c[6] + u2 * c[7]))))))  # fmt: skip
        a = u * p
        a = 0.5 * math.pi - a if ay > ax else a
        a = math.pi - a if xk < 0.0 else a
        a = -a if yk < 0.0 else a
        out[k] = (a - ang0) * inv_res


@nb.njit(cache=True)
def _exact_bin(frac, x, y, ang0, res, tol):
    # floor((atan2(y, x) - ang0) / res) exactly: the approximate fraction's floor where it is
    # farther than tol from an integer (the polynomial's error is far below tol), else (and
    # for NaN) libm's atan2.
    if frac == frac:  # (np.floor: a float; an int / float mix makes LLVM take seconds)
        i = np.floor(frac)
        if frac - i > tol and i + 1.0 - frac > tol:
            return int(i)
    return int(np.floor((math.atan2(y, x) - ang0) / res))


@nb.njit(cache=True)
def _beam_index(x, y, ang0, res):
    # the beam of one point, by libm's atan2 (the vectorised kernels use _bearing_fraction)
    return int(math.floor((math.atan2(y, x) - ang0) / res))


@nb.njit(cache=True)
def _unseen(x, y, r_vis, ang0, res, blind, full, out, frac):
    # out[k] = |(x[k], y[k])| > the visible range of its bearing (see Visibility.unseen)
    n = r_vis.shape[0]
    inv_res = 1.0 / res
    _bearing_fraction(x, y, ang0, inv_res, frac)
    tol = _ATAN_TOL * inv_res
    for k in range(x.shape[0]):
        i = _exact_bin(frac[k], x[k], y[k], ang0, res, tol)
        if full:
            lim = r_vis[i % n]
        elif 0 <= i < n:
            lim = r_vis[i]
        else:
            lim = blind
        out[k] = math.hypot(x[k], y[k]) > lim


@nb.njit(cache=True)
def _pull(q, r_vis, ang0, res, blind, full, margin, out):
    # out[k] = q[k], or, when it lies beyond the visible range lim of its bearing, the point
    # at range max(lim - margin, 0) on the same bearing (pulled back in front of the surface).
    n = r_vis.shape[0]
    for k in range(q.shape[0]):
        x, y = q[k, 0], q[k, 1]
        out[k, 0] = x
        out[k, 1] = y
        r = math.sqrt(x * x + y * y)
        if r == 0.0 or not (r == r):
            continue
        i = _beam_index(x, y, ang0, res)
        if full:
            i = i % n
            lim = r_vis[i]
        elif 0 <= i < n:
            lim = r_vis[i]
        else:
            lim = blind
        if r > lim:
            f = max(lim - margin, 0.0) / r
            out[k, 0] = x * f
            out[k, 1] = y * f


class Visibility:
    """What one scan saw: a robot-frame point q is *unseen* when it lies farther than the
    visible range in its direction, ``|q| > r_vis(bearing(q))``, with ``r_vis`` the beam ranges
    min-filtered over ``window_deg`` (the footprint's angular width at about 1 m) and
    ``blind_range`` in the blind sector (everywhere visible when 0; no return within
    ``range_max``: visible up to it).
    Such a point is behind an obstacle's seen surface (or in the blind sector), where the scan
    cannot tell free from occupied."""

    def __init__(self, ranges: np.ndarray, fov_deg: float, resolution_deg: float,
                 range_max: float, window_deg: float, blind_range: float):  # fmt: skip
        from scipy.ndimage import minimum_filter1d

        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        r = np.where(np.isfinite(r), r, range_max)
        half = max(0, int(round(0.5 * window_deg / resolution_deg)))
        full = fov_deg >= 360.0
        if half:
            r = minimum_filter1d(r, 2 * half + 1, mode="wrap" if full else "nearest")
        self.r_vis = r
        self.ang0 = math.radians(-0.5 * fov_deg)
        self.res = math.radians(resolution_deg)
        self.full = full
        self.blind_range = float(blind_range)

    def pull(self, pos: np.ndarray, margin: float) -> np.ndarray:
        """Points [M, 2] with every unseen one moved along its bearing to ``margin`` (m) in
        front of the visible range (the projection's first step for obstacle targets)."""
        q = np.ascontiguousarray(pos, dtype=np.float64).reshape(-1, 2)
        out = np.empty_like(q)
        blind = self.blind_range if self.blind_range > 0 else np.inf
        _pull(q, self.r_vis, self.ang0, self.res, blind, self.full, float(margin), out)
        return out

    def unseen(self, pos: np.ndarray) -> np.ndarray:
        """bool [...] for robot-frame points [..., 2]."""
        pos = np.asarray(pos, dtype=np.float64)
        x = np.ascontiguousarray(pos[..., 0]).reshape(-1)
        y = np.ascontiguousarray(pos[..., 1]).reshape(-1)
        out = np.empty(len(x), dtype=bool)
        blind = self.blind_range if self.blind_range > 0 else np.inf
        _unseen(x, y, self.r_vis, self.ang0, self.res, blind, self.full, out, np.empty(len(x)))
        return out.reshape(pos.shape[:-1])


# --------------------------------------------------------------------- projection


@dataclass
class Projected:
    """A projected batch: coefficients [n + 1, C, 2], trajectory / velocity / acceleration
    [N, C, 2], and per candidate the obstacle push (m, the largest distance still to move),
    the speed and acceleration excess over the limits, and PRIEST's residual norm."""

    coeffs: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    push: np.ndarray
    speed_excess: np.ndarray
    accel_excess: np.ndarray
    residual: np.ndarray

    def take(self, idx: np.ndarray) -> Projected:
        return Projected(
            self.coeffs[:, idx], self.pos[:, idx], self.vel[:, idx], self.acc[:, idx],
            self.push[idx], self.speed_excess[idx], self.accel_excess[idx], self.residual[idx],
        )  # fmt: skip


class Projection:
    """The fixed-KKT projection of one config (basis, platform limits, weights)."""

    def __init__(self, basis: BernsteinBasis, platform: PlatformConfig, opt: OptimizerConfig):
        P, Pd, Pdd = basis.matrices
        n1, N = P.shape[1], P.shape[0]
        self.n1, self.N = n1, N
        self.v_max, self.a_max = platform.v_max, platform.a_max
        self.pull_margin = min(platform.inflation)
        self.rho_proj = opt.rho_proj
        a_eq = np.vstack([P[0], Pd[0], Pdd[0]])
        q = (opt.rho_proj * np.eye(n1) + opt.rho_obs * P.T @ P
             + opt.rho_ineq * (Pd.T @ Pd + Pdd.T @ Pdd))  # fmt: skip
        kkt = np.block([[q, a_eq.T], [a_eq, np.zeros((3, 3))]])
        kinv = np.linalg.inv(kkt)
        self.m_lin = np.ascontiguousarray(kinv[:n1, :n1])
        self.m_eq = np.ascontiguousarray(kinv[:n1, n1:])
        self.B = np.ascontiguousarray(np.vstack([P, Pd, Pdd]))  # [3N, n1]
        w = np.repeat([opt.rho_obs, opt.rho_ineq, opt.rho_ineq], N)
        self.BtW = np.ascontiguousarray(self.B.T * w)  # [n1, 3N]
        self.H = self.BtW @ self.B  # [n1, n1]
        self.a_eq = a_eq

    def _fill_targets(self, pva: np.ndarray, z: np.ndarray, obstacles: ObstacleSet | None,
                      vis: Visibility | None, frac: np.ndarray, cells: np.ndarray):  # fmt: skip
        # z [3N, 2, C] = the targets of pva [3N, 2, C] (_pull_rows, _push_rows, _clip_rows)
        N = self.N
        if vis is not None:
            blind = vis.blind_range if vis.blind_range > 0 else np.inf
            _pull_rows(pva, z, N, frac, vis.r_vis, vis.ang0, vis.res, blind, vis.full,
                       self.pull_margin)  # fmt: skip
        else:
            z[:N] = pva[:N]
        if obstacles is not None and len(obstacles) > 0:
            x0, inv_h, n, _, _ = obstacles.ellipse_lists()
            lx, ly, start = obstacles.ellipse_points()
            _push_rows(z, N, cells, lx, ly, start, x0, inv_h, n, 1.0 / obstacles.a,
                       1.0 / obstacles.b)  # fmt: skip
        _clip_rows(pva, z, N, self.v_max, self.a_max)

    def targets(self, pva: np.ndarray, obstacles: ObstacleSet | None,
                vis: Visibility | None = None) -> np.ndarray:  # fmt: skip
        """The projection targets z [3N, 2, C] of positions, velocities and accelerations
        ``pva`` [3N, 2, C] (x and y rows): see :func:`_pull_rows`."""
        pva = np.ascontiguousarray(pva, dtype=np.float64)
        C = pva.shape[2]
        z = np.empty_like(pva)
        self._fill_targets(pva, z, obstacles, vis, np.empty(C), np.empty(C, np.int64))
        return z

    def run(self, cbar: np.ndarray, b_eq: np.ndarray, obstacles: ObstacleSet | None,
            iters: int, visibility: Visibility | None = None) -> Projected:  # fmt: skip
        """Project coefficients ``cbar`` [n + 1, C, 2] with ``iters`` steps; ``b_eq`` [3, 2]:
        the initial position, velocity and acceleration (robot frame). With ``visibility``,
        a point the scan did not see is first pulled back along its bearing in front of the
        seen surface (then pushed out of the obstacles), so ``push`` also measures how far a
        trajectory runs into unseen space.

        A step is ``c = M (rho_proj c_bar + lam + B^T W z) + c_eq`` (M, c_eq: the fixed KKT
        inverse), ``z`` = the targets of ``B c``, ``lam += B^T W z - (B^T W B) c`` (PRIEST's
        ``lam -= B^T W (B c - z)``); B = [P; Pdot; Pddot]. The x and y columns are two blocks
        of C ([.., 2, C]), so the target kernel vectorises over the candidates."""
        n1, N = self.n1, self.N
        C = cbar.shape[1]
        cb = np.ascontiguousarray(np.transpose(cbar, (0, 2, 1)), dtype=np.float64)
        cb = cb.reshape(n1, 2 * C)
        c_eq = (self.m_eq @ np.asarray(b_eq, dtype=np.float64)).reshape(n1, 2, 1)
        c_eq = np.ascontiguousarray(np.broadcast_to(c_eq, (n1, 2, C))).reshape(n1, 2 * C)
        scratch = (np.empty(C), np.empty(C, np.int64))
        lin = self.rho_proj * cb
        pva = self.B @ cb  # [3N, 2C]
        pva3 = pva.reshape(3 * N, 2, C)
        z = np.empty((3 * N, 2, C))
        z2 = z.reshape(3 * N, 2 * C)
        self._fill_targets(pva3, z, obstacles, visibility, *scratch)
        u = self.BtW @ z2
        lam = u - self.H @ cb
        c = cb
        for _ in range(iters):
            c = self.m_lin @ (lin + lam + u) + c_eq
            np.matmul(self.B, c, out=pva)
            self._fill_targets(pva3, z, obstacles, visibility, *scratch)
            np.matmul(self.BtW, z2, out=u)
            lam += u - self.H @ c
        out = np.empty((3 * N, C, 2))  # pva with (x, y) last
        stats = np.empty((4, C))  # push, speed excess, acceleration excess, residual
        _summary(pva3, z, N, self.v_max, self.a_max, out, stats)
        return Projected(
            coeffs=np.ascontiguousarray(np.transpose(c.reshape(n1, 2, C), (0, 2, 1))),
            pos=out[:N],
            vel=out[N : 2 * N],
            acc=out[2 * N :],
            push=stats[0],
            speed_excess=stats[1],
            accel_excess=stats[2],
            residual=stats[3],
        )


@nb.njit(cache=True)
def _summary(pva, z, N, v_max, a_max, out, stats):
    # out [3N, C, 2] = pva [3N, 2, C] interleaved; per candidate c: stats[0] the largest
    # obstacle residual |p_t - z_t|, stats[1] / stats[2] the speed / acceleration excess over
    # v_max / a_max (>= 0), stats[3] PRIEST's residual norm: the sum over the three blocks of
    # sqrt(sum_t |pva_t - z_t|^2).
    C = pva.shape[2]
    for c in range(C):
        stats[0, c] = 0.0
        stats[3, c] = 0.0
    for blk in range(3):
        acc = np.zeros(C)
        top = np.zeros(C)
        for t in range(blk * N, (blk + 1) * N):
            for c in range(C):
                x, y = pva[t, 0, c], pva[t, 1, c]
                out[t, c, 0] = x
                out[t, c, 1] = y
                dx, dy = x - z[t, 0, c], y - z[t, 1, c]
                r2 = dx * dx + dy * dy
                acc[c] += r2
                if blk == 0:
                    top[c] = max(top[c], r2)
                else:
                    top[c] = max(top[c], math.sqrt(x * x + y * y))
        for c in range(C):
            stats[3, c] += math.sqrt(acc[c])
            if blk == 0:
                stats[0, c] = math.sqrt(top[c])
            else:
                stats[blk, c] = max(top[c] - (v_max if blk == 1 else a_max), 0.0)


def initial_conditions(v: float, omega: float) -> np.ndarray:
    """b_eq [3, 2]: position (0, 0), velocity (v, 0) and acceleration (0, v omega) in the robot
    frame at t = 0 (a unicycle moving along its heading)."""
    return np.array([[0.0, 0.0], [v, 0.0], [0.0, v * omega]])


# --------------------------------------------------------------------------- CEM
def _gaussian_draws(mean: np.ndarray, cov: np.ndarray, count: int, rng) -> np.ndarray:
    d = len(mean)
    cov = 0.5 * (cov + cov.T)
    jitter = 1e-9 * max(float(np.trace(cov)) / d, 1e-12)
    try:
        L = np.linalg.cholesky(cov + jitter * np.eye(d))
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(cov)
        L = V * np.sqrt(np.clip(w, 0.0, None))
    return mean + rng.standard_normal((count, d)) @ L.T


def obstacle_penalty(pos: np.ndarray, obstacles: ObstacleSet | None) -> np.ndarray:
    """sum_t max(0, 1 - m_t) [C] of trajectories [N, C, 2] (m_t: ellipse metric)."""
    if obstacles is None or not len(obstacles):
        return np.zeros(pos.shape[1])
    m = obstacles.metric_below(pos.reshape(-1, 2), 1.0, 1.0)
    return (1.0 - m.reshape(pos.shape[:2])).sum(0)


class Priest:
    """The refinement O(seed; K): ``refine(seeds, b_eq, obstacles, cost_fn, rng)``."""

    def __init__(self, basis: BernsteinBasis, platform: PlatformConfig, opt: OptimizerConfig):
        self.basis = basis
        self.opt = opt
        self.projection = Projection(basis, platform, opt)

    def refine(self, seeds: np.ndarray, b_eq: np.ndarray, obstacles: ObstacleSet | None,
               cost_fn, rng: np.random.Generator,
               visibility: Visibility | None = None) -> tuple[Projected, np.ndarray]:  # fmt: skip
        """Refine seed coefficients [C, n + 1, 2]; returns (the last projected batch, its
        origin [C]: the seed index each member descends from, -1 for a CEM draw).

        ``cost_fn(Projected) -> [C']`` is the elite cost (lower is better)."""
        opt = self.opt
        C = seeds.shape[0]
        n1 = seeds.shape[1]
        batch = np.ascontiguousarray(np.transpose(seeds, (1, 0, 2)))  # [n1, C, 2]
        origin = np.arange(C)
        flat = np.transpose(batch, (1, 2, 0)).reshape(C, 2 * n1)  # per candidate [x.., y..]
        mean_prev, cov_prev = flat.mean(0), np.cov(flat.T) if C > 1 else np.zeros((2 * n1,) * 2)
        proj = None
        P = self.basis.matrices[0]
        for it in range(opt.outer):
            proj = self.projection.run(batch, b_eq, obstacles, opt.inner, visibility)
            if it == opt.outer - 1:
                break
            e = min(opt.elites, C)
            elite = np.argsort(proj.residual, kind="stable")[:e]
            ep = proj.take(elite)
            cost = np.asarray(cost_fn(ep), dtype=np.float64)
            w = np.exp(-(cost - cost.min()) / opt.temperature)
            ce = np.transpose(ep.coeffs, (1, 2, 0)).reshape(e, 2 * n1)
            m_new = (w @ ce) / w.sum()
            d = ce - m_new
            c_new = ((w[:, None] * d).T @ d) / w.sum()
            s = opt.smoothing
            mean_prev = (1 - s) * mean_prev + s * m_new
            cov_prev = (1 - s) * cov_prev + s * c_new
            fresh = C - e
            draws = _gaussian_draws(mean_prev, cov_prev, opt.upsample * fresh, rng)
            dc = draws.reshape(-1, 2, n1)  # [D, 2, n1]
            sub = P[::2]
            pos = (sub @ dc.reshape(-1, n1).T).reshape(len(sub), -1, 2)  # [N/2, D, 2]
            pen = obstacle_penalty(pos, obstacles)
            best = np.argsort(pen, kind="stable")[:fresh]
            new = np.transpose(dc[best], (2, 0, 1))  # [n1, fresh, 2]
            batch = np.ascontiguousarray(np.concatenate([ep.coeffs, new], axis=1))
            origin = np.concatenate([origin[elite], np.full(fresh, -1)])
        if proj is None:  # outer = 0: the seeds as they are, measured by a 0-step projection
            proj = self.projection.run(batch, b_eq, obstacles, 0, visibility)
        return proj, origin
