"""Canonicalisation speed and round-trip quality on real FMM expert paths.

Usage: .venv/bin/python benchmarks/canonical.py [--paths 200] [--poses 8] [--size 10] [--seed 0]
Prints pairs/s per core (CPU time of this process, one thread) for the whole transform
(LiDAR, SDF, codec, action encoding) and the round-trip error distribution (m) of
decode(encode(segment)) against the expert segment (``round_trip_distances``: symmetric
point-to-polyline distances, mean and discrete Hausdorff max), p50 / p90 / p99 / max.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autopath_data.canonical import CanonicalConfig, sample_pairs_batch
from autopath_data.canonical.action import round_trip_distances
from autopath_data.queries import QueryConfig, sample_queries
from autopath_data.solvers.fmm import FmmSolver
from autopath_data.worlds.families import make_world
from autopath_data.worlds.footprint import Footprint


def expert_segments(out: dict[str, np.ndarray], paths) -> list[np.ndarray]:
    """Re-derive each kept pose's expert segment (pose to local goal) in F_s from the raw path."""
    segs = []
    for row in range(len(out["rho"])):
        p = np.asarray(paths[out["path_index"][row]], float)
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        gs = np.linspace(out["arclength"][row], s[-1], 400)
        pts = np.stack([np.interp(gs, s, p[:, 0]), np.interp(gs, s, p[:, 1])], -1)
        end = np.argmin(np.linalg.norm(pts - out["local_goal"][row].astype(float), axis=1))
        seg = pts[: end + 1] - out["pose"][row, :2]
        c, sn = np.cos(out["frame_yaw"][row]), np.sin(out["frame_yaw"][row])
        segs.append(seg @ np.array([[c, -sn], [sn, c]]))
    return segs


def round_trip(cfg: CanonicalConfig, world, paths, rng) -> dict[str, np.ndarray]:
    """Symmetric decoded-vs-expert distances (``round_trip_distances``) of every pose (clip)."""
    out, _ = sample_pairs_batch(world, paths, rng, cfg)
    segs = expert_segments(out, paths)
    mean, mx = round_trip_distances(cfg.action, out["action"].astype(float), segs)
    return {"mean": mean, "max": mx, "flags": out["manifold_flags"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--paths", type=int, default=200)
    ap.add_argument("--poses", type=int, default=8)
    ap.add_argument("--size", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    world = make_world("random_dense", {"size": args.size}, args.seed)
    fp = Footprint(radius=0.2)
    starts, goals = sample_queries(
        world, fp, args.paths, np.random.default_rng(args.seed), QueryConfig()
    )
    t = time.time()
    batch = FmmSolver().plan(world, starts, goals, fp)
    paths = [p for p, ok in zip(batch.paths, batch.ok, strict=True) if ok]
    print(f"world random_dense {args.size} m, {len(paths)} FMM paths in {time.time() - t:.1f} s")
    for mode in ("lidar", "map"):
        cfg = CanonicalConfig(poses_per_path=args.poses, mode=mode)
        sample_pairs_batch(world, paths[:2], np.random.default_rng(0), cfg)  # JIT warm-up
        c0, w0 = time.process_time(), time.perf_counter()
        out, stats = sample_pairs_batch(world, paths, np.random.default_rng(1), cfg)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        n = stats["kept"]
        print(
            f"[{mode}] {n} pairs: {n / cpu:.0f} pairs/s/core (cpu {cpu:.2f} s, wall {wall:.2f} s)"
        )
        print(f"[{mode}] stats {stats}")
    cfg = CanonicalConfig(poses_per_path=args.poses, out_of_manifold="clip")
    rt = round_trip(cfg, world, paths, np.random.default_rng(1))
    q = [0.5, 0.9, 0.99, 1.0]
    print(f"round trip over {len(rt['mean'])} segments (clip rule: every pose kept)")
    for key in ("mean", "max"):
        v = np.quantile(rt[key], q) * 1000
        print(
            f"  {key} dist (mm): "
            + "  ".join(f"p{int(k * 100)} {x:.1f}" for k, x in zip(q, v, strict=True))
        )
    ok = (rt["mean"] <= 0.02) & (rt["max"] <= 0.05)
    print(f"  fraction with mean <= 2 cm and max <= 5 cm: {ok.mean():.4f}")
    flagged = rt["flags"] > 0
    print(
        f"  flagged (rejected by default): {flagged.mean():.4f}; "
        f"fraction within bounds among unflagged: {ok[~flagged].mean():.4f}"
    )


if __name__ == "__main__":
    main()
