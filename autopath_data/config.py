"""Typed, validated dataclass configs built from plain mappings (TOML recipes).

``build(cls, mapping, field="world")`` turns a nested dict into the dataclass ``cls``:
unknown keys, wrong types and (through each class's ``__post_init__``) out-of-range values
raise :class:`ConfigError` naming the dotted field (``check_keys`` and ``coerce`` are its two
steps, for tables whose keys are not a dataclass's fields, e.g. the registry-made
``[solver]``). ``apply_overrides`` applies CLI ``key=value`` strings (values parsed as TOML
literals) to a nested dict.

A setting's allowed values are declared once, next to its default:
``step: float = setting(0.5, gt=0, le=1, unit="cells")``; the class's ``__post_init__`` calls
:func:`check_settings` (one-line errors naming the field, ``step: must be in (0, 1] cells,
got 2``), then checks what relates two fields (``check``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from autopath_data.errors import ConfigError

T = TypeVar("T")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def coerce(value: Any, tp: Any, field: str) -> Any:
    """``value`` as type ``tp`` (dataclasses built from tables, numbers, lists, literals);
    ConfigError(field, ...) when it does not fit."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return coerce(value, arg, field)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(
            field, f"expected {' or '.join(_type_name(a) for a in args)}, got {value!r}"
        )
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(field, f"must be one of {list(args)}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(field, f"expected a table, got {value!r}")
        return build(tp, value, field)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(field, f"expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(field, f"expected {len(args)} items, got {len(value)}")
            items = [
                coerce(v, a, f"{field}[{i}]")
                for i, (v, a) in enumerate(zip(value, args, strict=True))
            ]
        else:
            inner = args[0] if args else Any
            items = [coerce(v, inner, f"{field}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(field, f"expected a table, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(field, f"expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(field, f"expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(field, f"expected a number, got {value!r}")
        try:
            return float(value)
        except OverflowError:  # an integer beyond float range
            raise ConfigError(field, f"number out of range, got {_fmt(value)}") from None
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(field, f"expected a string, got {value!r}")
        return value
    return value


def build(cls: type[T], mapping: Mapping[str, Any] | None, field: str = "") -> T:
    """Build dataclass ``cls`` from ``mapping``, rejecting unknown keys and wrong types."""
    mapping = dict(mapping or {})
    hints = typing.get_type_hints(cls)
    check_keys(mapping, [f.name for f in dataclasses.fields(cls) if f.init], field)
    kwargs = {}
    for name, value in mapping.items():
        sub = f"{field}.{name}" if field else name
        kwargs[name] = coerce(value, hints[name], sub)
    try:
        return cls(**kwargs)
    except ConfigError as e:
        if field and not e.field.startswith(field):
            raise ConfigError(f"{field}.{e.field}", str(e).split(": ", 1)[-1]) from None
        raise
    except TypeError as e:  # a missing required field
        raise ConfigError(field or cls.__name__, str(e)) from None


def check_keys(mapping: Mapping[str, Any], known: Iterable[str], field: str = "") -> None:
    """ConfigError("<field>.<key>", "unknown key (known: ...)") for the first (sorted) key of
    ``mapping`` not in ``known``."""
    known = sorted(set(known))
    unknown = sorted(set(mapping) - set(known))
    if unknown:
        key = f"{field}.{unknown[0]}" if field else unknown[0]
        raise ConfigError(key, f"unknown key (known: {', '.join(known)})")


def fields_from(cls: type[T], source: Any, **values: Any) -> T:
    """``cls(**values)``, every other field of dataclass ``cls`` taken from the same-named
    attribute of ``source`` (e.g. a solver's settings for one of its parts)."""
    for f in dataclasses.fields(cls):
        if f.init and f.name not in values:
            values[f.name] = getattr(source, f.name)
    return cls(**values)


def to_dict(obj: Any) -> Any:
    """A dataclass config back to plain TOML/JSON-able data."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def read_toml(path: str | Path, field: str, max_bytes: int, kind: str = "TOML file") -> dict:
    """The table of the TOML file ``path``: ConfigError(field, ...) naming the file when it is
    missing or unreadable, larger than ``max_bytes`` ("not a <kind>"), not UTF-8 text or not
    valid TOML (the parser's first line)."""
    try:
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as e:
        raise ConfigError(field, f"cannot read {path}: {e.strerror or e}") from None
    if len(data) > max_bytes:
        raise ConfigError(field, f"{path} is larger than {max_bytes:_} bytes: not a {kind}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(
            field,
            f"{path} is not a UTF-8 text TOML file (byte {data[e.start : e.start + 1]!r} at "
            f"offset {e.start})",
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else "parse error"
        raise ConfigError(field, f"{path} is not valid TOML: {first}") from None
    except RecursionError:
        raise ConfigError(field, f"{path} is not valid TOML: nested too deeply") from None


def parse_value(text: str) -> Any:
    """Parse a CLI override value as a TOML literal; bare words stay strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Return a copy of nested ``data`` with ``a.b.c=value`` overrides applied."""
    import copy

    out = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(item, "override must look like key=value")
        key, text = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        node = out
        for p in parts[:-1]:
            nxt = node.get(p)
            if nxt is None:
                nxt = node[p] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(key, f"'{p}' is not a table")
            node = nxt
        node[parts[-1]] = parse_value(text.strip())
    return out


def check(cond: bool, field: str, message: str) -> None:
    """Raise ConfigError(field, message) unless ``cond``; for ``__post_init__`` validation."""
    if not cond:
        raise ConfigError(field, message)


def _fmt(x: Any) -> str:
    """A bound or value for a message: integers with ``_`` separators (valid TOML), floats %g."""
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, int):
        if abs(x) >= 10**30:
            return f"{'-' if x < 0 else ''}a {len(str(abs(x)))}-digit integer"
        return f"{x:_}" if abs(x) >= 100_000 else str(x)
    if isinstance(x, float):
        if x.is_integer() and abs(x) < 1e15:
            return _fmt(int(x))
        return f"{x:g}"
    return repr(x)


def check_range(
    value: Any,
    field: str,
    lo: float,
    hi: float,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
) -> None:
    """Raise ``ConfigError(field, "must be in [lo, hi], got X")`` unless ``value`` is a finite
    number within the range (``lo_open`` / ``hi_open``: that end excluded, shown as ``(`` / ``)``).

    NaN and +-inf are always refused (even with an infinite bound), as are non-numbers and
    booleans. Use it in ``__post_init__`` for every numeric setting so that no count, size or
    budget is unbounded (docs/reliability.md, "Bounded inputs").
    """
    interval = f"{'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"
    suffix = f" {unit}" if unit else ""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise ConfigError(field, f"must be a number in {interval}{suffix}, got {value!r}")
    if isinstance(value, np.number):
        value = value.item()
    ok = isinstance(value, int) or math.isfinite(value)  # Python ints compare exactly
    if ok:
        ok = (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
    if not ok:
        raise ConfigError(field, f"must be in {interval}{suffix}, got {_fmt(value)}")


@dataclass(frozen=True)
class Setting:
    """What values a config field allows, declared with its default by :func:`setting`: a
    range ``lo`` .. ``hi`` (``lo_open`` / ``hi_open``: that end excluded; ``unit`` for the
    message) and/or a set of ``choices``."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""
    choices: tuple[Any, ...] | None = None

    def check(self, value: Any, field: str, integer: bool = False) -> None:
        """ConfigError(field, ...) unless ``value`` is allowed (``integer``: and an integer); a
        list or tuple value item by item (``field[i]``); None always passes (an optional
        setting left unset)."""
        if value is None:
            return
        if isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                self.check(v, f"{field}[{i}]", integer)
            return
        if self.choices is not None and value not in self.choices:
            raise ConfigError(field, f"must be one of {list(self.choices)}, got {value!r}")
        if integer and (isinstance(value, bool) or not isinstance(value, (int, np.integer))):
            raise ConfigError(field, f"must be an integer, got {value!r}")
        if self.lo is not None:
            check_range(
                value,
                field,
                self.lo,
                self.hi,
                lo_open=self.lo_open,
                hi_open=self.hi_open,
                unit=self.unit,
            )


def setting(
    default: Any = dataclasses.MISSING,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    unit: str = "",
    choices: Iterable[Any] | None = None,
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field with its default and the values it allows, for
    :func:`check_settings` to check: ``x: float = setting(0.5, gt=0, le=10, unit="m")``.

    The range takes one lower bound (``ge``: >=, ``gt``: >) and one upper bound (``le``: <=,
    ``lt``: <); both, so that no count, size or budget is unbounded (docs/reliability.md,
    "Bounded inputs"). ``choices``: the allowed values. Checks between fields stay in the
    class's ``__post_init__``, after ``check_settings(self)``.
    """
    if ge is not None and gt is not None or le is not None and lt is not None:
        raise TypeError("setting: give one of ge / gt and one of le / lt")
    lo, hi = (ge if gt is None else gt), (le if lt is None else lt)
    if (lo is None) != (hi is None):
        raise TypeError("setting: a range needs both a lower and an upper bound")
    spec = Setting(
        lo=lo,
        hi=hi,
        lo_open=gt is not None,
        hi_open=lt is not None,
        unit=unit,
        choices=None if choices is None else tuple(choices),
    )
    return dataclasses.field(
        default=default, default_factory=default_factory, metadata={"setting": spec}
    )


def fraction(default: float) -> Any:
    """A share or probability: ``setting(default, ge=0, le=1)``."""
    return setting(default, ge=0, le=1)


def check_settings(obj: Any) -> None:
    """Check every field of dataclass ``obj`` declared with :func:`setting` against its
    declaration, in field order: ``ConfigError("<name>", "must be in [lo, hi] unit, got X")``
    (or ``"must be one of [...]"``) for the first value not allowed. Call it first in
    ``__post_init__``. A field annotated ``int`` (or ``tuple[int, ...]``) must hold integers,
    and every field annotated ``bool`` (declared with ``setting`` or not) true or false."""
    for f in dataclasses.fields(obj):
        if f.type is bool or str(f.type) == "bool":
            value = getattr(obj, f.name)
            ok = isinstance(value, (bool, np.bool_))
            check(ok, f.name, f"must be true or false, got {value!r}")
        spec = f.metadata.get("setting")
        if spec is not None:
            integer = str(f.type) in ("int", "tuple[int, ...]") or f.type is int
            spec.check(getattr(obj, f.name), f.name, integer)


RangeSpec = tuple  # (lo, hi) closed, or (lo, hi, "(]" | "[)" | "()" | "[]")


def check_ranges(obj: Any, ranges: Mapping[str, RangeSpec], unit: str = "") -> None:
    """:func:`check_range` on each attribute ``name`` of ``obj`` with ``ranges[name]``.

    ``ranges = {"steps": (1, 10**7), "lr": (0, 10, "(]")}``; the optional third item says which
    ends are open (``(`` / ``)``) or closed (``[`` / ``]``).
    """
    for name, spec in ranges.items():
        lo, hi = spec[0], spec[1]
        br = spec[2] if len(spec) > 2 else "[]"
        check_range(
            getattr(obj, name), name, lo, hi, lo_open=br[0] == "(", hi_open=br[1] == ")", unit=unit
        )
