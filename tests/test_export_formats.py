"""Exports read back by their consumers: Parquet by pyarrow and HuggingFace datasets, the
LeRobot folder against LeRobot v3.0's documented layout (and loaded by datasets with the
features LeRobot derives from info.json), the robomimic file against robomimic's documented
HDF5 layout with h5py. Expected values come from the zarr arrays, read directly."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import zarr
from fixtures import write_synthetic_dataset

from autopath_data.dataset import open_dataset
from autopath_data.dataset.export import export
from autopath_data.errors import DatasetError

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

VAL = 0.25  # 1 of the 4 worlds


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    p = str(tmp_path_factory.mktemp("exp") / "ds.zarr")
    write_synthetic_dataset(p, n_shards=4, samples_per_shard=24, paths_per_shard=4)
    return p


@pytest.fixture(scope="module")
def raw(store) -> dict[str, np.ndarray]:
    """Every samples/ array as zarr reads it, and the validation worlds of the by-world split."""
    g = zarr.open_group(store, mode="r")
    out = {k: np.asarray(a[:]) for k, a in g["samples"].arrays() if k not in ("x", "y")}
    out["paths/world_index"] = np.asarray(g["paths/world_index"][:])
    ds = open_dataset(store)
    _, val = ds.split_by_world(VAL, 0)
    out["val_worlds"] = np.unique(out["world_index"][np.asarray(val)])
    out["codec"] = ds.sdf_codec
    return out


def _read_dir(files) -> dict[str, np.ndarray]:
    t = pa.concat_tables([pq.read_table(f) for f in files])
    return {c: np.asarray(t.column(c).to_pylist()) for c in t.column_names}


# ---------------------------------------------------------------------------- parquet
def test_parquet_reads_back_with_pyarrow_and_datasets(store, raw, tmp_path):
    out = tmp_path / "pq"
    info = export(store, out, "parquet", val_fraction=VAL)
    assert info["splits"] == {"train": 72, "validation": 24}
    for split, in_val in (("train", False), ("validation", True)):
        cols = _read_dir(sorted((out / split).glob("*.parquet")))
        idx = cols["index"]
        assert np.isin(cols["world_index"], raw["val_worlds"]).all() == in_val
        assert not np.isin(cols["world_index"], raw["val_worlds"]).any() or in_val
        for k in ("sdf", "action", "rho", "pose", "path_index", "world_index"):
            np.testing.assert_array_equal(cols[k], raw[k][idx], err_msg=k)
            assert cols[k].shape[1:] == raw[k].shape[1:]
    paths = pq.read_table(out / "paths.parquet")
    np.testing.assert_array_equal(paths.column("world_index").to_numpy(), raw["paths/world_index"])
    meta = json.loads((out / "autopath.json").read_text())
    assert meta["columns"]["action"]["names"][6] == "theta_1"
    assert meta["sdf"]["add_offset"] == raw["codec"]["lo"]

    datasets = pytest.importorskip("datasets")
    from autopath_data.dataset.export_parquet import hf_features

    files = {"train": str(out / "train/*.parquet"), "validation": str(out / "validation/*.parquet")}
    kw = {"cache_dir": str(tmp_path / "hf")}
    plain = datasets.load_dataset("parquet", data_files=files, **kw)
    assert plain["validation"].num_rows == 24
    typed = datasets.load_dataset(
        "parquet", data_files=files, features=hf_features(meta["columns"]), **kw
    ).with_format("numpy")
    row = typed["train"][5]
    assert typed["train"].features["sdf"] == datasets.Array2D((105, 105), "uint8")
    assert row["sdf"].shape == (105, 105)  # (datasets' numpy format widens integers to int64)
    np.testing.assert_array_equal(row["sdf"], raw["sdf"][row["index"]])
    np.testing.assert_array_equal(row["action"], raw["action"][row["index"]])


def test_exports_refuse_an_existing_output(store, tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(DatasetError, match="not an empty folder"):
        export(store, tmp_path / "full", "parquet")
    with pytest.raises(DatasetError, match="is a directory"):
        export(store, tmp_path / "full", "robomimic")
    with pytest.raises(DatasetError, match="supported: hdf5, parquet, lerobot, robomimic"):
        export(store, tmp_path / "y", "webdataset")


# ---------------------------------------------------------------------------- LeRobot
# LeRobot v3.0's info.json keys (lerobot.datasets.utils.create_empty_dataset_info) and its
# default frame features
LEROBOT_INFO_KEYS = {
    "codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks",
    "chunks_size", "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits",
    "data_path", "video_path", "features",
}  # fmt: skip
LEROBOT_DEFAULT_FEATURES = {
    "timestamp": "float32", "frame_index": "int64", "episode_index": "int64",
    "index": "int64", "task_index": "int64",
}  # fmt: skip
LEROBOT_EPISODE_COLUMNS = {
    "episode_index", "tasks", "length", "data/chunk_index", "data/file_index",
    "dataset_from_index", "dataset_to_index", "meta/episodes/chunk_index",
    "meta/episodes/file_index",
}  # fmt: skip


def _lerobot_hf_features(features: dict):
    """LeRobot's get_hf_features_from_features (shape (1,) -> Value, 1-D -> Sequence,
    2-D -> Array2D), as it loads the data files."""
    import datasets

    out = {}
    for k, ft in features.items():
        shape = tuple(ft["shape"])
        if shape == (1,):
            out[k] = datasets.Value(ft["dtype"])
        elif len(shape) == 1:
            out[k] = datasets.Sequence(datasets.Value(ft["dtype"]), length=shape[0])
        else:
            out[k] = datasets.Array2D(shape=shape, dtype=ft["dtype"])
    return datasets.Features(out)


def test_lerobot_folder_follows_the_v3_layout(store, raw, tmp_path):
    out = tmp_path / "lr"
    summary = export(store, out, "lerobot", val_fraction=VAL)
    info = json.loads((out / "meta/info.json").read_text())
    assert LEROBOT_INFO_KEYS <= set(info) and info["codebase_version"] == "v3.0"
    feats = info["features"]
    for k, dt in LEROBOT_DEFAULT_FEATURES.items():
        assert feats[k]["dtype"] == dt and feats[k]["shape"] == [1]
    assert feats["action"]["names"] == [f"r_{i}" for i in range(1, 7)] + [
        f"theta_{i}" for i in range(1, 7)
    ]
    assert feats["observation.sdf"]["shape"] == [105, 105]
    assert info["total_frames"] == 96 and info["total_episodes"] == summary["total_episodes"]
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert LEROBOT_EPISODE_COLUMNS <= set(eps)
    n_train = int(info["splits"]["train"].split(":")[1])
    assert info["splits"]["val"] == f"{n_train}:{info['total_episodes']}"
    # the data files, in path order, hold the frames in global index order
    files = sorted({
        out / info["data_path"].format(chunk_index=c, file_index=f)
        for c, f in zip(eps["data/chunk_index"], eps["data/file_index"], strict=True)
    })  # fmt: skip
    assert files == sorted((out / "data").rglob("*.parquet"))
    frames = _read_dir(files)
    np.testing.assert_array_equal(frames["index"], np.arange(info["total_frames"]))
    for e in range(info["total_episodes"]):
        a, b = eps["dataset_from_index"][e], eps["dataset_to_index"][e]
        assert eps["episode_index"][e] == e and eps["length"][e] == b - a
        assert (frames["episode_index"][a:b] == e).all()
        np.testing.assert_array_equal(frames["frame_index"][a:b], np.arange(b - a))
        path = frames["path_index"][a]
        assert (frames["path_index"][a:b] == path).all()
        rows = np.flatnonzero(raw["path_index"] == path)
        rows = rows[np.argsort(raw["arclength"][rows], kind="stable")]
        np.testing.assert_array_equal(frames["action"][a:b], raw["action"][rows])
        np.testing.assert_array_equal(frames["observation.sdf"][a:b], raw["sdf"][rows])
        is_val = bool(np.isin(frames["world_index"][a], raw["val_worlds"]))
        assert is_val == (e >= n_train)
    stats = json.loads((out / "meta/stats.json").read_text())
    act = raw["action"]
    np.testing.assert_allclose(stats["action"]["min"], act.min(0), rtol=1e-6)
    np.testing.assert_allclose(stats["action"]["mean"], act.mean(0), rtol=1e-5)
    assert stats["action"]["count"] == [96] and len(stats["action"]["q01"]) == 12
    assert stats["observation.sdf"]["max"] == [[float(raw["sdf"].max())]]
    tasks = pq.read_table(out / "meta/tasks.parquet").to_pydict()
    assert tasks["task_index"] == [0]

    datasets = pytest.importorskip("datasets")
    d = datasets.load_dataset(
        "parquet",
        data_files=[str(f) for f in files],
        features=_lerobot_hf_features(feats),
        split="train",
        cache_dir=str(tmp_path / "hf"),
    ).with_format("numpy")
    assert d.num_rows == 96 and d[7]["observation.sdf"].shape == (105, 105)
    prev = frames["observation.prev_action"]
    np.testing.assert_array_equal(d[7]["observation.prev_action"], prev[7])


# ---------------------------------------------------------------------------- robomimic
def test_robomimic_file_follows_robomimic_layout(store, raw, tmp_path):
    out = tmp_path / "rm.hdf5"
    summary = export(store, out, "robomimic", val_fraction=VAL)
    lo, q = raw["codec"]["lo"], raw["codec"]["quantum"]
    with h5py.File(out, "r") as f:
        data = f["data"]
        demos = list(data.keys())
        # robomimic: sort demo keys by their number; filter keys decoded from bytes
        demos = [demos[i] for i in np.argsort([int(d[5:]) for d in demos])]
        assert len(demos) == summary["demos"] == 16
        assert data.attrs["total"] == sum(data[d].attrs["num_samples"] for d in demos) == 96
        env = json.loads(data.attrs["env_args"])
        assert {"env_name", "type", "env_kwargs"} <= set(env)
        train = [e.decode("utf-8") for e in np.array(f["mask/train"][:])]
        valid = [e.decode("utf-8") for e in np.array(f["mask/valid"][:])]
        assert sorted(train + valid) == sorted(demos) and not set(train) & set(valid)
        assert len(valid) == summary["valid"] > 0
        for d in demos:
            g = data[d]
            t = int(g.attrs["num_samples"])
            assert g["actions"].shape == (t, 12) and g["rewards"].shape == (t,)
            assert g["dones"][-1] == 1 and g["dones"][:-1].sum() == 0
            for k in ("sdf", "rho", "prev_action", "pose", "local_goal"):
                assert g[f"obs/{k}"].shape[0] == t == g[f"next_obs/{k}"].shape[0]
            assert g["obs/sdf"].shape == (t, 105, 105, 1) and g["obs/rho"].shape == (t, 1)
            rows = np.flatnonzero(raw["path_index"] == g.attrs["path_index"])
            rows = rows[np.argsort(raw["arclength"][rows], kind="stable")]
            np.testing.assert_array_equal(g["actions"][:], raw["action"][rows])
            want = (lo + q * raw["sdf"][rows].astype(np.float64)).astype(np.float32)
            np.testing.assert_array_equal(g["obs/sdf"][..., 0], want)
            np.testing.assert_array_equal(g["next_obs/rho"][: t - 1], g["obs/rho"][1:])
            in_val = bool(np.isin(g.attrs["world_index"], raw["val_worlds"]))
            assert in_val == (d in valid)


def test_export_cli_formats_json_and_errors(store, tmp_path, capsys):
    from autopath_data.inspect.cli import main

    out = tmp_path / "lr"
    assert main(["export", store, "--format", "lerobot", "--out", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["format"] == "lerobot" and rep["total_frames"] == 96
    assert main(["export", store, "--format", "lerobot", "--out", str(out)]) == 2
    assert "not an empty folder" in capsys.readouterr().err
    assert Path(out / "meta/info.json").is_file()
