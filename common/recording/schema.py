"""The JSON Schema a recording's channel carries for its message class (``jsonschema``
schema records, one per message schema)."""

from __future__ import annotations

from typing import Any

from common.fields import FieldType, Kind, fields_of


def json_schema(cls: type) -> dict[str, Any]:
    """A JSON Schema of the msgpack map a message class encodes to (field types from common.fields)."""

    def of(ft: FieldType) -> dict[str, Any]:
        k = ft.kind
        if k is Kind.ARRAY:
            spec = ft.array
            out: dict[str, Any] = {
                "type": "object",
                "description": f"ndarray dtype={spec.dtypes if spec else 'any'} shape={spec.shape if spec else 'any'}",
                "properties": {"dtype": {"type": "string"}, "shape": {"type": "array", "items": {"type": "integer"}}, "data": {"type": "string", "contentEncoding": "binary"}},
            }
        elif k is Kind.NESTED:
            out = {"type": "object", "properties": {x.name: of(x.type) for x in fields_of(ft.cls)}}  # type: ignore[arg-type]
        elif k is Kind.LIST:
            out = {"type": "array", "items": of(ft.items[0])}
        elif k is Kind.TUPLE:
            out = {"type": "array", "items": of(ft.items[0])} if ft.variadic else {"type": "array", "prefixItems": [of(i) for i in ft.items], "minItems": len(ft.items), "maxItems": len(ft.items)}
        elif k is Kind.ANY:
            out = {}
        else:
            out = {"type": {Kind.BOOL: "boolean", Kind.INT: "integer", Kind.FLOAT: "number", Kind.STR: "string", Kind.DICT: "object"}[k]}
        return {"anyOf": [out, {"type": "null"}]} if ft.optional else out

    walked = {x.name: x.type for x in fields_of(cls)}
    body = {name: of(ft) for name, ft in walked.items() if name != "header"}
    return {
        "title": cls.SCHEMA,
        "type": "object",
        "properties": {
            "schema": {"const": cls.SCHEMA},
            "version": {"const": cls.VERSION},
            "header": of(walked["header"]),
            "fields": {"type": "object", "properties": body},
        },
    }
