"""Torch loaders: decoding, Stage I zero previous action, deterministic epochs, worker coverage."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr
from torch.utils.data import DataLoader

from autopath_data.dataset import open_dataset, write_synthetic_dataset
from autopath_data.dataset.chunks import ChunkRowReader
from autopath_data.dataset.reader import Location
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
    assert r is not None and r.delta and r.zstd and r.chunk_rows == 32 and r.chunks_per_shard == 3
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
        sdf_compressor="zstd-5",
    )
    r = ChunkRowReader.open(Location(plain), "samples/sdf")
    assert r is not None and not r.delta
    np.testing.assert_array_equal(r.read(3, 120), _zarr_sdf(plain)[3:120])
    broken = str(tmp_path / "broken.zarr")
    shutil.copytree(store, broken)
    Path(broken, "samples/sdf/c/1/0/0").unlink()  # a shard never written reads as fill value
    r = ChunkRowReader.open(Location(broken), "samples/sdf")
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
