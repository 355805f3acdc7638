"""Moving obstacles from consecutive LiDAR scans, and the planner's checks against them.

The planner sees only scans. :class:`MotionTracker` finds what moves in them:

1. **Segments.** The scan's hit points, in beam order, are cut where a beam has no return or
   two neighbouring hits are more than ``gap`` m apart. A segment is a *foreground blob* when
   its chord is at most ``max_extent`` m, it has at least ``min_points`` hits and both its ends
   are occlusion edges in front of what lies beside them (the neighbouring beam has no return
   or hits farther away), so a wall piece cut out by a pedestrian in front of it is not one,
   nor is a segment clipped by the field of view.
2. **Centres.** A blob is a body's visible near side, taken as a disc: its radius is half
   the chord between its end hits (at least ``min_radius``) and its centre lies on the
   bearing of the hits' mean, one radius beyond the nearest hit.
3. **Tracks.** Each blob is matched to the nearest track (world frame) predicted one cycle
   ahead within ``gate`` m, greedily by distance. A match gives a raw velocity, the centre's
   displacement over the time between scans. When it agrees with the track's previous raw
   velocity (within ``jitter`` m/s) it joins the track's estimate, a running mean over the
   last ``window`` agreeing ones; otherwise the estimate starts again from it. Unmatched
   tracks are dropped, unmatched blobs start new tracks.

A track is a **mover** once more than ``min_agree`` raw velocities in a row agree and its
estimate is at least ``min_speed`` m/s; speeds are capped at ``max_speed``. The agreement
test is what keeps static obstacles out: the centre of a box or pillar jumps when the robot's
viewpoint uncovers a corner or an occlusion edge moves, once, and then stands (a 0.8 m/s
jump followed by zeros), while a pedestrian's displacements repeat.

The planner predicts each mover at constant velocity for up to ``horizon`` s
(:func:`predicted_gap`): a trajectory point at time t must keep the robot's footprint
``margin`` m clear of the mover's disc at t, or, when the robot is already closer than that,
not come closer than now. The selection cost (and the CEM's elite cost) adds ``cost`` x the
mean of ``max(0, 1 - gap / safe_distance)``. With ``keep_hits`` (default) a mover's hits also
stay scan points of the static checks, so the robot keeps clear of where a pedestrian is now
as well as of where it will be; without, its predicted disc alone stands for it (measured
worse: more pedestrian contacts, docs/evaluation.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from autopath_data.config import check_settings, setting


@dataclass(frozen=True)
class MotionConfig:
    """Moving-obstacle tracking and prediction (see the module docstring; m, s, m/s).

    ``enabled``: off = every obstacle is static (the planner before issue 16's crowd work).
    ``period``: seconds between cycles when ``Planner.plan`` gets no time stamp. ``cost``: the
    selection cost's weight on ``mean_t max(0, 1 - gap_t / safe_distance)`` over the
    prediction, gap_t the footprint's distance to the nearest predicted mover disc.
    """

    enabled: bool = True
    gap: float = setting(0.2, gt=0, le=10, unit="m")
    max_extent: float = setting(1.0, gt=0, le=20, unit="m")
    min_points: int = setting(3, ge=1, le=10**5)
    min_radius: float = setting(0.15, ge=0, le=5, unit="m")
    gate: float = setting(0.5, gt=0, le=20, unit="m")
    jitter: float = setting(0.5, gt=0, le=50, unit="m/s")
    window: int = setting(5, ge=1, le=1000)
    min_agree: int = setting(2, ge=1, le=1000)
    min_speed: float = setting(0.25, ge=0, le=20, unit="m/s")
    max_speed: float = setting(2.5, gt=0, le=50, unit="m/s")
    horizon: float = setting(1.0, ge=0, le=60, unit="s")
    margin: float = setting(0.05, ge=0, le=5, unit="m")
    safe_distance: float = setting(0.5, gt=0, le=10, unit="m")
    cost: float = setting(1.0, ge=0, le=1e6)
    keep_hits: bool = True
    period: float = setting(0.1, gt=0, le=60, unit="s")

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class Movers:
    """Moving bodies of one cycle: ``centres`` / ``velocities`` [M, 2] (m, m/s) and ``radii``
    [M] (m), in the frame they were asked for; ``beams`` [B] bool: the scan's beams that hit
    them (empty when not from a scan)."""

    centres: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray
    beams: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    def __len__(self) -> int:
        return len(self.radii)

    def table(self) -> np.ndarray:
        """[M, 5]: x, y, vx, vy, radius."""
        return np.column_stack([self.centres, self.velocities, self.radii]).reshape(-1, 5)

    @staticmethod
    def empty() -> Movers:
        return Movers(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))


def blobs(points: np.ndarray, config: MotionConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centres [N, 2], radii [N], label [B]) of the scan's foreground blobs, in the frame of
    ``points`` [B, 2] (beam order, NaN = no return; the sensor at the origin); ``label`` is
    each beam's blob index (-1: none)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    b = len(p)
    ok = np.isfinite(p).all(1)
    label = np.full(b, -1, np.int64)
    if b == 0 or not ok.any():
        return np.zeros((0, 2)), np.zeros(0), label
    rng = np.where(ok, np.hypot(p[:, 0], p[:, 1]), np.inf)
    step = np.full(b, np.inf)
    step[1:] = np.hypot(*(p[1:] - p[:-1]).T)
    brk = ~ok | ~(step <= config.gap)  # True where a new segment (or nothing) starts
    seg = np.cumsum(brk) - 1
    out_c, out_r = [], []
    idx = np.flatnonzero(ok)
    for s in np.unique(seg[idx]):
        members = idx[seg[idx] == s]
        i, j = int(members[0]), int(members[-1])
        if len(members) < config.min_points or i == 0 or j == b - 1:
            continue  # too few hits, or clipped by the field of view
        if not (rng[i - 1] > rng[i] and rng[j + 1] > rng[j]):
            continue  # an end is hidden behind something nearer: not a whole body
        half = 0.5 * math.hypot(*(p[j] - p[i]))
        if 2.0 * half > config.max_extent:
            continue
        mean = p[members].mean(0)
        d = math.hypot(*mean)
        u = mean / d if d > 0 else np.zeros(2)
        label[members] = len(out_c)
        out_c.append(u * (float(rng[members].min()) + half))
        out_r.append(max(half, config.min_radius))
    if not out_c:
        return np.zeros((0, 2)), np.zeros(0), label
    return np.array(out_c), np.array(out_r), label


class MotionTracker:
    """Tracks of the scan's foreground blobs over cycles (world frame); see the module
    docstring. ``reset()`` forgets them (a new episode)."""

    def __init__(self, config: MotionConfig | None = None):
        self.config = config if config is not None else MotionConfig()
        self.reset()

    def reset(self) -> None:
        self._t: float | None = None
        self._c = np.zeros((0, 2))  # centres (world)
        self._v = np.zeros((0, 2))  # velocity estimates
        self._raw = np.zeros((0, 2))  # the last displacement / dt
        self._n = np.zeros(0, np.int64)  # displacements in a row that agree (0: new track)

    def update(self, points: np.ndarray, pose: tuple[float, float, float], t: float) -> Movers:
        """Feed one scan: ``points`` [B, 2] robot frame (beam order, NaN = no return) taken at
        ``pose`` (x, y, yaw; world) at time ``t`` (s). Returns this cycle's movers in the
        robot frame."""
        cfg = self.config
        x, y, yaw = (float(v) for v in pose)
        c, s = math.cos(yaw), math.sin(yaw)
        centres_r, radii, label = blobs(points, cfg)
        cx, cy = centres_r[:, 0], centres_r[:, 1]
        cw = np.column_stack([x + c * cx - s * cy, y + s * cx + c * cy]).reshape(-1, 2)
        dt = None if self._t is None else float(t) - self._t
        n = len(cw)
        vel, raw = np.zeros((n, 2)), np.zeros((n, 2))
        count = np.zeros(n, np.int64)
        if dt is not None and dt > 0 and len(self._c) and n:
            pred = self._c + self._v * dt
            d = np.hypot(*(cw[:, None] - pred[None]).transpose(2, 0, 1))  # [n, tracks]
            order = np.argsort(d, axis=None, kind="stable")
            used_b, used_t = np.zeros(n, bool), np.zeros(len(pred), bool)
            for flat in order:
                i, k = divmod(int(flat), len(pred))
                if d[i, k] > cfg.gate:
                    break
                if used_b[i] or used_t[k]:
                    continue
                used_b[i] = used_t[k] = True
                raw[i] = (cw[i] - self._c[k]) / dt
                agree = self._n[k] > 0 and math.hypot(*(raw[i] - self._raw[k])) <= cfg.jitter
                if agree:  # running mean over the last ``window`` agreeing displacements
                    count[i] = self._n[k] + 1
                    vel[i] = self._v[k] + (raw[i] - self._v[k]) / min(count[i], cfg.window)
                else:  # a new track's first displacement, or a jump: start again
                    count[i], vel[i] = 1, raw[i]
        speed = np.hypot(vel[:, 0], vel[:, 1])
        cap = np.minimum(1.0, cfg.max_speed / np.maximum(speed, 1e-12))
        vel *= cap[:, None]
        self._t, self._c, self._v, self._raw, self._n = float(t), cw, vel, raw, count
        moving = (count > cfg.min_agree) & (speed >= cfg.min_speed)
        v_r = np.column_stack([c * vel[:, 0] + s * vel[:, 1], -s * vel[:, 0] + c * vel[:, 1]])
        beams = (label >= 0) & np.append(moving, False)[label]
        return Movers(centres_r[moving], v_r.reshape(-1, 2)[moving], radii[moving], beams)


def predicted_gap(pos: np.ndarray, times: np.ndarray, movers: Movers, radius: float,
                  horizon: float) -> np.ndarray:  # fmt: skip
    """Gap [T', C] (m) between a footprint disc of ``radius`` on trajectories ``pos`` [T, C, 2]
    and the nearest mover disc predicted at constant velocity, at the times ``times`` [T]
    (s from now) up to ``horizon`` (T' of them; inf without movers). Same frame for both."""
    k = int(np.searchsorted(times, horizon, side="right"))
    p = pos[:k]
    if not len(movers) or k == 0:
        return np.full(p.shape[:2], np.inf)
    t = np.asarray(times[:k], dtype=np.float64)
    at = movers.centres[None] + t[:, None, None] * movers.velocities[None]  # [T', M, 2]
    d = np.hypot(p[:, :, None, 0] - at[:, None, :, 0], p[:, :, None, 1] - at[:, None, :, 1])
    return (d - movers.radii[None, None]).min(2) - radius


def dynamic_ok(gap: np.ndarray, margin: float) -> np.ndarray:
    """bool [C]: every predicted gap [T', C] after the first point keeps ``margin`` m, or, where
    the first point (now) is already closer, is no smaller than now."""
    if gap.shape[0] < 2:
        return np.ones(gap.shape[1], bool)
    need = np.minimum(margin, gap[0])
    return (gap[1:] >= need[None] - 1e-9).all(0)


def dynamic_cost(gap: np.ndarray, safe: float) -> np.ndarray:
    """[C]: mean over the predicted points of ``max(0, 1 - gap / safe)``."""
    if gap.shape[0] < 2:
        return np.zeros(gap.shape[1])
    return np.maximum(0.0, 1.0 - gap[1:] / safe).mean(0)
