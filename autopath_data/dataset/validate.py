"""Inspect a store: ``scan_store`` (metadata checked against the arrays on disk, markers listed),
``dataset_info`` (counts, size, solver mix, stats) and ``validate_dataset`` / ``validate_scan``
(one line per problem: markers, checksums, values against the field spec, index ranges, and
with ``deep`` an fcl re-check of sampled paths and the action round trip).

Sized by what is on disk: only the shards whose manifest markers are listed are read, never
``range(n_shards)``. The checks per field come from the schema's array specs (``bounds``,
``index``); the ``autopath-data info | validate`` commands format what these return.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from autopath_data.dataset.metadata import check_stored_metadata
from autopath_data.dataset.store import MANIFEST, Location, digest, open_group
from autopath_data.errors import DatasetError
from autopath_data.fields import expected_shape, field_specs, stored_names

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

    def rows(self, group: str) -> int:
        """Rows of one shard of a ``samples`` or ``paths`` array."""
        return _rows(self.layout, group)


def _rows(layout: dict[str, Any], group: str) -> int:
    return int(layout["samples_per_shard" if group == "samples" else "paths_per_shard"])


@dataclass(frozen=True)
class DeepCheck:
    """``validate --deep``: re-check ``sample`` random paths (drawn with ``seed``) with fcl in
    their stored worlds, and decode the actions of their samples against the expert segment
    (``tol`` m). ``segment(points, pose, frame_yaw, arclength, local_goal)``: the stored path
    from the sample's pose to its local goal in the canonical frame (the CLI passes
    ``autopath_data.inspect.common.canonical_segment``)."""

    segment: Callable[..., np.ndarray]
    sample: int = 32
    seed: int = 0
    tol: float = 0.25


def _read(a, start: int, stop: int) -> tuple[np.ndarray | None, str | None]:
    """Rows ``[start, stop)`` of a zarr array, or ``(None, why)`` when they cannot be read."""
    try:
        return np.asarray(a[start:stop]), None
    except Exception as e:  # zarr raises many types for damage: crc32c, zstd frame, index
        return None, f"{type(e).__name__}: {e}"


# ------------------------------------------------------------------ scanning
def _marker_index(name: str, kind: str) -> int | None:
    head, tail = f"{kind}-", ".json"
    if not (name.startswith(head) and name.endswith(tail)):
        return None
    digits = name[len(head) : -len(tail)]
    return int(digits) if digits.isdigit() and len(digits) <= 12 else None


def _scan_markers(loc, kind: str, n: int, run_id: Any, problems: list[str]) -> dict[int, dict]:
    """Valid markers ``{index: marker}`` of ``kind`` among the files listed under manifest/;
    each garbled, out-of-range or foreign one is reported in ``problems`` and not complete."""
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
    loc = Location(path)
    if not loc.remote:
        if not os.path.exists(loc.root):
            raise DatasetError(f"{path}: no such file or directory")
        if not os.path.isdir(loc.root):
            raise DatasetError(f"{path}: not a dataset store (a file, not a directory)")
    group, meta = open_group(loc, "r")
    where = f"{loc.url}/zarr.json"
    check_stored_metadata(meta, where)
    lay = meta["layout"]
    problems: list[str] = []
    specs = field_specs()
    arrays: dict[str, Any] = {}
    names = [f"samples/{f}" for f in stored_names("samples", lay)]
    names += [f"paths/{f}" for f in stored_names("paths", lay)]
    for name in names:
        try:
            a = group[name]
        except KeyError:
            problems.append(f"{name}: missing array")
            continue
        except Exception as e:  # an unreadable array zarr.json
            problems.append(f"{name}: unreadable array metadata ({type(e).__name__}: {e})")
            continue
        want = (specs[name].dtype, expected_shape(name, lay))
        got_rows = int(a.shape[0]) if a.shape else -1
        if got_rows != want[1][0]:
            raise DatasetError(
                f"{where}: layout says {name} has {want[1][0]:_} rows ({lay['n_shards']:_} "
                f"shards of {_rows(lay, specs[name].group)}), but the array on disk has "
                f"{got_rows:_}; the metadata does not describe this store"
            )
        if (np.dtype(a.dtype), tuple(a.shape)) != want:
            problems.append(
                f"{name}: dtype/shape {a.dtype} {tuple(a.shape)}, expected {want[0]} {want[1]}"
            )
            continue
        arrays[name] = a
    run_id = meta.get("run_id")
    shards = _scan_markers(loc, "shard", lay["n_shards"], run_id, problems)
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


def report_missing(kind: str, done, n: int, reason: str) -> list[str]:
    """One line per missing shard / world, or one summary line when there are many."""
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


# ------------------------------------------------------------------ info
def dataset_info(path: str) -> dict[str, Any]:
    """Counts, size on disk, bytes per pair, recipe, canonical parameters, solver mix, stats.

    Sized by what is on disk: the solver mix reads only the paths of complete shards."""
    scan = scan_store(path)
    m = scan.meta
    size = scan.loc.size_bytes()
    done = sorted(scan.shards)
    pps, sps = scan.rows("paths"), scan.rows("samples")
    names = list(m.get("solvers") or [])
    counts = np.zeros(max(len(names), 1), dtype=np.int64)
    arr = scan.arrays.get("paths/solver_id")
    if arr is not None:
        for a, b in _runs(done):
            ids, err = _read(arr, a * pps, b * pps)
            if err is not None:
                raise DatasetError(
                    f"{scan.url}: paths/solver_id: shards {a}..{b - 1}: unreadable "
                    f"({err}); run autopath-data validate"
                )
            ids = ids.astype(np.int64).ravel()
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
    ratio = stats.get("paths/optimality_ratio")  # solver.validation.reference_time stores it
    if isinstance(ratio, dict):
        summary["paths/optimality_ratio"] = {
            q: ratio[q] for q in ("q50", "q95", "q99", "max") if q in ratio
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


# ------------------------------------------------------------------ validate
def validate_dataset(
    path: str, deep: DeepCheck | None = None, allow_incomplete: bool = False
) -> list[str]:
    """Problems found in a store, one line each (empty list: valid).

    A store that cannot be inspected (missing, foreign, bad metadata, metadata that disagrees
    with the arrays on disk) gives one problem line. A store whose run never finalized is a
    problem, and so is each incomplete shard / missing world, unless ``allow_incomplete``:
    then only the complete shards are validated. ``deep``: also the checks of ``DeepCheck``."""
    try:
        scan = scan_store(path)
    except DatasetError as e:
        return [str(e)]
    return validate_scan(scan, deep, allow_incomplete)


@dataclass(frozen=True)
class _ShardCheck:
    """What checking one shard needs besides its marker: the arrays, rows per shard of each
    group, the exclusive upper bound of each index target, and the world of every path of
    the complete shards (``{shard: world_index rows}``)."""

    arrays: dict[str, Any]
    rows: dict[str, int]
    limits: dict[str, int]
    path_world: dict[int, np.ndarray]


def validate_scan(
    scan: StoreScan,
    deep: DeepCheck | None = None,
    allow_incomplete: bool = False,
    progress: Callable[[int], None] | None = None,
) -> list[str]:
    """:func:`validate_dataset` of an already scanned store (``progress(1)`` after each shard
    checked)."""
    markers = scan.shards
    problems: list[str] = []
    if not scan.finalized and not allow_incomplete:
        problems.append(
            f"{scan.url}: not finalized (its run never finished; {len(markers):_} of "
            f"{scan.n_shards:_} shards complete)"
        )
    problems += scan.problems
    if not allow_incomplete:
        problems += report_missing(
            "shard", markers, scan.n_shards, "incomplete (no manifest marker)"
        )
        problems += report_missing(
            "world", scan.worlds, int(scan.layout["n_worlds"]), "missing (no manifest marker)"
        )
    rows = {"samples": scan.rows("samples"), "paths": scan.rows("paths")}
    path_world: dict[int, np.ndarray] = {}  # shard -> world index of its paths
    if "paths/world_index" in scan.arrays:
        pps = rows["paths"]
        for s in markers:  # an unreadable one is reported by its shard's check
            v, _ = _read(scan.arrays["paths/world_index"], s * pps, (s + 1) * pps)
            if v is not None:
                path_world[s] = v
    ctx = _ShardCheck(
        scan.arrays,
        rows,
        {
            "paths": scan.n_shards * rows["paths"],
            "worlds": int(scan.layout["n_worlds"]),
            "solvers": len(scan.meta.get("solvers") or []) or 256,
        },
        path_world,
    )
    for s in sorted(markers):
        problems += _check_shard(s, markers[s], ctx)
        if progress is not None:
            progress(1)
    for i in sorted(scan.worlds):
        problems += _check_world(scan.group, i, scan.worlds[i])
    if deep is not None and not problems:
        problems += _deep_check(scan, deep)
    return problems


def _check_world(group, i: int, marker: dict[str, Any]) -> list[str]:
    """World ``i``'s arrays against the SHA-256 of its marker."""
    try:
        g = group[f"worlds/items/{i:06d}"]
        return [
            f"world {i:06d}: {k}: checksum mismatch"
            for k, h in marker["sha256"].items()
            if digest(np.asarray(g[k][...])) != h
        ]
    except Exception as e:  # a missing group or array, a damaged chunk: zarr raises many types
        return [f"world {i:06d}: unreadable ({type(e).__name__}: {e})"]


def _check_shard(s: int, marker: dict[str, Any], ctx: _ShardCheck) -> list[str]:
    """Problems of shard ``s``: unreadable rows, checksums, NaN / Inf, values outside their
    field's ``bounds``, indices outside their ``index`` target, samples whose world is not
    their path's."""
    out = []
    tag = f"shard {s:06d}"
    data = {}
    finite = set(ctx.arrays)
    for name, a in ctx.arrays.items():
        rows = ctx.rows[name.split("/", 1)[0]]
        v, err = _read(a, s * rows, (s + 1) * rows)
        if err is not None:
            out.append(f"{tag}: {name}: unreadable ({err})")
            continue
        if digest(v) != marker.get("sha256", {}).get(name):
            out.append(f"{tag}: {name}: checksum mismatch (corrupted or rewritten without marker)")
            continue
        data[name] = v
        if v.dtype.kind == "f" and not np.isfinite(v).all():
            out.append(f"{tag}: {name}: {int((~np.isfinite(v)).sum())} NaN/Inf values")
            finite.discard(name)
    specs = field_specs()
    for name, v in data.items():
        b = specs[name].bounds if name in finite else None  # NaN / Inf: reported above
        bad = 0 if b is None else int(b.outside(v).sum())
        if bad:
            out.append(f"{tag}: {name}: {bad} values {b.describe()}")
    for name, v in data.items():
        hi = ctx.limits.get(specs[name].index)
        if hi is not None and v.size and (v.min() < 0 or v.max() >= hi):
            out.append(f"{tag}: {name}: indices outside [0, {hi})")
    if "samples/path_index" in data and "samples/world_index" in data:
        out += _world_agreement(tag, data["samples/path_index"], data["samples/world_index"], ctx)
    return out


def _world_agreement(tag: str, path_index, world_index, ctx: _ShardCheck) -> list[str]:
    """A sample's world must be its path's (paths of complete shards only)."""
    pps, n_paths = ctx.rows["paths"], ctx.limits["paths"]
    pi = np.clip(path_index.astype(np.int64), 0, n_paths - 1)
    pw = np.full(pi.shape, -1, dtype=np.int64)
    owner = pi // pps
    for o in np.unique(owner).tolist():  # the shards holding these samples' paths
        if o in ctx.path_world:
            sel = owner == o
            rows = ctx.path_world[o]
            k = pi[sel] - o * pps
            ok = k < len(rows)
            pw[np.flatnonzero(sel)[ok]] = rows[k[ok]]
    bad = int(((pw >= 0) & (pw != world_index)).sum())
    if bad:
        return [f"{tag}: samples/world_index: {bad} samples disagree with their path's world"]
    return []


# ------------------------------------------------------------------ deep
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


def _deep_check(scan: StoreScan, deep: DeepCheck) -> list[str]:
    """Re-check random paths with fcl in the stored worlds; decode actions vs expert segments.

    Only paths and samples of complete shards are drawn."""
    from autopath_data.dataset.reader import open_dataset
    from autopath_data.worlds.footprint import Footprint

    meta = scan.meta
    ds = open_dataset(scan.url, allow_incomplete=True)
    rng = np.random.default_rng(deep.seed)
    out: list[str] = []
    fp = Footprint(**(meta.get("footprint") or {}))
    try:
        from autopath_data.worlds.collision import FclScene, check_path
    except ImportError as e:
        return [f"deep: fcl collision module unavailable ({e})"]
    scenes: dict[int, Any] = {}
    done = sorted(scan.shards)
    paths = _sample_paths(done, scan.rows("paths"), deep.sample, rng)
    for p in paths:
        rec = ds.path(p)
        w = int(rec["world_index"])
        if w not in scenes:
            scenes[w] = FclScene.from_world(ds.world(w))
        res = check_path(scenes[w], rec["points"].astype(np.float64), fp, 0.02)
        if res.collision:
            out.append(f"path {p}: collides in world {w} at point {res.first_index} (fcl)")
    out += _action_roundtrip(ds, scan, paths, rng, deep)
    return out


def _action_roundtrip(ds, scan: StoreScan, paths, rng, deep: DeepCheck) -> list[str]:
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
    sps, pps = scan.rows("samples"), scan.rows("paths")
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
        seg = deep.segment(
            rec["points"],
            rows["pose"][j],
            float(rows["frame_yaw"][j]),
            float(rows["arclength"][j]),
            rows["local_goal"][j],
        )
        dev = float(point_polyline_distance(decoded[j], seg).max())
        if not np.isfinite(dev) or dev > deep.tol:
            out.append(
                f"sample {int(i)}: decoded action deviates {dev:.3f} m from the expert segment "
                f"(tol {deep.tol} m)"
            )
    return out
