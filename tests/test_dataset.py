"""Dataset store: layout readable by plain zarr, crash safety, concurrency, corruption, reader."""

from __future__ import annotations

import filecmp
import json
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import zarr
from fixtures import synthetic_shard, synthetic_worlds, write_synthetic_dataset, writer_metadata

from autopath_data.dataset import DatasetLayout, DatasetWriter, open_dataset
from autopath_data.dataset.validate import validate_dataset
from autopath_data.errors import DatasetError
from autopath_data.fields import PATH_FIELDS, SAMPLE_FIELDS, field_specs

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = dict(n_shards=3, samples_per_shard=128, paths_per_shard=8, worlds_per_shard=1)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    p = str(tmp_path_factory.mktemp("ds") / "ds.zarr")
    write_synthetic_dataset(p, **LAYOUT)
    return p


def _run(code: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


def _all_arrays(path: str) -> dict[str, np.ndarray]:
    g = zarr.open_group(path, mode="r")
    names = [f"samples/{f}" for f in SAMPLE_FIELDS] + [f"paths/{f}" for f in PATH_FIELDS]
    return {n: np.asarray(g[n][...]) for n in names}


def test_plain_zarr_reads_documented_layout(store):
    # every array of a store made without the optional settings (schema ``optional``)
    specs = {k: v for k, v in field_specs().items() if "{" not in k and not v.optional}
    code = f"""
        import json, sys, zarr
        assert "autopath_data" not in sys.modules
        g = zarr.open_group({store!r}, mode="r")
        out = {{}}
        for name in {sorted(specs)!r}:
            a = g[name]
            out[name] = [str(a.dtype), list(a.shape)]
        out["attrs"] = g.attrs["autopath"]["schema_version"]
        out["world0_circles"] = list(g["worlds/items/000000/circles"].shape)
        assert "autopath_data" not in sys.modules
        print(json.dumps(out))
    """
    r = _run(code)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    n, p, w = 3 * 128, 3 * 8, 3
    sym = {"N": n, "P": p, "W": w, "D": 12, "Gy": 105, "Gx": 105, "K": 64}
    for name, spec in specs.items():
        assert got[name] == [str(spec.dtype), list(spec.shape_in(sym))], name
    assert got["attrs"] == "1.0.0"
    assert got["world0_circles"] == [3, 3]


def test_reader_rows_worlds_and_selection(store):
    ds = open_dataset(store)
    lay = DatasetLayout(**LAYOUT)
    smp, pth = synthetic_shard(lay, 1)
    assert len(ds) == 384 and ds.n_paths == 24 and ds.n_worlds == 3
    np.testing.assert_array_equal(ds[128:256]["sdf"], smp["sdf"])
    np.testing.assert_allclose(ds[130]["rho"], smp["rho"][2])
    dec = ds.get(slice(128, 130), decode=True)["sdf"]
    np.testing.assert_allclose(dec, -0.5 + 0.01 * smp["sdf"][:2].astype(np.float64), atol=1e-6)
    assert dec.dtype == np.float32
    w = ds.world(2)
    ref = synthetic_worlds(3)[2]
    assert w.content_hash == ref.content_hash and w.family == "synthetic" and w.seed == ref.seed
    np.testing.assert_allclose(ds.worlds.grid(2), ref.sdf, atol=0.0006)
    sel = ds.select(world=1)
    assert set(np.unique(ds[:]["world_index"][sel])) == {1}
    p = int(ds[200]["path_index"])
    assert 200 in ds.select(path=p)
    with pytest.raises(IndexError):
        ds[384]


def test_split_by_world_is_disjoint(store):
    ds = open_dataset(store)
    tr, va = ds.split_by_world(0.34, seed=3)
    widx = ds[:]["world_index"]
    assert len(tr) + len(va) == len(ds) and len(va) > 0
    assert not set(widx[tr]) & set(widx[va])
    tr2, va2 = ds.split_by_world(0.34, seed=3)
    np.testing.assert_array_equal(va, va2)
    with pytest.raises(DatasetError):
        ds.split_by_world(0.99)


def test_stats_and_metadata(store):
    ds = open_dataset(store)
    st = ds.metadata["stats"]
    rho = ds[:]["rho"].astype(np.float64)
    assert st["samples/rho"]["count"] == len(rho)
    assert st["samples/rho"]["min"] == pytest.approx(rho.min())
    assert st["samples/rho"]["mean"] == pytest.approx(rho.mean(), rel=1e-9)
    assert st["samples/rho"]["std"] == pytest.approx(rho.std(), rel=1e-6)
    assert st["samples/rho"]["q50"] == pytest.approx(np.quantile(rho, 0.5), rel=1e-5)
    act = ds[:]["action"].astype(np.float64)
    np.testing.assert_allclose(st["samples/action"]["max"], act.max(0), rtol=1e-6)
    sdf = ds.get(slice(None), fields=("sdf",), decode=True)["sdf"].astype(np.float64)
    assert st["samples/sdf"]["mean"] == pytest.approx(sdf.mean(), rel=1e-6)
    assert st["samples/sdf"]["q99"] == pytest.approx(
        np.quantile(sdf, 0.99, method="inverted_cdf"), abs=1e-6
    )
    assert ds.metadata["families"] == ["synthetic"] and ds.metadata["finalized"]
    assert validate_dataset(store) == []


def test_packaged_schema_is_identical():
    assert filecmp.cmp(
        ROOT / "schemas/autopath-dataset-v1.json",
        ROOT / "autopath_data/schemas/autopath-dataset-v1.json",
        shallow=False,
    )


def test_bad_input_is_refused(tmp_path):
    lay = DatasetLayout(n_shards=2, samples_per_shard=16, paths_per_shard=4, worlds_per_shard=1)
    w = DatasetWriter.create(tmp_path / "a.zarr", lay, writer_metadata())
    smp, pth = synthetic_shard(lay, 0)
    with pytest.raises(DatasetError, match="samples/rho"):
        w.write_shard(0, {**smp, "rho": smp["rho"][:5]}, pth, synthetic_worlds(1))
    with pytest.raises(DatasetError, match="shard_id"):
        w.write_shard(2, smp, pth, synthetic_worlds(1))
    with pytest.raises(DatasetError, match="missing"):
        w.write_shard(0, {k: v for k, v in smp.items() if k != "pose"}, pth, synthetic_worlds(1))
    with pytest.raises(DatasetError, match="exists"):
        DatasetWriter.create(tmp_path / "a.zarr", lay, writer_metadata())
    with pytest.raises(DatasetError, match="action_dim"):
        DatasetWriter.create(
            tmp_path / "b.zarr", DatasetLayout(1, 4, 1, 1, action_dim=8), writer_metadata()
        )
    with pytest.raises(DatasetError, match="metadata.canonical"):  # no defaults: the caller's
        DatasetWriter.create(tmp_path / "c.zarr", lay, {"solvers": ["fmm"]})
    assert not (tmp_path / "c.zarr").exists()
    with pytest.raises(DatasetError, match="incomplete shards"):
        w.finalize()


def test_foreign_store_and_wrong_major_version_refused(tmp_path, store):
    foreign = tmp_path / "foreign.zarr"
    zarr.open_group(str(foreign), mode="w").create_array("x", shape=(3,), dtype="int8")
    with pytest.raises(DatasetError, match="not an AutoPath dataset"):
        open_dataset(foreign)
    with pytest.raises(DatasetError, match="not a zarr"):
        open_dataset(tmp_path)
    with pytest.raises(DatasetError, match="not an AutoPath"):
        DatasetWriter.create(foreign, DatasetLayout(1, 4, 1, 1), writer_metadata(), overwrite=True)
    v2 = tmp_path / "v2.zarr"
    write_synthetic_dataset(v2, n_shards=1, samples_per_shard=8, paths_per_shard=2, finalize=False)
    meta = json.loads((v2 / "zarr.json").read_text())
    meta["attributes"]["autopath"]["schema_version"] = "2.0.0"
    (v2 / "zarr.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"zarr.json: schema version 2.0.0"):
        open_dataset(v2)
    with pytest.raises(DatasetError, match="2.0.0"):
        DatasetWriter.open_existing(v2)
    assert any("2.0.0" in p for p in validate_dataset(str(v2)))


def test_memory_url_round_trip():
    url = "memory://autopath-test/ds.zarr"
    write_synthetic_dataset(url, n_shards=2, samples_per_shard=16, paths_per_shard=4)
    ds = open_dataset(url)
    assert len(ds) == 32 and ds.completed_shards() == [0, 1]
    lay = DatasetLayout(n_shards=2, samples_per_shard=16, paths_per_shard=4, worlds_per_shard=1)
    np.testing.assert_array_equal(ds[16:32]["action"], synthetic_shard(lay, 1)[0]["action"])
    assert validate_dataset(url) == []


WRITER = """
import os, signal, sys
import numpy as np
sys.path.insert(0, "tests")
from fixtures import synthetic_shard, synthetic_worlds
from autopath_data.dataset import DatasetWriter
path, shards, kill_after = sys.argv[1], [int(s) for s in sys.argv[2].split(",")], int(sys.argv[3])
w = DatasetWriter.open_existing(path)
lay = w.layout
if kill_after >= 0:  # fault injection: SIGKILL ourselves after some array writes of the last shard
    import zarr
    orig = zarr.Array.__setitem__
    count = [0]
    def hook(self, key, value):
        orig(self, key, value)
        count[0] += 1
        if count[0] == kill_after:
            os.kill(os.getpid(), signal.SIGKILL)
worlds = synthetic_worlds(lay.n_shards)
for i, s in enumerate(shards):
    if kill_after >= 0 and i == len(shards) - 1:
        zarr.Array.__setitem__ = hook
    smp, pth = synthetic_shard(lay, s)
    w.write_shard(s, smp, pth, [worlds[s]])
"""


def _create(path) -> DatasetWriter:
    return DatasetWriter.create(path, DatasetLayout(**LAYOUT), writer_metadata())


def test_concurrent_writers_and_kill_resume(tmp_path, store):
    path = str(tmp_path / "c.zarr")
    _create(path)
    procs = [
        subprocess.Popen([sys.executable, "-c", WRITER, path, sh, "-1"], cwd=ROOT)
        for sh in ("0,2", "1")
    ]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    got, ref = _all_arrays(path), _all_arrays(store)
    for k in ref:
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)

    killed = str(tmp_path / "k.zarr")
    _create(killed)
    r = subprocess.run([sys.executable, "-c", WRITER, killed, "0,1", "5"], cwd=ROOT, timeout=120)
    assert r.returncode == -signal.SIGKILL
    problems = validate_dataset(killed)
    assert any(p.startswith("shard 000001: incomplete") for p in problems), problems
    assert any(p.startswith("shard 000002: incomplete") for p in problems)
    assert not any(p.startswith("shard 000000") for p in problems)
    w = DatasetWriter.open_existing(killed)
    assert w.completed_shards() == [0] and w.incomplete_shards() == [1, 2]
    worlds = synthetic_worlds(3)
    for s in w.incomplete_shards():
        smp, pth = synthetic_shard(w.layout, s)
        w.write_shard(s, smp, pth, [worlds[s]])
    w.finalize()
    assert validate_dataset(killed) == []
    got = _all_arrays(killed)
    for k in ref:
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)


@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_corrupted_shard_is_named(tmp_path, store, damage):
    import shutil

    path = tmp_path / "x.zarr"
    shutil.copytree(store, path)
    f = path / "samples" / "sdf" / "c" / "1" / "0" / "0"
    raw = bytearray(f.read_bytes())
    if damage == "flip":
        for off in (100, 2000, 5000):
            raw[off] ^= 0xFF
        f.write_bytes(bytes(raw))
    else:
        f.write_bytes(bytes(raw[: len(raw) // 2]))
    problems = validate_dataset(str(path))
    assert problems and all(p.startswith("shard 000001: samples/sdf") for p in problems), problems
    small = path / "paths" / "length" / "c" / "2"
    small.write_bytes(small.read_bytes()[:-7])
    assert any(p.startswith("shard 000002: paths/length") for p in validate_dataset(str(path)))


# ------------------------------------------------------- reader integrity (issue 12)
def _copy_store(store, tmp_path, name="bad.zarr") -> Path:
    import shutil

    dst = tmp_path / name
    shutil.copytree(store, dst)
    return dst


def test_read_markers_never_raise_on_garbled_markers(tmp_path, store):
    from autopath_data.dataset.store import Location, read_markers

    bad = _copy_store(store, tmp_path)
    man = bad / "manifest"
    good = json.loads((man / "shard-000000.json").read_text())
    (man / "shard-000001.json").write_text(json.dumps({**good, "index": 7000}))  # out of range
    (man / "shard-000002.json").write_bytes(b"\xff\xfe{not json")
    (man / "shard-000004.json").write_text(json.dumps({**good, "index": "4"}))  # not an int
    (man / "shard-000005.json").write_text("[1, 2]")  # not an object
    (man / "shard-000006.json").write_text(json.dumps({**good, "index": 0}))  # names another
    (man / f"shard-{10**12:06d}.json").write_text(json.dumps({**good, "index": 10**12}))
    loc = Location(str(bad))
    assert sorted(read_markers(loc, "shard", 3)) == [0]
    assert sorted(read_markers(loc, "shard")) == [0, 10**12]  # listed from disk, any size
    assert sorted(read_markers(loc, "world", 3)) == [0, 1, 2]
    ds = open_dataset(bad)
    assert ds.completed_shards() == [0]
    np.testing.assert_array_equal(ds[0:128]["rho"], open_dataset(store)[0:128]["rho"])
    with pytest.raises(DatasetError, match=r"shard\(s\) \[1\]"):
        ds[130]
    assert set(ds.select().tolist()) == set(range(128))


def test_reader_refuses_unfinalized_store_unless_allow_incomplete(tmp_path):
    path = str(tmp_path / "run.zarr")
    w = _create(path)
    worlds = synthetic_worlds(3)
    for s in (0, 2):  # killed before shard 1 and before finalize
        smp, pth = synthetic_shard(w.layout, s)
        w.write_shard(s, smp, pth, [worlds[s]])
    with pytest.raises(DatasetError, match=r"not finalized .*2 of 3 shards.*allow_incomplete"):
        open_dataset(path)
    ds = open_dataset(path, allow_incomplete=True)
    assert ds.completed_shards() == [0, 2] and len(ds) == 384
    np.testing.assert_array_equal(ds[256:384]["action"], synthetic_shard(w.layout, 2)[0]["action"])
    for bad in (200, slice(100, 140), [5, 130]):
        with pytest.raises(DatasetError, match=r"shard\(s\) \[1\]"):
            ds[bad]
    with pytest.raises(DatasetError, match="path"):
        ds.path(10)  # paths 8..15 belong to shard 1
    assert ds.path(17)["points"].shape == (64, 2)
    with pytest.raises(DatasetError, match="world 1 is not complete"):
        ds.world(1)
    assert ds.world(2).family == "synthetic"
    sel = ds.select()
    assert sel.tolist() == [*range(128), *range(256, 384)]
    assert ds.select(world=1).size == 0  # unwritten rows read as world 0 / 1 are never served
    tr, va = ds.split_by_path(0.5, seed=1)
    assert sorted([*tr.tolist(), *va.tolist()]) == sel.tolist()


def test_reader_names_missing_and_corrupt_shards(tmp_path, store):
    bad = _copy_store(store, tmp_path)
    (bad / "samples" / "pose" / "c" / "1" / "0").unlink()
    ds = open_dataset(bad)
    with pytest.raises(DatasetError, match=r"samples/pose: shard 1 is marked complete but its "):
        ds[130]
    assert ds[:128]["pose"].shape == (128, 3)
    f = bad / "paths" / "length" / "c" / "2"
    raw = bytearray(f.read_bytes())
    raw[len(raw) // 3] ^= 0x10  # inside the chunk (the index is the last 20 bytes)
    f.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"paths/length: shard 2: unreadable .*checksum"):
        ds.path(17)
    with pytest.raises(DatasetError, match=r"samples/pose: shard 1"):
        ds.get(slice(0, 384), fields=("pose",))
    g = bad / "samples" / "rho" / "c" / "2"
    raw = bytearray(g.read_bytes())
    raw[len(raw) // 3] ^= 0x10
    g.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"samples/rho: shard 2: unreadable"):
        ds.get(slice(0, 384), fields=("rho",))  # a read over several shards names the bad one
    (bad / "manifest" / "world-000001.json").unlink()
    with pytest.raises(DatasetError, match="world 1 is not complete"):
        ds.world(1)


def test_reader_checks_index_ranges_and_finite_values(tmp_path, store):
    bad = _copy_store(store, tmp_path)
    pose = zarr.open_array(str(bad / "samples/pose"), mode="r+")
    v = np.asarray(pose[128:256])
    v[3, 2] = np.nan
    pose[128:256] = v
    widx = zarr.open_array(str(bad / "paths/world_index"), mode="r+")
    widx[16:24] = np.full(8, 99, np.int32)
    pidx = zarr.open_array(str(bad / "samples/path_index"), mode="r+")
    pidx[0:128] = np.full(128, -5, np.int64)
    ds = open_dataset(bad)
    with pytest.raises(DatasetError, match=r"samples/pose: .*1 NaN/Inf values"):
        ds[131]
    with pytest.raises(DatasetError, match=r"paths/world_index: shard 2: indices in \[99, 99\]"):
        ds.path(20)
    with pytest.raises(DatasetError, match=r"samples/path_index: shard 0: .*outside \[0, 24\)"):
        ds.select(path=3)
    assert ds[300]["rho"].shape == ()


def test_reader_sizes_from_arrays_not_metadata_counts(tmp_path, store):
    bad = _copy_store(store, tmp_path)
    z = bad / "zarr.json"
    meta = json.loads(z.read_text())
    for key, val in (("n_shards", 10**12), ("paths_per_shard", 10**12), ("n_worlds", 10**12)):
        m = json.loads(json.dumps(meta))
        m["attributes"]["autopath"]["layout"][key] = val
        z.write_text(json.dumps(m))
        with pytest.raises(DatasetError, match=key):
            open_dataset(bad)
    # an unfinished store (no world tables) claiming 10^12 worlds: a bound, never a size
    p = tmp_path / "huge.zarr"
    write_synthetic_dataset(p, n_shards=2, samples_per_shard=16, paths_per_shard=4, finalize=False)
    z = p / "zarr.json"
    m = json.loads(z.read_text())
    m["attributes"]["autopath"]["layout"]["n_worlds"] = 10**12
    z.write_text(json.dumps(m))
    ds = open_dataset(p, allow_incomplete=True)
    assert ds.completed_shards() == [0, 1] and len(ds.select()) == 32
    assert ds.world(1).family == "synthetic"


# ------------------------------------------------------- one field spec (issue 14)
def test_field_spec_drives_every_field_list():
    from autopath_data import fields as schema
    from autopath_data.canonical.config import CanonicalConfig
    from autopath_data.canonical.pairs import FIELDS, _empty
    from autopath_data.dataset import torch_data
    from autopath_data.dataset.metadata import MAX_SHARD_SDF_BYTES
    from autopath_data.pipeline import plan, unit
    from autopath_data.train.stage1 import STATE_KEYS

    samples = schema.fields("samples")
    assert SAMPLE_FIELDS == tuple(s.name for s in samples)
    assert STATE_KEYS == ("sdf", "rho", "prev_action") == schema.STATE_FIELDS
    assert torch_data.READ_FIELDS == tuple(s.name for s in samples if s.loader)
    assert torch_data.READ_FIELDS[0] == "sdf" and "sdf" not in torch_data.SMALL_FIELDS
    assert unit.SAMPLE_KEYS == tuple(s.name for s in samples if s.index is None)
    # canonical pairs read the same spec: dtypes and empty shapes (plus manifold_flags, which
    # the unit uses and does not store)
    cfg = CanonicalConfig()
    dims = {"D": cfg.action.dim, "Gy": cfg.grid[0], "Gx": cfg.grid[1]}
    empty = _empty(cfg)
    assert set(empty) - {"manifold_flags"} == set(SAMPLE_FIELDS)  # the default config's arrays
    assert set(FIELDS) - set(empty) == {
        s.name for s in schema.fields("samples", ["samples/goal_direction"])
    } - set(SAMPLE_FIELDS)
    for s in samples:
        assert np.dtype(FIELDS[s.name]) == s.dtype, s.name
        assert empty[s.name].shape == (0, *s.row_shape_in(dims)), s.name
    assert MAX_SHARD_SDF_BYTES == plan.MAX_SHARD_SDF_BYTES


def test_bounds_from_the_spec():
    from autopath_data.fields import Bounds

    spec = field_specs()
    act, prev, rho = (spec[f"samples/{f}"].bounds for f in ("action", "prev_action", "rho"))
    assert (act.describe(), prev.describe(), rho.describe()) == (
        "outside (-1, 1)",
        "outside [-1, 1]",
        "<= 0",
    )
    v = np.array([-1.0, -0.5, 1.0, np.nan, np.inf, 0.0])
    assert act.outside(v).tolist() == [True, False, True, False, False, False]
    assert prev.outside(v).sum() == 0 and rho.outside(v).tolist()[:2] == [True, True]
    assert Bounds.parse({"maximum": 2}).describe() == "> 2" and prev.closure() == (-1, 1)


def test_validate_checks_values_against_the_spec(tmp_path, store):
    from autopath_data.dataset.store import digest

    bad = _copy_store(store, tmp_path)
    for name, shard, value in (
        ("samples/action", 0, 1.0),
        ("samples/rho", 1, -0.5),
        ("paths/solver_id", 2, 7),
    ):
        per = LAYOUT["samples_per_shard" if name.startswith("samples") else "paths_per_shard"]
        a = zarr.open_array(str(bad / name), mode="r+")
        v = np.asarray(a[shard * per : (shard + 1) * per])
        v.reshape(per, -1)[3, 0] = value
        a[shard * per : (shard + 1) * per] = v
        marker = bad / "manifest" / f"shard-{shard:06d}.json"
        m = json.loads(marker.read_text())
        m["sha256"][name] = digest(v)  # a writer of bad values, not damage on disk
        marker.write_text(json.dumps(m))
    assert validate_dataset(str(bad)) == [
        "shard 000000: samples/action: 1 values outside (-1, 1)",
        "shard 000001: samples/rho: 1 values <= 0",
        "shard 000002: paths/solver_id: indices outside [0, 3)",
    ]


ADD_FIELD = """
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[2])
from fixtures import write_synthetic_dataset
from autopath_data import fields as schema
from autopath_data.dataset import open_dataset
from autopath_data.dataset.hdf5 import export_hdf5, read_hdf5
from autopath_data.dataset.validate import validate_dataset
from autopath_data.dataset.torch_data import AutoPathTorchDataset
assert schema.__file__.startswith(sys.argv[3]), schema.__file__
p = sys.argv[1]
write_synthetic_dataset(p, n_shards=2, samples_per_shard=16, paths_per_shard=4)
ds = open_dataset(p)
v = ds[0:16]["heading_error"]
assert v.shape == (16, 2) and v.dtype == np.float32 and np.abs(v).max() < 0.5, v
assert "samples/heading_error" in ds.metadata["stats"]
assert ds.samples["heading_error"].attrs["units"] == "rad"
assert validate_dataset(p) == []
b = AutoPathTorchDataset(p, batched=True).__getitems__([0, 17])
assert tuple(b["heading_error"].shape) == (2, 2)
export_hdf5(p, p + ".h5")
assert read_hdf5(p + ".h5")[1]["samples/heading_error"].shape == (32, 2)
print("ok")
"""


def test_a_new_stored_field_is_one_schema_entry(tmp_path):
    """Adding an array spec to the schema file is all the writer, reader, stats, validate,
    loaders, HDF5 export and test fixtures need (a copy of the package with one more field)."""
    import shutil

    pkg = tmp_path / "pkg"
    shutil.copytree(
        ROOT / "autopath_data", pkg / "autopath_data", ignore=shutil.ignore_patterns("__pycache__")
    )
    f = pkg / "autopath_data" / "schemas" / "autopath-dataset-v1.json"
    schema = json.loads(f.read_text())
    schema["arrays"] = {
        **schema["arrays"],
        "samples/heading_error": {
            "dtype": "float32",
            "shape": ["N", 2],
            "units": "rad",
            "frame": "world",
            "meaning": "A test field.",
            "roles": ["loader"],
            "bounds": {"minimum": -0.5, "maximum": 0.5},
        },
    }
    f.write_text(json.dumps(schema))
    r = subprocess.run(
        [sys.executable, "-c", ADD_FIELD, str(tmp_path / "x.zarr"), str(ROOT / "tests"), str(pkg)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env={**__import__("os").environ, "PYTHONPATH": str(pkg)},
    )
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-3000:]
