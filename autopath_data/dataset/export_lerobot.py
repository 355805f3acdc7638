"""LeRobot export: a LeRobot v3.0-style dataset folder (``pip install 'autopath-data[parquet]'``).

One episode per expert path (its samples in arclength order, ``frame_index`` 0..T-1,
``timestamp = frame_index / fps``), the episodes of the training worlds first, then those of
the validation worlds (the by-world split; ``info.json`` ``splits``)::

    meta/info.json           codebase_version v3.0, counts, fps, path templates, features
                             (dtype, shape, per-dimension names: r_1..r_n, theta_1..theta_n)
    meta/stats.json          per feature: min, max, mean, std, count, q01..q99 (per dimension)
    meta/tasks.parquet       one task
    meta/episodes/chunk-000/file-000.parquet   one row per episode (length, data file, rows)
    meta/autopath.json       the store's root metadata, the SDF decode, the split
    data/chunk-000/file-000.parquet, ...       one row per frame

Features: ``observation.sdf`` (uint8 codes [Gy, Gx], names ``[y, x]``; metres =
``add_offset + scale_factor * code``, in ``meta/autopath.json`` and the feature's ``info``),
``observation.rho`` (m), ``observation.prev_action`` and ``action`` (a_norm [2n]), LeRobot's
``timestamp``, ``frame_index``, ``episode_index``, ``index``, ``task_index``, and the sample's
``pose``, ``local_goal``, ``path_index``, ``world_index`` (outside ``observation.``: not model
inputs).
"""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from autopath_data.dataset import export_common as ex
from autopath_data.dataset.export_parquet import PARQUET_CODECS, RollingWriter, arrow_table
from autopath_data.dataset.layout import action_names
from autopath_data.dataset.stats import CodeStats, RunningStats

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
TASK = "follow the expert path to the local goal"
FPS = 1  # frames are poses along a path (arclength order), not times: a nominal rate

# frame column <- sample field; None: computed here
_COLUMNS = {
    "observation.sdf": "sdf",
    "observation.rho": "rho",
    "observation.prev_action": "prev_action",
    "action": "action",
    "pose": "pose",
    "local_goal": "local_goal",
    "path_index": "path_index",
    "world_index": "world_index",
}


def features(meta: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The ``info.json`` features of an export of a store with root metadata ``meta``."""
    gy, gx = meta["layout"]["sdf_shape"]
    n = int(meta["layout"]["action_dim"]) // 2
    codec = meta["canonical"]["sdf_codec"]

    def f(dtype, shape, names=None, **info):
        d = {"dtype": dtype, "shape": list(shape), "names": names}
        return {**d, "info": info} if info else d

    return {
        "observation.sdf": f(
            "uint8",
            (gy, gx),
            ["y", "x"],
            units="m",
            scale_factor=codec["quantum"],
            add_offset=codec["lo"],
            decode="metres = add_offset + scale_factor * code",
            frame="canonical (goal-aligned)",
        ),  # fmt: skip
        "observation.rho": f("float32", (1,), ["rho"], units="m"),
        "observation.prev_action": f(
            "float32", (2 * n,), [f"prev_{a}" for a in action_names(n)], units="a_norm"
        ),
        "action": f("float32", (2 * n,), action_names(n), units="a_norm"),
        "pose": f("float32", (3,), ["x", "y", "yaw"], units="m, m, rad", frame="world"),
        "local_goal": f("float32", (2,), ["x", "y"], units="m", frame="world"),
        "path_index": f("int64", (1,)),
        "world_index": f("int64", (1,)),
        "timestamp": f("float32", (1,)),
        "frame_index": f("int64", (1,)),
        "episode_index": f("int64", (1,)),
        "index": f("int64", (1,)),
        "task_index": f("int64", (1,)),
    }


def _frames(rows: dict[str, np.ndarray], feats, episode: int, first: int) -> dict:
    t = len(rows["rho"])
    out = {}
    for col, ft in feats.items():
        src = _COLUMNS.get(col)
        if src is not None:
            out[col] = np.asarray(rows[src], dtype=ft["dtype"])
    frame = np.arange(t, dtype=np.int64)
    out["timestamp"] = (frame / FPS).astype(np.float32)
    out["frame_index"] = frame
    out["episode_index"] = np.full(t, episode, np.int64)
    out["index"] = first + frame
    out["task_index"] = np.zeros(t, np.int64)
    return out


class _Stats:
    """LeRobot stats of every feature, streamed (codes of ``observation.sdf`` pooled)."""

    def __init__(self, feats):
        self.acc = {
            k: CodeStats(0.0, 1.0) if k == "observation.sdf" else RunningStats(scalar=False)
            for k in feats
        }
        self.shapes = {k: ft["shape"] for k, ft in feats.items()}

    def update(self, frames: dict[str, np.ndarray]) -> None:
        for k, v in frames.items():
            self.acc[k].update(v.reshape(len(v), -1) if k != "observation.sdf" else v)

    def result(self) -> dict[str, dict[str, list]]:
        out = {}
        for k, acc in self.acc.items():
            r = acc.result()
            per_cell = k == "observation.sdf"
            out[k] = {
                q: [int(v)] if q == "count" else [[float(v)]] if per_cell else _list(v)
                for q, v in r.items()
            }
        return out


def _list(v) -> list:
    return np.atleast_1d(np.asarray(v, dtype=np.float64)).tolist()


def export_lerobot(
    src: str | os.PathLike, out: str | os.PathLike, options=None, progress: ex.Progress = None
) -> dict[str, Any]:
    """Write the complete shards of ``src`` as a LeRobot v3.0-style dataset under the folder
    ``out`` (``options``: ``ExportOptions``, at most ``rows_per_file`` frames per data file);
    returns ``info.json``'s counts."""
    from autopath_data.dataset.reader import open_dataset

    options = options or ex.ExportOptions()
    compression = options.codec(PARQUET_CODECS)
    frames_per_file = options.rows_per_file
    out = ex.new_output(out, directory=True)
    ds = open_dataset(src)
    feats = features(ds.metadata)
    is_val = ex.valid_rows(ds, options)
    # train episodes first: their counts are known before any row is read
    pidx = ds.index_column("path_index")
    done = pidx >= 0
    n_train_frames = int((done & ~is_val).sum())
    n_train_eps = len(np.unique(pidx[done & ~is_val]))
    split = {  # validation files are renamed to follow the training files at the end
        "train": RollingWriter(lambda k: out / _data_path(k), frames_per_file, compression),
        "val": RollingWriter(
            lambda k: out / f"tmp-val/{k:06d}.parquet", frames_per_file, compression
        ),
    }
    next_ep = {"train": 0, "val": n_train_eps}
    next_frame = {"train": 0, "val": n_train_frames}
    episodes: list[dict[str, Any]] = []
    stats = _Stats(feats)
    for shard in ds.completed_shards():
        blocks: dict[str, list[tuple[dict, dict]]] = {"train": [], "val": []}
        for path, rows in ex.shard_episodes(ds, shard):
            name = "val" if is_val[rows["index"][0]] else "train"
            ep, first = next_ep[name], next_frame[name]
            blocks[name].append(
                (
                    _frames(rows, feats, ep, first),
                    {
                        "episode_index": ep,
                        "length": len(rows["rho"]),
                        "dataset_from_index": first,
                        "dataset_to_index": first + len(rows["rho"]),
                        "path_index": path,
                        "world_index": int(rows["world_index"][0]),
                        "split": name,
                    },
                )
            )
            next_ep[name] += 1
            next_frame[name] += len(rows["rho"])
        for name, block in blocks.items():
            if block:
                frames = {k: np.concatenate([f[k] for f, _ in block]) for k in block[0][0]}
                stats.update(frames)
                file_no, _ = split[name].write(arrow_table(frames))
                episodes += [{**e, "file": file_no} for _, e in block]
        ex.step(progress)
    for w in split.values():
        w.close()
    n_train_files = len(split["train"].files)
    for k, p in enumerate(split["val"].files):  # validation files follow the training files
        dest = out / _data_path(n_train_files + k)
        dest.parent.mkdir(parents=True, exist_ok=True)
        p.rename(dest)
    if split["val"].files:
        (out / "tmp-val").rmdir()
    episodes.sort(key=lambda e: e["episode_index"])
    for e in episodes:
        file_no = e.pop("file") + (n_train_files if e["split"] == "val" else 0)
        e["data/chunk_index"], e["data/file_index"] = divmod(file_no, CHUNKS_SIZE)
    _write_meta(out, ds, feats, episodes, stats, n_train_eps, options.split, compression)
    return {
        "total_episodes": len(episodes),
        "total_frames": sum(e["length"] for e in episodes),
        "train_episodes": n_train_eps,
        "files": n_train_files + len(split["val"].files),
    }


def _data_path(file_no: int) -> str:
    chunk, file = divmod(file_no, CHUNKS_SIZE)
    return DATA_PATH.format(chunk_index=chunk, file_index=file)


def _write_meta(out, ds, feats, episodes, stats, n_train_eps, split, compression):
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    meta = out / "meta"
    n_eps = len(episodes)
    n_files = 1 + max(
        (e["data/chunk_index"] * CHUNKS_SIZE + e["data/file_index"] for e in episodes), default=0
    )
    splits = {"train": f"0:{n_train_eps}"}
    if n_eps > n_train_eps:
        splits["val"] = f"{n_train_eps}:{n_eps}"
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "autopath-2d-navigation",
        "total_episodes": n_eps,
        "total_frames": sum(e["length"] for e in episodes),
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": FPS,
        "splits": splits,
        "data_path": DATA_PATH,
        "video_path": None,
        "features": feats,
    }
    meta.mkdir(parents=True, exist_ok=True)
    (meta / "info.json").write_text(json.dumps(info, indent=4))
    (meta / "stats.json").write_text(json.dumps(stats.result(), indent=4))
    pd.DataFrame({"task_index": [0]}, index=pd.Index([TASK], name="task")).to_parquet(
        meta / "tasks.parquet"
    )
    cols: dict[str, Any] = {
        k: [e[k] for e in episodes]
        for k in ("episode_index", "length", "data/chunk_index", "data/file_index",
                  "dataset_from_index", "dataset_to_index", "path_index", "world_index", "split")
    }  # fmt: skip
    cols["tasks"] = [[TASK]] * n_eps
    cols["meta/episodes/chunk_index"] = [0] * n_eps
    cols["meta/episodes/file_index"] = [0] * n_eps
    path = out / EPISODES_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(cols), path, compression=compression)
    codec = ds.sdf_codec
    extra = {
        "format": "autopath-lerobot",
        "sdf": {"scale_factor": codec["quantum"], "add_offset": codec["lo"], "units": "m"},
        "split": split,
        "data_files": n_files if n_eps else 0,
        "metadata": ds.metadata,
    }
    (meta / "autopath.json").write_text(json.dumps(extra, indent=1))
