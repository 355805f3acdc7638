"""The dataset schema: JSON Schema of the root metadata plus the spec of every array.

The one file is ``schemas/autopath-dataset-v1.json`` at the repository root; the package reaches
it through the link ``autopath_data/schemas`` (wheels carry the file itself).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

from autopath_data.errors import DatasetError

SCHEMA_VERSION = "1.0.0"
SCHEMA_MAJOR = 1
FORMAT = "autopath-dataset"
SCHEMA_FILE = "autopath-dataset-v1.json"
ATTR_KEY = "autopath"

_PKG = Path(__file__).resolve().parents[1]
SCHEMA_CANDIDATES = (_PKG / "schemas" / SCHEMA_FILE,)

SAMPLE_FIELDS = (
    "sdf",
    "rho",
    "prev_action",
    "action",
    "pose",
    "frame_yaw",
    "local_goal",
    "arclength",
    "path_index",
    "world_index",
)
PATH_FIELDS = (
    "points",
    "start",
    "goal",
    "cost",
    "length",
    "min_clearance",
    "solver_id",
    "world_index",
)
WORLD_ITEM_FIELDS = ("circles", "boxes", "polygon_vertices", "polygon_offsets", "sdf")
WORLD_TABLE_FIELDS = ("bounds", "resolution", "seed", "grid_shape", "family_id")


def schema_path() -> Path:
    for p in SCHEMA_CANDIDATES:
        if p.is_file():
            return p
    raise DatasetError(
        f"schema file {SCHEMA_FILE} not found in {[str(p) for p in SCHEMA_CANDIDATES]}"
    )


@functools.cache
def load_schema() -> dict[str, Any]:
    """The parsed schema file (JSON Schema + ``arrays`` spec)."""
    p = schema_path()
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"{p}: cannot read schema: {e}") from e


def array_specs() -> dict[str, dict[str, Any]]:
    """``{"samples/sdf": {"dtype", "shape", "units", "frame", "meaning"}, ...}``."""
    return load_schema()["arrays"]


def expected_shape(name: str, layout: dict[str, Any]) -> tuple[int, ...]:
    """Concrete shape of a samples/ or paths/ array for a layout (see the schema's ``arrays``)."""
    n = layout["n_shards"] * layout["samples_per_shard"]
    p = layout["n_shards"] * layout["paths_per_shard"]
    w = layout["n_worlds"]
    gy, gx = layout["sdf_shape"]
    sym = {
        "N": n,
        "P": p,
        "W": w,
        "D": layout["action_dim"],
        "Gy": gy,
        "Gx": gx,
        "K": layout["path_points"],
    }
    return tuple(
        int(sym[d]) if isinstance(d, str) else int(d) for d in array_specs()[name]["shape"]
    )


def check_version(meta: Any, where: str) -> None:
    """Raise DatasetError unless ``meta`` is our format with a supported major version."""
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DatasetError(
            f"{where}: not an AutoPath dataset (no '{ATTR_KEY}' attribute with format '{FORMAT}')"
        )
    ver = str(meta.get("schema_version", ""))
    try:
        major = int(ver.split(".")[0])
    except ValueError:
        raise DatasetError(f"{where}: unreadable schema_version {ver!r}") from None
    if major != SCHEMA_MAJOR:
        raise DatasetError(
            f"{where}: schema version {ver} is not supported (this package reads "
            f"major version {SCHEMA_MAJOR}, schema {SCHEMA_FILE})"
        )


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
