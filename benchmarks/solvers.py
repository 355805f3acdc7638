"""Solver quality benchmark: neural / FMM / OMPL against an independent reference optimum.

For each family (held-out seeds 10_000 + i, H1's ``make_world``) and for BARN worlds (index i),
``--queries`` queries per world (``sample_queries``, seed = world seed), every solver plans
them (ends in one free component with ``--component-margin`` beyond the footprint, as the
recipes sample them); each path is validated by fcl (``PathValidator``) *before any
fallback*. The reference is ``solvers.reference.Reference`` (scikit-fmm on a grid
``--reference-refine`` x finer than the world's, default 4, speed and free set from the exact
SDF; no solver's own field), and a path's cost in the ratio is its travel time under the same
speed model on the exact SDF (``exact_path_metrics``), so the FMM no longer scores itself
(before issue 13 the ratio was the solver's grid cost / ``FmmSolver.optimal_cost``). Reported
per solver and family: valid rate, cost / reference optimum (median, p95, valid paths only),
length (m),
min clearance (m), turning (deg/m), paths/s (planning only) and training seconds per world
(neural; the stored figure when the weights come from the cache). Then the real
``SolverChain`` in ``--chain`` order runs over the same results (no second planning) and every
path it would store is re-checked by a fresh fcl validator. Footprint: 0.2 m disc.

    .venv/bin/python benchmarks/solvers.py --worlds-per-family 20 --queries 50 \
        --families random_dense,rects,cellular,rooms,barn --solvers neural,fmm,ompl \
        --chain neural,ompl --out results.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from autopath_data.queries import QueryConfig, sample_queries
from autopath_data.solvers.base import PlanBatch, turning_per_metre
from autopath_data.solvers.chain import SolverChain
from autopath_data.solvers.reference import Reference, ReferenceConfig
from autopath_data.solvers.registry import make_solver
from autopath_data.worlds.collision import PathValidator
from autopath_data.worlds.families import make_world
from autopath_data.worlds.footprint import Footprint

FAMILIES = ("random_dense", "rects", "cellular", "rooms", "barn")


def world_for(family: str, i: int):
    """Held-out world ``i`` of ``family`` (BARN: index i; others: seed 10_000 + i)."""
    return make_world(family, {}, i if family == "barn" else 10_000 + i)


class _Replay:
    """A solver that answers with rows of a batch already planned for the same queries, so the
    real ``SolverChain`` (its fcl validation and fallback) runs without planning twice."""

    def __init__(self, name: str, batch: PlanBatch, starts: np.ndarray, goals: np.ndarray):
        self.name = name
        self.batch = batch
        pairs = zip(starts, goals, strict=True)
        self.row = {(a.tobytes(), b.tobytes()): k for k, (a, b) in enumerate(pairs)}

    def plan(self, world, starts, goals, footprint) -> PlanBatch:
        src = self.batch
        out = PlanBatch.empty(self.name, len(starts))
        for m, (a, b) in enumerate(zip(starts, goals, strict=True)):
            k = self.row[(a.tobytes(), b.tobytes())]
            out.paths[m], out.status[m], out.reason[m] = src.paths[k], src.status[k], src.reason[k]
            for name in ("cost", "length", "min_clearance", "iterations", "seconds"):
                getattr(out, name)[m] = getattr(src, name)[k]
        return out


def _config(args, name: str) -> dict:
    """Solver ``name``'s table: ``--neural-config`` / ``--fmm-config`` / ``--ompl-config``."""
    text = getattr(args, f"{name}_config", "")
    return json.loads(text) if text else {}


def run(args) -> dict:
    fp = Footprint(radius=args.radius)
    qcfg = QueryConfig(component_margin=args.component_margin)
    solvers = {}
    for name in args.solvers:
        solvers[name] = make_solver(name, _config(args, name))
    rows: dict[str, dict[str, list]] = {}
    chains: dict[str, dict] = {}
    for family in args.families:
        for i in range(args.first, args.first + args.worlds_per_family):
            world = world_for(family, i)
            rng = np.random.default_rng(world.seed)
            starts, goals = sample_queries(world, fp, args.queries, rng, qcfg)
            ref = Reference(world, fp, ReferenceConfig(refine=args.reference_refine))
            opt = ref.time(starts, goals)
            validator = PathValidator(world, fp)
            batches = {}
            for name, solver in solvers.items():
                t0 = time.perf_counter()
                batch = solver.plan(world, starts, goals, fp)
                wall = time.perf_counter() - t0
                batches[name] = batch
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
                        r["ratio"].append(float(ref.cost([p])[0] / opt[k]))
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
            if args.chain:
                _chain_row(chains, family, world, fp, starts, goals, batches, args.chain)
    return rows, chains


def summarize(rows: dict, chains: dict) -> dict:
    """Per solver|family figures from the raw per-query rows and chain counts."""
    summary = {}
    for key, c in chains.items():
        summary[key] = {
            "queries": c["queries"],
            "unreachable": c["unreachable"],
            "solved_rate": c["solved"] / max(c["queries"] - c["unreachable"], 1),
            "stored_valid_rate": c["stored_valid"] / max(c["solved"], 1),
            "by_solver": c["by_solver"],
            "worlds": c["worlds"],
            "worlds_complete": c["worlds_complete"],
        }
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


def _chain_row(chains, family, world, fp, starts, goals, batches, order) -> None:
    """Run the real SolverChain over the solvers' batches (``order``) and re-check every path
    it would store with a fresh fcl validator."""
    chain = SolverChain([_Replay(n, batches[n], starts, goals) for n in order])
    out = chain.plan(world, starts, goals, fp)
    check = PathValidator(world, fp)
    c = chains.setdefault(
        f"chain({'>'.join(order)})|{family}",
        {"queries": 0, "unreachable": 0, "solved": 0, "stored_valid": 0, "by_solver": {}},
    )
    c["queries"] += len(starts)
    unreachable = int(np.sum(out.status == "unreachable"))
    c["unreachable"] += unreachable
    solved = valid = 0
    for k in np.nonzero(out.ok)[0]:
        solved += 1
        valid += bool(check.validate(out.paths[k], starts[k], goals[k])[0])
    c["solved"] += solved
    c["stored_valid"] += valid
    c["worlds"] = c.get("worlds", 0) + 1
    # Worlds where every stored path is valid and every reachable query got one.
    c["worlds_complete"] = c.get("worlds_complete", 0) + int(
        valid == solved == len(starts) - unreachable
    )
    for k, name in enumerate(order):
        share = int(np.sum(out.extra["solver_index"] == k))
        c["by_solver"][name] = c["by_solver"].get(name, 0) + share


def chain_table(summary: dict) -> str:
    lines = [
        "| chain | family | queries | unreachable | solved | stored paths valid (fcl) "
        "| worlds all solved + valid | by solver |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, s in summary.items():
        if "solved_rate" not in s:
            continue
        name, family = key.split("|")
        by = ", ".join(f"{n} {v}" for n, v in s["by_solver"].items())
        lines.append(
            f"| {name} | {family} | {s['queries']} | {s['unreachable']} | {s['solved_rate']:.1%} "
            f"| {s['stored_valid_rate']:.1%} | {s['worlds_complete']}/{s['worlds']} | {by} |"
        )
    return "\n".join(lines)


def table(summary: dict) -> str:
    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    lines = [
        "| solver | family | queries | valid | cost/opt median | p95 | length m | min clr m "
        "| turn deg/m | paths/s | train s/world |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, s in summary.items():
        if "valid_rate" not in s:
            continue
        name, family = key.split("|")
        lines.append(
            f"| {name} | {family} | {s['queries']} | {s['valid_rate']:.1%} | "
            f"{f(s['cost_ratio_median'], '.3f')} | {f(s['cost_ratio_p95'], '.3f')} | "
            f"{f(s['length_mean_m'], '.2f')} | {f(s['min_clearance_median_m'], '.3f')} | "
            f"{f(s['turning_deg_per_m_median'], '.1f')} | {s['paths_per_s']:.1f} | "
            f"{s['train_s_per_world']:.1f} |"
        )
    return "\n".join(lines)


class _PhaseClock:
    """A solver progress callback that adds up the wall seconds spent in each phase (the
    phase named by the latest report): the neural solver's descend / repair / relax."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.phase, self.since = "", time.perf_counter()

    def __call__(self, phase: str, done: int, total: int) -> None:
        if phase != self.phase:
            self.stop()
            self.phase = phase

    def stop(self) -> None:
        now = time.perf_counter()
        if self.phase:
            self.seconds[self.phase] = self.seconds.get(self.phase, 0.0) + now - self.since
        self.since = now

    def text(self) -> str:
        return ", ".join(f"{k} {v:.1f}" for k, v in self.seconds.items()) or "-"


def throughput(args) -> int:
    """Planning paths/s of each solver on one big batch (the neural field trained or cached
    first, so its training is not counted), and the neural solver's seconds per phase."""
    fp = Footprint(radius=args.radius)
    qcfg = QueryConfig(component_margin=args.component_margin)
    print("| solver | family | queries | valid | plan s | paths/s | phases s |")
    print("|---|---|---|---|---|---|---|")
    for family in args.families:
        world = world_for(family, args.first)
        starts, goals = sample_queries(
            world, fp, args.throughput, np.random.default_rng(world.seed), qcfg
        )
        validator = PathValidator(world, fp)
        for name in args.solvers:
            solver = make_solver(name, _config(args, name))
            if name == "neural":
                solver.field(world, fp)
            clock = _PhaseClock()
            t0 = time.perf_counter()
            if name == "neural":
                clock.since = t0
                b = solver.plan(world, starts, goals, fp, progress=clock)
                clock.stop()
            else:
                b = solver.plan(world, starts, goals, fp)
            dt = time.perf_counter() - t0
            ok = [
                b.status[k] == "ok" and validator.validate(b.paths[k], starts[k], goals[k])[0]
                for k in range(len(starts))
            ]
            print(
                f"| {name} | {family} | {len(starts)} | {np.mean(ok):.1%} | {dt:.1f} | "
                f"{len(starts) / dt:.1f} | {clock.text()} |",
                flush=True,
            )
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds-per-family", type=int, default=20)
    ap.add_argument("--queries", type=int, default=50)
    ap.add_argument("--families", type=lambda s: s.split(","), default=list(FAMILIES))
    ap.add_argument("--solvers", type=lambda s: s.split(","), default=["neural", "fmm", "ompl"])
    ap.add_argument("--radius", type=float, default=0.2, help="disc footprint radius (m)")
    ap.add_argument(
        "--neural-config",
        default="",
        help='JSON table of NeuralConfig overrides, nested by section (e.g. \'{"threads": 1, '
        '"training": {"steps": 600}, "repair": {"beam": 1}}\')',
    )
    ap.add_argument(
        "--fmm-config",
        default="",
        help='JSON table of FmmConfig overrides (e.g. \'{"refine": 4, "exact_sdf": true}\')',
    )
    ap.add_argument("--ompl-config", default="", help="JSON table of OmplConfig overrides")
    ap.add_argument(
        "--component-margin",
        type=float,
        default=0.02,
        help="queries' ends share a free component with this clearance beyond the footprint "
        "(m; the recipes' queries.component_margin)",
    )
    ap.add_argument(
        "--chain",
        type=lambda s: s.split(",") if s else [],
        default=["neural", "ompl"],
        help="solver order for the chain rows (from --solvers; '' = no chain rows)",
    )
    ap.add_argument("--first", type=int, default=0, help="first world index")
    ap.add_argument(
        "--reference-refine",
        type=int,
        default=4,
        help="the reference optimum's grid: the world's resolution / N (solvers.reference)",
    )
    ap.add_argument(
        "--throughput",
        type=int,
        default=0,
        help="instead: plan this many queries at once on world --first of each family and "
        "report planning paths/s per solver",
    )
    ap.add_argument(
        "--merge", nargs="+", default=[], help="instead: print the tables of these --out files"
    )
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    args.chain = [n for n in args.chain if n in args.solvers]
    if args.merge:
        # Raw rows are concatenated and chain counts added, so split runs merge exactly.
        rows, chains = {}, {}
        for path in args.merge:
            with open(path) as fh:
                blob = json.load(fh)
            for key, r in blob["rows"].items():
                dst = rows.setdefault(key, {k: [] for k in r})
                for k, v in r.items():
                    dst[k] += v
            for key, c in blob["chains"].items():
                dst = chains.setdefault(key, {"by_solver": {}})
                for k, v in c.items():
                    if k == "by_solver":
                        for n, m in v.items():
                            dst["by_solver"][n] = dst["by_solver"].get(n, 0) + m
                    else:
                        dst[k] = dst.get(k, 0) + v
        args.chain = args.chain or [""]
    elif args.throughput:
        return throughput(args)
    else:
        rows, chains = run(args)
    summary = summarize(rows, chains)
    if args.out:
        with open(args.out, "w") as fh:
            blob = {"args": vars(args), "summary": summary, "rows": rows, "chains": chains}
            json.dump(blob, fh, indent=2)
    print(table(summary))
    if args.chain:
        print()
        print(chain_table(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
