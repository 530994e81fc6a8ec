"""Dataclass settings <-> command-line flags (common.config), on the walk of common.fields."""

import argparse
import json
from pathlib import Path
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from common.config import add_dataclass_arguments, dataclass_from_args, to_dict, to_metadata

pytestmark = pytest.mark.unit


@dataclass(frozen=True)
class Settings:
    name: str = field(default="a", metadata={"help": "the name", "choices": ("a", "b")})
    count: int = 1
    rate: float = 2.0
    fast: bool = False
    tags: tuple[str, ...] = ()
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    extra: dict = field(default_factory=dict)
    rig: str | None = None
    limit: int | None = None
    _hidden: int = 0

    def __post_init__(self) -> None:
        if self.count < 0:
            raise ValueError(f"count must be >= 0, got {self.count}")


def parser(cls=Settings, **kw) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="t", exit_on_error=False)
    add_dataclass_arguments(p, cls, **kw)
    return p


def test_every_flag_kind_parses_back():
    p = parser()
    args = p.parse_args(["--name", "b", "--count", "3", "--rate", "0.5", "--fast", "--tags", "x", "y",
                         "--offset", "1", "2", "3", "--extra", '{"k": 1}', "--rig", "demo", "--limit", "7"])
    s = dataclass_from_args(Settings, args)
    assert s == Settings("b", 3, 0.5, True, ("x", "y"), (1.0, 2.0, 3.0), {"k": 1}, "demo", 7)
    assert isinstance(s.tags, tuple) and isinstance(s.offset, tuple)
    assert dataclass_from_args(Settings, p.parse_args(["--no-fast"])).fast is False
    assert dataclass_from_args(Settings, p.parse_args([])) == Settings()  # flags not given keep the defaults
    assert "--hidden" not in p.format_help() and "the name (default: a)" in p.format_help()


def test_base_fixed_and_skip():
    p = parser(skip=("rig",))
    assert "--rig" not in p.format_help()
    base = Settings(count=5, rate=9.0)
    s = dataclass_from_args(Settings, p.parse_args(["--rate", "1"]), base=base, rig="robot")
    assert (s.count, s.rate, s.rig) == (5, 1.0, "robot")


@pytest.mark.parametrize("argv,problem", [
    (["--count", "x"], "invalid int"),
    (["--name", "c"], "invalid choice"),
    (["--offset", "1", "2"], "expected 3 arguments"),
    (["--extra", "[1]"], "expected a JSON object"),
    (["--extra", "{"], "not JSON"),
])
def test_bad_values_fail_in_the_parser(argv, problem):
    with pytest.raises(argparse.ArgumentError, match=problem):
        parser().parse_args(argv)


def test_validation_runs_when_built():
    with pytest.raises(ValueError, match="count must be >= 0"):
        dataclass_from_args(Settings, parser().parse_args(["--count", "-1"]))


@pytest.mark.parametrize("tp", [list[str], Any, np.ndarray, tuple[int, str], set[int], Settings])
def test_a_field_no_flag_can_carry_raises_instead_of_being_skipped(tp):
    @dataclass
    class Odd:
        ok: int = 0
        x: tp = None  # type: ignore[valid-type]

    with pytest.raises(TypeError, match="Odd.x"):
        parser(Odd)
    if tp != set[int]:  # a type the walk knows, skipped on purpose: fine (an unknown type raises even then)
        parser(Odd, skip=("x",))


def test_to_dict_and_metadata_are_json_safe():
    s = Settings(tags=("x",), extra={1: Path("/x")})
    d = to_dict(s)
    assert d["tags"] == ["x"] and d["extra"] == {"1": "/x"}
    md = to_metadata(s)
    assert md["name"] == "a" and json.loads(md["offset"]) == [0.0, 0.0, 0.0] and json.loads(md["rig"]) is None
