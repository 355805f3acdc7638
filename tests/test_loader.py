"""Torch loaders: decoding, Stage I zero previous action, deterministic epochs, worker coverage."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr
from fixtures import synthetic_shard, synthetic_worlds, write_synthetic_dataset, writer_metadata
from torch.utils.data import DataLoader

from autopath_data.dataset import DatasetLayout, DatasetWriter, open_dataset
from autopath_data.dataset.chunks import ChunkRowReader
from autopath_data.dataset.reader import AutoPathDataset
from autopath_data.dataset.store import Location
from autopath_data.dataset.torch_data import (
    AutoPathIterableDataset,
    AutoPathLoader,
    AutoPathTorchDataset,
)
from autopath_data.errors import DatasetError


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    p = str(tmp_path_factory.mktemp("ld") / "ds.zarr")
    write_synthetic_dataset(
        p, n_shards=4, samples_per_shard=96, paths_per_shard=6, chunk_bytes=32 * 11025
    )
    return p


def test_map_style_items_are_decoded(store):
    ds = open_dataset(store)
    td = AutoPathTorchDataset(store)
    item = td[7]
    assert item["sdf"].shape == (1, 105, 105) and item["sdf"].dtype == torch.float32
    ref = -0.5 + 0.01 * ds[7]["sdf"].astype(np.float64)
    np.testing.assert_allclose(item["sdf"][0].numpy(), ref, atol=1e-5)
    assert torch.equal(item["prev_action"], torch.zeros(12))
    np.testing.assert_allclose(item["action"].numpy(), ds[7]["action"])
    np.testing.assert_allclose(torch.tanh(item["z"]).numpy(), ds[7]["action"], atol=1e-6)
    full = AutoPathTorchDataset(store, stage1_zero_prev_action=False)[7]
    np.testing.assert_allclose(full["prev_action"].numpy(), ds[7]["prev_action"])
    tr, va = ds.split_by_world(0.25, seed=1)
    sub = AutoPathTorchDataset(va)
    assert len(sub) == len(va)
    batch = next(iter(DataLoader(sub, batch_size=16, num_workers=0)))
    np.testing.assert_array_equal(batch["index"].numpy(), va[:16])
    assert set(batch["world_index"].tolist()) <= set(ds[:]["world_index"][va].tolist())
    b = AutoPathTorchDataset(store, batched=True).__getitems__([5, 300, 2])
    assert b["sdf"].shape == (3, 1, 105, 105) and b["index"].tolist() == [5, 300, 2]


def _order(store, epoch, workers, **kw):
    it = AutoPathIterableDataset(store, batch_size=32, seed=11, buffer_size=64, **kw)
    it.set_epoch(epoch)
    dl = DataLoader(it, batch_size=None, num_workers=workers)
    return torch.cat([b["index"] for b in dl]).numpy()


def test_iterable_is_deterministic_and_covers_each_sample_once(store):
    a0 = _order(store, 0, 2)
    assert sorted(a0.tolist()) == list(range(384))
    np.testing.assert_array_equal(a0, _order(store, 0, 2))
    a1 = _order(store, 1, 2)
    assert sorted(a1.tolist()) == list(range(384)) and not np.array_equal(a0, a1)
    single = _order(store, 0, 0)
    assert sorted(single.tolist()) == list(range(384))
    assert not np.array_equal(single, np.arange(384))  # shuffled


def test_iterable_rows_match_store_and_respect_selection(store):
    ds = open_dataset(store)
    tr, va = ds.split_by_world(0.25, seed=2)
    it = AutoPathIterableDataset(tr, batch_size=None, seed=0, buffer_size=50)
    items = list(it)
    assert sorted(int(x["index"]) for x in items) == tr.tolist() and len(it) == len(tr)
    x = items[3]
    i = int(x["index"])
    np.testing.assert_allclose(
        x["sdf"][0].numpy(), -0.5 + 0.01 * ds[i]["sdf"].astype(np.float64), atol=1e-5
    )
    np.testing.assert_allclose(float(x["rho"]), float(ds[i]["rho"]))
    seq = AutoPathIterableDataset(store, batch_size=100, shuffle=False)
    idx = torch.cat([b["index"] for b in seq]).numpy()
    np.testing.assert_array_equal(idx, np.arange(384))
    ranks = [_order(store, 0, 0, rank=r, world_size=2) for r in (0, 1)]
    assert not set(ranks[0]) & set(ranks[1]) and len(ranks[0]) + len(ranks[1]) == 384


def _zarr_sdf(store):
    return zarr.open_array(f"{store}/samples/sdf", mode="r")


def test_chunk_reader_equals_zarr_decode(store):
    ref = _zarr_sdf(store)
    r = ChunkRowReader.open(Location(store), "samples/sdf")
    assert r is not None and r.zstd and r.chunk_rows == 32 and r.chunks_per_shard == 3
    assert not r.delta  # the default SDF codec: zstd only (zarr v3 spec codecs)
    assert r.crc and r.strict  # this writer appends crc32c to every chunk
    for a, b in [(0, 384), (0, 96), (5, 7), (31, 33), (90, 200), (383, 384), (380, 999)]:
        np.testing.assert_array_equal(r.read(a, b), ref[a:b])
    rows = np.array([300, 5, 5, 95, 96, 0, 383, 200])
    np.testing.assert_array_equal(r.take(rows), ref.get_orthogonal_selection((rows,)))
    np.testing.assert_array_equal(r.take(rows[::-1]), ref.get_orthogonal_selection((rows[::-1],)))
    assert ChunkRowReader.open(Location(store), "samples/rho") is None  # blosc: zarr fallback


def test_chunk_reader_other_layouts_and_faults(tmp_path, store):
    plain = str(tmp_path / "plain.zarr")
    write_synthetic_dataset(
        plain,
        n_shards=2,
        samples_per_shard=64,
        paths_per_shard=4,
        chunk_bytes=16 * 11025,
        sdf_compressor="delta-zstd-5",  # the older stores' numcodecs delta filter
    )
    r = ChunkRowReader.open(Location(plain), "samples/sdf")
    assert r is not None and r.delta
    np.testing.assert_array_equal(r.read(3, 120), _zarr_sdf(plain)[3:120])
    broken = str(tmp_path / "broken.zarr")
    shutil.copytree(store, broken)
    Path(broken, "samples/sdf/c/1/0/0").unlink()
    with pytest.raises(DatasetError, match=r"samples/sdf, shard 1\): shard file missing"):
        ChunkRowReader.open(Location(broken), "samples/sdf").read(90, 200)
    r = ChunkRowReader.open(Location(broken), "samples/sdf", strict=False)  # zarr's semantics
    np.testing.assert_array_equal(r.read(90, 200), _zarr_sdf(broken)[90:200])
    assert not r.read(96, 192).any()
    f = Path(broken, "samples/sdf/c/2/0/0")
    raw = bytearray(f.read_bytes())
    raw[10:200] = bytes(190)  # clobber the first chunk's zstd frame
    f.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match="c/2/0/0"):
        ChunkRowReader.open(Location(broken), "samples/sdf").read(192, 200)


def _batches(dl):
    out = {}
    for b in dl:
        for k, v in b.items():
            out.setdefault(k, []).append(v)
    return {k: torch.cat(v) for k, v in out.items()}


def test_fast_loader_equals_dataloader_and_zarr_path(store):
    def it(**kw):
        return AutoPathIterableDataset(store, batch_size=40, seed=3, buffer_size=80, **kw)

    plain = _batches(DataLoader(it(), batch_size=None, num_workers=2))
    slow = _batches(DataLoader(it(fast_decode=False), batch_size=None, num_workers=0))
    ds = it()
    ds.set_epoch(0)
    fast = _batches(AutoPathLoader(ds, num_workers=2))
    assert set(fast) == set(plain) and "sdf_code" not in fast
    assert sorted(fast["index"].tolist()) == list(range(384))
    for k in plain:
        assert torch.equal(fast[k], plain[k]), k
    # zarr fallback, one consumer: same rows per index, same decoded values
    o_s, o_f = torch.argsort(slow["index"]), torch.argsort(fast["index"])
    assert torch.equal(slow["sdf"][o_s], fast["sdf"][o_f])
    assert fast["sdf"].dtype == torch.float32 and fast["sdf"].shape[1:] == (1, 105, 105)
    ref = -0.5 + 0.01 * _zarr_sdf(store)[:].astype(np.float64)
    np.testing.assert_allclose(fast["sdf"][o_f][:, 0].numpy(), ref, atol=1e-5)
    ds.set_epoch(1)
    e1 = _batches(AutoPathLoader(ds, num_workers=2))["index"]
    assert not torch.equal(e1, fast["index"]) and sorted(e1.tolist()) == list(range(384))


def test_map_style_getitems_fast_equals_zarr(store):
    idx = [383, 0, 17, 17, 200, 95, 96]
    a = AutoPathTorchDataset(store, batched=True, cache_shards=1).__getitems__(idx)
    b = AutoPathTorchDataset(store, batched=True, fast_decode=False).__getitems__(idx)
    assert a["index"].tolist() == idx
    for k in a:
        assert torch.equal(a[k], b[k]), k
    dl = DataLoader(AutoPathTorchDataset(store), batch_size=64, shuffle=True, num_workers=2)
    got = torch.cat([x["index"] for x in dl])
    assert sorted(got.tolist()) == list(range(384))


def test_map_style_small_field_cache_keeps_shards_within_its_budget(store, monkeypatch):
    # Shuffled batches over a store of many shards thrashed a 16-shard cache (a 10^6-pair store
    # trained at a quarter of the model's speed); the cache is now sized in bytes.
    calls = []
    read = AutoPathDataset.read_shard

    def counting(self, shard, fields):
        calls.append(shard)
        return read(self, shard, fields)

    monkeypatch.setattr(AutoPathDataset, "read_shard", counting)
    idx = [0, 100, 200, 300, 5, 105, 205, 305]  # rows of shards 0-3, twice each
    ref = AutoPathTorchDataset(store, batched=True, fast_decode=False).__getitems__(idx)
    for kw, reads, kept in [
        ({}, 4, 4),  # 256 MiB: every shard stays
        ({"cache_mb": 0}, 4, 1),  # the shard being read always stays
        ({"cache_shards": 2}, 4, 2),
    ]:
        calls.clear()
        d = AutoPathTorchDataset(store, batched=True, **kw)
        got = d.__getitems__(idx)
        got2 = d.__getitems__(idx)
        assert len(d._small) == kept, kw
        per_shard = d._small_bytes / kept
        assert per_shard == 96 * (4 + 48 + 48 + 8 + 4), kw  # rho, prev_action, action, 2 indices
        assert len(calls) == reads + (0 if kept == 4 else 4), kw
        for k in ref:
            assert torch.equal(got[k], ref[k]) and torch.equal(got2[k], ref[k]), (kw, k)


def test_chunk_reader_over_fsspec_url(store):
    import fsspec

    fs = fsspec.filesystem("memory")
    fs.put(store, "/ld-fast.zarr", recursive=True)
    try:
        r = ChunkRowReader.open(Location("memory://ld-fast.zarr"), "samples/sdf")
        assert r is not None
        np.testing.assert_array_equal(r.read(40, 230), _zarr_sdf(store)[40:230])
    finally:
        fs.rm("/ld-fast.zarr", recursive=True)


# ------------------------------------------------------------------ integrity (issue 12)
def _copy(store, tmp_path, name="bad.zarr") -> str:
    dst = str(tmp_path / name)
    shutil.copytree(store, dst)
    return dst


def _chunk_span(shard_file: Path, chunks_per_shard: int, j: int) -> tuple[int, int]:
    """(offset, nbytes) of chunk j, from the shard index at the end of the shard file."""
    raw = shard_file.read_bytes()
    idx = np.frombuffer(raw[-(16 * chunks_per_shard + 4) : -4], "<u8").reshape(-1, 2)
    return int(idx[j, 0]), int(idx[j, 1])


def _flip(f: Path, offset: int) -> None:
    raw = bytearray(f.read_bytes())
    raw[offset] ^= 0x01
    f.write_bytes(bytes(raw))


def _loader_indices(source, workers=0, **kw) -> list[int]:
    it = AutoPathIterableDataset(source, batch_size=32, seed=0, buffer_size=64, **kw)
    return sorted(torch.cat([b["index"] for b in AutoPathLoader(it, num_workers=workers)]).tolist())


@pytest.mark.parametrize("array,key", [("samples/sdf", "c/1/0/0"), ("samples/action", "c/1/0")])
def test_deleted_shard_file_raises(tmp_path, store, array, key):
    bad = _copy(store, tmp_path)
    Path(bad, array, key).unlink()
    pat = rf"{array}: shard 1 is marked complete but its file {array}/{key} is missing"
    with pytest.raises(DatasetError, match=pat):
        _loader_indices(bad, workers=2)  # raised in a worker, re-raised in the loop
    with pytest.raises(DatasetError, match=pat):
        list(AutoPathIterableDataset(bad, batch_size=32, fast_decode=False))
    with pytest.raises(DatasetError, match=pat):
        AutoPathTorchDataset(bad, batched=True).__getitems__([5, 100])
    with pytest.raises(DatasetError, match=pat):
        AutoPathTorchDataset(bad, batched=True, fast_decode=False).__getitems__([100])
    b = AutoPathTorchDataset(bad, batched=True).__getitems__([5, 200, 300])  # others still read
    assert b["index"].tolist() == [5, 200, 300]


def test_flipped_byte_inside_a_chunk_raises(tmp_path, store):
    bad = _copy(store, tmp_path)
    f = Path(bad, "samples/sdf/c/2/0/0")
    off, nb = _chunk_span(f, 3, 1)  # chunk 1 of shard 2: rows 224..255
    _flip(f, off + nb // 2)
    fast = ChunkRowReader.open(Location(bad), "samples/sdf")
    np.testing.assert_array_equal(fast.read(192, 224), _zarr_sdf(store)[192:224])  # chunk 0 ok
    with pytest.raises(DatasetError, match=r"samples/sdf, shard 2\) chunk 1: chunk checksum"):
        fast.read(224, 256)
    pat = r"samples/sdf.*shard 2"
    with pytest.raises(DatasetError, match=pat):
        _loader_indices(bad)
    with pytest.raises(DatasetError, match=pat):
        _loader_indices(bad, fast_decode=False)  # zarr verifies the crc32c codec too
    with pytest.raises(DatasetError, match=pat):
        AutoPathTorchDataset(bad, batched=True, fast_decode=False).__getitems__([230])
    # a float array (blosc, zarr path) and the shard index itself
    g = Path(bad, "samples/rho/c/3")
    off, nb = _chunk_span(g, 1, 0)
    _flip(g, off + nb // 2)
    with pytest.raises(DatasetError, match=r"samples/rho: shard 3: unreadable"):
        AutoPathTorchDataset(bad, batched=True).__getitems__([300])
    h = Path(bad, "samples/sdf/c/0/0/0")
    _flip(h, h.stat().st_size - 10)
    with pytest.raises(DatasetError, match="shard index checksum mismatch"):
        ChunkRowReader.open(Location(bad), "samples/sdf").read(0, 8)
    with pytest.raises(DatasetError, match=r"samples/sdf: shard 0: unreadable"):
        AutoPathTorchDataset(bad, batched=True, fast_decode=False).__getitems__([3])


def test_empty_shard_index_entry_raises_in_fast_reader(tmp_path, store):
    from autopath_data.dataset.chunks import _crc32c

    bad = _copy(store, tmp_path)
    f = Path(bad, "samples/sdf/c/1/0/0")
    raw = bytearray(f.read_bytes())
    n = 16 * 3 + 4
    idx = np.frombuffer(bytes(raw[-n:-4]), "<u8").reshape(-1, 2).copy()
    idx[2] = 2**64 - 1  # chunk 2 "never written", with a valid index checksum
    body = idx.astype("<u8").tobytes()
    raw[-n:] = body + _crc32c(body).to_bytes(4, "little")
    f.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match="chunk 2 missing from the shard index"):
        ChunkRowReader.open(Location(bad), "samples/sdf").read(96, 192)
    # the loader asks the marker's SHA-256 whether the chunk was all fill: it was not
    with pytest.raises(DatasetError, match="chunk 2 missing"):
        AutoPathTorchDataset(bad, batched=True).__getitems__([170])


def _unfinished(tmp_path) -> str:
    """A run killed before finalize: shards 0 and 2 written and marked, shard 1 never."""
    p = str(tmp_path / "run.zarr")
    lay = DatasetLayout(
        n_shards=3, samples_per_shard=64, paths_per_shard=4, worlds_per_shard=1,
        chunk_bytes=32 * 11025,
    )  # fmt: skip
    w = DatasetWriter.create(p, lay, writer_metadata())
    worlds = synthetic_worlds(3)
    for s in (0, 2):
        smp, pth = synthetic_shard(lay, s)
        w.write_shard(s, smp, pth, [worlds[s]])
    return p


def test_unfinalized_store_refused_unless_allow_incomplete(tmp_path):
    p = _unfinished(tmp_path)
    for make in (
        open_dataset,
        AutoPathTorchDataset,
        lambda s: AutoPathLoader(AutoPathIterableDataset(s, batch_size=8)),
    ):
        with pytest.raises(DatasetError, match="not finalized.*allow_incomplete=True"):
            make(p)
    done = list(range(0, 64)) + list(range(128, 192))
    assert _loader_indices(p, allow_incomplete=True) == done
    assert _loader_indices(p, allow_incomplete=True, fast_decode=False) == done
    td = AutoPathTorchDataset(p, allow_incomplete=True, batched=True)
    assert len(td) == 128
    got = torch.cat([b["index"] for b in DataLoader(td, batch_size=50, collate_fn=lambda b: b)])
    assert sorted(got.tolist()) == done
    for make in (AutoPathTorchDataset, AutoPathIterableDataset):
        with pytest.raises(DatasetError, match=r"shard\(s\) \[1\]"):
            make(p, indices=[3, 70], allow_incomplete=True)
    ds = open_dataset(p, allow_incomplete=True)
    tr, va = ds.split_by_world(0.5, seed=0)
    assert sorted([*tr.tolist(), *va.tolist()]) == done
    assert len(AutoPathTorchDataset(va)) == 64  # the selection passes allow_incomplete on


def test_garbled_marker_means_shard_not_complete(tmp_path, store):
    bad = _copy(store, tmp_path)
    m = Path(bad, "manifest/shard-000001.json")
    d = json.loads(m.read_text())
    m.write_text(json.dumps({**d, "index": 7000}))
    Path(bad, "manifest/shard-000003.json").write_bytes(b'{"index": 3, "sha2')  # truncated
    it = AutoPathIterableDataset(bad, batch_size=32)
    assert it.shards == [0, 2] and len(it) == 192
    assert _loader_indices(bad) == list(range(0, 96)) + list(range(192, 288))
    td = AutoPathTorchDataset(bad)
    assert len(td) == 192 and int(td[96]["index"]) == 192
    with pytest.raises(DatasetError, match=r"shard\(s\) \[1\]"):
        AutoPathTorchDataset(bad, indices=[100])


@pytest.mark.parametrize(
    "field,value,pat",
    [
        ("path_index", 10**6, r"samples/path_index: shard 1: indices in \[\d+, 1000000\]"),
        ("world_index", -1, r"samples/world_index: shard 1: indices in \[-1, \d+\], outside"),
        ("rho", np.nan, r"samples/rho: shard 1: 1 NaN/Inf values"),
        ("action", np.inf, r"samples/action: shard 1: 1 NaN/Inf values"),
        ("prev_action", 3.0, r"samples/prev_action: shard 1: values in .* outside \[-1, 1\]"),
    ],
)
def test_bad_small_fields_raise_when_read(tmp_path, store, field, value, pat):
    bad = _copy(store, tmp_path)
    a = zarr.open_array(f"{bad}/samples/{field}", mode="r+")
    v = np.asarray(a[96:192])
    v.reshape(len(v), -1)[7, 0] = value
    a[96:192] = v  # a real write through zarr: the chunk checksum is valid
    with pytest.raises(DatasetError, match=pat):
        AutoPathTorchDataset(bad, batched=True).__getitems__([100])
    with pytest.raises(DatasetError, match=pat):
        _loader_indices(bad)
    AutoPathTorchDataset(bad, batched=True).__getitems__([5, 300])  # other shards are fine


@pytest.mark.parametrize("key", ["n_shards", "samples_per_shard", "n_worlds"])
def test_absurd_layout_counts_are_refused(tmp_path, store, key):
    bad = _copy(store, tmp_path)
    z = Path(bad, "zarr.json")
    meta = json.loads(z.read_text())
    meta["attributes"]["autopath"]["layout"][key] = 10**12
    z.write_text(json.dumps(meta))
    for make in (
        open_dataset,
        AutoPathTorchDataset,
        lambda s: AutoPathIterableDataset(s, batch_size=8),
    ):
        with pytest.raises(DatasetError, match=key):  # refused, nothing sized from the count
            make(bad)


def _write_stage1(path, checksum=True, monkeypatch=None) -> str:
    """A Stage I store (prev_action all zeros) written by the real writer."""
    from autopath_data.dataset import writer as wmod

    if not checksum:  # an older store: no crc32c codec
        orig = wmod.make_compressors
        monkeypatch.setattr(wmod, "make_compressors", lambda spec, checksum=True: orig(spec, False))
    lay = DatasetLayout(
        n_shards=2, samples_per_shard=64, paths_per_shard=4, worlds_per_shard=1,
        chunk_bytes=32 * 11025,
    )  # fmt: skip
    w = DatasetWriter.create(path, lay, writer_metadata(["fmm"]))
    worlds = synthetic_worlds(2)
    for s in range(2):
        smp, pth = synthetic_shard(lay, s)
        smp["prev_action"][:] = 0
        w.write_shard(s, smp, pth, [worlds[s]])
    w.finalize()
    return str(path)


@pytest.mark.parametrize("checksum", [True, False])
def test_stage1_zero_prev_action_and_old_stores_read(tmp_path, monkeypatch, checksum):
    p = _write_stage1(tmp_path / "s1.zarr", checksum, monkeypatch)
    monkeypatch.undo()
    r = ChunkRowReader.open(Location(p), "samples/sdf")
    assert r is not None and r.crc == checksum
    np.testing.assert_array_equal(r.read(0, 128), _zarr_sdf(p)[:])
    td = AutoPathTorchDataset(p, batched=True, stage1_zero_prev_action=False)
    b = td.__getitems__(list(range(128)))
    assert not b["prev_action"].any()  # all-fill chunks: written, or proven fill by the marker
    assert _loader_indices(p) == list(range(128))
    Path(p, "samples/sdf/c/1/0/0").unlink()  # without checksums, absence is still caught
    with pytest.raises(DatasetError, match=r"samples/sdf: shard 1 is marked complete"):
        _loader_indices(p)


def test_writer_writes_every_chunk(tmp_path):
    p = _write_stage1(tmp_path / "s1.zarr")
    assert Path(p, "samples/prev_action/c/0/0").exists()
    r = ChunkRowReader.open(Location(p), "samples/sdf")
    assert (r.shard_index(0)[:, 0] != 2**64 - 1).all()


# ------------------------------------------------------------------ ranks and resume
def _rank_worker(rank: int, init: str, store: str, out: str) -> None:
    """One process of a 2-process gloo group: the dataset takes its rank from it."""
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=2)
    try:
        it = AutoPathIterableDataset(store, batch_size=40, seed=3, buffer_size=64)
        idx = torch.cat([b["index"] for b in it]).numpy()
        np.save(f"{out}/rank{rank}.npy", np.concatenate([[it.rank, it.world_size], idx]))
    finally:
        dist.destroy_process_group()


def test_rank_and_world_size_come_from_torch_distributed(tmp_path):
    import torch.multiprocessing as tmp

    store = str(tmp_path / "odd.zarr")  # 3 shards of 96 over 2 ranks: 192 + 96 before padding
    write_synthetic_dataset(store, n_shards=3, samples_per_shard=96, paths_per_shard=6)
    init = f"file://{tmp_path / 'pg'}"
    tmp.spawn(_rank_worker, args=(init, store, str(tmp_path)), nprocs=2, join=True)
    got = [np.load(tmp_path / f"rank{r}.npy") for r in (0, 1)]
    assert [g[:2].tolist() for g in got] == [[0, 2], [1, 2]]
    idx = [g[2:] for g in got]
    assert len(idx[0]) == len(idx[1]) == 144  # ceil(288 / 2) each, as DistributedSampler
    assert set(idx[0].tolist()) | set(idx[1].tolist()) == set(range(288))
    for r in (0, 1):  # a rank pads with its own samples only
        it = AutoPathIterableDataset(store, seed=3, rank=r, world_size=2, equal_ranks=False)
        own = {s * 96 + i for s, a, b in it._blocks(r, 2) for i in range(a, b)}
        assert set(idx[r].tolist()) == own


def test_equal_ranks_with_workers_and_without_padding(store, tmp_path):
    odd = str(tmp_path / "odd.zarr")
    write_synthetic_dataset(odd, n_shards=3, samples_per_shard=96, paths_per_shard=6)
    for r in (0, 1):
        it = AutoPathIterableDataset(odd, batch_size=32, seed=1, rank=r, world_size=2)
        assert sum(it.quotas(2)) == 144
        got = _order(odd, 0, 2, rank=r, world_size=2)
        assert len(got) == 144
    plain = [_order(odd, 0, 0, rank=r, world_size=2, equal_ranks=False) for r in (0, 1)]
    assert sorted(np.concatenate(plain).tolist()) == list(range(288))
    with pytest.raises(DatasetError, match="rank 3 / world_size 2"):
        AutoPathIterableDataset(odd, rank=3, world_size=2)


@pytest.mark.parametrize("workers", [0, 2])
def test_state_dict_resumes_mid_epoch_with_the_same_batches(store, workers):
    def loader():
        ds = AutoPathIterableDataset(store, batch_size=24, seed=5, buffer_size=48, drop_last=False)
        return AutoPathLoader(ds, num_workers=workers, prefetch_factor=2)

    first = loader()
    first.set_epoch(2)
    full = [b["index"].numpy() for b in first]
    part, state = [], None
    second = loader()
    second.set_epoch(2)
    for j, b in enumerate(second):
        part.append(b["index"].numpy())
        if j == 6:
            state = second.state_dict()
            break
    assert state == {"epoch": 2, "seed": 5, "batches": 7}
    resumed = loader()
    resumed.load_state_dict(json.loads(json.dumps(state)))  # a checkpoint round trip
    resumed.set_epoch(2)  # the training loop's call at the epoch's start keeps the resume
    rest = [b["index"].numpy() for b in resumed]
    assert len(part) + len(rest) == len(full)
    np.testing.assert_array_equal(np.concatenate(part + rest), np.concatenate(full))
    assert resumed.state_dict()["batches"] == len(full)
    resumed.set_epoch(3)
    assert resumed.state_dict()["batches"] == 0
