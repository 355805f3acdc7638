"""``autopath-data``: look at worlds and datasets. A thin layer over the library API.

Each subcommand lives in its own module that exposes ``register(subparsers)``; the
subparser sets ``func(args) -> int``. Errors of our own (bad input) exit with status 2 and
one line on stderr naming the problem.
"""

from __future__ import annotations

import argparse
import sys

from autopath_data.errors import AutoPathError

SUBCOMMAND_MODULES = [
    "autopath_data.inspect.world_cmd",
    "autopath_data.inspect.dataset_cmd",
]


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = argparse.ArgumentParser(prog="autopath-data", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in SUBCOMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue
            raise
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except AutoPathError as e:
        print(f"autopath-data: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
