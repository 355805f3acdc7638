"""How well are pedestrians predicted? Constant velocity against the social force model
(``planner.motion.prediction``), scored against the simulator's own future positions.

Episodes of a planner run are replayed from its config and checkpoint (they end as recorded)
with the planner's tracker wrapped, so that every cycle's movers (robot frame, as the planner
got them) and the robot's speed are kept. Both predictions are made from the same movers (the
social one with the world's obstacle outlines as its static map, as the planner gets them in
the evaluation) and compared, ``--horizon`` s later, with the true centre of the pedestrian
each mover tracks (the nearest within 0.3 m of the mover's centre now), for movers whose
pedestrian is within ``--near`` m of the robot ("tracked"; "tracked true-state cv": the same
pedestrians at their true velocity). The same is done from the true pedestrian states
("true": every pedestrian within 5 m a mover, its velocity the simulator's): the models'
error without the tracker's. ``--variant NAME:K=V,...``: one more social model with those
``SocialPrediction`` settings. Prints mean / median / p90 / p99 error (m).

    .venv/bin/python benchmarks/prediction.py runs/c55L-def-s0 --episodes 0-19
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from autopath_data.config import parse_value
from autopath_data.evaluate.crowd import outline_points
from autopath_data.evaluate.episode import run_episode
from autopath_data.evaluate.methods import PlannerPolicy, make_policy
from autopath_data.evaluate.records import load_run
from autopath_data.evaluate.runner import one_torch_thread
from autopath_data.evaluate.suites import build_world
from autopath_data.planner.motion import Movers, SocialPrediction, social_rollout
from autopath_data.planner.sampling import rotate


def predict(mv: Movers, points: np.ndarray, robot_velocity: np.ndarray,
            model: SocialPrediction | None, horizon: float) -> np.ndarray:  # fmt: skip
    """Centres [M, 2] ``horizon`` s ahead: constant velocity (``model`` None) or social."""
    if model is not None:
        mv = social_rollout(mv, points, robot_velocity, horizon, model)
    return mv.at(np.array([horizon]))[0]


def _summary(name: str, e: list[np.ndarray]) -> str:
    x = np.concatenate(e) if e else np.zeros(0)
    if not len(x):
        return f"{name:28s} n=0"
    q = np.quantile(x, [0.5, 0.9, 0.99])
    return (f"{name:28s} n={len(x):6d} mean {x.mean():.3f} median {q[0]:.3f} "
            f"p90 {q[1]:.3f} p99 {q[2]:.3f} m")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="an autopath-eval run directory (a planner method)")
    ap.add_argument("--episodes", default="0-9", help="A-B (inclusive) or comma-separated")
    ap.add_argument("--horizon", type=float, default=1.0, help="prediction time (s)")
    ap.add_argument("--near", type=float, default=2.0, help="pedestrians this near the robot")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME:K=V,K=V",
                    help="also a social model with these SocialPrediction settings")  # fmt: skip
    args = ap.parse_args()
    cfg, ckpt = load_run(args.run)
    policy = make_policy(cfg, ckpt)
    if not isinstance(policy, PlannerPolicy):
        raise SystemExit(f"{args.run}: method {cfg.method!r} is not a planner method")
    planner = policy.planner
    base = planner.config.motion.social
    models = {"social": base}
    for text in args.variant:
        name, _, kv = text.partition(":")
        over = {k: parse_value(v) for k, v in (x.split("=", 1) for x in kv.split(",") if x)}
        models[name] = dataclasses.replace(base, **over)
    log: list[dict] = []
    update, plan = planner.motion.update, planner.plan

    def kept_update(points, pose, t):
        mv = update(points, pose, t)
        log[-1]["movers"] = mv
        return mv

    def kept_plan(ranges, state, goal, seed=None, t=None):
        log.append({"v": float(state.v)})
        return plan(ranges, state, goal, seed=seed, t=t)

    planner.motion.update, planner.plan = kept_update, kept_plan
    if "-" in args.episodes:
        a, b = (int(x) for x in args.episodes.split("-"))
        episodes = range(a, b + 1)
    else:
        episodes = [int(x) for x in args.episodes.split(",")]
    dt = cfg.robot.dt
    h = int(round(args.horizon / dt))
    names = ["cv", *models]
    err: dict[str, list[np.ndarray]] = {f"{w} {n}": [] for w in ("tracked", "true") for n in names}
    err["tracked true-state cv"] = []
    for i in episodes:
        log.clear()
        world = build_world(cfg, i)
        with one_torch_thread(cfg):
            res = run_episode(cfg, i, policy, world)
        ped, pose = res.arrays["ped_xy"].astype(np.float64), res.arrays["pose"]
        outline = outline_points(world)
        for k, row in enumerate(log):
            if k + h >= len(ped) or k < 1 or "movers" not in row:
                continue
            p, yaw = pose[k, :2], pose[k, 2]
            near = np.hypot(*(ped[k] - p).T) < args.near
            # tracked: the planner's own movers
            mv: Movers = row["movers"]
            if len(mv):
                cw = p + rotate(mv.centres, yaw)
                d = np.hypot(
                    cw[:, None, 0] - ped[k][None, :, 0], cw[:, None, 1] - ped[k][None, :, 1]
                )
                j = d.argmin(1)
                ok = (d[np.arange(len(cw)), j] < 0.3) & near[j]
                if ok.any():
                    walls = rotate(outline - p, -yaw)  # the planner's map, robot frame
                    rv = np.array([row["v"], 0.0])
                    truth = ped[k + h, j[ok]]
                    jk = j[ok]  # the same pedestrians at constant true velocity
                    true_v = (ped[k, jk] - ped[k - 1, jk]) / dt
                    err["tracked true-state cv"].append(
                        np.hypot(*(ped[k, jk] + args.horizon * true_v - truth).T)
                    )
                    for name in names:
                        at = predict(mv, walls, rv, models.get(name), args.horizon)
                        err[f"tracked {name}"].append(
                            np.hypot(*(p + rotate(at[ok], yaw) - truth).T)
                        )
            # true states (world frame, the robot's position as the origin)
            sel = np.hypot(*(ped[k] - p).T) < 5.0
            m = near[sel]
            if not m.any():
                continue
            c, v = ped[k][sel] - p, (ped[k][sel] - ped[k - 1][sel]) / dt
            rv = (pose[k, :2] - pose[k - 1, :2]) / dt
            pts = outline[np.hypot(*(outline - p).T) < 8.0] - p
            truth = ped[k + h][sel][m] - p
            true_mv = Movers(c, v, np.full(len(c), cfg.crowd.radius))
            for name in names:
                at = predict(true_mv, pts, rv, models.get(name), args.horizon)
                err[f"true {name}"].append(np.hypot(*(at[m] - truth).T))
        print(f"episode {i}: {res.status}", flush=True)
    print(
        f"prediction error at {args.horizon:g} s, pedestrians within {args.near:g} m of the robot:"
    )
    for name, e in err.items():
        print(_summary(name, e))


if __name__ == "__main__":
    main()
