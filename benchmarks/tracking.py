"""How well the planner's motion tracker sees the crowd, scored against the simulator's truth.

Runs crowd episodes in this process (``run_one``, no pictures) and records, every planning
cycle, the scan's blobs and the planner's movers (``PlanResult.movers``). Afterwards each
cycle is compared with the pedestrians' true positions saved with the episode (the
simulator's, not the tracker's). A pedestrian counts when it is within ``--range`` m of the
robot, at least 5 beams end on its disc (2 cm) and it walks at >= 0.3 m/s. Reported:

- blob recall: a blob centre within 0.3 m of it;
- mover recall: a mover within 0.4 m (also for the pedestrians within 1.2 m);
- the matched movers' velocity error (median, p90; m/s);
- false movers: movers with no pedestrian within 0.5 m, per cycle.

    .venv/bin/python benchmarks/tracking.py --ckpt runs/prior/best.pt --episodes 0,6,10 \\
        --out /tmp/tracking [--set planner.motion.shape=chord ...]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from autopath_data.evaluate.config import load_suite_config
from autopath_data.evaluate.records import episode_name
from autopath_data.evaluate.runner import run_one
from autopath_data.planner import planner as planner_module
from autopath_data.planner.motion import blobs
from autopath_data.planner.sampling import rotate


def _to_world(p: np.ndarray, state) -> np.ndarray:
    return rotate(np.asarray(p, dtype=np.float64).reshape(-1, 2), state.yaw) + [state.x, state.y]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="crowd55")
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--episodes", default="0,6,10", help="comma-separated episode indices")
    ap.add_argument("--out", required=True)
    ap.add_argument("--range", type=float, default=2.5, help="m from the robot")
    ap.add_argument("--set", action="append", default=[], help="suite override key=value")
    args = ap.parse_args(argv)
    cycles: list[tuple] = []
    plan = planner_module.Planner.plan

    def recording(self, ranges, state, goal, *a, **k):
        res = plan(self, ranges, state, goal, *a, **k)
        pts = self.lidar.points(np.asarray(ranges, dtype=np.float64)[None])[0]
        centres, _, _ = blobs(pts, self.config.motion)
        cycles.append((_to_world(pts, state), _to_world(centres, state), np.asarray(res.movers)))
        return res

    planner_module.Planner.plan = recording
    cfg = load_suite_config(args.suite, overrides=["output.pictures=false", *args.set],
                            method="autopath")  # fmt: skip
    radius = cfg.crowd.radius
    n = {"seen": 0, "blob": 0, "mover": 0, "near": 0, "near_mover": 0, "cycles": 0, "false": 0}
    verr: list[float] = []
    for e in (int(x) for x in args.episodes.split(",")):
        cycles.clear()
        m = run_one(cfg, e, args.ckpt, args.out)
        with np.load(f"{args.out}/episodes/{episode_name(e)}.npz") as d:
            t, pose, ped = d["t"], d["pose"], d["ped_xy"]
        for k, (hits, centres, movers) in enumerate(cycles):
            if k < 1 or k + 1 >= len(t):
                continue
            n["cycles"] += 1
            vel = (ped[k + 1] - ped[k - 1]) / (t[k + 1] - t[k - 1])
            if len(movers):
                dm = np.hypot(*(movers[:, None, :2] - ped[k][None]).transpose(2, 0, 1))
                n["false"] += int((dm.min(1) > 0.5).sum())
            dist = np.hypot(*(ped[k] - pose[k, :2]).T)
            ok = np.isfinite(hits).all(1)
            for j in np.flatnonzero((dist < args.range) & (np.hypot(*vel.T) >= 0.3)):
                on = ok & (np.abs(np.hypot(*(hits - ped[k, j]).T) - radius) < 0.02)
                if on.sum() < 5:
                    continue
                n["seen"] += 1
                near = dist[j] < 1.2
                n["near"] += int(near)
                if len(centres) and np.hypot(*(centres - ped[k, j]).T).min() < 0.3:
                    n["blob"] += 1
                if len(movers):
                    dd = np.hypot(*(movers[:, :2] - ped[k, j]).T)
                    i = int(np.argmin(dd))
                    if dd[i] < 0.4:
                        n["mover"] += 1
                        n["near_mover"] += int(near)
                        verr.append(float(np.hypot(*(movers[i, 2:4] - vel[j]))))
        print(json.dumps({"episode": e, "status": m["status"], "cycles": len(cycles)}), flush=True)
    out = {
        "pedestrians_seen": n["seen"],
        "blob_recall": round(n["blob"] / max(n["seen"], 1), 3),
        "mover_recall": round(n["mover"] / max(n["seen"], 1), 3),
        "mover_recall_within_1.2m": round(n["near_mover"] / max(n["near"], 1), 3),
        "velocity_error_median": round(float(np.median(verr)), 3) if verr else None,
        "velocity_error_p90": round(float(np.percentile(verr, 90)), 3) if verr else None,
        "false_movers_per_cycle": round(n["false"] / max(n["cycles"], 1), 3),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
