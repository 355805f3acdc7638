"""Closed-loop evaluation cost and figures: suites x methods with ``autopath-eval``'s library.

For each (suite, method) it runs ``--episodes`` episodes on ``--workers`` processes, writes
the run under ``--out/SUITE-METHOD`` and prints the merged paper-style table, the wall time,
the mean simulation cost per control step (everything but the policy) and the policy's
time per cycle, and the wall time a 100-episode suite would take at that rate.

    .venv/bin/python benchmarks/evaluation.py --suites static-dense,crowd35 \\
        --methods dwa,oracle --episodes 20 --workers 2 --out out/eval-bench
    .venv/bin/python benchmarks/evaluation.py --suites crowd55 --methods dwa \\
        --set crowd.robot_obstacle_weight=0.1 --episodes 20 --out out/eval-w01

Planner methods need ``--ckpt`` (bern-samp runs without one).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from autopath_data.evaluate.config import load_suite_config
from autopath_data.evaluate.report import markdown_table
from autopath_data.evaluate.runner import run_suite


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suites", default="static-dense,crowd35")
    ap.add_argument("--methods", default="dwa,oracle")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ckpt", default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--pictures", action="store_true", help="Also draw a picture per episode.")
    ap.add_argument("--out", default="out/eval-bench")
    args = ap.parse_args()
    summaries, timing = [], []
    for suite in args.suites.split(","):
        for method in args.methods.split(","):
            overrides = [*args.set, "output.gifs=0"]
            if not args.pictures:
                overrides.append("output.pictures=false")
            cfg = load_suite_config(suite, None, overrides, method=method, seed=args.seed,
                                    episodes=args.episodes)  # fmt: skip
            out = Path(args.out) / f"{suite}-{method}"
            t0 = time.perf_counter()
            s = run_suite(cfg, out, ckpt=args.ckpt, workers=args.workers, progress=False,
                          overwrite=True)  # fmt: skip
            wall = time.perf_counter() - t0
            eps = s["episodes"]
            cycles = sum(e["cycles"] for e in eps)
            ep_wall = sum(e["wall_s"] for e in eps)
            policy_s = sum(e["planner_ms"] * e["cycles"] for e in eps) / 1e3
            summaries.append(s)
            timing.append({
                "suite": suite, "method": method, "episodes": len(eps), "workers": args.workers,
                "wall_s": round(wall, 1), "cycles": cycles,
                "sim_ms_per_step": round((ep_wall - policy_s) / max(cycles, 1) * 1e3, 2),
                "policy_ms_per_cycle": round(policy_s / max(cycles, 1) * 1e3, 2),
                "wall_s_per_100_episodes": round(wall / len(eps) * 100, 1),
            })  # fmt: skip
            print(json.dumps(timing[-1]), flush=True)
    print()
    print(markdown_table(summaries), end="")
    print()
    print("| suite | method | workers | wall (s) | sim ms/step | policy ms/cycle | 100 ep (s) |")
    print("|---|---|---|---|---|---|---|")
    for t in timing:
        print(f"| {t['suite']} | {t['method']} | {t['workers']} | {t['wall_s']} | "
              f"{t['sim_ms_per_step']} | {t['policy_ms_per_cycle']} | "
              f"{t['wall_s_per_100_episodes']} |")  # fmt: skip


if __name__ == "__main__":
    main()
