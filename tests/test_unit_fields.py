"""The work unit's settings of issue 13: optional arrays (per-path reference optimum, goal
direction), stored costs on an exact-SDF grid, featureless windows rejected; the store, reader,
validator, loader and Stage I trainer follow the field spec."""

from __future__ import annotations

import numpy as np
import pytest
import zarr
from fixtures import TINY_RECIPE

from autopath_data.fields import PATH_FIELDS, SAMPLE_FIELDS, fields, optional_keys
from autopath_data.pipeline.runner import RunOptions, run

# The shared tiny recipe with one 12-path world per shard.
TINY = TINY_RECIPE.replace("paths_per_world = 24", "paths_per_world = 12")
assert "paths_per_world = 12" in TINY
EXACT_FMM = ("solver.fmm.refine=4", "solver.fmm.exact_sdf=true", "solver.fmm.margin=0.0",
             "solver.fmm.strict_bounds=true", "solver.fmm.max_step=4.0")  # fmt: skip


@pytest.fixture(scope="module")
def recipe_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("recipe") / "tiny.toml"
    p.write_text(TINY)
    return str(p)


def make(recipe: str, out, overrides=(), n=24):
    res = run(RunOptions(recipe=recipe, n_paths=n, out=str(out), workers=1,
                         overrides=tuple(overrides), progress=False))  # fmt: skip
    assert res["paths"] == n
    return res


def arrays(store) -> set[str]:
    g = zarr.open_group(str(store), mode="r")
    return {f"{grp}/{k}" for grp in ("samples", "paths") for k, _ in g[grp].arrays()}


def test_optional_fields_spec():
    assert set(optional_keys()) == {
        "samples/goal_direction",
        "paths/reference_time",
        "paths/optimality_ratio",
    }
    # the lists every store has are those of before: no optional field among them
    assert "goal_direction" not in SAMPLE_FIELDS and "reference_time" not in PATH_FIELDS
    assert [s.name for s in fields("paths", ["paths/reference_time"])] == [
        *PATH_FIELDS[:6], "reference_time", *PATH_FIELDS[6:]]  # fmt: skip
    from autopath_data.dataset.layout import DatasetLayout
    from autopath_data.errors import DatasetError

    with pytest.raises(DatasetError, match="optional_fields"):
        DatasetLayout(n_shards=1, samples_per_shard=1, paths_per_shard=1,
                      optional_fields=("paths/cost",))  # fmt: skip


def test_default_store_has_exactly_the_arrays_of_before(recipe_file, tmp_path):
    from autopath_data.dataset import open_dataset

    make(recipe_file, tmp_path / "d")
    got = arrays(tmp_path / "d")
    want = {f"samples/{f}" for f in SAMPLE_FIELDS} | {f"paths/{f}" for f in PATH_FIELDS}
    assert want <= got and not (got & set(optional_keys()))
    ds = open_dataset(str(tmp_path / "d"))
    assert "optional_fields" not in ds.metadata["layout"]
    assert "paths/optimality_ratio" not in ds.metadata["stats"]


def test_reference_time_and_goal_direction_are_stored_read_and_trained(recipe_file, tmp_path):
    """Legacy FMM (its own grid is no reference): the unit computes T_ref with the 4x
    exact-SDF reference. Checked against the straight line at v_max (a lower bound of any
    travel time) and the stored cost; the arrays pass validate, reach the loader's batches and
    Stage I's state."""
    from autopath_data.dataset import open_dataset
    from autopath_data.dataset.torch_data import AutoPathTorchDataset
    from autopath_data.dataset.validate import dataset_info, validate_dataset
    from autopath_data.train.stage1 import Stage1Config, load_pairs, state_of, train_stage1

    ov = ("solver.validation.reference_time=true", "solver.validation.cost_resolution=0.01",
          "canonical.goal_direction=true")  # fmt: skip
    out = tmp_path / "d"
    make(recipe_file, out, ov)
    assert set(optional_keys()) <= arrays(out)
    assert validate_dataset(str(out)) == []
    ds = open_dataset(str(out))
    assert sorted(ds.metadata["layout"]["optional_fields"]) == sorted(optional_keys())
    p = {k: np.asarray(ds.paths[k][:], np.float64) for k in ds.paths.fields}
    straight = np.linalg.norm(p["goal"] - p["start"], axis=1) / 1.0  # v_max = 1 m/s
    assert np.all(p["reference_time"] >= 0.999 * straight)
    assert np.allclose(p["optimality_ratio"], p["cost"] / p["reference_time"], rtol=1e-6)
    assert np.all(p["optimality_ratio"] > 0.97) and np.median(p["optimality_ratio"]) < 1.3
    st = ds.metadata["stats"]["paths/optimality_ratio"]
    assert st["count"] == 24 and st["q50"] == pytest.approx(np.median(p["optimality_ratio"]))
    assert "paths/optimality_ratio" in dataset_info(str(out))["stats"]
    s = ds[:]
    assert s["goal_direction"].shape == (48, 2)
    assert np.allclose(s["goal_direction"], [1.0, 0.0], atol=1e-6)  # goal-aligned: (1, 0)
    batch = AutoPathTorchDataset(str(out), batched=True).__getitems__([0, 5, 9])
    assert batch["goal_direction"].shape == (3, 2)
    assert "goal_direction" in state_of(batch, "cpu", False)
    splits = load_pairs(str(out), val_fraction=0.5, seed=0)
    cfg = Stage1Config(max_steps=2, batch_size=8, progress=False, device="cpu", warmup_steps=0)
    res = train_stage1(splits, cfg)
    assert res.model.config.goal_direction  # the dataset's goal input is fed to the model
    assert res.model.mlp[0].in_features == res.model.config.features + 1 + 2 + 12


def test_paths_over_the_optimality_bound_are_redrawn(recipe_file, tmp_path):
    """``max_optimality_ratio``: the legacy 1x FMM's costlier paths are dropped (counted as
    ``suboptimal``) and replaced, so the run still stores exactly N paths, all within it."""
    from autopath_data.errors import ConfigError
    from autopath_data.pipeline.recipe import load_recipe

    ov = ("solver.validation.reference_time=true", "solver.validation.cost_resolution=0.01")
    base = make(recipe_file, tmp_path / "all", ov)
    r_all = zarr.open_group(str(tmp_path / "all"), mode="r")["paths/optimality_ratio"][:]
    bound = float(np.quantile(r_all, 0.5))  # half of the unfiltered paths lie above it
    res = make(
        recipe_file, tmp_path / "cut", (*ov, f"solver.validation.max_optimality_ratio={bound}")
    )
    ratio = zarr.open_group(str(tmp_path / "cut"), mode="r")["paths/optimality_ratio"][:]
    assert len(ratio) == 24 and np.all(ratio <= bound)
    assert res["rejected"].get("suboptimal", 0) > 0 and "suboptimal" not in base["rejected"]
    with pytest.raises(ConfigError, match="max_optimality_ratio"):
        load_recipe(
            recipe_file, n_paths=12, overrides=("solver.validation.max_optimality_ratio=1.1",)
        )
    with pytest.raises(ConfigError, match="max_optimality_ratio"):
        load_recipe(
            recipe_file, n_paths=12, overrides=(*ov, "solver.validation.max_optimality_ratio=0.5")
        )


def test_exact_fmm_reference_time_matches_the_independent_reference(recipe_file, tmp_path):
    """With the FMM's optimality settings the unit stores the chain's own time field value;
    it must agree with ``solvers.reference`` (separate code) at the stored queries."""
    from autopath_data.dataset import open_dataset
    from autopath_data.pipeline.recipe import load_recipe
    from autopath_data.pipeline.unit import chain_reference_is_exact
    from autopath_data.solvers.reference import Reference, ReferenceConfig

    ov = (*EXACT_FMM, "solver.validation.reference_time=true",
          "solver.validation.cost_resolution=0.01")  # fmt: skip
    r = load_recipe(recipe_file, ov, n_paths=12)
    assert chain_reference_is_exact(r) and not chain_reference_is_exact(load_recipe(recipe_file))
    out = tmp_path / "d"
    make(recipe_file, out, ov, n=12)
    ds = open_dataset(str(out))
    p = {k: np.asarray(ds.paths[k][:], np.float64) for k in ds.paths.fields}
    ref = Reference(r.make_world(0), r.footprint, ReferenceConfig(speed=r.solver.speed, refine=4))
    t = ref.time(p["start"], p["goal"])
    assert np.all(np.abs(p["reference_time"] / t - 1) < 0.01)
    assert np.all(p["optimality_ratio"] < 1.05)  # the exact-settings FMM is near-optimal


def test_cost_resolution_stores_costs_on_the_exact_sdf(recipe_file, tmp_path):
    """``solver.validation.cost_resolution`` > 0: stored costs are the exact-SDF travel time
    of the stored path (``solvers.reference.exact_path_metrics``, brute force), not the world
    grid's."""
    from autopath_data.dataset import open_dataset
    from autopath_data.pipeline.recipe import load_recipe
    from autopath_data.solvers.reference import ReferenceConfig, exact_path_metrics

    r = load_recipe(recipe_file, n_paths=12)
    world = r.make_world(0)
    errs = {}
    for tag, res in (("grid", 0.0), ("exact", 0.005)):
        out = tmp_path / tag
        make(recipe_file, out, (f"solver.validation.cost_resolution={res}",), n=12)
        ds = open_dataset(str(out))
        pts = [np.asarray(q, np.float64) for q in ds.paths["points"][:]]
        exact = exact_path_metrics(world, r.footprint, pts, ReferenceConfig(speed=r.solver.speed))[
            0
        ]
        errs[tag] = np.abs(np.asarray(ds.paths["cost"][:], np.float64) / exact - 1)
    # the stored 64-point polyline is not the validated path: a small difference remains
    assert np.median(errs["exact"]) < np.median(errs["grid"]) and errs["exact"].max() < 0.02


def test_barn_featureless_windows_are_rejected_and_counted(tmp_path):
    size = ("run.paths_per_shard=20", "run.paths_per_world=20", "run.starts_per_goal=20",
            'solver.chain=["fmm"]')  # fmt: skip
    got = {}
    for tag, flag in (("off", "false"), ("on", "true")):
        ov = (*size, f"canonical.reject_featureless={flag}")
        res = run(RunOptions(recipe="barn", n_paths=40, out=str(tmp_path / tag), workers=1,
                             overrides=ov, progress=False))  # fmt: skip
        assert res["paths"] == 40
        got[tag] = res
    assert all("featureless" not in u["canonical_pose_rejects"] for u in got["off"]["units"])
    assert sum(u["canonical_pose_rejects"]["featureless"] for u in got["on"]["units"]) > 0
    from autopath_data.canonical.config import SdfCodec
    from autopath_data.canonical.pairs import featureless

    codes = zarr.open_group(str(tmp_path / "on"), mode="r")["samples/sdf"][...]
    assert not featureless(codes, SdfCodec()).any()


@pytest.mark.parametrize("name", ["paper", "rects", "cellular", "rooms", "barn"])
def test_packaged_recipes_switch_the_settings_on(name):
    """The packaged recipes use the measured settings (docs/solvers.md, "Optimality";
    docs/benchmarks.md, "Diversity"); the defaults stay those of before."""
    from autopath_data.pipeline.recipe import load_recipe
    from autopath_data.pipeline.unit import chain_reference_is_exact, optional_fields

    r = load_recipe(name, n_paths=1000)
    f, o, v = r.solver.config("fmm"), r.solver.config("ompl"), r.solver.validation
    assert (f.refine, f.exact_sdf, f.strict_bounds, f.margin, f.max_step) == (4, True, True, 0, 4)
    assert (o.optimise, o.restarts, o.exact_validity) == (100, 4, True)
    assert (v.cost_resolution, v.reference_time, v.max_optimality_ratio) == (0.01, True, 1.15)
    assert v.fallback_invalid is (name != "paper")  # paper: grazing FMM paths are redrawn
    assert r.canonical.reject_featureless and chain_reference_is_exact(r)
    assert optional_fields(r) == ("paths/reference_time", "paths/optimality_ratio")


def test_settings_default_to_the_behaviour_of_before(recipe_file):
    from autopath_data.pipeline.recipe import load_recipe
    from autopath_data.pipeline.unit import optional_fields

    d = load_recipe(recipe_file, n_paths=12)  # a recipe that sets none of them
    assert (d.solver.validation.cost_resolution, d.solver.validation.reference_time) == (0, False)
    assert not d.canonical.reject_featureless and optional_fields(d) == ()
    assert (d.canonical.goal_direction, d.canonical.action_frame) == (False, "frame")


def test_dedupe_keeps_no_two_poses_of_a_shard_within_the_radius(recipe_file, tmp_path):
    """``canonical.dedupe_radius``: brute force over every pair of stored poses of a shard,
    none lies within the radius with a frame yaw within the angle; the rejects are counted
    (``duplicate_pose``) only when the setting is on."""
    size = ("run.starts_per_goal=12", "canonical.poses_per_path=1")
    on = (*size, "canonical.dedupe_radius=0.1", "canonical.dedupe_angle=0.3")
    got = {tag: make(recipe_file, tmp_path / tag, ov) for tag, ov in (("off", size), ("on", on))}
    assert all("duplicate_pose" not in u["rejected"] for u in got["off"]["units"])
    assert sum(u["rejected"].get("duplicate_pose", 0) for u in got["on"]["units"]) > 0
    for tag, expect_none in (("on", True), ("off", False)):
        g = zarr.open_group(str(tmp_path / tag), mode="r")
        pose, fy = g["samples/pose"][...].astype(float), g["samples/frame_yaw"][...].astype(float)
        close = 0
        for s in range(2):  # shards of 12 rows
            p, y = pose[12 * s : 12 * s + 12, :2], fy[12 * s : 12 * s + 12]
            d = np.linalg.norm(p[:, None] - p[None], axis=-1)
            a = np.abs((y[:, None] - y[None] + np.pi) % (2 * np.pi) - np.pi)
            close += int(np.triu((d <= 0.1) & (a <= 0.3), 1).sum())
        assert (close == 0) if expect_none else (close > 0), tag


def test_prior_feeds_the_goal_direction_when_configured():
    import torch

    from autopath_data.train.model import GaussianPathPrior, PriorConfig

    torch.manual_seed(0)
    cfg = PriorConfig(grid=16, channels=(4,), features=8, hidden=8, goal_direction=True)
    m = GaussianPathPrior(cfg)
    torch.nn.init.normal_(m.head.weight)  # the head starts at zero: make the state matter
    st = {"sdf": torch.zeros(2, 1, 16, 16), "rho": torch.ones(2), "prev_action": torch.zeros(2, 12)}
    a = m({**st, "goal_direction": torch.tensor([[1.0, 0.0], [1.0, 0.0]])})[0]
    b = m({**st, "goal_direction": torch.tensor([[1.0, 0.0], [-1.0, 0.0]])})[0]
    assert torch.equal(a[0], b[0]) and not torch.allclose(a[1], b[1])
    with pytest.raises(KeyError):
        m(st)
    plain = GaussianPathPrior(PriorConfig(grid=16, channels=(4,), features=8, hidden=8))
    assert plain.mlp[0].in_features == 8 + 1 + 12  # the default model is the one of before
