"""``NeuralTimeField``: the Solver that plans with a world's trained time field.

``plan`` gets the world's field (:func:`train.trained_field`: memory, disk cache, or training
now), descends every query (:func:`descent.descend`), checks the paths on the SDF, repairs the
colliding ones with jump points and relaxes them all (:mod:`repair`). Units: metres and
seconds in the world frame at the interface.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import numpy as np
import torch

from autopath_data.errors import ConfigError
from autopath_data.solvers.base import PlanBatch, ProgressCallback, Status, reporter
from autopath_data.solvers.neural.config import NeuralConfig
from autopath_data.solvers.neural.descent import descend, paths_collision, paths_free
from autopath_data.solvers.neural.model import TrainedField
from autopath_data.solvers.neural.repair import (
    accept,
    jump_points,
    path_costs,
    relax,
    shortcut_accepted,
    shortcuts,
    stitch,
)
from autopath_data.solvers.neural.train import cache_path, field_seed, trained_field
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

# Offset of the repair's via generator from the field's seed.
REPAIR_SEED_OFFSET = 7


@contextlib.contextmanager
def _torch_threads(n: int):
    """Run with ``n`` intra-op threads (0 = unchanged), restoring the previous setting."""
    if n <= 0:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


class NeuralTimeField:
    """Neural time-field solver (PC-Planner style). ``plan`` trains or loads the world's model.

    ``extra`` of a plan: ``train_seconds``, ``trained``, ``final_loss``, ``plan_seconds``,
    ``total_seconds``."""

    name = "neural"

    def __init__(self, config: NeuralConfig | None = None) -> None:
        self.config = config or NeuralConfig()
        c = self.config
        if c.device == "cuda" and not torch.cuda.is_available():
            raise ConfigError("device", "'cuda' requested but torch.cuda.is_available() is False")
        use_cuda = c.device == "cuda" or (c.device == "auto" and torch.cuda.is_available())
        self.device = torch.device("cuda" if use_cuda else "cpu")
        self._fields: dict[str, TrainedField] = {}

    def cache_path(self, world: World, footprint: Footprint) -> Path:
        """Where this world's weights are cached."""
        return cache_path(self.config, world, footprint)

    def field(
        self, world: World, footprint: Footprint, progress: ProgressCallback | None = None
    ) -> TrainedField:
        """The world's trained field: from memory, the disk cache, or by training now (with
        ``threads`` torch threads, as ``plan``)."""
        key = f"{world.content_hash}:{footprint}"
        if key not in self._fields:
            with _torch_threads(self.config.threads):
                fld = trained_field(self.config, world, footprint, self.device, progress)
            self._fields[key] = fld
        return self._fields[key]

    def plan(
        self,
        world: World,
        starts: np.ndarray,
        goals: np.ndarray,
        footprint: Footprint,
        progress: ProgressCallback | None = None,
    ) -> PlanBatch:
        """Plan N queries ``starts[N, 2]`` -> ``goals[N, 2]`` (m, world frame). ``progress``
        hears ``(phase, done, total)`` for the phases ``train`` (steps; only when the world is
        trained now), ``descend`` (queries), ``alternatives`` (the queries that followed a
        boundary, descended again with other sides), ``repair`` (colliding queries) and ``relax``
        (iterations); it never changes the result, and an exception it raises is ignored."""
        t0 = time.perf_counter()
        starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
        if starts.shape != goals.shape:
            raise ConfigError("goals", f"shape {goals.shape} does not match starts {starts.shape}")
        n = len(starts)
        out = PlanBatch.empty(self.name, n)
        if n == 0:
            return out
        report = reporter(progress) if progress is not None else None
        with _torch_threads(self.config.threads):
            fld = self.field(world, footprint, report)
            t1 = time.perf_counter()
            self._plan_into(world, footprint, fld, starts, goals, out, report)
        elapsed = time.perf_counter() - t1
        out.seconds[:] = elapsed / n
        out.extra.update(
            train_seconds=fld.train_seconds,
            trained=fld.trained,
            final_loss=fld.final_loss,
            plan_seconds=elapsed,
            total_seconds=time.perf_counter() - t0,
        )
        return out

    def _cheapest(self, world, footprint, groups: list[list[np.ndarray]]) -> list[np.ndarray]:
        """Of each group of paths (m) of one query, the cheapest free one (each shortcut first
        with ``repair.shortcut``); the first when none is free. All groups' collision checks
        and shortcuts run in shared clearance lookups."""
        flat = [p for g in groups for p in g]
        free = paths_free(world, footprint, flat)
        if self.config.repair.shortcut:
            idx = np.flatnonzero(free)
            cuts = shortcuts(world, footprint, [flat[k] for k in idx])
            for k, cut, ok in zip(idx, cuts, paths_free(world, footprint, cuts), strict=True):
                flat[k] = cut if ok else flat[k]
        cost = path_costs(world, footprint, self.config.speed, flat, free)
        best, k = [], 0
        for g in groups:
            c = cost[k : k + len(g)]
            best.append(flat[k + int(np.argmin(c))] if np.isfinite(c).any() else g[0])
            k += len(g)
        return best

    def _stitch_all(self, world, footprint, fld, starts, goals, out: PlanBatch, skip, report):
        """``repair.stitch_all``'s round, in place on ``out``; ``skip``: the queries stitched
        because their descent collided."""
        c = self.config
        # Every accepted query that was not stitched: its stitched route through the
        # relaxed paths, when that (shortcut, then relaxed) is cheaper than its own relaxed
        # path (a route round the other side of a cluster). Compared after the
        # relaxation: an unrelaxed descended path looks dearer than it is.
        own = [int(i) for i in np.flatnonzero(out.status == Status.OK) if i not in skip]
        routes = stitch(world, footprint, out, own, starts, goals, c.speed)
        alt = sorted(routes)
        best = self._cheapest(world, footprint, [[routes[i]] for i in alt])
        trial = PlanBatch.empty(self.name, len(starts))
        costs = path_costs(world, footprint, c.speed, best, paths_free(world, footprint, best))
        took = []
        for i, path, cost in zip(alt, best, costs, strict=True):
            if np.isfinite(cost):
                accept(trial, i, path, np.nan, world, footprint, c.speed, cost)
                took.append(i)
        if c.repair.relax_iters:
            relax(world, footprint, fld, trial, {}, c, report)
        for i in took:
            if trial.cost[i] < out.cost[i]:
                accept(out, i, trial.paths[i], np.nan, world, footprint, c.speed, trial.cost[i])
                out.reason[i] = "stitched: cheaper than its descended path"

    def _plan_into(self, world, footprint, fld, starts, goals, out: PlanBatch, report) -> None:
        c = self.config
        pc = c.planning
        rr = footprint.circumscribed_radius
        bad_ends = (footprint.clearance(world, starts) < 0) | ~world.in_bounds(starts, rr)
        bad_ends |= (footprint.clearance(world, goals) < 0) | ~world.in_bounds(goals, rr)
        d = descend(fld, fld.to_unit(starts), fld.to_unit(goals), pc, report)
        # Queries whose ends followed a boundary descend again with the first follow of one
        # end, or of both, on the other side; the cheapest free path (shortcut first) wins.
        other: dict[int, list[np.ndarray]] = {}
        for flip_a, flip_b in ((-1, 1), (1, -1), (-1, -1)) if pc.alternatives else ():
            sides = d.first_side * np.array([flip_a, flip_b], dtype=np.int8)
            # only where the flipped end followed (else the same descent again)
            q = np.flatnonzero(((sides != d.first_side).any(1)) & ~bad_ends)
            if len(q):
                relabel = None if report is None else (lambda _, k, n: report("alternatives", k, n))
                u = descend(fld, fld.to_unit(starts[q]), fld.to_unit(goals[q]), pc, relabel,
                            sides[q])  # fmt: skip
                for j, i in enumerate(q):
                    other.setdefault(int(i), []).append(u.paths[j])
        paths = [fld.to_world(d.paths[i], starts[i], goals[i]) for i in range(len(starts))]
        alt = sorted(other)
        groups = [
            [paths[i], *(fld.to_world(p, starts[i], goals[i]) for p in other[i])] for i in alt
        ]
        for i, p in zip(alt, self._cheapest(world, footprint, groups), strict=True):
            paths[i] = p
        failed: dict[int, np.ndarray] = {}  # colliding descended paths (m)
        free = paths_free(world, footprint, paths)
        costs = path_costs(world, footprint, c.speed, paths, free & ~bad_ends)
        for i in range(len(starts)):
            out.iterations[i] = d.iterations[i]
            if bad_ends[i]:
                out.status[i], out.reason[i] = (
                    Status.INVALID_QUERY,
                    "start or goal is not free for the footprint",
                )
                continue
            path = paths[i]
            if not free[i]:
                failed[i] = path
                if d.met[i]:
                    out.status[i] = Status.COLLISION
                    out.reason[i] = (
                        "the descended path collides and jump-point repair found no free path"
                    )
                else:
                    out.status[i] = Status.NOT_CONVERGED
                    why = (
                        f"did not meet within {pc.max_steps} steps"
                        if d.iterations[i] >= pc.max_steps
                        else f"stalled (their gap stopped closing for {pc.stall_steps} steps)"
                    )
                    out.reason[i] = f"the two ends {why} and jump-point repair found no free path"
                continue
            accept(out, i, path, np.nan, world, footprint, c.speed, costs[i])
            if not d.met[i]:
                # Stalled ends that see each other: the straight join is free, keep it.
                out.reason[i] = "the stalled ends are joined by a free straight segment"
        if failed and c.repair.vias:
            rng = np.random.default_rng(field_seed(c, world, footprint) + REPAIR_SEED_OFFSET)
            found = jump_points(world, footprint, fld, starts, goals, failed, c, rng, report)
            for i, (path, note) in found.items():
                accept(out, i, path, np.nan, world, footprint, c.speed)
                out.reason[i] = f"repaired with {note}"
        if c.repair.stitch:
            todo = [i for i in failed if out.status[i] != Status.OK]
            routes = stitch(world, footprint, out, todo, starts, goals, c.speed)
            for (i, path), ok in zip(
                routes.items(), paths_free(world, footprint, list(routes.values())), strict=True
            ):
                if ok:
                    accept(out, i, path, np.nan, world, footprint, c.speed)
                    out.reason[i] = "stitched through the accepted paths' points"
        if c.repair.shortcut:
            shortcut_accepted(world, footprint, out, c.speed)
        if c.repair.relax_iters:
            relax(world, footprint, fld, out, failed, c, report)
        for _ in range(c.repair.stitch_passes if c.repair.stitch and c.repair.stitch_all else 0):
            self._stitch_all(world, footprint, fld, starts, goals, out, set(todo), report)
        # The accepted paths' minimum clearance on the SDF, once for the final paths.
        ok = np.flatnonzero(out.status == Status.OK)
        out.min_clearance[ok] = paths_collision(world, footprint, [out.paths[i] for i in ok])[0]
