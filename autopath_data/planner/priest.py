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


@nb.njit(cache=True)
def _clip_norm(x, lim, out):
    # out[k] = x[k] scaled down to norm <= lim (rows of [M, 2])
    for k in range(x.shape[0]):
        a, b = x[k, 0], x[k, 1]
        n2 = a * a + b * b
        if n2 > lim * lim:
            f = lim / math.sqrt(n2)
            out[k, 0] = a * f
            out[k, 1] = b * f
        else:
            out[k, 0] = a
            out[k, 1] = b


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

    def __len__(self) -> int:
        return len(self.points)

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
        i = int(math.floor((math.atan2(y, x) - ang0) / res))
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
        b = np.arctan2(pos[..., 1], pos[..., 0])
        k = np.floor((b - self.ang0) / self.res).astype(np.int64)
        n = len(self.r_vis)
        if self.full:
            k %= n
            lim = self.r_vis[k]
        else:
            inside = (k >= 0) & (k < n)
            blind = self.blind_range if self.blind_range > 0 else np.inf
            lim = np.where(inside, self.r_vis[np.clip(k, 0, n - 1)], blind)
        return np.hypot(pos[..., 0], pos[..., 1]) > lim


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
        self.G = self.m_lin @ self.BtW  # [n1, 3N]
        self.a_eq = a_eq

    def _targets(self, pva: np.ndarray, obstacles: ObstacleSet | None, vis: Visibility | None):
        # pva [3N, C, 2] -> targets Z [3N, C, 2]
        N = self.N
        z = np.empty_like(pva)
        pos = pva[:N]
        q = pos.reshape(-1, 2)
        if vis is not None:
            q = vis.pull(q, self.pull_margin)
        if obstacles is not None and len(obstacles):
            _, q, _ = obstacles.query(q, distance=False)
        z[:N] = q.reshape(pos.shape)
        z[0] = pos[0]  # the fixed start is exempt
        C = pva.shape[1]
        _clip_norm(pva[N : 2 * N].reshape(N * C, 2), self.v_max, z[N : 2 * N].reshape(N * C, 2))
        _clip_norm(pva[2 * N :].reshape(N * C, 2), self.a_max, z[2 * N :].reshape(N * C, 2))
        return z

    def run(self, cbar: np.ndarray, b_eq: np.ndarray, obstacles: ObstacleSet | None,
            iters: int, visibility: Visibility | None = None) -> Projected:  # fmt: skip
        """Project coefficients ``cbar`` [n + 1, C, 2] with ``iters`` steps; ``b_eq`` [3, 2]:
        the initial position, velocity and acceleration (robot frame). With ``visibility``,
        a point the scan did not see is first pulled back along its bearing in front of the
        seen surface (then pushed out of the obstacles), so ``push`` also measures how far a
        trajectory runs into unseen space."""
        n1, N = self.n1, self.N
        C = cbar.shape[1]
        cb = np.ascontiguousarray(cbar).reshape(n1, 2 * C)
        c_eq = (self.m_eq @ np.asarray(b_eq, dtype=np.float64)).reshape(n1, 1, 2)
        c_eq = np.broadcast_to(c_eq, (n1, C, 2)).reshape(n1, 2 * C)
        lin = self.rho_proj * cb
        pva = (self.B @ cb).reshape(3 * N, C, 2)
        z = self._targets(pva, obstacles, visibility)
        res = pva - z
        lam = -(self.BtW @ res.reshape(3 * N, 2 * C))
        c = cb
        for _ in range(iters):
            c = self.m_lin @ (lin + lam) + self.G @ z.reshape(3 * N, 2 * C) + c_eq
            pva = (self.B @ c).reshape(3 * N, C, 2)
            z = self._targets(pva, obstacles, visibility)
            res = pva - z
            lam -= self.BtW @ res.reshape(3 * N, 2 * C)
        r2 = res[..., 0] ** 2 + res[..., 1] ** 2  # [3N, C]
        blocks = r2.reshape(3, N, C)
        pos, vel, acc = pva[:N], pva[N : 2 * N], pva[2 * N :]
        sp = np.sqrt(vel[..., 0] ** 2 + vel[..., 1] ** 2)
        ac = np.sqrt(acc[..., 0] ** 2 + acc[..., 1] ** 2)
        return Projected(
            coeffs=c.reshape(n1, C, 2),
            pos=pos,
            vel=vel,
            acc=acc,
            push=np.sqrt(blocks[0].max(0)),
            speed_excess=np.maximum(sp.max(0) - self.v_max, 0.0),
            accel_excess=np.maximum(ac.max(0) - self.a_max, 0.0),
            residual=np.sqrt(blocks.sum(1)).sum(0),
        )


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
    m, _, _ = obstacles.query(pos.reshape(-1, 2), distance=False)
    return np.maximum(1.0 - m.reshape(pos.shape[:2]), 0.0).sum(0)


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
            m_new = (w[:, None] * ce).sum(0) / w.sum()
            d = ce - m_new
            c_new = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / w.sum()
            s = opt.smoothing
            mean_prev = (1 - s) * mean_prev + s * m_new
            cov_prev = (1 - s) * cov_prev + s * c_new
            fresh = C - e
            draws = _gaussian_draws(mean_prev, cov_prev, opt.upsample * fresh, rng)
            dc = draws.reshape(-1, 2, n1)  # [D, 2, n1]
            sub = P[::2]
            pos = np.einsum("tk,dck->tdc", sub, dc)  # [N/2, D, 2]
            pen = obstacle_penalty(pos, obstacles)
            best = np.argsort(pen, kind="stable")[:fresh]
            new = np.transpose(dc[best], (2, 0, 1))  # [n1, fresh, 2]
            batch = np.ascontiguousarray(np.concatenate([ep.coeffs, new], axis=1))
            origin = np.concatenate([origin[elite], np.full(fresh, -1)])
        if proj is None:  # outer = 0: the seeds as they are, measured by a 0-step projection
            proj = self.projection.run(batch, b_eq, obstacles, 0, visibility)
        return proj, origin
