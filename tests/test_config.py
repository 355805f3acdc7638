"""Typed config building: unknown keys, wrong types and ranges name the dotted field."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from autopath_data.config import (
    apply_overrides,
    build,
    check,
    check_keys,
    check_settings,
    coerce,
    fields_from,
    fraction,
    parse_value,
    setting,
    to_dict,
)
from autopath_data.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    steps: int = 10
    lr: float = 1e-3

    def __post_init__(self) -> None:
        check(self.steps > 0, "steps", f"must be > 0, got {self.steps}")


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    inner: Inner = field(default_factory=Inner)
    chain: tuple[str, ...] = ("a",)
    flag: bool = False


def test_build_nested_and_round_trip():
    cfg = build(Outer, {"name": "y", "inner": {"steps": 3, "lr": 1}, "chain": ["b", "c"]})
    assert cfg.inner == Inner(steps=3, lr=1.0)
    assert isinstance(cfg.inner.lr, float)
    assert cfg.chain == ("b", "c")
    assert build(Outer, to_dict(cfg)) == cfg


@pytest.mark.parametrize(
    "mapping, field_name",
    [
        ({"nope": 1}, "solver.nope"),
        ({"inner": {"stepz": 1}}, "solver.inner.stepz"),
        ({"inner": {"steps": "many"}}, "solver.inner.steps"),
        ({"inner": {"steps": 1.5}}, "solver.inner.steps"),
        ({"inner": {"steps": True}}, "solver.inner.steps"),
        ({"flag": 1}, "solver.flag"),
        ({"inner": {"steps": -2}}, "solver.inner.steps"),
        ({"inner": 3}, "solver.inner"),
    ],
)
def test_bad_values_name_the_field(mapping, field_name):
    with pytest.raises(ConfigError) as e:
        build(Outer, mapping, field="solver")
    assert e.value.field == field_name
    assert str(e.value).startswith(field_name)


def test_overrides_parse_toml_literals_and_do_not_mutate():
    base = {"solver": {"neural": {"steps": 100}}}
    out = apply_overrides(base, ["solver.neural.steps=2000", "solver.chain=['fmm']", "name=paper"])
    assert out["solver"]["neural"]["steps"] == 2000
    assert out["solver"]["chain"] == ["fmm"]
    assert out["name"] == "paper"
    assert base["solver"]["neural"]["steps"] == 100
    assert parse_value("0.5") == 0.5 and parse_value("true") is True
    with pytest.raises(ConfigError):
        apply_overrides(base, ["missing-equals"])


# ------------------------------------------------------------------ bounded inputs
@pytest.mark.parametrize(
    "value, message",
    [
        (float("nan"), "must be in [1, 1_000_000_000], got nan"),
        (float("inf"), "got inf"),
        (-float("inf"), "got -inf"),
        (10**15, "got 1_000_000_000_000_000"),
        (10**400, "got a 401-digit integer"),
        (0, "got 0"),
        (True, "must be a number"),
        ("5", "must be a number"),
    ],
)
def test_check_range_refuses_non_finite_and_out_of_range(value, message):
    from autopath_data.config import check_range

    with pytest.raises(ConfigError) as e:
        check_range(value, "run.x", 1, 10**9)
    assert e.value.field == "run.x" and message in str(e.value)


def test_check_range_bounds_and_numpy_scalars():
    import numpy as np

    from autopath_data.config import check_range, check_ranges

    check_range(1, "a", 1, 2)
    check_range(np.int64(2), "a", 1, 2)
    check_range(np.float32(1.5), "a", 1, 2)
    with pytest.raises(ConfigError, match=r"a: must be in \(0, 10\] m, got 0"):
        check_range(0, "a", 0, 10, lo_open=True, unit="m")
    with pytest.raises(ConfigError, match=r"must be in \[0, 10\), got 10"):
        check_range(10, "a", 0, 10, hi_open=True)
    with pytest.raises(ConfigError, match="must be in"):
        check_range(float("inf"), "a", 0, float("inf"))  # inf refused even with inf bound

    @dataclass(frozen=True)
    class C:
        n: int = 3
        lr: float = 0.1

        def __post_init__(self) -> None:
            check_ranges(self, {"n": (1, 10), "lr": (0, 1, "(]")})

    assert build(C, {"n": 10, "lr": 1}) == C(10, 1.0)
    with pytest.raises(ConfigError) as e:
        build(C, {"lr": float("nan")}, field="solver")
    assert e.value.field == "solver.lr"
    with pytest.raises(ConfigError) as e:
        build(C, {"n": 11}, field="solver")
    assert str(e.value) == "solver.n: must be in [1, 10], got 11"


def test_float_field_given_a_huge_integer_is_a_config_error():
    with pytest.raises(ConfigError) as e:
        build(Inner, {"lr": 10**400}, field="solver")
    assert e.value.field == "solver.lr" and "out of range" in str(e.value)


def test_check_keys_and_coerce_are_builds_two_steps():
    check_keys({"name": 1, "flag": 2}, ["name", "flag", "inner"], "solver")
    with pytest.raises(ConfigError) as e:
        check_keys({"zz": 1, "aa": 2}, ["name", "flag"], "solver")
    assert str(e.value) == "solver.aa: unknown key (known: flag, name)"
    with pytest.raises(ConfigError) as e:
        build(Outer, {"nope": 1}, field="solver")
    assert str(e.value) == "solver.nope: unknown key (known: chain, flag, inner, name)"
    assert coerce(["a", "b"], tuple[str, ...], "x") == ("a", "b")
    assert coerce({"steps": 2}, Inner, "x") == Inner(steps=2)
    with pytest.raises(ConfigError, match=r"^x\[1\]: expected a string, got 3"):
        coerce(["a", 3], tuple[str, ...], "x")
    with pytest.raises(ConfigError, match="^x: expected a table, got 3"):
        coerce(3, dict[str, int], "x")


# ------------------------------------------------- settings declared with their defaults
@dataclass(frozen=True)
class Declared:
    step: float = setting(0.5, gt=0, le=1, unit="cells")
    order: int = setting(2, choices=(1, 2))
    share: float = fraction(0.25)
    vias: tuple[int, ...] = setting((5, 10), ge=1, le=100)
    gap: float | None = setting(None, ge=0, lt=10, unit="m")
    label: str = "x"

    def __post_init__(self) -> None:
        check_settings(self)


@pytest.mark.parametrize(
    ("values", "field", "message"),
    [
        ({"step": 0}, "step", "must be in (0, 1] cells, got 0"),
        ({"step": float("nan")}, "step", "must be in (0, 1] cells, got nan"),
        ({"order": 3}, "order", "must be one of [1, 2], got 3"),
        ({"share": 1.5}, "share", "must be in [0, 1], got 1.5"),
        ({"vias": (5, 0)}, "vias[1]", "must be in [1, 100], got 0"),
        ({"vias": (5, 2.5)}, "vias[1]", "must be an integer, got 2.5"),
        ({"gap": 10.0}, "gap", "must be in [0, 10) m, got 10"),
    ],
)
def test_settings_are_checked_where_declared(values, field, message):
    with pytest.raises(ConfigError) as e:
        Declared(**values)
    assert e.value.field == field and str(e.value) == f"{field}: {message}"
    with pytest.raises(ConfigError) as e:  # built from a table: the dotted prefix is added
        build(Declared, values, field="solver.x")
    assert e.value.field == f"solver.x.{field}"


def test_settings_keep_defaults_and_none():
    d = Declared(gap=None)
    assert (d.step, d.order, d.share, d.vias, d.gap) == (0.5, 2, 0.25, (5, 10), None)
    assert to_dict(Declared()) == {
        "step": 0.5,
        "order": 2,
        "share": 0.25,
        "vias": [5, 10],
        "gap": None,
        "label": "x",
    }
    with pytest.raises(TypeError, match="both a lower and an upper bound"):
        setting(1.0, ge=0)
    with pytest.raises(TypeError, match="one of ge / gt"):
        setting(1.0, ge=0, gt=0, le=1)


def test_fields_from_takes_the_same_named_attributes():
    import argparse

    ns = argparse.Namespace(steps=7, lr=0.5, other=1)
    assert fields_from(Inner, ns) == Inner(steps=7, lr=0.5)
    assert fields_from(Inner, ns, lr=0.25) == Inner(steps=7, lr=0.25)
