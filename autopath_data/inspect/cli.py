"""``autopath-data``: look at worlds and datasets. A thin layer over the library API.

Each subcommand lives in its own module that exposes ``register(subparsers)``; the
subparser sets ``func(args) -> int``. Parsing, errors and exit statuses come from
:mod:`autopath_data.cli`: errors of our own (bad input) exit with status 2 and one line on
stderr naming the problem.
"""

from __future__ import annotations

import argparse
import sys

# error_line, os_error_line and quiet_zarr live in autopath_data.cli; re-exported here for
# the modules that imported them from this one.
from autopath_data.cli import (  # noqa: F401
    error_line,
    os_error_line,
    quiet_zarr,
    root_parser,
    run_main,
    subcommands,
)

PROG = "autopath-data"
SUBCOMMAND_MODULES = [
    "autopath_data.inspect.world_cmd",
    "autopath_data.inspect.dataset_cmd",
]


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = root_parser(
        PROG,
        "Look at worlds and datasets: make one world and its files, or describe, validate, "
        "plot and export a dataset.",
        epilog="example:\n  autopath-data info out/demo",
    )
    sub = subcommands(parser)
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
    return run_main(PROG, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
