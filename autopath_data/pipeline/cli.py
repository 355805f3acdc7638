"""``autopath-gen``: make expert-path datasets from recipes.

    autopath-gen list [--json]
    autopath-gen run RECIPE --paths N --out DS [--workers W] [--executor local|ray]
                 [--ray-address ADDR] [--ray-retries N] [--no-ray-logs] [--seed S]
                 [--resume] [--overwrite] [--break-lease] [--set k=v ...] [--no-progress]
                 [--json]

The progress bar (stderr) counts paths within running shards too (paths solved and
fcl-validated so far; a shard's count is exact once it is written), then shows finalize's
pass over the shards; ``--json`` prints only the summary on stdout.

Parsing, errors and exit statuses come from :mod:`autopath_data.cli`. Bad input (a bad
recipe, an existing output without --resume/--overwrite) exits with status 2 and one line on
stderr; Ctrl-C, SIGTERM and SIGHUP stop the workers cleanly and exit with
128 + the signal number (130, 143, 129; completed shards stay, ``--resume`` continues).
A run holds a lease on its store: a second run on it exits 2 naming the holder.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from collections import Counter
from typing import Any

from autopath_data import cli
from autopath_data.config import fields_from
from autopath_data.errors import ConfigError

PROG = "autopath-gen"


def build_parser() -> argparse.ArgumentParser:
    parser = cli.root_parser(
        PROG,
        "Make expert-path datasets from recipes (generators/*.toml, or a TOML file of your own).",
        epilog="example:\n  autopath-gen run paper --paths 2000 --out out/demo --workers 2",
    )
    sub = cli.subcommands(parser)
    p_list = cli.add_command(
        sub,
        "list",
        help="List the packaged recipes with a one-line description each.",
        example="autopath-gen list",
    )
    p_list.add_argument("--json", action="store_true", help="Print the recipes as JSON.")
    p_list.set_defaults(func=cmd_list)
    p_run = cli.add_command(
        sub,
        "run",
        help="Run a recipe into a dataset.",
        description="Run a recipe into a dataset. Ctrl-C, SIGTERM and SIGHUP stop the workers "
        "cleanly (status 128 + the signal number); completed shards stay and --resume "
        "continues the run.",
        example=(
            "autopath-gen run paper --paths 2000 --out out/demo --workers 2",
            "autopath-gen run rooms --paths 50000 --out data/rooms "
            "--set solver.ompl.iterations=5000",
            "autopath-gen run paper --paths 2000 --out out/demo --resume",
        ),
    )
    p_run.add_argument(
        "recipe",
        metavar="RECIPE",
        help="Recipe name (see 'autopath-gen list') or the path to a TOML file.",
    )
    p_run.add_argument(
        "--paths", type=int, required=True, metavar="N", help="Number of expert paths to store."
    )
    cli.add_out(
        p_run,
        "Dataset store to write: a directory or an fsspec URL (memory://, s3://, ...).",
        metavar="DATASET",
    )
    p_run.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        metavar="W",
        help="Work units run in parallel; the default is the number of CPUs.",
    )
    p_run.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="Where the work units run: local processes, or a Ray cluster.",
    )
    p_run.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="Ray cluster address, e.g. 'auto'; by default a local Ray is started.",
    )
    p_run.add_argument(
        "--ray-retries",
        type=int,
        default=3,
        metavar="N",
        help="With --executor ray: how often Ray reruns a unit whose worker died (node lost, "
        "OOM kill); safe, a rerun unit rewrites its whole shard. A unit's own error is never "
        "retried. In [0, 100] (default: 3).",
    )
    p_run.add_argument(
        "--ray-logs",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="With --executor ray: show the Ray workers' output (warnings, errors) in this "
        "terminal; --no-ray-logs hides it (when this run starts Ray). Default: shown.",
    )
    p_run.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="S",
        help="Root seed of the run; by default the recipe's run.seed.",
    )
    g = p_run.add_mutually_exclusive_group()
    g.add_argument(
        "--resume",
        action="store_true",
        help="Continue a run: shards already complete are skipped.",
    )
    g.add_argument(
        "--overwrite",
        action="store_true",
        help="Replace an existing dataset made by this toolkit (anything else is never deleted).",
    )
    p_run.add_argument(
        "--break-lease",
        action="store_true",
        help="Take over a store whose lease is stale (its run died); a live lease is never broken.",
    )
    cli.add_overrides(
        p_run,
        "Override a recipe value (a TOML value), e.g. solver.neural.training.steps=2000; "
        "repeatable.",
        dest="overrides",
    )
    p_run.add_argument("--json", action="store_true", help="Print the run's summary as JSON.")
    cli.add_no_progress(p_run)
    p_run.set_defaults(func=cmd_run)
    return parser


def cmd_list(args: argparse.Namespace) -> int:
    from autopath_data.pipeline.recipe import describe, list_recipes

    recipes = list_recipes()
    if args.json:
        rows = {n: {"path": str(p), "description": describe(p)} for n, p in recipes.items()}
        print(json.dumps(rows, indent=2))
        return 0
    width = max((len(n) for n in recipes), default=0)
    for name, path in recipes.items():
        print(f"{name:<{width}}  {describe(path)}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from autopath_data.pipeline.runner import RunOptions, run

    if args.workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {args.workers}")
    # every other option is the flag of its name (--ray-address: ray_address, ...)
    opts = fields_from(
        RunOptions,
        args,
        n_paths=args.paths,
        overrides=tuple(args.overrides),
        progress=not args.no_progress,
    )
    result = run(opts)
    print(json.dumps(result, default=str) if args.json else format_summary(result))
    if result.get("interrupted"):
        return 128 + int(result.get("signal") or signal.SIGINT)
    return 0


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
    return cli.run_main(PROG, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
