"""Build time per world family (with occupancy and SDF), median over N builds.

    .venv/bin/python benchmarks/worlds.py [--n 20] [--resolution 0.04]

Prints a markdown table: primitives, free fraction, median / p90 build ms of
``make_world`` (generation + grids) and of the grids alone (``World.from_arrays``).
Seeds 0..N-1 (for barn: the first N world indices).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autopath_data.worlds.families import make_world
from autopath_data.worlds.world import World

FAMILIES = ["random_dense", "rects", "cellular", "rooms", "barn"]


def bench(family: str, n: int, resolution: float) -> dict:
    total, grids, prims, free = [], [], [], []
    for seed in range(n):
        t = time.perf_counter()
        w = make_world(family, {}, seed, resolution=resolution)
        total.append(time.perf_counter() - t)
        arrays = w.to_arrays()
        t = time.perf_counter()
        World.from_arrays(arrays)
        grids.append(time.perf_counter() - t)
        prims.append(w.n_primitives)
        free.append(w.free_fraction())
    ms = 1e3 * np.array(total)
    gs = 1e3 * np.array(grids)
    x0, y0, x1, y1 = w.bounds
    return {
        "family": family,
        "size": f"{x1 - x0:.1f} x {y1 - y0:.1f}",
        "prims": int(np.median(prims)),
        "free": float(np.median(free)),
        "med": float(np.median(ms)),
        "p90": float(np.percentile(ms, 90)),
        "grid_med": float(np.median(gs)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20, help="builds per family")
    ap.add_argument("--resolution", type=float, default=0.04, help="grid spacing (m)")
    ap.add_argument("--families", nargs="*", default=FAMILIES)
    args = ap.parse_args()
    print(f"resolution {args.resolution} m, {args.n} builds per family (seeds 0..{args.n - 1})\n")
    print(
        "| family | size (m) | primitives | free | build ms (median) | build ms (p90) "
        "| grids only ms |"
    )
    print("|---|---|---|---|---|---|---|")
    for fam in args.families:
        r = bench(fam, args.n, args.resolution)
        print(
            f"| {r['family']} | {r['size']} | {r['prims']} | {r['free']:.3f} | {r['med']:.1f} | "
            f"{r['p90']:.1f} | {r['grid_med']:.1f} |"
        )


if __name__ == "__main__":
    main()
