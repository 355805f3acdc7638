"""The neural field's descent alone, with and without boundary following (issue 18).

For each held-out world (``--families``, ``--worlds`` per family; seeds as in
``benchmarks/solvers.py``), ``--queries`` recipe queries are descended (no repair, no
relaxation, no alternatives) on the `paper-pcplanner` grid field, once with
``planning.follow_steps = 0`` and once with ``--follow-steps``; every path is checked on the
SDF and counted as free, met-but-colliding, stalled, or out of steps. ``--picture`` draws the
first 8 queries of the first world three ways: pinned descent, descent with following, and
the whole solver (alternatives, shortcut, relaxation).

    AUTOPATH_CACHE=/tmp/cache .venv/bin/python benchmarks/neural_follow.py \\
        --families rooms,random_dense --worlds 2 --queries 200 \\
        --picture docs/img/neural-follow-rooms.png
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch
from solvers import world_for  # benchmarks/solvers.py: the same held-out worlds

from autopath_data.queries import QueryConfig, sample_queries
from autopath_data.solvers.neural import descend, path_collision
from autopath_data.solvers.registry import make_solver
from autopath_data.worlds.footprint import Footprint

# The paper-pcplanner recipe's network and planning (generators/paper-pcplanner.toml).
NETWORK = {"encoding": "grid", "width": 64, "layers": 2}
PLANNING = {"slide_m": 0.3, "max_steps": 1500}


def solver_for(follow_steps: int, whole: bool = False):
    repair = {"shortcut": True} if whole else {"vias": [], "relax_iters": 0}
    planning = dict(PLANNING, follow_steps=follow_steps)
    return make_solver(
        "neural", {"threads": 1, "network": NETWORK, "planning": planning, "repair": repair}
    )


def kinds(solver, world, fp, starts, goals) -> tuple[dict, float]:
    """Counts of free / met-but-colliding / stalled / out-of-steps descents, and seconds."""
    fld = solver.field(world, fp)
    t0 = time.perf_counter()
    d = descend(fld, fld.to_unit(starts), fld.to_unit(goals), solver.config.planning)
    dt = time.perf_counter() - t0
    out = {"free": 0, "met, collides": 0, "stalled": 0, "out of steps": 0}
    for i in range(len(starts)):
        p = fld.to_world(d.paths[i], starts[i], goals[i])
        if path_collision(world, fp, p)[1] < 0:
            out["free"] += 1
        elif d.met[i]:
            out["met, collides"] += 1
        elif d.iterations[i] >= solver.config.planning.max_steps:
            out["out of steps"] += 1
        else:
            out["stalled"] += 1
    return out, dt


def picture(path: str, world, fp, starts, goals, follow_steps: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    q = np.arange(min(8, len(starts)))
    fig, axs = plt.subplots(1, 3, figsize=(16, 6.2))
    x0, y0, x1, y1 = world.bounds
    titles = (
        "descent, slide 0.3 m: ends pinned",
        "+ boundary following (descent only)",
        "paper-pcplanner solver (alternatives, shortcut, relaxation)",
    )
    for mode, (ax, title) in enumerate(zip(axs, titles, strict=True)):
        solver = solver_for(follow_steps if mode else 0, whole=mode == 2)
        fld = solver.field(world, fp)
        if mode < 2:
            d = descend(fld, fld.to_unit(starts[q]), fld.to_unit(goals[q]), solver.config.planning)
            paths = [fld.to_world(p, starts[i], goals[i]) for p, i in zip(d.paths, q, strict=True)]
        else:
            paths = list(solver.plan(world, starts[q], goals[q], fp).paths)
        grey = world.sdf < fp.radius
        ax.imshow(grey, origin="lower", extent=(x0, x1, y0, y1), cmap="Greys", alpha=0.55)
        n_free = 0
        for k, (p, i) in enumerate(zip(paths, q, strict=True)):
            free = path_collision(world, fp, p)[1] < 0
            n_free += free
            ax.plot(p[:, 0], p[:, 1], "-" if free else ":", color=f"C{k}", lw=1.3)
            ax.plot(*starts[i], "o", color=f"C{k}", ms=5)
            ax.plot(*goals[i], "s", color=f"C{k}", ms=5)
        ax.set_title(f"{title}\n{n_free} of {len(q)} free (dotted: collides)", fontsize=10)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
    axs[0].set_ylabel("y (m)")
    fig.suptitle(
        "Neural time field on a held-out world (grey: where the 0.2 m disc collides; "
        "circle start, square goal)",
        fontsize=11,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=80, bbox_inches="tight")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--families", type=lambda s: s.split(","), default=["rooms", "random_dense"])
    ap.add_argument("--worlds", type=int, default=2)
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--follow-steps", type=int, default=100)
    ap.add_argument("--picture", default="")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    fp = Footprint(radius=0.2)
    print("| family | world | following | free | met, collides | stalled | out of steps | s |")
    print("|---|---|---|---|---|---|---|---|")
    for family in args.families:
        for i in range(args.worlds):
            world = world_for(family, i)
            rng = np.random.default_rng(world.seed)
            starts, goals = sample_queries(world, fp, args.queries, rng, QueryConfig())
            for steps in (0, args.follow_steps):
                k, dt = kinds(solver_for(steps), world, fp, starts, goals)
                n = len(starts)
                cells = " | ".join(f"{v / n:.1%}" for v in k.values())
                print(f"| {family} | {i} | {steps or 'off'} | {cells} | {dt:.1f} |", flush=True)
            if args.picture and family == args.families[0] and i == 0:
                picture(args.picture, world, fp, starts, goals, args.follow_steps)
                print(f"wrote {args.picture}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
