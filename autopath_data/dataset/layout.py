"""How a store is laid out: array sizes (``DatasetLayout``), storage settings (``StorageConfig``,
the recipe table ``[storage]``), the codecs they name, and the names other tools see.

The storage settings are one list of fields (``_StorageFields``) that both classes share: a
layout is the run's sizes plus the recipe's storage settings.

Every codec a default layout writes is one of the zarr v3 specification (``SPEC_CODECS``:
``sharding_indexed``, ``bytes``, ``zstd``, ``blosc``, ``gzip``, ``crc32c``), so any v3
implementation (tensorstore, zarrs, ...) reads every array. ``delta-<compressor>`` specs add the
numcodecs ``Delta`` filter, which only zarr-python reads: older stores used it for the SDF and
stay readable; it is no longer a default (plain zstd-5 is smaller on the packaged recipes'
LiDAR SDFs, see docs/dataset-format.md).

For xarray and CF readers (``dimension_names``, ``array_attributes``, ``window_coordinates``):
every array carries zarr v3 ``dimension_names``, the SDF codes carry CF ``scale_factor`` /
``add_offset`` (so ``xarray.open_zarr(store, group="samples")`` decodes them to metres) and the
``samples`` group holds coordinate arrays ``x`` and ``y``: the canonical window's cell centres.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from autopath_data.config import check
from autopath_data.errors import ConfigError, DatasetError
from autopath_data.fields import FieldSpec

# codec names of the zarr v3 specification (core codecs and the sharding codec)
SPEC_CODECS = frozenset(
    {"bytes", "transpose", "blosc", "gzip", "zstd", "crc32c", "sharding_indexed"}
)


def make_filters(spec: str, dtype) -> list:
    """Array->array filters of a codec spec: ``delta-<compressor>`` delta-codes the flattened
    chunk first (numcodecs ``Delta``: outside the zarr v3 spec, read by zarr-python only)."""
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


@dataclass(frozen=True, kw_only=True)
class _StorageFields:
    """The storage settings: read-unit size, codecs per kind of array, points per stored path."""

    chunk_bytes: int = 1 << 20
    sdf_compressor: str = "zstd-5"
    float_compressor: str = "blosc-zstd-5-shuffle"
    int_compressor: str = "zstd-5"
    path_points: int = 64

    def storage(self) -> dict[str, Any]:
        """The storage settings as plain data (keyword arguments of either class)."""
        return {f.name: getattr(self, f.name) for f in fields(_StorageFields)}

    def compressor(self, codec: str) -> str:
        """The codec spec of a kind of array (``FieldSpec.codec``: sdf, float or int)."""
        return getattr(self, f"{codec}_compressor")


STORAGE_KEYS = tuple(f.name for f in fields(_StorageFields))
CODEC_KINDS = ("sdf", "float", "int")


@dataclass(frozen=True, kw_only=True)
class StorageConfig(_StorageFields):
    """Recipe table ``[storage]``: codecs and read-unit size (layout sizes come from the run)."""

    def __post_init__(self) -> None:
        check(self.chunk_bytes >= 1024, "storage.chunk_bytes", "must be >= 1024")
        check(self.path_points >= 2, "storage.path_points", "must be >= 2")
        for kind in CODEC_KINDS:
            try:
                make_compressors(self.compressor(kind))
            except DatasetError as e:
                raise ConfigError(f"storage.{kind}_compressor", str(e)) from None

    def layout_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``DatasetLayout``."""
        return self.storage()


@dataclass(frozen=True)
class DatasetLayout(_StorageFields):
    """Array sizes and storage parameters of a store.

    ``N = n_shards * samples_per_shard`` samples and ``P = n_shards * paths_per_shard`` paths;
    ``n_worlds`` worlds (``worlds_per_shard > 0``: shard s owns worlds
    ``[s * worlds_per_shard, (s + 1) * worlds_per_shard)`` and ``n_worlds`` defaults to
    ``n_shards * worlds_per_shard``). Chunks (the read unit) hold about ``chunk_bytes`` raw
    bytes and divide the shard (the write unit). The storage settings (``StorageConfig``'s
    fields) are keyword arguments.
    """

    n_shards: int  # work units: one shard of every samples/ and paths/ array each
    samples_per_shard: int  # pairs of one unit
    paths_per_shard: int
    n_worlds: int = 0  # rows of worlds/
    worlds_per_shard: int = 0  # > 0: shard s writes its own worlds
    action_dim: int = 12  # D = 2n
    sdf_shape: tuple[int, int] = (105, 105)  # canonical grid (Gy, Gx)
    # keys of the optional arrays the store holds (fields.optional_keys; a recipe setting)
    optional_fields: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        from autopath_data.fields import fields as schema_fields

        object.__setattr__(self, "optional_fields", tuple(self.optional_fields))
        schema_fields("samples", self.optional_fields)  # DatasetError naming an unknown key
        positive = ("n_shards", "samples_per_shard", "paths_per_shard", "path_points")
        for name in (*positive, "chunk_bytes"):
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

    def rows_per_shard(self, group: str) -> int:
        """Rows of one shard of a ``samples`` or ``paths`` array."""
        return self.samples_per_shard if group == "samples" else self.paths_per_shard

    def chunk_rows(self, rows_per_shard: int, row_bytes: int) -> int:
        """Largest divisor of the shard's rows whose chunk is <= chunk_bytes (at least 1)."""
        target = max(1, self.chunk_bytes // max(1, row_bytes))
        best = 1
        for d in range(1, rows_per_shard + 1):
            if rows_per_shard % d == 0 and d <= target:
                best = d
        return best

    def to_dict(self) -> dict[str, Any]:
        """The root metadata's ``layout``: sizes, storage settings, SDF chunk rows, codecs."""
        d = {k: v for k, v in asdict(self).items() if k not in STORAGE_KEYS}
        d["sdf_shape"] = list(self.sdf_shape)
        if self.optional_fields:  # absent when none: the metadata of before
            d["optional_fields"] = list(self.optional_fields)
        else:
            d.pop("optional_fields", None)
        d["path_points"] = self.path_points  # K: beside the other shape sizes
        d.update(self.storage())
        d["sdf_chunk_rows"] = self.chunk_rows(self.samples_per_shard, int(np.prod(self.sdf_shape)))
        d["codec"] = {kind: self.compressor(kind) for kind in CODEC_KINDS}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DatasetLayout:
        keys = cls.__dataclass_fields__
        tup = ("sdf_shape", "optional_fields")
        return cls(**{k: (tuple(v) if k in tup else v) for k, v in d.items() if k in keys})


# ------------------------------------------------------------------ xarray / CF names
# The dimension of each symbol of the field spec's shapes (``fields.layout_dims``) and of the
# world items' own sizes; a fixed size is named per field (default: ``xy``, a 2D point).
SYMBOL_DIMS = {
    "N": "sample",
    "P": "path",
    "W": "world",
    "D": "action_dim",
    "Gy": "y",
    "Gx": "x",
    "K": "point",
    "Kc": "circle",
    "Kb": "box",
    "V": "vertex",
    "M+1": "polygon_offset",
    "ny": "grid_y",
    "nx": "grid_x",
}
FIXED_DIMS = {
    "samples/pose": "pose_dim",
    "worlds/items/{i}/circles": "circle_param",
    "worlds/items/{i}/boxes": "box_param",
    "worlds/bounds": "bound",
    "worlds/grid_shape": "grid_axis",
}
# The names of the components along a fixed or action dimension (attribute ``components``).
COMPONENTS = {
    "pose_dim": ("x", "y", "yaw"),
    "xy": ("x", "y"),
    "circle_param": ("x", "y", "r"),
    "box_param": ("x", "y", "length", "width", "yaw"),
    "bound": ("xmin", "ymin", "xmax", "ymax"),
    "grid_axis": ("ny", "nx"),
}


def dimension_names(spec: FieldSpec) -> tuple[str, ...]:
    """zarr v3 ``dimension_names`` of a field: ``("sample", "y", "x")`` for ``samples/sdf``."""
    return tuple(
        SYMBOL_DIMS[d] if isinstance(d, str) else FIXED_DIMS.get(spec.key, "xy") for d in spec.shape
    )


def action_names(n: int) -> list[str]:
    """Per-dimension names of an action a_norm of n control points: r_1..r_n, theta_1..theta_n
    (the field spec's order)."""
    return [f"r_{i}" for i in range(1, n + 1)] + [f"theta_{i}" for i in range(1, n + 1)]


def component_names(spec: FieldSpec, action_dim: int) -> list[str] | None:
    """Names of the last axis's components (None: a scalar field or an unnamed axis)."""
    last = dimension_names(spec)[-1] if spec.shape[1:] else None
    if last == "action_dim":
        return action_names(action_dim // 2)
    return list(COMPONENTS[last]) if last in COMPONENTS else None


def array_attributes(spec: FieldSpec, canonical: dict[str, Any], action_dim: int) -> dict:
    """The attributes of a field's zarr array: the spec's units / frame / meaning, the names of
    its components, and for SDF codes the CF packing (``scale_factor`` = quantum, ``add_offset``
    = lo, ``units`` of the unpacked values: m) with the codec's valid range."""
    attrs: dict[str, Any] = dict(spec.attrs)
    names = component_names(spec, action_dim)
    if names is not None:
        attrs["components"] = names
    if spec.sdf_code:
        codec = canonical["sdf_codec"]
        top = int(round((codec["hi"] - codec["lo"]) / codec["quantum"]))
        attrs.update(
            {
                "units": "m",
                "long_name": "signed distance (canonical frame)",
                "scale_factor": float(codec["quantum"]),
                "add_offset": float(codec["lo"]),
                "valid_range": [0, top],
                "codes": "uint8 codes; metres = add_offset + scale_factor * code",
            }
        )
    return attrs


def window_coordinates(grid: dict[str, Any]) -> dict[str, np.ndarray]:
    """Cell-centre coordinates (m, float64) of the canonical window (``canonical.grid``:
    ``shape`` [rows (y), cols (x)], ``x`` / ``y`` cell-edge extents): ``{"x": [Gx], "y": [Gy]}``,
    centre ``x0 + (c + 0.5) * (x1 - x0) / Gx``."""
    gy, gx = (int(v) for v in grid["shape"])
    (x0, x1), (y0, y1) = grid["x"], grid["y"]
    return {
        "x": x0 + (np.arange(gx) + 0.5) * ((x1 - x0) / gx),
        "y": y0 + (np.arange(gy) + 0.5) * ((y1 - y0) / gy),
    }


COORDINATE_ATTRS = {
    "x": {"units": "m", "axis": "X", "long_name": "canonical x (towards the goal), cell centre"},
    "y": {"units": "m", "axis": "Y", "long_name": "canonical y (left of x), cell centre"},
}
