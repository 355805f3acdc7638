"""Other tools read a store: xarray (dimension names, the SDF window's coordinates, the SDF
decoded to metres through CF attributes) and tensorstore, a second zarr v3 implementation
(every array of every packaged recipe's store, which uses only codecs of the zarr v3 spec)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import zarr
from fixtures import write_synthetic_dataset

from autopath_data.dataset import open_dataset

xr = pytest.importorskip("xarray")

# The codecs of the zarr v3 specification (core codecs + sharding), as the spec lists them.
V3_SPEC_CODECS = {"bytes", "transpose", "blosc", "gzip", "zstd", "crc32c", "sharding_indexed"}


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    """Two shards of synthetic rows with the default canonical parameters."""
    return write_synthetic_dataset(
        str(tmp_path_factory.mktemp("xr") / "ds.zarr"), 2, 32, 4
    ).location.url


@pytest.fixture(scope="module")
def recipe_stores(tmp_path_factory) -> dict[str, str]:
    """A tiny store of every packaged recipe."""
    from autopath_data.pipeline.recipe import list_recipes
    from autopath_data.pipeline.runner import RunOptions, run

    out = {}
    for name in list_recipes():
        p = str(tmp_path_factory.mktemp(name) / "ds.zarr")
        # the store's codecs are the point here, not the expert: a neural recipe's field is
        # trained for a few steps, without repair or relaxation (OMPL plans most of its paths)
        fast = ("solver.neural.training.steps=20", "solver.neural.cache=false",
                "solver.neural.repair.vias=[]", "solver.neural.repair.relax_iters=0")  # fmt: skip
        fast = fast if "pcplanner" in name else ()
        run(RunOptions(recipe=name, n_paths=6, out=p, workers=1, progress=False, overrides=fast))
        out[name] = p
    return out


def _arrays(root: str) -> list[tuple[str, dict]]:
    """(path, zarr.json) of every array under ``root``."""
    out = []
    for f in sorted(Path(root).rglob("zarr.json")):
        meta = json.loads(f.read_text())
        if meta.get("node_type") == "array":
            out.append((str(f.parent.relative_to(root)), meta))
    return out


def _codec_names(codecs) -> set[str]:
    names = set()
    for c in codecs:
        names.add(c["name"])
        conf = c.get("configuration") or {}
        names |= _codec_names(conf.get("codecs", [])) | _codec_names(conf.get("index_codecs", []))
    return names


def test_xarray_decodes_the_sdf_to_metres_like_the_reader(store):
    ds = open_dataset(store, decode=True)
    x = xr.open_zarr(store, group="samples")
    assert x.sdf.dims == ("sample", "y", "x") and x.action.dims == ("sample", "action_dim")
    assert x.pose.dims == ("sample", "pose_dim") and x.sizes["sample"] == len(ds)
    codes = np.asarray(zarr.open_array(f"{store}/samples/sdf", mode="r")[:])
    codec = ds.sdf_codec
    # xarray's CF decode (float64) is exactly lo + quantum * code, and the reader's float32 SDF
    # is that value rounded to float32
    np.testing.assert_array_equal(x.sdf.values, codec["lo"] + codec["quantum"] * codes)
    np.testing.assert_array_equal(x.sdf.values.astype(np.float32), ds[:]["sdf"])
    assert x.sdf.attrs["units"] == "m"
    assert x.action.attrs["components"][:2] == ["r_1", "r_2"]
    assert x.action.attrs["components"][6:] == [f"theta_{i}" for i in range(1, 7)]
    # coordinates: the canonical window's cell centres, as the canonical stage computes them
    from autopath_data.canonical.config import CanonicalConfig

    xs, ys = CanonicalConfig().cell_centres()
    np.testing.assert_allclose(x.x.values, xs, atol=1e-12)
    np.testing.assert_allclose(x.y.values, ys, atol=1e-12)
    assert x.x.attrs["units"] == "m"
    near = x.sdf.isel(sample=3).sel(x=1.03, y=-0.47, method="nearest")  # centre (1.02, -0.48)
    assert float(near) == pytest.approx(float(ds[3]["sdf"][40, 25]))  # row 40 (y), column 25


def test_xarray_opens_paths_worlds_and_world_grids(store):
    ds = open_dataset(store)
    p = xr.open_zarr(store, group="paths")
    assert p.points.dims == ("path", "point", "xy") and p.sizes["path"] == ds.n_paths
    w = xr.open_zarr(store, group="worlds")
    assert w.bounds.dims == ("world", "bound")
    g = xr.open_zarr(store, group="worlds/items/000001")
    np.testing.assert_allclose(g.sdf.values, ds.worlds.grid(1), rtol=0, atol=1e-6)
    world = ds.world(1)
    np.testing.assert_allclose(g.grid_x.values, world.xs, atol=1e-9)
    np.testing.assert_allclose(g.grid_y.values, world.ys, atol=1e-9)


def test_old_delta_stores_stay_readable(tmp_path, store):
    old = str(tmp_path / "delta.zarr")
    write_synthetic_dataset(
        old, n_shards=2, samples_per_shard=32, paths_per_shard=4, sdf_compressor="delta-zstd-5"
    )
    names = _codec_names(zarr.open_array(f"{old}/samples/sdf").metadata.to_dict()["codecs"])
    assert "numcodecs.delta" in names
    np.testing.assert_array_equal(
        open_dataset(old).get(slice(None), ("sdf",))["sdf"],
        open_dataset(store).get(slice(None), ("sdf",))["sdf"],
    )


def test_every_recipe_store_uses_only_v3_spec_codecs(recipe_stores):
    assert {"paper", "rooms", "barn", "cellular", "rects"} <= set(recipe_stores)
    for name, root in recipe_stores.items():
        arrays = _arrays(root)
        assert any(p == "samples/sdf" for p, _ in arrays)
        for path, meta in arrays:
            extra = _codec_names(meta["codecs"]) - V3_SPEC_CODECS
            assert not extra, f"{name}: {path}: {extra}"
            assert meta.get("dimension_names") and all(meta["dimension_names"]), (name, path)


def test_tensorstore_reads_every_array_of_every_recipe_store(recipe_stores):
    ts = pytest.importorskip("tensorstore")
    for name, root in recipe_stores.items():
        for path, _ in _arrays(root):
            spec = {"driver": "zarr3", "kvstore": {"driver": "file", "path": f"{root}/{path}"}}
            got = ts.open(spec, read=True).result().read().result()
            want = np.asarray(zarr.open_array(f"{root}/{path}", mode="r")[...])
            assert got.dtype == want.dtype, (name, path)
            np.testing.assert_array_equal(got, want, err_msg=f"{name}: {path}")
        x = xr.open_zarr(root, group="samples")  # and xarray decodes every recipe's SDF
        codec = open_dataset(root).sdf_codec
        assert float(x.sdf.max()) <= codec["hi"] + 1e-9 and x.sdf.dims == ("sample", "y", "x")
