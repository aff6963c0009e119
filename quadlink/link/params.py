"""MAVLink parameter protocol value encoding.

PARAM_VALUE/PARAM_SET carry every value in a float32 field. PX4 encodes integer parameters
"bytewise" (the int32's bytes reinterpreted as float32; MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE),
ArduPilot casts them (C cast, float value = int value). ``bytewise`` selects which.
"""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import common as mavlink

INT_TYPES = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i",
}
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32
TYPE_NAMES = {REAL32: "REAL32", INT32: "INT32", mavlink.MAV_PARAM_TYPE_UINT8: "UINT8",
              mavlink.MAV_PARAM_TYPE_INT8: "INT8", mavlink.MAV_PARAM_TYPE_UINT16: "UINT16",
              mavlink.MAV_PARAM_TYPE_INT16: "INT16", mavlink.MAV_PARAM_TYPE_UINT32: "UINT32"}


def encode_param_value(value: float | int, param_type: int, *, bytewise: bool = True) -> float:
    """The float32 that goes on the wire for ``value`` of ``param_type``."""
    if param_type in INT_TYPES:
        iv = int(value)
        if not bytewise:
            return float(iv)
        fmt = INT_TYPES[param_type]
        raw = struct.pack(fmt, iv).ljust(4, b"\x00")
        return struct.unpack("<f", raw)[0]
    return float(value)


def decode_param_value(wire: float, param_type: int, *, bytewise: bool = True) -> float | int:
    """The parameter value a wire float32 stands for."""
    if param_type in INT_TYPES:
        if not bytewise:
            return int(wire) if math.isfinite(wire) else 0
        raw = struct.pack("<f", wire)
        fmt = INT_TYPES[param_type]
        return struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0]
    return float(wire)


def param_id_str(param_id: bytes | str) -> str:
    """A PARAM_* message's 16-char id as text (NUL padding removed)."""
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", errors="replace")
    return param_id.split("\x00", 1)[0]
