"""Test data: small random worlds, valid synthetic shards and stores, in-memory Stage I pairs.

Imported as ``fixtures`` (pytest puts ``tests/`` on ``sys.path``; scripts such as
``benchmarks/loader.py`` add it). Shards follow the field spec (``autopath_data.fields``):
every stored field gets rows of its dtype and shape, the known ones with consistent values
(poses on their paths, indices into this shard's paths and worlds), any other one random values
inside its ``bounds``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from autopath_data.dataset.layout import DatasetLayout
from autopath_data.dataset.writer import DatasetWriter
from autopath_data.fields import FieldSpec, fields

SOLVERS = ("fmm", "neural", "ompl")


def writer_metadata(solvers=SOLVERS, **extra: Any) -> dict[str, Any]:
    """Metadata for ``DatasetWriter.create``: the default canonical parameters, ``solvers``."""
    from autopath_data.canonical.config import CanonicalConfig

    return {"canonical": CanonicalConfig().metadata(), "solvers": list(solvers), **extra}


def synthetic_worlds(n: int, seed: int = 0, size: float = 4.0) -> list:
    """``n`` small random Worlds (a few circles and boxes) for tests and benchmarks."""
    from autopath_data.worlds.world import World

    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        c = np.column_stack([rng.uniform(0.5, size - 0.5, (3, 2)), rng.uniform(0.15, 0.4, 3)])
        b = np.column_stack(
            [
                rng.uniform(0.5, size - 0.5, (2, 2)),
                rng.uniform(0.2, 0.6, (2, 2)),
                rng.uniform(-np.pi, np.pi, 2),
            ]
        )
        out.append(
            World(
                (0.0, 0.0, size, size),
                circles=c,
                boxes=b,
                resolution=0.04,
                family="synthetic",
                seed=seed * 1000 + k,
                params={"k": k},
            )
        )
    return out


def _random_rows(spec: FieldSpec, rows: int, dims: dict[str, int], rng) -> np.ndarray:
    """Rows of a field the fixture knows nothing about: random, of its dtype and shape, inside
    its bounds (indices 0)."""
    shape = (rows, *spec.row_shape_in(dims))
    if spec.dtype.kind in "iu" or spec.index is not None:
        return np.zeros(shape, spec.dtype)
    lo, hi = spec.bounds.closure() if spec.bounds is not None else (-1.0, 1.0)
    lo, hi = max(lo, -1.0), min(hi, 1.0)
    return rng.uniform(lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo), shape).astype(spec.dtype)


def synthetic_shard(
    layout: DatasetLayout, shard_id: int, seed: int = 0, sdf: np.ndarray | None = None
) -> tuple[dict, dict]:
    """Random but valid (samples, paths) rows of one shard (deterministic in seed, shard_id).

    Samples reference only this shard's paths; paths reference worlds ``shard_id % n_worlds``
    onwards. ``sdf`` (uint8 [M, Gy, Gx]) supplies realistic codes, tiled to the shard.
    """
    rng = np.random.default_rng([seed, shard_id])
    s, p, d = layout.samples_per_shard, layout.paths_per_shard, layout.action_dim
    nw = max(1, layout.n_worlds)
    k = layout.path_points
    start = rng.uniform(0.5, 3.5, (p, 2))
    goal = rng.uniform(0.5, 3.5, (p, 2))
    t = np.linspace(0.0, 1.0, k)[None, :, None]
    points = start[:, None] + t * (goal - start)[:, None]
    length = np.linalg.norm(goal - start, axis=1)
    pworld = (
        shard_id * max(1, layout.worlds_per_shard)
        + rng.integers(0, max(1, layout.worlds_per_shard), p)
    ) % nw
    pidx_local = np.sort(rng.integers(0, p, s))
    pidx = shard_id * p + pidx_local
    frac = rng.uniform(0, 0.8, s)
    pose_xy = start[pidx_local] + frac[:, None] * (goal - start)[pidx_local]
    yaw = np.arctan2(*(goal - start)[pidx_local][:, ::-1].T)
    if sdf is None:
        codes = rng.integers(0, 251, (s, *layout.sdf_shape), dtype=np.uint8)
    else:
        codes = np.resize(np.asarray(sdf, np.uint8), (s, *layout.sdf_shape))
    known = {
        "samples": {
            "sdf": codes,
            "rho": rng.uniform(0.5, 4.0, s),
            "prev_action": rng.uniform(-0.95, 0.95, (s, d)),
            "action": rng.uniform(-0.95, 0.95, (s, d)),
            "pose": np.column_stack([pose_xy, yaw]),
            "frame_yaw": yaw,
            "local_goal": goal[pidx_local],
            "arclength": frac * length[pidx_local],
            "path_index": pidx,
            "world_index": pworld[pidx_local],
        },
        "paths": {
            "points": points,
            "start": start,
            "goal": goal,
            "cost": length / 0.5,
            "length": length,
            "min_clearance": rng.uniform(0.05, 0.5, p),
            "solver_id": rng.integers(0, 3, p),
            "world_index": pworld,
        },
    }
    dims = {"D": d, "Gy": layout.sdf_shape[0], "Gx": layout.sdf_shape[1], "K": k}
    out = []
    for grp, rows in (("samples", s), ("paths", p)):
        have = known[grp]
        out.append(
            {
                f.name: np.asarray(have[f.name], f.dtype)
                if f.name in have
                else _random_rows(f, rows, dims, rng)
                for f in fields(grp)
            }
        )
    return out[0], out[1]


def write_synthetic_dataset(
    store: str | Path,
    n_shards: int = 3,
    samples_per_shard: int = 256,
    paths_per_shard: int = 16,
    seed: int = 0,
    sdf: np.ndarray | None = None,
    finalize: bool = True,
    **layout_kwargs: Any,
) -> DatasetWriter:
    """A small valid dataset of synthetic rows, one synthetic World per shard (tests)."""
    lay = DatasetLayout(
        n_shards=n_shards,
        samples_per_shard=samples_per_shard,
        paths_per_shard=paths_per_shard,
        **{"worlds_per_shard": 1, **layout_kwargs},
    )
    w = DatasetWriter.create(store, lay, writer_metadata(seeds=[seed]), overwrite=True)
    worlds = synthetic_worlds(n_shards, seed)
    for s in range(n_shards):
        smp, pth = synthetic_shard(lay, s, seed, sdf)
        w.write_shard(s, smp, pth, [worlds[s]])
    if finalize:
        w.finalize()
    return w


def synthetic_pairs(count: int, seed: int = 0, n: int = 6, worlds: int = 20, grid: int = 105):
    """In-memory Stage I pairs (dict of tensors) that mimic the loader contract and carry a
    real learning signal.

    Each pair has one disc obstacle near the x axis of the canonical window
    (x in [0, 4.2] m, y in [-2.1, 2.1] m); the "expert" action bends to the side away from the
    disc (theta sign), and its radii grow with rho.
    """
    import torch

    rng = np.random.default_rng(seed)
    res = 4.2 / grid
    xs = (np.arange(grid) + 0.5) * res
    ys = -2.1 + (np.arange(grid) + 0.5) * res
    gx, gy = np.meshgrid(xs, ys)
    cx = rng.uniform(1.0, 2.5, count)
    cy = rng.uniform(-0.6, 0.6, count)
    rad = rng.uniform(0.2, 0.5, count)
    rho = rng.uniform(1.5, 3.4, count).astype(np.float32)
    d = np.hypot(gx[None] - cx[:, None, None], gy[None] - cy[:, None, None]) - rad[:, None, None]
    sdf = np.clip(np.round(d / 0.01) * 0.01, -0.5, 2.0).astype(np.float32)[:, None]
    side = -np.sign(cy + 1e-3)
    i = np.arange(1, n + 1)
    # r_i = rho * i / n against r_i_max = i / (n + 1) * 4 m gives the same a_norm for every i.
    a_r = np.clip(np.repeat(2 * rho[:, None] * (n + 1) / (4.0 * n) - 1, n, 1), -0.95, 0.95)
    bump = np.sin(np.pi * i / (n + 1))[None]
    a_t = np.clip(side[:, None] * 0.4 * bump * (1.5 - np.abs(cy)[:, None]), -0.95, 0.95)
    action = np.concatenate([a_r, a_t], 1) + 0.03 * rng.standard_normal((count, 2 * n))
    action = np.clip(action, -0.98, 0.98).astype(np.float32)
    return {
        "sdf": torch.from_numpy(sdf),
        "rho": torch.from_numpy(rho),
        "prev_action": torch.zeros(count, 2 * n),
        "action": torch.from_numpy(action),
        "z": torch.atanh(torch.from_numpy(action)),
        "world_index": torch.from_numpy(rng.integers(0, worlds, count).astype(np.int64)),
    }


# A tiny recipe (two 24-path worlds of 4 x 4 m, shards of 12 paths, FMM only) for end-to-end
# runs of autopath-gen (tests/test_pipeline.py, test_ray.py, test_recipe.py).
def train_tiny_prior(out: Path) -> Path:
    """A tiny Stage I prior trained for 30 steps on synthetic pairs into ``out`` (~2 s, torch
    seeded): the checkpoint the planner and evaluation tests plan with. Returns last.pt."""
    import torch

    from autopath_data.train.stage1 import make_config, splits_from_tensors, train_stage1

    torch.manual_seed(0)
    splits = splits_from_tensors(synthetic_pairs(256, seed=3, worlds=8), 0.25, 0)
    cfg = make_config({
        "model": {"channels": [4, 8], "features": 16, "hidden": 32}, "batch_size": 32,
        "max_steps": 30, "warmup_steps": 2, "device": "cpu", "progress": False, "threads": 1,
        "val_max_batches": 1, "lr": 3e-3,
    })  # fmt: skip
    train_stage1(splits, cfg, out)
    return Path(out) / "last.pt"


TINY_RECIPE = """
description = "tiny test recipe"

[world]
family = "random_dense"
resolution = 0.05

[world.params]
size = 4.0
density = 0.12

[run]
seed = 3
paths_per_shard = 12
paths_per_world = 24
starts_per_goal = 6

[footprint]
kind = "disc"
radius = 0.15

[queries]
min_distance = 0.8
max_distance = 5.0

[solver]
chain = ["fmm"]

[canonical]
poses_per_path = 2

[canonical.lidar]
resolution_deg = 1.0

[storage]
"""
