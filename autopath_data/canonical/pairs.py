"""Training pairs from expert paths: poses, local goals, canonical SDF, rho, actions.

Per path of arc length S (world frame, m): K = ``poses_per_path`` arc lengths are drawn
stratified, ``s_k = (k + u_k) / K * max(S - rho_min, 0)``, u_k ~ U[0, 1), with
L_k ~ U[rho_min, rho_max]; the pose sits at ``path(s_k)`` heading along the path tangent
(``CanonicalConfig.heading_delta``), the local goal at ``path(min(s_k + L_k, S))`` (the final
goal when nearer), ``rho = |local_goal - pose|`` and ``psi`` = bearing of the local goal minus
the robot yaw. F_s: origin at the pose, x towards the local goal (or along the heading when
``goal_aligned`` is False); ``frame_yaw`` is its yaw in the world. The expert segment is the
path from s_k to the local goal, expressed in F_s; its action is ``PolarActionSpace.encode``.
``prev_action`` is the action of the previous kept pose of the same path (zeros for the first).
Draws per path, in path order: u[K] then L[K]; noise / dropout of the LiDAR after all paths.
"""

from __future__ import annotations

import numpy as np

from autopath_data.canonical.config import CanonicalConfig
from autopath_data.canonical.lidar import Lidar
from autopath_data.canonical.sdf import canonical_sdf, map_sdf
from autopath_data.geometry import to_frame, wrap_angle
from autopath_data.worlds.world import World

FLAG_TOO_LONG = 1
FLAG_OUTSIDE_CONE = 2
FLAG_FIT = 4
REASONS = {FLAG_TOO_LONG: "too_long", FLAG_OUTSIDE_CONE: "outside_cone", FLAG_FIT: "fit_error"}

FIELDS = {
    "sdf": np.uint8, "rho": np.float32, "prev_action": np.float32, "action": np.float32,
    "pose": np.float32, "frame_yaw": np.float32, "local_goal": np.float32,
    "arclength": np.float32, "path_index": np.int64, "world_index": np.int32,
    "manifold_flags": np.uint8,
}  # fmt: skip


def _empty(config: CanonicalConfig) -> dict[str, np.ndarray]:
    ny, nx = config.grid
    d = config.action.dim
    shapes = {"sdf": (0, ny, nx), "prev_action": (0, d), "action": (0, d), "pose": (0, 3),
              "local_goal": (0, 2)}  # fmt: skip
    return {k: np.zeros(shapes.get(k, (0,)), dtype=t) for k, t in FIELDS.items()}


def new_stats() -> dict[str, int]:
    """Counters: poses drawn, kept, and poses dropped or flagged by reason."""
    return {"poses": 0, "kept": 0, "path_too_short": 0, "degenerate": 0, "too_long": 0,
            "outside_cone": 0, "fit_error": 0, "clipped": 0}  # fmt: skip


def sample_pairs(
    world: World,
    path: np.ndarray,
    rng: np.random.Generator,
    config: CanonicalConfig | None = None,
    path_index: int = 0,
    world_index: int = 0,
    lidar: Lidar | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Pairs of one expert path [M, 2] (world, m): (arrays, one row per kept pose; stats)."""
    return sample_pairs_batch(world, [path], rng, config, [path_index], world_index, lidar)


def sample_pairs_batch(
    world: World,
    paths: list,
    rng: np.random.Generator,
    config: CanonicalConfig | None = None,
    path_indices=None,
    world_index: int = 0,
    lidar: Lidar | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Pairs of many expert paths of one world, LiDAR / SDF / encoding vectorised over all poses.

    Returns (arrays, stats): arrays as in the dataset's pair record plus ``manifold_flags``
    (uint8 bits: 1 too long, 2 outside the cone, 4 poor fit; non-zero only with ``clip``).
    """
    cfg = config if config is not None else CanonicalConfig()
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
    yaw = np.arctan2(tang[:, 1], tang[:, 0])
    goal = at(seg_end)
    rel = goal - pos
    rho = np.hypot(rel[:, 0], rel[:, 1])
    bearing = np.arctan2(rel[:, 1], rel[:, 0])
    psi = wrap_angle(bearing - yaw)
    frame_yaw = bearing if cfg.goal_aligned else yaw
    # ---- expert segments in F_s
    too_long = l_eff > space.reach + 1e-9
    use_len = np.where(too_long, space.reach, l_eff) if cfg.out_of_manifold == "clip" else l_eff
    m_pts = max(4 * cfg.spline_count, 64)
    frac = np.linspace(0.0, 1.0, m_pts)
    t = s0[:, None] + frac[None] * use_len[:, None]
    seg = to_frame(at(t.ravel()).reshape(len(s0), m_pts, 2) - pos[:, None], frame_yaw)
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
        stats["clipped"] += int((flags[kept] > 0).sum())
    # ---- prev_action: previous kept pose of the same path (poses are in arc-length order)
    prev = np.zeros_like(action)
    kept_idx = np.nonzero(kept)[0]
    for j in range(1, len(kept_idx)):
        a, b = kept_idx[j - 1], kept_idx[j]
        if pid[a] == pid[b]:
            prev[b] = action[a]
    sel = kept_idx
    stats["kept"] += len(sel)
    poses = np.stack([pos[sel, 0], pos[sel, 1], yaw[sel]], -1)
    # ---- observation
    if cfg.mode == "lidar":
        ranges = lidar.scan(world, poses, rng, window=cfg.window, window_yaw=frame_yaw[sel])
        d = canonical_sdf(lidar.points(ranges), psi[sel], cfg)
    else:
        d = map_sdf(world, poses, psi[sel], cfg)
    out = {
        "sdf": cfg.codec.encode(d),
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
    return {k: np.ascontiguousarray(v, dtype=FIELDS[k]) for k, v in out.items()}, stats
