"""Typed config building: unknown keys, wrong types and ranges name the dotted field."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from autopath_data.config import apply_overrides, build, check, parse_value, to_dict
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
