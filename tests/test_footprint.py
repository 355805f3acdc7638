"""Footprint clearance against analytic distances and free components on a split world."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.primitives import box_corners, box_sdf
from autopath_data.worlds.world import World

ONE = World((0, 0, 8, 8), circles=[[4.0, 4.0, 1.0]])


def test_disc_clearance_matches_analytic():
    fp = Footprint(radius=0.3)
    rng = np.random.default_rng(0)
    p = rng.uniform(0.5, 7.5, (2000, 2))
    exact = np.hypot(p[:, 0] - 4, p[:, 1] - 4) - 1.0 - 0.3
    np.testing.assert_allclose(fp.clearance(ONE, p), exact, atol=0.5 * ONE.resolution)
    assert fp.circumscribed_radius == fp.inscribed_radius == 0.3


@settings(max_examples=30, deadline=None)
@given(st.floats(1.0, 7.0), st.floats(1.0, 7.0), st.floats(-math.pi, math.pi))
def test_box_clearance_matches_analytic(x, y, yaw):
    fp = Footprint("box", length=0.6, width=0.3)
    pose = np.array([[x, y, yaw]])
    corners = box_corners(np.array([[x, y, 0.6, 0.3, yaw]]))[0]
    b = np.array([x, y, 0.6, 0.3, yaw])
    # exact clearance of a box from a circle: distance from the centre to the box minus r
    exact = box_sdf(np.array([[4.0, 4.0]]), b)[0] - 1.0
    got = fp.clearance(ONE, pose)[0]
    if exact > 0:  # the outline samples can only overestimate by the sample spacing sagitta
        assert abs(got - exact) <= 0.5 * ONE.resolution + 0.01
    assert np.all(fp.sample_points(pose).min(1) >= corners.min(0) - 1e-9)
    assert fp.circumscribed_radius == 0.5 * math.hypot(0.6, 0.3)
    assert fp.inscribed_radius == 0.15


def test_box_yaw_offset_turns_the_outline():
    fp0 = Footprint("box", length=1.0, width=0.2)
    fp1 = Footprint("box", length=1.0, width=0.2, yaw=math.pi / 2)
    pose = np.array([[4.0, 5.4, 0.0]])  # 0.4 m above the circle's top (y = 5)
    assert fp0.clearance(ONE, pose)[0] > 0.25
    assert fp1.clearance(ONE, pose)[0] < 0  # turned upright, its lower end reaches y = 4.9


def test_free_components_split_world():
    world = World((0, 0, 10, 6), boxes=[[5.0, 3.0, 0.2, 6.0, 0.0]])
    fp = Footprint(radius=0.2)
    lab = fp.free_components(world)
    assert lab.dtype == np.int32 and lab.shape == world.shape
    left, right = fp.component_of(world, np.array([[2.0, 3.0], [8.0, 3.0]]), lab)
    assert left > 0 and right > 0 and left != right
    assert len(np.unique(lab[lab > 0])) == 2
    # a door wider than the robot joins them; one narrower does not
    door = World((0, 0, 10, 6), boxes=[[5.0, 1.25, 0.2, 2.5, 0.0], [5.0, 4.75, 0.2, 2.5, 0.0]])
    assert len(np.unique(fp.free_components(door)[fp.free_components(door) > 0])) == 1
    assert len(np.unique(Footprint(radius=0.6).free_components(door))) == 3  # 0 + two sides
    assert fp.component_of(world, np.array([[5.0, 3.0]]), lab)[0] == 0  # inside the wall


def test_is_free_respects_bounds_and_margin():
    fp = Footprint(radius=0.2)
    p = np.array([[0.1, 4.0], [0.25, 4.0], [2.0, 2.0], [4.0, 5.25]])
    np.testing.assert_array_equal(fp.is_free(ONE, p), [False, True, True, True])
    np.testing.assert_array_equal(fp.is_free(ONE, p, margin=0.1), [False, True, True, False])
    box = Footprint("box", length=1.0, width=0.2)
    poses = np.array([[0.45, 4.0, 0.0], [0.45, 4.0, math.pi / 2], [0.55, 4.0, 0.0]])
    np.testing.assert_array_equal(box.is_free(ONE, poses), [False, True, True])
