"""FMM (uniform speed, 0.2 m disc) against BARN's own A* reference paths, plus FMM throughput.

Comparison: for each BARN world, FMM plans from the reference path's own first point to its
last point (both BARN grid-cell centres, metres) and its length is compared with the length of
the reference polyline between the same points. Also reported: the FMM length from the
challenge start (-2.25, 3) to the goal (-2.25, 13), and FMM paths/s and ms per goal solve on a
10 x 10 m world at 0.04 m with 100 starts per goal.

    .venv/bin/python benchmarks/barn_fmm.py [--worlds 300] [--goals 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autopath_data.solvers.base import SpeedModel, path_length
from autopath_data.solvers.fmm import FmmConfig, FmmSolver
from autopath_data.worlds.barn import (
    BARN_GOAL,
    BARN_START,
    BarnConfig,
    barn_reference_path,
    build_barn,
)
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World


def barn(n_worlds: int) -> None:
    fp = Footprint(radius=0.2)
    solver = FmmSolver(FmmConfig(speed=SpeedModel(uniform=True)))
    ratios, fails, sg = [], [], []
    for i in range(n_worlds):
        w = build_barn(BarnConfig(), i, 0.04)
        ref = barn_reference_path(i)
        starts = np.array([ref[0], BARN_START[:2]])
        goals = np.array([ref[-1], BARN_GOAL])
        b = solver.plan(w, starts, goals, fp)
        if b.status[0] != "ok":
            fails.append((i, b.status[0], b.reason[0]))
            continue
        ratios.append(b.length[0] / path_length(ref))
        if b.status[1] == "ok":
            sg.append(b.length[1])
    r = np.asarray(ratios)
    print(f"BARN worlds: {n_worlds}, FMM solved {len(r)}, failed {len(fails)} {fails[:3]}")
    print(
        f"FMM no longer than reference: {(r <= 1.0).mean() * 100:.1f} % of solved, "
        f"{(r <= 1.0).sum() / n_worlds * 100:.1f} % of all"
    )
    print(
        f"length ratio FMM/reference: median {np.median(r):.3f}, "
        f"p95 {np.percentile(r, 95):.3f}, max {r.max():.3f}"
    )
    if sg:
        print(
            f"FMM start->goal length (m): median {np.median(sg):.2f} (straight 10.00), "
            f"solved {len(sg)}"
        )


def throughput(n_goals: int, per_goal: int = 100) -> None:
    rng = np.random.default_rng(0)
    circles = np.c_[rng.uniform(0, 10, (60, 2)), rng.uniform(0.1, 0.5, 60)]
    w = World(bounds=(0, 0, 10, 10), circles=circles, resolution=0.04)
    fp = Footprint(radius=0.2)
    labels = fp.free_components(w, margin=0.05)
    jj, ii = np.nonzero(labels == np.bincount(labels[labels > 0]).argmax())
    pts = np.c_[w.xs[ii], w.ys[jj]]
    pts = pts[w.in_bounds(pts, 0.25)]
    goals = np.repeat(pts[rng.choice(len(pts), n_goals)], per_goal, axis=0)
    starts = pts[rng.choice(len(pts), len(goals))]
    solver = FmmSolver()
    t = time.perf_counter()
    for g in range(n_goals):
        solver.time_field(w, goals[g * per_goal], fp)
    t_field = (time.perf_counter() - t) / n_goals
    t = time.perf_counter()
    b = solver.plan(w, starts, goals, fp)
    dt = time.perf_counter() - t
    rel = b.cost[b.ok] / b.extra["fmm_time"][b.ok] - 1
    print(
        f"10x10 m @0.04 m ({w.nx}x{w.ny}): {t_field * 1e3:.1f} ms per goal solve, "
        f"plan {len(goals) / dt:.0f} paths/s "
        f"({dt / n_goals * 1e3:.0f} ms per goal of {per_goal}), ok {b.ok.mean() * 100:.1f} %, "
        f"|path cost / T - 1| median {np.median(np.abs(rel)) * 100:.2f} % "
        f"p99 {np.percentile(np.abs(rel), 99) * 100:.2f} %"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=300)
    ap.add_argument("--goals", type=int, default=10)
    a = ap.parse_args()
    throughput(a.goals)
    barn(a.worlds)


if __name__ == "__main__":
    main()
