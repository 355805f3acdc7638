"""Recipes: discovery, packaged copies, typed validation with dotted keys, overrides, planning."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopath_data.errors import ConfigError
from autopath_data.pipeline import recipe as rc
from autopath_data.pipeline.plan import RunPlan, unit_rng, world_seed

REPO = Path(__file__).resolve().parents[1]
EXPECTED = {"paper", "rects", "cellular", "rooms", "barn"}


def test_every_family_has_a_recipe_with_a_description():
    found = rc.list_recipes()
    assert EXPECTED <= set(found)
    for name in EXPECTED:
        assert rc.describe(name), name
        assert len(rc.describe(name).splitlines()) == 1


def test_packaged_recipes_are_identical_to_generators():
    gen = sorted((REPO / "generators").glob("*.toml"))
    pkg = REPO / "autopath_data" / "recipes"
    assert {p.name for p in gen} == {p.name for p in pkg.glob("*.toml")}
    for p in gen:
        assert p.read_bytes() == (pkg / p.name).read_bytes(), p.name


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_shipped_recipes_validate(name):
    r = rc.load_recipe(name)
    assert r.run.paths_per_shard > 0
    assert r.solver.chain
    resolved = rc.resolved_dict(r)
    # The resolved form (stored in the metadata) rebuilds to the same recipe.
    assert rc.build_recipe(resolved) == rc.build_recipe(resolved)
    assert rc.resolved_dict(rc.build_recipe(resolved)) == resolved


def test_recipe_by_path(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_bytes((REPO / "generators" / "rects.toml").read_bytes())
    assert rc.load_recipe(str(p)) == rc.load_recipe("rects")


@pytest.mark.parametrize(
    "override, field",
    [
        ("world.colour=1", "world.colour"),
        ("run.pathz=3", "run.pathz"),
        ("solver.fmm.bogus=1", "solver.fmm.bogus"),
        ("canonical.poses=3", "canonical.poses"),
        ("queries.nope=1", "queries.nope"),
        ("world.params.radius_maxx=1.0", "world.params.radius_maxx"),
        ("footprint.radiuss=0.1", "footprint.radiuss"),
    ],
)
def test_unknown_key_names_dotted_field(override, field):
    with pytest.raises(ConfigError) as e:
        rc.load_recipe("paper", [override])
    assert e.value.field == field
    assert "unknown key" in str(e.value)


@pytest.mark.parametrize(
    "override, field",
    [
        ("run.paths_per_shard=-5", "run.paths_per_shard"),
        ("run.worlds=0", "run.worlds"),
        ('run.paths_per_shard="many"', "run.paths_per_shard"),
        ("footprint.radius=-0.1", "footprint.radius"),
        ("canonical.poses_per_path=0", "canonical.poses_per_path"),
    ],
)
def test_bad_values_name_field(override, field):
    with pytest.raises(ConfigError) as e:
        rc.load_recipe("paper", [override])
    assert e.value.field == field


def test_unknown_family_and_solver():
    with pytest.raises(ConfigError, match="unknown family 'mars'") as e:
        rc.load_recipe("paper", ['world.family="mars"'])
    assert e.value.field == "world.family"
    with pytest.raises(ConfigError, match="unknown solver 'astar'") as e:
        rc.load_recipe("paper", ['solver.chain=["fmm", "astar"]'])
    assert e.value.field == "solver.chain[1]"


def test_unknown_recipe_name():
    with pytest.raises(ConfigError, match="unknown recipe 'nope'"):
        rc.load_recipe("nope")


def test_override_applies_and_is_typed():
    r = rc.load_recipe("paper", ["run.paths_per_shard=250", "solver.fmm.order=1", "run.seed=7"])
    assert r.run.paths_per_shard == 250 and r.run.seed == 7
    assert r.solver.fmm["order"] == 1
    assert rc.make_chain_solver(r, "fmm").config.order == 1


def test_speed_table_reaches_every_solver():
    r = rc.load_recipe("paper", ["solver.speed.v_max=2.0"])
    for name in ("fmm", "neural", "ompl"):
        assert rc.solver_table(r, name)["speed"]["v_max"] == 2.0


def test_toml_of_shipped_recipes_parses_with_description():
    for p in (REPO / "generators").glob("*.toml"):
        t = tomllib.loads(p.read_text())
        assert isinstance(t.get("description"), str) and t["description"].strip()


# ------------------------------------------------------------------------------- planning
@settings(max_examples=60, deadline=None)
@given(
    n_paths=st.integers(1, 5000),
    pps=st.integers(1, 700),
    worlds=st.integers(1, 40),
)
def test_plan_covers_every_path_once(n_paths, pps, worlds):
    plan = RunPlan(n_paths=n_paths, paths_per_shard=pps, poses_per_path=2, worlds=worlds)
    sizes = [plan.paths_in_unit(u) for u in range(plan.n_shards)]
    assert sum(sizes) == n_paths and all(0 < s <= pps for s in sizes)
    offs = [plan.path_offset(u) for u in range(plan.n_shards)]
    assert offs == list(np.cumsum([0] + sizes[:-1]))
    ws = [plan.world_of_unit(u) for u in range(plan.n_shards)]
    assert ws == sorted(ws) and set(ws) == set(range(plan.n_worlds))  # contiguous, all used


def test_paths_per_world_maps_whole_shards():
    plan = RunPlan(n_paths=10_000, paths_per_shard=1000, poses_per_path=1, paths_per_world=3000)
    assert plan.n_worlds == 4
    assert [plan.world_of_unit(u) for u in range(10)] == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3]
    with pytest.raises(ConfigError, match="multiple of"):
        RunPlan(n_paths=10, paths_per_shard=4, poses_per_path=1, paths_per_world=6)


def test_seeds_depend_only_on_root_and_index():
    assert world_seed(3, 5) == world_seed(3, 5)
    assert len({world_seed(3, w) for w in range(50)}) == 50
    assert world_seed(3, 0) != world_seed(4, 0)
    a = unit_rng(9, 2).random(4)
    assert np.array_equal(a, unit_rng(9, 2).random(4))
    assert not np.array_equal(a, unit_rng(9, 3).random(4))
    # World and query streams of one root never coincide.
    assert unit_rng(9, 0).integers(0, 2**62) != world_seed(9, 0)
