"""Where the robot really is 1 s after planning, against the plan and against the tracker's
rollout (``PursuitRollout``), over the cycles of a finished crowd or static run.

For every ``--stride``-th cycle k of each episode (the chosen trajectory ``plans[k]``, world
frame, saved by ``autopath-eval run``), the plan's point at ``--ahead`` s and the rollout's
(the pure-pursuit tracker and the unicycle's limits run forward on that one plan from the
robot's pose and speeds at k) are compared with the recorded pose at k + ``ahead / dt``.
The robot replans every cycle, so neither prediction can be exact; the gap between them is
what holding one plan and executing it as a unicycle does. Split by the robot's speed at k
(below / above ``--slow`` m/s).

    .venv/bin/python benchmarks/execution.py /tmp/runs/c55-ap-s0 --episodes 40
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from autopath_data.evaluate.records import load_arrays, load_run
from autopath_data.evaluate.robot import PursuitRollout
from autopath_data.geometry import to_frame
from autopath_data.planner import PlannerConfig
from autopath_data.planner.bernstein import BernsteinBasis
from autopath_data.planner.sampling import rotate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", help="An autopath-eval run directory of a planner method.")
    ap.add_argument("--episodes", type=int, default=40, help="The first N episodes.")
    ap.add_argument("--stride", type=int, default=3)
    ap.add_argument("--ahead", type=float, default=1.0, help="Seconds ahead.")
    ap.add_argument("--slow", type=float, default=0.1, help="Speed split (m/s).")
    args = ap.parse_args()
    run = Path(args.run)
    cfg, _ = load_run(run)
    pcfg = PlannerConfig.from_dict({**cfg.planner, "method": cfg.planner_method})
    points = pcfg.points
    times = BernsteinBasis(pcfg.order, pcfg.points, pcfg.horizon).times
    rollout = PursuitRollout(cfg.tracker, cfg.robot)
    steps = int(round(args.ahead / cfg.robot.dt))
    i_ahead = int(np.argmin(np.abs(times - args.ahead)))
    err = {"slow": ([], []), "moving": ([], [])}
    for i in range(args.episodes):
        a = load_arrays(run, i)
        pose, cmd, plans = a["pose"], a["cmd"], a["plans"]
        for k in range(1, len(cmd) - steps, args.stride):
            p = plans[k].astype(np.float64)
            if p.shape[0] != points or not np.isfinite(p).all():
                continue
            x, y, yaw = pose[k]
            rel = to_frame(p - [x, y], np.float64(yaw))  # into the robot frame at k
            vel = np.gradient(rel, times, axis=0)
            v, w = cmd[k - 1]
            r = rollout(times, rel[:, None], vel[:, None], v, w, args.ahead)[-1, 0]
            r_w = rotate(r[None], yaw)[0] + [x, y]
            truth = pose[k + steps, :2]
            key = "slow" if v < args.slow else "moving"
            err[key][0].append(np.hypot(*(p[i_ahead] - truth)))
            err[key][1].append(np.hypot(*(r_w - truth)))
    print("| robot speed | cycles | plan: median / p90 (m) | rollout: median / p90 (m) |")
    print("|---|---|---|---|")

    def q(e: list[float]) -> str:
        lo, hi = np.percentile(e, [50, 90])
        return f"{lo:.3f} / {hi:.3f}"

    for key, (e_plan, e_roll) in err.items():
        if not e_plan:
            continue
        name = f"< {args.slow} m/s" if key == "slow" else f">= {args.slow} m/s"
        print(f"| {name} | {len(e_plan)} | {q(e_plan)} | {q(e_roll)} |")


if __name__ == "__main__":
    main()
