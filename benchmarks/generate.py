"""End-to-end generation benchmark: ``autopath-gen run RECIPE`` timed from outside.

    .venv/bin/python benchmarks/generate.py --paths 10000 --workers 2 --out /tmp/bench-gen
    .venv/bin/python benchmarks/generate.py --paths 1000000 --workers 2 --out /data/gen-1e6

Runs the real console script in a subprocess (a fresh store: ``--overwrite``), then reads the
store's metadata. Reports wall time, paths/s, pairs/s, peak RSS (the largest single process of
the run: driver or worker, from ``getrusage(RUSAGE_CHILDREN)``), size on disk, bytes per pair,
the solver mix, rejected queries, and the time per stage (worlds, queries, solve, validate,
canonicalise, write) summed over units, as seconds and as a share. The store is kept (it is
the dataset); ``--out`` is overwritten. Prints a markdown table row
(``--header`` adds the header) and, with ``--json FILE``, writes everything as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

STAGES = ("worlds", "queries", "solve", "validate", "canonicalise", "write")
HEADER = (
    "| recipe | paths | pairs | workers | wall (s) | paths/s | pairs/s | peak RSS (MB) | disk (MB) "
    "| B/pair | solver mix | rejected "
    "| stage s: worlds / queries / solve / validate / canon / write |"
)


def gen_command(args: argparse.Namespace) -> list[str]:
    exe = Path(sys.executable).with_name("autopath-gen")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "autopath_data.pipeline.cli"]
    cmd += [
        "run",
        args.recipe,
        "--paths",
        str(args.paths),
        "--out",
        args.out,
        "--workers",
        str(args.workers),
        "--executor",
        args.executor,
        "--overwrite",
    ]
    if not args.progress:
        cmd.append("--no-progress")
    for s in args.set:
        cmd += ["--set", s]
    return cmd


def read_store(out: str) -> dict:
    import zarr

    from autopath_data.dataset.reader import Location

    g = zarr.open_group(out, mode="r")
    meta = g.attrs["autopath"]
    return {"meta": meta, "bytes": Location(out).size_bytes()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recipe", default="paper")
    p.add_argument("--paths", type=int, default=10_000)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--executor", default="local", choices=("local", "ray"))
    p.add_argument("--out", default="/tmp/autopath-bench-generate")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--progress", action="store_true", help="show autopath-gen's progress bar")
    p.add_argument("--header", action="store_true", help="print the markdown table header")
    p.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = p.parse_args(argv)

    cmd = gen_command(args)
    print("$", " ".join(cmd), file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # KiB on Linux
    sys.stderr.write(proc.stdout)
    if proc.returncode != 0:
        print(f"generate.py: autopath-gen exited with {proc.returncode}", file=sys.stderr)
        return proc.returncode

    info = read_store(args.out)
    meta = info["meta"]
    pipe = meta.get("pipeline", {})
    paths = int(meta["counts"]["paths"])
    pairs = int(meta["counts"]["samples"])
    stages = {k: float(pipe.get("stage_seconds", {}).get(k, 0.0)) for k in STAGES}
    stage_total = sum(stages.values()) or 1.0
    mix = pipe.get("solver_mix", {})
    rejected = pipe.get("rejected", {})
    res = {
        "recipe": args.recipe,
        "paths": paths,
        "pairs": pairs,
        "workers": args.workers,
        "executor": args.executor,
        "wall_s": wall,
        "paths_per_s": paths / wall,
        "pairs_per_s": pairs / wall,
        "peak_rss_mb": peak_mb,
        "disk_bytes": info["bytes"],
        "bytes_per_pair": info["bytes"] / max(pairs, 1),
        "solver_mix": mix,
        "rejected": rejected,
        "stage_seconds": stages,
        "stage_share": {k: v / stage_total for k, v in stages.items()},
        "overrides": args.set,
        "command": " ".join(cmd),
        "cpus": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "load_avg_1m_after": os.getloadavg()[0],
    }
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    fmt_mix = ", ".join(f"{k} {100 * v / max(paths, 1):.1f}%" for k, v in sorted(mix.items()))
    fmt_rej = ", ".join(f"{k} {v}" for k, v in sorted(rejected.items())) or "0"
    fmt_st = " / ".join(f"{stages[k]:.0f} ({100 * stages[k] / stage_total:.0f}%)" for k in STAGES)
    if args.header:
        print(HEADER)
        print("|" + "---|" * (HEADER.count("|") - 1))
    print(
        f"| {args.recipe} | {paths:,} | {pairs:,} | {args.workers} | {wall:.1f} "
        f"| {paths / wall:.0f} "
        f"| {pairs / wall:.0f} | {peak_mb:.0f} | {info['bytes'] / 1e6:.1f} "
        f"| {info['bytes'] / max(pairs, 1):.0f} | {fmt_mix} | {fmt_rej} | {fmt_st} |"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
