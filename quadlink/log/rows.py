"""Columnar binary rows: fixed-size ROS 2 messages (``ros2msg`` schema, ``cdr`` encoding), numpy-vectorized.

A ``RowSchema`` is a flat message of primitives and fixed-size arrays of them (``float64``, ``bool``,
``uint32``, ``int32``, ``uint8``). The caller's row is float64 values, fields in order, arrays expanded
(``width`` = sum of counts); bools and ints are given as floats and converted on encode (bool: nonzero
-> true, NaN included; ints: rounded, non-finite -> 0, clipped to the type's range).

Wire format of one message (plain CDR = XCDR1, little endian; MCAP registry "cdr", the RTPS
SerializedPayload framing): the 4-byte encapsulation header ``00 01 00 00`` (CDR_LE, options 0), then
the fields in order, each primitive aligned to its own size (float64 to 8) counted from the first byte
AFTER the header, padding bytes zero, no trailing padding. A message is fixed-size, so n messages are
one numpy structured array (``cdr_dtype``) and encode/decode are a handful of vectorized assignments.
The schema text is the plain ``.msg`` definition (``float64[3] gyro_frd_rad_s``), named
``<package>/msg/<Type>`` as Foxglove and ``mcap_ros2`` expect; ``RowSchema.from_ros2msg`` parses it back,
so a reader needs nothing but the file.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

CDR_LE_HEADER = b"\x00\x01\x00\x00"
_HDR_U32 = 0x0100  # CDR_LE_HEADER read as a little-endian uint32
# ros2 type -> (numpy dtype, size [bytes], struct code, integer range or None)
_TYPES: dict[str, tuple[str, int, str, tuple[int, int] | None]] = {
    "float64": ("<f8", 8, "d", None),
    "bool": ("u1", 1, "?", (0, 1)),
    "uint32": ("<u4", 4, "I", (0, 2**32 - 1)),
    "int32": ("<i4", 4, "i", (-(2**31), 2**31 - 1)),
    "uint8": ("u1", 1, "B", (0, 255)),
}
ROW_TYPES = tuple(_TYPES)
_FIELD_RE = re.compile(r"^[a-z](?:[a-z0-9]|_(?!_))*$")  # ROS 2: lower case, no "__"
_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*/msg/[A-Z][A-Za-z0-9]*$")
_LINE_RE = re.compile(r"^([a-z0-9]+)(?:\[(\d+)\])?\s+([A-Za-z_][A-Za-z0-9_]*)(?:\s+(\S.*))?$")


def _packed(prefix: Sequence[tuple[str, str]], prefix_size: int) -> tuple[list[str], list[str], list[int]]:
    """(names, formats, offsets) of ``prefix`` fields packed back to back; they must take ``prefix_size`` bytes."""
    names, formats, offs = [], [], []
    o = 0
    for n, fmt in prefix:
        names.append(n)
        formats.append(fmt)
        offs.append(o)
        o += np.dtype(fmt).itemsize
    if o != prefix_size:
        raise RowSchemaError(f"prefix fields take {o} bytes, prefix_size is {prefix_size}")
    return names, formats, offs


class RowSchemaError(ValueError):
    """A row schema that cannot be built, or ros2msg text that is not a flat fixed-size message."""


class RowSchema:
    """A flat fixed-size ROS 2 message; see the module docstring for the layout.

    ``fields``: ``(field_name, ros2_type, count)``, count 1 = scalar, k > 1 = ``type[k]``.
    """

    def __init__(self, name: str, fields: Iterable[tuple[str, str, int]]) -> None:
        if not _NAME_RE.match(name):
            raise RowSchemaError(f"row schema name '{name}': use '<package>/msg/<Type>', e.g. quadlink_msgs/msg/Imu")
        self.name = name
        self.fields: tuple[tuple[str, str, int], ...] = tuple((str(f), str(t), int(c)) for f, t, c in fields)
        if not self.fields:
            raise RowSchemaError(f"{name}: a row schema needs at least one field")
        seen: set[str] = set()
        offsets: list[int] = []  # of each field, counted from the first byte after the header
        off = 0
        for f, t, c in self.fields:
            if t not in _TYPES:
                raise RowSchemaError(f"{name}.{f}: type '{t}' not in {ROW_TYPES}")
            if not _FIELD_RE.match(f) or f.endswith("_"):
                raise RowSchemaError(f"{name}: field name '{f}' is not a ROS 2 field name (a-z0-9_, lower case)")
            if f in seen:
                raise RowSchemaError(f"{name}: field '{f}' twice")
            if c < 1:
                raise RowSchemaError(f"{name}.{f}: count {c} < 1")
            seen.add(f)
            size = _TYPES[t][1]
            off += -off % size
            offsets.append(off)
            off += size * c
        self.offsets = tuple(offsets)
        self.data_size = off  # bytes after the header
        self.size = 4 + off  # one whole message
        self.width = sum(c for _f, _t, c in self.fields)
        self.cdr_dtype = self.struct_dtype()
        self._cols: list[tuple[str, str, int, int]] = []  # name, type, first column, count
        col = 0
        for f, t, c in self.fields:
            self._cols.append((f, t, col, c))
            col += c
        self._struct = struct.Struct("<" + "".join(
            ("x" * (o - (prev_end)) + f"{c}{_TYPES[t][2]}")
            for (f, t, c), o, prev_end in zip(self.fields, self.offsets, self._ends(), strict=True)))
        self._fill_plan, self._fill_dtype = self._plan()
        self._dict_of: Any = None  # decode_one's dict builder, made on first use

    def _ends(self) -> list[int]:
        ends = [0]
        for (_f, t, c), o in zip(self.fields, self.offsets, strict=True):
            ends.append(o + _TYPES[t][1] * c)
        return ends[:-1]

    def _plan(self) -> tuple[list[tuple[str, str, int, int]], np.dtype]:
        """Runs of adjacent float64 fields merged into one ``f8[k]`` field (fewer numpy calls per encode)."""
        plan: list[tuple[str, str, int, int]] = []  # fill-field name, type, first column, count
        names, formats, offs = [], [], []
        for (_f, t, col, c), o in zip(self._cols, self.offsets, strict=True):
            if t == "float64" and plan and plan[-1][1] == "float64" and offs[-1] + 8 * plan[-1][3] == 4 + o:
                name, _t, col0, c0 = plan[-1]
                plan[-1] = (name, t, col0, c0 + c)
                formats[-1] = ("<f8", (c0 + c,))
                continue
            key = f"_r{len(plan)}"
            plan.append((key, t, col, c))
            names.append(key)
            formats.append((_TYPES[t][0], (c,)) if c > 1 or t == "float64" else _TYPES[t][0])
            offs.append(4 + o)
        return plan, np.dtype({"names": ["cdr_header", *names], "formats": ["<u4", *formats],
                               "offsets": [0, *offs], "itemsize": self.size})

    # ------------------------------------------------------------- schema text
    def ros2msg(self) -> str:
        """The ``.msg`` text (MCAP schema encoding ``ros2msg``)."""
        return "".join(f"{t}{f'[{c}]' if c > 1 else ''} {f}\n" for f, t, c in self.fields)

    @classmethod
    def from_ros2msg(cls, name: str, text: str | bytes) -> RowSchema:
        """Parse ``.msg`` text back (comments, blank lines and default values allowed; constants,
        strings, nested types and variable-length arrays are not flat rows: RowSchemaError)."""
        if isinstance(text, bytes):
            text = text.decode("utf-8")
        fields = []
        for raw in text.splitlines():
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            if line.startswith("=="):
                raise RowSchemaError(f"{name}: nested message definitions are not a flat row schema")
            m = _LINE_RE.match(line)
            if m is None or "=" in line:
                raise RowSchemaError(f"{name}: line '{raw.strip()}' is not '<type>[<n>] <field>'")
            t, n, f, _default = m.groups()
            if t not in _TYPES:
                raise RowSchemaError(f"{name}: type '{t}' of field '{f}' not in {ROW_TYPES}")
            fields.append((f, t, int(n) if n else 1))
        return cls(name, fields)

    def struct_dtype(self, prefix: Sequence[tuple[str, str]] = (), prefix_size: int = 0) -> np.dtype:
        """Structured dtype of one message (``cdr_header`` + the fields at their CDR offsets), after
        ``prefix`` packed fields of ``prefix_size`` bytes (the writer puts the MCAP record header there)."""
        names, formats, offs = _packed(prefix, prefix_size)
        names.append("cdr_header")
        formats.append("<u4")
        offs.append(prefix_size)
        for (f, t, c), fo in zip(self.fields, self.offsets, strict=True):
            names.append(f)
            formats.append((_TYPES[t][0], (c,)) if c > 1 else _TYPES[t][0])
            offs.append(prefix_size + 4 + fo)
        return np.dtype({"names": names, "formats": formats, "offsets": offs, "itemsize": prefix_size + self.size})

    def fill_dtype(self, prefix: Sequence[tuple[str, str]] = (), prefix_size: int = 0) -> np.dtype:
        """Like ``struct_dtype`` with adjacent float64 fields merged (what ``fill`` writes into)."""
        names = list(self._fill_dtype.names)
        fields = self._fill_dtype.fields
        pn, pf, po = _packed(prefix, prefix_size)
        return np.dtype({"names": pn + names, "formats": pf + [fields[n][0] for n in names],
                         "offsets": po + [prefix_size + fields[n][1] for n in names],
                         "itemsize": prefix_size + self.size})

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RowSchema) and (self.name, self.fields) == (other.name, other.fields)

    def __hash__(self) -> int:
        return hash((self.name, self.fields))

    def __repr__(self) -> str:
        return f"RowSchema({self.name!r}, {list(self.fields)!r})"

    # ------------------------------------------------------------- encode / decode
    def fill(self, out: np.ndarray, values: np.ndarray, header: bool = True) -> None:
        """Write rows ``values`` (n, width) float64 into ``out``, an array of ``fill_dtype(...)`` (n,);
        sets the encapsulation header unless ``header`` is False. Padding is left as it is (zeros)."""
        if header:
            out["cdr_header"] = _HDR_U32
        for key, t, col, c in self._fill_plan:
            v = values[:, col:col + c]
            if t == "float64":
                out[key] = v
                continue
            if t == "bool":
                conv = v != 0.0
            else:
                lo, hi = _TYPES[t][3]  # type: ignore[misc]
                conv = np.clip(np.rint(np.where(np.isfinite(v), v, 0.0)), lo, hi)
            out[key] = conv if c > 1 else conv[:, 0]

    def check(self, values: Any, what: str = "") -> np.ndarray:
        """``values`` as a (n, width) float64 array, or ValueError naming the widths."""
        v = np.asarray(values, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != self.width:
            raise ValueError(f"{what or self.name}: rows of shape {v.shape}, schema {self.name} is (n, {self.width})")
        return v

    def encode(self, values: Any) -> bytes:
        """n messages (each ``size`` bytes, concatenated) of rows ``values`` (n, width)."""
        v = self.check(values)
        out = np.zeros(len(v), self._fill_dtype)
        self.fill(out, v)
        return out.tobytes()

    def decode(self, buf: bytes | memoryview | np.ndarray, n: int | None = None) -> dict[str, np.ndarray]:
        """Columns of ``n`` concatenated messages (all of ``buf`` when None): scalars (n,), arrays (n, k);
        bool fields as bool, ints as their integer type, float64 as float64."""
        arr = np.frombuffer(buf, dtype=self.cdr_dtype, count=-1 if n is None else n)
        return self.columns(arr)

    def columns(self, arr: np.ndarray) -> dict[str, np.ndarray]:
        """Columns of a structured array whose dtype has this schema's fields (``struct_dtype``)."""
        if len(arr) and not np.all(arr["cdr_header"] == _HDR_U32):
            bad = np.asarray(arr["cdr_header"])[arr["cdr_header"] != _HDR_U32][0]
            raise RowSchemaError(f"{self.name}: encapsulation header {int(bad).to_bytes(4, 'little').hex(' ')}, "
                                 f"only CDR little endian (00 01 00 00) is supported")
        out: dict[str, np.ndarray] = {}
        for f, t, _c in self.fields:
            col = arr[f]
            out[f] = col != 0 if t == "bool" else np.array(col, dtype=np.dtype(_TYPES[t][0]).newbyteorder("="))
        return out

    def decode_one(self, data: bytes | memoryview) -> dict[str, Any]:
        """One message as a dict of Python scalars (float/bool/int) and lists (arrays); trailing
        padding (up to 3 bytes some writers add for RTPS alignment) is ignored."""
        if len(data) < self.size or len(data) > self.size + 3:
            raise RowSchemaError(f"{self.name}: message of {len(data)} bytes, schema says {self.size}")
        if bytes(data[:4]) != CDR_LE_HEADER:
            raise RowSchemaError(f"{self.name}: encapsulation header {bytes(data[:4]).hex(' ')}, "
                                 f"only CDR little endian (00 01 00 00) is supported")
        build = self._dict_of
        if build is None:
            build = self._dict_of = self._dict_builder()
        return build(self._struct.unpack_from(data, 4))

    def _dict_builder(self) -> Any:
        """``values tuple -> dict`` for ``decode_one``: one generated expression (field names are checked
        identifiers, see ``_FIELD_RE``), scalars as they are, arrays as lists."""
        items, i = [], 0
        for f, _t, c in self.fields:
            items.append(f"{f!r}: v[{i}]" if c == 1 else f"{f!r}: list(v[{i}:{i + c}])")
            i += c
        return eval(f"lambda v: {{{', '.join(items)}}}")  # noqa: S307 - generated from validated field names

    def to_rows(self, columns: dict[str, np.ndarray]) -> np.ndarray:
        """Inverse of ``decode``: (n, width) float64 rows of a column dict."""
        n = len(next(iter(columns.values())))
        out = np.empty((n, self.width))
        for f, _t, col, c in self._cols:
            out[:, col:col + c] = np.asarray(columns[f], dtype=float).reshape(n, c)
        return out

    def column_slices(self) -> dict[str, slice]:
        """Field name -> its columns in the flat row."""
        return {f: slice(col, col + c) for f, _t, col, c in self._cols}
