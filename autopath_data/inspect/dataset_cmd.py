"""``autopath-data info | validate | stats | show | export``: look at a dataset store."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from autopath_data.cli import add_command, add_dataset
from autopath_data.errors import DatasetError
from autopath_data.inspect.common import canonical_segment
from autopath_data.inspect.plots import plot_sample, plot_stats
from autopath_data.pipeline.plan import MAX_SHARD_SDF_BYTES  # one shard's sdf in memory

# ------------------------------------------------------------------ bounds
# A store's layout is checked against these before anything is sized from it
# (docs/reliability.md, "Bounded inputs"); the work of info / validate is then sized by the
# arrays and markers on disk, never by counts in the metadata.
MAX_STORE_SHARDS = 10**9
MAX_ROWS_PER_SHARD = 10**6  # samples_per_shard, paths_per_shard
MAX_SDF_SIDE = 1024
MAX_PATH_POINTS = 10**4
MAX_ACTION_DIM = 128
MAX_MARKER_BYTES = 1 << 20
LISTED_PER_KIND = 20  # incomplete shards / worlds listed one per line; more are summarised


@dataclass
class StoreScan:
    """A store opened for inspection: root metadata checked against the arrays on disk and the
    manifest markers actually listed (``shards`` / ``worlds``: the valid markers of this store's
    run; ``problems``: garbled or foreign markers, array dtype / shape problems)."""

    url: str
    loc: Any
    group: Any
    meta: dict[str, Any]
    arrays: dict[str, Any]
    shards: dict[int, dict[str, Any]]
    worlds: dict[int, dict[str, Any]]
    problems: list[str] = field(default_factory=list)

    @property
    def layout(self) -> dict[str, Any]:
        return self.meta["layout"]

    @property
    def finalized(self) -> bool:
        return bool(self.meta.get("finalized"))

    @property
    def n_shards(self) -> int:
        return int(self.layout["n_shards"])

    @property
    def n_worlds(self) -> int:
        return int(self.layout["n_worlds"])


def _bounded_layout(lay: dict[str, Any], where: str) -> None:
    def bound(key: str, value: Any, lo: int, hi: int) -> None:
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            got = (
                f"{value:_}"
                if isinstance(value, int) and not isinstance(value, bool)
                else repr(value)
            )
            raise DatasetError(f"{where}: layout.{key} must be in [{lo}, {hi:_}], got {got}")

    bound("n_shards", lay["n_shards"], 1, MAX_STORE_SHARDS)
    bound("samples_per_shard", lay["samples_per_shard"], 1, MAX_ROWS_PER_SHARD)
    bound("paths_per_shard", lay["paths_per_shard"], 1, MAX_ROWS_PER_SHARD)
    bound("n_worlds", lay["n_worlds"], 0, MAX_STORE_SHARDS)
    bound("path_points", lay["path_points"], 2, MAX_PATH_POINTS)
    bound("action_dim", lay["action_dim"], 2, MAX_ACTION_DIM)
    for i, v in enumerate(lay["sdf_shape"]):
        bound(f"sdf_shape[{i}]", v, 1, MAX_SDF_SIDE)
    gy, gx = lay["sdf_shape"]
    if lay["samples_per_shard"] * gy * gx > MAX_SHARD_SDF_BYTES:
        raise DatasetError(
            f"{where}: layout.samples_per_shard {lay['samples_per_shard']} x sdf_shape "
            f"{gy} x {gx} is more than {MAX_SHARD_SDF_BYTES:_} bytes per shard"
        )


def _marker_index(name: str, kind: str) -> int | None:
    head, tail = f"{kind}-", ".json"
    if not (name.startswith(head) and name.endswith(tail)):
        return None
    digits = name[len(head) : -len(tail)]
    return int(digits) if digits.isdigit() and len(digits) <= 12 else None


def _scan_markers(loc, kind: str, n: int, run_id: Any, problems: list[str]) -> dict[int, dict]:
    """Valid markers ``{index: marker}`` of ``kind`` among the files listed under manifest/;
    each garbled, out-of-range or foreign one is reported in ``problems`` and not complete."""
    import os

    from autopath_data.dataset.reader import MANIFEST

    out: dict[int, dict[str, Any]] = {}
    try:
        names = loc.list(MANIFEST)
    except OSError as e:
        raise DatasetError(f"{loc.url}/{MANIFEST}: cannot list markers ({e})") from None
    for name in names:
        i = _marker_index(name, kind)
        if i is None:
            continue
        key, tag = f"{MANIFEST}/{name}", f"{kind} {i:06d}"
        try:
            if not loc.remote and os.path.getsize(os.path.join(loc.root, key)) > MAX_MARKER_BYTES:
                raise ValueError(f"larger than {MAX_MARKER_BYTES:_} bytes")
            raw = loc.get(key)
            m = json.loads(raw)
            if not isinstance(m, dict):
                raise ValueError("not a JSON object")
            idx = m.get("index")
            if isinstance(idx, bool) or not isinstance(idx, int) or idx != i:
                raise ValueError(f"index {idx!r} does not match the file name")
            sha = m.get("sha256")
            if not isinstance(sha, dict) or not all(isinstance(v, str) for v in sha.values()):
                raise ValueError("no sha256 table")
        except (OSError, TypeError, ValueError, RecursionError) as e:
            reason = str(e).splitlines()[0][:120] if str(e) else type(e).__name__
            problems.append(f"{tag}: garbled manifest marker {key} ({reason}); not complete")
            continue
        if i >= n:
            problems.append(f"{tag}: manifest marker {key} outside the layout's [0, {n:_})")
            continue
        rid = m.get("run_id")
        if isinstance(run_id, str) and isinstance(rid, str) and rid != run_id:
            problems.append(
                f"{tag} was written by another run (run_id {rid}, this store's run_id {run_id})"
            )
            continue
        out[i] = m
    return out


def scan_store(path: str) -> StoreScan:
    """Open ``path`` for inspection; DatasetError (one line, naming the store) when it is
    missing, not an AutoPath store, its metadata is invalid or out of range, or the metadata's
    counts disagree with the arrays on disk. Reads only array metadata and marker files."""
    import os

    from autopath_data.dataset.reader import Location, open_group
    from autopath_data.dataset.schema import (
        PATH_FIELDS,
        SAMPLE_FIELDS,
        array_specs,
        expected_shape,
        validate_metadata,
    )

    loc = Location(path)
    if not loc.remote:
        if not os.path.exists(loc.root):
            raise DatasetError(f"{path}: no such file or directory")
        if not os.path.isdir(loc.root):
            raise DatasetError(f"{path}: not a dataset store (a file, not a directory)")
    group, meta = open_group(loc, "r")
    where = f"{loc.url}/zarr.json"
    try:
        validate_metadata(meta, where)
    except DatasetError as e:
        raise DatasetError(f"schema: {e}") from None
    lay = meta["layout"]
    _bounded_layout(lay, where)
    n_shards, sps, pps = lay["n_shards"], lay["samples_per_shard"], lay["paths_per_shard"]
    counts = meta.get("counts") or {}
    for key, want in (
        ("shards", n_shards),
        ("samples", n_shards * sps),
        ("paths", n_shards * pps),
        ("worlds", lay["n_worlds"]),
    ):
        if counts.get(key) != want:
            raise DatasetError(
                f"{where}: counts.{key} = {counts.get(key)!r} disagrees with the layout "
                f"({want:_}); the metadata does not describe this store"
            )
    problems: list[str] = []
    specs = array_specs()
    arrays: dict[str, Any] = {}
    names = [f"samples/{f}" for f in SAMPLE_FIELDS] + [f"paths/{f}" for f in PATH_FIELDS]
    for name in names:
        try:
            a = group[name]
        except KeyError:
            problems.append(f"{name}: missing array")
            continue
        except Exception as e:  # an unreadable array zarr.json
            problems.append(f"{name}: unreadable array metadata ({type(e).__name__}: {e})")
            continue
        want = (np.dtype(specs[name]["dtype"]), expected_shape(name, lay))
        got_rows = int(a.shape[0]) if a.shape else -1
        if got_rows != want[1][0]:
            per = sps if name.startswith("samples/") else pps
            raise DatasetError(
                f"{where}: layout says {name} has {want[1][0]:_} rows ({n_shards:_} shards of "
                f"{per}), but the array on disk has {got_rows:_}; the metadata does not "
                "describe this store"
            )
        if (np.dtype(a.dtype), tuple(a.shape)) != want:
            problems.append(
                f"{name}: dtype/shape {a.dtype} {tuple(a.shape)}, expected {want[0]} {want[1]}"
            )
            continue
        arrays[name] = a
    run_id = meta.get("run_id")
    shards = _scan_markers(loc, "shard", n_shards, run_id, problems)
    worlds = _scan_markers(loc, "world", lay["n_worlds"], run_id, problems)
    return StoreScan(loc.url, loc, group, meta, arrays, shards, worlds, problems)


def _missing(done: dict[int, Any] | set[int], n: int, limit: int) -> tuple[list[int], int]:
    """(first ``limit`` indices in [0, n) not in ``done``, how many are missing in all),
    in time proportional to len(done) + limit, never to n."""
    first: list[int] = []
    i = 0
    while len(first) < limit and i < n:
        if i not in done:
            first.append(i)
        i += 1
    return first, n - sum(1 for d in done if 0 <= d < n)


def _report_missing(kind: str, done, n: int, reason: str) -> list[str]:
    first, total = _missing(done, n, LISTED_PER_KIND + 1)
    if total <= LISTED_PER_KIND:
        return [f"{kind} {i:06d}: {reason}" for i in first]
    shown = ", ".join(f"{i:06d}" for i in first[:10])
    return [f"{kind}s: {total:_} of {n:_} {reason}: {shown}, ..."]


def _runs(indices) -> list[tuple[int, int]]:
    """Sorted indices as half-open runs [(a, b), ...] of consecutive values."""
    out: list[tuple[int, int]] = []
    for i in sorted(indices):
        if out and out[-1][1] == i:
            out[-1] = (out[-1][0], i + 1)
        else:
            out.append((i, i + 1))
    return out


# ------------------------------------------------------------------ library
def dataset_info(path: str) -> dict[str, Any]:
    """Counts, size on disk, bytes per pair, recipe, canonical parameters, solver mix, stats.

    Sized by what is on disk: the solver mix reads only the paths of complete shards."""
    scan = scan_store(path)
    m = scan.meta
    size = scan.loc.size_bytes()
    done = sorted(scan.shards)
    pps, sps = scan.layout["paths_per_shard"], scan.layout["samples_per_shard"]
    names = list(m.get("solvers") or [])
    counts = np.zeros(max(len(names), 1), dtype=np.int64)
    arr = scan.arrays.get("paths/solver_id")
    if arr is not None:
        for a, b in _runs(done):
            try:
                ids = np.asarray(arr[a * pps : b * pps]).astype(np.int64).ravel()
            except Exception as e:
                raise DatasetError(
                    f"{scan.url}: paths/solver_id: shards {a}..{b - 1}: unreadable "
                    f"({type(e).__name__}: {e}); run autopath-data validate"
                ) from None
            ids = ids[(ids >= 0) & (ids < 256)]
            c = np.bincount(ids, minlength=len(counts))
            if len(c) > len(counts):
                counts = np.concatenate([counts, np.zeros(len(c) - len(counts), np.int64)])
            counts[: len(c)] += c
    mix = {(names[i] if i < len(names) else str(i)): int(c) for i, c in enumerate(counts) if c}
    stats = m.get("stats") or {}
    summary = {
        k: {q: v[q] for q in ("mean", "std", "min", "max") if q in v}
        for k, v in stats.items()
        if k in ("samples/rho", "paths/length", "paths/min_clearance", "paths/cost")
        and isinstance(v, dict)
    }
    return {
        "path": scan.url,
        "schema_version": m["schema_version"],
        "run_id": m.get("run_id"),
        "counts": m["counts"],
        "complete_shards": len(done),
        "finalized": scan.finalized,
        "size_bytes": size,
        "bytes_per_pair": size / max(1, len(done) * sps),
        "recipe": m.get("recipe"),
        "canonical": m["canonical"],
        "layout": m["layout"],
        "solver_mix": mix,
        "stats": summary,
        "provenance": m["provenance"],
        "problems": scan.problems,
    }


def validate_dataset(
    path: str,
    deep: bool = False,
    sample: int = 32,
    seed: int = 0,
    tol: float = 0.25,
    allow_incomplete: bool = False,
) -> list[str]:
    """Problems found in a store, one line each (empty list: valid).

    A store that cannot be inspected (missing, foreign, bad metadata, metadata that disagrees
    with the arrays on disk) gives one problem line. A store whose run never finalized is a
    problem, and so is each incomplete shard / missing world, unless ``allow_incomplete``:
    then only the complete shards are validated."""
    try:
        scan = scan_store(path)
    except DatasetError as e:
        return [str(e)]
    return validate_scan(scan, deep, sample, seed, tol, allow_incomplete)


def validate_scan(
    scan: StoreScan,
    deep: bool = False,
    sample: int = 32,
    seed: int = 0,
    tol: float = 0.25,
    allow_incomplete: bool = False,
) -> list[str]:
    """:func:`validate_dataset` of an already scanned store."""
    from autopath_data.dataset.writer import digest

    lay, meta, arrays, markers = scan.layout, scan.meta, scan.arrays, scan.shards
    problems: list[str] = []
    if not scan.finalized and not allow_incomplete:
        problems.append(
            f"{scan.url}: not finalized (its run never finished; {len(markers):_} of "
            f"{scan.n_shards:_} shards complete)"
        )
    problems += scan.problems
    if not allow_incomplete:
        problems += _report_missing(
            "shard", markers, scan.n_shards, "incomplete (no manifest marker)"
        )
        problems += _report_missing(
            "world", scan.worlds, scan.n_worlds, "missing (no manifest marker)"
        )
    n_paths = scan.n_shards * lay["paths_per_shard"]
    n_worlds, n_solvers = scan.n_worlds, len(meta.get("solvers") or [])
    sps, pps = lay["samples_per_shard"], lay["paths_per_shard"]
    path_world: dict[int, np.ndarray] = {}  # shard -> world index of its paths
    if "paths/world_index" in arrays:
        for s in markers:
            try:
                path_world[s] = np.asarray(arrays["paths/world_index"][s * pps : (s + 1) * pps])
            except Exception:  # reported per shard below
                pass
    for s in sorted(markers):
        problems += _check_shard(
            s, markers[s], arrays, sps, pps, n_paths, n_worlds, n_solvers, path_world, digest
        )
    for i in sorted(scan.worlds):
        try:
            g = scan.group[f"worlds/items/{i:06d}"]
            for k, h in scan.worlds[i]["sha256"].items():
                if digest(np.asarray(g[k][...])) != h:
                    problems.append(f"world {i:06d}: {k}: checksum mismatch")
        except Exception as e:
            problems.append(f"world {i:06d}: unreadable ({type(e).__name__}: {e})")
    if deep and not problems:
        problems += _deep_check(scan, sample, seed, tol)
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
        pi = np.clip(data["samples/path_index"].astype(np.int64), 0, n_paths - 1)
        pw = np.full(pi.shape, -1, dtype=np.int64)
        owner = pi // pps
        for o in np.unique(owner).tolist():  # the shards holding these samples' paths
            if o in path_world:
                sel = owner == o
                rows = path_world[o]
                k = pi[sel] - o * pps
                ok = k < len(rows)
                pw[np.flatnonzero(sel)[ok]] = rows[k[ok]]
        bad = int(((pw >= 0) & (pw != data["samples/world_index"])).sum())
        if bad:
            out.append(
                f"{tag}: samples/world_index: {bad} samples disagree with their path's world"
            )
    return out


def _sample_paths(done: list[int], pps: int, k: int, rng: np.random.Generator) -> list[int]:
    """Up to ``k`` distinct path indices drawn uniformly from the complete shards ``done``
    (memory proportional to k, not to the number of paths)."""
    total = len(done) * pps
    if total == 0 or k <= 0:
        return []
    if total <= 10 * k or total <= 1_000_000:
        picks = rng.choice(total, size=min(k, total), replace=False)
    else:
        picks = np.unique(rng.integers(0, total, size=k))
    return sorted(int(done[j // pps] * pps + j % pps) for j in picks.tolist())


def _deep_check(scan: StoreScan, sample: int, seed: int, tol: float) -> list[str]:
    """Re-check random paths with fcl in the stored worlds; decode actions vs expert segments.

    Only paths and samples of complete shards are drawn."""
    from autopath_data.dataset.reader import open_dataset
    from autopath_data.worlds.footprint import Footprint

    meta = scan.meta
    ds = open_dataset(scan.url, allow_incomplete=True)
    rng = np.random.default_rng(seed)
    out: list[str] = []
    fp = Footprint(**(meta.get("footprint") or {}))
    try:
        from autopath_data.worlds.collision import FclScene, check_path
    except ImportError as e:
        return [f"deep: fcl collision module unavailable ({e})"]
    scenes: dict[int, Any] = {}
    done = sorted(scan.shards)
    paths = _sample_paths(done, scan.layout["paths_per_shard"], sample, rng)
    for p in paths:
        rec = ds.path(p)
        w = int(rec["world_index"])
        if w not in scenes:
            scenes[w] = FclScene.from_world(ds.world(w))
        res = check_path(scenes[w], rec["points"].astype(np.float64), fp, 0.02)
        if res.collision:
            out.append(f"path {p}: collides in world {w} at point {res.first_index} (fcl)")
    out += _action_roundtrip(ds, scan, paths, rng, tol)
    return out


def _action_roundtrip(ds, scan: StoreScan, paths, rng, tol) -> list[str]:
    from autopath_data.geometry import point_polyline_distance

    try:
        from autopath_data.canonical import PolarActionSpace
    except ImportError as e:
        return [f"deep: canonical.PolarActionSpace unavailable ({e})"]
    meta = scan.meta
    sp = PolarActionSpace(
        **{
            k: meta["canonical"]["action_space"][k]
            for k in ("n", "r_max", "theta_min", "theta_max")
        }
    )
    # the samples of the chosen paths, read shard by shard as slices (never a whole index
    # column, nor zarr's orthogonal selection, whose work grows with the array's length)
    sps, pps = scan.layout["samples_per_shard"], scan.layout["paths_per_shard"]
    fields = ("action", "pose", "frame_yaw", "arclength", "local_goal", "path_index")
    if any(f"samples/{f}" not in scan.arrays for f in fields) or not len(paths):
        return []
    want = np.asarray(paths, dtype=np.int64)
    found = []
    for s in np.unique(want // pps).tolist():
        pi = np.asarray(scan.arrays["samples/path_index"][s * sps : (s + 1) * sps])
        found.append(s * sps + np.flatnonzero(np.isin(pi, want)))
    sel = np.concatenate(found) if found else np.zeros(0, np.int64)
    if not len(sel):
        return []
    sel = np.sort(rng.choice(sel, size=min(len(sel), 4 * len(paths)), replace=False))
    rows = {f: [] for f in fields}
    for s in np.unique(sel // sps).tolist():
        local = sel[sel // sps == s] - s * sps
        for f in fields:
            rows[f].append(np.asarray(scan.arrays[f"samples/{f}"][s * sps : (s + 1) * sps])[local])
    rows = {f: np.concatenate(v) for f, v in rows.items()}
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
        dev = float(point_polyline_distance(decoded[j], seg).max())
        if not np.isfinite(dev) or dev > tol:
            out.append(
                f"sample {int(i)}: decoded action deviates {dev:.3f} m from the expert segment "
                f"(tol {tol} m)"
            )
    return out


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
    problems = validate_scan(
        scan,
        deep=args.deep,
        sample=args.sample,
        seed=args.seed,
        allow_incomplete=args.allow_incomplete,
    )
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
    check_out_file(args.out)
    plot_stats(args.dataset, args.out)
    print(args.out)
    return 0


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
