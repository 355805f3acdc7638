"""One work unit: one world, exactly ``paths_in_unit`` validated paths and their pairs, one shard.

``run_unit(spec, u)`` is a pure function of (recipe, root seed, run size, u): it builds the
unit's world (seed from the root seed and the world index), draws queries from the unit's own
generator, solves them with the recipe's solver chain (every path fcl-validated), turns each
accepted path into ``poses_per_path`` canonical pairs, and writes shard ``u`` whole. Queries
are over-sampled; when solving or canonicalisation rejects some, more are drawn from the same
generator, so the counts are exact and the result does not depend on who runs the unit.
The first unit of each world also writes that world. Per-stage wall times (s) go into the
returned summary and into ``manifest/unit-<u>.json`` of the store.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from autopath_data.dataset.schema import SAMPLE_FIELDS
from autopath_data.errors import WorldError

STAGES = ("worlds", "queries", "solve", "validate", "canonicalise", "write")
# Pair fields the unit stores (path_index / world_index are set from the unit's plan).
SAMPLE_KEYS = tuple(f for f in SAMPLE_FIELDS if f not in ("path_index", "world_index"))
CANONICAL_REASONS = ("path_too_short", "degenerate", "too_long", "outside_cone", "fit_error")


@dataclass(frozen=True)
class UnitSpec:
    """Everything a worker needs (picklable): the resolved recipe table (overrides applied,
    ``run.seed`` set), the run size (whole shards) and the store location (path or URL)."""

    recipe: dict[str, Any]
    n_paths: int
    out: str

    @property
    def key(self) -> str:
        return json.dumps([self.recipe, self.n_paths, self.out], sort_keys=True, default=str)


class Timer:
    """Accumulates wall seconds per stage."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = dict.fromkeys(STAGES, 0.0)

    @contextmanager
    def __call__(self, stage: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - t0


class _TimedValidator:
    """Wraps the fcl validator to measure the validation stage apart from solving."""

    def __init__(self, inner: Any):
        self.inner = inner
        self.seconds = 0.0

    def validate(self, path, start, goal):
        t0 = time.perf_counter()
        try:
            return self.inner.validate(path, start, goal)
        finally:
            self.seconds += time.perf_counter() - t0


class UnitContext:
    """Per-process state built once per spec: typed configs, solvers, a small world cache."""

    def __init__(self, spec: UnitSpec):
        from autopath_data.pipeline import recipe as rc
        from autopath_data.pipeline.plan import RunPlan

        self.spec = spec
        self.recipe = rc.build_recipe(spec.recipe)
        r = self.recipe
        self.canonical = rc.canonical_config(r)
        self.queries = rc.queries_config(r)
        from autopath_data.canonical.lidar import Lidar

        self.lidar = Lidar(self.canonical.lidar)
        self.path_points = rc.storage_config(r).path_points
        self.poses_per_path = int(getattr(self.canonical, "poses_per_path", 1))
        self.plan = RunPlan(
            n_paths=spec.n_paths,
            paths_per_shard=r.run.paths_per_shard,
            poses_per_path=self.poses_per_path,
            worlds=r.run.worlds,
            paths_per_world=r.run.paths_per_world,
            seed=r.run.seed,
        )
        self.footprint = r.footprint
        self.solvers = [rc.make_chain_solver(r, name) for name in r.solver.chain]
        self.validation = r.solver.validation
        self.speed = rc.speed_config(r)
        self._worlds: dict[int, Any] = {}
        self._writer = None

    def world_seed(self, w: int) -> int:
        ws = self.recipe.world
        return ws.seed_offset + w if ws.seeds == "index" else self.plan.world_seed(w)

    def world(self, w: int):
        if w not in self._worlds:
            from autopath_data.worlds.families import make_world

            ws = self.recipe.world
            self._worlds.clear()  # units of one world are contiguous: keep only the latest
            world = make_world(ws.family, ws.params, self.world_seed(w), ws.resolution)
            labels = self.footprint.free_components(world, margin=self.queries.component_margin)
            self._worlds[w] = (world, self._chain(world), labels)
        return self._worlds[w]

    def _chain(self, world):
        from autopath_data.solvers.chain import SolverChain
        from autopath_data.worlds.collision import PathValidator

        v = self.validation
        validator = _TimedValidator(
            PathValidator(
                world,
                self.footprint,
                start_tol=v.start_tol,
                goal_tol=v.goal_tol,
                spacing=v.spacing,
                clearance=v.clearance,
            )
        )
        return SolverChain(self.solvers, validator, spacing=v.resample, speed=self.speed)

    @property
    def writer(self):
        if self._writer is None:
            from autopath_data.dataset.writer import DatasetWriter

            self._writer = DatasetWriter.open_existing(self.spec.out)
        return self._writer


_CONTEXTS: dict[str, UnitContext] = {}


def context(spec: UnitSpec) -> UnitContext:
    ctx = _CONTEXTS.get(spec.key)
    if ctx is None:
        _CONTEXTS.clear()
        ctx = _CONTEXTS[spec.key] = UnitContext(spec)
        _set_threads(ctx.recipe.run.threads, "neural" in ctx.recipe.solver.chain)
    return ctx


def _set_threads(n: int, torch_needed: bool) -> None:
    # A fixed thread count per unit keeps torch's float reductions identical for any W.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, str(n))
    if torch_needed or "torch" in sys.modules:
        import torch

        torch.set_num_threads(n)


# ---------------------------------------------------------------------------- the unit
def _reason_key(status: str) -> str:
    return str(status) if status else "unknown"


def solve_unit(ctx: UnitContext, u: int, timer: Timer | None = None) -> dict[str, Any]:
    """Compute unit ``u``'s rows (no writing): ``{"samples", "paths", "world_index", ...}``."""
    from autopath_data.canonical.pairs import sample_pairs_batch
    from autopath_data.queries import sample_goals_and_starts

    timer = timer or Timer()
    plan, r = ctx.plan, ctx.recipe
    need = plan.paths_in_unit(u)
    k = ctx.poses_per_path
    w = plan.world_of_unit(u)
    with timer("worlds"):
        world, chain, labels = ctx.world(w)
    rng = plan.unit_rng(u)
    offset = plan.path_offset(u)
    rejected: Counter[str] = Counter()
    mix: Counter[str] = Counter()
    kept_paths: list[dict[str, Any]] = []
    kept_pairs: list[dict[str, np.ndarray]] = []
    pose_rejects: Counter[str] = Counter()
    queries = 0
    yield_rate = 1.0 / r.run.oversample
    for _round in range(r.run.max_rounds):
        short = need - len(kept_paths)
        if short <= 0:
            break
        n_q = max(math.ceil(short / max(yield_rate, 0.05)), 1)
        n_goals = max(math.ceil(n_q / r.run.starts_per_goal), 1)
        spg = math.ceil(n_q / n_goals)  # <= starts_per_goal, spread evenly over the goals
        with timer("queries"):
            starts, goals = sample_goals_and_starts(
                world, ctx.footprint, n_goals, spg, rng, ctx.queries, labels
            )
        queries += len(starts)
        if len(starts) == 0:
            rejected["no_queries"] += 1
            continue
        t0 = time.perf_counter()
        v0 = chain.validator.seconds
        batch = chain.plan(world, starts, goals, ctx.footprint, labels=labels)
        solve_s = time.perf_counter() - t0
        val_s = chain.validator.seconds - v0
        timer.seconds["solve"] += max(solve_s - val_s, 0.0)
        timer.seconds["validate"] += val_s
        ok = np.nonzero(batch.ok)[0]
        for q in np.nonzero(~batch.ok)[0]:
            rejected[_reason_key(batch.status[q])] += 1
        if len(ok) == 0:
            yield_rate = max(yield_rate * 0.5, 0.05)
            continue
        with timer("canonicalise"):
            pairs, cstats = sample_pairs_batch(
                world, [batch.paths[q] for q in ok], rng, ctx.canonical, None, w, ctx.lidar
            )
        for key in CANONICAL_REASONS:
            pose_rejects[key] += int(cstats.get(key, 0))
        rows_of = np.asarray(pairs["path_index"])
        counts = np.bincount(rows_of, minlength=len(ok))
        first_row = np.concatenate([[0], np.cumsum(counts)[:-1]])
        solver_index = np.asarray(batch.extra["solver_index"])
        round_kept = 0
        for m, q in enumerate(ok):
            if len(kept_paths) >= need:
                break
            if counts[m] != k:  # a pose was rejected: drop the whole path, draw more
                rejected["canonical"] += 1
                continue
            rows = slice(first_row[m], first_row[m] + k)
            row = _path_row(batch, q, int(solver_index[q]), w, ctx.path_points, starts[q], goals[q])
            with timer("validate"):
                stored_ok = _stored_points_valid(chain.validator, row)
            if not stored_ok:  # the fixed-count resampling cut a corner into an obstacle
                rejected["stored_resample_collides"] += 1
                continue
            kept_paths.append(row)
            kept_pairs.append({key: pairs[key][rows] for key in SAMPLE_KEYS})
            mix[r.solver.chain[int(solver_index[q])]] += 1
            round_kept += 1
        # Adapt the next round's over-sampling to the yield seen so far (deterministic).
        yield_rate = max(min(round_kept / max(len(starts), 1), 1.0), 0.05)
    if len(kept_paths) < need:
        raise WorldError(
            f"unit {u}: world {w} (seed {ctx.world_seed(w)}) gave {len(kept_paths)} of {need} "
            f"valid paths in {r.run.max_rounds} rounds (rejected: {dict(rejected)}); "
            "raise run.max_rounds or relax [queries]"
        )
    samples, paths = _assemble(kept_paths, kept_pairs, offset, w, k)
    return {
        "samples": samples,
        "paths": paths,
        "world_index": w,
        "world": world,
        "queries": queries,
        "rejected": dict(rejected),
        "solver_mix": dict(mix),
        "canonical_pose_rejects": dict(pose_rejects),
    }


def _path_row(batch, q: int, solver_id: int, w: int, points: int, start, goal) -> dict[str, Any]:
    from autopath_data.solvers.base import resample_by_count

    path = np.asarray(batch.paths[q], dtype=np.float64)
    return {
        "path": path,
        "points": resample_by_count(path, points),
        "start": start,
        "goal": goal,
        "cost": batch.cost[q],
        "length": batch.length[q],
        "min_clearance": batch.min_clearance[q],
        "solver_id": solver_id,
        "world_index": w,
    }


def chord_deviation(path: np.ndarray, points: np.ndarray) -> float:
    """Largest distance (m) of a polyline's vertices from the chords of its resampling.

    ``points`` lie on ``path`` at increasing arc length (``resample_by_count``). Every point of
    the resampled polyline is then within this distance of ``path`` (each chord's normal line
    through a chord point meets the sub-path it replaces), so a path validated with clearance
    c keeps its resampling collision-free whenever the deviation is below c.
    """
    from autopath_data.solvers.base import arclength

    path = np.asarray(path, dtype=np.float64)
    s = arclength(path)
    t = np.linspace(0.0, s[-1], len(points))
    k = np.clip(np.searchsorted(t, s, side="right") - 1, 0, len(points) - 2)
    a, b = points[k], points[k + 1]
    ab = b - a
    u = np.clip(((path - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-300), 0.0, 1.0)
    return float(np.linalg.norm(path - (a + u[:, None] * ab), axis=1).max())


def _stored_points_valid(validator, row: dict[str, Any]) -> bool:
    """True when the stored fixed-count polyline is as collision-free as the validated path:
    by the chord-deviation bound, or else by the same fcl validation."""
    clearance = float(row["min_clearance"])
    if np.isfinite(clearance) and chord_deviation(row["path"], row["points"]) < clearance:
        return True
    ok, _, _ = validator.validate(row["points"], row["start"], row["goal"])
    return bool(ok)


def _assemble(paths: list[dict], pairs: list[dict], offset: int, w: int, k: int):
    n = len(paths)
    out_paths = {
        "points": np.stack([p["points"] for p in paths]).astype(np.float32),
        "start": np.stack([p["start"] for p in paths]).astype(np.float32),
        "goal": np.stack([p["goal"] for p in paths]).astype(np.float32),
        "cost": np.array([p["cost"] for p in paths], np.float32),
        "length": np.array([p["length"] for p in paths], np.float32),
        "min_clearance": np.array([p["min_clearance"] for p in paths], np.float32),
        "solver_id": np.array([p["solver_id"] for p in paths], np.uint8),
        "world_index": np.full(n, w, np.int32),
    }
    samples = {
        key: np.concatenate(
            [np.asarray(pp[key]).reshape(k, *np.shape(pp[key])[1:]) for pp in pairs]
        )
        for key in pairs[0]
    }
    samples["path_index"] = np.repeat(np.arange(offset, offset + n, dtype=np.int64), k)
    samples["world_index"] = np.full(n * k, w, np.int32)
    return samples, out_paths


def run_unit(spec: UnitSpec, u: int) -> dict[str, Any]:
    """Run unit ``u`` and write its shard (and its world if it is the world's first unit)."""
    t_start = time.perf_counter()
    ctx = context(spec)
    timer = Timer()
    res = solve_unit(ctx, u, timer)
    w = res["world_index"]
    worlds = {w: res["world"]} if ctx.plan.units_of_world(w)[:1] == [u] else None
    summary = {
        "unit": u,
        "paths": len(res["paths"]["cost"]),
        "pairs": len(res["samples"]["rho"]),
        "world_index": w,
        "queries": res["queries"],
        "rejected": res["rejected"],
        "solver_mix": res["solver_mix"],
        "canonical_pose_rejects": res["canonical_pose_rejects"],
        "stage_seconds": timer.seconds,
        "pid": os.getpid(),
    }
    with timer("write"):
        ctx.writer.write_shard(u, res["samples"], res["paths"], worlds=worlds)
    summary["stage_seconds"] = dict(timer.seconds)
    summary["seconds"] = time.perf_counter() - t_start
    # After the shard marker: a summary exists only for complete shards (a crash in between
    # loses the summary, never the data).
    ctx.writer.location.put(unit_key(u), json.dumps(summary).encode())
    return summary


def unit_key(u: int) -> str:
    """Store key of unit ``u``'s summary (beside the writer's shard markers)."""
    return f"manifest/unit-{u:06d}.json"
