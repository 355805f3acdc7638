"""Canonical options of issue 13: featureless windows rejected, the goal direction stored, the
polar action measured from the goal bearing (the non-goal-aligned ablation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopath_data.canonical import CanonicalConfig, PolarActionSpace, SdfCodec, sample_pairs
from autopath_data.canonical.pairs import featureless
from autopath_data.config import build
from autopath_data.errors import ConfigError
from autopath_data.worlds.world import World

SPACE = PolarActionSpace()


def test_featureless_counts_cells_below_the_top_code():
    codec = SdfCodec()  # top code 250 (2.0 m)
    codes = np.full((4, 5, 5), codec.levels, np.uint8)
    codes[1, 2, 2] = codec.levels - 1  # one cell at 1.99 m
    codes[2, :2] = 0  # 10 of 25 cells inside an obstacle
    codes[3, 0, :3] = 100  # 3 of 25 cells
    assert featureless(codes, codec).tolist() == [True, False, False, False]
    # "almost featureless": at most 3/25 = 0.12 of the cells below the top
    assert featureless(codes, codec, 0.12).tolist() == [True, True, False, True]
    assert featureless(codes, codec, 1.0).all()


def strip_world() -> tuple[World, np.ndarray]:
    """A 24 m strip with one disc (r 0.3 m at x = 19 m) and a straight path along y = 0."""
    w = World(bounds=(-1, -10, 23, 10), circles=[[19.0, 1.0, 0.3]])
    path = np.stack([np.linspace(0.0, 17.5, 400), np.zeros(400)], -1)
    return w, path


def test_reject_featureless_drops_exactly_the_windows_that_miss_every_obstacle():
    """Goal-aligned window [x, x + 4.2] x [-2.1, 2.1] at a pose (x, 0) heading +x: it shows the
    disc (centre (19, 1), r 0.3; in the LiDAR's view straight ahead) iff x + 4.2 > 18.7, so
    every pose before x = 14.5 (minus a cell) is featureless and every pose after is not."""
    w, path = strip_world()
    base = CanonicalConfig(poses_per_path=60)
    a, sa = sample_pairs(w, path, np.random.default_rng(0), base)
    assert sa["featureless"] == 0 and len(a["rho"]) == 60  # off: counted as 0, nothing dropped
    x = a["pose"][:, 0].astype(float)
    clear = (x > 14.5 + 0.05) | (x < 14.5 - 0.05)  # away from the boundary (one cell)
    expect_empty = x + 4.2 < 18.7
    assert expect_empty[clear].sum() >= 30 and (~expect_empty[clear]).sum() >= 5
    on = CanonicalConfig(poses_per_path=60, reject_featureless=True)
    b, sb = sample_pairs(w, path, np.random.default_rng(0), on)
    dropped = np.isin(a["arclength"], b["arclength"], invert=True)
    assert np.array_equal(dropped[clear], expect_empty[clear])
    assert sb["featureless"] == dropped.sum()
    assert sb["kept"] == len(b["rho"]) == 60 - sb["featureless"]
    assert not featureless(b["sdf"], on.codec).any()
    for f in ("action", "pose", "frame_yaw", "rho", "sdf", "local_goal"):  # the same poses
        assert np.array_equal(b[f], a[f][~dropped]), f
    assert np.all(b["prev_action"][0] == 0)  # prev_action: the previous *kept* pose
    assert np.array_equal(b["prev_action"][1:], b["action"][:-1])


def bearing_in_frame(out) -> np.ndarray:
    """The local goal's bearing in F_s from the stored pose, local goal and frame yaw (rad)."""
    rel = out["local_goal"].astype(float) - out["pose"][:, :2].astype(float)
    return wrap(np.arctan2(rel[:, 1], rel[:, 0]) - out["frame_yaw"].astype(float))


def wrap(x):
    return (np.asarray(x, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def scene() -> tuple[World, np.ndarray]:
    w = World(
        bounds=(-1, -3, 9, 3),
        circles=[[2.5, 0.9, 0.35], [5.0, -0.8, 0.4]],
        boxes=[[3.6, -1.2, 0.6, 0.4, 0.4]],
    )
    t = np.linspace(0, 1, 200)
    return w, np.stack([0.2 + 7.5 * t, 0.6 * np.sin(2.5 * t * np.pi)], -1)


def decoded_end(out, cfg: CanonicalConfig) -> np.ndarray:
    """World position [N, 2] of each stored action's last decoded point: decode in the action's
    frame, rotate by the goal direction (``action_frame = "goal"``) and the frame yaw."""
    pts = cfg.action.path(out["action"].astype(np.float64), 64)[:, -1]
    rot = out["frame_yaw"].astype(float)
    if cfg.action_frame == "goal":
        gd = out["goal_direction"].astype(float)
        rot = rot + np.arctan2(gd[:, 1], gd[:, 0])
    c, s = np.cos(rot), np.sin(rot)
    return out["pose"][:, :2] + np.stack([c * pts[:, 0] - s * pts[:, 1],
                                          s * pts[:, 0] + c * pts[:, 1]], -1)  # fmt: skip


def test_ablation_gets_the_goal_direction_and_accepts_goals_all_around():
    """w/o goal alignment with uniform headings: the robot-frame cone rejects the goals behind
    the robot (outside_cone), the goal-relative action keeps every pose; the stored goal
    direction is the bearing of the stored local goal in F_s, and the decoded action ends at
    the local goal (the encoder's fit tolerance, 5 cm)."""
    w, path = scene()
    kw = {"poses_per_path": 40, "goal_aligned": False, "heading": "uniform"}
    robot = CanonicalConfig(**kw)
    a, sa = sample_pairs(w, path, np.random.default_rng(1), robot)
    assert sa["outside_cone"] >= 10 and "goal_direction" not in a  # goals behind: rejected
    goal = CanonicalConfig(**kw, goal_direction=True, action_frame="goal")
    b, sb = sample_pairs(w, path, np.random.default_rng(1), goal)
    assert sb["outside_cone"] == 0 and sb["kept"] == len(b["rho"]) >= 38
    psi = bearing_in_frame(b)
    assert np.mean(np.abs(psi) > math.pi / 2) > 0.3  # goals behind the robot are kept
    gd = b["goal_direction"].astype(float)
    assert np.allclose(gd, np.stack([np.cos(psi), np.sin(psi)], -1), atol=1e-5)
    assert np.allclose(np.hypot(gd[:, 0], gd[:, 1]), 1.0, atol=1e-6)
    assert np.allclose(b["frame_yaw"], b["pose"][:, 2], atol=1e-6)  # F_s = the robot frame
    err = np.linalg.norm(decoded_end(b, goal) - b["local_goal"], axis=1)
    assert err.max() < 0.05
    # the robot-frame action of the poses it kept decodes to the same goal without rotation
    assert np.linalg.norm(decoded_end(a, robot) - a["local_goal"], axis=1).max() < 0.05


def test_goal_aligned_options_change_nothing_but_add_the_unit_direction():
    w, path = scene()
    a, _ = sample_pairs(w, path, np.random.default_rng(2), CanonicalConfig(poses_per_path=10))
    cfg = CanonicalConfig(poses_per_path=10, goal_direction=True, action_frame="goal")
    b, _ = sample_pairs(w, path, np.random.default_rng(2), cfg)
    assert set(b) == set(a) | {"goal_direction"}
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    assert np.allclose(b["goal_direction"], [1.0, 0.0], atol=1e-6)


def test_option_validation():
    bad = [
        ({"action_frame": "robot"}, "action_frame"),
        ({"goal_aligned": False, "action_frame": "goal"}, "action_frame"),  # needs the goal
        ({"featureless_fraction": 1.5}, "featureless_fraction"),
        ({"reject_featureless": 1}, "reject_featureless"),
        ({"goal_direction": "yes"}, "goal_direction"),
    ]
    for table, key in bad:
        with pytest.raises(ConfigError, match=key):
            build(CanonicalConfig, table, "canonical")
    d = CanonicalConfig()
    assert (d.reject_featureless, d.goal_direction, d.action_frame) == (False, False, "frame")
