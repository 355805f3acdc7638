"""One work unit: one world, exactly ``paths_in_unit`` validated paths and their pairs, one shard.

``run_unit(spec, u)`` is a pure function of (resolved recipe, u): it builds the
unit's world (seed from the root seed and the world index), draws queries from the unit's own
generator, solves them with the recipe's solver chain (every path fcl-validated), turns each
accepted path into ``poses_per_path`` canonical pairs, and writes shard ``u`` whole. Queries
are over-sampled; when solving or canonicalisation rejects some, more are drawn from the same
generator, so the counts are exact and the result does not depend on who runs the unit.
The first unit of each world also writes that world. Per-stage wall times (s) go into the
returned summary and into ``manifest/unit-<u>.json`` of the store. ``solve_unit`` computes a
unit's rows without writing them (:class:`UnitRows`).

A unit may report how far it is to the driver while it runs (:class:`UnitProgress`, a side
channel: what it reports never changes what the unit computes or stores).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections import Counter
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from autopath_data.errors import WorldError
from autopath_data.fields import fields

if TYPE_CHECKING:
    from autopath_data.pipeline.recipe import Recipe
    from autopath_data.worlds.world import World

STAGES = ("worlds", "queries", "solve", "validate", "canonicalise", "write")
# What a solver reports inside the solve stage (``solvers.base.ProgressCallback`` phases),
# sent as stage codes after STAGES' own: one per phase and tenth done (``stage_label``).
SOLVE_PHASES = ("train", "descend", "alternatives", "repair", "relax", "ompl", "fmm")
_DETAIL = len(STAGES) + 1  # the first solve-detail code
MAX_STAGE_CODE = _DETAIL + 11 * len(SOLVE_PHASES) - 1  # fits the pool's int8 channel


def stage_label(code: int) -> str:
    """What a unit's stage code says: a stage of STAGES (``"solve"``), a solver's phase in
    the solve stage (``"solve: train 40%"``), or ``""`` (0: not running, or unknown)."""
    if 0 < code < _DETAIL:
        return STAGES[code - 1]
    if _DETAIL <= code <= MAX_STAGE_CODE:
        phase, tenths = divmod(code - _DETAIL, 11)
        return f"solve: {SOLVE_PHASES[phase]} {10 * tenths}%"
    return ""


# Pair fields the unit stores from canonical pairs; the index fields (path_index, world_index)
# are set from the unit's plan. (A recipe can add optional ones: ``optional_fields``.)
SAMPLE_KEYS = tuple(f.name for f in fields("samples") if f.index is None)
CANONICAL_REASONS = ("path_too_short", "degenerate", "too_long", "outside_cone", "fit_error")
# Reject reasons counted only when their setting is on (a run without it reports as before).
OPTIONAL_REASONS = {"action_collision": "check_actions", "featureless": "reject_featureless"}


def optional_fields(recipe: Recipe) -> tuple[str, ...]:
    """Keys of the optional arrays (schema ``optional``) a run of ``recipe`` stores:
    ``samples/goal_direction`` with ``canonical.goal_direction``; ``paths/reference_time`` and
    ``paths/optimality_ratio`` with ``solver.validation.reference_time``. None by default."""
    out = []
    if recipe.canonical.goal_direction:
        out.append("samples/goal_direction")
    if recipe.solver.validation.reference_time:
        out += ["paths/reference_time", "paths/optimality_ratio"]
    return tuple(out)


def chain_reference_is_exact(recipe: Recipe) -> bool:
    """True when the chain's ``extra["reference_time"]`` is the 4x exact-SDF optimum of
    ``solvers.reference`` (docs/solvers.md, "Optimality"): the chain's FMM solves with
    ``refine >= 4``, ``exact_sdf``, ``margin = 0`` and ``inside_bounds``. Otherwise a unit that
    stores the reference computes it with ``solvers.reference.Reference`` (one 4x solve per
    goal)."""
    if "fmm" not in recipe.solver.chain:
        return False
    c = recipe.solver.config("fmm")
    return c.refine >= 4 and bool(c.exact_sdf) and c.margin == 0 and bool(c.inside_bounds)


class Rejected(StrEnum):
    """Why a unit dropped a query besides the solvers' own statuses (``rejected`` counts)."""

    NO_QUERIES = "no_queries"  # a round drew no query at all
    CANONICAL = "canonical"  # a pose of the path was rejected by the canonical transform
    STORED_RESAMPLE_COLLIDES = "stored_resample_collides"  # the stored polyline cuts a corner
    # solver.validation.reference_time: the 4x reference grid closes the path's passage
    NO_REFERENCE = "no_reference"
    # canonical.dedupe_radius: a pose (nearly) repeats one already kept in the unit
    DUPLICATE_POSE = "duplicate_pose"
    # solver.validation.max_optimality_ratio: the path costs too much over the reference
    SUBOPTIMAL = "suboptimal"


@dataclass(frozen=True)
class UnitSpec:
    """Everything a worker needs (picklable): the recipe resolved for the run (its ``plan``
    holds the run size, whole shards) and the store location (path or URL)."""

    recipe: Recipe
    out: str
    lease_token: str | None = None  # the run's lease: checked before every shard and marker

    def __post_init__(self) -> None:
        if self.recipe.plan is None:
            raise ValueError("UnitSpec needs a recipe resolved with n_paths (a run plan)")

    @property
    def n_paths(self) -> int:
        return self.recipe.plan.n_paths

    @property
    def key(self) -> str:
        return json.dumps(
            [self.recipe.to_table(), self.n_paths, self.out, self.lease_token],
            sort_keys=True,
            default=str,
        )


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


# A unit's progress as the driver sees it: ``sink(unit, paths, stage)`` (stage: 1 + the index in
# STAGES of what the unit does now, a solve-detail code up to MAX_STAGE_CODE, 0 when it is not
# running; ``stage_label`` reads it).
ProgressSink = Callable[[int, int, int], None]


class UnitProgress:
    """How far a running unit is, sent through ``sink(unit, paths, stage)`` at most every
    ``every`` seconds and at each change of stage (a side channel: it never changes what the
    unit computes or stores).

    ``paths`` counts the unit's paths so far: a path counts half once the chain has solved and
    fcl-validated it (a round's share capped at what the round still needs), whole once its
    poses are canonicalised and kept. It never decreases and stays below ``need``: the exact
    count is the unit's summary, which the driver gets when the shard is written. A sink that
    raises is switched off for the rest of the unit: progress never fails a run. Without a sink
    every method returns at once."""

    def __init__(self, sink: ProgressSink | None, unit: int, need: int, every: float = 0.2):
        self.sink, self.unit, self.every = sink, int(unit), float(every)
        self.cap = max(int(need) - 1, 0)
        self.paths = 0
        self.stage = 0
        self._last = -math.inf
        self._base = self._room = self._valid = 0

    def set_stage(self, stage: str) -> None:
        """The unit starts ``stage`` (one of STAGES): sent now, not throttled."""
        code = STAGES.index(stage) + 1
        if code != self.stage:
            self.stage = code
            self._send(force=True)

    def solver(self, phase: str, done: int, total: int) -> None:
        """A solver's ``(phase, done, total)`` inside the solve stage: sent as that phase's
        tenth done (:func:`stage_label`), a new phase at once, a new tenth throttled; phases
        not in SOLVE_PHASES are not shown."""
        if phase not in SOLVE_PHASES:
            return
        tenths = min(max(10 * done // total, 0), 10) if total > 0 else 10
        code = _DETAIL + 11 * SOLVE_PHASES.index(phase) + tenths
        if code == self.stage:
            return
        same_phase = (
            self.stage >= _DETAIL and (self.stage - _DETAIL) // 11 == (code - _DETAIL) // 11
        )
        self.stage = code
        self._send(force=not same_phase)

    def start_round(self, kept: int, short: int) -> None:
        """A round starts with ``kept`` paths kept and ``short`` still needed."""
        self._base, self._room, self._valid = kept, short, 0

    def valid(self) -> None:
        """The chain found one more valid path in this round (half a path done)."""
        self._valid += 1
        self.advance(self._base + min(self._valid, self._room) // 2)

    def advance(self, paths: int) -> None:
        """At least ``paths`` paths of the unit are done."""
        if paths > self.paths:
            self.paths = min(int(paths), self.cap)
        self._send()

    def _send(self, force: bool = False) -> None:
        if self.sink is None:
            return
        now = time.monotonic()
        if not force and now - self._last < self.every:
            return
        self._last = now
        try:
            self.sink(self.unit, self.paths, self.stage)
        except Exception:  # a broken channel only loses the progress display
            self.sink = None


class _TimedValidator:
    """Wraps the fcl validator to measure the validation stage apart from solving."""

    def __init__(self, inner: Any):
        self.inner = inner
        self.seconds = 0.0
        self.on_valid: Any = None  # called after each valid path while the chain plans

    def validate(self, path, start, goal):
        t0 = time.perf_counter()
        try:
            out = self.inner.validate(path, start, goal)
        finally:
            self.seconds += time.perf_counter() - t0
        if self.on_valid is not None and out[0]:
            self.on_valid()
        return out


class UnitContext:
    """Per-process state built once per spec: the chain's solvers, the LiDAR, a world cache."""

    def __init__(self, spec: UnitSpec):
        from autopath_data.canonical.lidar import Lidar

        self.spec = spec
        self.recipe = r = spec.recipe
        self.plan = r.plan
        self.canonical = r.canonical
        self.queries = r.queries
        self.lidar = Lidar(self.canonical.lidar)
        self.path_points = r.storage.path_points
        self.poses_per_path = self.plan.poses_per_path
        self.footprint = r.footprint
        self.solvers = r.solver.make_solvers()
        self.validation = r.solver.validation
        self.speed = r.solver.speed
        self.optional = optional_fields(r)
        self.sample_keys = tuple(
            f.name for f in fields("samples", self.optional) if f.index is None
        )
        self.store_reference = bool(r.solver.validation.reference_time)
        self.max_ratio = float(r.solver.validation.max_optimality_ratio)
        self.chain_reference_exact = chain_reference_is_exact(r)
        self._worlds: dict[int, Any] = {}
        self._reference: tuple[int, Any] | None = None
        self._writer = None

    def world(self, w: int):
        if w not in self._worlds:
            self._worlds.clear()  # units of one world are contiguous: keep only the latest
            world = self.recipe.make_world(w)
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
        return SolverChain(
            self.solvers,
            validator,
            spacing=v.resample,
            speed=self.speed,
            cost_resolution=v.cost_resolution,
            fallback_invalid=v.fallback_invalid,
        )

    def reference(self, w: int, world):
        """World ``w``'s ``solvers.reference.Reference`` (4x, exact SDF), cached per world."""
        if self._reference is None or self._reference[0] != w:
            from autopath_data.solvers.reference import Reference, ReferenceConfig

            self._reference = None  # free the previous world's grid first
            cfg = ReferenceConfig(speed=self.speed, refine=4)
            self._reference = (w, Reference(world, self.footprint, cfg))
        return self._reference[1]

    @property
    def writer(self):
        if self._writer is None:
            from autopath_data.dataset.writer import DatasetWriter

            self._writer = DatasetWriter.open_existing(self.spec.out)
            if self.spec.lease_token is not None:
                from functools import partial

                from autopath_data.dataset.store import verify_lease

                self._writer.guard = partial(
                    verify_lease, self._writer.location, self.spec.lease_token
                )
        return self._writer


_CONTEXTS: dict[str, UnitContext] = {}


def context(spec: UnitSpec) -> UnitContext:
    ctx = _CONTEXTS.get(spec.key)
    if ctx is None:
        _CONTEXTS.clear()
        ctx = _CONTEXTS[spec.key] = UnitContext(spec)
        _set_threads(ctx.recipe.run.threads, ctx.recipe.solver.needs_torch)
    return ctx


def _set_threads(n: int, torch_needed: bool) -> None:
    # A fixed thread count per unit keeps torch's float reductions identical for any W.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, str(n))
    if torch_needed or "torch" in sys.modules:
        import torch

        torch.set_num_threads(n)


# ---------------------------------------------------------------------------- the unit
@dataclass
class UnitRows:
    """Unit ``u``'s rows, computed but not written: ``samples`` / ``paths`` (one array per
    stored field), the world they come from, and what it took (``queries`` drawn, ``rejected``
    counts by solver status or :class:`Rejected` reason, ``solver_mix`` paths per solver name,
    ``canonical_pose_rejects`` by reason)."""

    samples: dict[str, np.ndarray]
    paths: dict[str, np.ndarray]
    world_index: int
    world: World
    queries: int
    rejected: dict[str, int]
    solver_mix: dict[str, int]
    canonical_pose_rejects: dict[str, int]

    @property
    def n_paths(self) -> int:
        return len(self.paths["cost"])

    @property
    def n_pairs(self) -> int:
        return len(self.samples["rho"])


def _reason_key(status: Any) -> str:
    """A status (a str, or a str enum) as the plain string counted in ``rejected``."""
    return str(getattr(status, "value", status)) if status else "unknown"


def solve_unit(
    ctx: UnitContext, u: int, timer: Timer | None = None, progress: UnitProgress | None = None
) -> UnitRows:
    """Compute unit ``u``'s rows (no writing); ``progress`` hears how far it is."""
    from autopath_data.canonical.pairs import sample_pairs_batch
    from autopath_data.queries import sample_goals_and_starts

    timer = timer or Timer()
    plan, r = ctx.plan, ctx.recipe
    need = plan.paths_in_unit(u)
    progress = progress or UnitProgress(None, u, need)
    k = ctx.poses_per_path
    w = plan.world_of_unit(u)
    progress.set_stage("worlds")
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
    seen = _KeptPoses(need * k, ctx.canonical.dedupe_radius, ctx.canonical.dedupe_angle)
    for _round in range(r.run.max_rounds):
        short = need - len(kept_paths)
        if short <= 0:
            break
        n_q = max(math.ceil(short / max(yield_rate, 0.05)), 1)
        n_goals = max(math.ceil(n_q / r.run.starts_per_goal), 1)
        spg = math.ceil(n_q / n_goals)  # <= starts_per_goal, spread evenly over the goals
        progress.set_stage("queries")
        with timer("queries"):
            starts, goals = sample_goals_and_starts(
                world, ctx.footprint, n_goals, spg, rng, ctx.queries, labels
            )
        queries += len(starts)
        if len(starts) == 0:
            rejected[Rejected.NO_QUERIES.value] += 1
            continue
        t0 = time.perf_counter()
        v0 = chain.validator.seconds
        progress.start_round(len(kept_paths), short)
        progress.set_stage("solve")
        chain.validator.on_valid = progress.valid if progress.sink is not None else None
        solver_progress = progress.solver if progress.sink is not None else None
        try:
            batch = chain.plan(
                world, starts, goals, ctx.footprint, labels=labels, progress=solver_progress
            )
        finally:
            chain.validator.on_valid = None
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
        # canonical.check_actions: every kept action is also swept by the chain's fcl validator
        check_actions = ctx.canonical.check_actions
        progress.set_stage("canonicalise")
        with timer("canonicalise"):
            pairs, cstats = sample_pairs_batch(
                world, [batch.paths[q] for q in ok], rng, ctx.canonical, None, w, ctx.lidar,
                validator=chain.validator.inner if check_actions else None,
                check_spacing=chain.spacing,
            )  # fmt: skip
        for key in CANONICAL_REASONS:
            pose_rejects[key] += int(cstats.get(key, 0))
        for key, setting in OPTIONAL_REASONS.items():  # counted only when their check runs
            if getattr(ctx.canonical, setting):
                pose_rejects[key] += int(cstats.get(key, 0))
        rows_of = np.asarray(pairs["path_index"])
        counts = np.bincount(rows_of, minlength=len(ok))
        ref_t = None
        if ctx.store_reference:
            progress.set_stage("solve")
            with timer("solve"):
                ref_t = _reference_times(ctx, w, world, batch, starts, goals, ok, counts, k)
        first_row = np.concatenate([[0], np.cumsum(counts)[:-1]])
        solver_index = np.asarray(batch.extra["solver_index"])
        round_kept = 0
        for m, q in enumerate(ok):
            if len(kept_paths) >= need:
                break
            if counts[m] != k:  # a pose was rejected: drop the whole path, draw more
                rejected[Rejected.CANONICAL.value] += 1
                continue
            rows = slice(first_row[m], first_row[m] + k)
            if seen.repeats(pairs["pose"][rows], pairs["frame_yaw"][rows]):
                rejected[Rejected.DUPLICATE_POSE.value] += 1
                continue
            row = _path_row(batch, q, int(solver_index[q]), w, ctx.path_points, starts[q], goals[q])
            if ref_t is not None:
                if not (np.isfinite(ref_t[q]) and ref_t[q] > 0):
                    rejected[Rejected.NO_REFERENCE.value] += 1
                    continue
                row["reference_time"] = ref_t[q]
                row["optimality_ratio"] = row["cost"] / ref_t[q]
                if 0 < ctx.max_ratio < row["optimality_ratio"]:
                    rejected[Rejected.SUBOPTIMAL.value] += 1
                    continue
            with timer("validate"):
                stored_ok = _stored_points_valid(chain.validator, row)
            if not stored_ok:  # the fixed-count resampling cut a corner into an obstacle
                rejected[Rejected.STORED_RESAMPLE_COLLIDES.value] += 1
                continue
            kept_paths.append(row)
            kept_pairs.append({key: pairs[key][rows] for key in ctx.sample_keys})
            seen.add(pairs["pose"][rows], pairs["frame_yaw"][rows])
            mix[r.solver.chain[int(solver_index[q])]] += 1
            round_kept += 1
        progress.advance(len(kept_paths))
        # Adapt the next round's over-sampling to the yield seen so far (deterministic).
        yield_rate = max(min(round_kept / max(len(starts), 1), 1.0), 0.05)
    if len(kept_paths) < need:
        raise WorldError(
            f"unit {u}: world {w} (seed {plan.world_seed(w)}) gave {len(kept_paths)} of {need} "
            f"valid paths in {r.run.max_rounds} rounds (rejected: {dict(rejected)}); "
            "raise run.max_rounds or relax [queries]"
        )
    samples, paths = _assemble(kept_paths, kept_pairs, offset, w, k, ctx.optional)
    return UnitRows(
        samples=samples,
        paths=paths,
        world_index=w,
        world=world,
        queries=queries,
        rejected=dict(rejected),
        solver_mix=dict(mix),
        canonical_pose_rejects=dict(pose_rejects),
    )


class _KeptPoses:
    """The poses kept so far in a unit, for ``canonical.dedupe_radius`` (off when 0)."""

    def __init__(self, capacity: int, radius: float, angle: float):
        self.radius, self.angle = float(radius), float(angle)
        self.xy = np.empty((capacity if radius > 0 else 0, 2))
        self.yaw = np.empty(len(self.xy))
        self.n = 0

    def repeats(self, pose: np.ndarray, frame_yaw: np.ndarray) -> bool:
        """True when one of ``pose`` [k, 3] lies within the radius (and angle) of a kept one."""
        if self.radius <= 0 or self.n == 0:
            return False
        xy, yaw = self.xy[: self.n], self.yaw[: self.n]
        p = np.asarray(pose, np.float64)[:, :2]
        d2 = ((xy[None] - p[:, None]) ** 2).sum(-1)
        dy = np.abs(np.angle(np.exp(1j * (yaw[None] - np.asarray(frame_yaw, np.float64)[:, None]))))
        return bool(((d2 <= self.radius**2) & (dy <= self.angle)).any())

    def add(self, pose: np.ndarray, frame_yaw: np.ndarray) -> None:
        if self.radius <= 0:
            return
        k = len(pose)
        self.xy[self.n : self.n + k] = np.asarray(pose, np.float64)[:, :2]
        self.yaw[self.n : self.n + k] = frame_yaw
        self.n += k


def _reference_times(ctx, w, world, batch, starts, goals, ok, counts, k) -> np.ndarray:
    """Reference optimum T_ref (s) per query of a round (inf where not needed or unreachable):
    the chain's ``reference_time`` when it is the 4x exact-SDF optimum
    (:func:`chain_reference_is_exact`), else ``Reference.time`` for the solved queries whose
    poses were all kept (the only ones that can be stored)."""
    n = len(starts)
    t = np.full(n, np.inf)
    if ctx.chain_reference_exact:
        t[:] = np.asarray(batch.extra.get("reference_time", t), dtype=np.float64)
    cand = np.asarray([q for m, q in enumerate(ok) if counts[m] == k], dtype=np.int64)
    need = cand[~np.isfinite(t[cand])] if len(cand) else cand
    if len(need):
        t[need] = ctx.reference(w, world).time(starts[need], goals[need])
    return t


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


def _stored_points_valid(validator, row: dict[str, Any]) -> bool:
    """True when the stored fixed-count polyline is as collision-free as the validated path:
    by the chord-deviation bound (``geometry.chord_deviation``), or else by the same fcl
    validation."""
    from autopath_data.geometry import chord_deviation

    clearance = float(row["min_clearance"])
    if np.isfinite(clearance) and chord_deviation(row["path"], row["points"]) < clearance:
        return True
    ok, _, _ = validator.validate(row["points"], row["start"], row["goal"])
    return bool(ok)


def _assemble(
    paths: list[dict], pairs: list[dict], offset: int, w: int, k: int, optional: tuple = ()
):
    n = len(paths)
    # every stored path field, from the rows of ``_path_row``, as the schema types it
    out_paths = {
        f.name: np.asarray([p[f.name] for p in paths], f.dtype) for f in fields("paths", optional)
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


def run_unit(
    spec: UnitSpec, u: int, progress: ProgressSink | None = None, every: float = 0.2
) -> dict[str, Any]:
    """Run unit ``u`` and write its shard (and its world if it is the world's first unit).
    ``progress``: a sink that hears how far the unit is, at most every ``every`` s
    (:class:`UnitProgress`)."""
    t_start = time.perf_counter()
    ctx = context(spec)
    timer = Timer()
    report = UnitProgress(progress, u, ctx.plan.paths_in_unit(u), every)
    res = solve_unit(ctx, u, timer, report)
    w = res.world_index
    worlds = {w: res.world} if ctx.plan.units_of_world(w)[:1] == [u] else None
    summary = {
        "unit": u,
        "paths": res.n_paths,
        "pairs": res.n_pairs,
        "world_index": w,
        "queries": res.queries,
        "rejected": res.rejected,
        "solver_mix": res.solver_mix,
        "canonical_pose_rejects": res.canonical_pose_rejects,
        "stage_seconds": timer.seconds,
        "pid": os.getpid(),
    }
    report.set_stage("write")
    with timer("write"):
        ctx.writer.write_shard(u, res.samples, res.paths, worlds=worlds)
    summary["stage_seconds"] = dict(timer.seconds)
    summary["seconds"] = time.perf_counter() - t_start
    # After the shard marker: a summary exists only for complete shards (a crash in between
    # loses the summary, never the data).
    ctx.writer.location.put(unit_key(u), json.dumps(summary).encode())
    return summary


def unit_key(u: int) -> str:
    """Store key of unit ``u``'s summary (beside the writer's shard markers)."""
    return f"manifest/unit-{u:06d}.json"
