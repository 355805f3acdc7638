"""Picture of the neural expert's worst paths on one held-out world, over the speed field.

The queries of ``benchmarks/solvers.py`` for that world (``sample_queries``, seed = the world's
seed), planned by the ``paper-pcplanner`` recipe's neural solver; each valid path's cost /
reference optimum (the 4x FMM ``Reference``, exact SDF); the ``--worst`` highest drawn in red
over the world's speed (m/s, the recipe's speed model at the footprint's radius), with the
FMM path of the ``paper`` recipe's expert for the same query in blue (dashed).

    .venv/bin/python benchmarks/neural_tail.py --family cellular --world 0 --out tail.png
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from solvers import world_for  # benchmarks/solvers.py: the same held-out worlds

from autopath_data.pipeline.recipe import read_recipe_table
from autopath_data.queries import QueryConfig, sample_queries
from autopath_data.solvers.base import SpeedModel
from autopath_data.solvers.reference import Reference, ReferenceConfig
from autopath_data.solvers.registry import make_solver
from autopath_data.worlds.collision import PathValidator
from autopath_data.worlds.footprint import Footprint


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--family", default="cellular")
    ap.add_argument("--world", type=int, default=0, help="held-out world i (BARN: index i)")
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--worst", type=int, default=6)
    ap.add_argument("--out", required=True, help="PNG path")
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    neural_table = read_recipe_table("paper-pcplanner")["solver"]
    fmm_table = read_recipe_table("paper")["solver"]
    speed = SpeedModel(**neural_table.get("speed", {}))
    fp = Footprint(radius=0.2)
    world = world_for(args.family, args.world)
    starts, goals = sample_queries(
        world,
        fp,
        args.queries,
        np.random.default_rng(world.seed),
        QueryConfig(component_margin=0.02),
    )
    ref = Reference(world, fp, ReferenceConfig(refine=4))
    opt = ref.time(starts, goals)
    batch = make_solver("neural", neural_table["neural"]).plan(world, starts, goals, fp)
    validator = PathValidator(world, fp)
    ratio = np.full(len(starts), np.nan)
    for k, p in enumerate(batch.paths):
        ok = (
            batch.status[k] == "ok"
            and len(p) >= 2
            and validator.validate(p, starts[k], goals[k])[0]
        )
        if ok and np.isfinite(opt[k]):
            ratio[k] = ref.cost([p])[0] / opt[k]
    valid = np.isfinite(ratio)
    print(
        json.dumps(
            {
                "queries": len(starts),
                "valid": int(valid.sum()),
                "ratio_q50": float(np.median(ratio[valid])),
                "ratio_q95": float(np.quantile(ratio[valid], 0.95)),
            }
        )
    )
    worst = np.argsort(np.where(valid, ratio, -np.inf))[::-1][: args.worst]
    fmm = make_solver("fmm", fmm_table["fmm"]).plan(world, starts[worst], goals[worst], fp)

    grid = speed.speed_grid(world, fp)
    h = world.resolution / 2  # grid values sit on nodes: pixels centred on them
    extent = (world.xs[0] - h, world.xs[-1] + h, world.ys[0] - h, world.ys[-1] + h)
    cols = min(3, len(worst))
    rows = -(-len(worst) // cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.4 * cols, 4.0 * rows), squeeze=False, layout="constrained"
    )
    for ax, k, fp_path in zip(axes.flat, worst, fmm.paths, strict=False):
        im = ax.imshow(
            np.where(world.sdf > 0, grid, np.nan),
            origin="lower",
            extent=extent,
            cmap="viridis",
            vmin=0,
            vmax=speed.v_max,
        )
        ax.set_facecolor("black")
        p = batch.paths[k]
        ax.plot(p[:, 0], p[:, 1], "r-", lw=1.6, label=f"neural {ref.cost([p])[0]:.1f} s")
        if len(fp_path) >= 2:
            ax.plot(
                fp_path[:, 0],
                fp_path[:, 1],
                "--",
                color="deepskyblue",
                lw=1.6,
                label=f"FMM {ref.cost([fp_path])[0]:.1f} s",
            )
        ax.plot(*starts[k], "o", color="white", ms=5)
        ax.plot(*goals[k], "*", color="white", ms=9)
        ax.set_title(f"query {k}: {ratio[k]:.2f}x the optimum ({opt[k]:.1f} s)", fontsize=10)
        ax.legend(loc="lower right", fontsize=8)
    for ax in list(axes.flat)[len(worst) :]:
        ax.axis("off")
    fig.colorbar(im, ax=axes, shrink=0.6, label="speed (m/s); black: obstacle")
    fig.suptitle(
        f"{args.family} world {args.world}: the neural expert's {len(worst)} worst of "
        f"{int(valid.sum())} valid paths (white dot start, star goal)"
    )
    fig.savefig(args.out, dpi=110, bbox_inches="tight")
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
