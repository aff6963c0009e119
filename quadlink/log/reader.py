"""Read quadlink (or any JSON/raw) MCAP files: a linear record scanner with clear errors.

``read_log(path, topics=None)`` yields ``(topic, log_time_s, dict)`` in FILE order (the order the
single-threaded writer produced, which replay needs); JSON messages decode to dicts (``null`` stays
``None``), raw channels (``mavlink`` encoding, or any non-JSON encoding) yield ``{"raw": bytes}``.
``load_topic`` returns a list of dicts, ``load_arrays`` a dict of numpy arrays (``None`` -> NaN).
Row channels (``cdr`` messages with a flat ``ros2msg`` schema, ``quadlink.log.rows``) decode to the
same dict shape (scalars as float/bool/int, arrays as lists; NaN stays NaN); ``load_rows`` /
``load_rows_many`` read whole row channels as columns with one ``np.frombuffer`` per chunk.
``read_log(..., order="call")`` sorts by the MCAP sequence, which quadlink's writer takes from one
counter over all channels at call time (rows are written in blocks, later than the JSON logged after
them; the sequence restores the call order).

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

from quadlink.log.rows import RowSchema, RowSchemaError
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
OP_MESSAGE_INDEX, OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x07, 0x09, 0x0C, 0x0F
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
    rows: RowSchema | None = None  # a cdr channel with a flat ros2msg schema (quadlink.log.rows)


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
            cid, seq, t, _pt = _MSG.unpack_from(body, 0)
            yield cid, t, bytes(body[22:]), seq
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
            c.channels[cid] = ChannelInfo(cid, sid, topic, enc, meta, _row_schema(c.schemas.get(sid), enc))
        elif op == OP_CHUNK and not in_chunk:
            raw = self._chunk_data(body)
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

    def _chunk_data(self, body: memoryview) -> bytes:
        """The decompressed, CRC-checked records of a Chunk record's body."""
        _t0, _t1, usize, ucrc = _CHUNK_HDR.unpack_from(body, 0)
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
        return raw

    def messages(self, with_sequence: bool = False) -> Iterator[tuple]:
        """Every message of the data section in file order, ``(channel_id, log_time_ns, data)`` (plus the
        MCAP ``sequence`` with ``with_sequence``); raises LogTruncatedError at damage."""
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
            if with_sequence:
                yield from items
            else:
                for m in items:
                    yield m[:3]

    def _check_tail(self) -> bool:
        return self._data.endswith(MAGIC) and len(self._data) >= 2 * len(MAGIC) + 29


_ROW_SCHEMAS: dict[tuple[str, bytes], RowSchema | None] = {}


def _row_schema(schema: SchemaInfo | None, message_encoding: str) -> RowSchema | None:
    """The RowSchema of a ``cdr`` channel whose ``ros2msg`` schema is a flat fixed-size message, else None."""
    if schema is None or message_encoding != "cdr" or schema.encoding != "ros2msg":
        return None
    key = (schema.name, schema.data)
    if key not in _ROW_SCHEMAS:
        try:
            _ROW_SCHEMAS[key] = RowSchema.from_ros2msg(schema.name, schema.data)
        except (RowSchemaError, UnicodeDecodeError):
            _ROW_SCHEMAS[key] = None  # a ROS 2 message that is not a flat row: left raw
    return _ROW_SCHEMAS[key]


_ESTIMATE_ROW_TYPE = "quadlink_msgs/msg/EstimateRow"  # quadlink.log.sample_rows.ESTIMATE_ROW_TYPE
_RANGE_ROW_TYPE = "quadlink_msgs/msg/RangeSample"  # quadlink.log.sample_rows.RANGE_ROW_TYPE


def decode_message(ch: ChannelInfo, data: bytes) -> dict:
    """JSON channels -> dict; row channels (cdr + flat ros2msg) -> dict of Python scalars and lists;
    anything else -> ``{"raw": bytes}``."""
    if ch.message_encoding == "json":
        try:
            return _loads(data)
        except ValueError as exc:
            raise LogError(f"message on {ch.topic} is not valid JSON: {exc}") from None
    if ch.rows is not None:
        try:
            d = ch.rows.decode_one(data)
        except RowSchemaError as exc:
            raise LogError(f"message on {ch.topic}: {exc}") from None
        if ch.rows.name == _ESTIMATE_ROW_TYPE:  # the closed loop's estimate row: as its JSON StateEstimate
            from quadlink.log.sample_rows import estimate_dict_from_row

            try:
                return estimate_dict_from_row(d)
            except (KeyError, ValueError) as exc:
                raise LogError(f"message on {ch.topic}: not an estimate row: {exc}") from None
        if ch.rows.name == _RANGE_ROW_TYPE and "status_code" in d:  # the status as its name, as in JSON
            from quadlink.log.sample_rows import range_dict_from_row

            return range_dict_from_row(d)
        return d
    return {"raw": data}


def read_log(path: str | Path, topics: list[str] | set[str] | None = None, *,
             allow_truncated: bool = False, contents: LogContents | None = None,
             order: str = "file") -> Iterator[tuple[str, float, dict]]:
    """``(topic, log_time_s, message dict)`` for every message (of ``topics``).

    ``order``: "file" (as written), "call" (stable sort by the MCAP sequence: the order the writer's caller
    logged in, rows included; reads the whole selection first) or "auto" ("call" for a file with row
    channels, else "file": what replay uses). A topic
    ending in ``/*`` matches a prefix (``/sensors/*``). ``contents`` (optional) is filled with the
    schemas, channels, metadata and attachments found.
    """
    if order not in ("file", "call", "auto"):
        raise ValueError(f"order '{order}': use 'file', 'call' or 'auto'")
    if order != "file":
        if contents is None:
            contents = LogContents()
        items = list(_read_log(path, topics, allow_truncated, contents))
        # "auto": the call order when the file has row channels (written in blocks, after messages logged
        # later); else the file order, which is the call order of a writer without them (and older files
        # numbered their sequences per channel, so sorting them would not restore anything)
        if order == "call" or any(ch.message_encoding == "cdr" for ch in contents.channels.values()):
            items.sort(key=lambda m: m[3])  # list.sort is stable
        for tp, t, msg, _seq in items:
            yield tp, t, msg
        return
    for tp, t, msg, _seq in _read_log(path, topics, allow_truncated, contents):
        yield tp, t, msg


def _read_log(path: str | Path, topics: list[str] | set[str] | None, allow_truncated: bool,
              contents: LogContents | None) -> Iterator[tuple[str, float, dict, int]]:
    sc = McapScanner(path)
    if contents is not None:
        sc.contents = contents
    want = set(topics) if topics is not None else None
    prefixes = tuple(t[:-1] for t in want if t.endswith("/*")) if want else ()
    keep: dict[int, bool] = {}
    chans = sc.contents.channels
    try:
        for cid, t, data, seq in sc.messages(with_sequence=True):
            ok = keep.get(cid)
            ch = chans.get(cid)
            if ch is None:
                raise LogError(f"{sc.path}: message on unknown channel id {cid}")
            if ok is None:
                ok = want is None or ch.topic in want or (bool(prefixes) and ch.topic.startswith(prefixes))
                keep[cid] = ok
                if ch.rows is None and ch.message_encoding == "cdr":  # schema record came after the channel
                    ch.rows = _row_schema(sc.contents.schemas.get(ch.schema_id), ch.message_encoding)
            if ok:
                yield ch.topic, t * 1e-9, decode_message(ch, data), seq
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


# ------------------------------------------------------------------ row channels, bulk
@dataclass
class RowTable:
    """One row channel read in bulk: log times [s], columns (``RowSchema.decode`` shapes/dtypes) and
    each message's MCAP sequence (call order across topics of a quadlink log), all in file order."""

    log_time_s: np.ndarray
    columns: dict[str, np.ndarray]
    sequence: np.ndarray
    schema: RowSchema


_REC_HDR_DTYPE = [("opcode", "u1"), ("length", "<u8"), ("channel_id", "<u2"), ("sequence", "<u4"),
                  ("log_time", "<u8"), ("publish_time", "<u8")]


def _gather(raw: np.ndarray, offsets: np.ndarray, rs: int) -> np.ndarray:
    """Records of ``rs`` bytes at ``offsets`` of ``raw`` (uint8) as one (n, rs) uint8 array."""
    if len(offsets) and offsets[-1] - offsets[0] == rs * (len(offsets) - 1) and np.all(np.diff(offsets) == rs):
        o = int(offsets[0])
        return raw[o:o + rs * len(offsets)].reshape(-1, rs)  # one contiguous run (a row block)
    return raw[offsets[:, None] + np.arange(rs)]


def load_rows_many(path: str | Path, topics: list[str] | tuple[str, ...], *,
                   allow_truncated: bool = False, contents: LogContents | None = None) -> dict[str, RowTable]:
    """Several row channels of one file in one pass: ``{topic: RowTable}`` (topics absent from the file
    are absent from the result; a topic that is not a row channel raises LogError).

    Per chunk, a topic's messages are located with the MessageIndex records that follow the chunk
    (quadlink writes them, so do most writers) and gathered as one ``(n, record size)`` byte array
    viewed through the schema's structured dtype; a chunk without index records is scanned record by
    record (headers only). A truncated file raises LogTruncatedError unless ``allow_truncated``.
    ``contents`` (optional) is filled with the schemas, channels, metadata and attachments found.
    """
    sc = McapScanner(path)
    if contents is not None:
        sc.contents = contents
    data = sc._data
    mv = memoryview(data)
    want = set(topics)
    chans = sc.contents.channels
    pieces: dict[int, list[np.ndarray]] = {}
    sizes: dict[int, int] = {}
    pending: np.ndarray | None = None  # decompressed records of the last chunk
    indexed = False
    pos, end = len(MAGIC), len(data)

    def wanted(cid: int) -> RowSchema | None:
        ch = chans.get(cid)
        if ch is None or ch.topic not in want:
            return None
        if ch.rows is None:
            ch.rows = _row_schema(sc.contents.schemas.get(ch.schema_id), ch.message_encoding)
            if ch.rows is None:
                raise LogError(f"{sc.path}: {ch.topic} is not a row channel (encoding {ch.message_encoding})")
        return ch.rows

    def take(raw: np.ndarray, cid: int, offsets: np.ndarray) -> None:
        rs_first = 9 + int(raw[offsets[0] + 1:offsets[0] + 9].view("<u8")[0])
        rs = sizes.setdefault(cid, rs_first)
        recs = _gather(raw, offsets, rs)
        hdr = recs[:, :31].copy().view(np.dtype(_REC_HDR_DTYPE))[:, 0]
        if rs_first != rs or np.any(hdr["opcode"] != OP_MESSAGE) or np.any(hdr["channel_id"] != cid) \
                or np.any(hdr["length"] != rs - 9):
            raise LogError(f"{sc.path}: {chans[cid].topic}: messages of differing sizes or a bad message index")
        pieces.setdefault(cid, []).append(recs)

    def scan(raw: np.ndarray) -> None:
        found: dict[int, list[int]] = {}
        rb = raw.tobytes()
        p, n = 0, len(rb)
        while p + 9 <= n:
            op, ln = _REC.unpack_from(rb, p)
            if op == OP_MESSAGE:
                (cid,) = _U16.unpack_from(rb, p + 9)
                if wanted(cid) is not None:
                    found.setdefault(cid, []).append(p)
            elif op in (OP_SCHEMA, OP_CHANNEL):
                list(sc._record(op, memoryview(rb)[p + 9:p + 9 + ln], True))
            p += 9 + ln
        for cid, offs in found.items():
            take(raw, cid, np.asarray(offs, dtype=np.int64))

    def finish_chunk() -> None:
        nonlocal pending
        if pending is not None and not indexed:
            scan(pending)
        pending = None

    try:
        while True:
            if pos + 9 > end:
                raise LogTruncatedError(f"{sc.path}: truncated at byte {pos} of {end} (no footer)", pos, 0)
            op, ln = _REC.unpack_from(mv, pos)
            if op in (OP_DATA_END, OP_FOOTER):
                finish_chunk()
                break
            if pos + 9 + ln > end:
                raise LogTruncatedError(f"{sc.path}: record at byte {pos} (opcode 0x{op:02x}) is cut off", pos, 0)
            body = mv[pos + 9:pos + 9 + ln]
            if op == OP_MESSAGE_INDEX:
                if pending is not None:
                    indexed = True
                    (cid,) = _U16.unpack_from(body, 0)
                    if wanted(cid) is not None:
                        (n,) = _U32.unpack_from(body, 2)
                        pairs = np.frombuffer(body, dtype="<u8", count=n // 8, offset=6).reshape(-1, 2)
                        if len(pairs):
                            take(pending, cid, np.sort(pairs[:, 1]).astype(np.int64))
            else:
                finish_chunk()
                if op == OP_CHUNK:
                    try:
                        pending = np.frombuffer(sc._chunk_data(body), dtype=np.uint8)
                    except (LogError, RuntimeError) as exc:
                        raise LogTruncatedError(f"{sc.path}: corrupt chunk at byte {pos}: {exc}", pos, 0) from None
                    indexed = False
                elif op == OP_MESSAGE:
                    (cid,) = _U16.unpack_from(body, 0)
                    if wanted(cid) is not None:
                        take(np.frombuffer(data, np.uint8, count=9 + ln, offset=pos), cid, np.zeros(1, np.int64))
                else:
                    list(sc._record(op, body, False))
            pos += 9 + ln
    except LogTruncatedError:
        if not allow_truncated:
            raise
        finish_chunk()  # a chunk that was read whole is good even if its index records are cut off
    out: dict[str, RowTable] = {}
    for cid, ps in pieces.items():
        ch = chans[cid]
        rs_ = ch.rows
        assert rs_ is not None
        recs = np.concatenate(ps) if len(ps) > 1 else ps[0]
        arr = np.ascontiguousarray(recs).reshape(-1).view(rs_.struct_dtype(_REC_HDR_DTYPE, 31))
        if sizes[cid] != rs_.size + 31:
            raise LogError(f"{sc.path}: {ch.topic}: messages of {sizes[cid] - 31} bytes, schema says {rs_.size}")
        try:
            cols = rs_.columns(arr)
        except RowSchemaError as exc:
            raise LogError(f"{sc.path}: {ch.topic}: {exc}") from None
        out[ch.topic] = RowTable(arr["log_time"] * 1e-9, cols, arr["sequence"].astype(np.int64), rs_)
    return out


def load_rows(path: str | Path, topic: str, **kw: Any) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """One row channel as ``(log_time_s (n,), {field: column})``; empty arrays/dict if the topic is absent."""
    tab = load_rows_many(path, [topic], **kw).get(topic)
    if tab is None:
        return np.zeros(0), {}
    return tab.log_time_s, tab.columns
