"""Solver quality benchmark: neural / FMM / OMPL against the exact FMM optimum.

For each family (held-out seeds 10_000 + i, H1's ``make_world``) and for BARN worlds (index i),
``--queries`` queries per world (``sample_queries``, seed = world seed), every solver plans
them; each path is validated by fcl (``PathValidator``) *before any fallback*. Reported per
solver and family: valid rate, cost / FMM optimum (median, p95, valid paths only), length (m),
min clearance (m), turning (deg/m), paths/s (planning only) and training seconds per world
(neural; the stored figure when the weights come from the cache). Footprint: 0.2 m disc.

    .venv/bin/python benchmarks/solvers.py --worlds-per-family 20 --queries 50 \
        --families random_dense,rects,cellular,rooms,barn --solvers neural,fmm,ompl \
        --out results.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from autopath_data.queries import sample_queries
from autopath_data.solvers.base import turning_per_metre
from autopath_data.solvers.fmm import FmmSolver
from autopath_data.solvers.registry import make_solver
from autopath_data.worlds.collision import PathValidator
from autopath_data.worlds.families import make_world
from autopath_data.worlds.footprint import Footprint

FAMILIES = ("random_dense", "rects", "cellular", "rooms", "barn")


def world_for(family: str, i: int):
    """Held-out world ``i`` of ``family`` (BARN: index i; others: seed 10_000 + i)."""
    return make_world(family, {}, i if family == "barn" else 10_000 + i)


def run(args) -> dict:
    fp = Footprint(radius=args.radius)
    fmm = FmmSolver()
    solvers = {}
    for name in args.solvers:
        cfg = json.loads(args.neural_config) if name == "neural" and args.neural_config else {}
        solvers[name] = make_solver(name, cfg)
    rows: dict[str, dict[str, list]] = {}
    for family in args.families:
        for i in range(args.worlds_per_family):
            world = world_for(family, i)
            rng = np.random.default_rng(world.seed)
            starts, goals = sample_queries(world, fp, args.queries, rng)
            opt = fmm.optimal_cost(world, starts, goals, fp)
            validator = PathValidator(world, fp)
            for name, solver in solvers.items():
                t0 = time.perf_counter()
                batch = solver.plan(world, starts, goals, fp)
                wall = time.perf_counter() - t0
                # Training time of the world's model (also when its weights came from the cache).
                train = float(batch.extra.get("train_seconds", 0.0))
                fresh = bool(batch.extra.get("trained", True))
                plan_s = float(batch.extra.get("plan_seconds", wall - (train if fresh else 0.0)))
                r = rows.setdefault(
                    f"{name}|{family}",
                    {
                        k: []
                        for k in (
                            "valid",
                            "ratio",
                            "length",
                            "clearance",
                            "turning",
                            "plan_s",
                            "n",
                            "train_s",
                        )
                    },
                )
                for k in range(len(starts)):
                    p = batch.paths[k]
                    ok = bool(
                        batch.status[k] == "ok"
                        and len(p) >= 2
                        and validator.validate(p, starts[k], goals[k])[0]
                    )
                    r["valid"].append(ok)
                    if ok and np.isfinite(opt[k]):
                        r["ratio"].append(float(batch.cost[k] / opt[k]))
                        r["length"].append(float(batch.length[k]))
                        r["clearance"].append(float(batch.min_clearance[k]))
                        r["turning"].append(turning_per_metre(p))
                r["plan_s"].append(plan_s)
                r["n"].append(len(starts))
                r["train_s"].append(train)
                print(
                    f"  {family}[{i}] {name}: valid {np.mean(r['valid'][-len(starts) :]):.2f} "
                    f"train {train:.1f}s plan {plan_s:.2f}s",
                    file=sys.stderr,
                    flush=True,
                )
    summary = {}
    for key, r in rows.items():
        ratio = np.asarray(r["ratio"])
        summary[key] = {
            "queries": len(r["valid"]),
            "valid_rate": float(np.mean(r["valid"])),
            "cost_ratio_median": float(np.median(ratio)) if len(ratio) else None,
            "cost_ratio_p95": float(np.percentile(ratio, 95)) if len(ratio) else None,
            "length_mean_m": float(np.mean(r["length"])) if r["length"] else None,
            "min_clearance_median_m": float(np.median(r["clearance"])) if r["clearance"] else None,
            "turning_deg_per_m_median": float(np.median(r["turning"])) if r["turning"] else None,
            "paths_per_s": float(sum(r["n"]) / max(sum(r["plan_s"]), 1e-9)),
            "train_s_per_world": float(np.mean(r["train_s"])),
        }
    return summary


def table(summary: dict) -> str:
    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    lines = [
        "| solver | family | queries | valid | cost/opt median | p95 | length m | min clr m "
        "| turn deg/m | paths/s | train s/world |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, s in summary.items():
        name, family = key.split("|")
        lines.append(
            f"| {name} | {family} | {s['queries']} | {s['valid_rate']:.1%} | "
            f"{f(s['cost_ratio_median'], '.3f')} | {f(s['cost_ratio_p95'], '.3f')} | "
            f"{f(s['length_mean_m'], '.2f')} | {f(s['min_clearance_median_m'], '.3f')} | "
            f"{f(s['turning_deg_per_m_median'], '.1f')} | {s['paths_per_s']:.1f} | "
            f"{s['train_s_per_world']:.1f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds-per-family", type=int, default=20)
    ap.add_argument("--queries", type=int, default=50)
    ap.add_argument("--families", type=lambda s: s.split(","), default=list(FAMILIES))
    ap.add_argument("--solvers", type=lambda s: s.split(","), default=["neural", "fmm", "ompl"])
    ap.add_argument("--radius", type=float, default=0.2, help="disc footprint radius (m)")
    ap.add_argument("--neural-config", default="", help="JSON table of NeuralConfig overrides")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    summary = run(args)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"args": vars(args), "summary": summary}, fh, indent=2)
    print(table(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
