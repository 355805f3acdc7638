"""Choose the dataset codecs by measurement: bytes per pair and read speed per codec.

Realistic canonical SDFs: 105x105 goal-aligned crops (0.04 m cells) of the SDF of random worlds
at random poses, clipped and quantised with the default SdfCodec (lo -0.5, hi 2.0, 0.01 m).

    .venv/bin/python benchmarks/codecs.py --samples 4096
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time

import numpy as np
import zarr

from autopath_data.dataset.layout import make_compressors, make_filters
from autopath_data.worlds.families import make_world


def realistic_sdf_codes(
    n: int, seed: int = 0, lo: float = -0.5, hi: float = 2.0, q: float = 0.01
) -> np.ndarray:
    """uint8 [n, 105, 105] codes of canonical-frame SDF crops of random worlds."""
    rng = np.random.default_rng(seed)
    worlds = [make_world("random_dense", {"size": 10.0, "density": 0.2}, s) for s in range(4)]
    xs = (np.arange(105) + 0.5) * 0.04
    ys = (np.arange(105) - 52) * 0.04
    gx, gy = np.meshgrid(xs, ys)
    out = np.empty((n, 105, 105), np.uint8)
    for i in range(n):
        w = worlds[i % len(worlds)]
        x0, y0, x1, y1 = w.bounds
        while True:
            p = rng.uniform([x0 + 0.5, y0 + 0.5], [x1 - 0.5, y1 - 0.5])
            if w.signed_distance(p[None])[0] > 0.2:
                break
        psi = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(psi), np.sin(psi)
        pts = np.stack([p[0] + c * gx - s * gy, p[1] + s * gx + c * gy], -1).reshape(-1, 2)
        d = w.signed_distance(pts).reshape(105, 105)
        out[i] = np.round((np.clip(d, lo, hi) - lo) / q).astype(np.uint8)
    return out


def measure(data: np.ndarray, spec: str, chunk: int, shard: int, root: str) -> dict:
    path = f"{root}/{spec}.zarr"
    a = zarr.create_array(
        path,
        shape=data.shape,
        dtype=data.dtype,
        chunks=(chunk, *data.shape[1:]),
        shards=(shard, *data.shape[1:]),
        compressors=make_compressors(spec),
        filters=make_filters(spec, data.dtype),
        overwrite=True,
    )
    t = time.perf_counter()
    for s in range(0, len(data), shard):
        a[s : s + shard] = data[s : s + shard]
    wt = time.perf_counter() - t
    import os

    size = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs)
    b = zarr.open_array(path, mode="r")
    t = time.perf_counter()
    for s in range(0, len(data), 1024):
        b[s : s + 1024]
    rt = time.perf_counter() - t
    return {
        "spec": spec,
        "bytes_per_row": size / len(data),
        "write_rows_s": len(data) / wt,
        "read_rows_s": len(data) / rt,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=4096)
    args = ap.parse_args()
    n = args.samples - args.samples % 1024 or 1024
    t = time.perf_counter()
    sdf = realistic_sdf_codes(n)
    print(f"made {n} realistic SDF crops in {time.perf_counter() - t:.1f} s; raw 11025 B/sample")
    rng = np.random.default_rng(1)
    act = np.tanh(rng.normal(0, 0.6, (n, 12))).astype(np.float32)
    root = tempfile.mkdtemp()
    try:
        print("samples/sdf (uint8 [N,105,105], chunk 64 rows, shard 1024 rows):")
        for spec in [
            "zstd-1",
            "zstd-3",
            "zstd-5",
            "zstd-9",
            "zstd-15",
            "zstd-19",
            "gzip-6",
            "blosc-zstd-5-bitshuffle",
            "blosc-lz4-5-bitshuffle",
            "blosc-zstd-5-noshuffle",
        ]:
            r = measure(sdf, spec, 64, 1024, root)
            print(
                f"  {spec:26s} {r['bytes_per_row']:8.0f} B/pair  write {r['write_rows_s']:8.0f}/s  "
                f"read {r['read_rows_s']:8.0f}/s"
            )
        print("samples/action (float32 [N,12] tanh values, chunk = shard = 1024 rows):")
        for spec in [
            "none",
            "zstd-5",
            "blosc-zstd-5-shuffle",
            "blosc-zstd-5-bitshuffle",
            "blosc-lz4-5-shuffle",
        ]:
            r = measure(act, spec, 1024, 1024, root)
            print(f"  {spec:26s} {r['bytes_per_row']:8.1f} B/pair  read {r['read_rows_s']:10.0f}/s")
    finally:
        shutil.rmtree(root)


if __name__ == "__main__":
    main()
