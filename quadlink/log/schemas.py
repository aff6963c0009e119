"""JSON Schemas (draft 2020-12) for every message quadlink writes to MCAP.

Sample channels use the ``json`` message encoding with a ``jsonschema`` schema generated from the
sample dataclass' type hints (``sitl.samples``, ``quadlink.samples``), so Foxglove can plot every
field. Encoding rules (``quadlink.log.writer``): numpy arrays -> JSON arrays, NaN/inf -> ``null``
(so every float is ``number|null``), ``None`` -> ``null``. The Foxglove well-known schemas
(``foxglove.Log``, ``foxglove.FrameTransform``) are spelled out by hand; decoded MAVLink messages get
one schema per message type built from pymavlink's field definitions.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any

import numpy as np

NUM = {"type": ["number", "null"]}
_PRIMS: dict[Any, dict] = {
    float: NUM,
    int: {"type": "integer"},
    bool: {"type": "boolean"},
    str: {"type": "string"},
    bytes: {"type": "array", "items": {"type": "integer"}},
}


def _type_schema(tp: Any) -> dict:
    """JSON Schema of one annotated field type."""
    if tp in _PRIMS:
        return dict(_PRIMS[tp])
    if tp is np.ndarray:
        return {"type": "array", "items": NUM}
    if tp is type(None):
        return {"type": "null"}
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (types.UnionType, typing.Union):
        subs = [_type_schema(a) for a in args]
        types_: list[str] = []
        for s in subs:
            t = s.get("type")
            for x in t if isinstance(t, list) else [t]:
                if x not in types_:
                    types_.append(x)
        merged: dict[str, Any] = {"type": types_}
        for s in subs:
            if "items" in s:
                merged["items"] = s["items"]
        return merged
    if origin in (tuple, list):
        item = _type_schema(args[0]) if args else {}
        return {"type": "array", "items": item}
    if origin is dict:
        val = _type_schema(args[1]) if len(args) == 2 else {}
        return {"type": "object", "additionalProperties": val}
    if dataclasses.is_dataclass(tp):
        return dataclass_schema(tp)
    return {}


def dataclass_schema(cls: type) -> dict:
    """JSON Schema of a sample dataclass: one property per field, all required."""
    hints = typing.get_type_hints(cls)
    props = {f.name: _type_schema(hints.get(f.name, Any)) for f in dataclasses.fields(cls)}
    doc = (cls.__doc__ or "").strip().splitlines()
    out = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": cls.__name__,
           "type": "object", "properties": props, "required": list(props)}
    if doc:
        out["description"] = doc[0]
    return out


def sample_classes() -> list[type]:
    """Every sample dataclass of the shared contract (sitl.samples + quadlink.samples)."""
    from quadlink import samples as qs

    names = ["TruthState", "EscCommand", "ImuSample", "RangeSample", "BaroSample", "MagSample", "GpsSample",
             "StateEstimate", "Setpoint", "Wrench", "MotorThrusts"]
    return [getattr(qs, n) for n in names]


# ------------------------------------------------------------------ hand-written schemas
_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0}},
         "required": ["sec", "nsec"]}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}, "required": list("xyz")}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}, "required": list("xyzw")}

FOXGLOVE_LOG = {
    "$schema": "https://json-schema.org/draft/2020-12/schema", "title": "foxglove.Log",
    "description": "A log message (levels 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL)",
    "type": "object",
    "properties": {"timestamp": _TIME, "level": {"type": "integer", "minimum": 0, "maximum": 5},
                   "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
                   "line": {"type": "integer", "minimum": 0}},
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}

FOXGLOVE_FRAME_TRANSFORM = {
    "$schema": "https://json-schema.org/draft/2020-12/schema", "title": "foxglove.FrameTransform",
    "description": "Pose of child_frame_id in parent_frame_id (ENU world, FLU body: see writer.ned_to_enu_pose)",
    "type": "object",
    "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
                   "translation": _VEC3, "rotation": _QUAT},
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}

EVENT = {
    "$schema": "https://json-schema.org/draft/2020-12/schema", "title": "quadlink.Event",
    "description": "A discrete event (arming, crash, touchdown, fault injection, link loss, ...)",
    "type": "object", "properties": {"time_s": NUM, "kind": {"type": "string"}}, "additionalProperties": True,
}

REFERENCE_ATTITUDE = {
    "$schema": "https://json-schema.org/draft/2020-12/schema", "title": "quadlink.ReferenceAttitude",
    "description": "An autopilot's (or simulator's) own attitude/height estimate imported from a log",
    "type": "object",
    "properties": {"time_s": NUM, "roll_rad": NUM, "pitch_rad": NUM, "yaw_rad": NUM, "height_m": NUM,
                   "vz_m_s": NUM, "source": {"type": "string"}},
    "required": ["time_s", "roll_rad", "pitch_rad", "yaw_rad"],
}

GENERIC_OBJECT = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "object", "type": "object"}

# MAVLink C types -> JSON Schema item types (char arrays decode to strings in pymavlink).
_MAV_INT = {"int8_t", "uint8_t", "int16_t", "uint16_t", "int32_t", "uint32_t", "int64_t", "uint64_t",
            "uint8_t_mavlink_version"}


def mavlink_schema(msg_cls: type) -> dict:
    """Schema of one decoded MAVLink message type from pymavlink's ``fieldnames``/``fieldtypes``/``array_lengths``."""
    props: dict[str, Any] = {"mavpackettype": {"type": "string"}}
    units = getattr(msg_cls, "fieldunits_by_name", {}) or {}
    for name, ftype, alen in zip(msg_cls.fieldnames, msg_cls.fieldtypes, msg_cls.array_lengths, strict=False):
        if ftype == "char":
            s: dict[str, Any] = {"type": "string"}
        else:
            item = {"type": "integer"} if ftype in _MAV_INT else NUM
            s = {"type": "array", "items": item} if alen else dict(item)
        if units.get(name):
            s["description"] = f"[{units[name]}]"
        props[name] = s
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": f"mavlink.{msg_cls.msgname}",
            "type": "object", "properties": props, "required": list(props)}
