"""CPU seconds of single work units (``pipeline.unit.solve_unit``, no writing), for comparing
two versions of the code on the same shards:

    python benchmarks/unit_cpu.py paper 29,50,51,0,1 [--paths 100000] [--set KEY=VALUE ...]

Run it under ``PYTHONPATH=<worktree>`` for the "before" commit. Prints each unit's CPU time,
solver mix and rejects, then the sum.
"""

from __future__ import annotations

import argparse
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recipe")
    ap.add_argument("units", help="comma-separated unit indices")
    ap.add_argument("--paths", type=int, default=100_000, help="run size the units belong to")
    ap.add_argument("--set", action="append", default=[], help="recipe override KEY=VALUE")
    args = ap.parse_args()

    from autopath_data.pipeline.recipe import load_recipe
    from autopath_data.pipeline.unit import Timer, UnitContext, UnitSpec, solve_unit

    r = load_recipe(args.recipe, n_paths=args.paths, overrides=tuple(args.set))
    ctx = UnitContext(UnitSpec(recipe=r, out="/tmp/unit-cpu-unused"))
    total = 0.0
    for u in (int(x) for x in args.units.split(",")):
        t, timer = time.process_time(), Timer()
        res = solve_unit(ctx, u, timer)
        dt = time.process_time() - t
        total += dt
        stages = {k: round(v, 2) for k, v in timer.seconds.items()}
        print(f"unit {u}: {dt:.2f} CPU-s  mix {res.solver_mix}  rejected {res.rejected}  {stages}")
    print(f"total {total:.1f} CPU-s over {len(args.units.split(','))} units")


if __name__ == "__main__":
    main()
