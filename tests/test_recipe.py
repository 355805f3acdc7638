"""Recipes: discovery, packaged copies, one typed resolve with dotted-key errors, overrides,
planning, and the solver / family registries a recipe is derived from."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopath_data.config import check
from autopath_data.errors import ConfigError
from autopath_data.pipeline import recipe as rc
from autopath_data.pipeline.plan import RunPlan, unit_rng, world_seed
from autopath_data.solvers.base import SpeedModel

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


@pytest.mark.parametrize("name", sorted(EXPECTED | {"paper-pcplanner"}))
def test_shipped_recipes_validate(name):
    r = rc.load_recipe(name)
    assert r.run.paths_per_shard > 0
    assert r.solver.chain
    assert r.plan is None  # resolved without a run size
    table = r.to_table()
    # The resolved form (stored in the metadata) resolves to the same recipe and table.
    assert rc.Recipe.resolve(table) == r
    assert json.dumps(rc.Recipe.resolve(table).to_table()) == json.dumps(table)
    run = rc.load_recipe(name, n_paths=2000, seed=5)
    assert rc.Recipe.resolve(run.to_table(), n_paths=2000) == run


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
    assert r.solver.config("fmm").order == 1
    assert r.solver.tables["fmm"]["order"] == 1  # as written, for the metadata
    assert r.solver.make_solvers()[0].config.order == 1


def test_speed_table_reaches_every_solver():
    r = rc.load_recipe("paper", ["solver.speed.v_max=2.0"])
    assert r.solver.speed.v_max == 2.0
    for name in ("fmm", "neural", "ompl"):
        assert r.solver.config(name).speed.v_max == 2.0
    assert r.to_table()["solver"]["speed"]["v_max"] == 2.0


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


# ------------------------------------------------------------------ bounded inputs, errors
@pytest.mark.parametrize(
    "override, field, message",
    [
        ("run.oversample=inf", "run.oversample", "must be in [1, 100], got inf"),
        ("run.oversample=nan", "run.oversample", "got nan"),
        ("world.resolution=inf", "world.resolution", "must be in [0.001, 10] m, got inf"),
        ("world.resolution=1e-9", "world.resolution", "got 1e-09"),
        ("canonical.poses_per_path=1000000000", "canonical.poses_per_path", "[1, 10000]"),
        (
            "run.paths_per_shard=10000000;run.paths_per_world=0",
            "run.paths_per_shard",
            "[1, 1_000_000]",
        ),
        ("run.worlds=100000000", "run.worlds", "[1, 10_000_000]"),
        ("run.max_rounds=1000000", "run.max_rounds", "[1, 1000]"),
        ("footprint.radius=inf", "footprint.radius", "(0, 10] m"),
        (
            "solver.neural.training.steps=1000000000000",
            "solver.neural.training.steps",
            "[1, 10_000_000]",
        ),
        ("solver.ompl.time_budget=inf", "solver.ompl.time_budget", "(0, 3600] s"),
        ("solver.fmm.max_steps=100000000000", "solver.fmm.max_steps", "[0, 10_000_000]"),
        ("solver.speed.v_max=inf", "solver.fmm.speed.v_max", "(0, 100] m/s"),
        ("canonical.lidar.resolution_deg=1e-9", "canonical.lidar.resolution_deg", "[0.01, 360]"),
        ("canonical.lidar.range_max=inf", "canonical.lidar.range_max", "(0, 1000] m"),
        ("canonical.grid=[100000, 100000]", "canonical.grid[0]", "[1, 1024]"),
        ("canonical.action.n=100000", "canonical.action.n", "[1, 64]"),
        ("queries.max_tries=1000000000", "queries.max_tries", "[1, 10000]"),
        ("queries.max_distance=nan", "queries.max_distance", "must be > min_distance"),
        ("storage.path_points=1000000", "storage.path_points", "[2, 10000]"),
        ("world.params.size=1000", "world.resolution", "exceeds 100_000_000 nodes"),
        ("run.paths_per_shard=1000000;run.paths_per_world=0", "run.paths_per_shard", "pairs per"),
    ],
)
def test_every_numeric_setting_is_bounded(override, field, message):
    with pytest.raises(ConfigError) as e:
        rc.load_recipe("paper", override.split(";"))
    assert e.value.field == field, str(e.value)
    assert message in str(e.value)
    assert len(str(e.value).splitlines()) == 1


def test_huge_paths_fail_at_once():
    import tracemalloc

    from autopath_data.pipeline.plan import MAX_PATHS, check_paths

    # refused from the numbers alone: nothing is enumerated (traced memory stays small)
    tracemalloc.start()
    with pytest.raises(ConfigError) as e:
        RunPlan(n_paths=10**15, paths_per_shard=1000, poses_per_path=2)
    assert e.value.field == "paths" and "[1, 1_000_000_000]" in str(e.value)
    with pytest.raises(ConfigError, match=r"^--paths: must be in \[1, 1_000_000_000\]"):
        check_paths(10**15)
    with pytest.raises(ConfigError, match="canonical.poses_per_path"):
        RunPlan(n_paths=10, paths_per_shard=1000, poses_per_path=10**9)
    with pytest.raises(ConfigError, match="pairs per shard"):
        RunPlan(n_paths=10**6, paths_per_shard=10**6, poses_per_path=2)
    plan = RunPlan(n_paths=MAX_PATHS, paths_per_shard=1000, poses_per_path=2)
    assert plan.n_shards == 10**6  # the largest run still plans without enumerating
    peak_mb = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    assert peak_mb < 20, peak_mb


def test_binary_recipe_file_is_a_one_line_error_naming_it(tmp_path):
    png = tmp_path / "picture.toml"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4)
    with pytest.raises(ConfigError) as e:
        rc.load_recipe(str(png))
    msg = str(e.value)
    assert e.value.field == "recipe" and str(png) in msg and "UTF-8" in msg
    assert len(msg.splitlines()) == 1
    nul = tmp_path / "nul.toml"
    nul.write_bytes(b"description = 'x'\n\x00\x00\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        rc.load_recipe(str(nul))
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 50_000)
    with pytest.raises(ConfigError, match="deep.toml"):
        rc.load_recipe(str(deep))
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (rc.MAX_RECIPE_BYTES + 10))
    with pytest.raises(ConfigError, match="larger than"):
        rc.load_recipe(str(big))


def test_packaged_name_wins_over_a_same_named_folder(tmp_path, monkeypatch):
    (tmp_path / "paper").mkdir()
    monkeypatch.chdir(tmp_path)
    assert rc.find_recipe("paper") == rc.list_recipes()["paper"]
    assert rc.load_recipe("paper") == rc.load_recipe(str(rc.list_recipes()["paper"]))
    with pytest.raises(ConfigError, match=r"\./paper is a directory"):
        rc.find_recipe("./paper")
    with pytest.raises(ConfigError, match="no such recipe file: sub/x"):
        rc.find_recipe("sub/x")
    with pytest.raises(ConfigError, match="no such recipe file: nope.toml"):
        rc.find_recipe("nope.toml")
    (tmp_path / "mine").write_bytes((REPO / "generators" / "rects.toml").read_bytes())
    assert rc.find_recipe("mine") == Path("mine")  # a bare file name still works
    assert rc.looks_like_path("./paper") and rc.looks_like_path("/x/paper")
    assert rc.looks_like_path("x.toml") and not rc.looks_like_path("paper")


# ------------------------------------------------------------------ one typed resolve
def test_resolve_gives_one_frozen_typed_recipe_with_its_plan():
    from autopath_data.canonical.config import CanonicalConfig
    from autopath_data.dataset.writer import StorageConfig
    from autopath_data.queries import QueryConfig
    from autopath_data.solvers.base import SpeedModel
    from autopath_data.solvers.fmm import FmmConfig
    from autopath_data.worlds.families import RandomDenseConfig

    r = rc.load_recipe("paper", ["run.worlds=3", "run.paths_per_world=0"], n_paths=2500, seed=9)
    assert isinstance(r.world, rc.WorldSection) and isinstance(r.world.params, RandomDenseConfig)
    assert isinstance(r.run, rc.RunSection) and r.run.seed == 9
    assert isinstance(r.queries, QueryConfig) and isinstance(r.canonical, CanonicalConfig)
    assert isinstance(r.storage, StorageConfig)
    assert isinstance(r.solver.speed, SpeedModel)
    assert isinstance(r.solver.validation, rc.ValidationSection)
    assert set(r.solver.configs) == {"fmm", "ompl"}  # the chain's (no other table is set)
    assert isinstance(r.solver.configs["fmm"], FmmConfig)
    assert r.solver.configs["fmm"].speed == r.solver.speed  # [solver.speed] shared
    plan = r.plan
    assert isinstance(plan, RunPlan)
    # exactly 2500 paths: the largest shard size <= 1000 dividing 2500
    assert (plan.n_paths, plan.paths_per_shard, plan.n_shards, plan.n_worlds) == (2500, 625, 4, 3)
    assert plan.poses_per_path == r.canonical.poses_per_path and plan.seed == 9
    assert [r.world_seed(w) for w in range(3)] == [world_seed(9, w) for w in range(3)]
    assert plan.world_seeds() == [world_seed(9, w) for w in range(3)]
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.run = r.run  # type: ignore[misc]
    # a run smaller than a shard is one short shard, and the table says so
    small = rc.load_recipe("paper", ["run.paths_per_world=0"], n_paths=7)
    assert small.plan.n_paths == small.plan.paths_per_shard == small.run.paths_per_shard == 7
    assert small.to_table()["run"]["paths_per_shard"] == 7
    with pytest.raises(ValueError, match="no run plan"):
        rc.load_recipe("paper").world_seed(0)


def test_index_seeds_come_from_the_plan():
    r = rc.load_recipe("barn", ["world.seed_offset=10"], n_paths=1500)
    assert r.plan.seed_mode == "index" and r.plan.n_worlds == 3
    assert r.plan.world_seeds() == [10, 11, 12]
    assert r.make_world(2).seed == 12


def test_a_run_resolves_the_recipe_once(monkeypatch, tmp_path):
    """The driver resolves once; a unit reads the resolved object and parses nothing."""
    import autopath_data.config as cfgmod
    from autopath_data.pipeline import runner, unit
    from autopath_data.solvers import registry

    built: list[str] = []
    real = cfgmod.build

    def counting(cls, mapping, field=""):
        built.append(cls.__name__)
        return real(cls, mapping, field)

    for mod in (cfgmod, rc, registry):
        monkeypatch.setattr(mod, "build", counting)
    opts = runner.RunOptions(recipe="paper", n_paths=20, out=str(tmp_path / "x"))
    recipe = runner.resolve(opts)
    for name in ("QueryConfig", "CanonicalConfig", "StorageConfig", "FmmConfig", "OmplConfig"):
        assert built.count(name) == 1, (name, built)
    built.clear()
    ctx = unit.UnitContext(unit.UnitSpec(recipe=recipe, out=opts.out))
    assert ctx.recipe is recipe and ctx.plan is recipe.plan and built == []


# ------------------------------------------------------------------ registries
@dataclasses.dataclass(frozen=True)
class ToyConfig:
    """A test solver's settings: FMM under another name, with one extra knob."""

    knob: int = 1
    speed: SpeedModel = dataclasses.field(default_factory=SpeedModel)

    def __post_init__(self) -> None:
        check(self.knob >= 0, "knob", f"must be >= 0, got {self.knob}")


class ToySolver:
    name = "toy"

    def __init__(self, config: ToyConfig):
        from autopath_data.solvers.fmm import FmmConfig, FmmSolver

        self.config = config
        self._fmm = FmmSolver(FmmConfig(speed=config.speed, margin=0.02))

    def plan(self, world, starts, goals, footprint):
        batch = self._fmm.plan(world, starts, goals, footprint)
        batch.solver = self.name
        return batch


@dataclasses.dataclass(frozen=True)
class ToyWorldConfig:
    size: float = 4.0
    posts: int = 3

    def __post_init__(self) -> None:
        from autopath_data.config import check_range

        check_range(self.posts, "posts", 0, 10)


def _toy_world(cfg: ToyWorldConfig, seed: int, resolution: float):
    from autopath_data.worlds.world import World

    rng = np.random.default_rng(seed)
    circles = np.c_[rng.uniform(1, cfg.size - 1, (cfg.posts, 2)), np.full(cfg.posts, 0.15)]
    return World((0.0, 0.0, cfg.size, cfg.size), circles=circles, resolution=resolution)


@pytest.fixture
def toys():
    """A toy solver and a toy family, registered only for the test."""
    from autopath_data.solvers import registry
    from autopath_data.worlds import families

    registry.register_solver("toy", ToyConfig, ToySolver, description="test")
    families.register_family(
        "toy_posts",
        ToyWorldConfig,
        _toy_world,
        description="test",
        bounds=lambda c: (0.0, 0.0, c.size, c.size),
    )
    try:
        yield
    finally:
        registry.unregister_solver("toy")
        families.unregister_family("toy_posts")


def test_a_registered_solver_is_a_recipe_section(toys):
    from autopath_data.solvers.registry import SOLVERS

    r = rc.load_recipe("paper", ['solver.chain=["toy", "fmm"]', "solver.toy.knob=4"])
    assert r.solver.chain == ("toy", "fmm")
    assert isinstance(r.solver.config("toy"), ToyConfig) and r.solver.config("toy").knob == 4
    assert r.solver.config("toy").speed == r.solver.speed  # [solver.speed] reaches it too
    assert [type(s).__name__ for s in r.solver.make_solvers()] == ["ToySolver", "FmmSolver"]
    assert not r.solver.needs_torch and SOLVERS["neural"].needs_torch
    assert r.to_table()["solver"]["toy"] == {"knob": 4}
    with pytest.raises(ConfigError) as e:
        rc.load_recipe("paper", ["solver.toy.bogus=1"])
    assert e.value.field == "solver.toy.bogus" and "unknown key (known: knob, speed)" in str(
        e.value
    )
    with pytest.raises(ConfigError) as e:
        rc.load_recipe("paper", ["solver.toy.knob=-1"])  # a table not in the chain is checked too
    assert e.value.field == "solver.toy.knob"
    with pytest.raises(ConfigError, match=r"known: chain, fmm, neural, ompl, speed, toy, valid"):
        rc.load_recipe("paper", ["solver.tooy.knob=1"])
    with pytest.raises(
        ConfigError, match=r"unknown solver 'tooy' \(known: fmm, neural, ompl, toy\)"
    ):
        rc.load_recipe("paper", ['solver.chain=["tooy"]'])


def test_a_registered_family_is_a_recipe_world(toys):
    r = rc.load_recipe("paper", ['world.family="toy_posts"', "world.params={posts = 5}"])
    assert r.world.params == ToyWorldConfig(posts=5)
    with pytest.raises(ConfigError) as e:
        rc.load_recipe("paper", ['world.family="toy_posts"', "world.params={posts = 50}"])
    assert e.value.field == "world.params.posts"
    with pytest.raises(ConfigError) as e:  # the family's bounds bound the grid before building
        rc.load_recipe("paper", ['world.family="toy_posts"', "world.params={size = 900.0}"])
    assert e.value.field == "world.resolution"
    with pytest.raises(ConfigError, match="unknown family 'toy_post' .*toy_posts"):
        rc.load_recipe("paper", ['world.family="toy_post"', "world.params={}"])


def test_toy_solver_and_family_run_end_to_end(toys, tmp_path):
    """Named in a recipe, a test-registered solver and family make a dataset; a store made
    before the solver was registered still resumes."""
    import zarr
    from fixtures import TINY_RECIPE as TINY

    from autopath_data.pipeline import unit
    from autopath_data.pipeline.runner import RunOptions, run
    from autopath_data.solvers import registry

    recipe = tmp_path / "toy.toml"
    recipe.write_text(
        TINY.replace('family = "random_dense"', 'family = "toy_posts"')
        .replace("size = 4.0\ndensity = 0.12", "posts = 3")
        .replace('chain = ["fmm"]', 'chain = ["toy"]\n\n[solver.toy]\nknob = 2')
    )
    out = tmp_path / "ds"
    res = run(RunOptions(recipe=str(recipe), n_paths=12, out=str(out), progress=False))
    assert res["paths"] == 12 and res["solver_mix"] == {"toy": 12}
    meta = zarr.open_group(str(out), mode="r").attrs["autopath"]
    assert meta["recipe"]["solver"]["toy"] == {"knob": 2} and meta["solvers"] == ["toy"]
    assert meta["recipe"]["world"]["params"] == {"size": 4.0, "posts": 3}
    # the unit's typed result
    spec = unit.UnitSpec(recipe=rc.load_recipe(str(recipe), n_paths=12), out=str(out))
    rows = unit.solve_unit(unit.UnitContext(spec), 0)
    assert isinstance(rows, unit.UnitRows) and rows.n_paths == 12 and rows.n_pairs == 24
    assert rows.solver_mix == {"toy": 12} and rows.world.family == "toy_posts"
    # a store of a recipe without the toy solver, made while it was not registered
    plain = tmp_path / "plain.toml"
    plain.write_text(recipe.read_text().replace('chain = ["toy"]', 'chain = ["fmm"]'))
    plain.write_text(plain.read_text().replace("[solver.toy]\nknob = 2", ""))
    registry.unregister_solver("toy")
    run(RunOptions(recipe=str(plain), n_paths=12, out=str(tmp_path / "p"), progress=False))
    registry.register_solver("toy", ToyConfig, ToySolver)
    again = run(
        RunOptions(
            recipe=str(plain), n_paths=12, out=str(tmp_path / "p"), resume=True, progress=False
        )
    )
    assert again["units_run"] == 0 and again["shards_done"] == 1


def test_registries_refuse_duplicates_and_reserved_names(toys):
    from autopath_data.solvers import registry
    from autopath_data.worlds import families

    with pytest.raises(ValueError, match="already registered"):
        registry.register_solver("toy", ToyConfig, ToySolver)
    with pytest.raises(ValueError, match="reserved"):
        registry.register_solver("speed", ToyConfig, ToySolver)
    with pytest.raises(ValueError, match="already registered"):
        families.register_family("toy_posts", ToyWorldConfig, _toy_world)

    @registry.register_solver("toy2", ToyConfig)
    class Toy2(ToySolver):
        pass

    try:
        assert registry.make_solver("toy2", {"knob": 3}).config.knob == 3
    finally:
        registry.unregister_solver("toy2")
