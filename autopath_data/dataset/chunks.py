"""Fast row reads of a sharded zarr v3 array: shard index + chunk bytes decoded directly.

zarr-python decodes our ``numcodecs.delta`` filter with ``np.cumsum`` on uint8 (~40 us per
105x105 SDF row, more than zstd itself); ``torch.cumsum(dtype=uint8)`` does the same wrapping
prefix sum ~8x faster. ``ChunkRowReader.open`` accepts only the layouts it can decode exactly
(``sharding_indexed`` over ``[numcodecs.delta?, bytes, zstd?, crc32c?]``, default chunk keys,
shards and chunks split along axis 0 only) and returns ``None`` otherwise, so callers fall back
to zarr. The store format is unchanged: this is a second reader of the same bytes, tested equal
to zarr.

Integrity: the shard index's crc32c is always verified, and each chunk's crc32c when the array
has that codec (stores written by this version); a mismatch raises ``DatasetError``. A missing
shard file or an empty index entry is decided by ``on_missing(shard, whole)`` when given (the
torch loader asks the dataset, which checks the shard's manifest SHA-256), else it raises when
``strict`` (default: arrays with the crc32c codec) and reads as the fill value otherwise (older
stores, as zarr does).
"""

from __future__ import annotations

import json
import os
import sys
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from autopath_data.dataset.store import Location
from autopath_data.errors import DatasetError

_EMPTY = np.uint64(2**64 - 1)
# Shard indices kept (16 bytes per chunk each: 320 B for a 1,000-row shard of 50-row chunks);
# random batches over a 10^6-pair store touch ~120 of its 1,000 shards each, so keep them all.
_INDEX_CACHE = 4096


def _crc32c(data: bytes) -> int | None:
    try:
        import google_crc32c
    except ImportError:  # zarr depends on one of the two
        try:
            import crc32c
        except ImportError:
            return None
        return int(crc32c.crc32c(data))
    return int(google_crc32c.value(data))


class ChunkRowReader:
    """Rows ``[start, stop)`` (or any rows) of one array, decoded chunk by chunk.

    Not thread-safe; open one per process (it holds no file handles between calls).
    """

    def __init__(
        self,
        loc: Location,
        path: str,
        meta: dict[str, Any],
        cfg: dict[str, Any],
        strict: bool | None = None,
        on_missing: Callable[[int, bool], bool] | None = None,
    ):
        self.loc, self.path = loc, path
        self.on_missing = on_missing
        self.shape = tuple(int(v) for v in meta["shape"])
        self.dtype = np.dtype(meta["data_type"])
        self.shard_rows = int(meta["chunk_grid"]["configuration"]["chunk_shape"][0])
        self.chunk_rows = int(cfg["chunk_shape"][0])
        self.chunks_per_shard = self.shard_rows // self.chunk_rows
        self.row_shape = self.shape[1:]
        self.row_items = int(np.prod(self.row_shape, dtype=np.int64))
        self.fill = meta.get("fill_value", 0)
        self.delta = False
        self.zstd = False
        self.crc = False  # chunks end with their crc32c (4 bytes, little endian)
        for c in cfg["codecs"]:
            if c["name"] == "numcodecs.delta":
                self.delta = True
            elif c["name"] == "zstd":
                self.zstd = True
            elif c["name"] == "crc32c":
                self.crc = True
        # strict: every chunk was written, so absence = damage (default: arrays with crc32c)
        self.strict = self.crc if strict is None else bool(strict)
        sep = meta["chunk_key_encoding"].get("configuration", {}).get("separator", "/")
        self._key_fmt = sep.join(["c", "{}"] + ["0"] * (len(self.shape) - 1))
        self.index_at_end = cfg.get("index_location", "end") == "end"
        self._index: OrderedDict[int, np.ndarray | None] = OrderedDict()
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._zstd = None
        if self.zstd:
            import numcodecs

            self._zstd = numcodecs.Zstd()

    # ------------------------------------------------------------ opening
    @classmethod
    def open(
        cls,
        loc: Location,
        path: str,
        strict: bool | None = None,
        on_missing: Callable[[int, bool], bool] | None = None,
    ) -> ChunkRowReader | None:
        """A reader for array ``path`` of the store, or None if its layout is not supported.
        ``strict`` (default: when the array has the crc32c codec): missing chunks raise;
        ``on_missing(shard, whole_file) -> bool``: whether an absence is legitimately fill."""
        raw = loc.get(f"{path}/zarr.json")
        if raw is None:
            return None
        try:
            meta = json.loads(raw)
            if meta.get("zarr_format") != 3 or meta.get("node_type") != "array":
                return None
            (sh,) = meta["codecs"]
            if sh["name"] != "sharding_indexed" or meta["chunk_key_encoding"]["name"] != "default":
                return None
            if meta["chunk_grid"]["name"] != "regular":
                return None
            cfg = sh["configuration"]
            shape = [int(v) for v in meta["shape"]]
            shard = [int(v) for v in meta["chunk_grid"]["configuration"]["chunk_shape"]]
            chunk = [int(v) for v in cfg["chunk_shape"]]
            dtype = np.dtype(meta["data_type"])
            if shard[1:] != shape[1:] or chunk[1:] != shape[1:] or shard[0] % chunk[0]:
                return None
            names = [c["name"] for c in cfg["codecs"]]
            if names and names[-1] == "crc32c":
                names = names[:-1]
            if names not in (["numcodecs.delta", "bytes", "zstd"], ["bytes", "zstd"], ["bytes"]):
                return None
            for c in cfg["codecs"]:
                conf = c.get("configuration") or {}
                if c["name"] == "numcodecs.delta":
                    if np.dtype(conf.get("dtype", dtype)) != dtype or conf.get("astype"):
                        return None
                    if dtype.kind not in "ui":
                        return None
                elif c["name"] == "bytes":
                    if dtype.itemsize > 1 and conf.get("endian", "little") != "little":
                        return None
            idx = [c["name"] for c in cfg.get("index_codecs", [])]
            if idx != ["bytes", "crc32c"] or meta.get("fill_value") is None:
                return None
            if dtype.itemsize > 1 and sys.byteorder != "little":
                return None
        except (ValueError, KeyError, TypeError):
            return None
        return cls(loc, path, meta, cfg, strict=strict, on_missing=on_missing)

    # ------------------------------------------------------------- bytes
    def _key(self, shard: int) -> str:
        return f"{self.path}/{self._key_fmt.format(shard)}"

    def _where(self, shard: int) -> str:
        return f"{self.loc.url}/{self._key(shard)} ({self.path}, shard {shard})"

    def _absent(self, shard: int, whole: bool, what: str) -> None:
        """A shard file (``whole``) or chunk is absent: read as fill value, or raise."""
        ok = self.on_missing(shard, whole) if self.on_missing is not None else not self.strict
        if not ok:
            raise DatasetError(f"{self._where(shard)}: {what}")

    def _read(self, key: str, start: int, stop: int) -> bytes | None:
        """Bytes [start, stop) of object ``key``; negative start reads a suffix."""
        if self.loc.remote:
            p = f"{self.loc.root}/{key}"
            try:
                if start < 0:
                    size = self.loc.fs.size(p)
                    return self.loc.fs.cat_file(p, start=max(0, size + start), end=size)
                return self.loc.fs.cat_file(p, start=start, end=stop)
            except (FileNotFoundError, KeyError):
                return None
        try:
            fd = os.open(os.path.join(self.loc.root, key), os.O_RDONLY)
        except FileNotFoundError:
            return None
        try:
            if start < 0:
                size = os.fstat(fd).st_size
                start, stop = max(0, size + start), size
            return os.pread(fd, stop - start, start)
        finally:
            os.close(fd)

    def shard_index(self, shard: int) -> np.ndarray | None:
        """(offset, nbytes) uint64 [chunks_per_shard, 2] of a shard; None if never written."""
        if shard in self._index:
            return self._index[shard]
        n = 16 * self.chunks_per_shard + 4
        key = self._key(shard)
        raw = self._read(key, -n, 0) if self.index_at_end else self._read(key, 0, n)
        if raw is None:
            self._absent(shard, True, "shard file missing")
            idx = None
        else:
            if len(raw) != n:
                raise DatasetError(f"{self._where(shard)}: shard index truncated")
            crc = _crc32c(raw[:-4])
            if crc is not None and crc != int.from_bytes(raw[-4:], "little"):
                raise DatasetError(f"{self._where(shard)}: shard index checksum mismatch")
            idx = np.frombuffer(raw[:-4], dtype="<u8").reshape(-1, 2)
        self._index[shard] = idx
        while len(self._index) > _INDEX_CACHE:
            self._index.popitem(last=False)
        return idx

    # ------------------------------------------------------------ decode
    def _decode_into(self, comp: bytes | memoryview, out: np.ndarray, key: str) -> None:
        """One chunk's encoded bytes -> ``out`` (contiguous, chunk_rows rows)."""
        flat = out.reshape(-1).view(np.uint8)
        if self.crc:
            crc = _crc32c(comp[:-4]) if len(comp) >= 4 else -1
            if crc is not None and crc != int.from_bytes(comp[-4:], "little"):
                raise DatasetError(f"{key}: chunk checksum (crc32c) mismatch")
            comp = comp[:-4]
        try:
            if self._zstd is not None:
                self._zstd.decode(comp, out=flat)
            else:
                if len(comp) != flat.nbytes:
                    raise ValueError("size mismatch")
                flat[:] = np.frombuffer(comp, dtype=np.uint8)
        except Exception as e:  # numcodecs raises RuntimeError/ValueError on bad frames
            raise DatasetError(f"{key}: cannot decode chunk: {e}") from e
        if self.delta:
            t = torch.from_numpy(out.reshape(-1))
            torch.cumsum(t, 0, dtype=t.dtype, out=t)

    def _chunks_into(self, shard: int, c0: int, c1: int, out: np.ndarray) -> None:
        """Decode chunks [c0, c1) of ``shard`` into ``out`` ([(c1-c0)*chunk_rows, ...])."""
        idx = self.shard_index(shard)
        key = self._key(shard)
        cr = self.chunk_rows
        if idx is None:
            out[...] = self.fill
            return
        ent = idx[c0:c1]
        present = ent[:, 0] != _EMPTY
        if not present.all():
            j = c0 + int(np.argmin(present))
            self._absent(shard, False, f"chunk {j} missing from the shard index")
        if not present.any():
            out[...] = self.fill
            return
        lo = int(ent[present, 0].min())
        hi = int((ent[present, 0] + ent[present, 1]).max())
        buf = self._read(key, lo, hi)
        if buf is None or len(buf) != hi - lo:
            raise DatasetError(f"{self._where(shard)}: shard truncated")
        mv = memoryview(buf)
        for j, (off, nb) in enumerate(ent):
            dst = out[j * cr : (j + 1) * cr]
            if off == _EMPTY:
                dst[...] = self.fill
            else:
                a = int(off) - lo
                self._decode_into(mv[a : a + int(nb)], dst, f"{self._where(shard)} chunk {c0 + j}")

    def read(self, start: int, stop: int, out: np.ndarray | None = None) -> np.ndarray:
        """Rows [start, stop) as an array [stop-start, *row_shape] (equal to zarr's ``a[s:e]``)."""
        n = self.shape[0]
        start, stop = max(0, int(start)), min(n, int(stop))
        stop = max(stop, start)
        if out is None:
            out = np.empty((stop - start, *self.row_shape), dtype=self.dtype)
        cr, spc = self.chunk_rows, self.chunks_per_shard
        g0, g1 = start // cr, -(-stop // cr)  # global chunk range
        g = g0
        while g < g1:
            shard, c0 = divmod(g, spc)
            c1 = min(spc, c0 + (g1 - g))
            r0, r1 = (shard * spc + c0) * cr, (shard * spc + c1) * cr
            full_lo, full_hi = max(r0, start), min(r1, stop)
            if full_lo == r0 and full_hi == r1 and r1 <= n:
                self._chunks_into(shard, c0, c1, out[r0 - start : r1 - start])
            else:  # partial first/last chunk, or the array's last (short) chunk
                tmp = np.empty(((c1 - c0) * cr, *self.row_shape), dtype=self.dtype)
                self._chunks_into(shard, c0, c1, tmp)
                out[full_lo - start : full_hi - start] = tmp[full_lo - r0 : full_hi - r0]
            g += c1 - c0
        return out

    def take(self, rows: np.ndarray, cache_chunks: int = 8) -> np.ndarray:
        """Rows at integer positions ``rows`` (any order, repeats allowed); each chunk touched
        is decoded once; the last ``cache_chunks`` decoded chunks are kept for the next call."""
        rows = np.asarray(rows, dtype=np.int64)
        n = self.shape[0]
        if len(rows) and (rows.min() < 0 or rows.max() >= n):
            raise IndexError(f"{self.path}: rows out of range [0, {n})")
        out = np.empty((len(rows), *self.row_shape), dtype=self.dtype)
        cr = self.chunk_rows
        ch = rows // cr
        for g in np.unique(ch):
            g = int(g)
            data = self._cache.get(g)
            if data is None:
                shard, c = divmod(g, self.chunks_per_shard)
                data = np.empty((cr, *self.row_shape), dtype=self.dtype)
                self._chunks_into(shard, c, c + 1, data)
                self._cache[g] = data
                while len(self._cache) > max(0, cache_chunks):
                    self._cache.popitem(last=False)
            else:
                self._cache.move_to_end(g)
            sel = np.nonzero(ch == g)[0]
            out[sel] = data[rows[sel] - g * cr]
        return out
