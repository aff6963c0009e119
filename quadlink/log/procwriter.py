"""``ProcessLogger``: the ``McapLogger`` run in a writer process, so encoding and writing leave the hot loop.

Two kinds of traffic go through one pipe, in call order:

* the closed loop's windows (``window_writer``, from ``quadlink.sim.tick_log``): a few seconds of IMU, sensor,
  estimate, setpoint, control and truth rows as arrays, pickled whole; the child writes them with
  ``McapLogger.window_writer`` — ranking, CDR encoding, compression, the file — on the other core;
* single samples (``log_sample``: a list append in the loop), packed every ``batch`` messages into columns
  (one ``operator.attrgetter`` call per sample, float fields and float arrays as raw float64 bytes,
  everything else pickled per column); the child rebuilds the very same sample dataclasses and feeds an
  ordinary ``McapLogger`` in the original call order.

The file is the one the in-process logger writes (except wall-clock metadata). A sender thread writes the
pipe, so the loop does not wait for a child that is starting (~0.3 s of imports) or busy, up to ``_QUEUE``
messages ahead.

Crash safety: the child (own session, ignoring SIGINT/SIGTERM) finishes the file when the pipe closes —
on ``close()``, or when the parent dies (even by SIGKILL: the kernel closes the pipe). A SIGKILL loses what
the sender thread had not written yet: normally nothing, at most ``_QUEUE`` messages (``sync()`` waits).
The writer is a fresh interpreter (``subprocess``), started without waiting for it; its errors are raised
by ``close()``; if it dies, the loop goes on and drops.
"""

from __future__ import annotations

import dataclasses
import json
import operator
import os
import pickle
import queue
import signal
import struct
import subprocess
import sys
import threading
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from quadlink.log.writer import LoggerError, McapLogger, snapshot_for

_LEN = struct.Struct("<Q")
_QUEUE = 8  # messages the sender thread may be behind before the loop waits (a window: 8 simulated s, ~2.5 MB)
_F, _A, _P, _J = 0, 1, 2, 3  # column kinds: float scalars, float64 1-D arrays of one length, pickle, JSON

try:
    import orjson as _orjson
except ImportError:  # pragma: no cover
    _orjson = None


class _Topic:
    __slots__ = ("idx", "cls", "key", "get", "names", "mutable", "samples", "snap")

    def __init__(self, idx: int, cls: type | None, key: type) -> None:
        self.idx = idx
        self.cls = cls  # the sample dataclass, None for dict samples
        self.key = key  # the class log_sample was called with
        self.get = None
        self.names: tuple[str, ...] = ()
        self.mutable: tuple[int, ...] = ()
        self.samples: list = []  # queued since the last batch
        self.snap = None  # sample -> (sample, copies of its dict/list/set fields)
        if cls is not None:
            fields = dataclasses.fields(cls)
            self.names = tuple(f.name for f in fields)
            self.get = operator.attrgetter(*self.names) if len(self.names) > 1 else None
            if snapshot_for(cls) is not None:  # dict/list/set fields: copied at log time
                import typing

                hints = typing.get_type_hints(cls)
                self.mutable = tuple(i for i, n in enumerate(self.names)
                                     if typing.get_origin(hints.get(n)) in (dict, list, set)
                                     or hints.get(n) in (dict, list, set))
                if self.mutable:
                    items = ", ".join(f"_copy(s.{self.names[i]})" for i in self.mutable)
                    ns: dict[str, Any] = {"_copy": _copy}
                    exec(f"def _snap(s):\n    return (s, ({items},))\n", ns)  # noqa: S102 - field names only
                    self.snap = ns["_snap"]


def _copy(v: Any) -> Any:
    return v.copy() if isinstance(v, (dict, list, set)) else v


_F64 = np.dtype(np.float64)
_DTYPE = operator.attrgetter("dtype")
_TOBYTES = np.ndarray.tobytes


def _pack_column(col: tuple) -> tuple[int, Any]:
    """One field of n samples: float scalars and same-length float64 1-D arrays as raw bytes; other values
    as JSON when that gives the logger's own JSON (orjson: NaN -> null, tuple -> list), else pickled."""
    types = set(map(type, col))
    if types == {float}:
        return _F, np.array(col, dtype=np.float64).tobytes()
    if types == {np.ndarray}:
        try:
            lens = set(map(len, col))
        except TypeError:  # a 0-d array
            lens = set()
        if len(lens) == 1 and set(map(_DTYPE, col)) == {_F64}:
            k = lens.pop()
            raw = b"".join(map(_TOBYTES, col))
            if len(raw) == 8 * k * len(col):  # 1-D (a 2-D array of the same len has more bytes)
                return _A, (k, raw)
    elif _orjson is not None and not (types & {float, np.ndarray, bytes, bytearray, set, frozenset}):
        try:
            return _J, _orjson.dumps(list(col))
        except TypeError:
            pass
    return _P, pickle.dumps(list(col), protocol=pickle.HIGHEST_PROTOCOL)


def _unpack_column(kind: int, data: Any, n: int) -> list:
    if kind == _F:
        return np.frombuffer(data, dtype=np.float64).tolist()
    if kind == _A:
        k, raw = data
        if k == 0:
            return [np.zeros(0) for _ in range(n)]
        return list(np.frombuffer(raw, dtype=np.float64).reshape(n, k).copy())
    if kind == _J:
        return _orjson.loads(data)
    return pickle.loads(data)  # noqa: S301 - our own pipe from our own parent process


def _read_exact(fd: int, n: int) -> bytes | None:
    parts = []
    while n:
        b = os.read(fd, min(n, 1 << 20))
        if not b:
            return None
        parts.append(b)
        n -= len(b)
    return b"".join(parts)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _main(rfd: int, wfd: int) -> int:
    """The writer process: the first message is ("open", path, McapLogger kwargs); then batches until EOF."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    hdr = _read_exact(rfd, _LEN.size)
    body = _read_exact(rfd, _LEN.unpack(hdr)[0]) if hdr else None
    if body is None:
        return 1
    _kind, path, kw = pickle.loads(body)  # noqa: S301 - our own parent process
    try:
        lg = McapLogger(path, **kw)
    except BaseException as exc:  # noqa: BLE001 - reported to the parent
        _write_all(wfd, pickle.dumps(("error", 0, [], f"{type(exc).__name__}: {exc}")))
        return 1
    topics: dict[int, tuple[str, type | None]] = {}
    writers: dict[int, Any] = {}
    err = None
    try:
        while True:
            hdr = _read_exact(rfd, _LEN.size)
            if hdr is None:
                break
            body = _read_exact(rfd, _LEN.unpack(hdr)[0])
            if body is None:
                break
            msg = pickle.loads(body)  # noqa: S301 - our own parent process
            kind = msg[0]
            if kind == "batch":
                _, new, order, times, groups = msg
                for idx, topic, cls in new:
                    topics[idx] = (topic, cls)
                its = {}
                for idx, n, payload in groups:
                    topic, cls = topics[idx]
                    if cls is None:
                        its[idx] = iter(pickle.loads(payload))  # noqa: S301
                    else:
                        cols = [_unpack_column(k, d, n) for k, d in payload]
                        its[idx] = iter([cls(*vals) for vals in zip(*cols, strict=True)])
                nxt = {idx: it.__next__ for idx, it in its.items()}
                log = lg.log_sample
                for idx, t in zip(np.frombuffer(order, dtype=np.uint16).tolist(),
                                  np.frombuffer(times, dtype=np.float64).tolist(), strict=True):
                    log(topics[idx][0], nxt[idx](), t)
            elif kind == "window":  # a window of the closed loop's deferred log (quadlink.sim.tick_log)
                _, key, config, window = msg
                write = writers.get(key)
                if write is None:
                    write = writers[key] = lg.window_writer(config)
                write(window)
            elif kind == "call":
                _, name, args, kwargs = msg
                getattr(lg, name)(*args, **kwargs)
            elif kind == "close":
                break
    except BaseException:  # noqa: BLE001 - the file is still finished below
        err = traceback.format_exc()
    lg.close()
    _write_all(wfd, pickle.dumps(("closed", lg.message_count, lg.topics, err)))
    return 0 if err is None else 1


class ProcessLogger:
    """Drop-in for ``McapLogger`` on the sim path (``log_sample``, ``log_event``, ``log_text``,
    ``log_json``, ``add_metadata``, ``add_attachment``, ``flush``, ``close``), writing in a child.

    ``message_count`` and ``topics`` are the child's figures once closed (before: what was queued).
    """

    def __init__(self, path: str | Path, *, batch: int = 2048, **kw: Any) -> None:
        self.path = Path(path)
        self._batch = max(1, int(batch))
        try:  # the file is created here, so a bad path fails now, in the caller
            open(self.path, "wb").close()  # noqa: SIM115
        except OSError as exc:
            raise LoggerError(f"cannot write {self.path}: {exc.strerror}") from None
        r1, w1 = os.pipe()  # parent -> child
        r2, w2 = os.pipe()  # child -> parent (final counts)
        # os._exit once the file is finished and reported: the interpreter's teardown (~20 ms) is not waited for
        code = ("import os, sys, json; sys.path[:0] = json.loads(sys.argv[3]); "
                "from quadlink.log.procwriter import _main; rc = _main(int(sys.argv[1]), int(sys.argv[2])); "
                "sys.stdout.flush(); sys.stderr.flush(); os._exit(rc)")
        try:
            # a fresh interpreter, not a fork: a forked parent pays a copy-on-write fault per touched page;
            # its own session: a Ctrl-C on the terminal reaches the parent, which then closes the pipe
            self._proc = subprocess.Popen([sys.executable, "-c", code, str(r1), str(w2), json.dumps(sys.path)],
                                          pass_fds=(r1, w2), stdin=subprocess.DEVNULL, start_new_session=True)
        except OSError as exc:
            for fd in (r1, w1, r2, w2):
                os.close(fd)
            raise LoggerError(f"cannot start the writer process: {exc}") from None
        os.close(r1)
        os.close(w2)
        self._w, self._r = w1, r2
        self._error: str | None = None
        self._dropped = 0
        self._order: list[int] = []  # topic index per queued message, in call order
        self._times: list[float] = []
        try:  # room for several batches: the loop blocks only when the writer is that far behind
            import fcntl

            fcntl.fcntl(w1, getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)
        except (ImportError, OSError):
            pass
        self._topics: dict[str, _Topic] = {}
        self._new: list[tuple[int, str, type | None]] = []
        self._closed = False
        self._in_write = False
        self._pending_signal = 0
        self._n = 0
        self._next_idx = 0
        self._final: tuple[int, list[str]] | None = None
        self._n_windows = 0
        self._close_hooks: list[Any] = []
        kw.setdefault("batch", 512)
        self._outq: queue.Queue = queue.Queue(maxsize=_QUEUE)
        self._sender = threading.Thread(target=self._send_loop, name="log-pipe", daemon=True)
        self._sender.start()
        self._send(("open", str(self.path), kw))

    # ------------------------------------------------------------------ hot path
    def log_sample(self, topic: str, sample: Any, log_time_s: float) -> None:
        """Queue ``sample`` (a frozen sample dataclass, or a JSON-able dict) for ``topic`` at ``log_time_s``."""
        tp = self._topics.get(topic)
        if tp is None or sample.__class__ is not tp.key:
            tp = self._register(topic, sample)
        if tp.snap is not None:
            sample = tp.snap(sample)
        elif tp.cls is None:
            sample = dict(sample)
        tp.samples.append(sample)
        self._times.append(log_time_s)
        q = self._order
        q.append(tp.idx)
        if len(q) >= self._batch:
            self._send_batch()

    def _register(self, topic: str, sample: Any) -> _Topic:
        cls = sample.__class__ if dataclasses.is_dataclass(sample) else None
        if cls is None and not isinstance(sample, dict):
            raise LoggerError(f"{topic}: log_sample takes a sample dataclass or a dict, not {type(sample).__name__}")
        if topic in self._topics:  # another class on a known topic: flush, then re-declare under a new index
            self._send_batch()
        if self._next_idx > 0xFFFF:
            raise LoggerError("more than 65535 topics")
        tp = _Topic(self._next_idx, cls, sample.__class__)
        self._next_idx += 1
        self._topics[topic] = tp
        self._new.append((tp.idx, topic, cls))
        return tp

    def _send_batch(self) -> None:
        q = self._order
        if not q and not self._new:
            return
        times = self._times
        self._order, self._times = [], []
        packed = []
        for tp in self._topics.values():
            ss = tp.samples
            if not ss:
                continue
            tp.samples = []
            if tp.cls is None:
                packed.append((tp.idx, len(ss), pickle.dumps(ss, protocol=pickle.HIGHEST_PROTOCOL)))
                continue
            if tp.mutable:
                copies = [c for _s, c in ss]
                ss = [s for s, _c in ss]
            rows = list(map(tp.get, ss)) if tp.get is not None else [(getattr(s, tp.names[0]),) for s in ss]
            cols = list(zip(*rows, strict=True))
            if tp.mutable:
                for j, i in enumerate(tp.mutable):
                    cols[i] = tuple(c[j] for c in copies)
            packed.append((tp.idx, len(ss), [_pack_column(c) for c in cols]))
        new, self._new = self._new, []
        self._n += len(q)
        self._send(("batch", new, np.array(q, dtype=np.uint16).tobytes(), np.array(times, dtype=np.float64).tobytes(),
                    packed))

    def _send(self, msg: tuple) -> None:
        """Pickle ``msg`` here (the order of calls is the order of messages) and queue it for the sender thread,
        which writes the pipe: the loop never waits for a writer process that is starting or busy (up to
        ``_QUEUE`` messages ahead; then it waits)."""
        if self._error is not None:
            self._dropped += len(msg[2]) // 2 if msg[0] == "batch" else 0
            return
        self._in_write = True
        try:
            data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
            self._outq.put(data)
        finally:
            self._in_write = False
        if self._pending_signal:
            signum, self._pending_signal = self._pending_signal, 0
            self.close()
            from quadlink.log.writer import _raise_for

            _raise_for(signum)

    def _send_loop(self) -> None:
        """The sender thread: length-prefixed messages to the pipe (os.write releases the GIL)."""
        while True:
            data = self._outq.get()
            try:
                if data is None:
                    return
                if self._error is not None:
                    continue
                _write_all(self._w, _LEN.pack(len(data)))
                _write_all(self._w, data)
            except OSError as exc:  # the writer died: never crash the running loop; close() raises
                self._error = f"writer process for {self.path} died ({exc})"
            finally:
                self._outq.task_done()

    def sync(self) -> None:
        """Wait until everything logged so far is in the pipe (from there a SIGKILL of this process loses
        nothing: the writer finishes the file on EOF)."""
        self._send_batch()
        self._outq.join()

    def _call(self, name: str, *args: Any, **kwargs: Any) -> None:
        if self._closed:
            return
        self._send_batch()
        self._send(("call", name, args, kwargs))

    # ------------------------------------------------------------------ the closed loop's windows
    def window_writer(self, config: dict[str, Any]) -> Any:
        """``write(window)``: the window is pickled to the writer process, which writes it with
        ``McapLogger.window_writer(config)`` — ranking, encoding, compression and the file on the other core."""
        key = self._n_windows
        self._n_windows += 1

        def write(window: dict[str, Any]) -> None:
            if self._closed:
                self._dropped += 1
                return
            self._send_batch()  # JSON samples queued before the window keep their place
            self._send(("window", key, config, window))

        return write

    def add_close_hook(self, fn: Any) -> None:
        """``fn()`` runs first in ``close()`` (a deferred producer's last window)."""
        self._close_hooks.append(fn)

    def remove_close_hook(self, fn: Any) -> None:
        if fn in self._close_hooks:
            self._close_hooks.remove(fn)

    # ------------------------------------------------------------------ rest of the McapLogger API
    def log_event(self, event: Any, log_time_s: float | None = None) -> None:
        self._call("log_event", dict(event) if isinstance(event, dict) else event, log_time_s)

    def log_text(self, message: str, **kw: Any) -> None:
        self._call("log_text", message, **kw)

    def log_json(self, topic: str, obj: dict, log_time_s: float, **kw: Any) -> None:
        self._call("log_json", topic, obj, log_time_s, **kw)

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        self._call("add_metadata", name, data)

    def add_attachment(self, name: str, data: bytes, media_type: str | None = None, time_s: float = 0.0) -> None:
        self._call("add_attachment", name, bytes(data), media_type, time_s)

    def flush(self) -> None:
        self._call("flush")

    @property
    def message_count(self) -> int:
        return self._final[0] if self._final else self._n + len(self._order)

    @property
    def topics(self) -> list[str]:
        return list(self._final[1]) if self._final else list(self._topics)

    def _recv(self) -> tuple | None:
        chunks = []
        while True:
            b = os.read(self._r, 1 << 16)
            if not b:
                break
            chunks.append(b)
            try:
                return pickle.loads(b"".join(chunks))  # noqa: S301 - our own child
            except (pickle.UnpicklingError, EOFError):
                continue
        return None

    def _reap(self) -> int:
        for fd in (self._w, self._r):
            try:
                os.close(fd)
            except OSError:
                pass
        return self._proc.wait()

    def close(self) -> None:
        """Send the last batch, let the child finish the file (summary, fsync) and wait for it."""
        if self._closed:
            return
        hooks, self._close_hooks = self._close_hooks, []
        for fn in hooks:  # a deferred producer's pending window
            try:
                fn()
            except Exception as exc:  # noqa: BLE001 - the file must still be finished
                self._error = self._error or f"a deferred producer failed at close: {exc!r}"
        self._send_batch()
        self._send(("close",))
        self._closed = True
        self._outq.put(None)
        self._sender.join()
        os.close(self._w)
        self._w = -1
        final = self._recv()
        code = self._reap()
        if final:
            self._final = (final[1], final[2])
            if final[3]:
                raise LoggerError(f"writer process for {self.path} failed: {final[3]}")
        if self._error:
            raise LoggerError(f"{self._error}; {self._dropped} messages dropped")
        if code != 0:
            raise LoggerError(f"writer process for {self.path} exited with {code}")

    def __enter__(self) -> ProcessLogger:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            if not self._closed and not sys.is_finalizing():
                self.close()
        except Exception:  # noqa: BLE001
            pass
