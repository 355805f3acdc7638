"""Drive a run: resolve the recipe, plan the units, create or resume the store, execute the
pending units, finalize, and return a summary dict (what ``autopath-gen run`` prints).

The resolved recipe (overrides applied, ``run.seed`` set) and the run size are stored in the
dataset metadata; ``--resume`` refuses a store made by a different recipe, seed or size.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

from autopath_data.errors import ConfigError, DatasetError
from autopath_data.pipeline import recipe as rc
from autopath_data.pipeline.executors import Interrupted, run_local, run_ray
from autopath_data.pipeline.plan import RunPlan
from autopath_data.pipeline.unit import STAGES, UnitSpec, unit_key

META_KEY = "pipeline"


@dataclass(frozen=True)
class RunOptions:
    """One ``autopath-gen run`` invocation."""

    recipe: str
    n_paths: int
    out: str
    workers: int = 1
    executor: str = "local"
    ray_address: str | None = None
    seed: int | None = None
    resume: bool = False
    overwrite: bool = False
    overrides: tuple[str, ...] = ()
    progress: bool = True


def resolve(opts: RunOptions) -> tuple[dict[str, Any], rc.Recipe, RunPlan, int]:
    """(resolved recipe table, Recipe, RunPlan, requested paths). Raises ConfigError."""
    table = rc.read_recipe_table(opts.recipe)
    overrides = list(opts.overrides)
    if opts.seed is not None:
        overrides.append(f"run.seed={int(opts.seed)}")
    recipe = rc.build_recipe(table, overrides)
    if opts.n_paths <= 0:
        raise ConfigError("--paths", f"must be > 0, got {opts.n_paths}")
    pps = recipe.run.paths_per_shard
    if opts.n_paths < pps and not recipe.run.paths_per_world:
        pps = opts.n_paths  # one short shard rather than rounding a small run up
    n_paths = math.ceil(opts.n_paths / pps) * pps  # the store holds whole shards
    resolved = rc.resolved_dict(recipe)
    resolved["run"]["paths_per_shard"] = pps
    recipe = rc.build_recipe(resolved)
    canonical = rc.canonical_config(recipe)
    plan = RunPlan(
        n_paths=n_paths,
        paths_per_shard=pps,
        poses_per_path=int(getattr(canonical, "poses_per_path", 1)),
        worlds=recipe.run.worlds,
        paths_per_world=recipe.run.paths_per_world,
        seed=recipe.run.seed,
    )
    return resolved, recipe, plan, opts.n_paths


def _canonical_meta(canonical: Any) -> dict[str, Any]:
    """The writer's canonical metadata (sdf_codec, grid, action_space) plus the whole config."""
    from autopath_data.config import to_dict

    fn = getattr(canonical, "metadata", None)
    if callable(fn):
        return fn()
    x0, y0, x1, y1 = canonical.window
    act = canonical.action
    return {
        "sdf_codec": to_dict(canonical.codec),
        "grid": {"shape": list(canonical.grid), "x": [x0, x1], "y": [y0, y1]},
        "action_space": {
            "n": act.n,
            "r_max": act.r_max,
            "theta_min": act.theta_min,
            "theta_max": act.theta_max,
        },
        "config": to_dict(canonical),
    }


def _layout(recipe: rc.Recipe, plan: RunPlan, cmeta: dict[str, Any]):
    from autopath_data.dataset.writer import DatasetLayout

    n = int(cmeta["action_space"]["n"])
    return DatasetLayout(
        n_shards=plan.n_shards,
        samples_per_shard=plan.paths_per_shard * plan.poses_per_path,
        paths_per_shard=plan.paths_per_shard,
        n_worlds=plan.n_worlds,
        worlds_per_shard=0,
        action_dim=2 * n,
        sdf_shape=tuple(cmeta["grid"]["shape"]),
        **rc.storage_config(recipe).layout_kwargs(),
    )


def _remove_store(out: str) -> None:
    from autopath_data.dataset.reader import Location

    loc = Location(out)
    if not loc.exists():
        return
    if loc.exists("zarr.json"):
        from autopath_data.dataset.reader import open_group

        open_group(loc, "r")  # only ever delete our own datasets
    elif not loc.remote and any(os.scandir(loc.root)):
        raise DatasetError(f"{out}: exists and is not an AutoPath dataset; not deleting it")
    if loc.remote:
        loc.fs.rm(loc.root, recursive=True)
    else:
        shutil.rmtree(loc.root)


def prepare_store(opts: RunOptions, resolved: dict, recipe: rc.Recipe, plan: RunPlan):
    """Create the store (or reopen it with --resume); returns the writer."""
    from autopath_data.dataset.reader import Location
    from autopath_data.dataset.writer import DatasetWriter

    loc = Location(opts.out)
    exists = loc.exists("zarr.json") or (
        loc.exists() and not loc.remote and any(os.scandir(loc.root))
    )
    run_meta = {"recipe_name": str(opts.recipe), "n_paths": plan.n_paths, "seed": plan.seed}
    if exists and opts.resume:
        writer = DatasetWriter.open_existing(opts.out)
        stored = writer.metadata.get(META_KEY, {}).get("run", {})
        if writer.metadata.get("recipe") != json.loads(json.dumps(resolved)) or any(
            stored.get(k) != run_meta[k] for k in ("n_paths", "seed")
        ):
            raise DatasetError(
                f"{opts.out}: cannot resume: the store was made by another recipe, seed or "
                f"--paths (stored: {stored.get('recipe_name')!r}, {stored.get('n_paths')} paths, "
                f"seed {stored.get('seed')})"
            )
        return writer
    if exists and not opts.overwrite:
        raise DatasetError(
            f"{opts.out}: exists; pass --resume to continue it or --overwrite to replace it"
        )
    if exists:
        _remove_store(opts.out)
    canonical = rc.canonical_config(recipe)
    cmeta = _canonical_meta(canonical)
    layout = _layout(recipe, plan, cmeta)
    from autopath_data.config import to_dict

    metadata = {
        "recipe": resolved,
        "canonical": cmeta,
        "footprint": to_dict(recipe.footprint),
        "solvers": list(recipe.solver.chain),
        "seeds": {
            "root": plan.seed,
            "worlds": [_world_seed(recipe, plan, w) for w in range(plan.n_worlds)],
        },
        META_KEY: {"run": run_meta},
    }
    return DatasetWriter.create(opts.out, layout, metadata)


def _world_seed(recipe: rc.Recipe, plan: RunPlan, w: int) -> int:
    ws = recipe.world
    return ws.seed_offset + w if ws.seeds == "index" else plan.world_seed(w)


class Progress:
    """tqdm bar over paths with paths/s, solver mix and failures in the postfix."""

    def __init__(self, total: int, initial: int, enabled: bool):
        self.mix: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(
                total=total, initial=initial, unit="path", dynamic_ncols=True, desc="autopath-gen"
            )

    def update(self, s: dict[str, Any]) -> None:
        self.mix.update(s.get("solver_mix", {}))
        self.rejected.update(s.get("rejected", {}))
        if self.bar is not None:
            tot = max(sum(self.mix.values()), 1)
            mix = " ".join(f"{k}:{100 * v / tot:.0f}%" for k, v in sorted(self.mix.items()))
            self.bar.set_postfix_str(f"{mix} fail:{sum(self.rejected.values())}", refresh=False)
            self.bar.update(s["paths"])

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _aggregate(loc, done: list[int]) -> dict[str, Any]:
    mix: Counter[str] = Counter()
    rejected: Counter[str] = Counter()
    stages: Counter[str] = Counter({k: 0.0 for k in STAGES})
    queries = 0
    seen = 0
    for u in done:
        raw = loc.get(unit_key(u))
        if raw is None:
            continue
        s = json.loads(raw)
        seen += 1
        mix.update(s.get("solver_mix", {}))
        rejected.update(s.get("rejected", {}))
        stages.update(s.get("stage_seconds", {}))
        queries += int(s.get("queries", 0))
    return {
        "solver_mix": dict(mix),
        "rejected": dict(rejected),
        "stage_seconds": dict(stages),
        "queries": queries,
        "units_with_summary": seen,
    }


def schedule(plan: RunPlan, units: list[int]) -> list[int]:
    """Submission order: the first unit of every world, then the second of every world, ...

    Units started together then belong to different worlds, so per-world set-up (a neural
    time field's training, cached on disk by world hash) is not done twice at once. The
    order never changes the output (a unit depends only on its index).
    """
    rank: dict[int, int] = {}
    keyed = []
    for u in sorted(units):
        w = plan.world_of_unit(u)
        keyed.append((rank.get(w, 0), w, u))
        rank[w] = rank.get(w, 0) + 1
    return [u for _, _, u in sorted(keyed)]


def _check_index_seeds(recipe: rc.Recipe, plan: RunPlan) -> None:
    """With ``world.seeds = "index"`` the last world must exist (e.g. BARN has 300)."""
    ws = recipe.world
    if ws.seeds != "index":
        return
    from autopath_data.errors import AutoPathError
    from autopath_data.worlds.families import make_world

    last = ws.seed_offset + plan.n_worlds - 1
    try:
        make_world(ws.family, ws.params, last, ws.resolution)
    except AutoPathError as e:
        raise ConfigError(
            "world.seeds",
            f"this run needs {plan.n_worlds} worlds (seeds {ws.seed_offset}..{last}) but "
            f"{ws.family} world {last} cannot be built: {e}",
        ) from None


def run(opts: RunOptions) -> dict[str, Any]:
    """Run (or resume) a recipe into ``opts.out``; returns the summary dict."""
    t0 = time.perf_counter()
    if opts.executor not in ("local", "ray"):
        raise ConfigError("--executor", f"must be 'local' or 'ray', got {opts.executor!r}")
    resolved, recipe, plan, requested = resolve(opts)
    _check_index_seeds(recipe, plan)
    writer = prepare_store(opts, resolved, recipe, plan)
    done_before = set(writer.completed_shards())
    pending = schedule(plan, [u for u in range(plan.n_shards) if u not in done_before])
    spec = UnitSpec(recipe=resolved, n_paths=plan.n_paths, out=opts.out)
    progress = Progress(plan.n_paths, len(done_before) * plan.paths_per_shard, opts.progress)
    ran: list[dict[str, Any]] = []

    def on_result(s: dict[str, Any]) -> None:
        ran.append(s)
        progress.update(s)

    interrupted = False
    try:
        if opts.executor == "ray":
            run_ray(spec, pending, opts.workers, on_result, address=opts.ray_address)
        else:
            run_local(spec, pending, opts.workers, on_result)
    except Interrupted:
        interrupted = True
    finally:
        progress.close()
    done = writer.completed_shards()
    agg = _aggregate(writer.location, done)
    wall = time.perf_counter() - t0
    meta_extra = {
        "run": {"recipe_name": str(opts.recipe), "n_paths": plan.n_paths, "seed": plan.seed},
        "requested_paths": requested,
        "solver_mix": agg["solver_mix"],
        "rejected": agg["rejected"],
        "queries": agg["queries"],
        "stage_seconds": {k: round(v, 3) for k, v in agg["stage_seconds"].items()},
        "last_invocation": {
            "workers": opts.workers,
            "executor": opts.executor,
            "units": len(ran),
            "wall_seconds": round(wall, 3),
        },
    }
    meta = writer.metadata
    if not interrupted and len(done) == plan.n_shards:
        writer.metadata = {**meta, META_KEY: meta_extra}
        writer.finalize()
    size = writer.location.size_bytes()
    paths_run = sum(s["paths"] for s in ran)
    return {
        "out": opts.out,
        "interrupted": interrupted,
        "n_paths": plan.n_paths,
        "requested_paths": requested,
        "paths": len(done) * plan.paths_per_shard,
        "pairs": len(done) * plan.paths_per_shard * plan.poses_per_path,
        "n_shards": plan.n_shards,
        "shards_done": len(done),
        "units_run": len(ran),
        "units_skipped": len(done_before),
        "wall_seconds": wall,
        "paths_per_second": paths_run / wall if wall > 0 else 0.0,
        "bytes": size,
        "bytes_per_pair": size / max(len(done) * plan.paths_per_shard * plan.poses_per_path, 1),
        "solver_mix": agg["solver_mix"],
        "rejected": agg["rejected"],
        "stage_seconds": agg["stage_seconds"],
        "units": ran,
    }
