"""Read quadlink (or any JSON/raw) MCAP files: a linear record scanner with clear errors.

``read_log(path, topics=None)`` yields ``(topic, log_time_s, dict)`` in FILE order (the order the
single-threaded writer produced, which replay needs); JSON messages decode to dicts (``null`` stays
``None``), raw channels (``mavlink`` encoding, or any non-JSON encoding) yield ``{"raw": bytes}``.
``load_topic`` returns a list of dicts, ``load_arrays`` a dict of numpy arrays (``None`` -> NaN).

The scanner validates magic, record lengths and chunk CRCs. A file that ends early (a killed run)
raises ``LogTruncatedError`` after everything before the damage has been yielded, unless
``allow_truncated=True``; ``quadlink log recover`` rewrites such a file into a valid one.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadlink.log.writer import MAGIC

try:
    import orjson

    _loads = orjson.loads
except ImportError:  # pragma: no cover
    _loads = json.loads
try:
    import lz4.frame as _lz4
except ImportError:  # pragma: no cover
    _lz4 = None
try:
    import zstandard as _zstd
except ImportError:  # pragma: no cover
    _zstd = None

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x09, 0x0C, 0x0F
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HDR = struct.Struct("<QQQI")


class LogError(ValueError):
    """A log file that cannot be read (path, what is wrong)."""


class LogTruncatedError(LogError):
    """The file ends (or is corrupt) before its footer; ``good_offset`` is where the damage starts."""

    def __init__(self, msg: str, good_offset: int, messages_ok: int) -> None:
        super().__init__(msg)
        self.good_offset = good_offset
        self.messages_ok = messages_ok


@dataclass
class SchemaInfo:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class ChannelInfo:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass
class LogContents:
    """What a scan found besides the messages."""

    schemas: dict[int, SchemaInfo] = field(default_factory=dict)
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    attachment_types: dict[str, str] = field(default_factory=dict)
    complete: bool = False
    library: str = ""
    profile: str = ""


def _str(buf: memoryview, off: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    return bytes(buf[off:off + n]).decode("utf-8", "replace"), off + n


def _map(buf: memoryview, off: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    end = off + n
    out = {}
    while off < end:
        k, off = _str(buf, off)
        v, off = _str(buf, off)
        out[k] = v
    return out, end


def _decompress(comp: str, data: bytes, size: int) -> bytes:
    if comp == "":
        return data
    if comp == "lz4":
        if _lz4 is None:
            raise LogError("chunk compressed with lz4 but the lz4 package is not installed")
        return _lz4.decompress(data)
    if comp == "zstd":
        if _zstd is None:
            raise LogError("chunk compressed with zstd but the zstandard package is not installed")
        return _zstd.ZstdDecompressor().decompress(data, max_output_size=size)
    raise LogError(f"unknown chunk compression '{comp}'")


class McapScanner:
    """Linear scan of an MCAP file: ``messages()`` yields ``(channel_id, log_time_ns, data)``.

    Schema/channel/metadata/attachment records fill ``contents`` as they are met (in or out of chunks).
    """

    def __init__(self, path: str | Path, *, validate_crc: bool = True) -> None:
        self.path = Path(path)
        try:
            self._data = self.path.read_bytes()
        except FileNotFoundError:
            raise LogError(f"{self.path}: no such file") from None
        except IsADirectoryError:
            raise LogError(f"{self.path}: is a directory, not an MCAP file") from None
        except OSError as exc:
            raise LogError(f"{self.path}: cannot read: {exc.strerror}") from None
        if not self._data.startswith(MAGIC):
            raise LogError(f"{self.path}: not an MCAP file (bad magic)")
        self.validate_crc = validate_crc
        self.contents = LogContents()
        self.messages_ok = 0
        self.good_offset = len(MAGIC)

    def _record(self, op: int, body: memoryview, in_chunk: bool) -> Iterator[tuple[int, int, bytes]]:
        c = self.contents
        if op == OP_MESSAGE:
            cid, _seq, t, _pt = _MSG.unpack_from(body, 0)
            yield cid, t, bytes(body[22:])
        elif op == OP_SCHEMA:
            (sid,) = _U16.unpack_from(body, 0)
            name, off = _str(body, 2)
            enc, off = _str(body, off)
            (n,) = _U32.unpack_from(body, off)
            c.schemas[sid] = SchemaInfo(sid, name, enc, bytes(body[off + 4:off + 4 + n]))
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, off = _str(body, 4)
            enc, off = _str(body, off)
            meta, off = _map(body, off)
            c.channels[cid] = ChannelInfo(cid, sid, topic, enc, meta)
        elif op == OP_CHUNK and not in_chunk:
            t0, t1, usize, ucrc = _CHUNK_HDR.unpack_from(body, 0)
            comp, off = _str(body, 28)
            (n,) = _U64.unpack_from(body, off)
            off += 8
            if off + n > len(body):
                raise LogError("chunk record shorter than its records field")
            raw = _decompress(comp, bytes(body[off:off + n]), usize)
            if len(raw) != usize:
                raise LogError(f"chunk decompressed to {len(raw)} bytes, header says {usize}")
            if self.validate_crc and ucrc and zlib.crc32(raw) != ucrc:
                raise LogError("chunk CRC mismatch")
            mv = memoryview(raw)
            pos = 0
            items = []
            while pos < len(raw):
                if pos + 9 > len(raw):
                    raise LogError("truncated record inside a chunk")
                op2, ln = _REC.unpack_from(mv, pos)
                if pos + 9 + ln > len(raw):
                    raise LogError("record inside a chunk overruns the chunk")
                items.extend(self._record(op2, mv[pos + 9:pos + 9 + ln], True))
                pos += 9 + ln
            yield from items  # a chunk is all-or-nothing
        elif op == OP_METADATA:
            name, off = _str(body, 0)
            meta, _ = _map(body, off)
            c.metadata[name] = meta
        elif op == OP_ATTACHMENT:
            _lt, _ct = struct.unpack_from("<QQ", body, 0)
            name, off = _str(body, 16)
            mt, off = _str(body, off)
            (n,) = _U64.unpack_from(body, off)
            c.attachments[name] = bytes(body[off + 8:off + 8 + n])
            c.attachment_types[name] = mt
        elif op == OP_HEADER:
            c.profile, off = _str(body, 0)
            c.library, _ = _str(body, off)

    def messages(self) -> Iterator[tuple[int, int, bytes]]:
        """Every message of the data section in file order; raises LogTruncatedError at damage."""
        data = self._data
        mv = memoryview(data)
        pos = len(MAGIC)
        end = len(data)
        while True:
            if pos + 9 > end:
                raise LogTruncatedError(
                    f"{self.path}: truncated at byte {pos} of {end} (no footer: the run was killed?); "
                    f"{self.messages_ok} messages readable; run 'quadlink log recover {self.path}'",
                    self.good_offset, self.messages_ok)
            op, ln = _REC.unpack_from(mv, pos)
            if op == OP_DATA_END or op == OP_FOOTER:
                self.contents.complete = self._check_tail()
                return
            if pos + 9 + ln > end:
                raise LogTruncatedError(
                    f"{self.path}: record at byte {pos} (opcode 0x{op:02x}) is cut off; "
                    f"{self.messages_ok} messages readable; run 'quadlink log recover {self.path}'",
                    self.good_offset, self.messages_ok)
            try:
                items = list(self._record(op, mv[pos + 9:pos + 9 + ln], False))
            except (LogError, struct.error, RuntimeError, UnicodeDecodeError) as exc:
                raise LogTruncatedError(
                    f"{self.path}: corrupt record at byte {pos} (opcode 0x{op:02x}): {exc}; "
                    f"{self.messages_ok} messages readable; run 'quadlink log recover {self.path}'",
                    self.good_offset, self.messages_ok) from None
            pos += 9 + ln
            self.good_offset = pos
            self.messages_ok += len(items)
            yield from items

    def _check_tail(self) -> bool:
        return self._data.endswith(MAGIC) and len(self._data) >= 2 * len(MAGIC) + 29


def decode_message(ch: ChannelInfo, data: bytes) -> dict:
    """JSON channels -> dict; anything else -> ``{"raw": bytes}``."""
    if ch.message_encoding == "json":
        try:
            return _loads(data)
        except ValueError as exc:
            raise LogError(f"message on {ch.topic} is not valid JSON: {exc}") from None
    return {"raw": data}


def read_log(path: str | Path, topics: list[str] | set[str] | None = None, *,
             allow_truncated: bool = False, contents: LogContents | None = None) -> Iterator[tuple[str, float, dict]]:
    """``(topic, log_time_s, message dict)`` for every message (of ``topics``) in file order.

    A topic ending in ``/*`` matches a prefix (``/sensors/*``). ``contents`` (optional) is filled with
    the schemas, channels, metadata and attachments found.
    """
    sc = McapScanner(path)
    if contents is not None:
        sc.contents = contents
    want = set(topics) if topics is not None else None
    prefixes = tuple(t[:-1] for t in want if t.endswith("/*")) if want else ()
    keep: dict[int, bool] = {}
    chans = sc.contents.channels
    try:
        for cid, t, data in sc.messages():
            ok = keep.get(cid)
            ch = chans.get(cid)
            if ch is None:
                raise LogError(f"{sc.path}: message on unknown channel id {cid}")
            if ok is None:
                ok = want is None or ch.topic in want or (bool(prefixes) and ch.topic.startswith(prefixes))
                keep[cid] = ok
            if ok:
                yield ch.topic, t * 1e-9, decode_message(ch, data)
    except LogTruncatedError:
        if not allow_truncated:
            raise


def read_contents(path: str | Path, *, allow_truncated: bool = True) -> tuple[LogContents, dict[str, int]]:
    """Schemas/channels/metadata/attachments and the message count per topic."""
    sc = McapScanner(path)
    counts: dict[str, int] = {}
    try:
        for cid, _t, _d in sc.messages():
            topic = sc.contents.channels[cid].topic if cid in sc.contents.channels else f"<channel {cid}>"
            counts[topic] = counts.get(topic, 0) + 1
    except LogTruncatedError:
        if not allow_truncated:
            raise
    return sc.contents, counts


def log_metadata(path: str | Path) -> dict[str, Any]:
    """The ``quadlink`` metadata record, JSON values decoded where they parse."""
    contents, _ = read_contents(path)
    raw = contents.metadata.get("quadlink", {})
    out: dict[str, Any] = {}
    for k, v in raw.items():
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def load_topic(path: str | Path, topic: str, **kw: Any) -> list[dict]:
    """All messages of one topic (each with ``log_time_s`` added)."""
    out = []
    for _tp, t, msg in read_log(path, [topic], **kw):
        msg["log_time_s"] = t
        out.append(msg)
    return out


def load_arrays(path: str | Path, topic: str, **kw: Any) -> dict[str, np.ndarray]:
    """One topic as column arrays: numeric fields -> float arrays (None -> NaN), vectors -> (N, k)."""
    msgs = load_topic(path, topic, **kw)
    if not msgs:
        return {}
    out: dict[str, np.ndarray] = {}
    for key in msgs[0]:
        col = [m.get(key) for m in msgs]
        first = next((v for v in col if v is not None), None)
        if isinstance(first, bool) or isinstance(first, (int, float)) or first is None:
            out[key] = np.array([np.nan if v is None else v for v in col], dtype=float)
        elif isinstance(first, list) and all(isinstance(x, (int, float)) or x is None for x in first):
            k = len(first)
            rows = [([np.nan] * k if v is None else [np.nan if x is None else x for x in v]) for v in col]
            if all(len(r) == k for r in rows):
                out[key] = np.array(rows, dtype=float)
    return out
