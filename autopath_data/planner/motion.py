"""Moving obstacles from consecutive LiDAR scans, and the planner's checks against them.

The planner sees only scans. :class:`MotionTracker` finds what moves in them:

1. **Segments.** The scan's hit points, in beam order, are cut where a beam has no return or
   two neighbouring hits are more than ``gap`` m apart (0.1 m; at 0.2 m, 17 % of the visible
   pedestrians near the robot merged with a neighbour or the wall behind, docs/planner.md).
2. **Blobs.** With ``shape = "circle"`` (default) a segment of at least ``min_points`` hits
   is a body when a circle fits it (:func:`fit_circles`): radius at most ``max_radius``, RMS
   residual at most ``fit_tolerance`` and centre beyond the hits (convex towards the
   sensor). The fit needs neither end of the body: a pedestrian half hidden behind another
   or cut by the field of view is found, at its true centre. A segment that fits no circle
   (or any, with ``shape = "chord"``) is a body by the *chord rule*: its chord is at most
   ``max_extent`` m and both its ends are occlusion edges in front of what lies beside them
   (the neighbouring beam has no return or hits farther away), so a wall piece cut out by a
   pedestrian in front of it is not one, nor is a segment clipped by the field of view; its
   disc has radius half the chord (at least ``min_radius``) and its centre on the bearing of
   the hits' mean, one radius beyond the nearest hit.
3. **Tracks.** Each blob is matched to the nearest track (world frame) predicted to the scan's
   time within ``gate`` m, greedily by distance. A match gives a raw velocity, the centre's
   displacement over the time since the track was last seen. When it agrees with the
   track's previous raw velocity (within ``jitter`` m/s) and the blob's radius with the
   track's (within ``radius_jitter`` m) it joins the track's estimate, a running mean over
   the last ``window`` agreeing ones; otherwise the estimate starts again from it. A track
   with no blob coasts at its velocity for up to ``coast`` scans (a pedestrian briefly
   hidden behind another); unmatched blobs start new tracks.

A track is a **mover** once more than ``min_agree`` raw velocities in a row agree and its
estimate is at least ``min_speed`` m/s (a coasting mover stays one, at its predicted place,
with no beams); speeds are capped at ``max_speed``. The agreement test is what keeps static
obstacles out: the centre of a box or pillar jumps when the robot's viewpoint uncovers a
corner or an occlusion edge moves, once, and then stands (a 0.8 m/s jump followed by zeros),
while a pedestrian's displacements repeat.

The planner predicts each mover at constant velocity for up to ``horizon`` s
(:func:`predicted_gap`): a trajectory point at time t must keep the robot's footprint
``margin`` m clear of the mover's disc at t, or, when the robot is already closer than that,
not come closer than now. The selection cost (and the CEM's elite cost) adds ``cost`` x the
mean (or, ``cost_reduce = "max"``, the maximum) of ``max(0, 1 - gap / safe_distance)`` over
the predictions up to ``cost_horizon`` s (default: ``horizon``). With ``keep_hits``
(default) a mover's hits also stay scan points of the static checks, so the robot keeps
clear of where a pedestrian is now as well as of where it will be; without, its predicted
disc alone stands for it (crowd55, 800 paired episodes: SR 0.834 without against 0.810 with,
p = 0.19, not established; kept on because a spurious mover would take real wall points out
of the static checks, docs/evaluation.md).

With ``prediction = "social_force"`` the movers are predicted by the social force model
instead (:func:`social_rollout`, settings :class:`SocialPrediction`): what a mover feels now
from the other movers, the robot and the static map's obstacles (pysocialforce's
Moussaid-Helbing social force and its obstacle force) is taken as balanced by its unseen
wish to go where it goes, and what is predicted is how those forces *change* over the
horizon: a mover in a steady flow keeps its velocity, one that nears the robot, a wall or
another mover turns and slows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from autopath_data.config import check_settings, setting


@dataclass(frozen=True)
class SocialPrediction:
    """The social force model of ``MotionConfig.prediction = "social_force"`` (m, s, m/s;
    :func:`social_rollout`). ``factor``, ``lambda_importance``, ``gamma``, ``n``, ``n_prime``:
    the Moussaid-Helbing social force among the movers, and from the robot (one more agent at
    its velocity now) when ``robot``; ``obstacle_factor`` x the sum of exp(-d /
    ``obstacle_sigma``) over the static scan points within ``obstacle_reach`` m of a mover's disc
    (d from the disc's edge): the obstacle force, a sum over points, so their density matters:
    the planner takes them from its static map (:meth:`~.planner.Planner.set_static_map`,
    outlines sampled every 0.1 m as pysocialforce samples its obstacle lines), not from the
    scan, which hides the wall behind each pedestrian (docs/planner.md). The defaults are
    pysocialforce's (1.1.x), so against the evaluation's crowd the model is the simulator's
    own, its pedestrians' goals and desired speeds unknown. A mover's speed is capped at
    ``speed_multiplier`` x its speed now (at least ``min_speed``; pysocialforce's cap on a
    pedestrian's speed is 1.3 x its preferred one). Integrated every ``step`` s."""

    step: float = setting(0.1, gt=0, le=1, unit="s")
    factor: float = setting(5.1, ge=0, le=1000)
    lambda_importance: float = setting(2.0, ge=0, le=100)
    gamma: float = setting(0.35, gt=0, le=100)
    n: float = setting(2.0, ge=0, le=100)
    n_prime: float = setting(3.0, ge=0, le=100)
    obstacle_factor: float = setting(10.0, ge=0, le=1000)
    obstacle_sigma: float = setting(0.2, gt=0, le=10, unit="m")
    obstacle_reach: float = setting(1.5, ge=0, le=20, unit="m")
    robot: bool = True
    relaxation_time: float = setting(0.5, ge=0, le=100, unit="s")
    speed_multiplier: float = setting(1.3, ge=1, le=10)
    min_speed: float = setting(0.3, ge=0, le=10, unit="m/s")

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class MotionConfig:
    """Moving-obstacle tracking and prediction (see the module docstring; m, s, m/s).

    ``enabled``: off = every obstacle is static (the planner before issue 16's crowd work).
    ``shape = "chord"``, ``gap = 0.2``, ``coast = 0`` and a large ``radius_jitter`` give the
    first tracker (chord rule only; its arrays are reproduced exactly).
    ``margin_growth``: the feasibility margin grows by this much per second of prediction
    (``margin + margin_growth * t``: a constant-velocity guess is less sure the further ahead).
    ``period``: seconds between cycles when ``Planner.plan`` gets no time stamp. ``cost``: the
    selection cost's weight on ``mean_t max(0, 1 - gap_t / safe_distance)`` over the
    prediction, gap_t the footprint's distance to the nearest predicted mover disc.
    ``cost_horizon`` (s): how far ahead that cost looks (0: ``horizon``, the feasibility
    test's); a longer one lets the robot give way early to what it need not yet avoid.
    ``cost_reduce``: ``"mean"`` over the predicted points, or ``"max"`` (the closest pass).
    ``prediction``: how movers are predicted, ``"constant_velocity"`` (default) or
    ``"social_force"`` (the model in ``social``, :func:`social_rollout`).
    ``back_off`` (m/s, 0 = off): when movers leave no feasible trajectory, the planner may also
    back straight off at up to this speed, as far as its own positions of the last
    ``back_off_memory`` s stay within ``back_off_tolerance`` m of the line behind it (ground
    its footprint has covered, so free of static obstacles in the LiDAR's blind sector too),
    when that keeps farther from the predicted movers than the other fallbacks (the robot's
    ``v_min`` must allow it).
    """

    enabled: bool = True
    gap: float = setting(0.1, gt=0, le=10, unit="m")
    max_extent: float = setting(1.0, gt=0, le=20, unit="m")
    shape: Literal["circle", "chord"] = setting("circle", choices=("circle", "chord"))
    max_radius: float = setting(0.6, gt=0, le=20, unit="m")
    fit_tolerance: float = setting(0.01, gt=0, le=5, unit="m")
    min_points: int = setting(3, ge=1, le=10**5)
    min_radius: float = setting(0.15, ge=0, le=5, unit="m")
    gate: float = setting(0.5, gt=0, le=20, unit="m")
    jitter: float = setting(0.5, gt=0, le=50, unit="m/s")
    radius_jitter: float = setting(0.05, gt=0, le=20, unit="m")
    window: int = setting(5, ge=1, le=1000)
    min_agree: int = setting(2, ge=1, le=1000)
    min_speed: float = setting(0.25, ge=0, le=20, unit="m/s")
    max_speed: float = setting(2.5, gt=0, le=50, unit="m/s")
    horizon: float = setting(1.0, ge=0, le=60, unit="s")
    margin: float = setting(0.05, ge=0, le=5, unit="m")
    margin_growth: float = setting(0.0, ge=0, le=10, unit="m/s")
    safe_distance: float = setting(0.5, gt=0, le=10, unit="m")
    cost: float = setting(1.0, ge=0, le=1e6)
    cost_horizon: float = setting(0.0, ge=0, le=60, unit="s")
    cost_reduce: Literal["mean", "max"] = setting("mean", choices=("mean", "max"))
    keep_hits: bool = True
    prediction: Literal["constant_velocity", "social_force"] = setting(
        "constant_velocity", choices=("constant_velocity", "social_force")
    )
    social: SocialPrediction = field(default_factory=lambda: SocialPrediction())
    back_off: float = setting(0.0, ge=0, le=10, unit="m/s")
    back_off_memory: float = setting(3.0, gt=0, le=600, unit="s")
    back_off_tolerance: float = setting(0.02, ge=0, le=1, unit="m")
    period: float = setting(0.1, gt=0, le=60, unit="s")
    coast: int = setting(3, ge=0, le=1000)

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class Movers:
    """Moving bodies of one cycle: ``centres`` / ``velocities`` [M, 2] (m, m/s) and ``radii``
    [M] (m), in the frame they were asked for; ``beams`` [B] bool: the scan's beams that hit
    them (empty when not from a scan). ``future`` [S + 1, M, 2]: predicted centres every
    ``step`` s from now (row 0 = now; None: constant velocity)."""

    centres: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray
    beams: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    future: np.ndarray | None = None
    step: float = 0.0

    def __len__(self) -> int:
        return len(self.radii)

    def at(self, times: np.ndarray) -> np.ndarray:
        """Predicted centres [T, M, 2] at ``times`` [T] (s from now, >= 0): constant velocity,
        or ``future`` interpolated linearly (past its end: at its last segment's velocity)."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        if self.future is None:
            return self.centres[None] + t[:, None, None] * self.velocities[None]
        f = self.future
        if len(f) < 2:
            return np.broadcast_to(f[:1], (len(t), *f.shape[1:])).copy()
        x = t / self.step
        i = np.clip(np.floor(x).astype(np.int64), 0, len(f) - 2)
        w = (x - i)[:, None, None]
        return f[i] + w * (f[i + 1] - f[i])

    def table(self) -> np.ndarray:
        """[M, 5]: x, y, vx, vy, radius."""
        return np.column_stack([self.centres, self.velocities, self.radii]).reshape(-1, 5)

    @staticmethod
    def empty() -> Movers:
        return Movers(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))


def fit_circles(p: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares circles (Kasa's algebraic fit, in each segment's centred coordinates)
    through the points ``p`` [N, 2] grouped by ``seg`` [N] (sorted, contiguous labels
    0..S-1): (centres [S, 2], radii [S], RMS radial residuals [S]); a degenerate segment
    (collinear or fewer than 3 points) gets an infinite radius."""
    starts = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
    n = np.diff(np.r_[starts, len(seg)]).astype(np.float64)

    def total(x: np.ndarray) -> np.ndarray:
        return np.add.reduceat(x, starts, axis=0)

    mean = total(p) / n[:, None]
    u, v = (p - mean[seg]).T
    suu, svv, suv = total(u * u), total(v * v), total(u * v)
    det = suu * svv - suv**2
    bu = 0.5 * (total(u**3) + total(u * v * v))
    bv = 0.5 * (total(v**3) + total(v * u * u))
    good = (n >= 3) & (det > 1e-12 * np.maximum((suu + svv) ** 2, 1e-300))
    with np.errstate(divide="ignore", invalid="ignore"):
        uc = np.where(good, (bu * svv - bv * suv) / det, 0.0)
        vc = np.where(good, (bv * suu - bu * suv) / det, 0.0)
    radius = np.where(good, np.sqrt(uc**2 + vc**2 + (suu + svv) / n), np.inf)
    centres = mean + np.column_stack([uc, vc])
    resid = np.hypot(*(p - centres[seg]).T) - np.where(good, radius, 0.0)[seg]
    rms = np.where(good, np.sqrt(total(resid**2) / n), np.inf)
    return centres, radius, rms


def blobs(points: np.ndarray, config: MotionConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centres [N, 2], radii [N], label [B]) of the scan's foreground blobs, in the frame of
    ``points`` [B, 2] (beam order, NaN = no return; the sensor at the origin); ``label`` is
    each beam's blob index (-1: none)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    b = len(p)
    ok = np.isfinite(p).all(1)
    label = np.full(b, -1, np.int64)
    empty = np.zeros((0, 2)), np.zeros(0), label
    if b == 0 or not ok.any():
        return empty
    rng = np.where(ok, np.hypot(p[:, 0], p[:, 1]), np.inf)
    step = np.full(b, np.inf)
    step[1:] = np.hypot(*(p[1:] - p[:-1]).T)
    brk = ~ok | ~(step <= config.gap)  # True where a new segment (or nothing) starts
    idx = np.flatnonzero(ok)
    seg = (np.cumsum(brk) - 1)[idx]
    seg = np.cumsum(np.r_[True, seg[1:] != seg[:-1]]) - 1  # 0..S-1 over the hits
    starts = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
    first, last = idx[starts], idx[np.r_[starts[1:], len(idx)] - 1]
    count = np.diff(np.r_[starts, len(idx)])
    # the chord rule: a whole body (both ends occlusion edges, inside the field of view)
    inside = (first > 0) & (last < b - 1)
    edge_lo = np.where(inside, rng[np.maximum(first - 1, 0)] > rng[first], False)
    edge_hi = np.where(inside, rng[np.minimum(last + 1, b - 1)] > rng[last], False)
    half = 0.5 * np.hypot(*(p[last] - p[first]).T)
    whole = inside & edge_lo & edge_hi & (2.0 * half <= config.max_extent)
    mean = np.add.reduceat(p[idx], starts, axis=0) / count[:, None]
    near = np.minimum.reduceat(rng[idx], starts)
    d = np.hypot(mean[:, 0], mean[:, 1])
    u = mean / np.maximum(d, 1e-12)[:, None]
    centre = u * (near + half)[:, None]
    radius = np.maximum(half, config.min_radius)
    keep = whole & (count >= config.min_points)
    if config.shape == "circle":  # a disc fitted to the hits, seen whole or not
        fc, fr, rms = fit_circles(p[idx], seg)
        convex = np.hypot(fc[:, 0], fc[:, 1]) > near  # the centre lies beyond the hits
        fit = (
            (count >= config.min_points)
            & (fr <= config.max_radius)
            & (rms <= config.fit_tolerance)
            & convex
        )
        centre = np.where(fit[:, None], fc, centre)
        radius = np.where(fit, np.maximum(fr, config.min_radius), radius)
        keep = keep | fit
    if not keep.any():
        return empty
    new_id = np.cumsum(keep) - 1
    label[idx] = np.where(keep[seg], new_id[seg], -1)
    return centre[keep], radius[keep], label


class MotionTracker:
    """Tracks of the scan's foreground blobs over cycles (world frame); see the module
    docstring. ``reset()`` forgets them (a new episode)."""

    def __init__(self, config: MotionConfig | None = None):
        self.config = config if config is not None else MotionConfig()
        self.reset()

    def reset(self) -> None:
        self._t: float | None = None  # time of the last scan
        self._c = np.zeros((0, 2))  # each track's last seen centre (world)
        self._seen = np.zeros(0)  # ... and when (s)
        self._v = np.zeros((0, 2))  # velocity estimates
        self._raw = np.zeros((0, 2))  # the last displacement / its time
        self._n = np.zeros(0, np.int64)  # displacements in a row that agree (0: new track)
        self._miss = np.zeros(0, np.int64)  # scans in a row without a match
        self._radius = np.zeros(0)  # each track's last blob radius (m)

    def update(self, points: np.ndarray, pose: tuple[float, float, float], t: float) -> Movers:
        """Feed one scan: ``points`` [B, 2] robot frame (beam order, NaN = no return) taken at
        ``pose`` (x, y, yaw; world) at time ``t`` (s). Returns this cycle's movers in the
        robot frame (coasting tracks included, with no beams)."""
        cfg = self.config
        t = float(t)
        x, y, yaw = (float(v) for v in pose)
        c, s = math.cos(yaw), math.sin(yaw)
        centres_r, radii, label = blobs(points, cfg)
        cx, cy = centres_r[:, 0], centres_r[:, 1]
        cw = np.column_stack([x + c * cx - s * cy, y + s * cx + c * cy]).reshape(-1, 2)
        n, m = len(cw), len(self._c)
        vel, raw = np.zeros((n, 2)), np.zeros((n, 2))
        count = np.zeros(n, np.int64)
        matched = np.zeros(m, bool)
        if self._t is not None and t > self._t and m and n:
            age = t - self._seen  # > 0: every track was last seen at an earlier scan
            pred = self._c + self._v * age[:, None]
            d = np.hypot(*(cw[:, None] - pred[None]).transpose(2, 0, 1))  # [n, tracks]
            order = np.argsort(d, axis=None, kind="stable")
            used_b = np.zeros(n, bool)
            for flat in order:
                i, k = divmod(int(flat), m)
                if d[i, k] > cfg.gate:
                    break
                if used_b[i] or matched[k]:
                    continue
                used_b[i] = matched[k] = True
                raw[i] = (cw[i] - self._c[k]) / age[k]
                agree = (
                    self._n[k] > 0
                    and math.hypot(*(raw[i] - self._raw[k])) <= cfg.jitter
                    and abs(radii[i] - self._radius[k]) <= cfg.radius_jitter
                )
                if agree:  # running mean over the last ``window`` agreeing displacements
                    count[i] = self._n[k] + 1
                    vel[i] = self._v[k] + (raw[i] - self._v[k]) / min(count[i], cfg.window)
                else:  # a new track's first displacement, or a jump: start again
                    count[i], vel[i] = 1, raw[i]
        speed = np.hypot(vel[:, 0], vel[:, 1])
        cap = np.minimum(1.0, cfg.max_speed / np.maximum(speed, 1e-12))
        vel *= cap[:, None]
        moving = (count > cfg.min_agree) & (speed >= cfg.min_speed)
        # tracks not seen this scan coast at their velocity for up to ``coast`` scans
        keep = ~matched & (self._miss < cfg.coast)
        if self._t is not None and not t > self._t:
            keep[:] = False  # no time passed: start again from this scan
        k_c, k_seen, k_v, k_n = self._c[keep], self._seen[keep], self._v[keep], self._n[keep]
        k_r = self._radius[keep]
        ghost = (k_n > cfg.min_agree) & (np.hypot(k_v[:, 0], k_v[:, 1]) >= cfg.min_speed)
        self._c = np.concatenate([cw, k_c])
        self._seen = np.concatenate([np.full(n, t), k_seen])
        self._v = np.concatenate([vel, k_v])
        self._raw = np.concatenate([raw, self._raw[keep]])
        self._n = np.concatenate([count, k_n])
        self._miss = np.concatenate([np.zeros(n, np.int64), self._miss[keep] + 1])
        self._radius = np.concatenate([radii, k_r])
        self._t = t
        ghost_r = _to_robot(k_c[ghost] + k_v[ghost] * (t - k_seen[ghost])[:, None] - [x, y], c, s)
        v_r = _to_robot(np.concatenate([vel[moving], k_v[ghost]]), c, s)
        beams = (label >= 0) & np.append(moving, False)[label]
        centres = np.concatenate([centres_r[moving], ghost_r])
        return Movers(centres, v_r, np.concatenate([radii[moving], k_r[ghost]]), beams)


def _to_robot(v: np.ndarray, c: float, s: float) -> np.ndarray:
    """World-frame vectors [N, 2] in the robot frame of heading cos ``c``, sin ``s`` (inline:
    ``planner.sampling.rotate`` would be a circular import)."""
    return np.column_stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]]).reshape(-1, 2)


def predicted_gap(pos: np.ndarray, times: np.ndarray, movers: Movers, radius: float,
                  horizon: float) -> np.ndarray:  # fmt: skip
    """Gap [T', C] (m) between a footprint disc of ``radius`` on trajectories ``pos`` [T, C, 2]
    and the nearest mover disc as ``movers`` predicts it (:meth:`Movers.at`), at the times
    ``times`` [T] (s from now) up to ``horizon`` (T' of them; inf without movers). Same frame
    for both."""
    k = int(np.searchsorted(times, horizon, side="right"))
    p = pos[:k]
    if not len(movers) or k == 0:
        return np.full(p.shape[:2], np.inf)
    t = np.asarray(times[:k], dtype=np.float64)
    at = movers.at(t)  # [T', M, 2]
    d = np.hypot(p[:, :, None, 0] - at[:, None, :, 0], p[:, :, None, 1] - at[:, None, :, 1])
    return (d - movers.radii[None, None]).min(2) - radius


def dynamic_ok(gap: np.ndarray, margin: float | np.ndarray) -> np.ndarray:
    """bool [C]: every predicted gap [T', C] after the first point keeps ``margin`` m (a number,
    or one per point after the first [T' - 1]), or, where the first point (now) is already
    closer, is no smaller than now."""
    if gap.shape[0] < 2:
        return np.ones(gap.shape[1], bool)
    m = np.broadcast_to(np.asarray(margin, dtype=np.float64), (gap.shape[0] - 1,))
    need = np.minimum(m[:, None], gap[0][None])
    return (gap[1:] >= need - 1e-9).all(0)


def dynamic_cost(gap: np.ndarray, safe: float, reduce: str = "mean") -> np.ndarray:
    """[C]: the mean (``reduce="mean"``) or the maximum (``"max"``) over the predicted points
    after the first of ``max(0, 1 - gap / safe)``."""
    if gap.shape[0] < 2:
        return np.zeros(gap.shape[1])
    penalty = np.maximum(0.0, 1.0 - gap[1:] / safe)
    return penalty.max(0) if reduce == "max" else penalty.mean(0)


def social_force(pos: np.ndarray, vel: np.ndarray, other_pos: np.ndarray,
                 other_vel: np.ndarray, config: SocialPrediction,
                 skip: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """[M, 2] (m/s^2): the Moussaid-Helbing social force (pysocialforce's ``SocialForce``) on
    the agents at ``pos`` / ``vel`` [M, 2] from the agents at ``other_pos`` / ``other_vel``
    [K, 2]; ``skip`` [M, K] bool leaves pairs out (an agent and itself). Agents are points; the
    angle theta is the library's, not wrapped to (-pi, pi]."""
    m, k = len(pos), len(other_pos)
    if m == 0 or k == 0:
        return np.zeros((m, 2))
    diff = pos[:, None] - other_pos[None]  # [M, K, 2] self - other (the library's each_diff)
    dist = np.hypot(diff[..., 0], diff[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.where(dist[..., None] > 0, diff / dist[..., None], 0.0)
        inter = config.lambda_importance * (other_vel[None] - vel[:, None]) + e
        length = np.hypot(inter[..., 0], inter[..., 1])
        t = np.where(length[..., None] > 0, inter / length[..., None], 0.0)
        theta = np.arctan2(t[..., 1], t[..., 0]) - np.arctan2(e[..., 1], e[..., 0])
        b = config.gamma * length
        amount_v = np.exp(-dist / b - np.square(config.n_prime * b * theta))
        amount_a = -np.sign(theta) * np.exp(-dist / b - np.square(config.n * b * theta))
    normal = np.stack([-t[..., 1], t[..., 0]], -1)
    f = amount_v[..., None] * t + amount_a[..., None] * normal
    f = np.where(np.isfinite(f), f, 0.0)
    if skip is not None:
        f = np.where(skip[..., None], 0.0, f)
    return f.sum(1) * config.factor


def obstacle_force(pos: np.ndarray, radii: np.ndarray, points: np.ndarray,
                   config: SocialPrediction) -> np.ndarray:  # fmt: skip
    """[M, 2] (m/s^2): pysocialforce's obstacle force on discs at ``pos`` [M, 2] of ``radii``
    [M] from the points ``points`` [K, 2]: ``obstacle_factor`` x the sum over points within
    ``obstacle_reach`` m of the disc's edge of exp(-d / ``obstacle_sigma``) along the unit
    vector away from the point."""
    if len(pos) == 0 or len(points) == 0 or config.obstacle_factor == 0:
        return np.zeros((len(pos), 2))
    diff = pos[:, None] - points[None]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    d = dist - radii[:, None]
    w = np.where((d < config.obstacle_reach) & (dist > 0), np.exp(-d / config.obstacle_sigma), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(dist[..., None] > 0, diff / dist[..., None], 0.0)
    return (u * w[..., None]).sum(1) * config.obstacle_factor


def social_rollout(movers: Movers, points: np.ndarray, robot_velocity: np.ndarray,
                   horizon: float, config: SocialPrediction) -> Movers:  # fmt: skip
    """``movers`` with ``future`` predicted by the social force model up to ``horizon`` s (in
    the movers' frame, the robot at the origin now, moving at ``robot_velocity`` [2] m/s;
    ``points`` [K, 2]: the static obstacles' outline points, NaN-free). Each ``step`` s a
    mover's velocity changes by step x (F(then) - F(now) + (v(now) - v) / relaxation_time), F
    the social force from the other movers and the robot plus the obstacle force: the force it
    feels now is taken as balanced by its wish to go where it goes, and its desired force
    (pysocialforce's, relaxing to that wish) brings it back to its velocity now when nothing
    changes. Speeds are capped at ``speed_multiplier`` x its speed now (at least
    ``min_speed``)."""
    m = len(movers)
    if m == 0:
        return movers
    steps = max(1, math.ceil(horizon / config.step - 1e-9))
    p = np.array(movers.centres, dtype=np.float64).reshape(m, 2)
    v = np.array(movers.velocities, dtype=np.float64).reshape(m, 2)
    radii = np.asarray(movers.radii, dtype=np.float64).reshape(m)
    cap = config.speed_multiplier * np.maximum(np.hypot(v[:, 0], v[:, 1]), config.min_speed)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts):  # only points a mover can come near within the horizon
        reach = config.obstacle_reach + radii.max() + cap.max() * steps * config.step
        d = np.hypot(pts[:, None, 0] - p[None, :, 0], pts[:, None, 1] - p[None, :, 1])
        pts = pts[(d < reach).any(1)]
    rv = np.asarray(robot_velocity, dtype=np.float64).reshape(1, 2)
    skip = np.eye(m, m + 1, dtype=bool)

    def force(p: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        if config.robot:
            op, ov = np.concatenate([p, rv * t]), np.concatenate([v, rv])
            f = social_force(p, v, op, ov, config, skip)
        else:
            f = social_force(p, v, p, v, config, skip[:, :m])
        return f + obstacle_force(p, radii, pts, config)

    f0 = force(p, v, 0.0)
    v_now = v.copy()
    relax = 1.0 / config.relaxation_time if config.relaxation_time > 0 else 0.0
    out = np.empty((steps + 1, m, 2))
    out[0] = p
    for i in range(1, steps + 1):
        f = force(p, v, (i - 1) * config.step) - f0 + relax * (v_now - v)
        v = v + config.step * f
        speed = np.hypot(v[:, 0], v[:, 1])
        v = v * np.minimum(1.0, cap / np.maximum(speed, 1e-12))[:, None]
        p = p + config.step * v
        out[i] = p
    return Movers(movers.centres, movers.velocities, movers.radii, movers.beams, out,
                  config.step)  # fmt: skip
