"""The fcl path check: agreement with the SDF and with analytic geometry, sweeps, indices."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from autopath_data.errors import ConfigError
from autopath_data.worlds.barn import BARN_RADIUS, barn_cylinders, barn_reference_path
from autopath_data.worlds.collision import (
    FclScene,
    PathValidator,
    check_path,
    check_paths,
    grown,
    triangulate,
)
from autopath_data.worlds.families import make_world
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.primitives import box_sdf
from autopath_data.worlds.world import World

DISC = Footprint("disc", radius=0.2)


def _seg_point(a, b, c):
    d = b - a
    t = np.clip(np.dot(c - a, d) / max(np.dot(d, d), 1e-300), 0, 1)
    return float(np.hypot(*(a + t * d - c)))


@pytest.fixture(scope="module")
def dense():
    world = make_world("random_dense", {"size": 6.0, "density": 0.25}, 3)
    return world, FclScene.from_world(world)


def test_fcl_agrees_with_sdf_on_1e4_disc_poses(dense):
    world, scene = dense
    rng = np.random.default_rng(0)
    x0, y0, x1, y1 = world.bounds
    pts = rng.uniform([x0, y0], [x1, y1], (10_000, 2))
    fcl_hit = np.array([check_path(scene, p[None], DISC).collision for p in pts])
    sdf = world.signed_distance(pts)
    clear = np.abs(sdf - DISC.radius) > world.resolution
    assert clear.mean() > 0.8 and fcl_hit.any() and not fcl_hit.all()
    np.testing.assert_array_equal(fcl_hit[clear], (sdf < DISC.radius)[clear])
    # and against the exact distance to the primitives, everywhere but a 1e-6 m band
    ex = world.exact_signed_distance(pts)
    band = np.abs(ex - DISC.radius) > 1e-6
    np.testing.assert_array_equal(fcl_hit[band], (ex < DISC.radius)[band])


def test_polygon_world_matches_exact_distance():
    ell = np.array([[1, 1], [4, 1], [4, 2], [2, 2], [2, 4], [1, 4]], dtype=float)
    tri = np.array([[5, 5], [5.5, 7], [4.5, 6.5]])
    world = World((0, 0, 8, 8), polygons=[ell, tri[::-1]])
    scene = FclScene.from_world(world)
    assert sum(len(t) for t in triangulate(ell)) == 3 * 4
    rng = np.random.default_rng(1)
    pts = rng.uniform(0, 8, (3000, 2))
    r = 0.15
    hit = np.array([check_path(scene, p[None], Footprint(radius=r)).collision for p in pts])
    ex = world.exact_signed_distance(pts)
    band = np.abs(ex - r) > 1e-6
    np.testing.assert_array_equal(hit[band], (ex < r)[band])
    # a disc wholly inside the polygon collides too (solid pieces, not surfaces)
    assert check_path(scene, np.array([[1.5, 3.5]]), Footprint(radius=0.1)).collision


def test_sweep_catches_thin_wall_between_samples():
    world = World((0, 0, 10, 10), boxes=[[5.0, 5.0, 0.01, 4.0, 0.0]])
    scene = FclScene.from_world(world)
    fp = Footprint(radius=0.05)
    path = np.array([[3.0, 5.0], [4.5, 5.0], [5.5, 5.0], [7.0, 5.0]])
    assert world.exact_signed_distance(path).min() > 0.4  # every sample is free
    res = check_path(scene, path, fp, clearance=True)
    assert res.collision and res.first_index == 1 and res.min_clearance < 0
    assert not check_path(scene, path[:2], fp).collision
    box = Footprint("box", length=0.3, width=0.2)
    res = check_path(scene, np.array([[4.0, 5.0], [6.0, 5.0]]), box)
    assert res.collision and res.first_index == 0 and 0 < res.sweep_margin <= 0.02


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 12), st.floats(0.05, 0.4))
def test_first_index_and_clearance_match_analytic(seed, m, r):
    rng = np.random.default_rng(seed)
    circles = np.c_[rng.uniform(0, 6, (12, 2)), rng.uniform(0.05, 0.4, 12)]
    scene = FclScene.from_world(World((0, 0, 6, 6), circles=circles))
    path = np.cumsum(np.r_[rng.uniform(0, 6, (1, 2)), rng.normal(0, 0.6, (m - 1, 2))], 0)
    d = np.array(
        [
            [_seg_point(path[i], path[i + 1], c[:2]) - c[2] - r for c in circles]
            for i in range(m - 1)
        ]
    )
    seg_hit = d.min(1) < 0
    res = check_path(scene, path, Footprint(radius=r), clearance=True)
    if np.all(np.abs(d) > 1e-6):
        assert res.collision == seg_hit.any()
        assert res.first_index == (int(np.argmax(seg_hit)) if seg_hit.any() else -1)
        if not res.collision:
            assert res.min_clearance == pytest.approx(d.min(), abs=1e-3)
    # the fcl broadphase agrees
    res2 = check_path(scene, path, Footprint(radius=r), clearance=True, broadphase="fcl")
    assert (res2.collision, res2.first_index) == (res.collision, res.first_index)
    if not res.collision:
        assert res2.min_clearance == pytest.approx(res.min_clearance, abs=2e-3)


def test_min_clearance_one_circle_and_one_box():
    scene = FclScene.from_world(World((0, 0, 10, 10), circles=[[5.0, 5.0, 0.5]]))
    path = np.array([[1.0, 6.3], [4.0, 6.0], [5.2, 6.2], [9.0, 7.0]])
    exact = (
        min(_seg_point(path[i], path[i + 1], np.array([5.0, 5.0])) for i in range(3)) - 0.5 - 0.2
    )
    res = check_path(scene, path, DISC, clearance=True)
    assert not res.collision and res.min_clearance == pytest.approx(exact, abs=5e-4)
    assert math.isnan(check_path(scene, path, DISC).min_clearance)
    b = np.array([5.0, 5.0, 2.0, 0.6, 0.4])
    scene = FclScene.from_world(World((0, 0, 10, 10), boxes=[b]))
    dense = np.concatenate([np.linspace(path[i], path[i + 1], 4001) for i in range(3)])
    exact = box_sdf(dense, b).min() - 0.2
    res = check_path(scene, path, DISC, clearance=True)
    assert not res.collision and res.min_clearance == pytest.approx(exact, abs=5e-4)
    empty = check_path(FclScene.from_world(World((0, 0, 10, 10))), path, DISC, clearance=True)
    assert not empty.collision and empty.min_clearance == math.inf


def test_box_footprint_yaw():
    scene = FclScene.from_world(World((0, 0, 10, 10), circles=[[5.0, 5.0, 0.1]]))
    long_box = Footprint("box", length=1.0, width=0.2)
    along = np.array([[5.4, 5.0, 0.0]])  # its front end (x 5.4 - 0.5) overlaps the circle
    across = np.array([[5.4, 5.0, math.pi / 2]])
    assert check_path(scene, along, long_box).collision
    assert not check_path(scene, across, long_box).collision
    turned = Footprint("box", length=1.0, width=0.2, yaw=math.pi / 2)
    assert not check_path(scene, along, turned).collision
    # rotated poses agree with the analytic box distance to the circle centre
    rng = np.random.default_rng(2)
    poses = np.c_[rng.uniform(4, 6, (400, 2)), rng.uniform(-np.pi, np.pi, 400)]
    d = (
        box_sdf(
            np.array([[5.0, 5.0]]), np.c_[poses[:, :2], np.full((400, 2), [1.0, 0.2]), poses[:, 2]]
        )
        - 0.1
    )
    hit = np.array([check_path(scene, p[None], long_box).collision for p in poses])
    keep = np.abs(d) > 1e-6
    np.testing.assert_array_equal(hit[keep], (d < 0)[keep])


def test_box_path_yaw_follows_tangent():
    # a long thin box driving along a corridor fits; broadside it would not
    world = World((0, 0, 10, 4), boxes=[[5, 1.5, 10, 0.4, 0], [5, 2.5, 10, 0.4, 0]])
    scene = FclScene.from_world(world)
    fp = Footprint("box", length=1.0, width=0.3)
    path = np.c_[np.linspace(1, 9, 30), np.full(30, 2.0)]
    res = check_path(scene, path, fp, clearance=True)
    assert not res.collision
    assert res.min_clearance == pytest.approx(0.3 - 0.15 - res.sweep_margin, abs=2e-3)
    assert check_path(scene, np.c_[path, np.full(30, math.pi / 2)], fp).collision


def test_barn_reference_paths_free_under_fcl():
    fp = Footprint(radius=0.2)
    worst = math.inf
    for i in range(300):  # the fcl scene straight from the packaged cylinders (no SDF needed)
        xy = barn_cylinders(i)
        scene = FclScene.from_primitives(circles=np.c_[xy, np.full(len(xy), BARN_RADIUS)])
        res = check_path(scene, barn_reference_path(i), fp, clearance=i % 10 == 0)
        assert not res.collision, f"BARN world {i}"
        if i % 10 == 0:
            worst = min(worst, res.min_clearance)
    assert worst == pytest.approx(0.225 - 0.2, abs=1e-3)


def test_mesh_scene():
    box = trimesh.creation.box(extents=(1.0, 1.0, 2.0))
    box.apply_translation((5.0, 5.0, 1.0))
    other = trimesh.creation.cylinder(radius=0.3, height=2.0)
    other.apply_translation((2.0, 2.0, 1.0))
    scene = FclScene.from_mesh(trimesh.util.concatenate([box, other]))
    assert len(scene) == 2 and scene.z == pytest.approx(1.0)
    assert check_path(scene, np.array([[3.0, 5.0], [7.0, 5.0]]), DISC).first_index == 0
    res = check_path(scene, np.array([[3.0, 8.0], [7.0, 8.0]]), DISC, clearance=True)
    assert not res.collision and res.min_clearance == pytest.approx(2.5 - 0.2, abs=1e-3)


def test_check_paths_and_bad_input(dense):
    _, scene = dense
    paths = np.zeros((3, 5, 2)) + np.array([1.0, 1.0])
    assert len(check_paths(scene, paths, DISC)) == 3
    with pytest.raises(ConfigError, match="path"):
        check_path(scene, np.zeros((0, 2)), DISC)
    with pytest.raises(ConfigError, match="path"):
        check_path(scene, np.array([[0.0, np.nan]]), DISC)
    with pytest.raises(ConfigError, match="broadphase"):
        check_path(scene, np.zeros((2, 2)), DISC, broadphase="bullet")
    with pytest.raises(ConfigError, match="height"):
        check_path(scene, np.zeros((2, 2)), Footprint(radius=0.6))


def test_validator_reasons():
    world = World((0, 0, 10, 10), circles=[[5.0, 5.0, 0.5]])
    v = PathValidator(world, DISC, start_tol=0.01, goal_tol=0.01)
    good = np.array([[1.0, 1.0], [9.0, 1.0], [9.0, 9.0]])
    ok, reason, res = v.validate(good, good[0], good[-1])
    assert ok and reason == "ok" and res.min_clearance > 0
    ok, reason, _ = v.validate(good, good[0] + 0.1, good[-1])
    assert not ok and "start off" in reason
    ok, reason, _ = v.validate(good, good[0], good[-1] - 0.1)
    assert not ok and "goal off" in reason
    edge = np.array([[1.0, 1.0], [9.9, 1.0]])
    ok, reason, _ = v.validate(edge, edge[0], edge[-1])
    assert not ok and reason == "out of bounds at point 1"
    through = np.array([[1.0, 5.0], [3.0, 5.0], [9.0, 5.0]])
    ok, reason, res = v.validate(through, through[0], through[-1])
    assert not ok and reason == "collision at segment 1" and res.first_index == 1
    vb = PathValidator(world, Footprint("box", length=0.5, width=0.3), 0.01, 0.01)
    ok, reason, _ = vb.validate(np.array([[0.2, 1.0], [5, 1]]), [0.2, 1.0], [5, 1])
    assert not ok and "out of bounds" in reason
    assert vb.validate(good, good[0], good[-1])[0]
    ok, reason, _ = v.validate(np.zeros((0, 2)), good[0], good[-1])
    assert not ok and "path" in reason


def test_accepted_paths_never_report_negative_clearance():
    """At a contact fcl's collide and distance may disagree by ~1e-7 m: the validator keeps a
    path only when both say free. Paths tangent to a circle (exact distance d, hand-computed)
    for d from -1e-6 to +1e-6 m: every accepted one has clearance >= 0, and those with
    d >= 1e-7 m are accepted."""
    world = World((0, 0, 10, 10), circles=[[5.0, 5.0, 0.5]])
    v = PathValidator(world, DISC, start_tol=0.01, goal_tol=0.01)
    for d in np.linspace(-1e-6, 1e-6, 41):
        y = 5.0 - 0.5 - DISC.radius - d  # the segment passes below the circle at distance d
        path = np.array([[2.0, y], [5.0, y], [8.0, y]])
        ok, reason, res = v.validate(path, path[0], path[-1])
        if ok:
            assert res.min_clearance >= 0
        else:
            assert "collision" in reason
        if d >= 1e-7:
            assert ok and res.min_clearance == pytest.approx(d, abs=1e-7)


def test_check_free_grows_the_footprint_and_keeps_the_bounds():
    """``check_free``: no query ends, the footprint grown by ``inflate`` for fcl and bounds."""
    world = World((0, 0, 10, 10), circles=[[5.0, 5.0, 0.5]])
    v = PathValidator(world, DISC)
    past = np.array([[4.0, 5.0 - 0.5 - 0.2 - 0.01], [6.0, 5.0 - 0.71]])  # 1 cm below the disc
    ok, reason, res = v.check_free(past)
    assert ok and reason == "ok" and res is not None and not res.collision
    ok, reason, res = v.check_free(past, inflate=0.02)  # grown by 2 cm: touches
    assert not ok and reason == "collision at segment 0" and res.first_index == 0
    edge = np.array([[1.0, 0.2], [3.0, 0.2]])  # the disc exactly on the bounds margin
    assert v.check_free(edge)[0]
    assert v.check_free(edge - [0.0, 5e-6])[0]  # float32-sized excursion: tolerated
    ok, reason, _ = v.check_free(edge - [0.0, 1e-3])
    assert not ok and reason == "out of bounds at point 0"
    assert not v.check_free(edge, inflate=1e-3)[0]
    assert not v.check_free(np.zeros((0, 2)))[0]
    box = Footprint("box", length=0.5, width=0.3)
    assert grown(box, 0.1) == Footprint("box", length=0.7, width=0.5)
    assert grown(DISC, 0.0) is DISC and grown(DISC, 0.05).radius == pytest.approx(0.25)
    with pytest.raises(ConfigError, match="inflate"):
        grown(DISC, -0.01)
    vb = PathValidator(world, box)
    near = np.array([[3.0, 5.0], [4.1, 5.0]])  # the box's front 0.15 m from the circle
    assert vb.check_free(near)[0] and not vb.check_free(near, inflate=0.2)[0]
