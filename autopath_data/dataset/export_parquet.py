"""Parquet export: one row per sample, readable by pyarrow, pandas, Ray Data and HuggingFace
``datasets.load_dataset("parquet", ...)`` (needs ``pip install 'autopath-data[parquet]'``).

Layout of the output folder::

    autopath.json            root metadata, columns (dtype, shape, names), split sizes
    train/part-000000.parquet, ...       samples of the training worlds
    validation/part-000000.parquet, ...  samples of the validation worlds (by-world split)
    paths.parquet            one row per expert path (path_index + the paths/ fields)

Every sample field is a column with the store's name and dtype; a field with more than one
value per sample is a (nested) fixed-size list of its row shape (``sdf``: 105 lists of 105
uint8 codes, metres = ``add_offset + scale_factor * code`` as in ``autopath.json``), plus
``index`` (the sample's row in the store). ``hf_features(columns)`` gives the ``datasets``
features (``sdf`` as ``Array2D``) to pass to ``load_dataset``::

    info = json.load(open(f"{out}/autopath.json"))
    ds = datasets.load_dataset("parquet", data_dir=out, data_files={"train": "train/*.parquet"},
                               features=hf_features(info["columns"]))
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from autopath_data.dataset import export_common as ex
from autopath_data.dataset.layout import component_names
from autopath_data.errors import DatasetError
from autopath_data.fields import field_specs

FORMAT = "autopath-parquet"
SPLITS = ("train", "validation")
PARQUET_CODECS = ("zstd", "snappy", "gzip", "none")


def _pa():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise DatasetError(
            "the parquet and lerobot exports need pyarrow: pip install 'autopath-data[parquet]'"
        ) from None
    return pa, pq


def arrow_column(a: np.ndarray):
    """A numpy array [n, *row_shape] as an Arrow array of n rows: a primitive column, or
    nested fixed-size lists of the row shape (outermost = first axis of a row)."""
    pa, _ = _pa()
    a = np.ascontiguousarray(a)
    arr = pa.array(a.reshape(-1))
    for d in a.shape[:0:-1]:
        arr = pa.FixedSizeListArray.from_arrays(arr, int(d))
    return arr


def arrow_table(columns: dict[str, np.ndarray]):
    """An Arrow table of equally long numpy columns (``arrow_column`` each)."""
    pa, _ = _pa()
    return pa.table({k: arrow_column(v) for k, v in columns.items()})


def describe(rows: dict[str, np.ndarray], action_dim: int, table: str = "samples") -> dict:
    """``{column: {"dtype", "shape", "names"?, "units"?}}`` of a block of rows."""
    specs = field_specs()
    out = {}
    for k, v in rows.items():
        d: dict[str, Any] = {"dtype": str(v.dtype), "shape": list(v.shape[1:])}
        spec = specs.get(f"{table}/{k}")
        if spec is not None:
            names = component_names(spec, action_dim)
            if names is not None:
                d["names"] = names
            d["units"] = "m" if spec.sdf_code else spec.units
        out[k] = d
    return out


def hf_features(columns: dict[str, dict[str, Any]]):
    """HuggingFace ``datasets.Features`` of the columns ``autopath.json`` describes."""
    import datasets

    def feature(d):
        dtype, shape = d["dtype"], list(d["shape"])
        if not shape:
            return datasets.Value(dtype)
        if len(shape) == 1:
            return datasets.Sequence(datasets.Value(dtype), length=shape[0])
        array = {2: datasets.Array2D, 3: datasets.Array3D, 4: datasets.Array4D}[len(shape)]
        return array(shape=tuple(shape), dtype=dtype)

    return datasets.Features({k: feature(d) for k, d in columns.items()})


class RollingWriter:
    """Parquet files of at most ``rows_per_file`` rows (a block is never split), named
    ``path_of(k)`` for the k-th file; ``files`` lists them."""

    def __init__(self, path_of: Callable[[int], Path], rows_per_file: int, compression: str):
        self.path_of, self.rows_per_file, self.compression = (
            path_of,
            int(rows_per_file),
            compression,
        )
        self.writer = None
        self.rows = 0
        self.files: list[Path] = []

    def write(self, table) -> tuple[int, int]:
        """Append a block; returns (file number, first row of the block in that file)."""
        _, pq = _pa()
        if self.writer is not None and self.rows + table.num_rows > self.rows_per_file:
            self.close()
        if self.writer is None:
            p = self.path_of(len(self.files))
            p.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(p, table.schema, compression=self.compression)
            self.files.append(p)
            self.rows = 0
        first = self.rows
        self.writer.write_table(table)
        self.rows += table.num_rows
        return len(self.files) - 1, first

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def export_parquet(
    src: str | os.PathLike, out: str | os.PathLike, options=None, progress: ex.Progress = None
) -> dict[str, Any]:
    """Write the samples of the complete shards of ``src`` (train / validation by world) and
    its paths as Parquet files under the folder ``out`` (``options``: ``ExportOptions``);
    returns the summary written to ``autopath.json``."""
    from autopath_data.dataset.reader import open_dataset

    _pa()
    options = options or ex.ExportOptions()
    compression = options.codec(PARQUET_CODECS)
    out = ex.new_output(out, directory=True)
    ds = open_dataset(src)
    is_val = ex.valid_rows(ds, options)
    writers = {
        name: RollingWriter(
            lambda k, name=name: out / name / f"part-{k:06d}.parquet",
            options.rows_per_file,
            compression,
        )
        for name in SPLITS
    }
    counts = dict.fromkeys(SPLITS, 0)
    columns = None
    path_blocks = []
    for shard in ds.completed_shards():
        episodes = [rows for _, rows in ex.shard_episodes(ds, shard)]
        if episodes:
            rows = {k: np.concatenate([e[k] for e in episodes]) for k in episodes[0]}
            rows = {"index": rows.pop("index"), **rows}
            columns = columns or describe(rows, int(ds.layout["action_dim"]))
            val = is_val[rows["index"]]
            for name, keep in zip(SPLITS, (~val, val), strict=True):
                if keep.any():
                    writers[name].write(arrow_table({k: v[keep] for k, v in rows.items()}))
                    counts[name] += int(keep.sum())
        path_rows = ds.read_shard(shard, table="paths")
        p0 = ds.shard_rows(shard)[1].start
        path_blocks.append({"path_index": np.arange(p0, p0 + ds.paths_per_shard), **path_rows})
        ex.step(progress)
    for w in writers.values():
        w.close()
    if path_blocks:
        paths = {k: np.concatenate([b[k] for b in path_blocks]) for k in path_blocks[0]}
        _pa()[1].write_table(arrow_table(paths), out / "paths.parquet", compression=compression)
    codec = ds.sdf_codec
    info = {
        "format": FORMAT,
        "splits": counts,
        "split": options.split,
        "columns": columns or {},
        "sdf": {"scale_factor": codec["quantum"], "add_offset": codec["lo"], "units": "m"},
        "files": [str(p.relative_to(out)) for w in writers.values() for p in w.files],
        "metadata": ds.metadata,
    }
    (out / "autopath.json").write_text(json.dumps(info, indent=1))
    return {k: v for k, v in info.items() if k != "metadata"}
