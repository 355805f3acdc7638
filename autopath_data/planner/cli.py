"""``autopath-plan``: one planning cycle as a picture, and cycle timings / feasibility.

``autopath-plan show --ckpt C --world FAMILY --seed S --pose x,y,yaw --goal x,y --out P.png
[--method M] [--json]`` casts the dataset's LiDAR in the world at the pose, plans once and
draws the world, the scan, the provisional goals, every candidate, seed and refined
trajectory and the chosen one; it prints the stage timings. ``autopath-plan bench --ckpt C
--cycles N [--data DS | --world FAMILY] [--method M ...] [--json]`` plans on held-out dataset
states (or random free poses in a world) and reports median / p95 ms per stage, the feasible
fraction and the world clearance. ``--config FILE`` (a PlannerConfig TOML) and ``--set
KEY=VALUE`` set planner values; ``--data DS`` takes the canonical parameters from a dataset.
A thin layer over :mod:`autopath_data.planner` (parsing and errors: :mod:`autopath_data.cli`).
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np

from autopath_data.cli import add_command, root_parser, run_main, subcommands
from autopath_data.config import apply_overrides, check_range
from autopath_data.errors import ConfigError

PROG = "autopath-plan"
METHOD_CHOICES = ("autopath", "bern-samp", "ng-only", "mean")


def _floats(text: str, n: int, name: str) -> np.ndarray:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(name, f"expected {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ConfigError(name, f"expected {n} finite comma-separated numbers, got {text!r}")
    return np.array(vals)


def _config(args: argparse.Namespace, method: str):
    from autopath_data.planner.config import PlannerConfig, read_table

    table: dict[str, Any] = {}
    if args.config:
        table = read_table(args.config)
    table = apply_overrides(table, args.set or [])
    table["method"] = method
    if getattr(args, "data", None) and "canonical" not in table:
        from autopath_data.dataset import open_dataset
        from autopath_data.planner.bench import canonical_from_metadata

        table["canonical"] = canonical_from_metadata(open_dataset(args.data).metadata)
    return PlannerConfig.from_dict(table)


def _planner(args: argparse.Namespace, method: str):
    from autopath_data.planner.planner import Planner

    cfg = _config(args, method)
    if args.ckpt:
        return Planner.from_checkpoint(args.ckpt, cfg, device=args.device)
    if method != "bern-samp":
        raise ConfigError("--ckpt", f"method {method!r} needs a prior checkpoint")
    return Planner(None, cfg)


def _world(name: str, seed: int):
    """A world from a recipe name (its family and params) or a family name (its defaults)."""
    from autopath_data.pipeline.recipe import list_recipes, load_recipe
    from autopath_data.worlds.families import FAMILIES, make_world

    check_range(seed, "--seed", 0, 2**63, hi_open=True)
    if name in list_recipes():
        w = load_recipe(name).world
        return make_world(w.family, w.params, seed, w.resolution)
    if name in FAMILIES:
        return make_world(name, None, seed)
    known = sorted(set(list_recipes()) | set(FAMILIES))
    raise ConfigError(
        "--world", f"unknown world {name!r} (recipes or families: {', '.join(known)})"
    )


def _threads(n: int) -> None:
    import torch

    check_range(n, "--threads", 1, 1024)
    torch.set_num_threads(n)


def _show(args: argparse.Namespace) -> int:
    from autopath_data.canonical.lidar import Lidar
    from autopath_data.planner.planner import RobotState
    from autopath_data.planner.plot import plot_plan

    _threads(args.threads)
    pose = _floats(args.pose, 3, "--pose")
    goal = _floats(args.goal, 2, "--goal")
    world = _world(args.world, args.seed)
    planner = _planner(args, args.method)
    cfg = planner.config
    ranges = Lidar(cfg.canonical.lidar).scan(world, pose[None])[0]
    state = RobotState(*pose, v=args.speed)
    res = planner.plan(ranges, state, goal)
    title = f"{args.world} seed {args.seed}  pose {args.pose}  goal {args.goal}"
    plot_plan(args.out, res, pose, goal, world, res.sdf, cfg.canonical.window,
              cfg.platform.footprint_radius, title=title)  # fmt: skip
    summary = res.summary() | {"out": str(args.out)}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        feas = "feasible" if res.feasible else f"no feasible trajectory: {res.fallback}"
        print(f"{res.method}: {feas} ({res.n_feasible}/{len(res.refined)} refined candidates)")
        print("  " + "  ".join(f"{k} {v:.1f} ms" for k, v in res.timings.items()))
        print(f"  clearance {res.clearance:.3f} m  picture {args.out}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from autopath_data.planner.bench import (
        dataset_states,
        format_summary,
        run_cycles,
        summarise,
        world_states,
    )

    _threads(args.threads)
    check_range(args.cycles, "--cycles", 1, 10**6)
    check_range(args.warmup, "--warmup", 0, 1000)
    check_range(args.speed, "--speed", 0, 20, unit="m/s")
    if args.data:
        states, _ = dataset_states(args.data, args.cycles + args.warmup, args.state_seed)
    elif args.world:
        world = _world(args.world, args.seed)
        states = world_states(world, args.cycles + args.warmup, args.state_seed)
    else:
        raise ConfigError("--data", "give a dataset (--data DS) or a world (--world FAMILY)")
    out: dict[str, Any] = {}
    for method in args.method or ["autopath"]:
        planner = _planner(args, method)
        run_cycles(planner, states[: args.warmup], args.speed)  # compile, warm caches
        planner.reset()
        recs = run_cycles(planner, states[args.warmup :], args.speed)
        out[method] = summarise(recs)
        if not args.json:
            print(format_summary(method, out[method]), flush=True)
    if args.json:
        print(json.dumps(out, indent=2))
    return 0


def _common(p: argparse.ArgumentParser, ckpt_required: bool = False) -> None:
    p.add_argument("--ckpt", metavar="CKPT", help="Stage I checkpoint (autopath-train); "
                   "not needed for --method bern-samp.")  # fmt: skip
    p.add_argument("--config", metavar="FILE", help="PlannerConfig TOML file.")
    p.add_argument("--set", metavar="KEY=VALUE", action="append",
                   help="Override a planner value (a TOML value), e.g. optimizer.inner=13; "
                   "repeatable.")  # fmt: skip
    p.add_argument("--device", default="cpu", help="torch device of the prior.")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads.")
    p.add_argument("--speed", type=float, default=0.0,
                   help="The robot's forward speed at planning time (m/s).")  # fmt: skip
    p.add_argument("--json", action="store_true", help="Print JSON instead of text.")


def build_parser() -> argparse.ArgumentParser:
    parser = root_parser(
        PROG,
        "The online planner (paper Sec. III-E): multi-goal prior samples, Bernstein seeds, "
        "PRIEST-like refinement, selection.",
    )
    sub = subcommands(parser)
    p = add_command(
        sub,
        "show",
        help="Plan one cycle in a world and draw it.",
        example="autopath-plan show --ckpt runs/prior/best.pt --world paper --seed 3 "
        "--pose 5,5,0.3 --goal 7.5,6 --out plan.png",
    )
    _common(p)
    p.add_argument("--world", required=True, help="Recipe or world family name.")
    p.add_argument("--seed", type=int, default=0, help="World seed.")
    p.add_argument("--pose", required=True, metavar="X,Y,YAW", help="Robot pose (m, m, rad).")
    p.add_argument("--goal", required=True, metavar="X,Y", help="Nominal local goal (m).")
    p.add_argument("--out", required=True, metavar="PNG", help="Picture to write.")
    p.add_argument("--method", choices=METHOD_CHOICES, default="autopath", help="Planner method.")
    p.set_defaults(func=_show)
    p = add_command(
        sub,
        "bench",
        help="Time planning cycles and measure feasibility on test states.",
        example=[
            "autopath-plan bench --ckpt runs/prior/best.pt --data data/paper --cycles 200",
            "autopath-plan bench --world paper --method bern-samp --cycles 50 --json",
        ],
    )
    _common(p)
    p.add_argument("--data", metavar="DATASET", help="Held-out states (validation worlds) of "
                   "this dataset; also its canonical parameters.")  # fmt: skip
    p.add_argument("--world", help="Random free states in this recipe's / family's world.")
    p.add_argument("--seed", type=int, default=0, help="World seed (with --world).")
    p.add_argument("--state-seed", type=int, default=0, help="Seed of the state draw.")
    p.add_argument("--cycles", type=int, default=100, help="Timed cycles per method.")
    p.add_argument("--warmup", type=int, default=3, help="Untimed cycles first (compilation).")
    p.add_argument("--method", choices=METHOD_CHOICES, action="append",
                   help="Planner method; repeatable (default: autopath).")  # fmt: skip
    p.set_defaults(func=_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    return run_main(PROG, build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
