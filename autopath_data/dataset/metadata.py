"""The root metadata of a store (zarr attribute ``autopath``): built by the writer, checked
against the JSON Schema, and bounded before anything is sized from it (docs/reliability.md,
"Bounded inputs"); provenance (package version, git revision, creation time, seeds).
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path
from typing import Any

from autopath_data.dataset import store as st
from autopath_data.dataset.layout import DatasetLayout
from autopath_data.errors import DatasetError
from autopath_data.fields import (
    ATTR_KEY,
    FORMAT,
    SCHEMA_VERSION,
    check_version,
    load_schema,
)

# A store's layout is checked against these before anything is sized from it; the work of
# info / validate is then sized by the arrays and markers on disk, never by metadata counts.
MAX_STORE_SHARDS = 10**9
MAX_ROWS_PER_SHARD = 10**6  # samples_per_shard, paths_per_shard
MAX_SDF_SIDE = 1024
MAX_PATH_POINTS = 10**4
MAX_ACTION_DIM = 128
MAX_SHARD_SDF_BYTES = 1 << 32  # one shard's sdf in memory (as pipeline.plan allows)
CANONICAL_KEYS = ("sdf_codec", "grid", "action_space")


def git_revision() -> str | None:
    """The package checkout's ``git rev-parse HEAD``, or None (not a checkout, no git)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def provenance(seeds: Any) -> dict[str, Any]:
    """What made the store: package version, git revision, creation time (UTC), seeds."""
    import autopath_data

    return {
        "package_version": autopath_data.__version__,
        "git_revision": git_revision(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "seeds": seeds,
    }


def build_metadata(layout: DatasetLayout, metadata: dict[str, Any]) -> dict[str, Any]:
    """Root metadata of a new store from the caller's ``metadata``: ``canonical`` (required:
    ``CanonicalConfig.metadata()``), recipe, footprint, solvers, seeds, run_id (a new one when
    absent) and any extra keys (the schema allows them)."""
    md = dict(metadata)
    canonical = md.pop("canonical", None)
    if not isinstance(canonical, dict) or not all(
        isinstance(canonical.get(k), dict) for k in CANONICAL_KEYS
    ):
        raise DatasetError(
            f"metadata.canonical: the canonical parameters {list(CANONICAL_KEYS)} are "
            "required (CanonicalConfig.metadata())"
        )
    n = int(canonical["action_space"]["n"])
    if layout.action_dim != 2 * n:
        raise DatasetError(
            f"layout.action_dim {layout.action_dim} != 2n = {2 * n} (canonical.action_space.n)"
        )
    if list(layout.sdf_shape) != list(canonical["grid"]["shape"]):
        raise DatasetError(
            f"layout.sdf_shape {list(layout.sdf_shape)} != canonical.grid.shape "
            f"{canonical['grid']['shape']}"
        )
    seeds = md.pop("seeds", None)
    meta = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "run_id": str(md.pop("run_id", None) or st.new_id()),
        "recipe": md.pop("recipe", None),
        "canonical": canonical,
        "footprint": md.pop("footprint", None),
        "solvers": list(md.pop("solvers", [])),
        "layout": layout.to_dict(),
        "counts": {
            "samples": layout.n_samples,
            "paths": layout.n_paths,
            "worlds": layout.n_worlds,
            "shards": layout.n_shards,
            "complete_shards": 0,
        },
        "finalized": False,
        "provenance": provenance(seeds),
    }
    meta.update(md)  # extra user keys are kept (the schema allows them)
    return json.loads(json.dumps(meta))


def validate_metadata(meta: dict[str, Any], where: str = "metadata") -> None:
    """Validate root metadata against the JSON Schema; DatasetError names the failing field."""
    import jsonschema

    check_version(meta, where)
    schema = {k: v for k, v in load_schema().items() if k != "arrays"}
    errors = sorted(
        jsonschema.Draft202012Validator(schema).iter_errors(meta), key=lambda e: list(e.path)
    )
    if errors:
        e = errors[0]
        field = ".".join(str(p) for p in e.absolute_path) or "(root)"
        raise DatasetError(f"{where}: {ATTR_KEY}.{field}: {e.message}")


def _bound(where: str, key: str, value: Any, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        got = (
            f"{value:_}" if isinstance(value, int) and not isinstance(value, bool) else repr(value)
        )
        raise DatasetError(f"{where}: layout.{key} must be in [{lo}, {hi:_}], got {got}")


def check_stored_metadata(meta: dict[str, Any], where: str) -> None:
    """A stored store's root metadata, before anything is sized from it: the schema, the
    layout's bounds, and counts that agree with the layout (DatasetError, one line)."""
    try:
        validate_metadata(meta, where)
    except DatasetError as e:
        raise DatasetError(f"schema: {e}") from None
    lay = meta["layout"]
    for key, lo, hi in (
        ("n_shards", 1, MAX_STORE_SHARDS),
        ("samples_per_shard", 1, MAX_ROWS_PER_SHARD),
        ("paths_per_shard", 1, MAX_ROWS_PER_SHARD),
        ("n_worlds", 0, MAX_STORE_SHARDS),
        ("path_points", 2, MAX_PATH_POINTS),
        ("action_dim", 2, MAX_ACTION_DIM),
    ):
        _bound(where, key, lay[key], lo, hi)
    for i, v in enumerate(lay["sdf_shape"]):
        _bound(where, f"sdf_shape[{i}]", v, 1, MAX_SDF_SIDE)
    gy, gx = lay["sdf_shape"]
    if lay["samples_per_shard"] * gy * gx > MAX_SHARD_SDF_BYTES:
        raise DatasetError(
            f"{where}: layout.samples_per_shard {lay['samples_per_shard']} x sdf_shape "
            f"{gy} x {gx} is more than {MAX_SHARD_SDF_BYTES:_} bytes per shard"
        )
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
