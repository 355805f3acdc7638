"""Replay episodes of a planner run cycle by cycle: what the planner saw and chose before the end.

Each episode is run again from the run's own config and checkpoint (an episode is a function
of them, so the replay ends as the recorded one did; the line says both), with the planner's
``plan`` wrapped to keep its fallback, the number of feasible candidates and its movers. For
the last ``--cycles`` cycles it prints the command, the fallback, the feasible count, the
nearest pedestrian (its gap beyond both discs, bearing from the robot's heading, true
velocity) and the tracked mover nearest to that pedestrian (distance of its centre from the
pedestrian's true one, its velocity and radius, and how many movers there were).

    .venv/bin/python benchmarks/crowd_trace.py runs/c55-ap-s5 9,13,24 [--cycles 15]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from autopath_data.evaluate.episode import run_episode
from autopath_data.evaluate.methods import PlannerPolicy, make_policy
from autopath_data.evaluate.records import load_run
from autopath_data.evaluate.runner import one_torch_thread
from autopath_data.evaluate.suites import build_world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="an autopath-eval run directory (a planner method)")
    ap.add_argument("episodes", help="comma-separated episode indices")
    ap.add_argument("--cycles", type=int, default=15, help="cycles to print before the end")
    args = ap.parse_args()
    cfg, ckpt = load_run(args.run)
    policy = make_policy(cfg, ckpt)
    if not isinstance(policy, PlannerPolicy):
        raise SystemExit(f"{args.run}: method {cfg.method!r} is not a planner method")
    log: list[dict] = []
    plan = policy.planner.plan

    def logged(ranges, state, goal, seed=None, t=None):
        res = plan(ranges, state, goal, seed=seed, t=t)
        log.append({"t": t, "fallback": res.fallback, "n_feasible": res.n_feasible,
                    "movers": res.movers.copy()})  # fmt: skip
        return res

    policy.planner.plan = logged
    r_ped = cfg.crowd.radius + cfg.robot.radius
    for i in (int(k) for k in args.episodes.split(",")):
        log.clear()
        with one_torch_thread(cfg):  # as the run's workers: the same episode to the last bit
            res = run_episode(cfg, i, policy, build_world(cfg, i))
        rec = json.loads((args.run / "episodes" / f"{i:05d}.json").read_text())["metrics"]
        print(f"== episode {i}: {res.status} (recorded: {rec['status']}, {rec['time']:.1f} s)")
        ped, pose, cmd = res.arrays["ped_xy"], res.arrays["pose"], res.arrays["cmd"]
        dt = cfg.robot.dt
        for k in range(max(0, len(cmd) - args.cycles), len(cmd)):
            row, p = log[k], pose[k, :2]
            if ped.shape[1] == 0:
                print(f" t {row['t']:5.1f} v {cmd[k, 0]:.2f} w {cmd[k, 1]:+.2f} no pedestrians")
                continue
            gap = np.hypot(*(ped[k] - p).T) - r_ped
            j = int(np.argmin(gap))
            pv = (ped[k + 1, j] - ped[k, j]) / dt
            rel = ped[k, j] - p
            brg = (np.degrees(np.arctan2(rel[1], rel[0]) - pose[k, 2]) + 180.0) % 360.0 - 180.0
            mv = row["movers"]
            if len(mv):
                d = np.hypot(mv[:, 0] - ped[k, j, 0], mv[:, 1] - ped[k, j, 1])
                m = int(np.argmin(d))
                trk = (f"track off {d[m]:.2f} m v ({mv[m, 2]:+.2f}, {mv[m, 3]:+.2f}) "
                       f"r {mv[m, 4]:.2f} of {len(mv)}")  # fmt: skip
            else:
                trk = "no movers"
            me = f"v {cmd[k, 0]:.2f} w {cmd[k, 1]:+.2f} {str(row['fallback']):5s}"
            near = f"ped {j} gap {gap[j]:.2f} bearing {brg:+4.0f} v ({pv[0]:+.2f}, {pv[1]:+.2f})"
            print(f" t {row['t']:5.1f} {me} feasible {row['n_feasible']:3d} | {near} | {trk}")


if __name__ == "__main__":
    main()
