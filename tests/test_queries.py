"""Start/goal sampling: determinism, clearance, reachability, distance range, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopath_data.errors import ConfigError, WorldError
from autopath_data.queries import (
    QueryConfig,
    QuerySampler,
    sample_goals_and_starts,
    sample_queries,
)
from autopath_data.worlds.families import make_world
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

DISC = Footprint(radius=0.2)
# a wall splits the world into a left and a right half (x < 4.9 / x > 5.1)
SPLIT = World(
    (0, 0, 10, 6),
    boxes=[[5.0, 3.0, 0.2, 6.0, 0.0]],
    circles=[[2, 2, 0.5], [8, 4, 0.7]],
    family="split",
    seed=7,
)


def test_deterministic_and_seed_dependent():
    a = sample_queries(SPLIT, DISC, 200, np.random.default_rng(5))
    b = sample_queries(SPLIT, DISC, 200, np.random.default_rng(5))
    c = sample_queries(SPLIT, DISC, 200, np.random.default_rng(6))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31), st.floats(0.0, 0.3), st.floats(0.0, 3.0), st.floats(0.5, 6.0))
def test_constraints_hold(seed, clearance, dmin, span):
    cfg = QueryConfig(min_clearance=clearance, min_distance=dmin, max_distance=dmin + span)
    s, g = sample_queries(SPLIT, DISC, 100, np.random.default_rng(seed), cfg)
    assert s.shape == g.shape == (100, 2)
    for p in (s, g):
        assert np.all(SPLIT.signed_distance(p) - DISC.radius >= clearance)
        assert np.all(SPLIT.in_bounds(p, margin=DISC.radius))
    d = np.hypot(*(s - g).T)
    assert np.all((d >= dmin) & (d <= dmin + span))
    # never across the wall, and the components agree
    assert np.all((s[:, 0] < 5) == (g[:, 0] < 5))
    lab = DISC.free_components(SPLIT)
    ls, lg = DISC.component_of(SPLIT, s, lab), DISC.component_of(SPLIT, g, lab)
    assert np.all(ls == lg) and np.all(ls > 0)


def test_uniform_over_free_space():
    world = World((0, 0, 10, 10), family="empty")
    s, _ = sample_queries(
        world, DISC, 20_000, np.random.default_rng(0), QueryConfig(min_distance=0.0)
    )
    # uniform in [0.2, 9.8]^2: each quarter holds a quarter of the samples
    counts = np.histogram2d(s[:, 0], s[:, 1], bins=2, range=[[0.2, 9.8], [0.2, 9.8]])[0]
    assert np.all(np.abs(counts / 20_000 - 0.25) < 0.015)
    assert s.min() >= 0.2 and s.max() <= 9.8


def test_goal_major_blocks():
    cfg = QueryConfig(min_distance=1.0, max_distance=3.0)
    s, g = sample_goals_and_starts(SPLIT, DISC, 6, 25, np.random.default_rng(1), cfg)
    assert s.shape == g.shape == (150, 2)
    blocks = g.reshape(6, 25, 2)
    assert np.all(blocks == blocks[:, :1])  # each goal repeated
    assert len(np.unique(blocks[:, 0], axis=0)) == 6
    d = np.hypot(*(s - g).T)
    assert np.all((d >= 1.0) & (d <= 3.0))
    assert np.all((s[:, 0] < 5) == (g[:, 0] < 5))
    again = sample_goals_and_starts(SPLIT, DISC, 6, 25, np.random.default_rng(1), cfg)
    np.testing.assert_array_equal(again[0], s)


def test_family_world_with_box_footprint():
    world = make_world("random_dense", {"size": 6.0}, 2)
    fp = Footprint("box", length=0.5, width=0.3)
    labels = fp.free_components(world)
    s, g = QuerySampler(world, fp, labels=labels).pairs(50, np.random.default_rng(3))
    assert np.all(world.signed_distance(s) >= fp.circumscribed_radius + 0.05)
    assert np.all(fp.component_of(world, s, labels) == fp.component_of(world, g, labels))


def test_no_free_space_names_the_world():
    full = World((0, 0, 4, 4), boxes=[[2, 2, 4.5, 4.5, 0]], family="solid", seed=3)
    with pytest.raises(WorldError, match=r"family='solid' seed=3 hash=[0-9a-f]{16}.*no free space"):
        sample_queries(full, DISC, 10, np.random.default_rng(0))
    tiny = World((0, 0, 0.3, 0.3), family="tiny")
    with pytest.raises(WorldError, match="no free space"):
        sample_queries(tiny, DISC, 10, np.random.default_rng(0))


def test_impossible_distance_raises():
    cfg = QueryConfig(min_distance=20.0, max_tries=3)
    with pytest.raises(WorldError, match="found only 0 of 5 start/goal pairs in 3 rounds"):
        sample_queries(SPLIT, DISC, 5, np.random.default_rng(0), cfg)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"min_clearance": -0.1}, "min_clearance"),
        ({"min_distance": -1.0}, "min_distance"),
        ({"min_distance": 2.0, "max_distance": 1.0}, "max_distance"),
        ({"max_tries": 0}, "max_tries"),
        ({"min_clearance": math.nan}, "min_clearance"),
    ],
)
def test_config_validation(kw, field):
    with pytest.raises(ConfigError) as e:
        QueryConfig(**kw)
    assert e.value.field == field


def test_zero_queries_and_bad_labels():
    s, g = sample_queries(SPLIT, DISC, 0, np.random.default_rng(0))
    assert s.shape == g.shape == (0, 2)
    with pytest.raises(WorldError, match="labels"):
        QuerySampler(SPLIT, DISC, labels=np.zeros((3, 3)))
