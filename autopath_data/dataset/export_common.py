"""What the exports share (``export.py`` runs them; ``export(src, out, format)``).

Formats (``export.FORMATS``), one module each:

- ``hdf5`` (``hdf5.py``): the zarr tree as one HDF5 file (same names, dtypes, shapes);
- ``parquet`` (``export_parquet.py``): one row per sample, for pyarrow, pandas, Ray Data and
  HuggingFace ``datasets.load_dataset("parquet", ...)``;
- ``lerobot`` (``export_lerobot.py``): a LeRobot v3.0-style dataset folder (``meta/info.json``
  with per-dimension names, ``meta/stats.json``, episode and frame Parquet files);
- ``robomimic`` (``export_robomimic.py``): robomimic's HDF5 layout (``data/demo_N/obs/*``,
  ``actions``, ``mask/train`` / ``mask/valid``).

Shared here: the by-world split (the validation worlds' samples, ``valid_rows``), episodes
(``shard_episodes``: one expert path's samples in arclength order, a demo / an episode), the
refusal of an output that exists, and progress (``progress(k)``: k more shards done). Only the
complete shards of a finalized store are exported, every read verified by the reader.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autopath_data.config import check, check_range
from autopath_data.errors import DatasetError

Progress = Callable[[int], None] | None


@dataclass(frozen=True)
class ExportOptions:
    """The settings of the parquet, lerobot and robomimic exports: the by-world split
    (``val_fraction`` of the worlds, drawn with ``seed``), rows per Parquet data file, and the
    compression (None: the format's default, the first of its ``allowed`` codecs)."""

    val_fraction: float = 0.1
    seed: int = 0
    rows_per_file: int = 100_000
    compression: str | None = None

    def __post_init__(self) -> None:
        check_range(self.val_fraction, "val_fraction", 0, 1, hi_open=True)
        check_range(self.seed, "seed", 0, 2**63, hi_open=True)
        check(self.rows_per_file >= 1, "rows_per_file", "must be >= 1")

    def codec(self, allowed: tuple[str, ...]) -> str:
        """The compression to use among ``allowed`` (DatasetError naming the choices)."""
        c = allowed[0] if self.compression is None else self.compression
        if c not in allowed:
            raise DatasetError(f"--compression: expected {', '.join(allowed)}, got {c!r}")
        return c

    @property
    def split(self) -> dict[str, Any]:
        """How the split was drawn, as the exports record it."""
        return {"by": "world", "val_fraction": self.val_fraction, "seed": self.seed}


def valid_rows(ds, options: ExportOptions) -> np.ndarray:
    """bool [N]: the samples of the validation worlds (``ds.split_by_world``; all False when
    ``val_fraction`` is 0 or the store has one world)."""
    mask = np.zeros(len(ds), dtype=bool)
    if options.val_fraction > 0 and len(np.unique(ds.paths["world_index"][:])) > 1:
        _, val = ds.split_by_world(options.val_fraction, options.seed)
        mask[np.asarray(val)] = True
    return mask


def shard_episodes(ds, shard: int) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """``(path_index, rows)`` for each path with samples in complete shard ``shard``: its
    samples (every sample field, plus ``index``, the sample's row in the store) in arclength
    order; paths in index order."""
    rows = ds.read_shard(shard)
    rows_slice = ds.shard_rows(shard)[0]
    rows["index"] = np.arange(rows_slice.start, rows_slice.stop, dtype=np.int64)
    order = np.lexsort((rows["arclength"], rows["path_index"]))
    rows = {k: v[order] for k, v in rows.items()}
    paths, starts = np.unique(rows["path_index"], return_index=True)
    ends = [*starts[1:].tolist(), len(order)]
    for p, a, b in zip(paths.tolist(), starts.tolist(), ends, strict=True):
        yield int(p), {k: v[a:b] for k, v in rows.items()}


def new_output(out: str | os.PathLike, directory: bool) -> Path:
    """The output path, refused (DatasetError, one line) when it exists (a folder must be absent
    or empty) or its parent folder is missing."""
    p = Path(out)
    if directory:
        if p.exists() and (not p.is_dir() or any(p.iterdir())):
            raise DatasetError(f"--out: {p} exists and is not an empty folder")
    elif p.is_dir():
        raise DatasetError(f"--out: {p} is a directory, expected a file path")
    if not p.absolute().parent.is_dir():
        raise DatasetError(f"--out: {p}: folder {p.absolute().parent} does not exist")
    return p


def step(progress: Progress, k: int = 1) -> None:
    """Report ``k`` more shards done (no-op without a progress callback)."""
    if progress is not None:
        progress(k)
