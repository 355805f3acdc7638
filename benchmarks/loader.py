"""Loader throughput: decoded samples/s into torch through a DataLoader, and bytes per pair.

Writes a dataset of realistic SDF crops (see benchmarks/codecs.py) with the default layout, then
iterates ``AutoPathIterableDataset`` (batched, shuffled) with DataLoader workers.

    .venv/bin/python benchmarks/loader.py --shards 8 --samples-per-shard 4096 --workers 2
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from autopath_data.dataset import open_dataset, write_synthetic_dataset
from autopath_data.dataset.torch_data import AutoPathIterableDataset


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shards", type=int, default=8)
    ap.add_argument("--samples-per-shard", type=int, default=4096)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--epochs", type=int, default=2)
    args = ap.parse_args()
    spec = importlib.util.spec_from_file_location("bc", Path(__file__).with_name("codecs.py"))
    bc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bc)
    root = tempfile.mkdtemp()
    try:
        store = f"{root}/ds.zarr"
        sdf = bc.realistic_sdf_codes(2048)
        t = time.perf_counter()
        write_synthetic_dataset(
            store,
            n_shards=args.shards,
            samples_per_shard=args.samples_per_shard,
            paths_per_shard=args.samples_per_shard // 16,
            sdf=sdf,
        )
        ds = open_dataset(store)
        n = len(ds)
        print(
            f"wrote {n} samples in {time.perf_counter() - t:.1f} s; "
            f"{ds.size_bytes() / n:.0f} bytes per pair on disk (every array and manifest)"
        )
        torch.set_num_threads(1)
        it = AutoPathIterableDataset(store, batch_size=args.batch, seed=0, buffer_size=8192)
        dl = DataLoader(
            it,
            batch_size=None,
            num_workers=args.workers,
            persistent_workers=False,
            prefetch_factor=4 if args.workers else None,
        )
        for epoch in range(args.epochs):
            it.set_epoch(epoch)
            t = time.perf_counter()
            seen = 0
            for b in dl:
                seen += len(b["index"])
                assert b["sdf"].dtype == torch.float32
            dt = time.perf_counter() - t
            print(
                f"epoch {epoch}: {seen} samples in {dt:.2f} s = {seen / dt:,.0f} samples/s "
                f"({args.workers} workers, batch {args.batch}, incl. worker start)"
            )
    finally:
        shutil.rmtree(root)


if __name__ == "__main__":
    main()
