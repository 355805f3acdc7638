"""HDF5 export (h5py): the same arrays, paths and attributes as the zarr store.

Layout: ``/samples/<field>``, ``/paths/<field>``, ``/worlds/<table>`` and
``/worlds/items/<i:06d>/<array>`` with the same names, dtypes and shapes as the zarr store;
each dataset carries ``units``, ``frame``, ``meaning`` attributes; world groups carry their
attributes (``family``, ``seed``, ``params`` JSON, ``hash``, ``bounds``, ...); the root carries
``autopath`` (the root metadata as a JSON string) and ``format = "autopath-dataset-hdf5"``.
Only complete shards are meaningful; rows of incomplete shards are exported as stored (zeros).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from typing import Any

import numpy as np

from autopath_data.dataset.reader import open_dataset
from autopath_data.errors import DatasetError
from autopath_data.fields import stored_fields


def _attr(v: Any) -> Any:
    return v if isinstance(v, (int, float, str, bool, np.number)) else json.dumps(v)


def export_hdf5(
    src: str | os.PathLike,
    out: str | os.PathLike,
    compression: str = "gzip",
    level: int = 4,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Copy the dataset at ``src`` (path or URL) into the HDF5 file ``out``, shard by shard
    (``progress(1)`` after each); returns the counts copied."""
    import h5py

    ds = open_dataset(src)
    comp = None if compression == "none" else compression
    if comp not in (None, "gzip", "lzf"):
        raise DatasetError(f"compression: expected gzip, lzf or none, got {compression!r}")
    opts = {"compression": comp, "compression_opts": level if comp == "gzip" else None}
    lay = ds.layout
    try:
        f = h5py.File(out, "w")
    except OSError as e:
        raise DatasetError(f"{out}: cannot create HDF5 file: {e}") from e
    with f:
        f.attrs["format"] = "autopath-dataset-hdf5"
        f.attrs["autopath"] = json.dumps(ds.metadata)
        copies = []  # (zarr array, HDF5 dataset, rows per shard)
        for grp, rows in (("samples", lay["samples_per_shard"]), ("paths", lay["paths_per_shard"])):
            for spec in stored_fields(grp, lay):
                z = ds.group[spec.key]
                chunks = (
                    (max(1, min(z.chunks[0], z.shape[0])), *z.shape[1:]) if z.shape[0] else None
                )
                d = f.create_dataset(spec.key, shape=z.shape, dtype=z.dtype, chunks=chunks, **opts)
                for k, v in z.attrs.items():
                    d.attrs[k] = _attr(v)
                copies.append((z, d, rows))
        for s in range(lay["n_shards"]):
            for z, d, rows in copies:
                d[s * rows : (s + 1) * rows] = z[s * rows : (s + 1) * rows]
            if progress is not None:
                progress(1)
        wg = ds.group["worlds"]
        for name, z in wg.arrays():
            d = f.create_dataset(f"worlds/{name}", data=np.asarray(z[...]))
            for k, v in z.attrs.items():
                d.attrs[k] = _attr(v)
        for name, g in wg["items"].groups():
            hg = f.create_group(f"worlds/items/{name}")
            for k, v in g.attrs.items():
                hg.attrs[k] = _attr(v)
            for an, z in g.arrays():
                a = np.asarray(z[...])
                hg.create_dataset(an, data=a, **(opts if a.size else {}))
    return {"samples": len(ds), "paths": ds.n_paths, "worlds": ds.n_worlds}


def read_hdf5(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(metadata, {"samples/sdf": array, ...}) of an exported file (every dataset, in memory)."""
    import h5py

    arrays: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != "autopath-dataset-hdf5":
            raise DatasetError(f"{path}: not an AutoPath HDF5 export")
        meta = json.loads(f.attrs["autopath"])
        f.visititems(
            lambda n, o: arrays.__setitem__(n, o[...]) if isinstance(o, h5py.Dataset) else None
        )
    return meta, arrays
