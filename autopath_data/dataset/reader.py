"""Read an AutoPath dataset store: ``open_dataset(path_or_url) -> AutoPathDataset``.

Local paths use zarr's ``LocalStore``; any URL (``memory://``, ``s3://``, ``gs://`` ...) goes
through zarr's fsspec store (``s3://`` needs s3fs installed). Samples are rows of
``samples/*``; every sample names its path (``path_index``) and world (``world_index``).
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autopath_data.dataset.schema import (
    ATTR_KEY,
    PATH_FIELDS,
    SAMPLE_FIELDS,
    check_version,
)
from autopath_data.errors import DatasetError

MANIFEST = "manifest"


def _is_url(p: str) -> bool:
    return "://" in p and not p.startswith("file://")


@dataclass
class Location:
    """Where a store lives, and how to read/write the small manifest files beside the arrays."""

    url: str

    def __post_init__(self) -> None:
        self.url = str(self.url)
        if self.url.startswith("file://"):
            self.url = self.url[len("file://") :]
        self.remote = _is_url(self.url)
        if self.remote:
            import fsspec

            self.fs, self.root = fsspec.core.url_to_fs(self.url)
            self.root = self.root.rstrip("/")
        else:
            self.url = os.path.abspath(self.url)
            self.fs, self.root = None, self.url

    def zarr_store(self, read_only: bool):
        import zarr.storage

        if self.remote:
            return zarr.storage.FsspecStore.from_url(self.url, read_only=read_only)
        return zarr.storage.LocalStore(self.url, read_only=read_only)

    def exists(self, key: str = "") -> bool:
        p = f"{self.root}/{key}" if key else self.root
        return self.fs.exists(p) if self.remote else os.path.exists(p)

    def put(self, key: str, data: bytes) -> None:
        """Write ``key`` atomically: temp file + rename locally, a single PUT remotely."""
        if self.remote:
            self.fs.pipe(f"{self.root}/{key}", data)
            return
        dst = Path(self.root, key)
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, dst)

    def get(self, key: str) -> bytes | None:
        try:
            if self.remote:
                return self.fs.cat(f"{self.root}/{key}")
            return Path(self.root, key).read_bytes()
        except (FileNotFoundError, KeyError):
            return None

    def delete(self, key: str) -> None:
        try:
            if self.remote:
                self.fs.rm(f"{self.root}/{key}")
            else:
                os.remove(Path(self.root, key))
        except FileNotFoundError:
            pass

    def list(self, prefix: str) -> list[str]:
        """Names (not paths) of the objects directly under ``prefix``."""
        try:
            if self.remote:
                return sorted(
                    p.rstrip("/").rsplit("/", 1)[-1]
                    for p in self.fs.ls(f"{self.root}/{prefix}", detail=False)
                )
            return sorted(os.listdir(Path(self.root, prefix)))
        except FileNotFoundError:
            return []

    def size_bytes(self) -> int:
        if self.remote:
            return int(sum(self.fs.du(self.root, total=False).values())) if self.exists() else 0
        total = 0
        for dirpath, _, files in os.walk(self.root):
            total += sum(os.path.getsize(os.path.join(dirpath, f)) for f in files)
        return total


def shard_key(i: int) -> str:
    return f"{MANIFEST}/shard-{i:06d}.json"


def world_key(i: int) -> str:
    return f"{MANIFEST}/world-{i:06d}.json"


def read_markers(loc: Location, kind: str) -> dict[int, dict[str, Any]]:
    """Manifest markers ``{index: marker}`` of ``kind`` 'shard' or 'world'."""
    out = {}
    for name in loc.list(MANIFEST):
        if name.startswith(f"{kind}-") and name.endswith(".json"):
            raw = loc.get(f"{MANIFEST}/{name}")
            try:
                m = json.loads(raw)
                out[int(m["index"])] = m
            except (TypeError, ValueError, KeyError):
                continue  # unreadable marker = not complete
    return out


def open_group(loc: Location, mode: str = "r"):
    """Open the root zarr group and check it is an AutoPath store of our major version."""
    import zarr

    if not loc.exists("zarr.json"):
        raise DatasetError(f"{loc.url}: not a zarr v3 store (no zarr.json)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            g = zarr.open_group(
                store=loc.zarr_store(read_only=mode == "r"),
                mode=mode,
                use_consolidated=False if mode != "r" else None,
            )
        except Exception as e:  # zarr raises several types for foreign stores
            raise DatasetError(f"{loc.url}: cannot open as zarr group: {e}") from e
    meta = g.attrs.asdict().get(ATTR_KEY)
    check_version(meta, f"{loc.url}/zarr.json")
    return g, meta


def decode_sdf(codes: np.ndarray, codec: dict[str, float]) -> np.ndarray:
    """uint8 codes -> float32 metres: ``lo + quantum * code``."""
    lut = (codec["lo"] + codec["quantum"] * np.arange(256, dtype=np.float64)).astype(np.float32)
    return lut[codes]


class SampleSelection(np.ndarray):
    """Sorted int64 sample indices that remember their dataset (``sel.dataset``); accepted
    wherever a dataset is (``AutoPathTorchDataset(sel)``)."""

    dataset: Any = None

    def __new__(cls, indices: np.ndarray, dataset: Any):
        obj = np.asarray(indices, dtype=np.int64).view(cls)
        obj.dataset = dataset
        return obj

    def __array_finalize__(self, obj) -> None:
        self.dataset = getattr(obj, "dataset", None)


class _Table:
    """Field accessor for ``samples/`` or ``paths/``: ``table["rho"]`` is the zarr array."""

    def __init__(self, group, fields: tuple[str, ...]):
        self.group, self.fields = group, fields

    def __getitem__(self, name: str):
        if name not in self.fields:
            raise KeyError(f"unknown field {name!r}; fields: {', '.join(self.fields)}")
        return self.group[name]

    def __len__(self) -> int:
        return int(self.group[self.fields[1]].shape[0])

    def keys(self):
        return self.fields


class AutoPathDataset:
    """Random access to a dataset: ``len(ds)`` samples, ``ds[i]`` / ``ds[a:b]`` dicts of arrays.

    ``decode=True`` turns ``sdf`` into float32 metres (else uint8 codes as stored).
    """

    def __init__(self, path_or_url: str | os.PathLike, decode: bool = False):
        self.location = Location(str(path_or_url))
        self.group, self.metadata = open_group(self.location, "r")
        self.decode = decode
        self.samples = _Table(self.group["samples"], SAMPLE_FIELDS)
        self.paths = _Table(self.group["paths"], PATH_FIELDS)
        self.worlds = _Worlds(self)
        self._cache: dict[str, np.ndarray] = {}

    # -------------------------------------------------------------- basics
    @property
    def layout(self) -> dict[str, Any]:
        return self.metadata["layout"]

    @property
    def sdf_codec(self) -> dict[str, float]:
        return self.metadata["canonical"]["sdf_codec"]

    def __len__(self) -> int:
        return int(self.samples.group["rho"].shape[0])

    @property
    def n_paths(self) -> int:
        return int(self.paths.group["length"].shape[0])

    @property
    def n_worlds(self) -> int:
        return int(self.layout["n_worlds"])

    def completed_shards(self) -> list[int]:
        return sorted(read_markers(self.location, "shard"))

    def shard_rows(self, shard: int) -> tuple[slice, slice]:
        """(sample rows, path rows) of a shard."""
        s, p = self.layout["samples_per_shard"], self.layout["paths_per_shard"]
        return slice(shard * s, (shard + 1) * s), slice(shard * p, (shard + 1) * p)

    def get(
        self, index, fields: tuple[str, ...] | None = None, decode: bool | None = None
    ) -> dict[str, np.ndarray]:
        """Rows ``index`` (int, slice or integer array) of the sample fields."""
        decode = self.decode if decode is None else decode
        out = {}
        for f in fields or SAMPLE_FIELDS:
            arr = self.samples[f]
            if isinstance(index, (int, np.integer, slice)):
                v = arr[index]
            else:
                v = arr.get_orthogonal_selection((np.asarray(index, dtype=np.int64),))
            out[f] = decode_sdf(v, self.sdf_codec) if (f == "sdf" and decode) else np.asarray(v)
        return out

    def __getitem__(self, index) -> dict[str, np.ndarray]:
        if isinstance(index, (int, np.integer)):
            if not -len(self) <= index < len(self):
                raise IndexError(f"sample {index} out of range [0, {len(self)})")
            index = int(index) % len(self)
        return self.get(index)

    def path(self, i: int) -> dict[str, np.ndarray]:
        return {f: np.asarray(self.paths[f][int(i)]) for f in PATH_FIELDS}

    def world(self, i: int):
        """World ``i`` rebuilt from its stored primitives."""
        return self.worlds[i]

    # ---------------------------------------------------------- selection
    def _index(self, name: str) -> np.ndarray:
        if name not in self._cache:
            self._cache[name] = np.asarray(self.samples[name][:])
        return self._cache[name]

    def select(
        self, world: int | list[int] | None = None, path: int | list[int] | None = None
    ) -> np.ndarray:
        """Sample indices (sorted int64) of the given world(s) and/or path(s)."""
        mask = np.ones(len(self), dtype=bool)
        if world is not None:
            mask &= np.isin(self._index("world_index"), np.atleast_1d(world))
        if path is not None:
            mask &= np.isin(self._index("path_index"), np.atleast_1d(path))
        return SampleSelection(np.nonzero(mask)[0], self)

    def split_by_world(
        self, val_fraction: float = 0.1, seed: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """(train, val) sample indices; every world's samples fall on one side only."""
        if not 0.0 <= val_fraction < 1.0:
            raise DatasetError(f"val_fraction must be in [0, 1), got {val_fraction}")
        widx = self._index("world_index")
        worlds = np.unique(widx)
        n_val = int(round(val_fraction * len(worlds)))
        if val_fraction > 0 and n_val == 0 and len(worlds) > 1:
            n_val = 1
        if val_fraction > 0 and n_val >= len(worlds):
            raise DatasetError(
                f"cannot split {len(worlds)} world(s) by world with val_fraction "
                f"{val_fraction}: use split_by_path"
            )
        val_worlds = np.random.default_rng(seed).permutation(worlds)[:n_val]
        is_val = np.isin(widx, val_worlds)
        return (
            SampleSelection(np.nonzero(~is_val)[0], self),
            SampleSelection(np.nonzero(is_val)[0], self),
        )

    def split_by_path(
        self, val_fraction: float = 0.1, seed: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """(train, val) sample indices; every path's samples fall on one side only."""
        pidx = self._index("path_index")
        paths = np.unique(pidx)
        n_val = int(round(val_fraction * len(paths)))
        val = np.random.default_rng(seed).permutation(paths)[:n_val]
        is_val = np.isin(pidx, val)
        return (
            SampleSelection(np.nonzero(~is_val)[0], self),
            SampleSelection(np.nonzero(is_val)[0], self),
        )

    def size_bytes(self) -> int:
        return self.location.size_bytes()

    def __repr__(self) -> str:
        return (
            f"AutoPathDataset({self.location.url!r}, samples={len(self)}, paths={self.n_paths}, "
            f"worlds={self.n_worlds})"
        )


class _Worlds:
    """``ds.worlds[i] -> World``; ``ds.worlds.group(i)`` is the zarr group ``worlds/items/{i}``."""

    def __init__(self, ds: AutoPathDataset):
        self.ds = ds

    def __len__(self) -> int:
        return self.ds.n_worlds

    def group(self, i: int):
        if not 0 <= int(i) < len(self):
            raise IndexError(f"world {i} out of range [0, {len(self)})")
        try:
            return self.ds.group[f"worlds/items/{int(i):06d}"]
        except KeyError:
            raise DatasetError(f"{self.ds.location.url}: world {i} was never written") from None

    def attrs(self, i: int) -> dict[str, Any]:
        return dict(self.group(i).attrs)

    def grid(self, i: int) -> np.ndarray:
        """World SDF grid [ny, nx] float32 m (as stored, quantised to ``grid_quantum``)."""
        g = self.group(i)
        return np.asarray(g["sdf"][:], dtype=np.float32) * float(g.attrs["grid_quantum"])

    def __getitem__(self, i: int):
        from autopath_data.worlds.world import World

        g = self.group(i)
        arrays = {
            k: np.asarray(g[k][:])
            for k in ("circles", "boxes", "polygon_vertices", "polygon_offsets")
        }
        a = g.attrs
        arrays["bounds"] = np.asarray(a["bounds"], dtype=np.float64)
        arrays["resolution"] = np.asarray([a["resolution"]], dtype=np.float64)
        params = (
            json.loads(a["params"])
            if isinstance(a.get("params"), str)
            else dict(a.get("params") or {})
        )
        return World.from_arrays(arrays, family=a["family"], seed=int(a["seed"]), params=params)


def open_dataset(path_or_url: str | os.PathLike, decode: bool = False) -> AutoPathDataset:
    """Open a dataset store (local path or fsspec URL) for reading."""
    return AutoPathDataset(path_or_url, decode=decode)
