"""Canonical transform: codec, LiDAR, SDF, polar action manifold, pairs and their invariances."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import zarr
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from autopath_data.canonical import (
    CanonicalConfig,
    Lidar,
    LidarConfig,
    PolarActionSpace,
    SdfCodec,
    canonical_sdf,
    map_sdf,
    sample_pairs,
    sample_pairs_batch,
)
from autopath_data.canonical.sdf import bounds_sdf, frame_points
from autopath_data.config import build
from autopath_data.errors import ConfigError
from autopath_data.worlds.world import World

SPACE = PolarActionSpace()


def scene() -> tuple[World, np.ndarray]:
    w = World(
        bounds=(-1, -3, 9, 3),
        circles=[[2.5, 0.9, 0.35], [5.0, -0.8, 0.4]],
        boxes=[[3.6, -1.2, 0.6, 0.4, 0.4], [7.0, 1.0, 0.5, 1.2, -0.2]],
        polygons=[np.array([[1.5, -2.0], [2.3, -1.7], [1.8, -1.2]])],
    )
    t = np.linspace(0, 1, 200)
    path = np.stack([0.2 + 7.5 * t, 0.6 * np.sin(2.5 * t * np.pi)], -1)
    return w, path


def moved(world: World, path: np.ndarray, phi: float, tx: float, ty: float):
    c, s = math.cos(phi), math.sin(phi)
    R = np.array([[c, -s], [s, c]])

    def f(p):
        return np.asarray(p, float) @ R.T + [tx, ty]

    x0, y0, x1, y1 = world.bounds
    corners = f(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))
    circles = np.concatenate([f(world.circles[:, :2]), world.circles[:, 2:]], 1)
    boxes = world.boxes.copy()
    boxes[:, :2] = f(boxes[:, :2])
    boxes[:, 4] += phi
    w2 = World(bounds=(*corners.min(0), *corners.max(0)), circles=circles, boxes=boxes,
               polygons=[f(p) for p in world.polygons])  # fmt: skip
    return w2, f(path)


# ------------------------------------------------------------------ config / codec
def test_config_defaults_and_validation():
    cfg = CanonicalConfig()
    assert cfg.grid == (105, 105) and cfg.cell == pytest.approx(0.04)
    assert cfg.rho_max == pytest.approx(6 / 7 * 4.0)  # the manifold's reach
    xs, ys = cfg.cell_centres()
    assert xs[0] == pytest.approx(0.02) and ys[-1] == pytest.approx(2.08)
    assert cfg.lidar.beams == 1080
    with pytest.raises(ConfigError, match="rho_max"):
        CanonicalConfig(rho_min=2.0, rho_max=1.0)
    with pytest.raises(ConfigError, match="grid"):
        CanonicalConfig(grid=(105, 100))
    with pytest.raises(ConfigError, match="canonical.lidar.fov_deg"):
        build(CanonicalConfig, {"lidar": {"fov_deg": 400.0}}, "canonical")
    with pytest.raises(ConfigError, match="quantum"):
        SdfCodec(quantum=0.001)
    assert build(CanonicalConfig, {"mode": "map", "out_of_manifold": "clip"}).mode == "map"


@given(st.lists(st.floats(-3.0, 5.0, allow_nan=False), min_size=1, max_size=50))
def test_codec_round_trip(values):
    codec = SdfCodec()
    d = np.asarray(values, np.float32)
    back = codec.decode(codec.encode(d))
    assert back.dtype == np.float32
    assert np.all(np.abs(back - np.clip(d, codec.lo, codec.hi)) <= codec.quantum / 2 + 1e-6)


# ------------------------------------------------------------------ lidar
def test_lidar_matches_brute_force_march():
    w, _ = scene()
    lid = Lidar()
    pose = np.array([[0.5, 0.0, 0.3]])
    r = lid.scan(w, pose)[0]
    assert r.shape == (1080,) and np.isfinite(r).sum() > 100
    t = np.arange(0.1, 12, 0.002)
    for k in range(0, 1080, 37):
        a = pose[0, 2] + lid.angles[k]
        pts = pose[0, :2] + t[:, None] * [math.cos(a), math.sin(a)]
        inside = w.exact_signed_distance(pts) < 0
        if inside.any():
            assert r[k] == pytest.approx(t[np.argmax(inside)], abs=0.003)
        else:
            assert np.isinf(r[k])
    pts = lid.points(r[None])[0]
    fin = np.isfinite(r)
    assert np.all(np.isnan(pts[~fin]))
    hits = pts[fin] @ np.array([[math.cos(0.3), math.sin(0.3)], [-math.sin(0.3), math.cos(0.3)]])
    assert np.abs(w.exact_signed_distance(hits + pose[0, :2])).max() < 1e-4


def test_lidar_noise_dropout_and_range():
    w, _ = scene()
    pose = np.array([[0.5, 0.0, 0.0]])
    lid = Lidar(LidarConfig(noise_std=0.01, dropout=0.5))
    clean = Lidar().scan(w, pose)
    noisy = lid.scan(w, pose, np.random.default_rng(0))
    both = np.isfinite(noisy) & np.isfinite(clean)
    assert 0.3 < both.sum() / np.isfinite(clean).sum() < 0.7
    assert 0.003 < np.std(noisy[both] - clean[both]) < 0.03
    with pytest.raises(ConfigError):
        lid.scan(w, pose)
    near = np.array([[2.2, 0.0, 0.0]])
    short = Lidar(LidarConfig(range_max=1.5)).scan(w, near)
    full = Lidar().scan(w, near)
    assert 0 < np.isfinite(short).sum() < np.isfinite(full).sum()
    assert np.all(short[np.isfinite(short)] <= 1.5)
    assert np.array_equal(short[np.isfinite(short)], full[np.isfinite(short)])


# ------------------------------------------------------------------ sdf
@pytest.mark.parametrize("dist", [0.8, 1.37, 2.9])
def test_wall_gives_exact_distance_within_half_cell(dist):
    w = World(bounds=(-2, -5, 8, 5), boxes=[[dist + 0.5, 0.0, 1.0, 8.0, 0.0]])
    cfg = CanonicalConfig()
    lid = Lidar(cfg.lidar)
    pose = np.array([[0.0, 0.0, 0.4]])
    psi = np.array([-0.4])  # goal straight along world +x: the wall is perpendicular to F_s x
    r = lid.scan(w, pose, window=cfg.window, window_yaw=np.array([0.0]))
    d = canonical_sdf(lid.points(r), psi, cfg)[0]
    xs, ys = cfg.cell_centres()
    exact = np.clip(dist - xs, cfg.codec.lo, cfg.codec.hi)[None].repeat(105, 0)
    free = xs < dist - 0.04
    assert np.all(np.abs(d[:, free] - exact[:, free]) <= cfg.cell / 2 + 1e-6)
    hit_col = int(round(dist / cfg.cell, 6))  # the hit may fall just before a cell boundary
    assert np.all((d[:, hit_col] < 0) | (d[:, hit_col - 1] < 0))
    # map mode: the world SDF itself
    m = map_sdf(w, pose, psi, cfg)[0]
    assert np.abs(m[:, free] - exact[:, free]).max() < 0.01


def test_canonical_sdf_rotation_and_empty_window():
    cfg = CanonicalConfig()
    pts = np.array([[[0.0, 1.0]]])  # 1 m to the left of the robot
    d = canonical_sdf(pts, np.array([math.pi / 2]), cfg)[0]  # goal to the left: point on +x
    assert np.unravel_index(np.argmin(d), d.shape) == (52, 25)
    assert np.all(canonical_sdf(np.full((1, 5, 2), np.nan), [0.0], cfg) == cfg.codec.hi)
    robot = CanonicalConfig(goal_aligned=False)
    d2 = canonical_sdf(pts, np.array([math.pi / 2]), robot)[0]  # psi ignored: point at y = 1
    assert np.unravel_index(np.argmin(d2), d2.shape) == (77, 0)
    lst = canonical_sdf([pts[0], np.zeros((0, 2))], [math.pi / 2, 0.0], cfg)
    assert np.array_equal(lst[0], d) and np.all(lst[1] == cfg.codec.hi)


# ------------------------------------------------------------------ action
@given(st.lists(st.floats(-1, 1), min_size=12, max_size=12))
def test_decode_bounds_and_torch_twin(vals):
    a = np.asarray(vals)[None]
    r, th = SPACE.polar(a)
    assert np.all(r <= SPACE.r_bounds + 1e-12) and np.all(r >= 0)
    assert np.all((th >= -math.pi / 2 - 1e-12) & (th <= math.pi / 2 + 1e-12))
    p = SPACE.path(a, 32)
    assert p.shape == (1, 32, 2)
    assert np.allclose(p[0, 0], 0) and np.allclose(p[0, -1], SPACE.decode(a)[0, -1])
    pt = SPACE.path_torch(torch.tensor(a), 32).numpy()
    assert np.allclose(p, pt, atol=1e-12)


def smooth_segments(rng, n):
    L = rng.uniform(0.8, SPACE.reach, n)
    k0, k1 = rng.uniform(-0.7, 0.7, n), rng.uniform(-0.4, 0.4, n)
    s = np.linspace(0, 1, 120)[None] * L[:, None]
    h = k0[:, None] * s + k1[:, None] * s**2
    ds = np.diff(s, axis=1)
    x = np.concatenate([np.zeros((n, 1)), np.cumsum(np.cos(h[:, :-1]) * ds, 1)], 1)
    y = np.concatenate([np.zeros((n, 1)), np.cumsum(np.sin(h[:, :-1]) * ds, 1)], 1)
    ang = np.arctan2(y[:, -1], x[:, -1])[:, None]
    c, sn = np.cos(-ang), np.sin(-ang)
    return np.stack([c * x - sn * y, sn * x + c * y], -1)


def test_encode_round_trip_and_bounds():
    seg = smooth_segments(np.random.default_rng(0), 300)
    a, mean, mx, inside = SPACE.encode(seg, 32, 6, return_residual=True)
    assert np.all(np.abs(a) < 1) and np.all(np.isfinite(np.arctanh(a)))
    assert inside.all()
    assert np.mean((mean <= 0.02) & (mx <= 0.05)) >= 0.99
    a_list = SPACE.encode([s for s in seg[:3]], 32, 6)
    assert np.allclose(a_list, a[:3])
    # refinement never makes the fit worse than the closed-form start
    a0, m0, x0, _ = SPACE.encode(seg, 32, 0, return_residual=True, rounds=0)
    assert np.all(mean <= m0 + 1e-9) or np.mean(mean) < np.mean(m0)


def test_encode_flags_cone_exit():
    t = np.linspace(0, 1, 50)
    back = np.stack([-0.5 * t, 0.3 * t], -1)  # goes backwards: outside [-pi/2, pi/2]
    a, _, _, inside = SPACE.encode(back[None], 32, 4, return_residual=True)
    assert not inside[0] and np.all(np.abs(a) < 1)


# ------------------------------------------------------------------ pairs
def test_sample_pairs_fields_and_semantics():
    w, path = scene()
    cfg = CanonicalConfig(poses_per_path=4)
    out, stats = sample_pairs(w, path, np.random.default_rng(3), cfg, path_index=7, world_index=2)
    k = len(out["rho"])
    assert stats["poses"] == 4 and stats["kept"] == k >= 3
    assert out["sdf"].shape == (k, 105, 105) and out["sdf"].dtype == np.uint8
    assert out["action"].shape == (k, 12) and np.all(np.abs(out["action"]) < 1)
    assert np.all(out["prev_action"][0] == 0)
    assert np.allclose(out["prev_action"][1:], out["action"][:-1])
    assert np.all(np.diff(out["arclength"]) > 0)
    assert np.all((out["rho"] > 0) & (out["rho"] <= cfg.rho_max + 1e-5))
    assert np.all(out["path_index"] == 7) and np.all(out["world_index"] == 2)
    rel = out["local_goal"] - out["pose"][:, :2]
    assert np.allclose(np.hypot(rel[:, 0], rel[:, 1]), out["rho"], atol=1e-5)
    assert np.allclose(np.arctan2(rel[:, 1], rel[:, 0]), out["frame_yaw"], atol=1e-5)
    # the decoded action ends near the local goal, (rho, 0) in F_s
    end = SPACE.path(out["action"].astype(np.float64), 32)[:, -1]
    assert np.allclose(end, np.stack([out["rho"], 0 * out["rho"]], -1), atol=0.05)


def test_batch_equals_single_and_is_deterministic():
    w, path = scene()
    cfg = CanonicalConfig(poses_per_path=3)
    paths = [path, path[::-1].copy(), path[:60]]
    a, sa = sample_pairs_batch(w, paths, np.random.default_rng(5), cfg, [10, 11, 12], 1)
    b, _ = sample_pairs_batch(w, paths, np.random.default_rng(5), cfg, [10, 11, 12], 1)
    assert all(np.array_equal(a[f], b[f]) for f in a)
    one, _ = sample_pairs(w, path, np.random.default_rng(5), cfg, 10, 1)
    m = a["path_index"] == 10
    assert np.array_equal(one["sdf"], a["sdf"][m]) and np.allclose(one["action"], a["action"][m])


def test_out_of_manifold_rules():
    w, _ = scene()
    a = np.linspace(-np.pi / 2, np.pi / 2, 40)
    hook = np.concatenate([  # a hairpin: 1.2 m out, a U-turn of radius 0.25 m, 1.5 m back
        np.stack([np.linspace(0, 1.2, 30), np.zeros(30)], -1),
        np.stack([1.2 + 0.25 * np.cos(a), 0.25 + 0.25 * np.sin(a)], -1)[1:],
        np.stack([np.linspace(1.2, -0.3, 30), np.full(30, 0.5)], -1)[1:],
    ])  # fmt: skip
    rej = CanonicalConfig(poses_per_path=4, rho_min=2.6, rho_max=3.0)
    out, stats = sample_pairs(w, hook, np.random.default_rng(0), rej)
    assert stats["outside_cone"] > 0
    assert stats["kept"] == len(out["rho"]) < 4
    clip = CanonicalConfig(poses_per_path=4, rho_min=2.6, rho_max=3.0, out_of_manifold="clip")
    out2, st2 = sample_pairs(w, hook, np.random.default_rng(0), clip)
    assert len(out2["rho"]) == 4 and st2["clipped"] > 0 and np.any(out2["manifold_flags"] > 0)
    long = CanonicalConfig(poses_per_path=2, rho_min=3.8, rho_max=4.0, out_of_manifold="clip")
    straight = np.stack([np.linspace(0, 8, 50), np.zeros(50)], -1)
    out3, st3 = sample_pairs(w, straight, np.random.default_rng(0), long)
    assert st3["too_long"] == 2 and np.all(out3["manifold_flags"] & 1)
    assert np.all(np.abs(out3["action"]) < 1)


@settings(max_examples=6, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-20, 20), st.floats(-20, 20))
def test_rigid_motion_invariance(phi, tx, ty):
    w, path = scene()
    w2, path2 = moved(w, path, phi, tx, ty)
    for mode in ("lidar", "map"):
        cfg = CanonicalConfig(poses_per_path=3, mode=mode)
        a, _ = sample_pairs(w, path, np.random.default_rng(1), cfg)
        b, _ = sample_pairs(w2, path2, np.random.default_rng(1), cfg)
        assert len(a["rho"]) == len(b["rho"])
        assert np.abs(a["action"] - b["action"]).max() < 1e-3
        assert np.allclose(a["rho"], b["rho"], atol=1e-4)
        diff = np.abs(a["sdf"].astype(int) - b["sdf"].astype(int))
        if mode == "map":
            # Space outside a world's bounds is occupied, and the moved world's axis-aligned
            # bounds contain the rotated original ones: where the original bounds are farther
            # than the obstacles, both read the obstacles' SDF alone; compare there.
            pose = a["pose"].astype(np.float64)
            xy = frame_points(pose, a["frame_yaw"] - pose[:, 2], cfg)
            to_edge = bounds_sdf(w.bounds, xy.reshape(-1, 2)).reshape(xy.shape[:-1])
            metres = cfg.codec.decode(a["sdf"])
            diff = diff[to_edge > metres + 2 * cfg.codec.quantum]
            assert diff.size > 0.3 * a["sdf"].size
        assert np.mean(diff <= 1) >= 0.99, mode


def test_full_circle_lidar_state_ignores_robot_yaw():
    w, _ = scene()
    cfg = CanonicalConfig(lidar=LidarConfig(fov_deg=360.0))
    lid = Lidar(cfg.lidar)
    xy, goal_dir = np.array([0.5, 0.0]), 0.2
    sdfs = []
    for yaw in (0.0, 1.0, -2.5, 3.0):
        pose = np.array([[*xy, yaw]])
        r = lid.scan(w, pose, window=cfg.window, window_yaw=np.array([goal_dir]))
        sdfs.append(canonical_sdf(lid.points(r), np.array([goal_dir - yaw]), cfg)[0])
    for d in sdfs[1:]:
        # Beams sample the surfaces at other points, so hit cells (and the gaps between hits
        # on grazing surfaces) move: the field agrees within the beam discretisation.
        err = np.abs(d - sdfs[0])
        assert np.mean(err <= 1e-6) >= 0.6
        assert np.mean(err <= 3 * cfg.cell + 1e-6) >= 0.99


def test_round_trip_on_real_fmm_paths():
    """decode(encode(segment)) vs FMM expert segments: >= 99 % within mean 2 cm, max 5 cm."""
    from autopath_data.canonical.action import resample_segments, round_trip_distances
    from autopath_data.queries import QueryConfig, sample_queries
    from autopath_data.solvers.fmm import FmmSolver
    from autopath_data.worlds.families import make_world
    from autopath_data.worlds.footprint import Footprint

    world = make_world("random_dense", {"size": 6.0}, 3)
    fp = Footprint(radius=0.2)
    starts, goals = sample_queries(world, fp, 16, np.random.default_rng(3), QueryConfig())
    batch = FmmSolver().plan(world, starts, goals, fp)
    rng = np.random.default_rng(0)
    segs = []
    for p, ok in zip(batch.paths, batch.ok, strict=True):
        p = np.asarray(p, float)
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        if not ok or s[-1] < 1.0:
            continue
        for _ in range(16):  # pose at s0, local goal L further on, as in sample_pairs
            s0 = rng.uniform(0, s[-1] - 0.8)
            t = np.linspace(s0, min(s0 + rng.uniform(0.8, SPACE.reach), s[-1]), 200)
            seg = np.stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])], -1)
            seg = seg - seg[0]
            ang = math.atan2(seg[-1, 1], seg[-1, 0])  # F_s: x towards the local goal
            c, sn = math.cos(ang), math.sin(ang)
            segs.append(seg @ np.array([[c, -sn], [sn, c]]))
    assert len(segs) >= 150
    seg = resample_segments(segs, 128)
    a, mean_fit, max_fit, _ = SPACE.encode(seg, 32, 6, return_residual=True)
    mean, mx = round_trip_distances(SPACE, a, seg)
    ok = (mean <= 0.02) & (mx <= 0.05)
    assert ok.mean() >= 0.99, (ok.mean(), np.quantile(mx, [0.5, 0.99]))
    # the encoder's own residual (used for the fit_error flag) is conservative on the max
    assert np.mean(max_fit >= mx - 0.005) >= 0.99
    # the re-pairing rounds matter: the fixed-pairing fit alone does worse
    a0 = SPACE.encode(seg, 32, 6, rounds=0)
    m0, x0 = round_trip_distances(SPACE, a0, seg)
    assert np.quantile(mx, 0.99) < np.quantile(x0, 0.99)


def test_map_mode_treats_outside_the_world_as_occupied():
    """A pose at the edge of an empty, wall-less world looking out: every window cell beyond
    the bounds reads minus its distance to the box (hand-computed), none the clamped 0.00 m."""
    w = World(bounds=(0.0, 0.0, 4.0, 4.0), resolution=0.05)  # no obstacles, no walls
    cfg = build(CanonicalConfig, {"mode": "map"})
    pose = np.array([[3.5, 2.0, 0.0]])  # 0.5 m from the right edge, facing +x
    d = map_sdf(w, pose, 0.0, cfg)[0]
    xy = frame_points(pose, 0.0, cfg)[0]
    outside = xy[..., 0] > 4.0
    assert outside.any()
    expect = -(xy[..., 0] - 4.0)  # |y - 2| <= 2.1 puts a few corner cells past y = 0 / 4 too
    sel = outside & (np.abs(xy[..., 1] - 2.0) <= 2.0)
    assert np.allclose(d[sel], np.clip(expect[sel], cfg.codec.lo, cfg.codec.hi), atol=1e-5)
    inside = (xy[..., 0] < 4.0) & (np.abs(xy[..., 1] - 2.0) < 2.0)
    edge = np.minimum.reduce([xy[..., 0], 4.0 - xy[..., 0], xy[..., 1], 4.0 - xy[..., 1]])
    assert np.allclose(d[inside], np.clip(edge[inside], cfg.codec.lo, cfg.codec.hi), atol=1e-5)


# ------------------------------------------------------------------ action feasibility (#13)
def corner_scene():
    """A box (x 1..2, y 0.25..1.5) and an expert path turning around its lower-right corner
    at 1 cm clearance for a 0.2 m disc: valid under fcl, but the spline fit of the turn (within
    the 2 cm / 5 cm fit tolerances) cuts the corner."""
    w = World(bounds=(-1, -2, 5, 4), boxes=[[1.5, 0.875, 1.0, 1.25, 0.0]])
    c = 0.21
    a = np.linspace(-np.pi / 2, 0, 30)[1:]
    path = np.concatenate([
        np.stack([np.linspace(-0.5, 2.0, 60), np.full(60, 0.25 - c)], -1),
        np.stack([2.0 + c * np.cos(a), 0.25 + c * np.sin(a)], -1),
        np.stack([np.full(60, 2.0 + c), np.linspace(0.25, 3.0, 60)], -1)[1:],
    ])  # fmt: skip
    return w, path


def decoded_clearance(world: World, out, radius: float, count: int = 4000) -> np.ndarray:
    """Oracle: min exact signed distance minus the radius along each stored action's spline,
    decoded from the stored (float32) action, pose and frame yaw at ``count`` parameters."""
    d = SPACE.path(out["action"].astype(np.float64), count)
    fy = out["frame_yaw"].astype(np.float64)
    c, s = np.cos(fy)[:, None], np.sin(fy)[:, None]
    x = out["pose"][:, 0:1] + c * d[..., 0] - s * d[..., 1]
    y = out["pose"][:, 1:2] + s * d[..., 0] + c * d[..., 1]
    sd = world.exact_signed_distance(np.stack([x, y], -1).reshape(-1, 2)).reshape(x.shape)
    return sd.min(1) - radius


def test_action_that_cuts_a_corner_is_rejected_and_a_free_one_kept():
    from autopath_data.canonical.pairs import ACTION_TOL, actions_free
    from autopath_data.worlds.collision import PathValidator
    from autopath_data.worlds.footprint import Footprint

    w, path = corner_scene()
    fp = Footprint(radius=0.2)
    v = PathValidator(w, fp)
    ok, _, chk = v.validate(path, path[0], path[-1])
    assert ok and 0 < chk.min_clearance < 0.011  # the expert itself is fcl-free
    off = CanonicalConfig(poses_per_path=6)
    a, sa = sample_pairs(w, path, np.random.default_rng(0), off)
    clr = decoded_clearance(w, a, fp.radius)
    assert len(clr) == 6 and np.all(a["manifold_flags"] == 0)  # every fit within tolerance
    cut = clr < 0
    assert cut.sum() >= 2 and np.any(clr > 0.005)  # some stored actions collide, some don't
    free = actions_free(v, SPACE, a["action"], a["pose"][:, :2], a["frame_yaw"], 0.1)
    assert np.array_equal(free, ~cut)
    on = CanonicalConfig(poses_per_path=6, check_actions=True)
    b, sb = sample_pairs(w, path, np.random.default_rng(0), on, validator=v, check_spacing=0.1)
    assert sb["action_collision"] == cut.sum() and sb["kept"] == len(b["rho"]) == (~cut).sum()
    assert np.all(decoded_clearance(w, b, fp.radius) >= 0)
    for f in ("action", "pose", "frame_yaw", "rho", "sdf", "local_goal"):
        assert np.array_equal(b[f], a[f][~cut]), f
    assert np.all(b["prev_action"][0] == 0)  # prev_action: the previous *kept* pose
    assert np.array_equal(b["prev_action"][1:], b["action"][:-1])
    # a straight action past the corner at 0.117 m (< the radius) vs one 0.32 m below it
    segs = np.stack([np.linspace(0, 1, 50)[:, None] * g for g in ([3.0, 0.2], [3.0, -0.2])])
    yaw = np.arctan2(segs[:, -1, 1], segs[:, -1, 0])
    act = SPACE.encode(np.stack([to_fs(s_, y_) for s_, y_ in zip(segs, yaw, strict=True)]))
    got = actions_free(v, SPACE, act, np.zeros((2, 2)), yaw, 0.1)
    assert got.tolist() == [False, True]
    assert ACTION_TOL <= 1e-3
    with pytest.raises(ConfigError, match="check_actions"):
        sample_pairs(w, path, np.random.default_rng(0), on)  # no validator


def to_fs(seg: np.ndarray, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return seg @ np.array([[c, -s], [s, c]])


def test_action_check_is_exact_against_a_dense_oracle():
    """Random decoded actions in a dense world: accepted ones are free along the whole spline
    (oracle: exact SDF at 4000 parameters); rejected ones come within ACTION_TOL of an
    obstacle (the polyline bound's growth) or leave the bounds."""
    from autopath_data.canonical.pairs import ACTION_TOL, action_polylines, actions_free
    from autopath_data.worlds.collision import PathValidator
    from autopath_data.worlds.families import make_world
    from autopath_data.worlds.footprint import Footprint

    world = make_world("random_dense", {"size": 8.0, "density": 0.05}, 5)
    fp = Footprint(radius=0.2)
    v = PathValidator(world, fp)
    rng = np.random.default_rng(4)
    n = 300
    act = rng.uniform(-0.9, 0.9, (n, SPACE.dim))
    act[:, : SPACE.n] = rng.uniform(-0.2, 0.95, (n, SPACE.n))  # long, curved actions
    origin = rng.uniform(1.5, 6.5, (n, 2))
    yaw = rng.uniform(-np.pi, np.pi, n)
    out = {"action": act, "pose": np.c_[origin, yaw], "frame_yaw": yaw}
    free = actions_free(v, SPACE, act, origin, yaw, 0.1)
    clr = decoded_clearance(world, out, fp.radius)
    assert 0.1 < free.mean() < 0.9
    assert np.all(clr[free] >= 0)
    paths, dev = action_polylines(SPACE, act, origin, yaw, 0.1)
    assert np.all(dev <= ACTION_TOL + 1e-12)
    chords = np.concatenate([np.linalg.norm(np.diff(p, axis=0), axis=1) for p in paths])
    assert chords.max() <= 0.1 * 1.01  # the speed is sampled at 16 points per knot interval
    inside = np.array([world.in_bounds(p, margin=fp.radius).all() for p in paths])
    # the oracle's samples are <= ~2 mm apart: its minimum overstates the true one slightly
    assert np.all(clr[~free & inside] < ACTION_TOL + 0.003)


# ------------------------------------------------------------------ heading sampling (#13)
def test_heading_settings_validation_and_default_draws_nothing():
    from autopath_data.canonical.pairs import sample_headings

    for bad in ({"heading": "random"}, {"heading_spread": -0.1}, {"heading_spread": 4.0},
                {"heading_tangent_weight": 1.5}, {"check_actions": 1}):  # fmt: skip
        with pytest.raises(ConfigError, match=next(iter(bad))):
            build(CanonicalConfig, bad, "canonical")
    cfg = CanonicalConfig()
    assert (cfg.heading, cfg.heading_spread, cfg.check_actions) == ("tangent", 0.0, False)
    t = np.array([0.1, -2.0, 3.0])
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    assert sample_headings(t, rng, cfg) is t and rng.bit_generator.state == state
    mix1 = CanonicalConfig(heading="mixture", heading_tangent_weight=1.0)
    assert np.allclose(sample_headings(t, rng, mix1), t)  # draws, but keeps the tangent
    zero = np.zeros(20000)
    uni = sample_headings(zero, np.random.default_rng(1), CanonicalConfig(heading="uniform"))
    assert np.all((uni >= -np.pi) & (uni < np.pi))
    assert abs(np.mean(np.abs(uni) > np.pi / 4) - 0.75) < 0.02  # psi uniform: 3/4 partly blind
    noisy = sample_headings(zero, np.random.default_rng(2), CanonicalConfig(heading_spread=0.2))
    assert abs(np.std(noisy) - 0.2) < 0.01


@pytest.mark.parametrize("mode", ["uniform", "mixture"])
def test_sampled_heading_changes_only_the_scan(mode):
    """Same seed, headings sampled: positions, local goals, frame (goal-aligned) and actions are
    those of the tangent run; the stored pose yaw is the sampled heading, the SDF is the same
    in the window's part both scans see and empty in the new blind sector."""
    from autopath_data.canonical.lidar import blind_window_fraction

    w, path = scene()
    base = CanonicalConfig(poses_per_path=12)
    cfg = CanonicalConfig(poses_per_path=12, heading=mode, heading_spread=0.15)
    a, _ = sample_pairs(w, path, np.random.default_rng(2), base)
    b, _ = sample_pairs(w, path, np.random.default_rng(2), cfg)
    assert len(a["rho"]) == len(b["rho"]) == 12
    for f in ("action", "prev_action", "rho", "local_goal", "frame_yaw", "arclength"):
        assert np.array_equal(a[f], b[f]), f
    assert np.array_equal(a["pose"][:, :2], b["pose"][:, :2])
    rel = b["local_goal"] - b["pose"][:, :2]
    assert np.allclose(np.arctan2(rel[:, 1], rel[:, 0]), b["frame_yaw"], atol=1e-5)
    dyaw = wrap(b["pose"][:, 2].astype(float) - a["pose"][:, 2])
    assert np.mean(np.abs(dyaw) > 0.05) > 0.5  # the stored yaw is the sampled heading
    # the window's cells by their bearing from the robot in each scan's robot frame
    xs, ys = base.cell_centres()
    bear = np.arctan2(*np.meshgrid(ys, xs, indexing="ij"))
    half = math.radians(135.0)
    psi_a = wrap(a["frame_yaw"].astype(float) - a["pose"][:, 2])
    psi_b = wrap(b["frame_yaw"].astype(float) - b["pose"][:, 2])
    occ_a, occ_b = base.codec.decode(a["sdf"]) < 0, base.codec.decode(b["sdf"]) < 0
    near = np.ones((3, 3), bool)  # within one cell (beams hit the surfaces at other points)
    both = matched = unseen = 0
    for k in range(12):
        ra, rb = np.abs(wrap(bear + psi_a[k])), np.abs(wrap(bear + psi_b[k]))
        seen = (ra < half - 0.03) & (rb < half - 0.03)  # away from the sector edges
        for p, q in ((occ_a[k], occ_b[k]), (occ_b[k], occ_a[k])):
            both += (p & seen).sum()
            matched += (p & seen & ndimage.binary_dilation(q, near)).sum()
        blind = rb > half + 0.03
        assert not (occ_b[k] & blind).any()  # nothing is seen in the blind sector
        unseen += (occ_a[k] & blind).sum()
    assert both > 400 and matched / both > 0.99  # the same obstacles at the same cells
    assert unseen > 0  # ... and obstacles the tangent heading saw fell into the blind sector
    assert np.mean(blind_window_fraction(cfg.lidar, psi_b, cfg) > 0) > np.mean(
        blind_window_fraction(base.lidar, psi_a, base) > 0
    )


def test_full_circle_lidar_sdf_does_not_depend_on_the_sampled_heading():
    w, path = scene()
    lid = LidarConfig(fov_deg=360.0)
    tangent = CanonicalConfig(poses_per_path=8, lidar=lid)
    uniform = CanonicalConfig(poses_per_path=8, lidar=lid, heading="uniform")
    a, _ = sample_pairs(w, path, np.random.default_rng(3), tangent)
    b, _ = sample_pairs(w, path, np.random.default_rng(3), uniform)
    assert np.mean(np.abs(wrap(b["pose"][:, 2].astype(float) - a["pose"][:, 2])) > 0.05) > 0.5
    err = np.abs(SdfCodec().decode(a["sdf"]) - SdfCodec().decode(b["sdf"]))
    # beams sample the surfaces at other points: agreement within the beam discretisation
    assert np.mean(err <= 1e-6) >= 0.6 and np.mean(err <= 3 * 0.04 + 1e-6) >= 0.99
    assert np.array_equal(a["action"], b["action"])


def wrap(x):
    return (np.asarray(x, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def test_pipeline_checks_actions_and_samples_headings(tmp_path):
    """A small paper-recipe run with both settings on: the unit summaries count
    ``action_collision`` (only when the check runs), every stored action decodes collision-free
    in its world, the stored yaw is the sampled heading and F_s stays goal-aligned."""
    from autopath_data.pipeline.recipe import load_recipe
    from autopath_data.pipeline.runner import RunOptions, run

    size = ("run.paths_per_shard=12", "run.paths_per_world=24", "run.starts_per_goal=12")
    on = (*size, "canonical.check_actions=true", 'canonical.heading="mixture"',
          "canonical.heading_spread=0.157", "canonical.heading_tangent_weight=0.5")  # fmt: skip
    got = {}
    off = (*size, "canonical.check_actions=false", 'canonical.heading="tangent"')
    for tag, ov in (("off", off), ("on", on)):
        res = run(RunOptions(recipe="paper", n_paths=24, out=str(tmp_path / tag), workers=1,
                             overrides=ov, progress=False))  # fmt: skip
        assert res["paths"] == 24
        got[tag] = res
    assert all("action_collision" not in u["canonical_pose_rejects"] for u in got["off"]["units"])
    assert all("action_collision" in u["canonical_pose_rejects"] for u in got["on"]["units"])
    g = zarr.open_group(str(tmp_path / "on"), mode="r")
    out = {k: g[f"samples/{k}"][...] for k in ("action", "pose", "frame_yaw", "local_goal")}
    world = load_recipe("paper", on, n_paths=24).make_world(0)
    assert np.all(decoded_clearance(world, out, 0.2) >= 0)
    rel = out["local_goal"] - out["pose"][:, :2]
    assert np.allclose(np.arctan2(rel[:, 1], rel[:, 0]), out["frame_yaw"], atol=1e-5)
    psi = wrap(out["frame_yaw"].astype(float) - out["pose"][:, 2])
    assert np.mean(np.abs(psi) > math.pi / 4) > 0.25  # mixture: ~half the windows partly blind
