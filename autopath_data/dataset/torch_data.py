"""Torch loading: a map-style ``AutoPathTorchDataset`` and a streaming ``AutoPathIterableDataset``.

Items are dicts of tensors: ``sdf`` float32 [1, Gy, Gx] (metres, decoded ``lo + quantum*code``
with the store's ``canonical.sdf_codec``), ``rho`` float32 [] (m), ``prev_action`` float32 [2n]
(zeros when ``stage1_zero_prev_action``, the paper's Stage I), ``action`` float32 [2n]
(a_norm), ``z`` = atanh(a_norm) float32 [2n], and int64 ``index``, ``path_index``,
``world_index``. Stores are opened lazily in the process that reads (each DataLoader worker).

Integrity (see ``AutoPathDataset``): only finalized stores open unless ``allow_incomplete``
(then only the shards with a valid manifest marker are read); every shard read is checked
(present, crc32c, index fields in range, floats finite) and a fault raises ``DatasetError``
naming the array and shard, in the worker and so in the training loop, never silently.
"""

from __future__ import annotations

import os
from collections import OrderedDict, deque
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from autopath_data.dataset.chunks import ChunkRowReader
from autopath_data.dataset.reader import AutoPathDataset, SampleSelection, open_dataset
from autopath_data.errors import DatasetError
from autopath_data.fields import LOADER_FIELDS, field_specs

# The samples/ fields the loaders read: the schema's "loader" role. The SDF (``sdf_code``
# role) is read chunk-aligned and decoded; the small fields are read a shard at a time.
READ_FIELDS = LOADER_FIELDS
SMALL_FIELDS = tuple(f for f in READ_FIELDS if not field_specs()[f"samples/{f}"].sdf_code)
_INDEX_FIELDS = tuple(f for f in SMALL_FIELDS if field_specs()[f"samples/{f}"].index)
# Optional loader fields (schema ``optional``), read from the stores that hold them.
_OPTIONAL_SMALL = tuple(
    s.name
    for s in field_specs().values()
    if s.group == "samples" and s.optional and s.loader and not s.sdf_code
)


def small_fields(ds: AutoPathDataset) -> tuple[str, ...]:
    """The small loader fields of a store: ``SMALL_FIELDS`` plus the optional ones it holds."""
    return (*SMALL_FIELDS, *(f for f in _OPTIONAL_SMALL if f in ds.samples.fields))


_EPS = 1e-6


def _nbytes(part: dict[str, np.ndarray]) -> int:
    return sum(v.nbytes for v in part.values())


def _source(
    source: Any, indices: Any, allow_incomplete: bool | None = None
) -> tuple[str, np.ndarray | None, bool]:
    """(url, indices, allow_incomplete); a dataset or selection passes on its own
    ``allow_incomplete`` unless one is given."""
    if isinstance(source, SampleSelection):
        indices = np.asarray(source) if indices is None else indices
        source = source.dataset
    if isinstance(source, AutoPathDataset):
        if allow_incomplete is None:
            allow_incomplete = source.allow_incomplete
        source = source.location.url
    if not isinstance(source, (str, os.PathLike)):
        raise DatasetError(
            f"expected a dataset path/URL, AutoPathDataset or selection, "
            f"got {type(source).__name__}"
        )
    idx = None if indices is None else np.asarray(indices, dtype=np.int64).reshape(-1)
    return str(source), idx, bool(allow_incomplete)


def distributed_rank(rank: int | None = None, world_size: int | None = None) -> tuple[int, int]:
    """(rank, world size): the given values, else ``torch.distributed``'s when its process
    group is initialised, else (0, 1)."""
    import torch.distributed as dist

    if (rank is None or world_size is None) and dist.is_available() and dist.is_initialized():
        rank = dist.get_rank() if rank is None else rank
        world_size = dist.get_world_size() if world_size is None else world_size
    rank, world_size = int(rank or 0), int(world_size or 1)
    if world_size < 1 or not 0 <= rank < world_size:
        raise DatasetError(f"rank {rank} / world_size {world_size}: need 0 <= rank < world_size")
    return rank, world_size


def _check_indices(ds: AutoPathDataset, idx: np.ndarray) -> None:
    """Selected rows must exist and lie in complete shards."""
    n = len(ds)
    if len(idx) and (idx.min() < 0 or idx.max() >= n):
        raise DatasetError(f"{ds.location.url}: indices out of range [0, {n})")
    if len(idx):
        ds.require_complete(np.unique(idx // ds.samples_per_shard), "selected rows")


def _empty(shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
    """A new tensor; inside a DataLoader worker it is allocated in shared memory (as torch's
    ``default_collate`` does), so sending the batch to the main process copies nothing."""
    if get_worker_info() is None:
        return torch.empty(shape, dtype=dtype)
    n = int(np.prod(shape)) * torch.empty(0, dtype=dtype).element_size()
    storage = torch.UntypedStorage._new_shared(n)
    return torch.empty(0, dtype=dtype).set_(storage, 0, shape)


def _sdf_codes(codes: np.ndarray) -> torch.Tensor:
    """uint8 codes [B, Gy, Gx] -> uint8 tensor [B, 1, Gy, Gx] (shared memory in a worker)."""
    out = _empty((codes.shape[0], 1, *codes.shape[1:]), torch.uint8)
    out[:, 0].numpy()[...] = codes
    return out


def decode_sdf_codes(
    codes: torch.Tensor, codec: dict[str, float], out: torch.Tensor | None = None
) -> torch.Tensor:
    """uint8 codes (any shape, any device) -> float32 metres ``lo + quantum * code``, one pass."""
    if out is None:
        if codes.device.type == "cpu":  # numpy reuses freed big blocks: no page faults
            out = torch.from_numpy(np.empty(tuple(codes.shape), dtype=np.float32))
        else:
            out = torch.empty(codes.shape, dtype=torch.float32, device=codes.device)
    lo = torch.tensor(float(codec["lo"]), dtype=torch.float32, device=codes.device)
    return torch.add(lo, codes, alpha=float(codec["quantum"]), out=out)


def decode_batch(batch: dict[str, torch.Tensor], codec: dict[str, float]) -> dict[str, Any]:
    """Replace a batch's ``sdf_code`` (uint8, from ``decode_in_worker=False``) by ``sdf``."""
    batch = {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in batch.items()}
    codes = batch.pop("sdf_code", None)
    if codes is not None:
        batch = {"sdf": decode_sdf_codes(codes, codec), **batch}
    return batch


def _identity(batch: Any) -> Any:
    return batch


def to_tensors(
    rows: dict[str, np.ndarray],
    codec: dict[str, float],
    zero_prev: bool,
    index: np.ndarray,
    decode: bool = True,
) -> dict[str, torch.Tensor]:
    """Batch dict of numpy rows (sdf uint8 [B, Gy, Gx]) -> batch dict of tensors; with
    ``decode=False`` the SDF stays uint8 codes under ``sdf_code`` (see ``decode_batch``).

    Every small field of ``SMALL_FIELDS`` as float32 (floats) or int64 (integers), in schema
    order, plus ``z = atanh(action)`` after ``action`` and the row ``index`` before the index
    fields; ``prev_action`` zeros when ``zero_prev``."""
    codes = rows["sdf"]
    if decode:
        out = {
            "sdf": decode_sdf_codes(
                torch.from_numpy(np.ascontiguousarray(codes)).unsqueeze(1),
                codec,
                out=_empty((codes.shape[0], 1, *codes.shape[1:]), torch.float32),
            )
        }
    else:
        out = {"sdf_code": _sdf_codes(codes)}
    row_index = torch.from_numpy(np.asarray(index, dtype=np.int64))
    for f in (*SMALL_FIELDS, *(f for f in _OPTIONAL_SMALL if f in rows)):
        if f in _INDEX_FIELDS:
            out.setdefault("index", row_index)
        kind = np.float32 if rows[f].dtype.kind == "f" else np.int64
        out[f] = torch.from_numpy(np.ascontiguousarray(rows[f], dtype=kind))
        if f == "action":
            out["z"] = torch.atanh(out[f].clamp(-1 + _EPS, 1 - _EPS))
    out.setdefault("index", row_index)
    if zero_prev:
        out["prev_action"] = torch.zeros_like(out["action"])
    return out


class _Lazy:
    """Opens the store on first use in each process (safe across fork/spawn).

    ``sdf`` reads go through ``ChunkRowReader`` (direct chunk decode, ~3x faster than zarr for
    the delta-coded SDF) when the array's layout allows, else through zarr.
    """

    def __init__(self, url: str, fast: bool = True, allow_incomplete: bool = False):
        self.url, self.fast, self.allow_incomplete = url, fast, bool(allow_incomplete)
        self.complete: list[int] | None = None  # verified in the parent: workers reuse it
        self._ds: AutoPathDataset | None = None
        self._sdf: ChunkRowReader | None = None
        self._pid = -1

    @property
    def ds(self) -> AutoPathDataset:
        if self._ds is None or self._pid != os.getpid():
            self._ds = open_dataset(self.url, allow_incomplete=self.allow_incomplete)
            if self.complete is not None:
                self._ds.set_completed_shards(self.complete)
            ds = self._ds
            self._sdf = (
                ChunkRowReader.open(
                    ds.location,
                    "samples/sdf",
                    on_missing=lambda s, whole: ds.absence_ok("samples/sdf", s, whole),
                )
                if self.fast
                else None
            )
            self._pid = os.getpid()
        return self._ds

    def _verify_sdf(self, shards) -> list[int]:
        """SDF rows are read only from complete shards whose sdf object exists."""
        ds = self.ds
        shards = [int(s) for s in shards]
        ds.require_complete(shards)
        for s in shards:
            ds.check_present("samples/sdf", s)
        return shards

    @property
    def sdf(self) -> ChunkRowReader | None:
        _ = self.ds
        return self._sdf

    def read_sdf(self, start: int, stop: int) -> np.ndarray:
        r, ds = self.sdf, self.ds
        sps = ds.samples_per_shard
        shards = self._verify_sdf(
            range(start // sps, (stop - 1) // sps + 1) if stop > start else []
        )
        if r is None:
            arr = ds.samples["sdf"]
            return ds._read("samples/sdf", shards, lambda: arr[start:stop])
        return r.read(start, stop)

    def take_sdf(self, rows: np.ndarray) -> np.ndarray:
        """Rows (any order); zarr fallback reads them sorted and unique."""
        r, ds = self.sdf, self.ds
        uniq, inv = np.unique(rows, return_inverse=True)
        shards = self._verify_sdf(np.unique(uniq // ds.samples_per_shard))
        if r is not None:
            return r.take(rows)
        arr = ds.samples["sdf"]
        return ds._read("samples/sdf", shards, lambda: arr.get_orthogonal_selection((uniq,)))[inv]

    def reset(self) -> None:
        self._ds, self._sdf, self._pid = None, None, -1

    def __getstate__(self):
        return {
            "url": self.url,
            "fast": self.fast,
            "allow_incomplete": self.allow_incomplete,
            "complete": self.complete,
            "_ds": None,
            "_sdf": None,
            "_pid": -1,
        }


class AutoPathTorchDataset(Dataset):
    """Map-style dataset over all samples, or over ``indices`` (e.g. from ``split_by_world``).

    ``__getitems__`` reads a whole batch at once (DataLoader calls it with each sampled batch):
    every SDF chunk touched is decoded once (the last ``cache_chunks`` are kept), the small
    fields are read a shard at a time and kept, least recently used first out, while they take
    at most ``cache_mb`` MiB (~110 KB per 1,000-pair shard: 256 MiB holds every shard of a
    2 x 10^6-pair store, so shuffled batches read each shard's small fields once per
    process), or the last ``cache_shards`` when that is given. It returns a list of
    item dicts, or one batch dict when ``batched=True`` (then pass ``collate_fn=lambda b: b``;
    ``returns_batches`` says which). Random access decodes ~one chunk per sample; for
    throughput use ``AutoPathIterableDataset``.

    ``allow_incomplete``: also open an unfinished store (default: inherited from an
    ``AutoPathDataset`` / selection source, else False); without ``indices`` the dataset then
    spans the rows of its completed shards only, and ``indices`` in other shards are refused.
    """

    def __init__(
        self,
        source: Any,
        indices: Any = None,
        stage1_zero_prev_action: bool = True,
        batched: bool = False,
        cache_shards: int | None = None,
        cache_mb: float = 256.0,
        fast_decode: bool = True,
        allow_incomplete: bool | None = None,
    ):
        url, self.indices, allow = _source(source, indices, allow_incomplete)
        self._lazy = _Lazy(url, fast=fast_decode, allow_incomplete=allow)
        ds = self._lazy.ds
        self.sps = ds.samples_per_shard
        self.cache_shards = None if cache_shards is None else max(1, int(cache_shards))
        self.cache_bytes = max(0, int(float(cache_mb) * 2**20))
        self._small: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()
        self._small_bytes = 0
        self._n = len(ds)
        self.codec = dict(ds.metadata["canonical"]["sdf_codec"])
        self.zero_prev = bool(stage1_zero_prev_action)
        self.returns_batches = bool(batched)
        done = ds.completed_shards()
        if self.indices is not None:
            _check_indices(ds, self.indices)
        elif len(done) < ds.n_shards:  # only the rows of complete shards
            self.indices = np.nonzero(ds._valid_rows())[0]
        self._lazy.complete = done
        self._lazy.reset()  # reopen in the reading process

    def __len__(self) -> int:
        return self._n if self.indices is None else len(self.indices)

    def _rows(self, idx: list[int]) -> tuple[dict[str, torch.Tensor], np.ndarray]:
        pos = np.asarray(idx, dtype=np.int64)
        if len(pos) and (pos.min() < -len(self) or pos.max() >= len(self)):
            raise IndexError(f"index out of range [0, {len(self)})")
        pos = pos % max(1, len(self))
        rows = pos if self.indices is None else self.indices[pos]
        rows_np = {"sdf": self._lazy.take_sdf(rows)}
        small: dict[str, np.ndarray] = {}
        shard = rows // self.sps
        for s in np.unique(shard):
            sel = np.nonzero(shard == s)[0]
            part = self._shard_fields(int(s))
            for f, v in part.items():
                if f not in small:
                    small[f] = np.empty((len(rows), *v.shape[1:]), dtype=v.dtype)
                small[f][sel] = v[rows[sel] - int(s) * self.sps]
        rows_np.update(small)
        return to_tensors(rows_np, self.codec, self.zero_prev, rows), rows

    def _shard_fields(self, shard: int) -> dict[str, np.ndarray]:
        """The small fields of one shard (one zarr read each), LRU-cached."""
        if self._lazy._pid != os.getpid():
            self._small.clear()
            self._small_bytes = 0
        part = self._small.get(shard)
        if part is None:
            part = self._lazy.ds.read_shard(shard, small_fields(self._lazy.ds))
            self._small[shard] = part
            self._small_bytes += _nbytes(part)
            while len(self._small) > 1 and self._over_budget():
                self._small_bytes -= _nbytes(self._small.popitem(last=False)[1])
        else:
            self._small.move_to_end(shard)
        return part

    def _over_budget(self) -> bool:
        if self.cache_shards is not None:
            return len(self._small) > self.cache_shards
        return self._small_bytes > self.cache_bytes

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_small"], d["_small_bytes"] = OrderedDict(), 0
        return d

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        batch, _ = self._rows([int(i)])
        return {k: v[0] for k, v in batch.items()}

    def __getitems__(self, idx: list[int]):
        batch, _ = self._rows(list(idx))
        if self.returns_batches:
            return batch
        return [{k: v[j] for k, v in batch.items()} for j in range(len(idx))]


class _Pool:
    """Fixed-capacity shuffle buffer of rows; ``take(k)`` removes k uniformly random rows."""

    def __init__(self, capacity: int, rng: np.random.Generator):
        self.cap, self.rng = capacity, rng
        self.data: dict[str, np.ndarray] | None = None
        self.free = np.arange(capacity - 1, -1, -1, dtype=np.int64)
        self.nfree = capacity
        self.occ = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.occ)

    def add(self, block: dict[str, np.ndarray]) -> None:
        b = len(next(iter(block.values())))
        if self.data is None:
            self.data = {k: np.empty((self.cap, *v.shape[1:]), v.dtype) for k, v in block.items()}
        slots = self.free[self.nfree - b : self.nfree].copy()
        self.nfree -= b
        for k, v in block.items():
            self.data[k][slots] = v
        self.occ = np.concatenate([self.occ, slots])

    def take(self, k: int) -> dict[str, np.ndarray]:
        p = (
            self.rng.choice(len(self.occ), size=k, replace=False)
            if k < len(self.occ)
            else self.rng.permutation(len(self.occ))
        )
        s = self.occ[p]
        out = {key: v[s] for key, v in self.data.items()}
        keep = np.ones(len(self.occ), dtype=bool)
        keep[p] = False
        self.occ = self.occ[keep]
        self.free[self.nfree : self.nfree + len(s)] = s
        self.nfree += len(s)
        return out


class AutoPathIterableDataset(IterableDataset):
    """Streaming loader: shard-aware block shuffling plus a shuffle buffer.

    Per epoch (``set_epoch``), the complete shards are permuted with ``(seed, epoch)``; each
    consumer (DataLoader worker x ``world_size`` ranks) takes every C-th shard of the first
    ``C * (S // C)`` and every C-th block of the others, and reads its blocks in a permuted
    order through a buffer of ``buffer_size`` rows. Each sample is yielded exactly once per
    epoch over all consumers (with ``equal_ranks``, the default over several ranks, some are
    repeated so that every rank yields as many: see ``quotas``); the order depends only on
    (seed, epoch, consumers). ``rank`` / ``world_size``: by default ``torch.distributed``'s
    when it is initialised. ``state_dict`` / ``load_state_dict``: resume mid-epoch.
    ``batch_size``: yield batch dicts of that many rows (use ``DataLoader(batch_size=None)``,
    the fast path: no per-sample Python work), or ``None`` for single items. Blocks are
    ``block_rows`` rows, a multiple of the SDF chunk, so each chunk is decoded exactly once.
    ``allow_incomplete``: also open an unfinished store (only completed shards are read;
    default: inherited from an ``AutoPathDataset`` / selection source, else False).
    """

    def __init__(
        self,
        source: Any,
        batch_size: int | None = 256,
        seed: int = 0,
        shuffle: bool = True,
        buffer_size: int = 8192,
        block_rows: int | None = None,
        drop_last: bool = False,
        stage1_zero_prev_action: bool = True,
        indices: Any = None,
        rank: int | None = None,
        world_size: int | None = None,
        epoch: int = 0,
        fast_decode: bool = True,
        decode_in_worker: bool = True,
        allow_incomplete: bool | None = None,
        equal_ranks: bool = True,
    ):
        url, idx, allow = _source(source, indices, allow_incomplete)
        self.decode_in_worker = bool(decode_in_worker)
        self._lazy = _Lazy(url, fast=fast_decode, allow_incomplete=allow)
        ds = self._lazy.ds
        self.n = len(ds)
        self.codec = dict(ds.metadata["canonical"]["sdf_codec"])
        self.sps = ds.samples_per_shard  # sizes from the arrays, not from metadata counts
        crow = self.chunk_rows = ds.sdf_chunk_rows
        if block_rows is None:
            # Chunk-aligned blocks. Direct chunk decode has little per-call cost, so ~1k-row
            # blocks (finer shuffling); through zarr, few large reads amortise its overhead.
            target = 1024 if self._lazy.sdf is not None else 8192
            block_rows = max(crow, (target // crow) * crow)
        self.block_rows = int(min(max(1, block_rows), self.sps))
        self.shards = ds.completed_shards()
        self.mask = None
        if idx is not None:
            _check_indices(ds, idx)
            self.mask = np.zeros(self.n, dtype=bool)
            self.mask[idx] = True
        self._lazy.complete = self.shards
        self._lazy.reset()
        if batch_size is not None and batch_size < 1:
            raise DatasetError(f"batch_size must be >= 1 or None, got {batch_size}")
        self.batch_size, self.seed, self.shuffle = batch_size, int(seed), bool(shuffle)
        self.buffer_size, self.drop_last = max(1, int(buffer_size)), bool(drop_last)
        self.zero_prev = bool(stage1_zero_prev_action)
        self.rank, self.world_size = distributed_rank(rank, world_size)
        self.epoch = int(epoch)
        self.equal_ranks = bool(equal_ranks) and self.world_size > 1
        self.resume_batches = 0  # batches of this epoch already consumed (load_state_dict)
        self.tag_worker = False  # batches carry their worker id (AutoPathLoader's resume)
        self._consumed = 0  # batches yielded in this process this epoch (num_workers=0)

    def set_epoch(self, epoch: int) -> None:
        if int(epoch) != self.epoch:  # a new epoch starts from its first batch
            self._consumed = self.resume_batches = 0
        self.epoch = int(epoch)

    def state_dict(self) -> dict[str, int]:
        """Where this rank's iteration stands: ``epoch`` and the ``batches`` of it consumed.
        Counted here when the dataset is iterated in this process (``num_workers=0``);
        ``AutoPathLoader.state_dict`` counts them over its workers."""
        return {
            "epoch": self.epoch,
            "seed": self.seed,
            "batches": self.resume_batches + self._consumed,
        }

    def load_state_dict(self, state: dict[str, int]) -> None:
        """Resume mid-epoch: the next iteration of ``state["epoch"]`` skips the first
        ``state["batches"]`` batches of this rank (the same batches in the same order as
        the interrupted run, which had the same seed, ranks and workers; the skipped part is
        read again, not yielded)."""
        if int(state.get("seed", self.seed)) != self.seed:
            raise DatasetError(f"state_dict: seed {state['seed']} != this loader's {self.seed}")
        self.epoch = int(state["epoch"])
        self.resume_batches = max(0, int(state.get("batches", 0)))
        self._consumed = 0

    def __len__(self) -> int:
        """Samples per epoch over all consumers (complete shards, selection applied)."""
        if self.mask is None:
            return len(self.shards) * self.sps
        return int(sum(self.mask[s * self.sps : (s + 1) * self.sps].sum() for s in self.shards))

    def _blocks(self, consumer: int, consumers: int) -> list[tuple[int, int, int]]:
        rng = np.random.default_rng([self.seed, self.epoch])
        shards = list(rng.permutation(self.shards)) if self.shuffle else list(self.shards)

        def blocks_of(s: int, size: int = self.block_rows) -> list[tuple[int, int, int]]:
            b = [(s, a, min(a + size, self.sps)) for a in range(0, self.sps, size)]
            if self.shuffle:
                order = np.random.default_rng([self.seed, self.epoch, int(s)]).permutation(len(b))
                b = [b[i] for i in order]
            return b

        # whole shards while every consumer gets one; the rest dealt out a chunk at a time,
        # the ranks in turn first (slot), so that the ranks' counts differ by one chunk at most
        rank, wid = divmod(consumer, max(1, consumers // self.world_size))
        slot = wid * self.world_size + rank
        whole = (len(shards) // consumers) * consumers
        rest = [blk for s in shards[whole:] for blk in blocks_of(s, self.chunk_rows)]
        mine = [blk for s in shards[:whole][slot::consumers] for blk in blocks_of(s)]
        return mine + rest[slot::consumers]

    def _read(
        self, ds: AutoPathDataset, cache: dict, shard: int, a: int, b: int
    ) -> dict[str, np.ndarray]:
        if cache.get("shard") != shard:  # small fields: one verified read per shard
            cache.clear()
            cache.update(ds.read_shard(shard, small_fields(ds)))
            cache["shard"] = shard
        s0 = shard * self.sps
        rows = {"sdf": self._lazy.read_sdf(s0 + a, s0 + b)}
        for f in small_fields(ds):
            rows[f] = cache[f][a:b]
        rows["index"] = np.arange(s0 + a, s0 + b, dtype=np.int64)
        if self.mask is not None:
            keep = self.mask[s0 + a : s0 + b]
            rows = {k: v[keep] for k, v in rows.items()}
        return rows

    def _emit(self, rows: dict[str, np.ndarray], worker: int | None = None):
        t = to_tensors(rows, self.codec, self.zero_prev, rows["index"], self.decode_in_worker)
        if worker is not None:
            t["worker"] = torch.tensor(worker)
        if self.batch_size is not None:
            if not self.decode_in_worker:  # small fields travel pickled, not as shm tensors
                t = {k: (v if k == "sdf_code" else v.numpy()) for k, v in t.items()}
            yield t
        else:
            for j in range(len(t["index"])):
                yield {k: v[j] for k, v in t.items()}

    def _count(self, consumer: int, consumers: int) -> int:
        """Samples consumer ``consumer`` reads in this epoch (before equalising)."""
        if self.mask is None:
            return sum(b - a for _, a, b in self._blocks(consumer, consumers))
        m = self.mask
        return int(sum(m[s * self.sps + a : s * self.sps + b].sum() for s, a, b in
                       self._blocks(consumer, consumers)))  # fmt: skip

    def quotas(self, num_workers: int = 1) -> list[int]:
        """Samples each DataLoader worker of this rank yields this epoch. With
        ``equal_ranks`` (and ``world_size > 1``) every rank yields as many samples as the
        largest rank reads (``ceil(len / world_size)`` without a selection: shards are dealt
        whole while each rank gets one, their blocks after that), the others repeating some of
        their own as ``DistributedSampler`` pads: every sample at least once, no rank waiting
        for another at the epoch's end."""
        nw = max(1, int(num_workers))
        consumers = nw * self.world_size
        counts = [self._count(c, consumers) for c in range(consumers)]
        own = counts[self.rank * nw : (self.rank + 1) * nw]
        if not self.equal_ranks:
            return own
        target = max(sum(counts[r * nw : (r + 1) * nw]) for r in range(self.world_size))
        have = sum(own)
        if have == 0:
            raise DatasetError(
                f"rank {self.rank} of {self.world_size} has no samples (fewer blocks than ranks x "
                "workers): use fewer ranks or workers, or smaller block_rows"
            )
        q = [target * n // have for n in own]
        for w in [w for w in range(nw) if own[w]][: target - sum(q)]:
            q[w] += 1
        return q

    def worker_order(self, num_workers: int = 1) -> list[int]:
        """The worker of each batch of this rank's epoch, in the order a DataLoader yields
        them: it takes one batch from each worker in turn, an exhausted worker dropping out."""
        k = self.batch_size or 1
        left = [(-(-q // k) if not self.drop_last else q // k) for q in self.quotas(num_workers)]
        order: list[int] = []
        while any(left):
            for w in range(len(left)):
                if left[w]:
                    left[w] -= 1
                    order.append(w)
        return order

    def _skip(self, wid: int, nw: int) -> int:
        """Batches worker ``wid`` skips to resume after ``resume_batches`` of this rank."""
        if not self.resume_batches:
            return 0
        return self.worker_order(nw)[: self.resume_batches].count(wid)

    def _rows(self, ds, consumer: int, consumers: int, pad: int = 0):
        """The consumer's rows in their final order (row dicts of any length); ``pad`` > 0:
        the pad-th extra pass, shuffled with its own seed."""
        cache: dict = {}
        blocks = self._blocks(consumer, consumers)
        k = self.batch_size or 1
        if not self.shuffle:
            for blk in blocks:
                yield self._read(ds, cache, *blk)
            return
        pool = _Pool(
            self.buffer_size + self.block_rows,
            np.random.default_rng([self.seed, self.epoch, consumer, 1, *([pad] if pad else [])]),
        )
        for blk in blocks:
            rows = self._read(ds, cache, *blk)
            if len(rows["index"]):
                pool.add(rows)
            while len(pool) >= max(self.buffer_size, k):
                yield pool.take(k)
        while len(pool):
            yield pool.take(min(k, len(pool)))

    def __iter__(self):
        info = get_worker_info()
        wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
        consumers = nw * self.world_size
        consumer = self.rank * nw + wid
        ds = self._lazy.ds
        quotas = self.quotas(nw)
        rows = self._rows(ds, consumer, consumers)
        if self.equal_ranks:  # pad with a second, differently shuffled pass over its rows
            rows = _first(rows, quotas[wid], lambda p: self._rows(ds, consumer, consumers, p))
        skip = self._skip(wid, nw)
        for j, batch in enumerate(_batches(rows, self.batch_size or 1, self.drop_last)):
            if j < skip:
                continue
            # AutoPathLoader puts resumed batches back in order by their worker
            yield from self._emit(batch, wid if self.tag_worker else None)
            if info is None:
                self._consumed += 1


def _first(rows, quota: int, again):
    """The first ``quota`` rows of the stream ``rows``, continued by ``again(1)``,
    ``again(2)``, ... while it is too short."""
    n, p = 0, 0
    while True:
        for r in rows:
            m = len(r["index"])
            if n + m >= quota:
                if quota > n:
                    yield {q: v[: quota - n] for q, v in r.items()}
                return
            n += m
            yield r
        p += 1
        rows = again(p)


def _batches(rows, k: int, drop_last: bool):
    """Row dicts re-cut into batches of exactly ``k`` rows (the last shorter unless
    ``drop_last``)."""
    carry = None
    for r in rows:
        if carry is None and len(r["index"]) == k:
            yield r
            continue
        carry = r if carry is None else {q: np.concatenate([carry[q], r[q]]) for q in r}
        while len(carry["index"]) >= k:
            yield {q: v[:k] for q, v in carry.items()}
            carry = {q: v[k:] for q, v in carry.items()}
        if not len(carry["index"]):
            carry = None
    if carry is not None and len(carry["index"]) and not drop_last:
        yield carry


class AutoPathLoader:
    """The recommended fast loader: ``DataLoader(dataset, batch_size=None, num_workers=...)``
    over an ``AutoPathIterableDataset`` whose workers ship uint8 SDF codes (4x fewer bytes
    through shared memory); the main process decodes them to float32 metres (``sdf``) in one
    pass, or, with ``device``, moves the codes there first and decodes on that device.
    Iterating yields the same batch dicts as the dataset itself; ``set_epoch`` forwards (workers
    are not persistent by default, so each epoch's workers see the new epoch).
    """

    def __init__(
        self,
        dataset: AutoPathIterableDataset,
        num_workers: int = 2,
        prefetch_factor: int = 4,
        persistent_workers: bool = False,
        device: str | torch.device | None = None,
        **dataloader_kwargs: Any,
    ):
        from torch.utils.data import DataLoader

        if not isinstance(dataset, AutoPathIterableDataset) or dataset.batch_size is None:
            raise DatasetError("AutoPathLoader needs an AutoPathIterableDataset with batch_size")
        dataset.decode_in_worker = False
        self.dataset, self.device = dataset, device
        self._consumed = 0  # batches yielded this epoch (``state_dict``)
        self.dataloader = DataLoader(
            dataset,
            batch_size=None,
            num_workers=num_workers,
            prefetch_factor=prefetch_factor if num_workers else None,
            persistent_workers=persistent_workers and num_workers > 0,
            collate_fn=_identity,  # default_convert would turn the numpy fields into shm tensors
            **dataloader_kwargs,
        )

    def set_epoch(self, epoch: int) -> None:
        if int(epoch) != self.dataset.epoch:
            self._consumed = 0
        self.dataset.set_epoch(epoch)

    def state_dict(self) -> dict[str, int]:
        """``epoch``, ``seed`` and the ``batches`` of the epoch this rank has consumed: save it
        with the model; ``load_state_dict`` resumes there (same seed, ranks and workers)."""
        done = self.dataset.resume_batches + self._consumed
        return {"epoch": self.dataset.epoch, "seed": self.dataset.seed, "batches": done}

    def load_state_dict(self, state: dict[str, int]) -> None:
        if self.dataloader.persistent_workers and int(state.get("batches", 0)):
            raise DatasetError("resuming mid-epoch needs persistent_workers=False")
        self.dataset.load_state_dict(state)
        self._consumed = 0

    def _in_order(self, it):
        """The batches of ``it`` in the order of the epoch run without a stop: after a resume
        the DataLoader starts again at worker 0, so each worker's batches are queued and
        yielded in the epoch's worker order (``worker_order``)."""
        nw = max(1, self.dataloader.num_workers)
        order = deque(self.dataset.worker_order(nw)[self.dataset.resume_batches :])
        queues: dict[int, deque] = {w: deque() for w in range(nw)}
        for b in it:
            queues[int(b.pop("worker"))].append(b)
            while order and queues[order[0]]:
                yield queues[order.popleft()].popleft()
        for w in [*order, *range(nw)]:  # left only if the counts were not the expected ones
            while queues[w]:
                yield queues[w].popleft()

    def __iter__(self):
        codec = self.dataset.codec
        self.dataset.tag_worker = True
        it = iter(self.dataloader)  # the workers get the dataset (and its resume point) now
        done = False
        try:
            for b in self._in_order(it):
                b = {
                    k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in b.items()
                }
                if self.device is not None:
                    b = {k: v.to(self.device, non_blocking=True) for k, v in b.items()}
                self._consumed += 1
                yield decode_batch(b, codec)
            done = True
        finally:
            # on an error (e.g. a DatasetError re-raised from a worker) or an early stop, stop
            # the workers now: the traceback would otherwise keep them alive until it dies
            shutdown = getattr(it, "_shutdown_workers", None)
            if not done and shutdown is not None and not self.dataloader.persistent_workers:
                shutdown()
            del it
