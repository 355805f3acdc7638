"""Stage II benchmark: the learning curve on held-out contexts and the wall time on 2 cores.

    .venv/bin/python benchmarks/stage2.py --init runs/prior/last.pt --trials 32768 \\
        --out /tmp/s2-bench --json /tmp/s2-bench.json --plot docs/figures/stage2_curve.png

Runs ``train_stage2`` (paper recipe unless ``--recipe``; ``--set`` / ``--ablate`` as for
``autopath-train stage2``) and reports, from its history: the one-step measures on the
held-out contexts (success, collision, U and every utility term, for the prior's mean path and
for one sample per context) before, during and after; the wall time split into context
building (LiDAR + SDF), execution (fcl sweep + utility), PPO updates and evaluations; and the
default run's wall time extrapolated from the measured per-trial and per-evaluation seconds
(say so when the machine is shared: the figures are then upper bounds).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from autopath_data.config import apply_overrides, to_dict
from autopath_data.train.stage2 import Stage2Config, format_history, make_config, train_stage2
from autopath_data.train.utility import TERMS


def _plot(history: list[dict], path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [h for h in history if h.get("eval")]
    x = [h["trials"] for h in rows]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for mode, style in (("mean", "-o"), ("sample", "--s")):
        if mode not in rows[0]["eval"]:
            continue
        e = [h["eval"][mode] for h in rows]
        axes[0].plot(x, [v["success"] for v in e], style, label=f"success ({mode})")
        axes[0].plot(x, [v["collision"] for v in e], style, alpha=0.5,
                     label=f"collision ({mode})")  # fmt: skip
        axes[1].plot(x, [v["U"] for v in e], style, label=f"U ({mode})")
        for c, t in enumerate(TERMS):
            axes[2].plot(x, [v[f"u_{t}"] for v in e], style, color=f"C{c}", markersize=3,
                         label=f"u_{t}" if mode == "mean" else None)  # fmt: skip
    axes[0].set_ylabel("rate (held-out one-step)")
    axes[1].set_ylabel("mean utility U")
    axes[2].set_ylabel("mean term value (unweighted)")
    axes[2].set_title("solid: the prior's mean path, dashed: one sample", fontsize=9)
    for ax in axes:
        ax.set_xlabel("trials")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--init", help="Stage I checkpoint (required unless --replot)")
    ap.add_argument("--replot", default="", help="only draw --plot from a run's history.json")
    ap.add_argument("--recipe", default="paper")
    ap.add_argument("--out", default="/tmp/autopath_stage2_bench")
    ap.add_argument("--trials", type=int, default=16384, help="trials of the measured run")
    ap.add_argument("--ablate", action="append", default=[], choices=TERMS)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default="", help="write the report here")
    ap.add_argument("--plot", default="", help="write the learning-curve figure here")
    args = ap.parse_args(argv)
    if args.replot:
        _plot(json.loads(Path(args.replot).read_text()), args.plot or "stage2_curve.png",
              f"Stage II on {args.recipe}: held-out one-step measures")  # fmt: skip
        return 0
    if not args.init:
        ap.error("--init is required")

    from autopath_data.pipeline.recipe import load_recipe

    recipe_set = [s.split(".", 1)[1] for s in args.set if s.startswith("recipe.")]
    sets = [s for s in args.set if not s.startswith("recipe.")]
    sets += [f"utility.{t}.enabled=false" for t in args.ablate]
    data = apply_overrides(to_dict(Stage2Config()), sets)
    data["trials"], data["progress"] = args.trials, False
    cfg = make_config(data)
    default = make_config(apply_overrides(to_dict(Stage2Config()), sets))
    recipe = load_recipe(args.recipe, recipe_set)
    t0 = time.perf_counter()
    res = train_stage2(args.init, recipe, cfg, args.out)
    wall = time.perf_counter() - t0
    hist = res.history
    train = [h["train"] for h in hist if h.get("train")]
    split = ("s_contexts", "s_execute", "s_update")  # of the batch before each evaluation
    evals = [h for h in hist if h.get("eval")]
    t_first = hist[0]["seconds"]  # setup (worlds, routes) + the "before" evaluation
    train_wall = wall - t_first
    per_trial = train_wall / max(res.trials, 1)
    n_eval_default = default.batches // default.eval_every + 1 if default.eval_every else 2
    est = t_first + per_trial * default.trials
    report = {
        "trials": res.trials,
        "batches": res.batches,
        "wall_s": wall,
        "setup_and_first_eval_s": t_first,
        "seconds_per_trial": per_trial,
        "trials_per_s": 1.0 / max(per_trial, 1e-12),
        "last_batch_split_s": {k: train[-1].get(k) for k in split} if train else {},
        "default_trials": default.trials,
        "default_evaluations": n_eval_default,
        "default_run_estimate_s": est,
        "before": evals[0]["eval"] if evals else {},
        "after": evals[-1]["eval"] if evals else {},
        "curve": [
            {"trials": h["trials"], "seconds": h["seconds"], **h.get("eval", {})} for h in evals
        ],  # fmt: skip
        "config": to_dict(cfg),
        "command": " ".join(sys.argv),
    }
    print(format_history(hist, "mean"))
    print("(one sample per context)")
    print(format_history(hist, "sample"))
    print(
        f"{res.trials} trials in {wall:.0f} s ({report['trials_per_s']:.0f} trials/s after "
        f"{t_first:.0f} s of setup + first evaluation); last batch: "
        + ", ".join(f"{k[2:]} {v:.2f} s" for k, v in report["last_batch_split_s"].items())
    )
    print(
        f"default run ({default.trials} trials, evaluations every {default.eval_every} "
        f"batches): ~{est / 60:.1f} min extrapolated from this run"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1, sort_keys=True))
    if args.plot:
        _plot(hist, args.plot, f"Stage II on {args.recipe}: held-out one-step measures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
