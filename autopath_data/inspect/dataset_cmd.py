"""``autopath-data info | validate | stats | show | export``: look at a dataset store.

The commands parse and format; what they report comes from ``autopath_data.dataset.validate``
(``dataset_info``, ``scan_store``, ``validate_scan``) and the pictures from ``plots``.
"""

from __future__ import annotations

import json

from autopath_data.cli import add_command, add_dataset
from autopath_data.dataset.validate import DeepCheck, dataset_info, scan_store, validate_scan
from autopath_data.errors import DatasetError
from autopath_data.inspect.common import canonical_segment
from autopath_data.inspect.plots import plot_sample, plot_stats


# --------------------------------------------------------------- commands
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
    from autopath_data.config import check_range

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
    problems = validate_scan(scan, deep, allow_incomplete=args.allow_incomplete)
    partial = args.allow_incomplete and (not scan.finalized or done < n)
    note = (
        f"validated the {done:_} complete of {n:_} shards only (--allow-incomplete; "
        f"finalized: {scan.finalized})"
        if partial
        else ""
    )
    if args.json:
        print(
            json.dumps(
                {
                    "path": args.dataset,
                    "ok": not problems,
                    "finalized": scan.finalized,
                    "complete_shards": done,
                    "shards": n,
                    "partial": partial,
                    "problems": problems,
                },
                indent=2,
            )
        )
    else:
        for p in problems:
            print(p)
        if note:
            print(f"{args.dataset}: {note}")
        if not problems:
            print(f"{args.dataset}: OK")
    return 1 if problems else 0


def _cmd_stats(args) -> int:
    from autopath_data.config import check_range
    from autopath_data.dataset import diversity
    from autopath_data.dataset.reader import open_dataset

    check_range(args.diversity_samples, "--diversity-samples", 0, 20_000)
    check_out_file(args.out)
    plot_stats(args.dataset, args.out)
    print(args.out)
    if args.diversity_samples:
        print(
            format_diversity(diversity.measure(open_dataset(args.dataset), args.diversity_samples))
        )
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


def _cmd_show(args) -> int:
    check_out_file(args.out)
    plot_sample(args.dataset, args.index, args.out)
    print(args.out)
    return 0


def _cmd_export(args) -> int:
    if args.format != "hdf5":
        raise DatasetError(f"--format: unsupported {args.format!r} (supported: hdf5)")
    from autopath_data.dataset.hdf5 import export_hdf5

    check_out_file(args.out)
    export_hdf5(args.dataset, args.out, compression=args.compression)
    print(args.out)
    return 0


def register(subparsers) -> None:
    p = add_command(
        subparsers,
        "info",
        help="Describe a dataset: counts, size, bytes per pair, recipe, solver mix and stats.",
        example="autopath-data info data/paper",
    )
    add_dataset(p)
    p.add_argument("--json", action="store_true", help="Print the report as JSON.")
    p.set_defaults(func=_cmd_info)
    p = add_command(
        subparsers,
        "validate",
        help="Check a dataset's schema, bounds, shards and checksums.",
        description="Check a dataset's schema, bounds, shards and checksums (with --deep, also "
        "re-check sampled paths with fcl and the action round trip). Exit status 0: no "
        "problem; 1: problems, one per line; 2: the store cannot be checked or its run never "
        "finalized.",
        example=(
            "autopath-data validate data/paper --deep",
            "autopath-data validate data/paper --allow-incomplete --json",
        ),
    )
    add_dataset(p)
    p.add_argument("--json", action="store_true", help="Print the report as JSON.")
    p.add_argument(
        "--deep",
        action="store_true",
        help="Also re-check sampled paths with fcl and the action round trip.",
    )
    p.add_argument(
        "--sample",
        type=int,
        default=32,
        metavar="N",
        help="Number of paths re-checked by --deep.",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="S",
        help="Seed that picks the paths re-checked by --deep.",
    )
    p.add_argument(
        "--allow-incomplete",
        action="store_true",
        dest="allow_incomplete",
        help="Validate the completed shards of a store whose run never finalized (or was "
        "finalized incomplete) instead of refusing it.",
    )
    p.set_defaults(func=_cmd_validate)
    p = add_command(
        subparsers,
        "stats",
        help="Draw histograms of a dataset into a PNG file.",
        example="autopath-data stats data/paper --out stats.png",
    )
    add_dataset(p)
    p.add_argument("--out", required=True, metavar="PNG", help="PNG file to write.")
    p.add_argument(
        "--diversity-samples",
        type=int,
        default=2000,
        metavar="N",
        help="Random SDF windows measured for near-duplicates and featureless windows; 0 skips.",
    )
    p.set_defaults(func=_cmd_stats)
    p = add_command(
        subparsers,
        "show",
        help="Draw one sample into a PNG file: world, path, canonical SDF and action.",
        example="autopath-data show data/paper --index 123 --out sample.png",
    )
    add_dataset(p)
    p.add_argument(
        "--index",
        type=int,
        required=True,
        metavar="I",
        help="Index of the sample (pair) to draw.",
    )
    p.add_argument("--out", required=True, metavar="PNG", help="PNG file to write.")
    p.set_defaults(func=_cmd_show)
    p = add_command(
        subparsers,
        "export",
        help="Export a dataset to another format (HDF5).",
        example="autopath-data export data/paper --format hdf5 --out paper.h5",
    )
    add_dataset(p)
    p.add_argument(
        "--format",
        default="hdf5",
        metavar="FORMAT",
        help="Output format; hdf5 is the only one so far.",
    )
    p.add_argument("--out", required=True, metavar="FILE", help="File to write.")
    p.add_argument(
        "--compression",
        default="gzip",
        choices=["gzip", "lzf", "none"],
        help="Compression of the HDF5 datasets.",
    )
    p.set_defaults(func=_cmd_export)


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - convenience
    from autopath_data.inspect.cli import main as cli_main

    return cli_main(argv)
