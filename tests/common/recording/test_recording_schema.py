"""common/recording/schema.py: the JSON Schema of each message class's wire map."""

import dataclasses
import json

import msgpack
import pytest

from common.messages import REGISTRY, encode
from common.recording.schema import json_schema
from tests.helpers.publish_frames import frame

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_every_schema_describes_the_map_its_messages_encode_to(name):
    cls = REGISTRY[name]
    s = json_schema(cls)
    wire = msgpack.unpackb(encode(cls()) if name != "veg.RGBDFrame" else encode(frame(0)))
    assert s["title"] == name and s["properties"]["schema"] == {"const": wire["schema"]} and s["properties"]["version"] == {"const": wire["version"]}
    assert set(s["properties"]) == set(wire) == {"schema", "version", "header", "fields"}
    assert set(s["properties"]["fields"]["properties"]) == set(wire["fields"]) == {f.name for f in dataclasses.fields(cls)} - {"header"}
    json.dumps(s)  # written into the file as JSON
