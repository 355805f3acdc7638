"""Optimality of the stored expert paths against an independent reference (issue 13).

For each packaged recipe (``paper`` = random_dense, ``rects``, ``cellular``, ``rooms``,
``barn``) the real work unit (``pipeline.unit.solve_unit``: the recipe's worlds, query
sampler, solver chain with fcl validation, canonical pairs and the stored-polyline check)
makes ``--paths-per-world`` paths in each of the first ``--worlds`` worlds of the run (run
seed 0, so world w is world w of the recipe's real run), with ``--starts-per-goal`` starts per
goal (the solvers do not depend on how many starts share a goal; fewer per goal gives more
goals). Every stored path (the ``paths/points`` polyline the dataset keeps) is then scored
against the reference optimum of ``autopath_data.solvers.reference`` (FMM on a grid
``--refine`` x finer than the world's, default 8 and 4, speed and free set from the exact
SDF, never the solver under test): ratio = exact travel time of the stored polyline /
T_ref(start), against the first (primary) reference; the others are reported beside it with
how far their T_ref lies from the primary's (the reference's own discretisation error).

Reported per family: paths, worlds, ratio median / p95 / max, the share of stored paths per
solver and the ratios of OMPL's, the minimum exact clearance, the solver's candidate paths
rejected by the fcl validator as out of bounds, and the unit's drops (stored polyline cuts a
corner, canonical rejections); then the per-path value a dataset can store (the stored cost
over the chain's ``extra["reference_time"]``) against the independent ratio.
``--set key=value`` applies recipe overrides to every recipe (e.g. ``--set
solver.fmm.refine=4``); ``--cost-resolution 0.01`` sets the chain's ``cost_resolution``.
Commands and figures: docs/solvers.md, "Optimality".

    .venv/bin/python benchmarks/optimality.py --worlds 20 --paths-per-world 25 \
        --starts-per-goal 5 --label before --out before.json
    .venv/bin/python benchmarks/optimality.py ... --set solver.fmm.refine=4 ... --out after.json
    .venv/bin/python benchmarks/optimality.py --merge before.json after.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import Counter

import numpy as np

from autopath_data.solvers.reference import Reference, ReferenceConfig, exact_path_metrics

RECIPES = ("paper", "rects", "cellular", "rooms", "barn")


class _Recorder:
    """What the unit sees as its chain: plans through the real one and keeps every batch (the
    full solver paths and the chain's per-solver rejection counts)."""

    def __init__(self, chain):
        self.chain = chain
        self.validator = chain.validator
        self.batches = []

    def __getattr__(self, name):  # everything else the unit reads (spacing, ...) is the chain's
        return getattr(self.chain, name)

    def plan(self, world, starts, goals, footprint, labels=None):
        b = self.chain.plan(world, starts, goals, footprint, labels=labels)
        self.batches.append((starts, goals, b))
        return b


def run_family(name: str, args) -> dict:
    from autopath_data.pipeline.recipe import Recipe, read_recipe_table
    from autopath_data.pipeline.unit import UnitContext, UnitSpec, solve_unit

    table = read_recipe_table(name)
    p = args.paths_per_world
    over = [
        f"run.paths_per_shard={p}",
        f"run.paths_per_world={p}",
        f"run.starts_per_goal={args.starts_per_goal}",
        "run.seed=0",
        *args.set,
    ]
    recipe = Recipe.resolve(table, over, n_paths=p * args.worlds)
    tmp = tempfile.mkdtemp(prefix="optimality-")
    ctx = UnitContext(UnitSpec(recipe, out=tmp))
    chain_names = list(recipe.solver.chain)
    fp = recipe.footprint
    speed = recipe.solver.speed
    rows: dict[str, list] = {
        k: []
        for k in (
            "ratio",
            "cost_exact",
            "t_ref",
            "stored_cost",
            "solver",
            "world",
            "clear_exact",
            "ratio_solver_path",
            "start",
            "goal",
            "t_pipeline",
        )
    }
    counts: Counter[str] = Counter()
    oob: Counter[str] = Counter()
    invalid: Counter[str] = Counter()
    t_solve = t_ref = 0.0
    for u in range(recipe.plan.n_shards):
        w = recipe.plan.world_of_unit(u)
        world, chain, labels = ctx.world(w)
        chain.cost_resolution = args.cost_resolution
        rec = _Recorder(chain)
        ctx._worlds[w] = (world, rec, labels)  # the unit plans through the recorder
        t0 = time.perf_counter()
        res = solve_unit(ctx, u)
        t_solve += time.perf_counter() - t0
        ctx._worlds[w] = (world, chain, labels)
        for key, v in res.rejected.items():
            counts[f"rejected:{key}"] += v
        for key, v in res.solver_mix.items():
            counts[f"solver:{key}"] += v
        for _, _, b in rec.batches:
            for st in b.extra["per_solver"]:
                for why, v in st.get("rejected", {}).items():
                    invalid[f"{st['name']}:{why}"] += v
                    if why == "out_of_bounds":
                        oob[st["name"]] += v
        t1 = time.perf_counter()
        pts = [np.asarray(q, np.float64) for q in res.paths["points"]]
        # The stored (float32) ends, which are the stored polyline's own first and last points.
        starts = np.asarray(res.paths["start"], np.float64)
        goals = np.asarray(res.paths["goal"], np.float64)
        refs = [Reference(world, fp, ReferenceConfig(speed=speed, refine=k)) for k in args.refine]
        cost, _, clear = exact_path_metrics(world, fp, pts, ReferenceConfig(speed=speed))
        trefs = [ref.time(starts, goals) for ref in refs]
        ratio = cost / trefs[0]
        # The solver's validated path before the unit's fixed-count resampling, by its query.
        full, t_pipe = {}, {}
        for s_, g_, b in rec.batches:
            for k in np.nonzero(b.ok)[0]:
                key = (s_[k].astype(np.float32).tobytes(), g_[k].astype(np.float32).tobytes())
                full[key] = b.paths[k]
                t_pipe[key] = float(b.extra["reference_time"][k])
        keys = [
            (starts[k].astype(np.float32).tobytes(), goals[k].astype(np.float32).tobytes())
            for k in range(len(pts))
        ]
        have = [k for k in range(len(pts)) if keys[k] in full]
        rows["t_pipeline"] += [t_pipe.get(key, np.inf) for key in keys]
        r_full = np.full(len(pts), np.nan)
        if have:
            r_full[have] = refs[0].cost([full[keys[k]] for k in have]) / trefs[0][have]
        for k, t_k in zip(args.refine, trefs, strict=True):
            rows.setdefault(f"t_ref_{k}x", []).extend(t_k.tolist())
        del refs
        t_ref += time.perf_counter() - t1
        rows["ratio"] += ratio.tolist()
        rows["cost_exact"] += cost.tolist()
        rows["t_ref"] += trefs[0].tolist()
        rows["stored_cost"] += np.asarray(res.paths["cost"], np.float64).tolist()
        rows["solver"] += [chain_names[int(i)] for i in res.paths["solver_id"]]
        rows["world"] += [w] * len(pts)
        rows["clear_exact"] += clear.tolist()
        rows["ratio_solver_path"] += r_full.tolist()
        rows["start"] += starts.tolist()
        rows["goal"] += goals.tolist()
        print(
            f"  {name}[{w}]: median {np.median(ratio):.3f} max {np.max(ratio):.3f} "
            f"mix {res.solver_mix} rejected {res.rejected}",
            file=sys.stderr,
            flush=True,
        )
    return {
        "recipe": name,
        "family": recipe.world.family,
        "chain": chain_names,
        "rows": rows,
        "counts": dict(counts),
        "out_of_bounds": dict(oob),
        "invalid": dict(invalid),
        "refine": list(args.refine),
        "seconds_solve": t_solve,
        "seconds_reference": t_ref,
    }


def summarize(fam: dict) -> dict:
    r = np.asarray(fam["rows"]["ratio"])
    sol = np.asarray(fam["rows"]["solver"])
    clear = np.asarray(fam["rows"]["clear_exact"])
    rfull = np.asarray(fam["rows"]["ratio_solver_path"], dtype=float)
    ompl = r[sol == "ompl"]
    extra = {}
    ks = fam["refine"]
    t0 = np.asarray(fam["rows"][f"t_ref_{ks[0]}x"])
    cost = np.asarray(fam["rows"]["cost_exact"])
    for k in ks[1:]:
        tk = np.asarray(fam["rows"][f"t_ref_{k}x"])
        rk = cost / tk
        conv = tk / t0 - 1.0
        extra[f"{k}x"] = {
            "median": float(np.median(rk)),
            "p95": float(np.percentile(rk, 95)),
            "max": float(np.max(rk)),
            "t_ref_vs_primary_median": float(np.median(conv)),
            "t_ref_vs_primary_p95_abs": float(np.percentile(np.abs(conv), 95)),
            "t_ref_vs_primary_max_abs": float(np.max(np.abs(conv))),
        }
    # The per-path value the pipeline can store: stored cost / the chain's reference_time.
    t_pipe = np.asarray(fam["rows"]["t_pipeline"])
    stored = np.asarray(fam["rows"]["stored_cost"])
    fin = np.isfinite(t_pipe)
    pipe = stored[fin] / t_pipe[fin]
    n = len(r)
    return {
        "pipeline_ratio_n": int(fin.sum()),
        "pipeline_ratio_median": float(np.median(pipe)) if fin.any() else None,
        "pipeline_ratio_p95": float(np.percentile(pipe, 95)) if fin.any() else None,
        "pipeline_ratio_max": float(np.max(pipe)) if fin.any() else None,
        "pipeline_minus_reference_p95_abs": (
            float(np.percentile(np.abs(pipe - r[fin]), 95)) if fin.any() else None
        ),
        "pipeline_minus_reference_max_abs": (
            float(np.max(np.abs(pipe - r[fin]))) if fin.any() else None
        ),
        "recipe": fam["recipe"],
        "family": fam["family"],
        "paths": n,
        "worlds": len(set(fam["rows"]["world"])),
        "median": float(np.median(r)),
        "p95": float(np.percentile(r, 95)),
        "max": float(np.max(r)),
        "min": float(np.min(r)),
        "share_ge_1.10": float(np.mean(r >= 1.10)),
        "solver_path_median": float(np.nanmedian(rfull)) if np.isfinite(rfull).any() else None,
        "solver_path_max": float(np.nanmax(rfull)) if np.isfinite(rfull).any() else None,
        "ompl_share": float(np.mean(sol == "ompl")),
        "ompl_n": int(len(ompl)),
        "ompl_median": float(np.median(ompl)) if len(ompl) else None,
        "ompl_max": float(np.max(ompl)) if len(ompl) else None,
        "min_clearance_exact": float(np.min(clear)),
        "out_of_bounds": fam["out_of_bounds"],
        "invalid": fam["invalid"],
        "counts": fam["counts"],
        "reference": f"{ks[0]}x",
        "other_references": extra,
        "seconds_solve": fam["seconds_solve"],
        "seconds_reference": fam["seconds_reference"],
    }


def _num(v, fmt=".3f") -> str:
    return "-" if v is None else format(v, fmt)


def markdown(columns: list[str], rows: list[list[str]]) -> str:
    """A Markdown table: a header of ``columns`` and one line per row of cell texts."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def table(summaries: list[dict]) -> str:
    columns = [
        *("run", "recipe (family)", "paths / worlds", "ref", "ratio median", "p95", "max"),
        *(">= 1.10", "OMPL share", "OMPL n / median / max", "min exact clr m"),
        *("FMM out of bounds", "dropped: corner / canonical", "solve s"),
    ]
    rows = []
    for s in summaries:
        c = s["counts"]
        rows.append(
            [
                s.get("label", ""),
                f"{s['recipe']} ({s['family']})",
                f"{s['paths']} / {s['worlds']}",
                s["reference"],
                _num(s["median"]),
                _num(s["p95"]),
                _num(s["max"]),
                f"{s['share_ge_1.10']:.1%}",
                f"{s['ompl_share']:.2%}",
                f"{s['ompl_n']} / {_num(s['ompl_median'])} / {_num(s['ompl_max'])}",
                f"{s['min_clearance_exact']:.4f}",
                str(s["out_of_bounds"].get("fmm", 0)),
                f"{c.get('rejected:stored_resample_collides', 0)} / "
                f"{c.get('rejected:canonical', 0)}",
                f"{s['seconds_solve']:.0f}",
            ]
        )
    return markdown(columns, rows)


def _run(s: dict) -> list[str]:
    """The cells naming a summary's run: its label and recipe."""
    return [s.get("label", ""), s["recipe"]]


def pipeline_table(summaries: list[dict]) -> str:
    """The per-path value a dataset can store: stored cost / the chain's reference_time."""
    rows = [
        [
            *_run(s),
            f"{s['pipeline_ratio_n']} / {s['paths']}",
            _num(s["pipeline_ratio_median"]),
            _num(s["pipeline_ratio_p95"]),
            _num(s["pipeline_ratio_max"]),
            _num(s["pipeline_minus_reference_p95_abs"], ".4f"),
            _num(s["pipeline_minus_reference_max_abs"], ".4f"),
        ]
        for s in summaries
        if "pipeline_ratio_n" in s
    ]
    return markdown(
        [
            *("run", "recipe", "paths with a reference_time"),
            *("stored cost / reference_time: median", "p95", "max"),
            *("minus the independent ratio: p95 abs", "max abs"),
        ],
        rows,
    )


def reference_table(summaries: list[dict]) -> str:
    """The ratios against the other references, and how their T_ref differ from the primary."""
    rows = [
        [
            *_run(s),
            k,
            f"{e['median']:.3f}",
            f"{e['p95']:.3f}",
            f"{e['max']:.3f}",
            f"{e['t_ref_vs_primary_median']:+.4f}",
            f"{e['t_ref_vs_primary_p95_abs']:.4f}",
            f"{e['t_ref_vs_primary_max_abs']:.4f}",
        ]
        for s in summaries
        for k, e in s["other_references"].items()
    ]
    return markdown(
        [
            *("run", "recipe", "ref", "ratio median", "p95", "max"),
            *("T_ref / primary - 1: median", "p95 abs", "max abs"),
        ],
        rows,
    )


def report(summaries: list[dict]) -> str:
    """The three tables (optimality, other references, stored ratio), a blank line apart."""
    return "\n\n".join(f(summaries) for f in (table, reference_table, pipeline_table))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recipes", type=lambda s: s.split(","), default=list(RECIPES))
    ap.add_argument("--worlds", type=int, default=20)
    ap.add_argument("--paths-per-world", type=int, default=25)
    ap.add_argument("--starts-per-goal", type=int, default=5)
    ap.add_argument(
        "--refine",
        type=lambda v: [int(x) for x in v.split(",")],
        default=[8, 4],
        help="reference grids, world resolution / N; the first is the primary (default 8,4)",
    )
    ap.add_argument("--set", action="append", default=[], help="recipe override key=value")
    ap.add_argument("--label", default="")
    ap.add_argument(
        "--cost-resolution",
        type=float,
        default=0.0,
        help="the chain's cost_resolution (m; 0 = the world's grid, as the recipes)",
    )
    ap.add_argument("--merge", nargs="+", default=[])
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    if args.merge:
        summaries = []
        for path in args.merge:
            with open(path) as fh:
                summaries += json.load(fh)["summaries"]
        print(report(summaries))
        return 0
    fams, summaries = [], []
    for name in args.recipes:
        fam = run_family(name, args)
        fams.append(fam)
        s = summarize(fam)
        s["label"] = args.label
        summaries.append(s)
        print(table([s]), file=sys.stderr, flush=True)
        print(reference_table([s]), file=sys.stderr, flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"args": vars(args), "summaries": summaries, "families": fams}, fh)
    print(report(summaries))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
