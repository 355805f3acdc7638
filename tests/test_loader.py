"""Torch loaders: decoding, Stage I zero previous action, deterministic epochs, worker coverage."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from autopath_data.dataset import open_dataset, write_synthetic_dataset
from autopath_data.dataset.torch_data import AutoPathIterableDataset, AutoPathTorchDataset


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
