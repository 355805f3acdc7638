"""The dataset schema, and the one field spec every part of the toolkit reads its fields from.

The one file is ``schemas/autopath-dataset-v1.json`` at the repository root; the package reaches
it through the link ``autopath_data/schemas`` (wheels carry the file itself). It holds the JSON
Schema of the root metadata (checked by ``metadata.validate_metadata``) and, under ``arrays``,
the spec of every array of a store, read once here into one typed :class:`FieldSpec` each:

- ``dtype``, ``shape`` (symbolic: ``N`` samples, ``P`` paths, ``W`` worlds, ``D`` = 2n action
  dims, ``Gy`` x ``Gx`` the canonical grid, ``K`` points per stored path; see ``layout_dims``),
  ``units``, ``frame``, ``meaning`` (copied into each zarr array's attributes);
- ``roles``: ``state`` (an input of the Stage I model), ``action`` (a_norm values, decoded with
  atanh: readers refuse values outside the closure of ``bounds``), ``loader`` (read by the torch
  loaders), ``sdf_code`` (uint8 codes of ``canonical.sdf_codec``: own codec, statistics in
  metres, decoded by readers);
- ``index``: the table or metadata list the values index (``paths``, ``worlds``, ``solvers``,
  ``families``); ``bounds``: JSON Schema keywords ``minimum`` / ``maximum`` /
  ``exclusiveMinimum`` / ``exclusiveMaximum`` that ``validate`` checks;
- ``optional``: the array exists only in stores whose root metadata lists it under
  ``layout.optional_fields`` (a recipe setting turns it on, see its ``meaning``); a store made
  without the setting has exactly the arrays of before.

``fields(group)`` and the name lists below (``SAMPLE_FIELDS``, ...) hold the fields every store
has; ``fields(group, optional)`` / :func:`stored_fields` add the optional ones a store lists.

The writer's arrays, the reader's and the loaders' field lists, the statistics, ``validate``,
the unit's pair assembly and the test fixtures all iterate these specs.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autopath_data.errors import DatasetError

SCHEMA_VERSION = "1.0.0"
SCHEMA_MAJOR = 1
FORMAT = "autopath-dataset"
SCHEMA_FILE = "autopath-dataset-v1.json"
ATTR_KEY = "autopath"

_PKG = Path(__file__).resolve().parent
SCHEMA_CANDIDATES = (_PKG / "schemas" / SCHEMA_FILE,)

ROLES = frozenset({"state", "action", "loader", "sdf_code"})
INDEX_TARGETS = frozenset({"paths", "worlds", "solvers", "families"})
_SPEC_KEYS = frozenset(
    {"dtype", "shape", "units", "frame", "meaning", "roles", "index", "bounds", "optional"}
)
_BOUND_KEYS = ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum")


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


@dataclass(frozen=True)
class Bounds:
    """Allowed values of a field: ``lo`` / ``hi`` (None: unbounded), open or closed ends."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    @classmethod
    def parse(cls, d: Mapping[str, Any]) -> Bounds:
        """From JSON Schema keywords (``minimum``, ``exclusiveMaximum``, ...)."""
        lo_open, hi_open = "exclusiveMinimum" in d, "exclusiveMaximum" in d
        return cls(
            d.get("exclusiveMinimum", d.get("minimum")),
            d.get("exclusiveMaximum", d.get("maximum")),
            lo_open,
            hi_open,
        )

    def outside(self, v: np.ndarray) -> np.ndarray:
        """Mask of the finite values of ``v`` outside the bounds (NaN / Inf are not counted)."""
        bad = np.zeros(np.shape(v), dtype=bool)
        if self.lo is not None:
            bad |= (v <= self.lo) if self.lo_open else (v < self.lo)
        if self.hi is not None:
            bad |= (v >= self.hi) if self.hi_open else (v > self.hi)
        return bad & np.isfinite(v)

    def closure(self) -> tuple[float, float]:
        """(lo, hi) with closed ends (-inf / inf where unbounded)."""
        lo = -np.inf if self.lo is None else self.lo
        return lo, (np.inf if self.hi is None else self.hi)

    def describe(self) -> str:
        """The complement, for a message: ``outside (-1, 1)``, ``<= 0``."""
        if self.lo is not None and self.hi is not None:
            a, b = "(["[not self.lo_open], ")]"[not self.hi_open]
            return f"outside {a}{self.lo:g}, {self.hi:g}{b}"
        if self.lo is not None:
            return f"{'<=' if self.lo_open else '<'} {self.lo:g}"
        return f"{'>=' if self.hi_open else '>'} {self.hi:g}"


@dataclass(frozen=True)
class FieldSpec:
    """One array of the store, as the schema file specifies it."""

    key: str  # the array's path in the store: "samples/sdf"
    group: str  # "samples", "paths", "worlds" or "worlds/items/{i}"
    name: str
    dtype: np.dtype
    shape: tuple[str | int, ...]  # symbolic; the first dimension counts rows
    units: str
    frame: str
    meaning: str
    roles: frozenset[str] = frozenset()
    index: str | None = None
    bounds: Bounds | None = None
    optional: bool = False  # only in stores that list it in layout.optional_fields

    # the role flags: ``spec.state`` is ``"state" in spec.roles``, and so on
    state = property(lambda self: "state" in self.roles)
    action = property(lambda self: "action" in self.roles)
    loader = property(lambda self: "loader" in self.roles)
    sdf_code = property(lambda self: "sdf_code" in self.roles)

    @property
    def row_shape(self) -> tuple[str | int, ...]:
        """Symbolic shape of one row (``("D",)`` for ``samples/action``)."""
        return self.shape[1:]

    def shape_in(self, dims: Mapping[str, int]) -> tuple[int, ...]:
        """Concrete shape, symbols resolved with ``dims`` (see ``layout_dims``)."""
        return _resolve(self.shape, dims)

    def row_shape_in(self, dims: Mapping[str, int]) -> tuple[int, ...]:
        """Concrete shape of one row."""
        return _resolve(self.row_shape, dims)

    @property
    def attrs(self) -> dict[str, str]:
        """The array attributes a store carries (units, frame, meaning)."""
        return {"units": self.units, "frame": self.frame, "meaning": self.meaning}

    @property
    def codec(self) -> str:
        """Which layout codec stores it: ``sdf``, ``float`` or ``int``."""
        return "sdf" if self.sdf_code else "float" if self.dtype.kind == "f" else "int"


def _resolve(shape: tuple[str | int, ...], dims: Mapping[str, int]) -> tuple[int, ...]:
    return tuple(int(dims[d]) if isinstance(d, str) else int(d) for d in shape)


def _parse_spec(key: str, d: Any, where: str) -> FieldSpec:
    if not isinstance(d, dict) or not {"dtype", "shape"} <= set(d) or set(d) - _SPEC_KEYS:
        raise DatasetError(f"{where}: arrays.{key}: expected keys {sorted(_SPEC_KEYS)}")
    roles = frozenset(d.get("roles", ()))
    index = d.get("index")
    bounds = d.get("bounds")
    if roles - ROLES or (index is not None and index not in INDEX_TARGETS):
        raise DatasetError(
            f"{where}: arrays.{key}: roles {sorted(roles)} / index {index!r} not in "
            f"{sorted(ROLES)} / {sorted(INDEX_TARGETS)}"
        )
    if bounds is not None and (not isinstance(bounds, dict) or set(bounds) - set(_BOUND_KEYS)):
        raise DatasetError(f"{where}: arrays.{key}: bounds keys must be among {_BOUND_KEYS}")
    optional = d.get("optional", False)
    if not isinstance(optional, bool):
        raise DatasetError(f"{where}: arrays.{key}: optional must be true or false")
    group, name = key.rsplit("/", 1)
    return FieldSpec(
        key=key,
        group=group,
        name=name,
        dtype=np.dtype(d["dtype"]),
        shape=tuple(d["shape"]),
        units=d.get("units", "-"),
        frame=d.get("frame", "-"),
        meaning=d.get("meaning", ""),
        roles=roles,
        index=index,
        bounds=None if bounds is None else Bounds.parse(bounds),
        optional=optional,
    )


@functools.cache
def field_specs() -> dict[str, FieldSpec]:
    """Every array's spec, ``{"samples/sdf": FieldSpec, ...}`` in the schema's order."""
    arrays = load_schema().get("arrays")
    if not isinstance(arrays, dict):
        raise DatasetError(f"{schema_path()}: no 'arrays' table")
    return {k: _parse_spec(k, v, str(schema_path())) for k, v in arrays.items()}


def optional_keys() -> tuple[str, ...]:
    """Keys of the optional arrays (``"paths/reference_time"``, ...), in schema order."""
    return tuple(k for k, s in field_specs().items() if s.optional)


def fields(group: str, optional: Iterable[str] = ()) -> tuple[FieldSpec, ...]:
    """The specs of one group (``samples``, ``paths``, ``worlds``, ``worlds/items/{i}``) that
    every store has, plus the optional ones whose keys are in ``optional`` (a store's
    ``layout.optional_fields``), in schema order."""
    opt = _check_optional(optional)
    return tuple(
        s for s in field_specs().values() if s.group == group and (not s.optional or s.key in opt)
    )


def _check_optional(optional: Iterable[str]) -> frozenset[str]:
    opt = frozenset(optional or ())
    unknown = opt - set(optional_keys())
    if unknown:
        raise DatasetError(
            f"layout.optional_fields: {sorted(unknown)} are not optional arrays of the schema "
            f"(known: {', '.join(optional_keys()) or 'none'})"
        )
    return opt


def stored_fields(group: str, layout: Mapping[str, Any] | None) -> tuple[FieldSpec, ...]:
    """The specs of one group a store with root metadata ``layout`` holds."""
    return fields(group, (layout or {}).get("optional_fields", ()))


def stored_names(
    group: str, layout: Mapping[str, Any] | None, role: str | None = None
) -> tuple[str, ...]:
    """Names of the fields of ``group`` a store holds (of ``role`` when given)."""
    return tuple(s.name for s in stored_fields(group, layout) if role is None or role in s.roles)


def _names(group: str, role: str | None = None) -> tuple[str, ...]:
    return tuple(s.name for s in fields(group) if role is None or role in s.roles)


SAMPLE_FIELDS = _names("samples")
PATH_FIELDS = _names("paths")
WORLD_ITEM_FIELDS = _names("worlds/items/{i}")
WORLD_TABLE_FIELDS = _names("worlds")
STATE_FIELDS = _names("samples", "state")  # the Stage I model's state
LOADER_FIELDS = _names("samples", "loader")  # what the torch loaders read


def layout_dims(layout: Mapping[str, Any]) -> dict[str, int]:
    """The shape symbols of a layout (root metadata ``layout``): N, P, W, D, Gy, Gx, K."""
    gy, gx = layout["sdf_shape"]
    return {
        "N": layout["n_shards"] * layout["samples_per_shard"],
        "P": layout["n_shards"] * layout["paths_per_shard"],
        "W": layout["n_worlds"],
        "D": layout["action_dim"],
        "Gy": gy,
        "Gx": gx,
        "K": layout["path_points"],
    }


def expected_shape(name: str, layout: Mapping[str, Any]) -> tuple[int, ...]:
    """Concrete shape of a samples/, paths/ or worlds/ array for a layout."""
    return field_specs()[name].shape_in(layout_dims(layout))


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
