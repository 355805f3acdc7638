"""Canonicalisation speed and round-trip quality on real FMM expert paths.

Usage: .venv/bin/python benchmarks/canonical.py [--paths 200] [--poses 8] [--size 10] [--seed 0]
Prints pairs/s per core (CPU time of this process, one thread) for the whole transform
(LiDAR, SDF, codec, action encoding) and the round-trip error distribution (m) of
decode(encode(segment)) against the expert segment, measured as point-to-polyline distances.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autopath_data.canonical import CanonicalConfig, sample_pairs_batch
from autopath_data.canonical.action import resample_segments
from autopath_data.queries import QueryConfig, sample_queries
from autopath_data.solvers.fmm import FmmSolver
from autopath_data.worlds.families import make_world
from autopath_data.worlds.footprint import Footprint


def point_to_polyline(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distances [B, M] of points p [B, M, 2] to polylines line [B, K, 2]."""
    a, b = line[:, None, :-1], line[:, None, 1:]
    ab = b - a
    t = np.clip(((p[:, :, None] - a) * ab).sum(-1) / np.maximum((ab**2).sum(-1), 1e-18), 0, 1)
    q = a + t[..., None] * ab
    return np.linalg.norm(p[:, :, None] - q, axis=-1).min(-1)


def round_trip(cfg: CanonicalConfig, world, paths, rng) -> dict[str, np.ndarray]:
    """Re-derive the expert segments of kept poses and measure decoded-vs-expert distances."""
    out, _ = sample_pairs_batch(world, paths, rng, cfg)
    space = cfg.action
    mean, mx = [], []
    for k in np.unique(out["path_index"]):
        m = out["path_index"] == k
        p = np.asarray(paths[k], float)
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        for row in np.nonzero(m)[0]:
            s0 = out["arclength"][row]
            g = out["local_goal"][row].astype(float)
            gs = np.concatenate([np.linspace(s0, s[-1], 400)])
            pts = np.stack([np.interp(gs, s, p[:, 0]), np.interp(gs, s, p[:, 1])], -1)
            end = np.argmin(np.linalg.norm(pts - g, axis=1))
            seg = pts[: end + 1] - out["pose"][row, :2]
            c, sn = np.cos(out["frame_yaw"][row]), np.sin(out["frame_yaw"][row])
            seg = seg @ np.array([[c, -sn], [sn, c]])
            dec = space.path(out["action"][row].astype(float)[None], 256)
            exp = resample_segments(seg[None], 128)
            d = np.maximum(point_to_polyline(exp, dec), point_to_polyline(dec, exp)[:, :128].max())
            mean.append(point_to_polyline(exp, dec).mean())
            mx.append(d.max())
    return {"mean": np.array(mean), "max": np.array(mx)}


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
    print(
        "  mean dist quantiles (m)", dict(zip(q, np.quantile(rt["mean"], q).round(4), strict=True))
    )
    print("  max dist quantiles (m)", dict(zip(q, np.quantile(rt["max"], q).round(4), strict=True)))
    ok = (rt["mean"] <= 0.02) & (rt["max"] <= 0.05)
    print(f"  fraction with mean <= 2 cm and max <= 5 cm: {ok.mean():.4f}")


if __name__ == "__main__":
    main()
