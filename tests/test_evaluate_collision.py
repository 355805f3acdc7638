"""Swept collision checks of a control period and the LiDAR that sees pedestrians."""

from __future__ import annotations

import math

import numpy as np

from autopath_data.canonical.config import LidarConfig
from autopath_data.canonical.lidar import Lidar
from autopath_data.evaluate.collision import CollisionChecker, min_moving_distance
from autopath_data.evaluate.robot import RobotState, arc_points
from autopath_data.evaluate.sensor import CrowdLidar
from autopath_data.worlds.world import World


def test_grazing_static_contact_between_control_instants_is_caught():
    """A post 0.299 m from the middle of a 5 cm step (contact at 0.3 m) but > 0.3 m from both
    of its ends: an end-point check misses it, the swept check does not."""
    post_r, robot_r = 0.1, 0.2
    cy = robot_r + post_r - 0.001
    world = World((-2, -2, 2, 2), circles=[[0.025, cy, post_r]])
    chk = CollisionChecker(world, robot_r)
    pts, ts, sag = arc_points(RobotState(0.0, 0.0, 0.0), 0.5, 0.0, 0.1, 1e-4)
    ends = np.hypot(pts[[0, -1], 0] - 0.025, pts[[0, -1], 1] - cy)
    assert (ends > robot_r + post_r).all()  # coarse check: free
    assert chk.static(pts, sag)
    # 2 mm further out it is free
    world2 = World((-2, -2, 2, 2), circles=[[0.025, cy + 0.002, post_r]])
    assert not CollisionChecker(world2, robot_r).static(pts, sag)


def test_grazing_pedestrian_contact_is_caught():
    """Robot and pedestrian cross; they are > 0.5 m apart at both instants but 0.49 m apart
    half-way: a contact."""
    robot_r, ped_r = 0.2, 0.3
    world = World((-5, -5, 5, 5))
    chk = CollisionChecker(world, robot_r)
    pts, ts, sag = arc_points(RobotState(-0.025, 0.0, 0.0), 0.5, 0.0, 0.1, 1e-4)
    gap_mid = 0.49
    p0 = np.array([[0.1, gap_mid]])
    p1 = np.array([[-0.1, gap_mid]])  # the pedestrian walks 2 m/s the other way
    start_d = np.hypot(*(pts[0] - p0[0]))
    end_d = np.hypot(*(pts[-1] - p1[0]))
    assert start_d > 0.5 and end_d > 0.5
    k, gap = chk.pedestrians(pts, ts, p0, p1, ped_r, sag)
    assert k == 0 and gap < 0
    assert chk.check(pts, ts, sag, p0, p1, ped_r).kind == "pedestrian"
    k, gap = chk.pedestrians(pts, ts, p0 + [0, 0.02], p1 + [0, 0.02], ped_r, sag)
    assert k == -1 and gap > 0


def test_min_moving_distance_matches_dense_sampling():
    rng = np.random.default_rng(0)
    a0, a1, b0, b1 = (rng.normal(size=(50, 2)) for _ in range(4))
    d, u = min_moving_distance(a0, a1, b0, b1)
    s = np.linspace(0, 1, 20001)[:, None, None]
    dense = np.hypot(*((a0 + s * (a1 - a0)) - (b0 + s * (b1 - b0))).transpose(2, 0, 1)).min(0)
    assert np.all(d <= dense + 1e-12) and np.allclose(d, dense, atol=1e-7)


def test_leaving_the_bounds_is_a_static_collision():
    chk = CollisionChecker(World((0, 0, 2, 2)), 0.2)
    assert chk.static(np.array([[1.0, 1.0], [1.85, 1.0]]))
    assert not chk.static(np.array([[1.0, 1.0], [1.75, 1.0]]))


def test_lidar_sees_pedestrians_exactly():
    world = World((-10, -10, 10, 10), boxes=[[6.0, 0.0, 0.2, 20.0, 0.0]])  # a wall at x = 5.9
    lidar = CrowdLidar(LidarConfig())
    k = int(np.argmin(np.abs(lidar.angles)))  # the beam nearest straight ahead
    ang = lidar.angles[k]
    pose = np.array([0.0, 0.0, 0.0])
    r0 = lidar.scan(world, pose)
    assert abs(r0[k] - 5.9 / math.cos(ang)) < 1e-4  # the wall
    # a pedestrian disc of radius 0.3 centred 3 m along that beam
    c = 3.0 * np.array([math.cos(ang), math.sin(ang)])
    r1 = lidar.scan(world, pose, discs=np.array([[c[0], c[1], 0.3]]))
    assert abs(r1[k] - 2.7) < 1e-5
    # it shadows the wall behind it over its angular extent and nothing else
    half = math.asin(0.3 / 3.0)
    shadow = np.abs(lidar.angles - ang) < half - 1e-3
    assert np.all(r1[shadow] < 3.0) and np.all(
        r1[~shadow & (np.abs(lidar.angles - ang) > half + 1e-3)]
        == r0[~shadow & (np.abs(lidar.angles - ang) > half + 1e-3)]
    )
    # seen from a turned robot the same pedestrian sits at the beam turned the other way
    r2 = lidar.scan(world, np.array([0.0, 0.0, 0.5]), discs=np.array([[c[0], c[1], 0.3]]))
    k2 = int(np.argmin(np.abs(lidar.angles - (ang - 0.5))))
    assert abs(r2[k2] - 2.7) < 0.01


def test_dataset_lidar_sees_discs_from_a_batch_of_poses():
    """``Lidar.scan(..., discs=)`` (what CrowdLidar calls): the discs are seen from every pose
    of the batch, 1 m ahead of the second pose as of the first."""
    world = World((-10, -10, 10, 10))
    lidar = Lidar(LidarConfig())
    k = int(np.argmin(np.abs(lidar.angles)))
    ang = float(lidar.angles[k])
    poses = np.array([[0.0, 0.0, 0.0], [1.0 * math.cos(ang), 1.0 * math.sin(ang), 0.0]])
    c = 3.0 * np.array([math.cos(ang), math.sin(ang)])
    r = lidar.scan(world, poses, discs=np.array([[c[0], c[1], 0.3]]))
    assert r.shape == (2, lidar.beams) and r.dtype == np.float32
    assert abs(r[0, k] - 2.7) < 1e-5 and abs(r[1, k] - 1.7) < 1e-5
    assert np.isinf(lidar.scan(world, poses)).all()  # an empty world without the disc
