"""Read an AutoPath dataset store: ``open_dataset(path_or_url) -> AutoPathDataset``.

Local paths use zarr's ``LocalStore``; any URL (``memory://``, ``s3://``, ``gs://`` ...) goes
through zarr's fsspec store (``s3://`` needs s3fs installed). Samples are rows of
``samples/*``; every sample names its path (``path_index``) and world (``world_index``).
"""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from autopath_data.dataset.store import (  # Location: public API here too
    Location,
    digest,
    open_group,
    read_markers,
    shard_key,
)
from autopath_data.errors import DatasetError
from autopath_data.fields import field_specs, stored_names

__all__ = ["AutoPathDataset", "Location", "SampleSelection", "decode_sdf", "open_dataset"]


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

    Only what was written and verified is served:

    - a store whose root metadata is not ``finalized`` (its run never finished) is refused
      unless ``allow_incomplete=True``; either way only rows of the shards with a valid manifest
      marker of this store's run (``completed_shards``) are read, any other row raises;
    - sizes come from the arrays themselves, and a layout that disagrees with them is refused;
    - a missing shard object of a complete shard raises, unless the shard's marker SHA-256 says
      its rows were all fill value (zarr skips all-fill chunks unless ``write_empty_chunks``);
      chunk checksums (crc32c, stores of this version) are verified on every read;
    - index fields out of range and non-finite (or, for actions, outside [-1, 1]) floats raise.

    Every such fault is a ``DatasetError`` naming the array and shard.
    """

    def __init__(
        self, path_or_url: str | os.PathLike, decode: bool = False, allow_incomplete: bool = False
    ):
        self.location = Location(str(path_or_url))
        self.group, self.metadata = open_group(self.location, "r")
        self.decode = decode
        self.allow_incomplete = bool(allow_incomplete)
        try:
            lay = self.metadata.get("layout")  # + the optional arrays the store lists
            self.samples = _Table(self.group["samples"], stored_names("samples", lay))
            self.paths = _Table(self.group["paths"], stored_names("paths", lay))
        except KeyError as e:
            raise DatasetError(f"{self.location.url}: group {e} missing") from None
        self.worlds = _Worlds(self)
        self._cache: dict[str, np.ndarray] = {}
        self._markers: dict[int, dict[str, Any]] | None = None
        self._world_markers: dict[int, dict[str, Any]] | None = None
        self._present: set[tuple[str, int]] = set()
        self._absent: dict[tuple[str, int, bool], bool] = {}
        self._check_layout()
        if not self.metadata.get("finalized") and not self.allow_incomplete:
            raise DatasetError(
                f"{self.location.url}: store is not finalized (its run did not finish; "
                f"{len(self._complete())} of {self.n_shards} shards marked complete): pass "
                "allow_incomplete=True to read only its completed shards"
            )

    # -------------------------------------------------------------- basics
    @property
    def layout(self) -> dict[str, Any]:
        return self.metadata["layout"]

    @property
    def sdf_codec(self) -> dict[str, float]:
        return self.metadata["canonical"]["sdf_codec"]

    def _check_layout(self) -> None:
        """Take sizes from the arrays; refuse a layout (root metadata) that disagrees."""
        url = f"{self.location.url}/zarr.json"

        def rows_of(table: _Table) -> tuple[int, int]:
            got = None
            for f in table.fields:
                try:
                    a = table.group[f]
                except KeyError:
                    raise DatasetError(f"{self.location.url}: array {f} missing") from None
                this = (int(a.shape[0]), int((a.shards or a.chunks)[0]))
                if got is None:
                    got, first = this, f
                elif this != got:
                    raise DatasetError(
                        f"{self.location.url}: {f}: {this[0]} rows in shards of {this[1]}, "
                        f"but {first} has {got[0]} in shards of {got[1]}"
                    )
            return got

        n, sps = rows_of(self.samples)
        p, pps = rows_of(self.paths)
        shards = -(-n // sps)
        lay = self.layout if isinstance(self.layout, dict) else {}
        want = {"samples_per_shard": sps, "paths_per_shard": pps, "n_shards": shards}
        bad = {k: lay.get(k) for k, v in want.items() if lay.get(k) != v}
        if bad or -(-p // pps) != shards or n != shards * sps or p != shards * pps:
            raise DatasetError(
                f"{url}: layout {bad or lay} does not match the arrays ({n} samples, {p} paths "
                f"in shards of {sps} / {pps} rows)"
            )
        nw = lay.get("n_worlds")
        if not isinstance(nw, int) or isinstance(nw, bool) or nw < 0:
            raise DatasetError(f"{url}: layout n_worlds {nw!r} is not a count")
        try:
            table = int(self.group["worlds/bounds"].shape[0])
        except KeyError:
            table = None
        if table is not None and table != nw:
            raise DatasetError(f"{url}: layout n_worlds {nw} != {table} rows of worlds/bounds")
        self.samples_per_shard, self.paths_per_shard, self.n_shards = sps, pps, shards
        self.sdf_chunk_rows = int(self.samples.group["sdf"].chunks[0])

    def __len__(self) -> int:
        return int(self.samples.group["rho"].shape[0])

    @property
    def n_paths(self) -> int:
        return int(self.paths.group["length"].shape[0])

    @property
    def n_worlds(self) -> int:
        return int(self.layout["n_worlds"])

    # ----------------------------------------------------------- integrity
    def _own(self, markers: dict[int, dict[str, Any]]) -> dict[int, dict[str, Any]]:
        rid = self.metadata.get("run_id")  # markers of another run do not count
        return {i: m for i, m in markers.items() if rid is None or m.get("run_id") == rid}

    def _complete(self) -> dict[int, dict[str, Any]]:
        if self._markers is None:
            self._markers = self._own(read_markers(self.location, "shard", self.n_shards))
        return self._markers

    def _complete_worlds(self) -> dict[int, dict[str, Any]]:
        if self._world_markers is None:
            self._world_markers = self._own(read_markers(self.location, "world", self.n_worlds))
        return self._world_markers

    def completed_shards(self) -> list[int]:
        """Shards with a valid manifest marker: the only ones whose rows are read."""
        return sorted(self._complete())

    def set_completed_shards(self, shards) -> None:
        """Use an already verified set of complete shards (e.g. the parent process's) instead
        of reading every marker again; shards outside it are never read."""
        self._markers = {int(s): {} for s in shards if 0 <= int(s) < self.n_shards}

    def require_complete(self, shards, what: str = "rows") -> None:
        done = self._complete()
        bad = [int(s) for s in shards if int(s) not in done]
        if bad:
            raise DatasetError(
                f"{self.location.url}: {what} of shard(s) {bad[:10]} requested, but only shards "
                "with a valid manifest marker are read (incomplete or unfinished)"
            )

    def _rows_per_shard(self, name: str) -> int:
        return self.samples_per_shard if name.startswith("samples/") else self.paths_per_shard

    def check_present(self, name: str, shard: int) -> None:
        """Raise unless the object of ``shard`` of array ``name`` exists (cached per shard).

        An absent object is accepted only where the shard's marker says its rows were all
        fill value (zarr does not write all-fill chunks unless ``write_empty_chunks``)."""
        shard = int(shard)
        if (name, shard) in self._present:
            return
        a = self.group[name]
        key = f"{name}/{a.metadata.encode_chunk_key((shard,) + (0,) * (a.ndim - 1))}"
        if not self.location.exists(key) and not self.absence_ok(name, shard, whole=True):
            raise DatasetError(
                f"{self.location.url}: {name}: shard {shard} is marked complete but its file "
                f"{key} is missing"
            )
        self._present.add((name, shard))

    def absence_ok(self, name: str, shard: int, whole: bool) -> bool:
        """Is an absent object (``whole``) or absent chunks of ``shard`` of array ``name``
        legitimately all fill value? True only if the shard's rows as zarr reads them match
        the SHA-256 in its manifest marker (cached per shard)."""
        shard = int(shard)
        memo = (name, shard, whole)
        if memo in self._absent:
            return self._absent[memo]
        try:
            sha = json.loads(self.location.get(shard_key(shard))).get("sha256")
        except (AttributeError, OSError, TypeError, ValueError, RecursionError):
            sha = None
        a, per = self.group[name], self._rows_per_shard(name)
        ok = False
        if isinstance(sha, dict) and isinstance(sha.get(name), str):
            if whole:
                rows = max(0, min(per, int(a.shape[0]) - shard * per))
                data = np.full((rows, *a.shape[1:]), a.fill_value, dtype=a.dtype)
            else:
                try:
                    data = np.asarray(a[shard * per : (shard + 1) * per])
                except Exception:  # unreadable: not ok, the caller raises
                    data = None
            ok = data is not None and digest(data) == sha[name]
        self._absent[memo] = ok
        return ok

    def check_values(self, name: str, v: np.ndarray, where: str) -> None:
        """Raise if index fields (rows of paths/ or worlds/) leave their range or floats are not
        finite (``action`` fields: outside the closure of their bounds, [-1, 1]). Two
        reductions per array: NaN and Inf show in the min / max."""
        if not v.size:
            return
        spec = field_specs()[name]
        if v.dtype.kind == "f":
            lo, hi = float(v.min()), float(v.max())
            if not (np.isfinite(lo) and np.isfinite(hi)):
                bad = int((~np.isfinite(v)).sum())
                raise DatasetError(f"{self.location.url}: {name}: {where}: {bad} NaN/Inf values")
            if spec.action and spec.bounds is not None:
                a, b = spec.bounds.closure()
                if lo < a or hi > b:
                    raise DatasetError(
                        f"{self.location.url}: {name}: {where}: values in [{lo:g}, {hi:g}], "
                        f"outside [{a:g}, {b:g}]"
                    )
            return
        bound = {"paths": self.n_paths, "worlds": self.n_worlds}.get(spec.index)
        if bound is not None:
            lo, hi = int(v.min()), int(v.max())
            if lo < 0 or hi >= bound:
                raise DatasetError(
                    f"{self.location.url}: {name}: {where}: indices in [{lo}, {hi}], "
                    f"outside [0, {bound})"
                )

    def _read(self, name: str, shards, read) -> np.ndarray:
        """``read()`` through zarr, after the presence checks; errors name array and shard."""
        shards = [int(s) for s in shards]
        for s in shards:
            self.check_present(name, s)
        try:
            return np.asarray(read())
        except Exception as e:  # zarr: crc32c mismatch, bad zstd frame, truncated index ...
            if len(shards) > 1:  # name the shard at fault
                per = self._rows_per_shard(name)
                for s in shards:
                    self._read(name, [s], lambda s=s: self.group[name][s * per : (s + 1) * per])
            where = f"shard {shards[0]}" if len(shards) == 1 else f"shards {shards[:10]}"
            raise DatasetError(
                f"{self.location.url}: {name}: {where}: unreadable ({type(e).__name__}: {e})"
            ) from e

    def read_shard(
        self, shard: int, fields: tuple[str, ...] | None = None, table: str = "samples"
    ) -> dict[str, np.ndarray]:
        """All rows of one complete shard of ``table`` ('samples' or 'paths'), verified:
        present, checksummed, indices in range, floats finite."""
        shard = int(shard)
        self.require_complete([shard])
        fields = fields or getattr(self, table).fields
        out = {}
        for f in fields:
            name = f"{table}/{f}"
            per = self._rows_per_shard(name)
            arr = getattr(self, table)[f]
            v = self._read(name, [shard], lambda a=arr, p=per: a[shard * p : (shard + 1) * p])
            self.check_values(name, v, f"shard {shard}")
            out[f] = v
        return out

    def _shards_of(self, index, n: int) -> np.ndarray:
        """Shards touched by rows ``index`` (int, slice or int array) of an n-row table."""
        per = self.samples_per_shard
        if isinstance(index, slice):
            start, stop, step = index.indices(n)
            if not len(range(start, stop, step)):
                return np.zeros(0, np.int64)
            if abs(step) < per:
                a, b = sorted((start, start + step * (len(range(start, stop, step)) - 1)))
                return np.arange(a // per, b // per + 1)
            return np.unique(np.arange(start, stop, step) // per)
        return np.unique(np.asarray(index, dtype=np.int64).reshape(-1) // per)

    def _valid_rows(self) -> np.ndarray:
        """Boolean mask of the rows of complete shards (sized by the arrays)."""
        mask = np.zeros(len(self), dtype=bool)
        per = self.samples_per_shard
        for s in self._complete():
            mask[s * per : (s + 1) * per] = True
        return mask

    def shard_rows(self, shard: int) -> tuple[slice, slice]:
        """(sample rows, path rows) of a shard."""
        s, p = self.samples_per_shard, self.paths_per_shard
        return slice(shard * s, (shard + 1) * s), slice(shard * p, (shard + 1) * p)

    def get(
        self, index, fields: tuple[str, ...] | None = None, decode: bool | None = None
    ) -> dict[str, np.ndarray]:
        """Rows ``index`` (int, slice or integer array) of the sample fields (complete shards
        only; verified as in ``read_shard``)."""
        decode = self.decode if decode is None else decode
        n = len(self)
        if isinstance(index, (int, np.integer)):
            if not -n <= index < n:
                raise IndexError(f"sample {index} out of range [0, {n})")
            index = int(index) % n
        elif not isinstance(index, slice):
            index = np.asarray(index, dtype=np.int64)
            if index.size and (index.min() < -n or index.max() >= n):
                raise IndexError(f"sample indices out of range [0, {n})")
            index = index % max(1, n)
        shards = self._shards_of(index, n)
        self.require_complete(shards)
        out = {}
        for f in fields or self.samples.fields:
            arr = self.samples[f]
            if isinstance(index, (int, slice)):
                v = self._read(f"samples/{f}", shards, lambda a=arr: a[index])
            else:
                v = self._read(
                    f"samples/{f}", shards, lambda a=arr: a.get_orthogonal_selection((index,))
                )
            self.check_values(f"samples/{f}", v, f"shard(s) {shards[:10].tolist()}")
            sdf_code = field_specs()[f"samples/{f}"].sdf_code
            out[f] = decode_sdf(v, self.sdf_codec) if (sdf_code and decode) else v
        return out

    def __getitem__(self, index) -> dict[str, np.ndarray]:
        return self.get(index)

    def path(self, i: int) -> dict[str, np.ndarray]:
        i = int(i)
        if not 0 <= i < self.n_paths:
            raise IndexError(f"path {i} out of range [0, {self.n_paths})")
        s = i // self.paths_per_shard
        self.require_complete([s], "path")
        out = {}
        for f in self.paths.fields:
            v = self._read(f"paths/{f}", [s], lambda a=self.paths[f]: a[i])
            self.check_values(f"paths/{f}", v, f"shard {s}")
            out[f] = v
        return out

    def world(self, i: int):
        """World ``i`` rebuilt from its stored primitives."""
        return self.worlds[i]

    # ---------------------------------------------------------- selection
    def _index(self, name: str) -> np.ndarray:
        """A whole index column, verified; rows of incomplete shards are -1."""
        if name not in self._cache:
            full, done = f"samples/{name}", sorted(self._complete())
            arr = self.samples[name]
            if len(done) == self.n_shards:
                v = self._read(full, done, lambda: arr[:])
                try:
                    self.check_values(full, v, "all shards")
                except DatasetError:  # name the shard at fault
                    for s in done:
                        self.check_values(full, v[self.shard_rows(s)[0]], f"shard {s}")
                    raise
            else:
                v = np.full(len(self), -1, dtype=arr.dtype)
                for s in done:
                    v[self.shard_rows(s)[0]] = self.read_shard(s, (name,))[name]
            self._cache[name] = v
        return self._cache[name]

    def index_column(self, name: str) -> np.ndarray:
        """A whole index column of ``samples/`` (``path_index``, ``world_index``), verified;
        rows of incomplete shards are -1."""
        return self._index(name)

    def select(
        self, world: int | list[int] | None = None, path: int | list[int] | None = None
    ) -> np.ndarray:
        """Sample indices (sorted int64) of the given world(s) and/or path(s), complete shards
        only."""
        mask = self._valid_rows()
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
        widx, valid = self._index("world_index"), self._valid_rows()
        worlds = np.unique(widx[valid])
        n_val = int(round(val_fraction * len(worlds)))
        if val_fraction > 0 and n_val == 0 and len(worlds) > 1:
            n_val = 1
        if val_fraction > 0 and n_val >= len(worlds):
            raise DatasetError(
                f"cannot split {len(worlds)} world(s) by world with val_fraction "
                f"{val_fraction}: use split_by_path"
            )
        val_worlds = np.random.default_rng(seed).permutation(worlds)[:n_val]
        is_val = np.isin(widx, val_worlds) & valid
        return (
            SampleSelection(np.nonzero(~is_val & valid)[0], self),
            SampleSelection(np.nonzero(is_val)[0], self),
        )

    def split_by_path(
        self, val_fraction: float = 0.1, seed: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """(train, val) sample indices; every path's samples fall on one side only."""
        pidx, valid = self._index("path_index"), self._valid_rows()
        paths = np.unique(pidx[valid])
        n_val = int(round(val_fraction * len(paths)))
        val = np.random.default_rng(seed).permutation(paths)[:n_val]
        is_val = np.isin(pidx, val) & valid
        return (
            SampleSelection(np.nonzero(~is_val & valid)[0], self),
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
    """``ds.worlds[i] -> World``; ``ds.worlds.group(i)`` is the zarr group ``worlds/items/{i}``
    (worlds with a valid manifest marker only)."""

    def __init__(self, ds: AutoPathDataset):
        self.ds = ds

    def __len__(self) -> int:
        return self.ds.n_worlds

    def group(self, i: int):
        if not 0 <= int(i) < len(self):
            raise IndexError(f"world {i} out of range [0, {len(self)})")
        url = self.ds.location.url
        if int(i) not in self.ds._complete_worlds():
            raise DatasetError(f"{url}: world {i} is not complete (no valid manifest marker)")
        try:
            return self.ds.group[f"worlds/items/{int(i):06d}"]
        except KeyError:
            raise DatasetError(f"{url}: world {i} was never written") from None

    def _array(self, i: int, g, k: str) -> np.ndarray:
        try:
            return np.asarray(g[k][:])
        except Exception as e:  # missing array, crc32c mismatch, bad frame
            raise DatasetError(
                f"{self.ds.location.url}: worlds/items/{int(i):06d}/{k}: unreadable "
                f"({type(e).__name__}: {e})"
            ) from e

    def attrs(self, i: int) -> dict[str, Any]:
        return dict(self.group(i).attrs)

    def grid(self, i: int) -> np.ndarray:
        """World SDF grid [ny, nx] float32 m (as stored, quantised to ``grid_quantum``)."""
        g = self.group(i)
        return self._array(i, g, "sdf").astype(np.float32) * float(g.attrs["grid_quantum"])

    def __getitem__(self, i: int):
        from autopath_data.worlds.world import World

        g = self.group(i)
        arrays = {
            k: self._array(i, g, k)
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


def open_dataset(
    path_or_url: str | os.PathLike, decode: bool = False, allow_incomplete: bool = False
) -> AutoPathDataset:
    """Open a dataset store (local path or fsspec URL) for reading: a finalized one, or with
    ``allow_incomplete`` an unfinished one (then only its completed shards are read)."""
    return AutoPathDataset(path_or_url, decode=decode, allow_incomplete=allow_incomplete)
