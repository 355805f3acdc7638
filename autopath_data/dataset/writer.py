"""Crash-safe, parallel writer of the sharded zarr v3 dataset store.

Every array is pre-allocated at ``create``. One work unit = one shard id = exactly the rows
``[shard * samples_per_shard, (shard + 1) * samples_per_shard)`` of every ``samples/`` array
and the matching rows of every ``paths/`` array, written whole by one writer (zarr shards are
rewritten whole on any write, so two writers in one shard would lose data). After the data is
written the shard is marked complete by one small JSON object per shard,
``manifest/shard-000123.json`` (temp file + rename locally, a single PUT on object stores),
holding the SHA-256 of each array's decoded rows, so a killed writer never leaves a shard
marked complete and ``validate`` detects flipped or truncated bytes. Worlds are stored per
world under ``worlds/items/{i:06d}`` with their own markers.

The arrays, their dtypes, shapes and attributes come from the field spec (``schema.fields``).
``DatasetLayout`` and ``StorageConfig`` live in ``layout`` and are re-exported here.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from autopath_data.dataset import store as st
from autopath_data.dataset.layout import (  # DatasetLayout, StorageConfig: public API here
    COORDINATE_ATTRS,
    DatasetLayout,
    StorageConfig,
    array_attributes,
    dimension_names,
    make_compressors,
    make_filters,
    window_coordinates,
)
from autopath_data.dataset.metadata import build_metadata, validate_metadata
from autopath_data.dataset.stats import compute_stats
from autopath_data.dataset.store import Location, digest, open_group, read_markers, shard_key
from autopath_data.errors import DatasetError
from autopath_data.fields import ATTR_KEY, FieldSpec, fields, layout_dims

__all__ = ["WORLD_GRID_QUANTUM", "DatasetLayout", "DatasetWriter", "StorageConfig"]

WORLD_GRID_QUANTUM = 0.001  # m per int16 code of the stored world SDF grid
WORLD_CODEC = "zstd-5"  # world items and tables


def _world_arrays(world) -> dict[str, Any]:
    """Normalise a World or a dict (``World.to_arrays()`` keys + family, seed, params)."""
    if hasattr(world, "to_arrays"):
        arr = world.to_arrays()
        return {
            **arr,
            "family": world.family,
            "seed": int(world.seed),
            "params": dict(world.params),
            "hash": world.content_hash,
            "sdf": world.sdf,
            "shape": world.shape,
        }
    from autopath_data.worlds.world import World

    w = World.from_arrays(
        world,
        family=world.get("family", "custom"),
        seed=int(world.get("seed", 0)),
        params=world.get("params"),
    )
    return _world_arrays(w)


class DatasetWriter:
    """Create or resume a store; ``write_shard`` from any number of processes, one per shard."""

    def __init__(self, loc: Location, group, meta: dict[str, Any]):
        self.location, self.group, self.metadata = loc, group, meta
        self.layout = DatasetLayout.from_dict(meta["layout"])
        # Called before any data and before any marker is written (``run_unit`` checks the
        # run's lease there): raise to stop this writer.
        self.guard: Callable[[], None] | None = None

    @property
    def run_id(self) -> str | None:
        return self.metadata.get("run_id")

    def _check_guard(self) -> None:
        if self.guard is not None:
            self.guard()

    # ----------------------------------------------------------- open/create
    @classmethod
    def create(
        cls,
        store: str | Path,
        layout: DatasetLayout,
        metadata: dict[str, Any] | None = None,
        overwrite: bool = False,
        lease: st.Lease | None = None,
    ) -> DatasetWriter:
        """Pre-allocate every array of a new store. ``metadata``: ``canonical`` (required:
        ``CanonicalConfig.metadata()``), recipe, footprint, solvers, seeds, run_id (a new run id
        is drawn when none is given).

        Only an absent or empty location, or (``overwrite``) a store this toolkit made, is
        written; a store under another writer's live lease is refused. ``lease``: the caller's
        own lease on the store (``store.Lease``), if it holds one. Metadata is checked before
        an old store is replaced.
        """
        import zarr

        loc = Location(str(store))
        state = st.store_state(loc)
        if state in (st.StoreState.FOREIGN, st.StoreState.FILE):
            raise DatasetError(st.describe(loc, state))
        if state is st.StoreState.OURS and not overwrite:
            raise DatasetError(f"{loc.url}: store exists (pass overwrite=True to replace it)")
        held = st.read_lease(loc)
        if held is not None and held.token != (lease.token if lease else None):
            if held.stale_reason() is None:
                raise DatasetError(st.in_use(loc, held))
            raise DatasetError(
                f"{loc.url}: locked by {held.holder()}, which looks stale; break the lease first"
            )
        if state is st.StoreState.OURS:
            open_group(loc, "r")  # a store of another major version is refused, not deleted
        md = dict(metadata or {})
        md.setdefault("run_id", lease.info.run_id if lease else st.new_id())
        meta = build_metadata(layout, md)
        validate_metadata(meta, f"{loc.url} (new)")
        if state is st.StoreState.OURS:
            st.clear_store(loc)
        # mode "a" on an empty location: creates the root without clearing the prefix (the
        # lease lives there; mode "w" would delete it, and whatever else a URL points at).
        root = zarr.open_group(
            store=loc.zarr_store(read_only=False), mode="a", attributes={ATTR_KEY: meta}
        )
        dims = layout_dims(meta["layout"])
        for grp in ("samples", "paths"):
            rows = layout.rows_per_shard(grp)
            for spec in fields(grp, layout.optional_fields):
                shape = spec.shape_in(dims)
                row = int(np.prod(shape[1:], dtype=np.int64)) * spec.dtype.itemsize
                codec = layout.compressor(spec.codec)
                a = root.create_array(
                    spec.key,
                    shape=shape,
                    dtype=spec.dtype,
                    chunks=(layout.chunk_rows(rows, row), *shape[1:]),
                    shards=(rows, *shape[1:]),
                    compressors=make_compressors(codec),
                    filters=make_filters(codec, spec.dtype),
                    fill_value=0,
                    dimension_names=dimension_names(spec),
                    # every chunk is written, all-fill ones too (zarr skips them by default):
                    # then a missing chunk or shard of a marked shard always means damage
                    config={"write_empty_chunks": True},
                )
                a.attrs.update(array_attributes(spec, meta["canonical"], layout.action_dim))
        # xarray coordinates of the SDF window: cell centres (m) along x and y
        for name, v in window_coordinates(meta["canonical"]["grid"]).items():
            _small_array(root["samples"], name, v, (name,), COORDINATE_ATTRS[name])
        root.create_group("worlds").create_group("items")
        root.attrs[ATTR_KEY] = meta
        return cls(loc, root, meta)

    @classmethod
    def open_existing(cls, store: str | Path) -> DatasetWriter:
        """Reopen a store to resume writing (see ``completed_shards``)."""
        loc = Location(str(store))
        group, meta = open_group(loc, "r+")
        return cls(loc, group, meta)

    # ---------------------------------------------------------------- state
    def _own(self, markers: dict[int, dict[str, Any]]) -> list[int]:
        rid = self.run_id
        return sorted(i for i, m in markers.items() if rid is None or m.get("run_id") == rid)

    def completed_shards(self) -> list[int]:
        """Shards marked complete by this store's run (markers of another run do not count)."""
        return self._own(read_markers(self.location, "shard"))

    def foreign_markers(self) -> dict[str, list[int]]:
        """``{"shard": [...], "world": [...]}``: markers written by another run than this
        store's (two runs mixed in one store); empty lists when the store is clean."""
        out = {}
        for kind in ("shard", "world"):
            markers = read_markers(self.location, kind)
            own = set(self._own(markers))
            out[kind] = sorted(i for i in markers if i not in own)
        return out

    def incomplete_shards(self) -> list[int]:
        done = set(self.completed_shards())
        return [i for i in range(self.layout.n_shards) if i not in done]

    def completed_worlds(self) -> list[int]:
        return self._own(read_markers(self.location, "world"))

    # ---------------------------------------------------------------- write
    def _coerce(self, spec: FieldSpec, value: Any, rows: int) -> np.ndarray:
        name = spec.key
        shape = (rows, *spec.row_shape_in(layout_dims(self.metadata["layout"])))
        try:
            a = np.asarray(value)
        except Exception as e:
            raise DatasetError(f"{name}: not an array: {e}") from e
        if a.shape != shape:
            raise DatasetError(f"{name}: expected shape {shape} (one whole shard), got {a.shape}")
        dt = spec.dtype
        if dt.kind in "iu" and a.dtype.kind == "f":
            raise DatasetError(f"{name}: expected integers ({dt}), got {a.dtype}")
        if (
            dt.kind in "iu"
            and a.size
            and (a.min() < np.iinfo(dt).min or a.max() > np.iinfo(dt).max)
        ):
            raise DatasetError(f"{name}: values out of range for {dt}")
        return np.ascontiguousarray(a, dtype=dt)

    def write_shard(
        self,
        shard_id: int,
        samples: dict[str, Any],
        paths: dict[str, Any],
        worlds: list | dict[int, Any] | None = None,
    ) -> dict[str, Any]:
        """Write shard ``shard_id`` whole (every samples/ and paths/ array), then its marker.

        ``worlds``: with ``layout.worlds_per_shard > 0`` a list of exactly that many Worlds (or
        ``World.to_arrays()`` dicts with family/seed/params) owned by this shard; otherwise an
        optional ``{world_index: World}`` mapping (each world written by one writer only).
        """
        lay = self.layout
        if not (isinstance(shard_id, (int, np.integer)) and 0 <= shard_id < lay.n_shards):
            raise DatasetError(f"shard_id {shard_id} out of range [0, {lay.n_shards})")
        shard_id = int(shard_id)
        given = {"samples": samples, "paths": paths}
        for grp, rows in given.items():
            names = [s.name for s in fields(grp, lay.optional_fields)]
            missing = [f for f in names if f not in rows]
            extra = [f for f in rows if f not in names]
            if missing or extra:
                raise DatasetError(f"shard {shard_id}: {grp} missing {missing} / unknown {extra}")
        data = {
            spec.key: self._coerce(spec, given[grp][spec.name], lay.rows_per_shard(grp))
            for grp in given
            for spec in fields(grp, lay.optional_fields)
        }
        world_items = self._world_items(shard_id, worlds)
        # An old marker (rewrite after a resume) goes first: a crash from here on leaves the
        # shard incomplete, never complete with half-new data.
        self._check_guard()
        self.location.delete(shard_key(shard_id))
        s0, p0 = shard_id * lay.samples_per_shard, shard_id * lay.paths_per_shard
        for name, a in data.items():
            start = s0 if name.startswith("samples/") else p0
            # Every chunk is written, also one that is all fill value (Stage I prev_action), so a
            # missing chunk or shard always means damage to a reader.
            arr = self.group[name].with_config({"write_empty_chunks": True})
            arr[start : start + len(a)] = a
        for idx, w in world_items.items():
            self.write_world(idx, w)
        marker = {
            "index": shard_id,
            "run_id": self.run_id,
            "samples": [s0, s0 + lay.samples_per_shard],
            "paths": [p0, p0 + lay.paths_per_shard],
            "worlds": sorted(world_items),
            "sha256": {k: digest(v) for k, v in data.items()},
            "written": time.time(),
        }
        self._check_guard()
        self.location.put(shard_key(shard_id), json.dumps(marker).encode())
        return marker

    def _world_items(self, shard_id: int, worlds) -> dict[int, Any]:
        wps = self.layout.worlds_per_shard
        if worlds is None:
            if wps:
                raise DatasetError(
                    f"shard {shard_id}: layout.worlds_per_shard={wps} but no worlds given"
                )
            return {}
        if isinstance(worlds, dict):
            items = {int(k): v for k, v in worlds.items()}
        else:
            worlds = list(worlds)
            if len(worlds) != wps:
                raise DatasetError(
                    f"shard {shard_id}: expected {wps} worlds (layout.worlds_per_shard), "
                    f"got {len(worlds)}"
                )
            items = {shard_id * wps + k: w for k, w in enumerate(worlds)}
        for k in items:
            if not 0 <= k < self.layout.n_worlds:
                raise DatasetError(f"world index {k} out of range [0, {self.layout.n_worlds})")
        return items

    def write_world(self, index: int, world) -> dict[str, Any]:
        """Write world ``index`` (primitives, quantised grid, attributes), then its marker."""
        if not 0 <= int(index) < self.layout.n_worlds:
            raise DatasetError(f"world index {index} out of range [0, {self.layout.n_worlds})")
        index = int(index)
        w = _world_arrays(world)
        self._check_guard()
        self.location.delete(st.world_key(index))
        lim = np.iinfo(np.int16).max
        grid = np.clip(
            np.round(np.asarray(w["sdf"], np.float64) / WORLD_GRID_QUANTUM), -lim, lim
        ).astype(np.int16)
        # the primitives as the spec stores them (rows of its row shape); the grid quantised
        arrays = {
            s.name: grid
            if s.name == "sdf"
            else np.asarray(w[s.name], s.dtype).reshape(-1, *s.row_shape)
            for s in fields("worlds/items/{i}")
        }
        g = self.group.require_group("worlds/items").create_group(f"{index:06d}", overwrite=True)
        for s in fields("worlds/items/{i}"):
            a = arrays[s.name]
            chunks = a.shape if s.name != "sdf" else (min(a.shape[0], 512), min(a.shape[1], 512))
            # the grid's int16 codes decode to metres through CF attributes, as samples/sdf does
            cf = {"units": "m", "scale_factor": WORLD_GRID_QUANTUM, "add_offset": 0.0}
            _small_array(g, s.name, a, dimension_names(s), cf if s.name == "sdf" else None, chunks)
        bounds = [float(v) for v in np.asarray(w["bounds"]).reshape(-1)]
        res = float(np.asarray(w["resolution"]).reshape(-1)[0])
        # xarray coordinates of the world grid: node (j, i) at origin + res * (i, j)
        for name, n, o in zip(("grid_x", "grid_y"), grid.shape[::-1], bounds[:2], strict=True):
            attrs = {"units": "m", "long_name": f"world {name[-1]} of the grid nodes"}
            _small_array(g, name, o + res * np.arange(n), (name,), attrs)
        g.attrs.update(
            {
                "family": str(w["family"]),
                "seed": int(w["seed"]),
                "params": json.dumps(w["params"], sort_keys=True, default=str),
                "hash": w["hash"],
                "bounds": bounds,
                "resolution": res,
                "origin": bounds[:2],
                "grid_quantum": WORLD_GRID_QUANTUM,
                "grid_shape": [int(v) for v in grid.shape],
            }
        )
        marker = {
            "index": index,
            "run_id": self.run_id,
            "hash": w["hash"],
            "sha256": {k: digest(a) for k, a in arrays.items()},
        }
        self._check_guard()
        self.location.put(st.world_key(index), json.dumps(marker).encode())
        return marker

    # ------------------------------------------------------------- finalize
    def finalize(
        self, allow_incomplete: bool = False, progress: Callable[[int], None] | None = None
    ) -> dict[str, Any]:
        """Stats over complete shards (``progress(1)`` after each), world tables, root
        attributes and consolidated metadata."""
        import zarr

        done = self.completed_shards()
        missing = self.incomplete_shards()
        wdone = set(self.completed_worlds())
        wmissing = [i for i in range(self.layout.n_worlds) if i not in wdone]
        if (missing or wmissing) and not allow_incomplete:
            raise DatasetError(
                f"{self.location.url}: cannot finalize: incomplete shards {missing[:20]}"
                f"{' ...' if len(missing) > 20 else ''}, missing worlds {wmissing[:20]}"
            )
        meta = dict(self.metadata)
        meta["stats"] = compute_stats(self.group, meta, done, progress)
        meta["families"] = self._write_world_tables(sorted(wdone))
        meta["counts"] = {**meta["counts"], "complete_shards": len(done)}
        meta["finalized"] = True
        meta = json.loads(json.dumps(meta))
        validate_metadata(meta, self.location.url)
        self.group.attrs[ATTR_KEY] = meta
        self.metadata = meta
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            zarr.consolidate_metadata(self.location.zarr_store(read_only=False))
        return meta

    def _write_world_tables(self, worlds: list[int]) -> list[str]:
        """``worlds/<table>``: one row per world from its attributes (family_id: index into the
        returned family names)."""
        n = self.layout.n_worlds
        specs = fields("worlds")
        tab = {s.name: np.zeros(s.shape_in({"W": n}), s.dtype) for s in specs}
        families: list[str] = []
        for i in worlds:
            a = self.group[f"worlds/items/{i:06d}"].attrs
            if a["family"] not in families:
                families.append(a["family"])
            for k, v in tab.items():
                v[i] = families.index(a["family"]) if k == "family_id" else a[k]
        wg = self.group["worlds"]
        for s in specs:
            attrs = array_attributes(s, self.metadata["canonical"], self.layout.action_dim)
            _small_array(wg, s.name, tab[s.name], dimension_names(s), attrs)
        return families


def _small_array(group, name: str, v: np.ndarray, dims, attrs=None, chunks=None):
    """A small unsharded array ``group/name`` holding ``v`` (world items, world tables,
    coordinates): zstd + crc32c, named dimensions, replaced if present."""
    v = np.asarray(v)
    z = group.create_array(
        name,
        shape=v.shape,
        dtype=v.dtype,
        chunks=tuple(max(1, int(c)) for c in (v.shape if chunks is None else chunks)),
        compressors=make_compressors(WORLD_CODEC),
        fill_value=0,
        dimension_names=tuple(dims),
        overwrite=True,
    )
    if attrs:
        z.attrs.update(attrs)
    if v.size:
        z[...] = v
    return z
