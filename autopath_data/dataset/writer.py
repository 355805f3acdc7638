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
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from autopath_data.config import check
from autopath_data.dataset import store as st
from autopath_data.dataset.reader import (
    Location,
    open_group,
    read_markers,
    shard_key,
    world_key,
)
from autopath_data.dataset.schema import (
    ATTR_KEY,
    FORMAT,
    PATH_FIELDS,
    SAMPLE_FIELDS,
    SCHEMA_VERSION,
    array_specs,
    expected_shape,
    validate_metadata,
)
from autopath_data.dataset.stats import make_accumulator
from autopath_data.errors import DatasetError

WORLD_GRID_QUANTUM = 0.001  # m per int16 code of the stored world SDF grid

DEFAULT_CANONICAL: dict[str, Any] = {
    "sdf_codec": {"lo": -0.5, "hi": 2.0, "quantum": 0.01},
    "grid": {"shape": [105, 105], "x": [0.0, 4.2], "y": [-2.1, 2.1]},
    "action_space": {"n": 6, "r_max": 4.0, "theta_min": -np.pi / 2, "theta_max": np.pi / 2},
}


def default_canonical() -> dict[str, Any]:
    """The paper's canonical parameters (SDF codec, 105x105 window, n=6 polar action space)."""
    return json.loads(json.dumps(DEFAULT_CANONICAL))


def make_filters(spec: str, dtype) -> list:
    """Array->array filters of a codec spec: ``delta-<compressor>`` delta-codes the flattened
    chunk first (numcodecs ``Delta``; smooth SDFs then compress ~25 % better with zstd)."""
    if spec.startswith("delta-"):
        import numcodecs.zarr3

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "not in the zarr v3 spec": readable by zarr-python
            return [numcodecs.zarr3.Delta(dtype=np.dtype(dtype).str)]
    return []


def make_compressors(spec: str, checksum: bool = True) -> list:
    """zarr v3 bytes->bytes codecs from a spec: ``zstd-3``, ``blosc-zstd-5-shuffle``,
    ``blosc-lz4-5-bitshuffle``, ``gzip-6`` or ``none``; with ``checksum`` (the default) a
    ``crc32c`` codec follows the compressor, so every chunk read verifies its bytes (zarr raises
    on a mismatch; ``dataset/chunks.py`` checks it too)."""
    from zarr.codecs import BloscCodec, Crc32cCodec, GzipCodec, ZstdCodec

    crc = [Crc32cCodec()] if checksum else []
    parts = spec.removeprefix("delta-").split("-")
    try:
        if parts[0] == "none":
            return crc
        if parts[0] == "zstd":
            return [ZstdCodec(level=int(parts[1])), *crc]
        if parts[0] == "gzip":
            return [GzipCodec(level=int(parts[1])), *crc]
        if parts[0] == "blosc":
            return [BloscCodec(cname=parts[1], clevel=int(parts[2]), shuffle=parts[3]), *crc]
    except (IndexError, ValueError):
        pass
    raise DatasetError(f"layout codec: unknown compressor spec {spec!r}")


@dataclass(frozen=True)
class StorageConfig:
    """Recipe table ``[storage]``: codecs and read-unit size (layout sizes come from the run)."""

    chunk_bytes: int = 1 << 20
    sdf_compressor: str = "delta-zstd-5"
    float_compressor: str = "blosc-zstd-5-shuffle"
    int_compressor: str = "zstd-5"
    path_points: int = 64

    def __post_init__(self) -> None:
        from autopath_data.errors import ConfigError

        check(self.chunk_bytes >= 1024, "storage.chunk_bytes", "must be >= 1024")
        check(self.path_points >= 2, "storage.path_points", "must be >= 2")
        for name in ("sdf_compressor", "float_compressor", "int_compressor"):
            try:
                make_compressors(getattr(self, name))
            except DatasetError as e:
                raise ConfigError(f"storage.{name}", str(e)) from None

    def layout_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``DatasetLayout``."""
        return asdict(self)


@dataclass(frozen=True)
class DatasetLayout:
    """Array sizes and storage parameters of a store.

    ``N = n_shards * samples_per_shard`` samples and ``P = n_shards * paths_per_shard`` paths;
    ``n_worlds`` worlds (``worlds_per_shard > 0``: shard s owns worlds
    ``[s * worlds_per_shard, (s + 1) * worlds_per_shard)`` and ``n_worlds`` defaults to
    ``n_shards * worlds_per_shard``). Chunks (the read unit) hold about ``chunk_bytes`` raw
    bytes and divide the shard (the write unit).
    """

    n_shards: int
    samples_per_shard: int
    paths_per_shard: int
    n_worlds: int = 0
    worlds_per_shard: int = 0
    action_dim: int = 12
    sdf_shape: tuple[int, int] = (105, 105)
    path_points: int = 64
    chunk_bytes: int = 1 << 20
    sdf_compressor: str = "delta-zstd-5"
    float_compressor: str = "blosc-zstd-5-shuffle"
    int_compressor: str = "zstd-5"

    def __post_init__(self) -> None:
        for name in (
            "n_shards",
            "samples_per_shard",
            "paths_per_shard",
            "path_points",
            "chunk_bytes",
        ):
            check(int(getattr(self, name)) >= 1, f"layout.{name}", "must be >= 1")
        check(self.n_worlds >= 0 and self.worlds_per_shard >= 0, "layout.n_worlds", "must be >= 0")
        check(
            self.action_dim >= 2 and self.action_dim % 2 == 0,
            "layout.action_dim",
            "must be 2n, n >= 1",
        )
        check(
            len(self.sdf_shape) == 2 and min(self.sdf_shape) >= 1,
            "layout.sdf_shape",
            "must be (rows, cols)",
        )
        object.__setattr__(self, "sdf_shape", tuple(int(v) for v in self.sdf_shape))
        if self.worlds_per_shard and not self.n_worlds:
            object.__setattr__(self, "n_worlds", self.n_shards * self.worlds_per_shard)
        check(
            self.n_worlds >= self.n_shards * self.worlds_per_shard,
            "layout.n_worlds",
            "must be >= n_shards * worlds_per_shard",
        )

    @property
    def n_samples(self) -> int:
        return self.n_shards * self.samples_per_shard

    @property
    def n_paths(self) -> int:
        return self.n_shards * self.paths_per_shard

    def chunk_rows(self, rows_per_shard: int, row_bytes: int) -> int:
        """Largest divisor of the shard's rows whose chunk is <= chunk_bytes (at least 1)."""
        target = max(1, self.chunk_bytes // max(1, row_bytes))
        best = 1
        for d in range(1, rows_per_shard + 1):
            if rows_per_shard % d == 0 and d <= target:
                best = d
        return best

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["sdf_shape"] = list(self.sdf_shape)
        d["sdf_chunk_rows"] = self.chunk_rows(self.samples_per_shard, int(np.prod(self.sdf_shape)))
        d["codec"] = {
            "sdf": self.sdf_compressor,
            "float": self.float_compressor,
            "int": self.int_compressor,
        }
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DatasetLayout:
        keys = cls.__dataclass_fields__
        return cls(**{k: (tuple(v) if k == "sdf_shape" else v) for k, v in d.items() if k in keys})


def _git_revision() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def digest(a: np.ndarray) -> str:
    """SHA-256 (hex) of an array's C-order little-endian bytes, its dtype and shape."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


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
        """Pre-allocate every array of a new store. ``metadata``: recipe, canonical, footprint,
        solvers, seeds, run_id (missing canonical parameters take the paper's defaults; a new
        run id is drawn when none is given).

        Only an absent or empty location, or (``overwrite``) a store this toolkit made, is
        written; a store under another writer's live lease is refused. ``lease``: the caller's
        own lease on the store (``store.Lease``), if it holds one.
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
            st.clear_store(loc)
        md = dict(metadata or {})
        md.setdefault("run_id", lease.info.run_id if lease else st.new_id())
        meta = cls._build_metadata(layout, md)
        validate_metadata(meta, f"{loc.url} (new)")
        # mode "a" on an empty location: creates the root without clearing the prefix (the
        # lease lives there; mode "w" would delete it, and whatever else a URL points at).
        root = zarr.open_group(
            store=loc.zarr_store(read_only=False), mode="a", attributes={ATTR_KEY: meta}
        )
        specs = array_specs()
        lay = meta["layout"]
        for grp, fields, rows in (
            ("samples", SAMPLE_FIELDS, layout.samples_per_shard),
            ("paths", PATH_FIELDS, layout.paths_per_shard),
        ):
            for f in fields:
                name = f"{grp}/{f}"
                shape = expected_shape(name, lay)
                dtype = np.dtype(specs[name]["dtype"])
                row = int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize
                crow = layout.chunk_rows(rows, row)
                spec = (
                    layout.sdf_compressor
                    if f == "sdf"
                    else layout.float_compressor
                    if dtype.kind == "f"
                    else layout.int_compressor
                )
                a = root.create_array(
                    name,
                    shape=shape,
                    dtype=dtype,
                    chunks=(crow, *shape[1:]),
                    shards=(rows, *shape[1:]),
                    compressors=make_compressors(spec),
                    filters=make_filters(spec, dtype),
                    fill_value=0,
                    dimension_names=None,
                    # every chunk is written, all-fill ones too (zarr skips them by default):
                    # then a missing chunk or shard of a marked shard always means damage
                    config={"write_empty_chunks": True},
                )
                a.attrs.update({k: specs[name][k] for k in ("units", "frame", "meaning")})
        root.create_group("worlds").create_group("items")
        root.attrs[ATTR_KEY] = meta
        return cls(loc, root, meta)

    @classmethod
    def open_existing(cls, store: str | Path) -> DatasetWriter:
        """Reopen a store to resume writing (see ``completed_shards``)."""
        loc = Location(str(store))
        group, meta = open_group(loc, "r+")
        return cls(loc, group, meta)

    @staticmethod
    def _build_metadata(layout: DatasetLayout, md: dict[str, Any]) -> dict[str, Any]:
        import autopath_data

        canonical = default_canonical()
        for k, v in (md.pop("canonical", None) or {}).items():
            canonical[k] = {**canonical.get(k, {}), **v} if isinstance(v, dict) else v
        n = int(canonical["action_space"]["n"])
        if layout.action_dim != 2 * n:
            raise DatasetError(
                f"layout.action_dim {layout.action_dim} != 2n = {2 * n} (canonical.action_space.n)"
            )
        if list(layout.sdf_shape) != list(canonical["grid"]["shape"]):
            raise DatasetError(
                f"layout.sdf_shape {list(layout.sdf_shape)} != canonical.grid.shape "
                f"{canonical['grid']['shape']}"
            )
        seeds = md.pop("seeds", None)
        meta = {
            "format": FORMAT,
            "schema_version": SCHEMA_VERSION,
            "run_id": str(md.pop("run_id", None) or st.new_id()),
            "recipe": md.pop("recipe", None),
            "canonical": canonical,
            "footprint": md.pop("footprint", None),
            "solvers": list(md.pop("solvers", [])),
            "layout": layout.to_dict(),
            "counts": {
                "samples": layout.n_samples,
                "paths": layout.n_paths,
                "worlds": layout.n_worlds,
                "shards": layout.n_shards,
                "complete_shards": 0,
            },
            "finalized": False,
            "provenance": {
                "package_version": autopath_data.__version__,
                "git_revision": _git_revision(),
                "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "seeds": seeds,
            },
        }
        meta.update(md)  # extra user keys are kept (the schema allows them)
        return json.loads(json.dumps(meta))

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
    def _coerce(self, name: str, value: Any, rows: int) -> np.ndarray:
        spec = array_specs()[name]
        shape = (rows, *expected_shape(name, self.metadata["layout"])[1:])
        try:
            a = np.asarray(value)
        except Exception as e:
            raise DatasetError(f"{name}: not an array: {e}") from e
        if a.shape != shape:
            raise DatasetError(f"{name}: expected shape {shape} (one whole shard), got {a.shape}")
        dt = np.dtype(spec["dtype"])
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
        for grp, given, fields in (
            ("samples", samples, SAMPLE_FIELDS),
            ("paths", paths, PATH_FIELDS),
        ):
            missing = [f for f in fields if f not in given]
            extra = [f for f in given if f not in fields]
            if missing or extra:
                raise DatasetError(f"shard {shard_id}: {grp} missing {missing} / unknown {extra}")
        data = {
            f"samples/{f}": self._coerce(f"samples/{f}", samples[f], lay.samples_per_shard)
            for f in SAMPLE_FIELDS
        }
        data.update(
            {
                f"paths/{f}": self._coerce(f"paths/{f}", paths[f], lay.paths_per_shard)
                for f in PATH_FIELDS
            }
        )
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
        self.location.delete(world_key(index))
        lim = np.iinfo(np.int16).max
        grid = np.clip(
            np.round(np.asarray(w["sdf"], np.float64) / WORLD_GRID_QUANTUM), -lim, lim
        ).astype(np.int16)
        arrays = {
            "circles": np.asarray(w["circles"], np.float64).reshape(-1, 3),
            "boxes": np.asarray(w["boxes"], np.float64).reshape(-1, 5),
            "polygon_vertices": np.asarray(w["polygon_vertices"], np.float64).reshape(-1, 2),
            "polygon_offsets": np.asarray(w["polygon_offsets"], np.int64).reshape(-1),
            "sdf": grid,
        }
        g = self.group.require_group("worlds/items").create_group(f"{index:06d}", overwrite=True)
        for k, a in arrays.items():
            chunks = a.shape if k != "sdf" else (min(a.shape[0], 512), min(a.shape[1], 512))
            z = g.create_array(
                k,
                shape=a.shape,
                dtype=a.dtype,
                chunks=tuple(max(1, c) for c in chunks),
                compressors=make_compressors("zstd-5"),
                fill_value=0,
            )
            if a.size:
                z[...] = a
        bounds = [float(v) for v in np.asarray(w["bounds"]).reshape(-1)]
        g.attrs.update(
            {
                "family": str(w["family"]),
                "seed": int(w["seed"]),
                "params": json.dumps(w["params"], sort_keys=True, default=str),
                "hash": w["hash"],
                "bounds": bounds,
                "resolution": float(np.asarray(w["resolution"]).reshape(-1)[0]),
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
        self.location.put(world_key(index), json.dumps(marker).encode())
        return marker

    # ------------------------------------------------------------- finalize
    def finalize(self, allow_incomplete: bool = False) -> dict[str, Any]:
        """Stats over complete shards, world tables, root attributes and consolidated metadata."""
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
        meta["stats"] = compute_stats(self.group, meta, done)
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
        n = self.layout.n_worlds
        tab = {
            "bounds": np.zeros((n, 4)),
            "resolution": np.zeros(n),
            "seed": np.zeros(n, np.int64),
            "grid_shape": np.zeros((n, 2), np.int32),
            "family_id": np.zeros(n, np.uint8),
        }
        families: list[str] = []
        for i in worlds:
            a = self.group[f"worlds/items/{i:06d}"].attrs
            if a["family"] not in families:
                families.append(a["family"])
            tab["bounds"][i] = a["bounds"]
            tab["resolution"][i] = a["resolution"]
            tab["seed"][i] = a["seed"]
            tab["grid_shape"][i] = a["grid_shape"]
            tab["family_id"][i] = families.index(a["family"])
        specs = array_specs()
        wg = self.group["worlds"]
        for k, v in tab.items():
            z = wg.create_array(
                k,
                shape=v.shape,
                dtype=v.dtype,
                chunks=v.shape if n else None,
                compressors=make_compressors("zstd-5"),
                fill_value=0,
                overwrite=True,
            )
            z.attrs.update({q: specs[f"worlds/{k}"][q] for q in ("units", "frame", "meaning")})
            if v.size:
                z[...] = v
        return families


@dataclass
class _Acc:
    accs: dict[str, Any] = field(default_factory=dict)


def compute_stats(group, meta: dict[str, Any], shards: list[int]) -> dict[str, Any]:
    """Per-field stats of ``samples/*`` and ``paths/*`` streamed shard by shard."""
    lay = meta["layout"]
    codec = meta["canonical"]["sdf_codec"]
    accs: dict[str, Any] = {}
    for grp, fields, rows in (
        ("samples", SAMPLE_FIELDS, lay["samples_per_shard"]),
        ("paths", PATH_FIELDS, lay["paths_per_shard"]),
    ):
        for f in fields:
            name = f"{grp}/{f}"
            arr = group[name]
            acc = accs[name] = make_accumulator(name, tuple(arr.shape[1:]), codec)
            for s in shards:
                acc.update(arr[s * rows : (s + 1) * rows])
    return {k: a.result() for k, a in accs.items()}


def synthetic_worlds(n: int, seed: int = 0, size: float = 4.0) -> list:
    """``n`` small random Worlds (a few circles and boxes) for tests and benchmarks."""
    from autopath_data.worlds.world import World

    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        c = np.column_stack([rng.uniform(0.5, size - 0.5, (3, 2)), rng.uniform(0.15, 0.4, 3)])
        b = np.column_stack(
            [
                rng.uniform(0.5, size - 0.5, (2, 2)),
                rng.uniform(0.2, 0.6, (2, 2)),
                rng.uniform(-np.pi, np.pi, 2),
            ]
        )
        out.append(
            World(
                (0.0, 0.0, size, size),
                circles=c,
                boxes=b,
                resolution=0.04,
                family="synthetic",
                seed=seed * 1000 + k,
                params={"k": k},
            )
        )
    return out


def synthetic_shard(
    layout: DatasetLayout, shard_id: int, seed: int = 0, sdf: np.ndarray | None = None
) -> tuple[dict, dict]:
    """Random but valid (samples, paths) rows of one shard (deterministic in seed, shard_id).

    Samples reference only this shard's paths; paths reference worlds ``shard_id % n_worlds``
    onwards. ``sdf`` (uint8 [M, Gy, Gx]) supplies realistic codes, tiled to the shard.
    """
    rng = np.random.default_rng([seed, shard_id])
    s, p, d = layout.samples_per_shard, layout.paths_per_shard, layout.action_dim
    nw = max(1, layout.n_worlds)
    k = layout.path_points
    start = rng.uniform(0.5, 3.5, (p, 2))
    goal = rng.uniform(0.5, 3.5, (p, 2))
    t = np.linspace(0.0, 1.0, k)[None, :, None]
    points = start[:, None] + t * (goal - start)[:, None]
    length = np.linalg.norm(goal - start, axis=1)
    pworld = (
        shard_id * max(1, layout.worlds_per_shard)
        + rng.integers(0, max(1, layout.worlds_per_shard), p)
    ) % nw
    pidx_local = np.sort(rng.integers(0, p, s))
    pidx = shard_id * p + pidx_local
    frac = rng.uniform(0, 0.8, s)
    pose_xy = start[pidx_local] + frac[:, None] * (goal - start)[pidx_local]
    yaw = np.arctan2(*(goal - start)[pidx_local][:, ::-1].T)
    if sdf is None:
        codes = rng.integers(0, 251, (s, *layout.sdf_shape), dtype=np.uint8)
    else:
        codes = np.resize(np.asarray(sdf, np.uint8), (s, *layout.sdf_shape))
    samples = {
        "sdf": codes,
        "rho": rng.uniform(0.5, 4.0, s).astype(np.float32),
        "prev_action": rng.uniform(-0.95, 0.95, (s, d)).astype(np.float32),
        "action": rng.uniform(-0.95, 0.95, (s, d)).astype(np.float32),
        "pose": np.column_stack([pose_xy, yaw]).astype(np.float32),
        "frame_yaw": yaw.astype(np.float32),
        "local_goal": goal[pidx_local].astype(np.float32),
        "arclength": (frac * length[pidx_local]).astype(np.float32),
        "path_index": pidx.astype(np.int64),
        "world_index": pworld[pidx_local].astype(np.int32),
    }
    paths = {
        "points": points.astype(np.float32),
        "start": start.astype(np.float32),
        "goal": goal.astype(np.float32),
        "cost": (length / 0.5).astype(np.float32),
        "length": length.astype(np.float32),
        "min_clearance": rng.uniform(0.05, 0.5, p).astype(np.float32),
        "solver_id": rng.integers(0, 3, p).astype(np.uint8),
        "world_index": pworld.astype(np.int32),
    }
    return samples, paths


def write_synthetic_dataset(
    store: str | Path,
    n_shards: int = 3,
    samples_per_shard: int = 256,
    paths_per_shard: int = 16,
    seed: int = 0,
    sdf: np.ndarray | None = None,
    finalize: bool = True,
    **layout_kwargs: Any,
) -> DatasetWriter:
    """A small valid dataset of synthetic rows, one synthetic World per shard (tests)."""
    lay = DatasetLayout(
        n_shards=n_shards,
        samples_per_shard=samples_per_shard,
        paths_per_shard=paths_per_shard,
        **{"worlds_per_shard": 1, **layout_kwargs},
    )
    w = DatasetWriter.create(
        store, lay, {"solvers": ["fmm", "neural", "ompl"], "seeds": [seed]}, overwrite=True
    )
    worlds = synthetic_worlds(n_shards, seed)
    for s in range(n_shards):
        smp, pth = synthetic_shard(lay, s, seed, sdf)
        w.write_shard(s, smp, pth, [worlds[s]])
    if finalize:
        w.finalize()
    return w
