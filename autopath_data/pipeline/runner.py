"""Drive a run: resolve the recipe (with its run plan), create or resume the store, execute the
pending units, finalize, and return a summary dict (what ``autopath-gen run`` prints).

The recipe is resolved once (:meth:`Recipe.resolve`); the driver, every unit and the metadata
read that one object. Its table (overrides applied, ``run.seed`` set) and the run size are
stored in the dataset metadata; ``--resume`` refuses a store made by a different recipe, seed
or size.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

from autopath_data.config import check_range, to_dict
from autopath_data.dataset import store as st
from autopath_data.dataset.reader import Location
from autopath_data.dataset.writer import DatasetLayout, DatasetWriter
from autopath_data.errors import AutoPathError, ConfigError, DatasetError
from autopath_data.pipeline import executors as ex
from autopath_data.pipeline import recipe as rc
from autopath_data.pipeline.executors import Interrupted, run_local, run_ray, signals_interrupt
from autopath_data.pipeline.plan import RunPlan, check_paths
from autopath_data.pipeline.unit import STAGES, UnitSpec, optional_fields, stage_label, unit_key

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
    break_lease: bool = False
    ray_retries: int = 3  # reruns of a Ray task whose worker died
    ray_logs: bool = True  # the Ray workers' output shows in the driver's terminal

    def check(self) -> None:
        """ConfigError naming the flag for an option out of range (before any file is read)."""
        if self.executor not in ("local", "ray"):
            raise ConfigError("--executor", f"must be 'local' or 'ray', got {self.executor!r}")
        check_range(self.ray_retries, "--ray-retries", 0, 100)


def resolve(opts: RunOptions) -> rc.Recipe:
    """The run's recipe, resolved with its plan (``recipe.plan``). Raises ConfigError."""
    check_paths(opts.n_paths, "--paths")  # > 0 and <= 10**9: refused before any file is read
    table = rc.read_recipe_table(opts.recipe)
    return rc.Recipe.resolve(table, opts.overrides, n_paths=opts.n_paths, seed=opts.seed)


def _layout(recipe: rc.Recipe):
    plan = recipe.plan
    return DatasetLayout(
        n_shards=plan.n_shards,
        samples_per_shard=plan.paths_per_shard * plan.poses_per_path,
        paths_per_shard=plan.paths_per_shard,
        n_worlds=plan.n_worlds,
        worlds_per_shard=0,
        action_dim=2 * recipe.canonical.action.n,
        sdf_shape=tuple(recipe.canonical.grid),
        optional_fields=optional_fields(recipe),  # the recipe's optional arrays (none by default)
        **recipe.storage.layout_kwargs(),
    )


def prepare_store(opts: RunOptions, recipe: rc.Recipe):
    """Take the store's lease, then create the store (or reopen it with --resume).

    Returns ``(writer, lease)``; the caller releases the lease. Nothing is created, changed or
    deleted unless the location is absent, empty, or (--overwrite / --resume) our own store.
    """

    loc = Location(opts.out)

    def check(state: st.StoreState) -> None:
        if state in (st.StoreState.FOREIGN, st.StoreState.FILE):
            raise DatasetError(st.describe(loc, state))
        if state is st.StoreState.OURS and not (opts.resume or opts.overwrite):
            raise DatasetError(
                f"{opts.out}: exists; pass --resume to continue it or --overwrite to replace it"
            )

    held = st.read_lease(loc)
    if held is not None and held.stale_reason() is None:
        raise DatasetError(st.in_use(loc, held))
    before = st.store_state(loc)
    check(before)
    lease = st.Lease.acquire(loc, run_id=st.new_id(), break_stale=opts.break_lease)
    try:
        state = st.store_state(loc)  # again, now that no other run of ours can change it
        check(state)
        if state is st.StoreState.OURS and opts.resume:
            writer = _reopen(opts, recipe)
            lease.set_run_id(writer.run_id or "")
        else:
            writer = _create(opts, recipe, lease)
    except BaseException:
        lease.release()
        if before is st.StoreState.ABSENT and not loc.remote:
            try:
                os.rmdir(loc.root)  # the folder the lease made, if it is still empty
            except OSError:
                pass
        raise
    return writer, lease


def _same_recipe(stored: Any, recipe: rc.Recipe) -> bool:
    """True when a store's recipe is ``recipe.to_table()`` (as JSON). A store made before a
    solver was registered lacks that solver's table: it counts as an empty one."""
    table = json.loads(json.dumps(recipe.to_table()))
    if isinstance(stored, dict) and isinstance(stored.get("solver"), dict):
        solver = stored["solver"]
        missing = {k: {} for k, v in recipe.solver.tables.items() if not v and k not in solver}
        stored = {**stored, "solver": {**solver, **missing}}
    return stored == table


def _reopen(opts: RunOptions, recipe: rc.Recipe):
    plan = recipe.plan
    writer = DatasetWriter.open_existing(opts.out)
    stored = writer.metadata.get(META_KEY, {}).get("run", {})
    if not _same_recipe(writer.metadata.get("recipe"), recipe) or any(
        stored.get(k) != v for k, v in (("n_paths", plan.n_paths), ("seed", plan.seed))
    ):
        raise DatasetError(
            f"{opts.out}: cannot resume: the store was made by another recipe, seed or "
            f"--paths (stored: {stored.get('recipe_name')!r}, {stored.get('n_paths')} paths, "
            f"seed {stored.get('seed')})"
        )
    foreign = writer.foreign_markers()
    if foreign["shard"] or foreign["world"]:
        raise DatasetError(
            f"{opts.out}: cannot resume: shards {foreign['shard'][:10]} / worlds "
            f"{foreign['world'][:10]} were written by another run than this store's "
            f"(run_id {writer.run_id}); two runs were mixed: start again with --overwrite"
        )
    return writer


def _run_meta(opts: RunOptions, plan: RunPlan) -> dict[str, Any]:
    return {"recipe_name": str(opts.recipe), "n_paths": plan.n_paths, "seed": plan.seed}


def _create(opts: RunOptions, recipe: rc.Recipe, lease):
    plan = recipe.plan
    metadata = {
        "run_id": lease.info.run_id,
        "recipe": recipe.to_table(),
        "canonical": recipe.canonical.metadata(),
        "footprint": to_dict(recipe.footprint),
        "solvers": list(recipe.solver.chain),
        "seeds": {"root": plan.seed, "worlds": plan.world_seeds()},
        META_KEY: {"run": _run_meta(opts, plan)},
    }
    return DatasetWriter.create(opts.out, _layout(recipe), metadata, overwrite=True, lease=lease)


def _redraw_seconds(stream: Any) -> float:
    """tqdm's ``mininterval``: 0.2 s on a terminal, 30 s elsewhere (a CI log gets a line every
    30 s, not five a second)."""
    try:
        return 0.2 if stream.isatty() else 30.0
    except (AttributeError, ValueError):
        return 30.0


class Progress:
    """tqdm bar over paths: the paths of complete shards plus those done in running ones
    (:meth:`running`, from the executor's progress channel), with paths/s, the solver mix,
    failures and what the running units do in the postfix. The count never goes back and ends
    at the run's total (a running unit reports fewer paths than its shard holds; its summary
    gives the exact count). Without ``enabled`` it shows nothing."""

    def __init__(self, total: int, initial: int, enabled: bool, file: Any = None):
        self.total = int(total)
        self.done = int(initial)  # paths of complete shards
        self.shown = int(initial)
        self.units: dict[int, tuple[int, int]] = {}  # running unit -> (paths, stage code)
        self.mix: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.bar = None
        if enabled:
            stream = file if file is not None else sys.stderr
            self.bar = _bar(
                total=total,
                initial=initial,
                unit="path",
                dynamic_ncols=True,
                desc="autopath-gen",
                file=stream,
                mininterval=_redraw_seconds(stream),
                miniters=0,  # redraw on any update (the clock and the stages move too)
            )

    def update(self, s: dict[str, Any]) -> None:
        """Unit ``s["unit"]`` finished with summary ``s``."""
        self.units.pop(s.get("unit"), None)
        self.done += int(s["paths"])
        self.mix.update(s.get("solver_mix", {}))
        self.rejected.update(s.get("rejected", {}))
        self._draw()

    def running(self, units: dict[int, tuple[int, int]]) -> None:
        """The units running now: ``{unit: (paths done, stage code)}``."""
        self.units = dict(units)
        self._draw()

    def _draw(self) -> None:
        n = min(self.total, self.done + sum(p for p, _ in self.units.values()))
        delta = max(n - self.shown, 0)
        self.shown += delta
        if self.bar is not None:
            try:
                self.bar.set_postfix_str(self._postfix(), refresh=False)
                self.bar.update(delta)
            except Exception:  # e.g. stderr closed: the run goes on without a bar
                self.bar = None

    def _postfix(self) -> str:
        tot = max(sum(self.mix.values()), 1)
        mix = " ".join(f"{k}:{100 * v / tot:.0f}%" for k, v in sorted(self.mix.items()))
        text = f"{mix} fail:{sum(self.rejected.values())}".strip()
        stages = Counter(x for _, c in self.units.values() if (x := stage_label(c)))
        if stages:
            text += " | " + " ".join(f"{k}:{v}" for k, v in sorted(stages.items()))
        return text

    def close(self) -> None:
        if self.bar is not None:
            try:
                self.bar.close()
            except Exception:
                pass
            self.bar = None


def _bar(**kwargs: Any) -> Any:
    """A tqdm bar, or None when it cannot even start (e.g. stderr closed)."""
    try:
        from tqdm import tqdm

        return tqdm(**kwargs)
    except Exception:
        return None


def _finalize(writer: DatasetWriter, shards: int, enabled: bool) -> None:
    """``writer.finalize`` with a bar over the shards it reads for the stats."""
    bar = None
    if enabled:
        bar = _bar(
            total=shards,
            desc="finalize",
            unit="shard",
            leave=False,
            file=sys.stderr,
            mininterval=_redraw_seconds(sys.stderr),
        )
    if bar is None:
        writer.finalize()
        return

    def step(k: int) -> None:
        try:
            bar.update(k)
        except Exception:  # a bar that cannot draw never stops the finalize
            bar.disable = True

    try:
        writer.finalize(progress=step)
    finally:
        try:
            bar.close()
        except Exception:
            pass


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

    Units started together then belong to different worlds, so per-world set-up (e.g. a
    solver's training on the world, cached on disk by world hash) is not done twice at once. The
    order never changes the output (a unit depends only on its index).
    """
    rank: dict[int, int] = {}
    keyed = []
    for u in sorted(units):
        w = plan.world_of_unit(u)
        keyed.append((rank.get(w, 0), w, u))
        rank[w] = rank.get(w, 0) + 1
    return [u for _, _, u in sorted(keyed)]


def _check_index_seeds(recipe: rc.Recipe) -> None:
    """With ``world.seeds = "index"`` the last world must exist (e.g. BARN has 300)."""
    ws, plan = recipe.world, recipe.plan
    if ws.seeds != "index":
        return

    last = plan.n_worlds - 1
    try:
        recipe.make_world(last)
    except AutoPathError as e:
        raise ConfigError(
            "world.seeds",
            f"this run needs {plan.n_worlds} worlds (seeds {ws.seed_offset}.."
            f"{plan.world_seed(last)}) but {ws.family} world {plan.world_seed(last)} cannot be "
            f"built: {e}",
        ) from None


def run(opts: RunOptions) -> dict[str, Any]:
    """Run (or resume) a recipe into ``opts.out``; returns the summary dict."""
    t0 = time.perf_counter()
    opts.check()
    recipe = resolve(opts)
    _check_index_seeds(recipe)
    with signals_interrupt() as caught:
        writer, lease = prepare_store(opts, recipe)
        try:
            lease.start_heartbeat()
            result = _execute(opts, recipe, writer, lease.token, t0)
        finally:
            lease.release()
    result["signal"] = caught.signum
    return result


def _execute(opts: RunOptions, recipe: rc.Recipe, writer, token, t0) -> dict[str, Any]:
    plan, requested = recipe.plan, opts.n_paths
    done_before = set(writer.completed_shards())
    pending = schedule(plan, [u for u in range(plan.n_shards) if u not in done_before])
    spec = UnitSpec(recipe=recipe, out=opts.out, lease_token=token)
    progress = Progress(plan.n_paths, len(done_before) * plan.paths_per_shard, opts.progress)
    ran: list[dict[str, Any]] = []

    def on_result(s: dict[str, Any]) -> None:
        ran.append(s)
        progress.update(s)

    # progress within running units only when there is a bar to show it
    on_progress = progress.running if progress.bar is not None else None
    interrupted = False
    try:
        if opts.executor == "ray":
            run_ray(
                spec,
                pending,
                opts.workers,
                on_result,
                address=opts.ray_address,
                max_retries=opts.ray_retries,
                log_to_driver=opts.ray_logs,
                on_progress=on_progress,
                progress_every=ex.PROGRESS_EVERY,
            )
        else:
            run_local(
                spec,
                pending,
                opts.workers,
                on_result,
                on_progress=on_progress,
                progress_every=ex.PROGRESS_EVERY,
            )
    except Interrupted:
        interrupted = True
    finally:
        progress.close()
    done = writer.completed_shards()
    agg = _aggregate(writer.location, done)
    wall = time.perf_counter() - t0
    meta_extra = {
        "run": _run_meta(opts, plan),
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
        _finalize(writer, len(done), opts.progress)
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
