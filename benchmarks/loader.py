"""Loader throughput: decoded samples/s into torch through a DataLoader, CPU time per sample,
single-thread SDF decode rate, and bytes per pair.

Writes a dataset of realistic SDF crops (see benchmarks/codecs.py) with the default layout (or
reuses ``--store``), then iterates ``AutoPathIterableDataset`` (batched, shuffled) with 2
DataLoader workers, through ``AutoPathLoader`` (workers ship uint8 codes, the main process
decodes) and through a plain ``DataLoader(batch_size=None)`` (workers decode).
CPU per sample = main process + workers (workers are not persistent, so their CPU time is
collected at each epoch's end): ``2 cores / cpu_per_sample`` is the rate on an idle 2-core box.

    .venv/bin/python benchmarks/loader.py --shards 8 --samples-per-shard 4096 --workers 2
"""

from __future__ import annotations

import argparse
import importlib.util
import resource
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from autopath_data.dataset import open_dataset
from autopath_data.dataset.chunks import ChunkRowReader
from autopath_data.dataset.torch_data import AutoPathIterableDataset, AutoPathLoader


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def decode_rates(store: str, rows: int = 4096) -> None:
    """Single-thread SDF decode, rows/s: zarr-python vs the direct chunk reader."""
    ds = open_dataset(store)
    arr = ds.samples["sdf"]
    fast = ChunkRowReader.open(ds.location, "samples/sdf")
    rows = min(rows, len(ds))
    crc = bool(fast and fast.crc)
    print(f"sdf chunk reader: {'on' if fast else 'off (zarr)'}; chunk crc32c verified: {crc}")
    for name, fn in (
        ("zarr", lambda: np.asarray(arr[0:rows])),
        ("chunks", lambda: fast.read(0, rows)),
    ):
        fn()
        c, t = time.process_time(), time.perf_counter()
        for _ in range(3):
            fn()
        cpu, wall = (time.process_time() - c) / (3 * rows), (time.perf_counter() - t) / (3 * rows)
        print(
            f"decode {name:6s}: {1 / wall:,.0f} rows/s wall, {cpu * 1e6:.1f} us CPU/row (1 thread)"
        )


def run_loader(store: str, mode: str, workers: int, batch: int, epochs: int) -> None:
    it = AutoPathIterableDataset(store, batch_size=batch, seed=0, buffer_size=8192)
    if mode == "autopath":
        dl = AutoPathLoader(it, num_workers=workers, prefetch_factor=4)
    else:
        dl = DataLoader(
            it, batch_size=None, num_workers=workers, prefetch_factor=4 if workers else None
        )
    for epoch in range(epochs):
        it.set_epoch(epoch)
        t, c, k = time.perf_counter(), time.process_time(), _children_cpu()
        seen, acc = 0, 0.0
        for b in dl:
            seen += len(b["index"])
            assert b["sdf"].dtype == torch.float32
            acc += float(b["sdf"][:, 0, ::8, ::8].sum())  # touch the data as a consumer would
        dt = time.perf_counter() - t
        del b
        time.sleep(0.3)  # let the epoch's workers exit so their CPU time is counted
        main = (time.process_time() - c) / seen * 1e6
        work = (_children_cpu() - k) / seen * 1e6
        print(
            f"{mode:10s} epoch {epoch}: {seen / dt:,.0f} samples/s ({seen} in {dt:.2f} s, "
            f"{workers} workers, batch {batch}, incl. worker start); CPU/sample "
            f"main {main:.1f} + workers {work:.1f} = {main + work:.1f} us "
            f"-> {2e6 / (main + work):,.0f}/s on 2 idle cores"
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shards", type=int, default=8)
    ap.add_argument("--samples-per-shard", type=int, default=4096)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--store", help="reuse (or keep) a store at this path")
    ap.add_argument("--mode", choices=("autopath", "dataloader", "both"), default="both")
    args = ap.parse_args()
    warnings.simplefilter("ignore")  # zarr warns that numcodecs.delta is not a v3 core codec
    torch.set_num_threads(1)
    root = tempfile.mkdtemp()
    try:
        store = args.store or f"{root}/ds.zarr"
        if not Path(store, "zarr.json").exists():
            spec = importlib.util.spec_from_file_location(
                "bc", Path(__file__).with_name("codecs.py")
            )
            bc = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(bc)
            sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
            from fixtures import write_synthetic_dataset  # the test suite's synthetic store

            t = time.perf_counter()
            write_synthetic_dataset(
                store,
                n_shards=args.shards,
                samples_per_shard=args.samples_per_shard,
                paths_per_shard=args.samples_per_shard // 16,
                sdf=bc.realistic_sdf_codes(2048),
            )
            print(f"wrote the store in {time.perf_counter() - t:.1f} s")
        ds = open_dataset(store)
        n = len(ds)
        print(f"{n} samples; {ds.size_bytes() / n:.0f} bytes per pair on disk (all arrays)")
        decode_rates(store)
        modes = ("autopath", "dataloader") if args.mode == "both" else (args.mode,)
        for mode in modes:
            run_loader(store, mode, args.workers, args.batch, args.epochs)
    finally:
        shutil.rmtree(root)


if __name__ == "__main__":
    main()
