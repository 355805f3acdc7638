"""``autopath-data info | validate | stats | show | coverage | export | view``: look at a store.

The commands parse and format; what they report comes from ``autopath_data.dataset.validate``
(``dataset_info``, ``scan_store``, ``validate_scan``), the exports from
``autopath_data.dataset.export`` and the pictures from ``plots``. Every command that reports
takes ``--json``; the long ones show a progress bar over shards on a terminal
(``--no-progress`` turns it off). The commands and their options are tables (``COMMANDS``,
``OPTIONS``): one place per option.
"""

from __future__ import annotations

import json
import re
from typing import Any

from autopath_data.cli import add_command, add_dataset
from autopath_data.config import check_range
from autopath_data.dataset.export import DIRECTORY_FORMATS, FORMATS
from autopath_data.dataset.validate import DeepCheck, dataset_info, scan_store, validate_scan
from autopath_data.errors import DatasetError
from autopath_data.inspect.common import add_options, canonical_segment, progress_bar


# --------------------------------------------------------------- helpers
def check_out_file(out: str, flag: str = "--out") -> None:
    """Refuse an output file path whose folder is missing or that names a folder (one line,
    before any work is done)."""
    import os

    if not out:
        raise DatasetError(f"{flag}: empty path")
    if "://" in out:  # remote outputs are the writer's business
        return
    if os.path.isdir(out):
        raise DatasetError(f"{flag}: {out} is a directory, expected a file path")
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(parent):
        what = "is not a directory" if os.path.exists(parent) else "does not exist"
        raise DatasetError(f"{flag}: {out}: folder {os.path.dirname(out) or parent} {what}")
    if not os.access(parent, os.W_OK):
        raise DatasetError(f"{flag}: {out}: folder {parent} is not writable")


def _emit(args, report: dict[str, Any], text: str) -> None:
    """Print ``report`` as JSON with ``--json``, else ``text``."""
    print(json.dumps(report, indent=2, default=str) if args.json else text)


def _shards(path: str) -> int:
    return len(scan_store(path).shards)


def grid_shape(text: str) -> tuple[int, int]:
    """``RxC`` (e.g. ``3x4``) -> (rows, cols), each in [1, 20]."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text or "")
    if not m:
        raise DatasetError(f"--grid: expected ROWSxCOLS such as 3x4, got {text!r}")
    r, c = int(m.group(1)), int(m.group(2))
    check_range(r, "--grid rows", 1, 20)
    check_range(c, "--grid columns", 1, 20)
    return r, c


# --------------------------------------------------------------- commands
def _cmd_info(args) -> int:
    info = dataset_info(args.dataset)
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0
    c = info["counts"]
    print(f"{info['path']}  (schema {info['schema_version']}, finalized: {info['finalized']})")
    print(
        f"  samples {c['samples']}  paths {c['paths']}  worlds {c['worlds']}  "
        f"shards {info['complete_shards']}/{c['shards']} complete"
    )
    print(f"  size {info['size_bytes'] / 1e6:.2f} MB, {info['bytes_per_pair']:.0f} bytes per pair")
    can = info["canonical"]
    print(f"  sdf codec {can['sdf_codec']}  grid {can['grid']}  action space {can['action_space']}")
    print(f"  solver mix {info['solver_mix']}")
    for k, v in info["stats"].items():
        print(
            f"  {k}: "
            + "  ".join(
                f"{q} {v[q]:.3g}" if isinstance(v[q], (int, float)) else f"{q} {v[q]}" for q in v
            )
        )
    if info["recipe"]:
        print(f"  recipe: {json.dumps(info['recipe'])[:200]}")
    for p in info["problems"][:5]:
        print(f"  problem: {p}")
    if len(info["problems"]) > 5:
        print(f"  ... {len(info['problems']) - 5} more problems (autopath-data validate)")
    return 0


def _cmd_validate(args) -> int:
    check_range(args.sample, "--sample", 0, 100_000)
    check_range(args.seed, "--seed", 0, 2**63, hi_open=True)
    scan = scan_store(args.dataset)  # DatasetError (exit 2): cannot be inspected
    done, n = len(scan.shards), scan.n_shards
    if not scan.finalized and not args.allow_incomplete:
        raise DatasetError(
            f"{args.dataset}: not finalized: its run never finished ({done:_} of {n:_} shards "
            "complete); resume the run, or pass --allow-incomplete to validate the completed "
            "shards only"
        )
    deep = DeepCheck(canonical_segment, sample=args.sample, seed=args.seed) if args.deep else None
    with progress_bar(done, "validate", not args.no_progress) as bar:
        problems = validate_scan(scan, deep, allow_incomplete=args.allow_incomplete, progress=bar)
    partial = args.allow_incomplete and (not scan.finalized or done < n)
    note = (
        f"validated the {done:_} complete of {n:_} shards only (--allow-incomplete; "
        f"finalized: {scan.finalized})"
        if partial
        else ""
    )
    report = {
        "path": args.dataset,
        "ok": not problems,
        "finalized": scan.finalized,
        "complete_shards": done,
        "shards": n,
        "partial": partial,
        "problems": problems,
    }
    lines = [*problems, *([f"{args.dataset}: {note}"] if note else [])]
    lines += [] if problems else [f"{args.dataset}: OK"]
    _emit(args, report, "\n".join(lines))
    return 1 if problems else 0


def _cmd_stats(args) -> int:
    from autopath_data.dataset import diversity
    from autopath_data.dataset.reader import open_dataset
    from autopath_data.inspect.plots import plot_stats

    check_range(args.diversity_samples, "--diversity-samples", 0, 20_000)
    check_out_file(args.out)
    with progress_bar(_shards(args.dataset), "stats", not args.no_progress) as bar:
        drawn = plot_stats(args.dataset, args.out, progress=bar)
    report: dict[str, Any] = {"out": args.out, **drawn}
    text = args.out
    if args.diversity_samples:
        r = diversity.measure(open_dataset(args.dataset), args.diversity_samples)
        report["diversity"] = r.to_dict()
        text += "\n" + format_diversity(r)
    _emit(args, report, text)
    return 0


def format_diversity(r) -> str:
    """Diversity measures (``dataset.diversity.measure``) in two lines."""
    return (
        f"diversity: near-duplicate windows {100 * r.near_duplicate:.1f} %, featureless "
        f"{100 * r.featureless:.1f} % (of {r.samples:,} sampled windows; near-duplicate = mean "
        f"difference <= {r.tolerance_codes:g} code per cell)\n"
        f"  worlds {r.worlds:,}, goals per world min {r.goals_per_world_min:,} / median "
        f"{r.goals_per_world_median:,.0f}, paths {r.paths:,}"
    )


def select_samples(ds, args, count: int) -> list[int]:
    """Sample indices for ``show --grid``: of ``--path`` / ``--world`` (all samples without),
    the first ``count``, or ``count`` drawn with ``--seed`` (``--random``), in index order."""
    import numpy as np

    sel = np.asarray(ds.select(world=args.world, path=args.path))
    if not len(sel):
        what = " and ".join(
            f"{flag} {v}" for flag, v in (("--world", args.world), ("--path", args.path)) if v
        )
        raise DatasetError(f"{what or 'the store'}: no samples in its complete shards")
    if args.random and len(sel) > count:
        sel = np.sort(np.random.default_rng(args.seed).choice(sel, count, replace=False))
    return sel[:count].tolist()


def _cmd_show(args) -> int:
    from autopath_data.dataset.reader import open_dataset
    from autopath_data.inspect.plots import plot_grid, plot_sample

    check_out_file(args.out)
    if (args.index is None) == (args.grid is None):
        raise DatasetError(
            "show: the following arguments are required: --index I (one sample) or --grid RxC "
            "(a contact sheet), not both"
        )
    if args.index is not None:
        if args.path is not None or args.world is not None or args.random:
            raise DatasetError("--path / --world / --random select samples for --grid only")
        facts = plot_sample(args.dataset, args.index, args.out)
        _emit(args, {"out": args.out, **facts}, args.out)
        return 0
    rows, cols = grid_shape(args.grid)
    idx = select_samples(open_dataset(args.dataset), args, rows * cols)
    drawn = plot_grid(args.dataset, args.out, idx, rows, cols)
    _emit(args, {"out": args.out, "indices": drawn}, args.out)
    return 0


def _cmd_coverage(args) -> int:
    from autopath_data.inspect.plots import plot_coverage

    check_out_file(args.out)
    with progress_bar(_shards(args.dataset), "coverage", not args.no_progress) as bar:
        drawn = plot_coverage(args.dataset, args.out, progress=bar)
    _emit(args, {"out": args.out, **drawn}, args.out)
    return 0


def _cmd_export(args) -> int:
    from autopath_data.dataset.export import export

    if args.format not in DIRECTORY_FORMATS:
        check_out_file(args.out)
    check_range(args.val_fraction, "--val-fraction", 0, 1, hi_open=True)
    opts: dict[str, Any] = {} if args.compression is None else {"compression": args.compression}
    if args.format != "hdf5":
        opts.update(val_fraction=args.val_fraction, seed=args.seed)
    scan = scan_store(args.dataset)
    total = scan.n_shards if args.format == "hdf5" else len(scan.shards)
    with progress_bar(total, f"export {args.format}", not args.no_progress) as bar:
        summary = export(args.dataset, args.out, args.format, progress=bar, **opts)
    _emit(args, {"format": args.format, "out": args.out, **summary}, args.out)
    return 0


def _cmd_view(args) -> int:
    from autopath_data.dataset.reader import open_dataset
    from autopath_data.inspect.view import record

    check_range(args.max_samples, "--max-samples", 1, 1_000_000)
    if args.out is not None:
        check_out_file(args.out)
    elif not args.serve:
        raise DatasetError("view: give --out FILE.rrd or --serve")
    idx = select_samples(open_dataset(args.dataset), args, args.max_samples)
    with progress_bar(len(idx), "view", not args.no_progress) as bar:
        rep = record(args.dataset, idx, None if args.serve else args.out, args.serve, bar)
    _emit(args, rep, rep["url"] or rep["out"])
    if args.serve:  # the viewer reads from this process: keep it until Ctrl-C
        import time

        while True:
            time.sleep(3600)
    return 0


# --------------------------------------------------------------- the tables
OPTIONS: dict[str, dict[str, Any]] = {
    "--json": {"action": "store_true", "help": "Print the report as JSON."},
    "--no-progress": {
        "action": "store_true",
        "dest": "no_progress",
        "help": "Do not show a progress bar (it shows only on a terminal).",
    },
    "--out": {"required": True, "metavar": "PNG", "help": "PNG file to write."},
    "--deep": {
        "action": "store_true",
        "help": "Also re-check sampled paths with fcl and the action round trip.",
    },
    "--sample": {
        "type": int,
        "default": 32,
        "metavar": "N",
        "help": "Number of paths re-checked by --deep.",
    },
    "--seed": {"type": int, "default": 0, "metavar": "S", "help": "Seed."},
    "--allow-incomplete": {
        "action": "store_true",
        "dest": "allow_incomplete",
        "help": "Validate the completed shards of a store whose run never finalized (or was "
        "finalized incomplete) instead of refusing it.",
    },
    "--diversity-samples": {
        "type": int,
        "default": 2000,
        "metavar": "N",
        "help": "Random SDF windows measured for near-duplicates and featureless windows; 0 skips.",
    },
    "--index": {"type": int, "metavar": "I", "help": "Index of the sample (pair) to draw."},
    "--grid": {
        "metavar": "RxC",
        "help": "Draw a contact sheet of R rows x C columns of SDF windows instead of one sample.",
    },
    "--random": {
        "action": "store_true",
        "help": "Take a random selection (--seed) instead of the first samples (--grid, view).",
    },
    "--path": {"type": int, "metavar": "P", "help": "Only samples of path P (--grid, view)."},
    "--world": {"type": int, "metavar": "W", "help": "Only samples of world W (--grid, view)."},
    "--max-samples": {
        "type": int,
        "default": 200,
        "dest": "max_samples",
        "metavar": "N",
        "help": "Samples put on the timeline (the first N of the selection, or N random ones).",
    },
    "--serve": {
        "action": "store_true",
        "help": "Serve the recording to a web viewer (prints its address) instead of --out.",
    },
    "--format": {
        "default": "hdf5",
        "choices": FORMATS,
        "help": "Output format: hdf5 (the zarr tree), parquet (pyarrow, pandas, HuggingFace "
        "datasets, Ray Data), lerobot (a LeRobot v3.0 dataset folder), robomimic (its HDF5 "
        "layout).",
    },
    "--compression": {
        "default": None,
        "metavar": "CODEC",
        "help": "Compression: gzip, lzf or none for hdf5 / robomimic (default gzip); zstd, "
        "snappy, gzip or none for parquet / lerobot (default zstd).",
    },
    "--val-fraction": {
        "type": float,
        "default": 0.1,
        "dest": "val_fraction",
        "metavar": "F",
        "help": "Fraction of the worlds whose samples form the validation split of the parquet, "
        "lerobot and robomimic exports (a by-world split drawn with --seed).",
    },
}

COMMANDS: tuple[tuple[str, Any, dict[str, Any], tuple], ...] = (
    (
        "info",
        "_cmd_info",
        {
            "help": "Describe a dataset: counts, size, bytes per pair, recipe, solver mix and "
            "stats.",
            "example": "autopath-data info data/paper",
        },
        ("--json",),
    ),
    (
        "validate",
        "_cmd_validate",
        {
            "help": "Check a dataset's schema, bounds, shards and checksums.",
            "description": "Check a dataset's schema, bounds, shards and checksums (with --deep, "
            "also re-check sampled paths with fcl and the action round trip). Exit status 0: no "
            "problem; 1: problems, one per line; 2: the store cannot be checked or its run never "
            "finalized.",
            "example": (
                "autopath-data validate data/paper --deep",
                "autopath-data validate data/paper --allow-incomplete --json",
            ),
        },
        (
            "--json",
            "--deep",
            "--sample",
            ("--seed", {"help": "Seed that picks the paths re-checked by --deep."}),
            "--allow-incomplete",
            "--no-progress",
        ),
    ),  # fmt: skip
    (
        "stats",
        "_cmd_stats",
        {
            "help": "Draw histograms of a dataset into a PNG file (physical action units, the "
            "stored quantiles) and measure its diversity.",
            "example": "autopath-data stats data/paper --out stats.png",
        },
        ("--out", "--diversity-samples", "--json", "--no-progress"),
    ),
    (
        "show",
        "_cmd_show",
        {
            "help": "Draw one sample (world, path, window, LiDAR returns, canonical SDF, "
            "decoded action), or a contact sheet of SDF windows, into a PNG file.",
            "example": (
                "autopath-data show data/paper --index 123 --out sample.png",
                "autopath-data show data/paper --grid 3x4 --random --out sheet.png",
                "autopath-data show data/paper --grid 2x5 --world 7 --out world7.png",
            ),
        },
        (
            "--index",
            "--grid",
            "--random",
            "--path",
            "--world",
            ("--seed", {"help": "Seed of --random."}),
            "--out",
            "--json",
        ),
    ),  # fmt: skip
    (
        "coverage",
        "_cmd_coverage",
        {
            "help": "Draw where the data is into a PNG file: start and goal density, the mean "
            "occupancy of the canonical window and the mean decoded action.",
            "example": "autopath-data coverage data/paper --out coverage.png",
        },
        ("--out", "--json", "--no-progress"),
    ),
    (
        "export",
        "_cmd_export",
        {
            "help": "Export a dataset to HDF5, Parquet, a LeRobot dataset or a robomimic file.",
            "example": (
                "autopath-data export data/paper --format hdf5 --out paper.h5",
                "autopath-data export data/paper --format lerobot --out paper-lerobot/",
                "autopath-data export data/paper --format robomimic --out paper.hdf5",
                "autopath-data export data/paper --format parquet --out paper-parquet/",
            ),
        },
        (
            "--format",
            (
                "--out",
                {
                    "metavar": "PATH",
                    "help": "File (hdf5, robomimic) or new folder (parquet, lerobot) to write.",
                },
            ),
            "--compression",
            "--val-fraction",
            ("--seed", {"help": "Seed of the by-world split."}),
            "--json",
            "--no-progress",
        ),
    ),
    (
        "view",
        "_cmd_view",
        {
            "help": "Put samples on a timeline in the Rerun viewer (pip install "
            "'autopath-data[view]'): worlds, paths, LiDAR returns, the canonical SDF and the "
            "decoded actions, written as an .rrd file or served.",
            "example": (
                "autopath-data view data/paper --out paper.rrd && rerun paper.rrd",
                "autopath-data view data/paper --world 3 --serve",
            ),
        },
        (
            ("--out", {"required": False, "metavar": "RRD", "help": "Recording (.rrd) to write."}),
            "--serve",
            "--max-samples",
            "--world",
            "--path",
            "--random",
            ("--seed", {"help": "Seed of --random."}),
            "--json",
            "--no-progress",
        ),
    ),
)


def register(subparsers) -> None:
    for name, func, text, options in COMMANDS:
        p = add_command(subparsers, name, **text)
        add_dataset(p)
        add_options(p, OPTIONS, options)
        p.set_defaults(func=lambda args, f=func: globals()[f](args))  # looked up at run time


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - convenience
    from autopath_data.inspect.cli import main as cli_main

    return cli_main(argv)
