"""``autopath-data info | validate | stats | show | export``: look at a dataset store."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from autopath_data.errors import AutoPathError, DatasetError


# ------------------------------------------------------------------ library
def dataset_info(path: str) -> dict[str, Any]:
    """Counts, size on disk, bytes per pair, recipe, canonical parameters, solver mix, stats."""
    from autopath_data.dataset.reader import open_dataset

    ds = open_dataset(path)
    m = ds.metadata
    size = ds.size_bytes()
    done = ds.completed_shards()
    solver_ids = np.asarray(ds.paths["solver_id"][:])
    names = list(m.get("solvers") or [])
    mix = {
        (names[i] if i < len(names) else str(i)): int(c)
        for i, c in enumerate(np.bincount(solver_ids, minlength=len(names)))
        if c
    }
    stats = m.get("stats") or {}
    summary = {
        k: {q: v[q] for q in ("mean", "std", "min", "max") if q in v}
        for k, v in stats.items()
        if k in ("samples/rho", "paths/length", "paths/min_clearance", "paths/cost")
    }
    return {
        "path": ds.location.url,
        "schema_version": m["schema_version"],
        "counts": m["counts"],
        "complete_shards": len(done),
        "finalized": bool(m.get("finalized")),
        "size_bytes": size,
        "bytes_per_pair": size / max(1, len(ds)),
        "recipe": m.get("recipe"),
        "canonical": m["canonical"],
        "layout": m["layout"],
        "solver_mix": mix,
        "stats": summary,
        "provenance": m["provenance"],
    }


def validate_dataset(
    path: str, deep: bool = False, sample: int = 32, seed: int = 0, tol: float = 0.25
) -> list[str]:
    """Problems found in a store, one line each (empty list: valid)."""
    from autopath_data.dataset.reader import Location, open_group, read_markers
    from autopath_data.dataset.schema import (
        PATH_FIELDS,
        SAMPLE_FIELDS,
        array_specs,
        expected_shape,
        validate_metadata,
    )
    from autopath_data.dataset.writer import digest

    loc = Location(path)
    try:
        group, meta = open_group(loc, "r")
    except DatasetError as e:
        return [str(e)]
    problems: list[str] = []
    try:
        validate_metadata(meta, f"{loc.url}/zarr.json")
    except DatasetError as e:
        problems.append(f"schema: {e}")
        return problems
    lay = meta["layout"]
    specs = array_specs()
    names = [f"samples/{f}" for f in SAMPLE_FIELDS] + [f"paths/{f}" for f in PATH_FIELDS]
    arrays = {}
    for name in names:
        try:
            a = group[name]
        except KeyError:
            problems.append(f"{name}: missing array")
            continue
        want = (np.dtype(specs[name]["dtype"]), expected_shape(name, lay))
        if (np.dtype(a.dtype), tuple(a.shape)) != want:
            problems.append(
                f"{name}: dtype/shape {a.dtype} {tuple(a.shape)}, expected {want[0]} {want[1]}"
            )
            continue
        arrays[name] = a
    markers = read_markers(loc, "shard")
    missing = [i for i in range(lay["n_shards"]) if i not in markers]
    for i in missing:
        problems.append(f"shard {i:06d}: incomplete (no manifest marker)")
    wmarkers = read_markers(loc, "world")
    for i in range(lay["n_worlds"]):
        if i not in wmarkers:
            problems.append(f"world {i:06d}: missing (no manifest marker)")
    n_paths = lay["n_shards"] * lay["paths_per_shard"]
    n_worlds, n_solvers = lay["n_worlds"], len(meta.get("solvers") or [])
    sps, pps = lay["samples_per_shard"], lay["paths_per_shard"]
    path_world = np.full(n_paths, -1, dtype=np.int64)
    if "paths/world_index" in arrays:
        for s in markers:
            try:
                path_world[s * pps : (s + 1) * pps] = arrays["paths/world_index"][
                    s * pps : (s + 1) * pps
                ]
            except Exception:  # reported per shard below
                pass
    for s in sorted(markers):
        problems += _check_shard(
            s, markers[s], arrays, sps, pps, n_paths, n_worlds, n_solvers, path_world, digest
        )
    for i in sorted(wmarkers):
        try:
            g = group[f"worlds/items/{i:06d}"]
            for k, h in wmarkers[i]["sha256"].items():
                if digest(np.asarray(g[k][...])) != h:
                    problems.append(f"world {i:06d}: {k}: checksum mismatch")
        except Exception as e:
            problems.append(f"world {i:06d}: unreadable ({type(e).__name__}: {e})")
    if deep and not problems:
        problems += _deep_check(path, meta, sample, seed, tol)
    return problems


def _check_shard(
    s, marker, arrays, sps, pps, n_paths, n_worlds, n_solvers, path_world, digest
) -> list[str]:
    out = []
    tag = f"shard {s:06d}"
    data = {}
    for name, a in arrays.items():
        rows = sps if name.startswith("samples/") else pps
        try:
            v = np.asarray(a[s * rows : (s + 1) * rows])
        except Exception as e:
            out.append(f"{tag}: {name}: unreadable ({type(e).__name__}: {e})")
            continue
        if digest(v) != marker.get("sha256", {}).get(name):
            out.append(f"{tag}: {name}: checksum mismatch (corrupted or rewritten without marker)")
            continue
        data[name] = v
        if v.dtype.kind == "f" and not np.isfinite(v).all():
            out.append(f"{tag}: {name}: {int((~np.isfinite(v)).sum())} NaN/Inf values")
    if "samples/action" in data and np.isfinite(data["samples/action"]).all():
        bad = int((np.abs(data["samples/action"]) >= 1).sum())
        if bad:
            out.append(f"{tag}: samples/action: {bad} values outside (-1, 1)")
    if "samples/prev_action" in data and (np.abs(data["samples/prev_action"]) > 1).any():
        out.append(f"{tag}: samples/prev_action: values outside [-1, 1]")
    if "samples/rho" in data and not (data["samples/rho"] > 0).all():
        out.append(f"{tag}: samples/rho: {int((~(data['samples/rho'] > 0)).sum())} values <= 0")
    for name, hi in (
        ("samples/path_index", n_paths),
        ("samples/world_index", n_worlds),
        ("paths/world_index", n_worlds),
        ("paths/solver_id", n_solvers or 256),
    ):
        if name in data and data[name].size and (data[name].min() < 0 or data[name].max() >= hi):
            out.append(f"{tag}: {name}: indices outside [0, {hi})")
    if "samples/path_index" in data and "samples/world_index" in data:
        pi = np.clip(data["samples/path_index"], 0, n_paths - 1)
        pw = path_world[pi]
        bad = int(((pw >= 0) & (pw != data["samples/world_index"])).sum())
        if bad:
            out.append(
                f"{tag}: samples/world_index: {bad} samples disagree with their path's world"
            )
    return out


def _deep_check(path: str, meta: dict, sample: int, seed: int, tol: float) -> list[str]:
    """Re-check random paths with fcl in the stored worlds; decode actions vs expert segments."""
    from autopath_data.dataset.reader import open_dataset
    from autopath_data.worlds.footprint import Footprint

    ds = open_dataset(path)
    rng = np.random.default_rng(seed)
    out: list[str] = []
    fp = Footprint(**(meta.get("footprint") or {}))
    try:
        from autopath_data.worlds.collision import FclScene, check_path
    except ImportError as e:
        return [f"deep: fcl collision module unavailable ({e})"]
    scenes: dict[int, Any] = {}
    paths = rng.choice(ds.n_paths, size=min(sample, ds.n_paths), replace=False)
    for p in sorted(paths.tolist()):
        rec = ds.path(p)
        w = int(rec["world_index"])
        if w not in scenes:
            scenes[w] = FclScene.from_world(ds.world(w))
        res = check_path(scenes[w], rec["points"].astype(np.float64), fp, 0.02)
        if res.collision:
            out.append(f"path {p}: collides in world {w} at point {res.first_index} (fcl)")
    out += _action_roundtrip(ds, meta, paths, rng, tol)
    return out


def canonical_segment(
    points: np.ndarray, pose: np.ndarray, frame_yaw: float, arclength: float, local_goal: np.ndarray
) -> np.ndarray:
    """The expert path from the pose's arclength to the point nearest the local goal, in the
    canonical frame (origin at the pose, x towards the local goal)."""
    pts = np.asarray(points, np.float64)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    i0 = int(np.searchsorted(s, arclength, side="right") - 1)
    i1 = int(np.argmin(np.linalg.norm(pts - np.asarray(local_goal)[None], axis=1)))
    seg = np.vstack([np.asarray(pose[:2])[None], pts[i0 + 1 : max(i1, i0 + 1) + 1]])
    c, sn = np.cos(frame_yaw), np.sin(frame_yaw)
    d = seg - np.asarray(pose[:2])[None]
    return np.stack([c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1]], 1)


def _polyline_distance(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    if len(line) == 1:
        return np.linalg.norm(p - line[0], axis=1)
    a, b = line[:-1][None], line[1:][None]
    ab = b - a
    t = np.clip(((p[:, None] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
    return np.linalg.norm(p[:, None] - (a + t[..., None] * ab), axis=-1).min(1)


def _action_roundtrip(ds, meta, paths, rng, tol) -> list[str]:
    try:
        from autopath_data.canonical import PolarActionSpace
    except ImportError as e:
        return [f"deep: canonical.PolarActionSpace unavailable ({e})"]
    sp = PolarActionSpace(
        **{
            k: meta["canonical"]["action_space"][k]
            for k in ("n", "r_max", "theta_min", "theta_max")
        }
    )
    sel = ds.select(path=list(paths))
    if not len(sel):
        return []
    sel = np.sort(rng.choice(sel, size=min(len(sel), 4 * len(paths)), replace=False))
    rows = ds.get(
        sel, fields=("action", "pose", "frame_yaw", "arclength", "local_goal", "path_index")
    )
    out = []
    decoded = np.asarray(sp.path(rows["action"].astype(np.float64), 32))
    for j, i in enumerate(sel):
        rec = ds.path(int(rows["path_index"][j]))
        seg = canonical_segment(
            rec["points"],
            rows["pose"][j],
            float(rows["frame_yaw"][j]),
            float(rows["arclength"][j]),
            rows["local_goal"][j],
        )
        dev = float(_polyline_distance(decoded[j], seg).max())
        if not np.isfinite(dev) or dev > tol:
            out.append(
                f"sample {int(i)}: decoded action deviates {dev:.3f} m from the expert segment "
                f"(tol {tol} m)"
            )
    return out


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
        print(f"  {k}: " + "  ".join(f"{q} {v[q]:.3g}" for q in v))
    if info["recipe"]:
        print(f"  recipe: {json.dumps(info['recipe'])[:200]}")
    return 0


def _cmd_validate(args) -> int:
    problems = validate_dataset(args.dataset, deep=args.deep, sample=args.sample, seed=args.seed)
    if args.json:
        print(
            json.dumps({"path": args.dataset, "ok": not problems, "problems": problems}, indent=2)
        )
    else:
        for p in problems:
            print(p)
        if not problems:
            print(f"{args.dataset}: OK")
    return 1 if problems else 0


def _cmd_stats(args) -> int:
    from autopath_data.inspect.plots import plot_stats

    plot_stats(args.dataset, args.out)
    print(args.out)
    return 0


def _cmd_show(args) -> int:
    from autopath_data.inspect.plots import plot_sample

    plot_sample(args.dataset, args.index, args.out)
    print(args.out)
    return 0


def _cmd_export(args) -> int:
    if args.format != "hdf5":
        raise DatasetError(f"--format: unsupported {args.format!r} (supported: hdf5)")
    from autopath_data.dataset.hdf5 import export_hdf5

    export_hdf5(args.dataset, args.out, compression=args.compression)
    print(args.out)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("info", help="counts, size, bytes per pair, parameters, stats")
    p.add_argument("dataset")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_info)
    p = subparsers.add_parser("validate", help="check a dataset; non-zero exit on any problem")
    p.add_argument("dataset")
    p.add_argument("--json", action="store_true")
    p.add_argument("--deep", action="store_true", help="fcl re-check of paths, action round trip")
    p.add_argument("--sample", type=int, default=32, help="paths re-checked by --deep")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_cmd_validate)
    p = subparsers.add_parser("stats", help="histograms of the dataset (PNG)")
    p.add_argument("dataset")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_stats)
    p = subparsers.add_parser("show", help="one sample: world, path, canonical SDF, action (PNG)")
    p.add_argument("dataset")
    p.add_argument("--index", type=int, required=True)
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_show)
    p = subparsers.add_parser("export", help="export to another format")
    p.add_argument("dataset")
    p.add_argument("--format", default="hdf5")
    p.add_argument("--out", required=True)
    p.add_argument("--compression", default="gzip", choices=["gzip", "lzf", "none"])
    p.set_defaults(func=_cmd_export)


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - convenience
    parser = argparse.ArgumentParser(prog="autopath-data")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except AutoPathError as e:
        print(f"autopath-data: error: {e}", file=sys.stderr)
        return 2
