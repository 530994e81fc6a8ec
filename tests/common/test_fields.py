"""The one walk over dataclass field types (common.fields) and its four users."""

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from common import codec
from common import messages as m
from common.config import to_dict
from common.fields import FieldType, Kind, field_type, fields_of
from common.recording.schema import json_schema
from services.camera.config import CameraConfig
from services.recorder.config import RecorderConfig, ReplayConfig
from services.sim.config import CameraPose, Lighting, SceneConfig, SimConfig

pytestmark = pytest.mark.unit


def unregistered(schema):
    """Like @message, without adding the test class to the global registry."""

    def wrap(cls):
        cls = dataclass(cls)
        cls.SCHEMA = schema
        return cls

    return wrap


@dataclass
class Inner:
    x: float = 0.0


@dataclass
class Every:
    b: bool = False
    i: int = 0
    f: float = 0.0
    s: str = ""
    a: np.ndarray = m.array("float64", (3,), default_factory=lambda: np.zeros(3))
    bare: np.ndarray = field(default_factory=lambda: np.zeros(1))
    n: Inner = field(default_factory=Inner)
    ls: list[str] = field(default_factory=list)
    lb: list = field(default_factory=list)
    tv: tuple[str, ...] = ()
    t3: tuple[float, float, float] = (0.0, 0.0, 0.0)
    d: dict = field(default_factory=dict)
    dt: dict[str, int] = field(default_factory=dict)
    anything: Any = None
    oi: int | None = None
    ot: tuple[float, float] | None = None
    _private: int = 0
    computed: int = field(default=0, init=False)


def test_every_known_type_is_walked():
    got = {f.name: f.type for f in fields_of(Every)}
    assert "computed" not in got  # init=False fields are not part of the wire or the flags
    assert {n: t.kind for n, t in got.items()} == {
        "b": Kind.BOOL, "i": Kind.INT, "f": Kind.FLOAT, "s": Kind.STR, "a": Kind.ARRAY, "bare": Kind.ARRAY,
        "n": Kind.NESTED, "ls": Kind.LIST, "lb": Kind.LIST, "tv": Kind.TUPLE, "t3": Kind.TUPLE, "d": Kind.DICT,
        "dt": Kind.DICT, "anything": Kind.ANY, "oi": Kind.INT, "ot": Kind.TUPLE, "_private": Kind.INT,
    }
    assert got["a"].array == codec.ArraySpec(("float64",), (3,)) and got["bare"].array is None
    assert got["n"].cls is Inner
    assert got["ls"].items == (FieldType(Kind.STR, text="str"),) and got["lb"].items[0].kind is Kind.ANY
    assert got["tv"].variadic and got["tv"].items[0].kind is Kind.STR
    assert not got["t3"].variadic and [i.kind for i in got["t3"].items] == [Kind.FLOAT] * 3
    assert got["oi"].optional and got["ot"].optional and not got["i"].optional
    assert got["b"].python_type is bool and got["ls"].python_type is None
    assert str(got["oi"]) == "int | None" and str(got["t3"]) == "tuple[float, float, float]"


def test_every_type_used_in_the_project_is_known():
    classes = [SimConfig, SceneConfig, CameraPose, Lighting, CameraConfig, RecorderConfig, ReplayConfig, m.Header,
               m.RawImage, m.CameraCalibration, *m.REGISTRY.values()]
    for cls in classes:
        assert [f.name for f in fields_of(cls)] == [f.name for f in dataclasses.fields(cls) if f.init]


@pytest.mark.parametrize("tp", [set[int], bytes, complex, int | str, int | str | None, tuple[int, ...,  str], object, typing.Literal["a"]])
def test_unknown_types_raise_naming_the_field(tp):
    with pytest.raises(TypeError, match="Odd.x has an unsupported type"):
        fields_of(dataclasses.make_dataclass("Odd", [("x", tp)]))


def test_unknown_item_types_raise_too():
    with pytest.raises(TypeError, match=r"Odd.x\[\] has an unsupported type"):
        fields_of(dataclasses.make_dataclass("Odd", [("x", list[set])]))
    with pytest.raises(TypeError, match="not a dataclass"):
        fields_of(int)
    assert field_type(tuple).variadic and field_type(tuple).items[0].kind is Kind.ANY


def test_codec_plans_reject_what_the_walker_rejects_and_tuples():
    @unregistered("veg.test.Odd")
    class Odd(m.Message):
        x: set = field(default_factory=set)

    with pytest.raises(TypeError, match="Odd.x has an unsupported type set"):
        m.encode(Odd())

    @unregistered("veg.test.WithTuple")
    class WithTuple(m.Message):
        x: tuple[float, float] = (0.0, 0.0)

    with pytest.raises(TypeError, match="use list"):
        m.encode(WithTuple())


def test_codec_roundtrips_optional_and_any_fields():
    @unregistered("veg.test.Optionals")
    class Optionals(m.Message):
        n: int | None = None
        a: np.ndarray | None = None
        anything: Any = None
        ls: list[float] = field(default_factory=list)

    msg = Optionals(n=None, a=np.arange(3.0), anything={"k": [1, "two"]}, ls=[1, 2.5])
    back = m.decode(m.encode(msg), Optionals)
    assert back.n is None and np.array_equal(back.a, msg.a) and back.anything == {"k": [1, "two"]} and back.ls == [1.0, 2.5]
    with pytest.raises(m.DecodeError, match="expected int"):
        m.decode(m.encode(Optionals(n="x")), Optionals)  # type: ignore[arg-type]


def test_json_schema_from_the_walker():
    s = json_schema(m.RGBDFrame)
    fields = s["properties"]["fields"]["properties"]
    assert fields["depth_scale"] == {"type": "number"}
    assert fields["color"]["properties"]["data"]["description"].startswith("ndarray dtype=('uint8', 'uint16', 'float32')")
    assert fields["calibration"]["properties"]["K"]["description"] == "ndarray dtype=('float64',) shape=(3, 3)"
    assert s["properties"]["header"]["properties"] == {"stamp_ns": {"type": "integer"}, "frame_id": {"type": "string"}, "seq": {"type": "integer"}}
    assert json_schema(m.GroundTruth)["properties"]["fields"]["properties"]["object_names"] == {"type": "array", "items": {"type": "string"}}
    assert json_schema(m.Episode)["properties"]["fields"]["properties"]["variation"] == {"type": "object"}

    @unregistered("veg.test.Schema")
    class Schema(m.Message):
        n: int | None = None
        t: tuple[int, str] = (0, "")
        anything: Any = None

    body = json_schema(Schema)["properties"]["fields"]["properties"]
    assert body["n"] == {"anyOf": [{"type": "integer"}, {"type": "null"}]}
    assert body["t"] == {"type": "array", "prefixItems": [{"type": "integer"}, {"type": "string"}], "minItems": 2, "maxItems": 2}
    assert body["anything"] == {}


def test_to_dict_is_json_safe():
    assert to_dict(Lighting())["direction"] == [0.4, -0.3, 1.0]
