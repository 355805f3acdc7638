"""How often the planner's motion tracker sees movers, per episode of an evaluation suite.

In a static suite every mover is spurious (a blob whose centre seemed to move); in a crowd
suite this shows how many pedestrians the planner tracks. Runs the episodes in this process
(``run_one``, no pictures) with a wrapper that counts ``len(PlanResult.movers)`` per cycle:

    .venv/bin/python benchmarks/movers.py --suite static-dense --ckpt runs/prior/best.pt \\
        --episodes 0,1,2 --out /tmp/movers
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from autopath_data.evaluate.config import load_suite_config
from autopath_data.evaluate.runner import run_one
from autopath_data.planner import planner as planner_module


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="static-dense")
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--episodes", default="0,1,2", help="comma-separated episode indices")
    ap.add_argument("--method", default="autopath")
    ap.add_argument("--out", required=True)
    ap.add_argument("--set", action="append", default=[], help="suite override key=value")
    args = ap.parse_args(argv)
    counts: list[int] = []
    plan = planner_module.Planner.plan

    def counting(self, *a, **k):
        res = plan(self, *a, **k)
        counts.append(len(res.movers))
        return res

    planner_module.Planner.plan = counting
    cfg = load_suite_config(args.suite, overrides=["output.pictures=false", *args.set],
                            method=args.method)  # fmt: skip
    rows = []
    for e in (int(x) for x in args.episodes.split(",")):
        counts.clear()
        m = run_one(cfg, e, args.ckpt, args.out)
        c = np.array(counts)
        rows.append({"episode": e, "status": m["status"], "cycles": len(c),
                     "cycles_with_movers": int((c > 0).sum()),
                     "max_movers": int(c.max(initial=0))})  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)
    total = sum(r["cycles"] for r in rows)
    flagged = sum(r["cycles_with_movers"] for r in rows)
    print(f"{flagged} of {total} cycles with movers")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
