"""Planner cycles on test states: held-out dataset states or random free poses in a world.

A *state* is a world, a robot pose (x, y, yaw) and a nominal local goal (world frame). From a
dataset, the states are the stored poses and local goals of the validation worlds of the
trainer's split (``split_by_world(val_fraction, seed)``, the Stage I defaults 0.1 and 0), so a
prior trained on the same store never saw them. Each cycle casts the dataset's LiDAR at the
pose and runs ``Planner.plan``; a record keeps the stage timings, whether the refined
trajectory was feasible, and its clearance against the *world* (the exact signed distance of
its points minus the footprint radius: < 0 is a collision, including with geometry the scan
could not see).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from autopath_data.canonical.config import CanonicalConfig
from autopath_data.canonical.lidar import Lidar
from autopath_data.config import build
from autopath_data.errors import ConfigError, DatasetError
from autopath_data.worlds.world import World


@dataclass
class BenchState:
    """A world, a pose [3] (x, y, yaw; m, rad) and a nominal local goal [2] (m), world frame."""

    world: World
    pose: np.ndarray
    goal: np.ndarray


def canonical_from_metadata(meta: Mapping[str, Any]) -> CanonicalConfig:
    """The dataset's CanonicalConfig (metadata ``canonical.config``)."""
    node = (meta.get("canonical") or {}).get("config")
    if not isinstance(node, Mapping):
        raise DatasetError("the dataset metadata holds no canonical.config")
    return build(CanonicalConfig, dict(node), field="canonical")


def dataset_states(path: str, count: int, seed: int = 0, val_fraction: float = 0.1):
    """(states, canonical config): up to ``count`` held-out states of a dataset store, drawn
    evenly over its validation worlds' samples (deterministic in ``seed``)."""
    from autopath_data.dataset import open_dataset

    ds = open_dataset(path)
    _, val = ds.split_by_world(val_fraction, seed)
    idx = np.asarray(val)
    if len(idx) == 0:
        raise DatasetError(f"{path}: the validation split is empty")
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(idx, size=min(count, len(idx)), replace=False))
    rows = ds.get(pick, fields=("pose", "local_goal", "world_index"))
    worlds: dict[int, World] = {}
    out = []
    for pose, goal, w in zip(rows["pose"], rows["local_goal"], rows["world_index"], strict=True):
        w = int(w)
        if w not in worlds:
            worlds[w] = ds.world(w)
        out.append(BenchState(worlds[w], pose.astype(np.float64), goal.astype(np.float64)))
    return out, canonical_from_metadata(ds.metadata)


def world_states(
    world: World,
    count: int,
    seed: int = 0,
    clearance: float = 0.3,
    goal_range: tuple[float, float] = (1.0, 3.5),
) -> list[BenchState]:
    """``count`` random states in ``world``: poses with at least ``clearance`` m to obstacles,
    uniform yaw, goals at a uniform direction and a range in ``goal_range`` (m), in free
    space."""
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = world.bounds
    out: list[BenchState] = []
    tries = 0
    while len(out) < count:
        tries += 1
        if tries > 1000 * max(count, 1):
            raise ConfigError("world", "found too few free poses for the states")
        p = rng.uniform((x0, y0), (x1, y1))
        if world.signed_distance(p[None])[0] < clearance:
            continue
        ang = rng.uniform(-math.pi, math.pi)
        g = p + rng.uniform(*goal_range) * np.array([math.cos(ang), math.sin(ang)])
        if not world.in_bounds(g[None])[0] or world.signed_distance(g[None])[0] < 0.1:
            continue
        out.append(BenchState(world, np.array([p[0], p[1], rng.uniform(-math.pi, math.pi)]), g))
    return out


def run_cycles(planner, states: Iterable[BenchState], speed: float = 0.0) -> list[dict]:
    """One ``plan`` per state (robot moving at ``speed`` m/s along its yaw); a record each:
    ``timings`` (ms), ``feasible``, ``fallback``, ``n_feasible``, ``clearance`` (m, against the
    world), ``scan_clearance`` (m, the planner's own, against the scan), ``progress`` (m, how
    much nearer the goal the trajectory ends than it starts), ``cpu_ms`` (the cycle's CPU time
    on this thread: robust to other processes loading the machine)."""
    from autopath_data.planner.planner import RobotState

    lidar = Lidar(planner.config.canonical.lidar)
    radius = planner.config.platform.footprint_radius
    out = []
    for st in states:
        ranges = lidar.scan(st.world, st.pose[None])[0]
        x, y, yaw = (float(v) for v in st.pose)
        c0 = time.thread_time()
        res = planner.plan(ranges, RobotState(x, y, yaw, v=speed), st.goal)
        cpu = 1e3 * (time.thread_time() - c0)
        clr = float(st.world.signed_distance(res.positions).min()) - radius
        start = float(np.hypot(*(st.goal - st.pose[:2])))
        progress = start - float(np.hypot(*(st.goal - res.positions[-1])))
        out.append({
            "timings": dict(res.timings),
            "cpu_ms": cpu,
            "feasible": bool(res.feasible),
            "fallback": res.fallback,
            "n_feasible": int(res.n_feasible),
            "clearance": clr,
            "scan_clearance": float(res.clearance),
            "progress": progress,
        })  # fmt: skip
    return out


def summarise(records: list[dict]) -> dict:
    """Median / p95 ms per stage, the feasible fraction, the world clearance of the returned
    feasible trajectories (collisions = clearance < 0; ``collision_fraction_all``: of every
    returned trajectory, fallbacks and infeasible mean paths included) and the median progress
    (all cycles)."""
    if not records:
        return {"cycles": 0}
    stages = list(records[0]["timings"])
    t = {s: np.array([r["timings"].get(s, 0.0) for r in records]) for s in stages}
    feas = np.array([r["feasible"] for r in records])
    clr = np.array([r["clearance"] for r in records])
    fc = clr[feas]
    cpu = np.array([r.get("cpu_ms", np.nan) for r in records])
    return {
        "cycles": len(records),
        "cpu_median_ms": float(np.median(cpu)),
        "cpu_p95_ms": float(np.percentile(cpu, 95)),
        "median_ms": {s: float(np.median(v)) for s, v in t.items()},
        "p95_ms": {s: float(np.percentile(v, 95)) for s, v in t.items()},
        "feasible_fraction": float(feas.mean()),
        "mean_feasible_candidates": float(np.mean([r["n_feasible"] for r in records])),
        "clearance_median_m": float(np.median(fc)) if len(fc) else None,
        "clearance_p5_m": float(np.percentile(fc, 5)) if len(fc) else None,
        "collision_fraction": float((fc < 0).mean()) if len(fc) else None,
        "collision_fraction_all": float((clr < 0).mean()),
        "progress_median_m": float(np.median([r["progress"] for r in records])),
        "fallbacks": {k: int(sum(r["fallback"] == k for r in records))
                      for k in ("stop", "least_violating", "keep_last")},
    }  # fmt: skip


def format_summary(name: str, s: Mapping[str, Any]) -> str:
    """A few lines of text for one summary."""
    if not s.get("cycles"):
        return f"{name}: no cycles"
    med, p95 = s["median_ms"], s["p95_ms"]
    stages = "  ".join(f"{k} {med[k]:.1f}" for k in med if k != "total")
    clr = s["clearance_median_m"]
    coll = s["collision_fraction"]
    return (
        f"{name}: {s['cycles']} cycles  total median {med['total']:.1f} ms  p95 "
        f"{p95['total']:.1f} ms (CPU {s['cpu_median_ms']:.1f} / {s['cpu_p95_ms']:.1f} ms)\n"
        f"  stages (median ms): {stages}\n"
        f"  feasible {100 * s['feasible_fraction']:.1f} %  clearance median "
        f"{'-' if clr is None else f'{clr:.3f}'} m  collisions "
        f"{'-' if coll is None else f'{100 * coll:.1f}'} %  progress median "
        f"{s['progress_median_m']:.2f} m"
    )
