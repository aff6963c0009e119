"""MCAP logger for every stage's samples, raw and decoded MAVLink, events and text logs.

Layout of a quadlink MCAP (``profile`` ""; library ``quadlink <version>``):

* Sample channels (``json`` encoding, one ``jsonschema`` per sample type from ``quadlink.log.schemas``):
  ``/truth/state``, ``/sensors/{imu,range,baro,mag,gps}``, ``/estimate/state``, ``/control/setpoint``,
  ``/control/wrench``, ``/motors/thrust``, ``/motors/command``, ``/reference/<source>/attitude``;
  ``/events`` (``quadlink.Event``); ``/log`` (``foxglove.Log``).
* ``/tf`` (``foxglove.FrameTransform``, parent ``world``, child ``base_link``) from the logged
  ``TruthState`` samples, at most ``tf_hz`` (50 Hz default: plenty for the 3D panel). Foxglove's 3D
  panel is ENU world / FLU body, so the pose is CONVERTED, not re-framed: translation
  ``(x, y, z) = (pe, pn, -pd)`` and rotation ``q_enu<-flu = q_enu<-ned ⊗ q_ned<-frd ⊗ q_frd<-flu``
  (``ned_to_enu_pose``). No extra "ned" frame is published.
* Raw MAVLink, lossless as received: ``/mavlink/<link>/in`` and ``/mavlink/<link>/out``, message
  encoding ``mavlink`` (custom, no schema: the message data is the frame's bytes, v1 or v2, exactly
  as on the wire), channel metadata ``dialect`` and ``mavlink_version``. Log time = receive/send time.
* Decoded MAVLink as JSON: ``/mavlink/<link>/decoded/<MESSAGE_NAME>`` (inbound) and
  ``/mavlink/<link>/decoded_out/<MESSAGE_NAME>`` (outbound), one schema per message type.
* Row channels (``row_writer``): fixed-size float64 rows of the hot loop as ROS 2 CDR messages
  (message encoding ``cdr``, schema encoding ``ros2msg``, layout in ``quadlink.log.rows``), which
  Foxglove decodes natively; written in blocks, each block one numpy structured array of whole
  Message records. A chunk whose row data does not compress (lz4 probe of 16 kB saves < 10 %) is
  stored uncompressed (noisy floats: lz4 would cost more than the whole encode for nothing).
* Metadata record ``quadlink`` (airframe, controller gains JSON, seed, versions, command line, start
  wall time ``start_unix_s`` that maps log time 0 to UNIX time) and attachments (airframe TOML, ...).

Message ``sequence``: ONE counter over all channels of the logger (samples, JSON, MAVLink frames, rows,
/tf), taken when the caller logs, so ``reader.read_log(..., order="call")`` restores the exact call
order although a row block is written after the JSON messages logged meanwhile. Message indexes are
sorted by log time; chunk start/end times cover their messages.

Log time is the run's own clock in ns (simulated time for ``sim``, time since boot for imported logs).

Speed: channel ids and schemas are resolved once per topic; a message is one ``orjson.dumps`` of the
sample dataclass (numpy arrays natively, NaN -> null; a pure-Python fallback without orjson) plus one
``struct.pack`` appended to the open chunk. Crash safety: a chunk is closed and written when it
reaches ``chunk_size`` bytes or ``flush_interval_s`` of wall time after the last flush (checked in
the write path and by a daemon thread when idle), followed by ``fsync``; schema and channel records
are written outside chunks as soon as a topic first appears, so ``quadlink log recover`` can rebuild
everything up to the last complete chunk.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import queue
import signal
import struct
import sys
import threading
import time
import zlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from quadlink.log import schemas as S
from quadlink.log.rows import RowSchema

try:  # orjson: ~4x faster than json + a NaN-scrubbing pass (measured in scripts/bench_log.py)
    import orjson

    _OPT = orjson.OPT_SERIALIZE_NUMPY
except ImportError:  # pragma: no cover - exercised when orjson is absent
    orjson = None  # type: ignore[assignment]

try:
    import lz4.frame as _lz4
except ImportError:  # pragma: no cover
    _lz4 = None
try:
    import zstandard as _zstd
except ImportError:  # pragma: no cover
    _zstd = None

MAGIC = b"\x89MCAP0\r\n"
RAW_MAVLINK_ENCODING = "mavlink"
_CHUNK_HDR = struct.Struct("<BQQQQII")  # Chunk record up to its compression string: opcode, length, start, end,
# uncompressed size, uncompressed CRC, length of the compression string
_U64 = struct.Struct("<Q")
_MSG_HDR = struct.Struct("<BQHIQQ")  # Message record: opcode, length, channel_id, sequence, log_time, publish_time
_OP_MESSAGE, _OP_MESSAGE_INDEX, _OP_SCHEMA, _OP_CHANNEL = 0x05, 0x07, 0x03, 0x04
_OP_CHUNK, _OP_ATTACHMENT, _OP_METADATA = 0x06, 0x09, 0x0C
_OP_STATISTICS, _OP_CHUNK_INDEX, _OP_ATTACHMENT_INDEX, _OP_METADATA_INDEX = 0x0B, 0x08, 0x0A, 0x0D
_PROBE = 16384  # bytes of a chunk with row messages test-compressed (lz4) before compressing it whole
# lz4 frame level -1 ("fast acceleration" 1): a 60 s sim log's 22.6 MB of chunks in 27 ms of CPU instead of
# 40 ms at level 0, for a ratio of 1.565 instead of 1.574 — CPU the writer process would take beside the loop
_LZ4_LEVEL = -1


class LoggerError(RuntimeError):
    """A logger that cannot be created or used (path, reason)."""


# ------------------------------------------------------------------ encoding
def _scrub(obj: Any) -> Any:
    """JSON-ready copy: arrays -> lists, NaN/inf -> None, dataclasses -> dicts, bytes -> int lists."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (bool, int, str)) or obj is None:
        return obj
    if isinstance(obj, np.ndarray):
        return _scrub(obj.tolist())
    if isinstance(obj, np.generic):
        return _scrub(obj.item())
    if isinstance(obj, dict):
        return {str(k): _scrub(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_scrub(v) for v in obj]
    if isinstance(obj, (bytes, bytearray)):
        return list(obj)
    if dataclasses.is_dataclass(obj):
        return {f.name: _scrub(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    return str(obj)


def _default(obj: Any) -> Any:
    """orjson fallback for what it does not serialize natively (non-contiguous arrays, bytes, ...)."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (bytes, bytearray)):
        return list(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    return str(obj)


if orjson is not None:
    def encode_json(obj: Any) -> bytes:
        """Compact JSON of a sample/dict (NaN -> null, arrays -> lists)."""
        return orjson.dumps(obj, default=_default, option=_OPT)
else:  # pragma: no cover
    def encode_json(obj: Any) -> bytes:
        """Compact JSON of a sample/dict (NaN -> null, arrays -> lists)."""
        return json.dumps(_scrub(obj), separators=(",", ":"), allow_nan=False).encode()


_ENCODERS: dict[type, Any] = {}


def encoder_for(cls: type) -> Any:
    """A per-dataclass encoder: builds the field dict directly (arrays via ``tolist``), ~2x faster than
    orjson's generic dataclass+numpy path; falls back to ``encode_json`` for unexpected field types."""
    enc = _ENCODERS.get(cls)
    if enc is not None:
        return enc
    if orjson is None or not dataclasses.is_dataclass(cls):
        _ENCODERS[cls] = encode_json
        return encode_json
    names = [f.name for f in dataclasses.fields(cls)]
    items = ", ".join(f"{n!r}: (s.{n}.tolist() if s.{n}.__class__ is _nd else s.{n})" for n in names)
    src = (f"def _enc(s, _dumps=_dumps, _nd=_nd, _slow=_slow, _opt=_opt):\n"
           f"    try:\n        return _dumps({{{items}}}, option=_opt)\n"
           f"    except TypeError:\n        return _slow(s)\n")
    ns: dict[str, Any] = {"_dumps": orjson.dumps, "_nd": np.ndarray, "_slow": encode_json, "_opt": _OPT}
    exec(src, ns)  # noqa: S102 - generated from dataclass field names only
    enc = ns["_enc"]
    _ENCODERS[cls] = enc
    return enc


_SNAPSHOTS: dict[type, Any] = {}


def snapshot_for(cls: type) -> Any:
    """For a dataclass with dict/list/set fields (e.g. StateEstimate's ``rejected`` counter, which an
    estimator may keep mutating), a function copying those containers at log time; None when every
    field is a scalar, str, tuple or array (arrays of frozen samples are not mutated: the contract)."""
    if cls in _SNAPSHOTS:
        return _SNAPSHOTS[cls]
    snap = None
    if dataclasses.is_dataclass(cls):
        import typing

        hints = typing.get_type_hints(cls)
        containers = (dict, list, set)
        mutable = [f.name for f in dataclasses.fields(cls)
                   if typing.get_origin(hints.get(f.name)) in containers or hints.get(f.name) in containers]
        if mutable:
            names = [f.name for f in dataclasses.fields(cls)]
            items = ", ".join(f"{n!r}: _copy(s.{n})" if n in mutable
                              else f"{n!r}: (s.{n}.tolist() if s.{n}.__class__ is _nd else s.{n})" for n in names)
            ns: dict[str, Any] = {"_copy": _copy_container, "_nd": np.ndarray}
            exec(f"def _snap(s):\n    return {{{items}}}\n", ns)  # noqa: S102 - field names only
            snap = ns["_snap"]
    _SNAPSHOTS[cls] = snap
    return snap


def _copy_container(v: Any) -> Any:
    return v.copy() if isinstance(v, (dict, list, set)) else v


# ------------------------------------------------------------------ frames
_Q_ENU_NED = np.array([0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0])  # [w,x,y,z]: x<->y swap, z flip
_Q_FRD_FLU = np.array([0.0, 1.0, 0.0, 0.0])  # 180 deg about x
_S2 = math.sqrt(0.5)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def ned_to_enu_pose(pos_ned_m: np.ndarray, quat_wxyz_ned_frd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position ENU, quaternion [w,x,y,z] FLU body -> ENU world) of a NED position and FRD->NED attitude."""
    p = np.asarray(pos_ned_m, dtype=float)
    q = _qmul(_qmul(_Q_ENU_NED, np.asarray(quat_wxyz_ned_frd, dtype=float)), _Q_FRD_FLU)
    if q[0] < 0:
        q = -q
    return np.array([p[1], p[0], -p[2]]), q


def _stamp(t_s: float) -> dict[str, int]:
    ns = max(0, int(round(t_s * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


# ------------------------------------------------------------------ logger
class _Chan:
    __slots__ = ("id", "topic", "count", "index", "min_dt", "next_t", "seq", "enc", "cls", "tf", "defer", "snap",
                 "rows", "row_index")

    def __init__(self, cid: int, topic: str, min_dt: float = 0.0) -> None:
        self.enc: Any = encode_json
        self.cls: type | None = None
        self.tf = False
        self.defer = False
        self.snap: Any = None
        self.id = cid
        self.topic = topic
        self.count = 0
        self.index: list[int] = []  # flattened (log_time, offset) pairs of the open chunk
        self.min_dt = min_dt
        self.next_t = -math.inf
        self.seq = 0  # unused: the sequence is the logger's global counter
        self.rows: RowSchema | None = None  # a row channel (``McapLogger.row_writer``)
        self.row_index: list[tuple[np.ndarray, np.ndarray]] = []  # (log_time, offset) arrays of the open chunk


def _message_index(ch: _Chan) -> bytes:
    """The MessageIndex record of ``ch`` in the open chunk, entries sorted by log time (stable)."""
    if ch.row_index:
        t = np.concatenate([a for a, _ in ch.row_index])
        off = np.concatenate([b for _, b in ch.row_index])
        if ch.index:  # not written by quadlink (a row channel gets rows only), kept for completeness
            t = np.concatenate([t, np.asarray(ch.index[0::2], np.uint64)])
            off = np.concatenate([off, np.asarray(ch.index[1::2], np.uint64)])
        if len(t) > 1 and np.any(t[1:] < t[:-1]):
            order = np.lexsort((off, t))
            t, off = t[order], off[order]
        pairs = np.empty((len(t), 2), dtype="<u8")
        pairs[:, 0] = t
        pairs[:, 1] = off
        n = len(t)
        return struct.pack("<BQHI", _OP_MESSAGE_INDEX, 6 + 16 * n, ch.id, 16 * n) + pairs.tobytes()
    idx = ch.index
    times = idx[0::2]
    if times != sorted(times):  # log times out of call order (timsort: O(n) when sorted): sort the entries
        pairs = sorted(zip(times, idx[1::2], strict=True))
        idx = [v for p in pairs for v in p]
    n = len(idx)
    return struct.pack(f"<BQHI{n}Q", _OP_MESSAGE_INDEX, 6 + 8 * n, ch.id, 8 * n, *idx)


def _versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0], "numpy": np.__version__}
    for mod in ("quadlink", "pymavlink", "mcap", "orjson"):
        try:
            m = __import__(mod)
            out[mod] = str(getattr(m, "__version__", "?"))
        except ImportError:
            continue
    return out


def _media_type(name: str) -> str:
    ext = Path(name).suffix.lower()
    return {".toml": "application/toml", ".json": "application/json", ".txt": "text/plain",
            ".csv": "text/csv"}.get(ext, "application/octet-stream")


class McapLogger:
    """Write one quadlink MCAP file. Use as a context manager, or call ``close()``.

    ``metadata`` becomes the ``quadlink`` metadata record (non-string values JSON-encoded; versions,
    command line and ``start_unix_s`` are added); ``attachments`` maps file name -> bytes.
    ``max_rate_hz`` decimates topics (e.g. ``{"/truth/state": 100}``); ``tf`` publishes ``/tf`` from
    logged ``TruthState`` (at most ``tf_hz``); ``compression`` is "lz4", "zstd" or ""; ``batch`` is how
    many samples are queued before they are encoded together (the hot path, see ``log_sample``).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        metadata: dict[str, Any],
        attachments: dict[str, bytes] | None = None,
        chunk_size: int = 512 * 1024,
        flush_interval_s: float = 1.0,
        compression: str = "lz4",
        max_rate_hz: dict[str, float] | None = None,
        tf: bool = True,
        tf_hz: float = 50.0,
        fsync: bool = True,
        mavlink_dialect: str | None = None,
        start_message: bool = True,
        batch: int = 512,
    ) -> None:
        self.path = Path(path)
        if compression == "lz4" and _lz4 is None:
            compression = "zstd" if _zstd is not None else ""
        if compression == "zstd" and _zstd is None:
            compression = ""
        if compression not in ("", "lz4", "zstd"):
            raise LoggerError(f"compression '{compression}': use lz4, zstd or ''")
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.flush_interval_s = float(flush_interval_s)
        self.fsync = fsync
        self.tf = tf
        self._tf_min_dt_ns = int(1e9 / tf_hz) if tf_hz and tf_hz > 0 else 0
        self._tf_next_ns = 0
        self.mavlink_dialect = mavlink_dialect or os.environ.get("MAVLINK_DIALECT", "ardupilotmega")
        self._max_rate = dict(max_rate_hz or {})
        try:
            self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise LoggerError(f"cannot write {self.path}: {exc.strerror}") from None
        self._pos = 0
        self._rb = RecordBuilder()
        self._schemas: dict[str, int] = {}
        self._schema_recs: list[Schema] = []
        self._chan_recs: list[Channel] = []
        self._topics: dict[str, _Chan] = {}
        self._chunk_chans: list[_Chan] = []
        self._buf = bytearray()
        self._chunk_t0 = 2**64 - 1
        self._chunk_t1 = 0
        self._t_min = 2**64 - 1
        self._t_max = 0
        self._n_messages = 0
        self._since_check = 0
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._closed = False
        self._dropped_after_close = 0
        self._in_write = False
        self._pending_signal = 0
        self._queue: list[tuple[_Chan, int, Any, int]] = []  # (channel, log time [ns], sample, sequence)
        self._seq = itertools.count(1)  # MCAP sequence: one counter over all channels, taken at call time
        self._row_writers: list[RowWriter] = []
        self._close_hooks: list[Any] = []
        self._wq: queue.Queue = queue.Queue(maxsize=8)  # (chunk job, sync) for the writer thread
        self._wthread: threading.Thread | None = None
        self._werr: BaseException | None = None
        self._row_texts: dict[str, str] = {}
        self._in_rows = False
        self._batch = max(1, int(batch))
        self._lock = threading.Lock()
        self._last_flush = time.monotonic()
        self.start_unix_s = time.time()

        try:
            self._start(metadata, attachments, start_message)
        except OSError as exc:  # e.g. a full disk: a clear error, not a traceback
            self._closed = True
            try:
                self._fh.close()
            except OSError:
                pass
            raise LoggerError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        self._thread = threading.Thread(target=self._flusher, name="mcap-flush", daemon=True)
        self._thread.start()
        self._wthread = threading.Thread(target=self._writer, name="mcap-write", daemon=True)
        self._wthread.start()

    def _start(self, metadata: dict[str, Any], attachments: dict[str, bytes] | None, start_message: bool) -> None:
        """Magic, header, the ``quadlink`` metadata record, attachments, the ``/log`` channel."""
        self._write_raw(MAGIC)
        from quadlink import __version__
        Header(profile="", library=f"quadlink {__version__}").write(self._rb)
        self._emit()
        meta = {k: (v if isinstance(v, str) else json.dumps(_scrub(v))) for k, v in metadata.items()}
        meta.setdefault("start_unix_s", repr(self.start_unix_s))
        meta.setdefault("versions", json.dumps(_versions()))
        meta.setdefault("command_line", json.dumps(sys.argv))
        meta.setdefault("time_base", "run clock (simulated seconds for sim, seconds since boot for imports)")
        meta.setdefault("tf_convention", "ENU world / FLU base_link converted from NED/FRD (writer.ned_to_enu_pose)")
        self.metadata = meta
        self._add_metadata("quadlink", meta)
        atts = dict(attachments or {})
        if not atts:
            atts["quadlink_metadata.json"] = json.dumps(meta, indent=1).encode()
        for name, data in atts.items():
            self.add_attachment(name, data)
        self._tf_chan = None
        self._log_chan = self._channel("/log", "foxglove.Log", S.FOXGLOVE_LOG)
        if start_message:
            self.log_text("quadlink log started", level=2, name="quadlink.log", time_s=0.0)

    # ------------------------------------------------------------- low level
    def _write_raw(self, data: bytes | bytearray) -> None:
        """Write a record from the caller's thread, after the writer thread's pending chunks (nothing once the
        file is finished: a channel first used after ``close()`` is not written, its messages are dropped)."""
        self._sync_writer()
        if self._fh.closed:
            return
        self._put(data)

    def _put(self, data: bytes | bytearray) -> None:
        self._fh.write(data)
        self._pos += len(data)

    def _emit(self) -> None:
        self._write_raw(self._rb.end())

    def _schema(self, name: str, schema: dict | str | None, encoding: str = "jsonschema") -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = len(self._schemas) + 1
            data = schema.encode() if isinstance(schema, str) else json.dumps(schema).encode()
            rec = Schema(id=sid, name=name, encoding=encoding, data=data)
            self._schema_recs.append(rec)
            rec.write(self._rb)
            self._emit()
            self._schemas[name] = sid
        return sid

    def _channel(self, topic: str, schema_name: str | None, schema: dict | str | None, *, encoding: str = "json",
                 metadata: dict[str, str] | None = None, schema_encoding: str = "jsonschema") -> _Chan:
        with self._lock:
            ch = self._topics.get(topic)
            if ch is not None:
                return ch
            sid = self._schema(schema_name, schema, schema_encoding) if schema_name else 0
            cid = len(self._chan_recs) + 1
            if cid > 0xFFFF:
                raise LoggerError("more than 65535 channels")
            rec = Channel(id=cid, topic=topic, message_encoding=encoding, schema_id=sid, metadata=metadata or {})
            self._chan_recs.append(rec)
            rec.write(self._rb)
            self._emit()
            rate = self._max_rate.get(topic)
            ch = _Chan(cid, topic, 1.0 / rate if rate else 0.0)
            self._topics[topic] = ch
            return ch

    def _add(self, ch: _Chan, t_ns: int, data: bytes, seq: int | None = None) -> None:
        """Append one Message record to the open chunk (caller holds the lock); ``seq`` None = the next
        of the logger's counter (``quadlink log recover`` passes the original one)."""
        buf = self._buf
        if not ch.index and not ch.row_index:
            self._chunk_chans.append(ch)
        ch.index.append(t_ns)
        ch.index.append(len(buf))
        if seq is None:
            seq = next(self._seq)
        buf += _MSG_HDR.pack(_OP_MESSAGE, 22 + len(data), ch.id, seq & 0xFFFFFFFF, t_ns, t_ns) + data
        ch.count += 1
        if t_ns < self._chunk_t0:
            self._chunk_t0 = t_ns
        if t_ns > self._chunk_t1:
            self._chunk_t1 = t_ns
        self._since_check += 1
        if len(buf) >= self.chunk_size:
            self._finalize_chunk(sync=False)
        elif self._since_check >= 64:
            self._since_check = 0
            if time.monotonic() - self._last_flush >= self.flush_interval_s:
                self._finalize_chunk(sync=True)

    def _finalize_chunk(self, sync: bool) -> None:
        if self._row_writers and not self._in_rows:
            self._in_rows = True  # pending rows go into this chunk (a row block may itself fill it)
            try:
                for rw in self._row_writers:
                    rw._encode_locked()
            finally:
                self._in_rows = False
        if self._buf:
            raw = self._buf
            rows = any(c.rows is not None for c in self._chunk_chans)
            parts = []
            for ch in sorted(self._chunk_chans, key=lambda c: c.id):
                parts.append((ch.id, _message_index(ch)))
                ch.index = []
                ch.row_index = []
            job = (raw, self._chunk_t0, self._chunk_t1, rows, parts)
            self._t_min = min(self._t_min, self._chunk_t0)
            self._t_max = max(self._t_max, self._chunk_t1)
            self._chunk_chans = []
            self._buf = bytearray()
            self._chunk_t0, self._chunk_t1 = 2**64 - 1, 0
        else:
            job = None
        if sync:
            self._last_flush = time.monotonic()
        self._submit(job, sync)

    # ------------------------------------------------------------- chunk writer thread
    def _submit(self, job: tuple | None, sync: bool) -> None:
        """Hand a finished chunk (and/or a flush + fsync) to the writer thread: compression, CRC and the file
        writes release the GIL, so they overlap with the caller's loop on another core. In order."""
        if self._wthread is None or not self._wthread.is_alive():
            self._write_job(job, sync)  # no thread (closing, or it died): write here
            return
        self._wq.put((job, sync))

    def _writer(self) -> None:
        while True:
            item = self._wq.get()
            try:
                if item is None:
                    return
                self._write_job(*item)
            except BaseException as exc:  # noqa: BLE001 - reported by close()
                if self._werr is None:
                    self._werr = exc
            finally:
                self._wq.task_done()

    def _stop_writer(self) -> None:
        t, self._wthread = self._wthread, None
        if t is not None and t.is_alive():
            self._wq.put(None)
            t.join()
        self._sync_writer()

    def _sync_writer(self) -> None:
        """Wait until the writer thread has written everything handed to it (before any other file write)."""
        if self._wthread is not None:
            self._wq.join()
        if self._werr is not None:
            exc, self._werr = self._werr, None
            raise LoggerError(f"cannot write {self.path}: {exc}") from exc

    def _write_job(self, job: tuple | None, sync: bool) -> None:
        if job is not None:
            raw, t0, t1, rows, parts = job
            comp = self.compression
            if comp and rows and _lz4 is not None and len(raw) > 2 * _PROBE \
                    and len(_lz4.compress(raw[:_PROBE], compression_level=_LZ4_LEVEL)) > 0.9 * _PROBE:
                comp = ""  # binary rows that do not compress (noisy floats): store, do not pay for nothing
            if comp == "lz4":
                data = _lz4.compress(raw, compression_level=_LZ4_LEVEL)
            elif comp == "zstd":
                data = _zstd.compress(raw)
            else:
                data = raw  # written as it is (no copies: a chunk is ~0.5 MB, each copy ~0.3 ms)
            start = self._pos
            cb = comp.encode()
            # the Chunk record (opcode 0x06): start/end time, uncompressed size and CRC, compression, records
            self._put(_CHUNK_HDR.pack(_OP_CHUNK, 8 + 8 + 8 + 4 + 4 + len(cb) + 8 + len(data), t0, t1, len(raw),
                                      zlib.crc32(raw), len(cb)) + cb + _U64.pack(len(data)))
            self._put(data)
            chunk_len = self._pos - start
            offsets: dict[int, int] = {}
            o = self._pos
            for cid, part in parts:
                offsets[cid] = o
                o += len(part)
            idx = b"".join(p for _c, p in parts)
            self._put(idx)
            self._chunk_indexes.append(ChunkIndex(
                message_start_time=t0, message_end_time=t1, chunk_start_offset=start,
                chunk_length=chunk_len, message_index_offsets=offsets, message_index_length=len(idx),
                compression=comp, compressed_size=len(data), uncompressed_size=len(raw)))
        self._fh.flush()
        if sync and self.fsync:
            try:
                os.fsync(self._fh.fileno())
            except OSError:
                pass

    def _drain(self) -> None:
        """Encode and append the queued messages, in order (caller holds the lock).

        Only the first ``n`` entries are taken and deleted (two atomic list operations), so an append
        racing in from the main thread while the idle-flush thread drains is kept for the next drain.
        The Message-record append of ``_add`` is inlined here (this loop is the logger's hot path).
        """
        queue = self._queue
        n = len(queue)
        if not n:
            return
        q = queue[:n]
        del queue[:n]
        pack = _MSG_HDR.pack
        dumps = encode_json
        chunk_chans = self._chunk_chans
        buf = self._buf
        t0, t1 = self._chunk_t0, self._chunk_t1
        limit = self.chunk_size
        tf_chan = self._tf_chan
        for ch, t_ns, obj, seq in q:
            cls = obj.__class__
            if cls is bytes:
                data = obj
            elif cls is dict:  # a snapshot (snapshot_for)
                data = dumps(obj)
            else:
                data = ch.enc(obj)
            idx = ch.index
            if not idx:
                chunk_chans.append(ch)
            idx.append(t_ns)
            idx.append(len(buf))
            buf += pack(_OP_MESSAGE, 22 + len(data), ch.id, seq & 0xFFFFFFFF, t_ns, t_ns)
            buf += data
            ch.count += 1
            if t_ns < t0:
                t0 = t_ns
            if t_ns > t1:
                t1 = t_ns
            if ch.tf and cls is not bytes and cls is not dict and t_ns >= self._tf_next_ns:
                self._tf_next_ns = t_ns + self._tf_min_dt_ns - 1000  # 1 µs slack for float rounding
                tf = dumps(self._tf_msg(t_ns * 1e-9, obj.state[:3], obj.quat_wxyz, "base_link"))
                idx = tf_chan.index
                if not idx:
                    chunk_chans.append(tf_chan)
                idx.append(t_ns)
                idx.append(len(buf))
                buf += pack(_OP_MESSAGE, 22 + len(tf), tf_chan.id, (seq + 1) & 0xFFFFFFFF, t_ns, t_ns)  # reserved
                buf += tf
                tf_chan.count += 1
            if len(buf) >= limit:
                self._chunk_t0, self._chunk_t1 = t0, t1
                self._finalize_chunk(sync=False)
                buf = self._buf
                chunk_chans = self._chunk_chans
                t0, t1 = self._chunk_t0, self._chunk_t1
        self._chunk_t0, self._chunk_t1 = t0, t1
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._finalize_chunk(sync=True)

    def _flusher(self) -> None:
        """Daemon: flush an idle logger so a kill loses at most ``flush_interval_s`` of data."""
        while not self._closed:
            time.sleep(self.flush_interval_s / 4)
            if self._closed:
                return
            if time.monotonic() - self._last_flush >= self.flush_interval_s:
                with self._lock:
                    if not self._closed:
                        self._drain()
                        self._finalize_chunk(sync=True)

    def _add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._sync_writer()
        start = self._pos
        Metadata(name=name, metadata=data).write(self._rb)
        self._emit()
        self._metadata_indexes.append(MetadataIndex(offset=start, length=self._pos - start, name=name))

    # ------------------------------------------------------------- public API
    def add_attachment(self, name: str, data: bytes, media_type: str | None = None, time_s: float = 0.0) -> None:
        """Attach a file (airframe TOML, motor model JSON, ...)."""
        with self._lock:
            if self._closed:
                return
            self._drain()
            self._finalize_chunk(sync=False)
            t = max(0, int(round(time_s * 1e9)))
            mt = media_type or _media_type(name)
            self._sync_writer()
            start = self._pos
            ct = time.time_ns()
            Attachment(create_time=ct, log_time=t, name=name, media_type=mt, data=bytes(data)).write(self._rb)
            self._emit()
            self._attachment_indexes.append(AttachmentIndex(
                offset=start, length=self._pos - start, log_time=t, create_time=ct, data_size=len(data),
                name=name, media_type=mt))

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """An extra metadata record (values JSON-encoded unless strings)."""
        with self._lock:
            if self._closed:
                return
            self._drain()
            self._finalize_chunk(sync=False)
            self._add_metadata(name, {k: (v if isinstance(v, str) else json.dumps(_scrub(v))) for k, v in data.items()})

    def channel_for_sample(self, topic: str, sample: Any) -> _Chan:
        """The channel of ``topic``, registered with the schema of ``sample``'s type on first use."""
        ch = self._topics.get(topic)
        if ch is not None:
            return ch
        cls = type(sample)
        if dataclasses.is_dataclass(cls):
            return self._channel(topic, f"quadlink.{cls.__name__}", S.dataclass_schema(cls))
        if topic == "/events":
            return self._channel(topic, "quadlink.Event", S.EVENT)
        return self._channel(topic, "object", S.GENERIC_OBJECT)

    def take_sequences(self, n: int) -> int:
        """Reserve ``n`` consecutive MCAP sequence numbers of the logger's counter; returns the first.

        For a caller that logs a batch later than it happened (``quadlink.sim.tick_log``): it passes the
        reserved numbers as ``seq`` to ``log_sample`` / ``RowWriter.extend`` so call order is kept."""
        if n <= 0:
            return next(self._seq) if n == 0 else 0  # n == 0: a number nobody uses (harmless gap)
        return next(itertools.islice(self._seq, n - 1, None)) - (n - 1)  # n numbers in one C call

    def add_close_hook(self, fn: Any) -> None:
        """``fn()`` runs first in ``close()`` (also a signal's close): a deferred producer's last flush."""
        self._close_hooks.append(fn)

    def remove_close_hook(self, fn: Any) -> None:
        if fn in self._close_hooks:
            self._close_hooks.remove(fn)

    def log_sample(self, topic: str, sample: Any, log_time_s: float, seq: int | None = None) -> None:
        """Log any sample dataclass (or JSON-able dict) on ``topic`` at ``log_time_s`` [s].

        Dataclass samples are queued and encoded in batches of ``batch`` (they are frozen; their arrays
        must not be mutated afterwards; dict/list fields are copied at log time); dicts are encoded at
        once. File order = call order. The queue append is lock-free (atomic under the GIL); draining
        takes the lock, shared with the idle-flush thread. ``seq``: a number from ``take_sequences``
        (default: the next of the counter; a TruthState then also reserves the next for its ``/tf``).
        """
        ch = self._topics.get(topic)
        if ch is None:
            self._in_write = True
            ch = self.channel_for_sample(topic, sample)
            self._in_write = False
        if ch.min_dt:
            if log_time_s < ch.next_t:
                return
            ch.next_t = log_time_s + ch.min_dt * 0.999
        if sample.__class__ is not ch.cls:
            self._in_write = True
            try:
                self._set_encoder(ch, topic, sample)
            finally:
                self._in_write = False
        if self._closed:
            self._dropped_after_close += 1
            return
        q = self._queue
        if seq is None:
            seq = next(self._seq)
            if ch.tf:
                next(self._seq)  # reserved for the /tf message this truth sample may publish
        if ch.defer:
            q.append((ch, int(log_time_s * 1e9 + 0.5) if log_time_s > 0 else 0,
                      sample if ch.snap is None else ch.snap(sample), seq))
        else:
            q.append((ch, int(log_time_s * 1e9 + 0.5) if log_time_s > 0 else 0, ch.enc(sample), seq))
        if len(q) >= self._batch:
            self._drain_locked()
        if self._pending_signal:
            self._finish_from_signal()

    def _drain_locked(self) -> None:
        self._in_write = True
        with self._lock:
            if not self._closed:
                self._drain()
        self._in_write = False

    def _set_encoder(self, ch: _Chan, topic: str, sample: Any) -> None:
        if ch.rows is not None:
            raise LoggerError(f"{topic} is a row channel ({ch.rows.name}): log to it with its RowWriter")
        ch.cls = sample.__class__
        ch.enc = encoder_for(ch.cls)
        ch.defer = dataclasses.is_dataclass(ch.cls)
        ch.snap = snapshot_for(ch.cls)
        ch.tf = self.tf and topic == "/truth/state" and hasattr(sample, "quat_wxyz") and hasattr(sample, "state")
        if ch.tf and self._tf_chan is None:
            self._tf_chan = self._channel("/tf", "foxglove.FrameTransform", S.FOXGLOVE_FRAME_TRANSFORM)

    def log_json(self, topic: str, obj: dict, log_time_s: float, *, schema_name: str = "object",
                 schema: dict | None = None) -> None:
        """Log a plain dict with an explicit schema (imports, references)."""
        if topic not in self._topics:
            self._channel(topic, schema_name, schema or S.GENERIC_OBJECT)
        self.log_sample(topic, obj, log_time_s)

    def log_event(self, event: Any, log_time_s: float | None = None) -> None:
        """Log an event (a dict or dataclass, ideally with ``time_s`` and ``kind``) on ``/events``."""
        if log_time_s is None:
            t = event.get("time_s") if isinstance(event, dict) else getattr(event, "time_s", None)
            log_time_s = float(t) if t is not None and math.isfinite(float(t)) else 0.0
        if "/events" not in self._topics:
            self._channel("/events", "quadlink.Event", S.EVENT)
        self.log_sample("/events", event, log_time_s)

    def log_text(self, message: str, *, level: int = 2, name: str = "quadlink", time_s: float = 0.0,
                 file: str = "", line: int = 0) -> None:
        """A ``foxglove.Log`` record on ``/log`` (levels: 1 debug, 2 info, 3 warning, 4 error, 5 fatal)."""
        self.log_sample("/log", {"timestamp": _stamp(time_s), "level": int(level), "message": str(message),
                                 "name": name, "file": file, "line": int(line)}, time_s)

    def tf_select(self, time_s: list[float]) -> list[bool]:
        """For truth rows at times ``time_s`` [s] (in order), whether each publishes ``/tf`` (``tf`` on, at most
        ``tf_hz``, the rate limit ``log_sample`` applies to a TruthState); a True takes the slot: the caller logs
        those ``/tf`` (``log_tf_many``)."""
        if not self.tf:
            return [False] * len(time_s)
        nxt, dt = self._tf_next_ns, self._tf_min_dt_ns - 1000
        out = []
        for t in time_s:
            t_ns = int(t * 1e9 + 0.5) if t > 0 else 0
            due = t_ns >= nxt
            if due:
                nxt = t_ns + dt
            out.append(due)
        self._tf_next_ns = nxt
        return out

    def log_tf(self, time_s: float, pos_ned_m: np.ndarray, quat_wxyz: np.ndarray, child: str = "base_link",
               seq: int | None = None) -> None:
        """Vehicle pose on ``/tf`` as ``foxglove.FrameTransform`` (world ENU <- child FLU)."""
        if self._tf_chan is None:
            self._tf_chan = self._channel("/tf", "foxglove.FrameTransform", S.FOXGLOVE_FRAME_TRANSFORM)
        self.log_sample("/tf", self._tf_msg(time_s, pos_ned_m, quat_wxyz, child), time_s, seq)

    def log_tf_many(self, time_s: np.ndarray, pos_ned_m: np.ndarray, quat_wxyz: np.ndarray, seq: np.ndarray,
                    child: str = "base_link") -> None:
        """``log_tf`` of n poses at once — times (n,) [s], positions (n, 3) NED [m], quaternions (n, 4), MCAP
        sequence numbers (n,) — the same messages, built from one vectorized ``ned_to_enu_pose``."""
        n = len(time_s)
        if not n:
            return
        if self._tf_chan is None:
            self._tf_chan = self._channel("/tf", "foxglove.FrameTransform", S.FOXGLOVE_FRAME_TRANSFORM)
        ch = self._tf_chan
        p = np.asarray(pos_ned_m, dtype=float)
        q = np.asarray(quat_wxyz, dtype=float)
        w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        r = np.stack([_S2 * (x + y), _S2 * (x - y), _S2 * (w - z), _S2 * (w + z)], axis=1)  # as _tf_msg
        r[r[:, 3] < 0] *= -1.0
        vals = np.hstack([p[:, 1:2], p[:, 0:1], -p[:, 2:3], r])  # translation ENU, rotation x y z w
        t_s = np.asarray(time_s, dtype=float)
        ns = np.maximum(np.rint(t_s * 1e9), 0.0).astype(np.int64)  # as _stamp (round half to even)
        fmt = (b'{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":"world","child_frame_id":'
               + json.dumps(child).encode()
               + b',"translation":{"x":%b,"y":%b,"z":%b},"rotation":{"x":%b,"y":%b,"z":%b,"w":%b}}')
        if self._closed:
            self._dropped_after_close += n
            return
        # the numbers formatted by one encoder call (shortest round-trip floats, NaN/inf -> null, as encode_json)
        blob = encode_json(vals.tolist())
        rows = blob[2:-2].split(b"],[")
        q_ = self._queue
        for t, sec, nsec, row, sq in zip(t_s.tolist(), (ns // 1_000_000_000).tolist(), (ns % 1_000_000_000).tolist(),
                                         rows, np.asarray(seq).tolist(), strict=True):
            q_.append((ch, int(t * 1e9 + 0.5) if t > 0 else 0, fmt % (sec, nsec, *row.split(b",")), sq))
        if len(q_) >= self._batch:
            self._drain_locked()

    @staticmethod
    def _tf_msg(time_s: float, pos_ned_m: Any, quat_wxyz: Any, child: str) -> dict:
        """``ned_to_enu_pose`` in plain floats (this runs at truth rate)."""
        pn, pe, pd = (float(v) for v in pos_ned_m[:3])
        w, x, y, z = (float(v) for v in quat_wxyz[:4])
        # (0, s, s, 0) ⊗ q ⊗ (0, 1, 0, 0), s = sqrt(1/2), expanded (overall sign free)
        qw, qx, qy, qz = _S2 * (w + z), _S2 * (x + y), _S2 * (x - y), _S2 * (w - z)
        if qw < 0:
            qw, qx, qy, qz = -qw, -qx, -qy, -qz
        return {"timestamp": _stamp(time_s), "parent_frame_id": "world", "child_frame_id": child,
                "translation": {"x": pe, "y": pn, "z": -pd},
                "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}}

    def row_writer(self, topic: str, schema: RowSchema, *, block_rows: int = 1024) -> RowWriter:
        """A ``RowWriter`` for ``topic``: fixed-size float64 rows encoded as CDR messages (message encoding
        ``cdr``, schema encoding ``ros2msg``, schema name ``schema.name``). One writer per topic."""
        if not isinstance(schema, RowSchema):
            raise LoggerError(f"{topic}: row_writer takes a quadlink.log.rows.RowSchema, not {type(schema).__name__}")
        with self._lock:
            if topic in self._topics:
                raise LoggerError(f"{topic}: topic already in use (a topic gets one RowWriter, before any sample)")
            text = schema.ros2msg()
            if self._row_texts.setdefault(schema.name, text) != text:
                raise LoggerError(f"{topic}: schema name {schema.name} already used with different fields")
        ch = self._channel(topic, schema.name, text, encoding="cdr", schema_encoding="ros2msg")
        ch.rows = schema
        rw = RowWriter(self, ch, schema, block_rows)
        with self._lock:
            self._row_writers.append(rw)
        return rw

    def window_writer(self, config: dict[str, Any]) -> Any:
        """``write(window)`` for the closed loop's deferred log (``quadlink.log.window.WindowWriter``)."""
        from quadlink.log.window import WindowWriter

        return WindowWriter(self, **config).write

    def mavlink_channel(self, link: str, direction: str) -> _Chan:
        """The raw-frame channel ``/mavlink/<link>/<in|out>``."""
        if direction not in ("in", "out"):
            raise LoggerError(f"MAVLink direction '{direction}': use 'in' or 'out'")
        topic = f"/mavlink/{link}/{direction}"
        ch = self._topics.get(topic)
        if ch is None:
            wire = "2.0" if os.environ.get("MAVLINK20", "1") != "0" else "1.0"
            ch = self._channel(topic, None, None, encoding=RAW_MAVLINK_ENCODING, metadata={
                "dialect": self.mavlink_dialect, "mavlink_version": wire, "direction": direction, "link": link,
                "content": "raw MAVLink frames (v1 0xFE or v2 0xFD start byte) as on the wire"})
        return ch

    def log_mavlink(self, link_name: str, direction: str, time_s: float, raw: bytes, msg: Any = None) -> None:
        """Log one raw MAVLink frame (and, with a pymavlink ``msg``, its decoded JSON)."""
        self._in_write = True
        ch = self._topics.get(f"/mavlink/{link_name}/{direction}") or self.mavlink_channel(link_name, direction)
        t_ns = int(time_s * 1e9 + 0.5) if time_s > 0 else 0
        self._in_write = False
        if not self._closed:
            q = self._queue
            q.append((ch, t_ns, bytes(raw), next(self._seq)))
            if len(q) >= self._batch:
                self._drain_locked()
        if msg is not None and msg.get_type() != "BAD_DATA":
            name = msg.get_type()
            sub = "decoded" if direction == "in" else "decoded_out"
            topic = f"/mavlink/{link_name}/{sub}/{name}"
            if topic not in self._topics:
                self._in_write = True
                self._channel(topic, f"mavlink.{name}", S.mavlink_schema(type(msg)))
                self._in_write = False
            self.log_sample(topic, msg.to_dict(), time_s)
        if self._pending_signal:
            self._finish_from_signal()

    @property
    def message_count(self) -> int:
        return sum(c.count for c in self._topics.values())

    @property
    def topics(self) -> list[str]:
        return list(self._topics)

    def flush(self) -> None:
        """Close the open chunk, write and fsync it."""
        with self._lock:
            if not self._closed:
                self._drain()
                self._finalize_chunk(sync=True)

    def close(self) -> None:
        """Finish the file: last chunk, DataEnd, summary (schemas, channels, statistics, indexes), footer."""
        if self._closed:
            return
        hooks, self._close_hooks = self._close_hooks, []
        for fn in hooks:  # a deferred producer's pending messages (quadlink.sim.tick_log)
            try:
                fn()
            except Exception as exc:  # noqa: BLE001 - the file must still be finished: say so in it
                self.log_text(f"messages of a deferred producer lost at close: {exc!r}", level=4, name="quadlink.log")
        with self._lock:
            if self._closed:
                return
            self._drain()
            self._finalize_chunk(sync=False)
            self._closed = True
            self._stop_writer()
            DataEnd(data_section_crc=0).write(self._rb)
            self._emit()
            summary_start = self._pos
            rb = RecordBuilder()
            offsets: list[SummaryOffset] = []

            def group(opcode: int, recs: Iterable[Any]) -> None:
                start = rb.count
                for r in recs:
                    r.write(rb)
                if rb.count > start:
                    offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                                 group_length=rb.count - start))

            counts = {c.id: c.count for c in self._topics.values() if c.count}
            n = sum(counts.values())
            stats = Statistics(message_count=n, schema_count=len(self._schema_recs), channel_count=len(self._chan_recs),
                               attachment_count=len(self._attachment_indexes),
                               metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
                               message_start_time=self._t_min if n else 0, message_end_time=self._t_max if n else 0,
                               channel_message_counts=counts)
            group(_OP_SCHEMA, self._schema_recs)
            group(_OP_CHANNEL, self._chan_recs)
            group(_OP_STATISTICS, [stats])
            group(_OP_CHUNK_INDEX, self._chunk_indexes)
            group(_OP_ATTACHMENT_INDEX, self._attachment_indexes)
            group(_OP_METADATA_INDEX, self._metadata_indexes)
            summary_offset_start = summary_start + rb.count
            for o in offsets:
                o.write(rb)
            summary = rb.end()
            crc = zlib.crc32(summary)
            crc = zlib.crc32(struct.pack("<BQQQ", 0x02, 20, summary_start, summary_offset_start), crc)
            self._write_raw(summary)
            Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                   summary_crc=crc).write(self._rb)
            self._emit()
            self._write_raw(MAGIC)
            self._fh.flush()
            if self.fsync:
                try:
                    os.fsync(self._fh.fileno())
                except OSError:
                    pass
            self._fh.close()

    # ------------------------------------------------------------- signals
    def _finish_from_signal(self) -> None:
        signum, self._pending_signal = self._pending_signal, 0
        self.close()
        _raise_for(signum)

    def __enter__(self) -> McapLogger:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:  # best effort: an unclosed logger still gets a valid file
        try:
            if not self._closed and not sys.is_finalizing():
                self.close()
        except Exception:  # noqa: BLE001
            pass


_REC_PREFIX = (("opcode", "u1"), ("length", "<u8"), ("channel_id", "<u2"), ("sequence", "<u4"),
               ("log_time", "<u8"), ("publish_time", "<u8"))  # packed MCAP Message record header, 31 bytes
_REC_PREFIX_SIZE = 31
_F8 = np.dtype(np.float64)


class _RowBlock:
    """Preallocated rows of a RowWriter: values, log times [s], sequences (and memoryviews of them)."""

    __slots__ = ("vals", "t", "sq", "vm", "vb", "tm", "sm", "n", "off", "runs")

    def __init__(self, cap: int, width: int) -> None:
        self.vals = np.empty((cap, width))
        self.t = np.empty(cap)
        self.sq = np.empty(cap, dtype=np.int64)
        self.vb = memoryview(self.vals).cast("B")
        self.vm = self.vb.cast("d")
        self.tm = memoryview(self.t).cast("B").cast("d")
        self.sm = memoryview(self.sq).cast("B").cast("q")
        self.n = 0
        self.off = 0  # = n * width
        self.runs: list[tuple[int, int, int]] = []  # (first row, rows, first sequence) of extend calls


class RowWriter:
    """Rows of one row channel (``McapLogger.row_writer``): ``append`` / ``extend`` copy rows into a
    preallocated block and take their MCAP sequence numbers from the logger's counter at once; a full
    block, and every chunk finalization, ``flush()``, ``close()`` and the idle flusher, encodes the
    pending rows as one structured array of whole Message records appended to the open chunk (split at
    the chunk size like any other message).

    The copy takes no lock (a lock costs more than the copy): the producer raises ``_busy`` around it,
    and a taker (holding the logger's lock) swaps in the spare block first and then waits for ``_busy``
    to drop, so a row being copied into the taken block is complete before it is encoded.
    """

    def __init__(self, logger: McapLogger, ch: _Chan, schema: RowSchema, block_rows: int) -> None:
        self.topic = ch.topic
        self.schema = schema
        self.width = schema.width
        self._lg = logger
        self._ch = ch
        self._lock = logger._lock
        self._cnt = logger._seq
        self._cap = max(1, int(block_rows))
        self._blk = _RowBlock(self._cap, self.width)
        self._spare: _RowBlock | None = _RowBlock(self._cap, self.width)
        self._busy = False
        self._ar = np.arange(self._cap, dtype=np.int64)
        self._rec_dtype = schema.fill_dtype(_REC_PREFIX, _REC_PREFIX_SIZE)
        self._tmpl = np.zeros(1, self._rec_dtype)
        self._tmpl["opcode"] = _OP_MESSAGE
        self._tmpl["length"] = 22 + schema.size
        self._tmpl["channel_id"] = ch.id
        self._tmpl["cdr_header"] = 0x0100  # 00 01 00 00: CDR little endian

    @property
    def count(self) -> int:
        """Rows written to the file so far (pending rows excluded)."""
        return self._ch.count

    @property
    def pending(self) -> int:
        return self._blk.n

    def _width_error(self, shape: Any) -> ValueError:
        return ValueError(f"{self.topic}: row of shape {shape}, schema {self.schema.name} has width {self.width}")

    def _row(self, values: Any) -> np.ndarray:
        """``values`` as a float64 row of ``width``, or the ValueError naming topic and widths."""
        try:
            v = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise self._width_error(np.shape(values)) from None
        if v.shape != (self.width,):
            raise self._width_error(v.shape)
        return v

    def _full(self) -> None:
        lg = self._lg
        lg._in_write = True
        try:
            with self._lock:
                if not lg._closed:
                    self._encode_locked()
        finally:
            lg._in_write = False

    def append(self, t_s: float, values: Any) -> None:
        """One row at log time ``t_s`` [s]; ``values``: float64 array (or sequence) of ``width`` values."""
        lg = self._lg
        lg._in_write = True  # a signal waits until the row is in
        self._busy = True
        try:
            b = self._blk
            if lg._closed:
                lg._dropped_after_close += 1
                return
            i = b.n
            o = b.off
            try:  # a float64 1-D array of the right width: a memoryview copy (~2x faster than numpy's)
                b.vm[o:o + self.width] = values
            except (TypeError, ValueError):
                b.vals[i] = self._row(values)
            b.tm[i] = t_s
            b.sm[i] = next(self._cnt)
            b.off = o + self.width
            b.n = i = i + 1
        finally:
            self._busy = False
            lg._in_write = False
        if i == self._cap:
            self._full()
        if lg._pending_signal:
            lg._finish_from_signal()

    def extend(self, t_s: Any, values: Any, seq: Any = None) -> None:
        """``n`` rows: log times ``t_s`` (n,) [s], ``values`` (n, width) float64; ``seq`` (n,) their MCAP
        sequence numbers (from ``McapLogger.take_sequences``; default: the next n of the counter)."""
        v = values if values.__class__ is np.ndarray and values.dtype is _F8 else np.asarray(values, float)
        shape = v.shape
        if len(shape) != 2 or shape[1] != self.width:
            raise self._width_error(shape)
        t = t_s if t_s.__class__ is np.ndarray and t_s.dtype is _F8 else np.asarray(t_s, dtype=float)
        n = shape[0]
        if t.shape != (n,):
            raise ValueError(f"{self.topic}: {n} rows but log times of shape {t.shape}")
        if not n:
            return
        lg = self._lg
        if lg._closed:
            lg._dropped_after_close += n
            return
        if seq is None:
            first = next(itertools.islice(self._cnt, n - 1, None)) - (n - 1)  # n numbers in one C call
        else:
            seq = np.asarray(seq, dtype=np.int64)
            if seq.shape != (n,):
                raise ValueError(f"{self.topic}: {n} rows but sequence numbers of shape {seq.shape}")
            first = -1
        lg._in_write = True
        self._busy = True
        try:
            b = self._blk
            i = b.n
            j = i + n
            if j <= self._cap:  # the rows fit in the block: two copies
                o = b.off
                if n < 16:
                    b.vb[8 * o:8 * (o + v.size)] = v.tobytes()  # (bytes + memoryview: ~2x cheaper than numpy's)
                else:  # a batch: one copy, not two
                    b.vals[i:j] = v
                try:  # memoryview copy of contiguous float64 times: cheaper than numpy's setitem
                    b.tm[i:j] = t
                except (TypeError, ValueError):
                    b.t[i:j] = t
                if seq is None:
                    b.runs.append((i, n, first))
                else:
                    b.sq[i:j] = seq
                b.off = j * self.width
                b.n = j
                n = 0
        finally:
            self._busy = False
            lg._in_write = False
        if n:
            self._extend_split(t, v, first, seq)
        elif j == self._cap:
            self._full()
        if lg._pending_signal:
            lg._finish_from_signal()

    def _extend_split(self, t: np.ndarray, v: np.ndarray, first: int, seq: np.ndarray | None) -> None:
        """``extend`` of rows that fill the block: piecewise, encoding each full block."""
        lg = self._lg
        n = len(v)
        done = 0
        while done < n:
            lg._in_write = True
            self._busy = True
            try:
                b = self._blk
                i = b.n
                k = min(n - done, self._cap - i)
                j = i + k
                b.vals[i:j] = v[done:done + k]
                b.t[i:j] = t[done:done + k]
                if seq is None:
                    b.runs.append((i, k, first + done))
                else:
                    b.sq[i:j] = seq[done:done + k]
                b.off = j * self.width
                b.n = j
                done += k
            finally:
                self._busy = False
                lg._in_write = False
            if j == self._cap:
                self._full()

    def _take(self) -> _RowBlock | None:
        """The pending block (swapped for the spare), once no producer is copying into it."""
        b = self._blk
        if not b.n or self._spare is None:
            return None
        self._blk, self._spare = self._spare, None
        while self._busy:  # a producer that picked up ``b`` before the swap finishes its row
            time.sleep(0)
        return b

    def _encode_locked(self) -> None:
        """Pending rows -> Message records in the open chunk (caller holds the logger's lock)."""
        b = self._take()
        if b is None:
            return
        try:
            self._encode_block(b)
        finally:
            b.n = b.off = 0
            b.runs = []
            self._spare = b

    def _encode_block(self, b: _RowBlock) -> None:
        n = b.n
        sq = b.sq[:n]
        if b.runs:  # sequences of extended rows: (first row, rows, first sequence) runs
            runs = np.array(b.runs, dtype=np.int64)
            lens = runs[:, 1]
            within = np.arange(int(lens.sum())) - np.repeat(np.cumsum(lens) - lens, lens)
            sq[np.repeat(runs[:, 0], lens) + within] = np.repeat(runs[:, 2], lens) + within
        self._encode_rows(b.t[:n], b.vals[:n], sq)

    def _encode_rows(self, t: np.ndarray, vals: np.ndarray, sq: np.ndarray) -> None:
        """Rows -> Message records appended to the open chunk (caller holds the logger's lock)."""
        lg = self._lg
        ch = self._ch
        n = len(t)
        rec = np.repeat(self._tmpl, n)  # opcode, length, channel id, CDR header set; padding zero
        t_ns = np.where(t > 0, np.minimum(np.floor(t * 1e9 + 0.5), 1.8e19), 0.0).astype(np.uint64)  # as log_sample
        rec["sequence"] = sq & 0xFFFFFFFF
        rec["log_time"] = t_ns
        rec["publish_time"] = t_ns
        self.schema.fill(rec, vals, header=False)
        u8 = rec.view(np.uint8)
        rs = rec.itemsize
        was, lg._in_rows = lg._in_rows, True
        try:
            start = 0
            while start < n:
                buf = lg._buf
                room = lg.chunk_size - len(buf)
                stop = start + min(n - start, max(1, -(-room // rs)))  # fill the chunk up to its size
                base = len(buf)
                if not ch.row_index and not ch.index:
                    lg._chunk_chans.append(ch)
                buf += memoryview(u8[start * rs:stop * rs])
                tt = t_ns[start:stop]
                ch.row_index.append((tt, np.arange(base, base + rs * (stop - start), rs, dtype=np.uint64)))
                lo, hi = int(tt.min()), int(tt.max())
                if lo < lg._chunk_t0:
                    lg._chunk_t0 = lo
                if hi > lg._chunk_t1:
                    lg._chunk_t1 = hi
                ch.count += stop - start
                if len(buf) >= lg.chunk_size:
                    lg._finalize_chunk(sync=False)
                start = stop
        finally:
            lg._in_rows = was
        if not was and time.monotonic() - lg._last_flush >= lg.flush_interval_s:
            lg._finalize_chunk(sync=True)


def _raise_for(signum: int) -> None:
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise SystemExit(128 + signum)


def install_signal_finish(logger: McapLogger, signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> None:
    """SIGINT/SIGTERM finish ``logger``'s file, then stop the run (KeyboardInterrupt / SystemExit(128+n)).

    Call from the main thread (the CLI runner). A signal that lands while the logger is mid-write is
    deferred to the end of that write so the open chunk is never torn.
    """

    def handler(signum: int, frame: Any) -> None:
        if logger._in_write:
            logger._pending_signal = signum
            return
        logger.close()
        _raise_for(signum)

    for s in signals:
        signal.signal(s, handler)
