"""google.protobuf.Value (what BlackboardService.Evaluate returns) as plain Python."""

from __future__ import annotations

import base64

from google.protobuf import struct_pb2


def python_value(value: struct_pb2.Value, cel_type: str = "") -> object:
    """None, bool, int, float, str, bytes, list or dict; cel_type restores ints and bytes
    that JSON-like data cannot tell apart from doubles and strings."""
    kind = value.WhichOneof("kind")
    if kind is None or kind == "null_value":
        return None
    if kind == "bool_value":
        return value.bool_value
    if kind == "number_value":
        number = value.number_value
        if cel_type in ("int", "uint") and number.is_integer():
            return int(number)
        return number
    if kind == "string_value":
        text = value.string_value
        if cel_type in ("int", "uint"):
            try:
                return int(text)
            except ValueError:
                return text
        if cel_type == "bytes":
            try:
                return base64.b64decode(text, validate=True)
            except ValueError:
                return text
        return text
    if kind == "struct_value":
        return {key: python_value(item) for key, item in value.struct_value.fields.items()}
    return [python_value(item) for item in value.list_value.values]
