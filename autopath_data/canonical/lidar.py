"""Simulated planar LiDAR by exact ray / primitive intersection (world frame in, robot frame out).

Every circle, box edge and polygon edge of the world is an analytic element. For each pose the
kernel visits the elements within reach, enumerates only the beams inside the element's angular
extent (its bounding circle as seen from the sensor) and keeps, per beam, the nearest
intersection at range >= ``range_min``. Exact, so invariant to rigid motions of the whole scene
to float precision, and O(beams x depth complexity) per pose. Compiled with numba.

Ranges: float32 [N, B] (m); a beam with no return (nothing within ``range_max``, or dropped)
reads ``inf``. ``points`` turns ranges into robot-frame points [N, B, 2], NaN for no return.
The canonical transform traces with ``window`` set: only beams pointing into the window's half
plane and only up to the window's reach (4.70 m by default) are traced, the rest read ``inf``;
``range_max`` is still respected.

Blind sector: with ``fov_deg`` < 360 the robot-frame directions outside [-fov/2, fov/2] return
nothing (90 deg behind the robot for the Hokuyo). :func:`blind_window_fraction` says how much
of a goal-aligned window falls in it, from ``psi`` (the goal direction in the robot frame).
"""

from __future__ import annotations

import math
import weakref

import numba as nb
import numpy as np

from autopath_data.canonical.config import LidarConfig
from autopath_data.errors import ConfigError
from autopath_data.worlds.primitives import box_corners
from autopath_data.worlds.world import World

_ELEMENTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def world_elements(world: World) -> tuple[np.ndarray, np.ndarray]:
    """(circles [C, 3], segments [S, 4] as x0, y0, x1, y1) of a world (cached per object)."""
    got = _ELEMENTS.get(world)
    if got is not None and got[0] == world.content_hash:
        return got[1], got[2]
    segs = []
    if len(world.boxes):
        c = box_corners(world.boxes)
        segs.append(np.concatenate([c, np.roll(c, -1, axis=1)], -1).reshape(-1, 4))
    for p in world.polygons:
        segs.append(np.concatenate([p, np.roll(p, -1, axis=0)], -1))
    seg = np.ascontiguousarray(np.concatenate(segs, 0) if segs else np.zeros((0, 4)))
    circ = np.ascontiguousarray(world.circles, dtype=np.float64).reshape(-1, 3)
    _ELEMENTS[world] = (world.content_hash, circ, seg)
    return circ, seg


@nb.njit(cache=True, inline="always")
def _beam_span(phi, half, ang0, res, nbeams, out2):
    # Beams k (two index copies for the 2 pi wrap) whose angle ang0 + (k + .5) res lies in
    # [phi - half, phi + half]; writes (k0, k1, k0b, k1b), inclusive.
    two_pi = 2.0 * math.pi
    u = (phi - half - ang0 - 0.5 * res) % two_pi
    out2[0] = max(int(math.ceil(u / res)), 0)
    out2[1] = min(int(math.floor((u + 2.0 * half) / res)), nbeams - 1)
    out2[2] = max(int(math.ceil((u - two_pi) / res)), 0)
    out2[3] = min(int(math.floor((u + 2.0 * half - two_pi) / res)), nbeams - 1)


@nb.njit(cache=True)
def _cast(px, py, yaw, circles, segs, ang0, res, nbeams, tmin, tmax, wyaw, use_window, win, out):
    n_pose = px.shape[0]
    cb = np.empty(nbeams)
    sb = np.empty(nbeams)
    for k in range(nbeams):
        cb[k] = math.cos(ang0 + (k + 0.5) * res)
        sb[k] = math.sin(ang0 + (k + 0.5) * res)
    span = np.empty(4, np.int64)
    ux = np.empty(nbeams)
    uy = np.empty(nbeams)
    ok = np.empty(nbeams, np.bool_)
    wx0, wy0, wx1, wy1 = win[0], win[1], win[2], win[3]
    for n in range(n_pose):
        ox, oy = px[n], py[n]
        cy, sy = math.cos(yaw[n]), math.sin(yaw[n])
        cw, sw = math.cos(wyaw[n]), math.sin(wyaw[n])
        for k in range(nbeams):
            out[n, k] = np.inf
            ux[k] = cy * cb[k] - sy * sb[k]
            uy[k] = sy * cb[k] + cy * sb[k]
            # in window mode only beams into the window's half plane x_s >= 0 are traced
            ok[k] = (not use_window) or (ux[k] * cw + uy[k] * sw >= -1e-9)
        n_el = circles.shape[0] + segs.shape[0]
        for e in range(n_el):
            if e < circles.shape[0]:
                ccx, ccy, rad = circles[e, 0], circles[e, 1], circles[e, 2]
            else:
                q = e - circles.shape[0]
                ccx = 0.5 * (segs[q, 0] + segs[q, 2])
                ccy = 0.5 * (segs[q, 1] + segs[q, 3])
                rad = 0.5 * math.hypot(segs[q, 2] - segs[q, 0], segs[q, 3] - segs[q, 1]) + 1e-9
            dx, dy = ccx - ox, ccy - oy
            d = math.hypot(dx, dy)
            if d - rad > tmax:
                continue
            if use_window:
                xs = cw * dx + sw * dy
                ys = -sw * dx + cw * dy
                if xs + rad < wx0 or xs - rad > wx1 or ys + rad < wy0 or ys - rad > wy1:
                    continue
            if d <= rad:
                span[0], span[1], span[2], span[3] = 0, nbeams - 1, 1, 0
            else:
                _beam_span(math.atan2(dy, dx) - yaw[n], math.asin(rad / d), ang0, res, nbeams, span)
            for part in range(2):
                for k in range(span[2 * part], span[2 * part + 1] + 1):
                    if not ok[k]:
                        continue
                    if e < circles.shape[0]:
                        b = dx * ux[k] + dy * uy[k]
                        disc = b * b - (d * d - rad * rad)
                        if disc < 0.0:
                            continue
                        sq = math.sqrt(disc)
                        t = b - sq
                        if t < tmin:
                            t = b + sq
                    else:
                        ax, ay = segs[q, 0] - ox, segs[q, 1] - oy
                        ex, ey = segs[q, 2] - segs[q, 0], segs[q, 3] - segs[q, 1]
                        den = ux[k] * ey - uy[k] * ex
                        if den == 0.0:
                            continue
                        t = (ax * ey - ay * ex) / den
                        s = (ax * uy[k] - ay * ux[k]) / den
                        if s < 0.0 or s > 1.0:
                            continue
                    if tmin <= t <= tmax and t < out[n, k]:
                        out[n, k] = t


class Lidar:
    """A planar LiDAR (see :class:`LidarConfig`); ``scan`` in the world, ``points`` robot frame."""

    def __init__(self, config: LidarConfig | None = None, **kwargs):
        self.config = config if config is not None else LidarConfig(**kwargs)
        self.angles = self.config.angles()

    @property
    def beams(self) -> int:
        return self.config.beams

    def scan(
        self,
        world: World,
        poses: np.ndarray,
        rng: np.random.Generator | None = None,
        window: tuple[float, float, float, float] | None = None,
        window_yaw: np.ndarray | None = None,
        discs: np.ndarray | None = None,
    ) -> np.ndarray:
        """Ranges [N, B] float32 (m, ``inf`` = no return) from world poses [N, 3] (x, y, yaw).

        ``window`` (xmin, ymin, xmax, ymax in the frame at ``window_yaw[N]``, world rad, origin
        at the pose): trace only beams and elements that can reach it, up to its far corner.
        ``discs`` [P, 3] (x, y, radius; m, world frame): more circles to see besides the
        world's (moving ones, e.g. pedestrians). Noise and dropout (if configured) need ``rng``.
        """
        cfg = self.config
        p = np.ascontiguousarray(np.asarray(poses, dtype=np.float64).reshape(-1, 3))
        circ, seg = world_elements(world)
        if discs is not None and len(discs):
            extra = np.asarray(discs, dtype=np.float64).reshape(-1, 3)
            circ = np.ascontiguousarray(np.concatenate([circ, extra], 0))
        out = np.empty((len(p), cfg.beams), dtype=np.float64)
        tmax = cfg.range_max
        use_window = window is not None
        win = np.asarray(window if use_window else (0.0, 0.0, 0.0, 0.0), dtype=np.float64)
        if use_window:
            reach = max(math.hypot(x, y) for x in win[[0, 2]] for y in win[[1, 3]])
            tmax = min(tmax, reach + 1e-6)
            wy = np.ascontiguousarray(np.asarray(window_yaw, dtype=np.float64).reshape(len(p)))
        else:
            wy = np.zeros(len(p))
        if len(p):
            _cast(p[:, 0].copy(), p[:, 1].copy(), p[:, 2].copy(), circ, seg,
                  math.radians(-0.5 * cfg.fov_deg), math.radians(cfg.resolution_deg),
                  cfg.beams, cfg.range_min, tmax, wy, use_window, win, out)  # fmt: skip
        if cfg.noise_std > 0 or cfg.dropout > 0:
            if rng is None:
                raise ConfigError("lidar", "noise_std / dropout need an rng")
            hit = np.isfinite(out)
            if cfg.noise_std > 0:
                noisy = out + rng.normal(0.0, cfg.noise_std, out.shape)
                out = np.where(hit, np.clip(noisy, cfg.range_min, cfg.range_max), out)
            if cfg.dropout > 0:
                out[rng.random(out.shape) < cfg.dropout] = np.inf
        return out.astype(np.float32)

    def points(self, ranges: np.ndarray) -> np.ndarray:
        """Robot-frame hit points [N, B, 2] (m) of ranges [N, B]; NaN where no return."""
        r = np.asarray(ranges, dtype=np.float32)
        r = np.where(np.isfinite(r), r, np.nan)
        c, s = np.cos(self.angles).astype(np.float32), np.sin(self.angles).astype(np.float32)
        return np.stack([r * c, r * s], -1)


def blind_window_fraction(lidar: LidarConfig, psi, config) -> np.ndarray:
    """Fraction [N] of the goal-aligned window's cells (``config``: a ``CanonicalConfig``)
    whose centre lies in the LiDAR's blind sector, for goal directions ``psi`` [N] (rad,
    robot frame; stored pairs: ``frame_yaw - pose yaw``). A cell at F_s bearing b is seen
    from the robot at b + psi; it is blind when that is outside [-fov/2, fov/2]. With the
    default window (bearings -89.5 .. 89.5 deg at the cell centres) and a 270 deg LiDAR the
    fraction is > 0 exactly when |psi| > about 45.5 deg.
    """
    psi = np.asarray(psi, dtype=np.float64).reshape(-1)
    if lidar.fov_deg >= 360.0:
        return np.zeros(len(psi))
    xs, ys = config.cell_centres()
    b = np.arctan2(*np.meshgrid(ys, xs, indexing="ij")).ravel()  # F_s bearings [ny * nx]
    half = math.radians(0.5 * lidar.fov_deg)
    out = np.empty(len(psi))
    for k in range(0, len(psi), 256):  # bounded memory
        a = (b[None] + psi[k : k + 256, None] + math.pi) % (2 * math.pi) - math.pi
        out[k : k + 256] = (np.abs(a) > half).mean(1)
    return out
