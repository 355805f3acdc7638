"""Training pairs from expert paths: poses, local goals, canonical SDF, rho, actions.

Per path of arc length S (world frame, m): K = ``poses_per_path`` arc lengths are drawn
stratified, ``s_k = (k + u_k) / K * max(S - rho_min, 0)``, u_k ~ U[0, 1), with
L_k ~ U[rho_min, rho_max]; the pose sits at ``path(s_k)``, the local goal at
``path(min(s_k + L_k, S))`` (the final goal when nearer), ``rho = |local_goal - pose|``.
The robot's yaw at the pose (the stored ``pose`` yaw, the one the LiDAR is cast from) is the
path tangent (``CanonicalConfig.heading_delta``) or drawn around / independently of it
(``CanonicalConfig.heading``, :func:`sample_headings`); ``psi`` = bearing of the local goal
minus that yaw. F_s: origin at the pose, x towards the local goal (or along the robot's yaw
when ``goal_aligned`` is False); ``frame_yaw`` is its yaw in the world. The expert segment is
the path from s_k to the local goal, expressed in F_s; its action is ``PolarActionSpace.encode``
(with ``goal_aligned`` it does not depend on the yaw). With ``check_actions`` every kept
action is decoded, placed in the world and swept by fcl (:func:`actions_free`); a colliding
one drops its pose (``action_collision``). ``prev_action`` is the action of the previous kept
pose of the same path (zeros for the first).
Draws per path, in path order: u[K] then L[K]; then the headings of all poses of paths long
enough (:func:`sample_headings`; none by default); noise / dropout of the LiDAR last.
"""

from __future__ import annotations

import math

import numpy as np

from autopath_data.canonical.action import PolarActionSpace, _curve
from autopath_data.canonical.config import CanonicalConfig
from autopath_data.canonical.lidar import Lidar
from autopath_data.canonical.sdf import canonical_sdf, map_sdf
from autopath_data.fields import fields, optional_keys
from autopath_data.geometry import to_frame, wrap_angle
from autopath_data.worlds.world import World

FLAG_TOO_LONG = 1
FLAG_OUTSIDE_CONE = 2
FLAG_FIT = 4
REASONS = {FLAG_TOO_LONG: "too_long", FLAG_OUTSIDE_CONE: "outside_cone", FLAG_FIT: "fit_error"}

# The stored pair fields and their dtypes come from the one field spec (the schema's
# ``samples/*`` arrays); ``manifold_flags`` is the unit's, used for rejects and not stored.
# ``goal_direction`` (optional in the schema) is made only with ``canonical.goal_direction``.
_SAMPLE_SPECS = fields("samples", optional_keys())
FIELDS = {s.name: s.dtype for s in _SAMPLE_SPECS} | {"manifold_flags": np.dtype(np.uint8)}


def _keys(config: CanonicalConfig) -> list[str]:
    """The arrays :func:`sample_pairs_batch` returns for ``config``."""
    return [k for k in FIELDS if k != "goal_direction" or config.goal_direction]


def _empty(config: CanonicalConfig) -> dict[str, np.ndarray]:
    dims = {"D": config.action.dim, "Gy": config.grid[0], "Gx": config.grid[1]}
    shapes = {s.name: s.row_shape_in(dims) for s in _SAMPLE_SPECS}
    return {k: np.zeros((0, *shapes.get(k, ())), dtype=FIELDS[k]) for k in _keys(config)}


# The decoded spline is checked as a polyline whose chords are at most ``spacing`` long and
# within ACTION_TOL (m) of the curve; the footprint is grown by that bound (see actions_free).
ACTION_TOL = 1e-3


def new_stats() -> dict[str, int]:
    """Counters: poses drawn, kept, and poses dropped or flagged by reason."""
    return {"poses": 0, "kept": 0, "path_too_short": 0, "degenerate": 0, "too_long": 0,
            "outside_cone": 0, "fit_error": 0, "clipped": 0, "action_collision": 0,
            "featureless": 0}  # fmt: skip


def featureless(codes: np.ndarray, codec, fraction: float = 0.0) -> np.ndarray:
    """bool [N]: SDF windows (uint8 codes [N, ny, nx]) with at most ``fraction`` of their cells
    below the codec's top code (``fraction`` 0: every cell at ``hi``, nothing within reach)."""
    c = np.asarray(codes).reshape(len(codes), -1)
    below = (c < codec.levels).sum(1)
    return below <= fraction * c.shape[1]


def sample_headings(
    tangent: np.ndarray, rng: np.random.Generator, config: CanonicalConfig
) -> np.ndarray:
    """Robot yaws [N] (rad, world) at poses whose path tangents are ``tangent`` [N].

    ``heading = "tangent"``: the tangent, plus von Mises noise of concentration
    ``1 / heading_spread^2`` when ``heading_spread`` > 0 (draws vm[N]); ``"uniform"``:
    U[-pi, pi) (draws u[N]); ``"mixture"``: the (noisy) tangent with probability
    ``heading_tangent_weight``, else uniform (draws pick[N], vm[N] if spread > 0, u[N]).
    The default (tangent, spread 0) returns ``tangent`` itself and draws nothing.
    """
    cfg = config
    n = len(tangent)
    spread = float(cfg.heading_spread)
    if cfg.heading == "tangent" and spread == 0.0:
        return tangent
    if cfg.heading == "uniform":
        return rng.uniform(-math.pi, math.pi, n)
    pick = rng.random(n) < cfg.heading_tangent_weight if cfg.heading == "mixture" else None
    noisy = tangent + rng.vonmises(0.0, 1.0 / spread**2, n) if spread > 0 else tangent
    if pick is None:
        return wrap_angle(noisy)
    return wrap_angle(np.where(pick, noisy, rng.uniform(-math.pi, math.pi, n)))


def action_polylines(
    space: PolarActionSpace,
    action: np.ndarray,
    origin: np.ndarray,
    frame_yaw: np.ndarray,
    spacing: float,
    tol: float = ACTION_TOL,
) -> tuple[list[np.ndarray], np.ndarray]:
    """World polylines of decoded actions and how far the splines stray from them (m).

    ``action`` [B, 2n] (a_norm in F_s), ``origin`` [B, 2] (world, m), ``frame_yaw`` [B] (rad).
    Each spline is sampled at ``n m + 1`` parameters evenly in [0, n] (the knots among them),
    m the smallest count per knot interval with chords <= ``spacing`` (by the largest speed
    |C'| seen at 16 samples per interval) and the bound ``max|C''| / (8 m^2)`` <= ``tol``
    (which alone makes the check exact; the chord length only matches the expert paths'
    resampling, e.g. for a box's poses): C'' is affine on each piece, so
    its largest norm on a chord's interval is at a knot, and a C^2 curve is within
    ``h^2 / 8 max|C''|`` of its chord over a parameter step h. Returns (polylines [B] of
    [n m + 1, 2] world points from the origin, bounds [B] m).
    """
    a = np.asarray(action, dtype=np.float64).reshape(-1, space.dim)
    b, n = len(a), space.n
    if b == 0:
        return [], np.zeros(0)
    ctrl = space.decode(a)
    d2 = _curve(n, ctrl, np.tile(np.arange(n + 1.0), (b, 1)))[2]
    m2 = np.linalg.norm(d2, axis=-1).max(-1)  # [B], t-units
    sub = 16
    fine = space.path(a, sub * n + 1)
    speed = np.linalg.norm(np.diff(fine, axis=1), axis=-1).max(-1) * sub  # max |C'|, m / t
    m = np.maximum(np.ceil(speed / spacing), np.ceil(np.sqrt(m2 / (8.0 * tol))))
    m = np.clip(m, 1, 10**4).astype(np.int64)
    o = np.asarray(origin, dtype=np.float64).reshape(b, 2)
    fy = np.asarray(frame_yaw, dtype=np.float64).reshape(b)
    c, s = np.cos(fy), np.sin(fy)
    out = []
    for k in range(b):
        p = space.path(a[k], n * int(m[k]) + 1)
        out.append(o[k] + np.stack([c[k] * p[:, 0] - s[k] * p[:, 1],
                                    s[k] * p[:, 0] + c[k] * p[:, 1]], -1))  # fmt: skip
    return out, m2 / (8.0 * m.astype(np.float64) ** 2)


def actions_free(
    validator,
    space: PolarActionSpace,
    action: np.ndarray,
    origin: np.ndarray,
    frame_yaw: np.ndarray,
    spacing: float,
) -> np.ndarray:
    """bool [B]: the decoded action (world placement as in :func:`action_polylines`) is inside
    the bounds and collision-free for the footprint under the validator's exact fcl check
    (``PathValidator.check_free``), the footprint grown by the spline-to-polyline bound so that
    the swept curve itself is free (exact for a disc up to that <= ``ACTION_TOL`` growth; a
    box's heading follows the polyline, as for expert paths)."""
    paths, dev = action_polylines(space, action, origin, frame_yaw, spacing)
    return np.array(
        [validator.check_free(p, inflate=float(d))[0] for p, d in zip(paths, dev, strict=True)],
        dtype=bool,
    )


def sample_pairs(
    world: World,
    path: np.ndarray,
    rng: np.random.Generator,
    config: CanonicalConfig | None = None,
    path_index: int = 0,
    world_index: int = 0,
    lidar: Lidar | None = None,
    validator=None,
    check_spacing: float = 0.05,
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Pairs of one expert path [M, 2] (world, m): (arrays, one row per kept pose; stats)."""
    return sample_pairs_batch(
        world, [path], rng, config, [path_index], world_index, lidar, validator, check_spacing
    )


def sample_pairs_batch(
    world: World,
    paths: list,
    rng: np.random.Generator,
    config: CanonicalConfig | None = None,
    path_indices=None,
    world_index: int = 0,
    lidar: Lidar | None = None,
    validator=None,
    check_spacing: float = 0.05,
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Pairs of many expert paths of one world, LiDAR / SDF / encoding vectorised over all poses.

    Returns (arrays, stats): arrays as in the dataset's pair record plus ``manifold_flags``
    (uint8 bits: 1 too long, 2 outside the cone, 4 poor fit; non-zero only with ``clip``).
    ``validator`` (a ``PathValidator``: world, footprint, fcl scene) and ``check_spacing``
    (m, the longest chord of the checked polyline; the pipeline passes the expert paths'
    resampling spacing) are what ``config.check_actions`` needs.
    """
    cfg = config if config is not None else CanonicalConfig()
    if cfg.check_actions and validator is None:
        from autopath_data.errors import ConfigError

        raise ConfigError(
            "canonical.check_actions", "needs a path validator (footprint, fcl scene)"
        )
    lidar = lidar if lidar is not None else Lidar(cfg.lidar)
    space = cfg.action
    stats = new_stats()
    K = cfg.poses_per_path
    idx = np.arange(len(paths)) if path_indices is None else np.asarray(path_indices, np.int64)
    # ---- poses: draw per path, then concatenate all paths on one global arc-length axis
    pid, s_loc, l_eff, s_glob, xs, ys, sg = [], [], [], [], [], [], []
    starts = []
    offset = 0.0
    for k, path in enumerate(paths):
        p = np.asarray(path, dtype=np.float64).reshape(-1, 2)
        u, L = rng.random(K), rng.uniform(cfg.rho_min, cfg.rho_max, K)
        stats["poses"] += K
        seg_len = np.linalg.norm(np.diff(p, axis=0), axis=1)
        keep = np.concatenate([[True], seg_len > 1e-12])  # drop repeated points
        p = p[keep]
        s = np.concatenate([[0.0], np.cumsum(seg_len[keep[1:]])])
        S = s[-1]
        if len(p) < 2 or not S >= cfg.min_path_length:
            stats["path_too_short"] += K
            continue
        sk = (np.arange(K) + u) / K * max(S - cfg.rho_min, 0.0)
        pid.append(np.full(K, k))
        s_loc.append(sk)
        l_eff.append(np.minimum(L, S - sk))
        s_glob.append(sk + offset)
        starts.append(np.full(K, offset))
        xs.append(p[:, 0])
        ys.append(p[:, 1])
        sg.append(s + offset)
        offset += S + 1.0  # the gap keeps interpolation inside each path
    if not pid:
        return _empty(cfg), stats
    pid, s_loc, l_eff, s0 = (np.concatenate(a) for a in (pid, s_loc, l_eff, s_glob))
    path_start = np.concatenate(starts)
    sg, xs, ys = np.concatenate(sg), np.concatenate(xs), np.concatenate(ys)

    def at(t):
        return np.stack([np.interp(t, sg, xs), np.interp(t, sg, ys)], -1)

    pos = at(s0)
    seg_end = s0 + l_eff
    hd = cfg.heading_delta
    lo_t = np.maximum(s0 - hd, path_start)
    hi_t = np.minimum(s0 + hd, seg_end)  # seg_end <= the path end
    tang = at(hi_t) - at(lo_t)
    yaw = sample_headings(np.arctan2(tang[:, 1], tang[:, 0]), rng, cfg)
    goal = at(seg_end)
    rel = goal - pos
    rho = np.hypot(rel[:, 0], rel[:, 1])
    bearing = np.arctan2(rel[:, 1], rel[:, 0])
    psi = wrap_angle(bearing - yaw)
    frame_yaw = bearing if cfg.goal_aligned else yaw
    # the direction the action's angles are measured from: F_s's x axis, or the goal bearing
    action_yaw = bearing if cfg.action_frame == "goal" else frame_yaw
    # ---- expert segments in F_s (in the action's frame)
    too_long = l_eff > space.reach + 1e-9
    use_len = np.where(too_long, space.reach, l_eff) if cfg.out_of_manifold == "clip" else l_eff
    m_pts = max(4 * cfg.spline_count, 64)
    frac = np.linspace(0.0, 1.0, m_pts)
    t = s0[:, None] + frac[None] * use_len[:, None]
    seg = to_frame(at(t.ravel()).reshape(len(s0), m_pts, 2) - pos[:, None], action_yaw)
    action, mean_err, max_err, inside = space.encode(
        seg, cfg.spline_count, cfg.fit_iterations, return_residual=True, rounds=cfg.fit_rounds
    )
    flags = np.zeros(len(s0), np.uint8)
    flags[too_long] |= FLAG_TOO_LONG
    flags[~inside] |= FLAG_OUTSIDE_CONE
    flags[(mean_err > cfg.fit_tol_mean) | (max_err > cfg.fit_tol_max)] |= FLAG_FIT
    degenerate = rho < 1e-6
    stats["degenerate"] += int(degenerate.sum())
    for bit, name in REASONS.items():
        stats[name] += int(((flags & bit) > 0)[~degenerate].sum())
    if cfg.out_of_manifold == "reject":
        kept = (flags == 0) & ~degenerate
    else:
        kept = ~degenerate
    if cfg.check_actions:  # on the stored (float32) action, pose and the action's frame yaw
        cand = np.nonzero(kept)[0]
        f32 = [np.asarray(v, np.float32).astype(np.float64)
               for v in (action[cand], pos[cand], wrap_angle(action_yaw[cand]))]  # fmt: skip
        free = actions_free(validator, space, *f32, check_spacing)
        stats["action_collision"] += int((~free).sum())
        kept[cand[~free]] = False
    # ---- observation of every kept pose
    sel = np.nonzero(kept)[0]
    poses = np.stack([pos[sel, 0], pos[sel, 1], yaw[sel]], -1)
    if cfg.mode == "lidar":
        ranges = lidar.scan(world, poses, rng, window=cfg.window, window_yaw=frame_yaw[sel])
        d = canonical_sdf(lidar.points(ranges), psi[sel], cfg)
    else:
        d = map_sdf(world, poses, psi[sel], cfg)
    codes = cfg.codec.encode(d)
    if cfg.reject_featureless:  # a window that shows (almost) nothing drops its pose
        empty = featureless(codes, cfg.codec, cfg.featureless_fraction)
        stats["featureless"] += int(empty.sum())
        kept[sel[empty]] = False
        sel, poses, codes = sel[~empty], poses[~empty], codes[~empty]
    if cfg.out_of_manifold != "reject":
        stats["clipped"] += int((flags[kept] > 0).sum())
    # ---- prev_action: previous kept pose of the same path (poses are in arc-length order)
    prev = np.zeros_like(action)
    for j in range(1, len(sel)):
        a, b = sel[j - 1], sel[j]
        if pid[a] == pid[b]:
            prev[b] = action[a]
    stats["kept"] += len(sel)
    out = {
        "sdf": codes,
        "rho": rho[sel],
        "prev_action": prev[sel],
        "action": action[sel],
        "pose": poses,
        "frame_yaw": wrap_angle(frame_yaw[sel]),
        "local_goal": goal[sel],
        "arclength": s_loc[sel],
        "path_index": idx[pid[sel]],
        "world_index": np.full(len(sel), world_index),
        "manifold_flags": flags[sel],
    }
    if cfg.goal_direction:  # the local goal's bearing in F_s, as (cos, sin)
        g = bearing[sel] - frame_yaw[sel]
        out["goal_direction"] = np.stack([np.cos(g), np.sin(g)], -1)
    return {k: np.ascontiguousarray(v, dtype=FIELDS[k]) for k, v in out.items()}, stats
