"""``autopath-gen``: make expert-path datasets from recipes.

    autopath-gen list
    autopath-gen run RECIPE --paths N --out DS [--workers W] [--executor local|ray]
                 [--ray-address ADDR] [--seed S] [--resume] [--overwrite] [--set k=v ...]

Bad input (a bad recipe, an existing output without --resume/--overwrite) exits with status 2
and one line on stderr; Ctrl-C exits with 130 after stopping cleanly (completed shards stay,
``--resume`` continues).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from typing import Any

from autopath_data.errors import AutoPathError, ConfigError

PROG = "autopath-gen"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Make expert-path datasets from recipes."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p_list = sub.add_parser("list", help="list the recipes with a one-line description each")
    p_list.set_defaults(func=cmd_list)
    p_run = sub.add_parser("run", help="run a recipe into a dataset")
    p_run.add_argument(
        "recipe", help="recipe name (see `autopath-gen list`) or a path to a TOML file"
    )
    p_run.add_argument("--paths", type=int, required=True, help="number of expert paths to store")
    p_run.add_argument("--out", required=True, help="dataset store: a directory or an fsspec URL")
    p_run.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1, help="parallel units (default: CPUs)"
    )
    p_run.add_argument("--executor", choices=("local", "ray"), default="local")
    p_run.add_argument(
        "--ray-address", default=None, help="Ray cluster address (default: a local Ray)"
    )
    p_run.add_argument(
        "--seed", type=int, default=None, help="root seed (default: the recipe's run.seed)"
    )
    g = p_run.add_mutually_exclusive_group()
    g.add_argument(
        "--resume", action="store_true", help="continue a run: skip shards already complete"
    )
    g.add_argument("--overwrite", action="store_true", help="delete an existing dataset first")
    p_run.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a recipe value, e.g. solver.neural.steps=2000 (repeatable)",
    )
    p_run.add_argument("--no-progress", action="store_true", help="no progress bar")
    p_run.set_defaults(func=cmd_run)
    return parser


def cmd_list(args: argparse.Namespace) -> int:
    from autopath_data.pipeline.recipe import describe, list_recipes

    recipes = list_recipes()
    width = max((len(n) for n in recipes), default=0)
    for name, path in recipes.items():
        print(f"{name:<{width}}  {describe(path)}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from autopath_data.pipeline.runner import RunOptions, run

    if args.workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {args.workers}")
    opts = RunOptions(
        recipe=args.recipe,
        n_paths=args.paths,
        out=args.out,
        workers=args.workers,
        executor=args.executor,
        ray_address=args.ray_address,
        seed=args.seed,
        resume=args.resume,
        overwrite=args.overwrite,
        overrides=tuple(args.overrides),
        progress=not args.no_progress,
    )
    result = run(opts)
    print(format_summary(result))
    return 130 if result.get("interrupted") else 0


def format_summary(r: dict[str, Any]) -> str:
    """The end-of-run summary: counts, speed, size, solver mix, rejections, stage times."""
    mix = ", ".join(f"{k} {v}" for k, v in sorted(r.get("solver_mix", {}).items())) or "-"
    rej = ", ".join(f"{k} {v}" for k, v in sorted(Counter(r.get("rejected", {})).items())) or "none"
    stages = ", ".join(f"{k} {v:.1f}s" for k, v in r.get("stage_seconds", {}).items()) or "-"
    head = "interrupted" if r.get("interrupted") else "done"
    bpp = r.get("bytes_per_pair")
    lines = [
        f"{PROG}: {head}: {r['out']}",
        f"  paths {r['paths']:,} / {r['n_paths']:,}   pairs {r['pairs']:,}"
        f"   shards {r['shards_done']}/{r['n_shards']}"
        f" (this run {r['units_run']}, skipped {r['units_skipped']})",
        f"  wall {r['wall_seconds']:.1f} s   {r['paths_per_second']:.1f} paths/s"
        + (f"   {bpp:.0f} bytes/pair" if bpp else "")
        + f"   {r.get('bytes', 0) / 1e6:.1f} MB on disk",
        f"  solver mix: {mix}",
        f"  rejected queries: {rej}",
        f"  stage seconds (summed over units): {stages}",
    ]
    if r.get("interrupted"):
        lines.append(f"  resume with: {PROG} run ... --resume")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    t0 = time.time()
    try:
        return int(args.func(args) or 0)
    except AutoPathError as e:
        msg = " ".join(str(e).split())
        print(f"{PROG}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted after {time.time() - t0:.0f} s", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
