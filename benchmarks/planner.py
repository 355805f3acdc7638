"""Planner benchmark: cycle time on one CPU core and held-out feasibility / clearance per method.

    .venv/bin/python benchmarks/planner.py --data DS --ckpt CKPT [--cycles 200] [--json OUT]
    .venv/bin/python benchmarks/planner.py --generate 5000 --data /tmp/planner-ds \\
        --train /tmp/planner-prior                    # make the dataset and a prior first

The states are the stored poses and local goals of the dataset's validation worlds (the
trainer's split by world: 10 %, seed 0), so the prior never saw them. Every cycle casts the
dataset's LiDAR at the pose and runs ``Planner.plan`` with the paper's simulation settings
(K = 20 goals, 110 candidates, 2 outer x 13 inner iterations, 4 s / 50 points) and torch on
one thread (the numba kernels are single-threaded). Reported per method: median / p95 wall ms
per stage and in total, the cycle's CPU time (robust when other processes load the machine),
the fraction of cycles with a feasible refined trajectory, the chosen trajectory's clearance
against the world (exact signed distance minus the footprint radius; < 0 = collision, counting
geometry the scan could not see) and its progress towards the goal over the horizon.
Targets (issue #15): the full cycle median <= 50 ms, p95 <= 80 ms on one core.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core: BLAS too
    os.environ.setdefault(_var, "1")

import torch  # noqa: E402

from autopath_data.config import apply_overrides  # noqa: E402
from autopath_data.planner import Planner, PlannerConfig  # noqa: E402
from autopath_data.planner.bench import (  # noqa: E402
    dataset_states,
    format_summary,
    run_cycles,
    summarise,
)

METHODS = ("autopath", "ng-only", "bern-samp", "mean")


def _prepare(args) -> None:
    if args.generate:
        from autopath_data.pipeline.runner import RunOptions, run

        sets = ("run.paths_per_world=100", "run.paths_per_shard=100")
        run(RunOptions("paper", args.generate, args.data, workers=args.workers, overrides=sets))
    if args.train:
        from autopath_data.train.stage1 import load_pairs, make_config, train_stage1

        cfg = make_config({"epochs": args.epochs, "batch_size": 128, "device": "cpu"})
        train_stage1(load_pairs(args.data), cfg, args.train)
        args.ckpt = args.ckpt or str(Path(args.train) / "best.pt")


def table(results: dict) -> str:
    """The markdown table of the docs (one row per method)."""
    rows = [
        "| method | cycles | feasible | clearance median (m) | collisions (feasible / all) "
        "| progress median (m) | total median / p95 (ms) | CPU median / p95 (ms) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m, s in results.items():
        clr = s["clearance_median_m"]
        coll = s["collision_fraction"]
        rows.append(
            f"| {m} | {s['cycles']} | {100 * s['feasible_fraction']:.1f} % | "
            f"{'-' if clr is None else f'{clr:.3f}'} | "
            f"{'-' if coll is None else f'{100 * coll:.1f} %'} / "
            f"{100 * s['collision_fraction_all']:.1f} % | {s['progress_median_m']:.2f} | "
            f"{s['median_ms']['total']:.1f} / {s['p95_ms']['total']:.1f} | "
            f"{s['cpu_median_ms']:.1f} / {s['cpu_p95_ms']:.1f} |"
        )
    stages = [k for k in next(iter(results.values()))["median_ms"] if k != "total"]
    rows += ["", "| method | " + " | ".join(stages) + " |", "|---" * (len(stages) + 1) + "|"]
    for m, s in results.items():
        rows.append(f"| {m} | " + " | ".join(f"{s['median_ms'][k]:.2f}" for k in stages) + " |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset store (paper recipe)")
    ap.add_argument("--ckpt", help="Stage I checkpoint trained on DATA")
    ap.add_argument("--generate", type=int, default=0, help="first make DATA with N paths")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--train", help="first train a prior into this folder (uses its best.pt)")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--cycles", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument("--speed", type=float, default=0.0, help="robot speed at planning (m/s)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="planner config override, e.g. optimizer.upsample=30")  # fmt: skip
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    _prepare(args)
    torch.set_num_threads(args.threads)
    states, canonical = dataset_states(args.data, args.cycles + args.warmup)
    results = {}
    for method in args.methods.split(","):
        over = apply_overrides({}, args.set)
        over.update(method=method, canonical=canonical)
        cfg = PlannerConfig.from_dict(over)
        if method == "bern-samp":
            planner = Planner(None, cfg)
        elif not args.ckpt:
            print(f"{method}: skipped (needs --ckpt)", file=sys.stderr)
            continue
        else:
            planner = Planner.from_checkpoint(args.ckpt, cfg)
        run_cycles(planner, states[: args.warmup], args.speed)
        planner.reset()
        results[method] = summarise(run_cycles(planner, states[args.warmup :], args.speed))
        print(format_summary(method, results[method]), flush=True)
    print()
    print(table(results))
    if args.json:
        meta = {"threads": args.threads, "cycles": args.cycles, "data": args.data,
                "ckpt": args.ckpt, "speed": args.speed, "cpu_count": os.cpu_count()}  # fmt: skip
        Path(args.json).write_text(json.dumps({"meta": meta, "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
