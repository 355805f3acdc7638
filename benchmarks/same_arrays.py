"""Behaviour-unchanged check: make a small dataset from every packaged recipe, then compare two
such sets array for array (plain zarr, every array of samples/, paths/ and worlds/).

    python benchmarks/same_arrays.py make DIR [--paths 600] [--recipes paper rooms ...]
    python benchmarks/same_arrays.py compare BEFORE AFTER [--allow-new]

Run ``make`` on the "before" commit (a git worktree) and on the "after" one, with the same
arguments, then ``compare``. Each recipe runs with its own settings except the run size
(``--paths`` paths in shards of ``--paths / 6``, two shards per world) and ``--workers 1``.
OMPL stops on a wall-clock budget, so a shard holding an OMPL fallback path may differ between
two runs of the same code; ``compare`` says whether every difference lies in such a shard.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

RECIPES = ("paper", "rects", "cellular", "rooms", "barn")


def make(out: Path, recipes: list[str], n_paths: int, extra: tuple[str, ...] = ()) -> None:
    from autopath_data.pipeline.runner import RunOptions, run

    pps = max(1, n_paths // 6)
    for name in recipes:
        overrides = (
            f"run.paths_per_shard={pps}",
            f"run.paths_per_world={2 * pps}",
            f"run.starts_per_goal={min(50, pps)}",
            *extra,
        )
        res = run(
            RunOptions(
                recipe=name,
                n_paths=n_paths,
                out=str(out / name),
                workers=1,
                overwrite=True,
                overrides=overrides,
                progress=False,
            )
        )
        print(f"{name}: {res['paths']} paths, mix {res['solver_mix']}, {res['wall_seconds']:.0f} s")


def arrays(store: Path) -> dict[str, np.ndarray]:
    import zarr

    out: dict[str, np.ndarray] = {}

    def walk(node, prefix: str) -> None:
        for name, child in node.members():
            if isinstance(child, zarr.Array):
                out[prefix + name] = child[...]
            else:
                walk(child, prefix + name + "/")

    walk(zarr.open_group(str(store), mode="r"), "")
    return out


def compare(a: Path, b: Path, allow_new: bool = False) -> int:
    """0 when every array of every store in ``a`` is equal in ``b`` (differences all inside
    OMPL shards pass, see the module docstring); ``allow_new``: arrays that only ``b`` has (a
    new stored field) are listed but do not fail the comparison; a missing one always does."""
    import zarr

    bad = 0
    for name in sorted(p.name for p in a.iterdir() if (p / "zarr.json").exists()):
        xa, xb = arrays(a / name), arrays(b / name)
        gone, new = sorted(set(xa) - set(xb)), sorted(set(xb) - set(xa))
        if gone or (new and not allow_new):
            print(f"{name}: DIFFERENT array sets: missing {gone}, new {new}")
            bad += 1
            continue
        extra = f"; {len(new)} new arrays only in {b}: {new}" if new else ""
        diff = [k for k in xa if xa[k].shape != xb[k].shape or not np.array_equal(xa[k], xb[k])]
        if not diff:
            print(f"{name}: identical ({len(xa)} arrays){extra}")
            continue
        meta = zarr.open_group(str(a / name), mode="r").attrs["autopath"]
        pps = meta["layout"]["paths_per_shard"]
        chain = meta["solvers"]
        ompl = chain.index("ompl") if "ompl" in chain else -1
        sid = np.concatenate([xa["paths/solver_id"], xb["paths/solver_id"]])
        ompl_shards = set((np.nonzero(sid == ompl)[0] % len(xa["paths/solver_id"])) // pps)
        shards = set()
        for k in diff:
            if k.startswith(("paths/", "samples/")) and xa[k].shape == xb[k].shape:
                rows = np.nonzero((xa[k] != xb[k]).reshape(len(xa[k]), -1).any(axis=1))[0]
                per = pps if k.startswith("paths/") else len(xa[k]) // (len(sid) // 2) * pps
                shards |= set((rows // per).tolist())
        only_ompl = shards <= ompl_shards and all(
            k.startswith(("paths/", "samples/")) for k in diff
        )
        print(
            f"{name}: {len(diff)} arrays differ ({', '.join(diff[:6])}) in shards "
            f"{sorted(shards)}; OMPL shards {sorted(ompl_shards)}: "
            f"{'all differences in OMPL shards' if only_ompl else 'NOT explained by OMPL'}"
        )
        bad += not only_ompl
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("make")
    m.add_argument("out", type=Path)
    m.add_argument("--paths", type=int, default=600)
    m.add_argument("--recipes", nargs="*", default=list(RECIPES))
    m.add_argument("--set", action="append", default=[], help="extra override, e.g. solver.chain")
    c = sub.add_parser("compare")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    c.add_argument(
        "--allow-new",
        action="store_true",
        help="arrays only AFTER has (a new stored field) are listed, not a failure",
    )
    args = ap.parse_args()
    if args.cmd == "make":
        make(args.out, args.recipes, args.paths, tuple(args.set))
        return 0
    return compare(args.before, args.after, args.allow_new)


if __name__ == "__main__":
    sys.exit(main())
