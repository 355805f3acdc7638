"""``autopath-eval``: closed-loop evaluation of navigation methods (a thin layer over
:mod:`autopath_data.evaluate`).

``autopath-eval run --suite static-dense|crowd35|crowd55|barn --method M --episodes N --seed S
--out DIR [--ckpt C] [--workers W] [--config eval.toml] [--set key=value] [--json]`` runs a
suite; ``autopath-eval table DIR...`` merges runs into one paper-style table;
``autopath-eval compare --a DIR... --b DIR...`` pairs two methods' episodes (McNemar);
``autopath-eval irsim`` exports an episode as an IR-SIM scenario; ``autopath-eval methods``
lists the methods that can run here. Bad input: exit 2 with one line; Ctrl-C keeps the
finished episodes (exit 130).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from autopath_data.cli import (
    add_command,
    add_no_progress,
    add_overrides,
    root_parser,
    run_main,
    subcommands,
)
from autopath_data.errors import ConfigError
from autopath_data.evaluate.config import METHODS, SUITES, load_suite_config

PROG = "autopath-eval"


def _config(args: argparse.Namespace):
    return load_suite_config(
        args.suite,
        args.config,
        args.set,
        method=args.method,
        seed=args.seed,
        episodes=args.episodes,
    )


def _run(args: argparse.Namespace) -> int:
    from autopath_data.evaluate.runner import run_suite
    from autopath_data.evaluate.suites import check_held_out

    cfg = _config(args)
    if args.no_pictures:
        import dataclasses

        cfg = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, pictures=False))
    if args.gifs is not None:
        import dataclasses

        cfg = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, gifs=args.gifs))
    if args.train_data:
        check_held_out(cfg, args.train_data)
    if cfg.planner_method is not None and args.ckpt is None and cfg.method != "bern-samp":
        raise ConfigError("--ckpt", f"method {cfg.method!r} needs a planner checkpoint")
    try:
        summary = run_suite(
            cfg,
            args.out,
            ckpt=args.ckpt,
            workers=args.workers,
            progress=not args.no_progress,
            resume=args.resume,
            overwrite=args.overwrite,
        )
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; finished episodes kept in {args.out}", file=sys.stderr)
        raise
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "episodes"}, default=float))
    else:
        from autopath_data.evaluate.report import markdown_table

        print(markdown_table([summary]), end="")
        print(f"wrote {args.out}/summary.json, summary.md, episodes/, pictures/")
    return 0


def _table(args: argparse.Namespace) -> int:
    from autopath_data.evaluate.report import merge, read_summary

    if args.json:
        rows = [read_summary(d) for d in args.runs]
        print(json.dumps([{**{k: r[k] for k in ("suite", "method", "seed")}, **r["metrics"]}
                          for r in rows], default=float))  # fmt: skip
        return 0
    text = merge(args.runs)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    print(text, end="")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from autopath_data.evaluate.report import compare, compare_text

    result = compare(args.a, args.b)
    if args.json:
        print(json.dumps(result, default=float))
    else:
        print(compare_text(result), end="")
    return 0


def _irsim(args: argparse.Namespace) -> int:
    from autopath_data.evaluate.irsim import export_episode, export_from_run

    if args.run:
        path = export_from_run(args.run, args.episode, args.out)
    else:
        path = export_episode(_config(args), args.episode, args.out)
    print(json.dumps({"out": str(path), "episode": args.episode}) if args.json else f"wrote {path}")
    return 0


def _methods(args: argparse.Namespace) -> int:
    from autopath_data.evaluate.methods import available_methods

    avail = available_methods()
    if args.json:
        print(json.dumps({"methods": list(METHODS), "available": avail}))
    else:
        for m in METHODS:
            print(f"{m:10s} {'available' if m in avail else 'needs autopath_data.planner'}")
    return 0


def _suite_args(p: argparse.ArgumentParser, episodes_default: int | None = None) -> None:
    p.add_argument("--suite", choices=SUITES, default=None,
                   help="Suite (default: the config file's, else static-dense).")  # fmt: skip
    p.add_argument("--method", choices=METHODS, default=None,
                   help="Method (default: the config file's, else dwa).")  # fmt: skip
    p.add_argument("--seed", type=int, default=None, help="Suite seed (default 0).")
    p.add_argument("--episodes", type=int, default=episodes_default,
                   help="Number of episodes (default: the config's, 100).")  # fmt: skip
    p.add_argument("--config", default=None, metavar="TOML",
                   help="Evaluation config file (EvalSuiteConfig tables).")  # fmt: skip
    add_overrides(p, "Override a config key, e.g. --set crowd.robot_obstacle_weight=0.1.")


def build_parser() -> argparse.ArgumentParser:
    parser = root_parser(PROG, "Closed-loop evaluation of navigation methods on held-out worlds.")
    sub = subcommands(parser)
    p = add_command(
        sub, "run", help="Run a suite of episodes with one method.",
        example=[
            "autopath-eval run --suite static-dense --method dwa --episodes 100 --out runs/dwa",
            "autopath-eval run --suite crowd55 --method autopath --ckpt runs/prior/last.pt "
            "--episodes 100 --workers 2 --out runs/ap55",
        ],
    )  # fmt: skip
    _suite_args(p)
    p.add_argument("--ckpt", default=None, help="Planner checkpoint (planner methods).")
    p.add_argument("--out", required=True, metavar="DIR", help="Run directory to write.")
    p.add_argument("--workers", type=int, default=1, help="Worker processes.")
    p.add_argument("--resume", action="store_true", help="Run only this run's missing episodes.")
    p.add_argument("--overwrite", action="store_true", help="Replace a previous run in DIR.")
    p.add_argument("--no-pictures", action="store_true", help="No picture per episode.")
    p.add_argument("--gifs", type=int, default=None, help="GIFs of this many chosen episodes.")
    p.add_argument("--train-data", default=None, metavar="DATASET",
                   help="Check that no evaluation world is a world of this dataset.")  # fmt: skip
    p.add_argument("--json", action="store_true", help="Print the summary as JSON.")
    add_no_progress(p)
    p.set_defaults(func=_run)

    p = add_command(
        sub, "table", help="Merge runs into one paper-style table.",
        example="autopath-eval table runs/dwa runs/oracle runs/ap --out table.md",
    )  # fmt: skip
    p.add_argument("runs", nargs="+", metavar="DIR", help="Run directories.")
    p.add_argument("--out", default=None, help="Also write the table to this file.")
    p.add_argument("--json", action="store_true", help="Print the rows as JSON.")
    p.set_defaults(func=_table)

    p = add_command(
        sub, "compare", help="Two methods on the same episodes: pooled SR and McNemar's test.",
        example="autopath-eval compare --a runs/ap-s0 runs/ap-s1 --b runs/new-s0 runs/new-s1",
    )  # fmt: skip
    p.add_argument("--a", nargs="+", required=True, metavar="DIR", help="Runs of method A.")
    p.add_argument("--b", nargs="+", required=True, metavar="DIR", help="Runs of method B.")
    p.add_argument("--json", action="store_true", help="Print the result as JSON.")
    p.set_defaults(func=_compare)

    p = add_command(
        sub, "irsim", help="Export an episode as an IR-SIM (2.12) YAML scenario.",
        example=[
            "autopath-eval irsim --suite crowd35 --episode 0 --out crowd35_0.yaml",
            "autopath-eval irsim --run runs/dwa --episode 3 --out ep3.yaml",
        ],
    )  # fmt: skip
    _suite_args(p)
    p.add_argument("--run", default=None, metavar="DIR", help="Export from this finished run.")
    p.add_argument("--episode", type=int, default=0, help="Episode index.")
    p.add_argument("--out", required=True, help="YAML file to write.")
    p.add_argument("--json", action="store_true", help="Print the file written as JSON.")
    p.set_defaults(func=_irsim)

    p = add_command(sub, "methods", help="List the methods and whether they can run here.",
                    example="autopath-eval methods")  # fmt: skip
    p.add_argument("--json", action="store_true", help="Print as JSON.")
    p.set_defaults(func=_methods)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``autopath-eval`` on ``argv`` (default: the command line); the exit status."""
    return run_main(PROG, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
