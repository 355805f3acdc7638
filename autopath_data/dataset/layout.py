"""How a store is laid out: array sizes (``DatasetLayout``), storage settings (``StorageConfig``,
the recipe table ``[storage]``) and the codecs they name.

The storage settings are one list of fields (``_StorageFields``) that both classes share: a
layout is the run's sizes plus the recipe's storage settings.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from autopath_data.config import check
from autopath_data.errors import ConfigError, DatasetError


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


@dataclass(frozen=True, kw_only=True)
class _StorageFields:
    """The storage settings: read-unit size, codecs per kind of array, points per stored path."""

    chunk_bytes: int = 1 << 20
    sdf_compressor: str = "delta-zstd-5"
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

    def __post_init__(self) -> None:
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
        d["path_points"] = self.path_points  # K: beside the other shape sizes
        d.update(self.storage())
        d["sdf_chunk_rows"] = self.chunk_rows(self.samples_per_shard, int(np.prod(self.sdf_shape)))
        d["codec"] = {kind: self.compressor(kind) for kind in CODEC_KINDS}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DatasetLayout:
        keys = cls.__dataclass_fields__
        return cls(**{k: (tuple(v) if k == "sdf_shape" else v) for k, v in d.items() if k in keys})
