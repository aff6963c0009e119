"""quadlink's own thrust-stand MCAP logs: write and read.

Channels (JSON message encoding, jsonschema schemas):

- ``/thrust_stand/sample`` — one load-cell sample: ``{time_s, cmd_us, thrust_n, torque_nm}`` (torque may
  be null), the command being the one applied at that instant.
- ``/thrust_stand/command`` — every ESC command sent: ``{time_s, cmd_us}`` (also the only channel of a
  hardware run, where the load cell is recorded by the stand's own software).

The reader is tolerant: any topic ending in ``thrust_stand/sample`` (or ``.../command``), missing or
null fields (NaN), ``pwm_us`` for ``cmd_us``, and the message log time when ``time_s`` is absent.
Metadata record ``quadlink.thrust_stand`` (string map) carries the run's settings (for a simulated run,
the true motor model as JSON under ``true_model``).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import IO

import numpy as np

from calibration.readers import RecordError, ThrustRecord, finalize_record

SAMPLE_TOPIC = "/thrust_stand/sample"
COMMAND_TOPIC = "/thrust_stand/command"
METADATA_NAME = "quadlink.thrust_stand"

_SAMPLE_SCHEMA = {
    "type": "object",
    "title": "quadlink.ThrustStandSample",
    "properties": {
        "time_s": {"type": "number"},
        "cmd_us": {"type": "number"},
        "thrust_n": {"type": ["number", "null"]},
        "torque_nm": {"type": ["number", "null"]},
    },
    "required": ["time_s", "cmd_us", "thrust_n"],
}
_COMMAND_SCHEMA = {
    "type": "object",
    "title": "quadlink.ThrustStandCommand",
    "properties": {"time_s": {"type": "number"}, "cmd_us": {"type": "number"}},
    "required": ["time_s", "cmd_us"],
}


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


class ThrustStandMcapWriter:
    """Write thrust-stand samples and commands to an MCAP file (use as a context manager)."""

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, wall_clock: bool = False):
        from mcap.writer import Writer

        self._fh: IO[bytes] = open(path, "wb")
        self._w = Writer(self._fh)
        self._w.start(profile="", library="quadlink.calibration")
        sid = self._w.register_schema("quadlink.ThrustStandSample", "jsonschema", json.dumps(_SAMPLE_SCHEMA).encode())
        cid = self._w.register_schema("quadlink.ThrustStandCommand", "jsonschema",
                                      json.dumps(_COMMAND_SCHEMA).encode())
        self._sample_ch = self._w.register_channel(SAMPLE_TOPIC, "json", sid)
        self._cmd_ch = self._w.register_channel(COMMAND_TOPIC, "json", cid)
        self._t0_ns = time.time_ns() if wall_clock else 0
        if metadata:
            self._w.add_metadata(METADATA_NAME, {k: str(v) for k, v in metadata.items()})
        self.closed = False

    def _log_ns(self, time_s: float) -> int:
        return self._t0_ns + max(0, int(round(time_s * 1e9)))

    def write_sample(self, time_s: float, cmd_us: float, thrust_n: float, torque_nm: float | None = None) -> None:
        msg = {"time_s": float(time_s), "cmd_us": float(cmd_us), "thrust_n": _num(thrust_n),
               "torque_nm": _num(torque_nm)}
        ns = self._log_ns(time_s)
        self._w.add_message(self._sample_ch, ns, json.dumps(msg).encode(), ns)

    def write_command(self, time_s: float, cmd_us: float) -> None:
        ns = self._log_ns(time_s)
        self._w.add_message(self._cmd_ch, ns, json.dumps({"time_s": float(time_s), "cmd_us": float(cmd_us)}).encode(),
                            ns)

    def close(self) -> None:
        if not self.closed:
            self._w.finish()
            self._fh.close()
            self.closed = True

    def __enter__(self) -> ThrustStandMcapWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _iter_json(path: str | Path, suffix: str):
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            for _schema, channel, message in reader.iter_messages():
                if not channel.topic.endswith(suffix) or channel.message_encoding.lower() != "json":
                    continue
                try:
                    d = json.loads(message.data)
                except (ValueError, UnicodeDecodeError):
                    continue  # counted as dropped by the caller through the missing row
                if isinstance(d, dict):
                    yield d, message.log_time
    except (McapError, OSError, ValueError) as exc:
        raise RecordError(f"{Path(path).name}: not a readable MCAP file: {exc}") from None


def _field(d: dict, *names: str) -> float:
    for n in names:
        v = d.get(n)
        if v is not None:
            try:
                return float(v)
            except (TypeError, ValueError):
                return math.nan
    return math.nan


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``quadlink.thrust_stand`` metadata record (empty when absent)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            for md in make_reader(fh).iter_metadata():
                if md.name == METADATA_NAME:
                    return dict(md.metadata)
    except Exception:  # noqa: BLE001 - metadata is optional; a broken summary is not fatal
        return {}
    return {}


def read_mcap(path: str | Path) -> ThrustRecord:
    """Read ``/thrust_stand/sample`` messages into a ThrustRecord (command in µs)."""
    rows = []
    for d, log_ns in _iter_json(path, "thrust_stand/sample"):
        t = _field(d, "time_s", "t_s", "timestamp_s")
        if not math.isfinite(t):
            t = log_ns * 1e-9
        rows.append((t, _field(d, "cmd_us", "pwm_us"), _field(d, "thrust_n"), _field(d, "torque_nm")))
    if not rows:
        raise RecordError(f"{Path(path).name}: no '{SAMPLE_TOPIC}' messages")
    a = np.array(rows, dtype=float)
    a = a[np.argsort(a[:, 0], kind="stable")]
    torque = a[:, 3] if np.isfinite(a[:, 3]).any() else None
    columns = {"time": f"{SAMPLE_TOPIC}.time_s", "cmd": f"{SAMPLE_TOPIC}.cmd_us",
               "thrust": f"{SAMPLE_TOPIC}.thrust_n", "torque": f"{SAMPLE_TOPIC}.torque_nm"}
    return finalize_record(str(path), a[:, 0], a[:, 1], a[:, 2], torque, "us", columns, "mcap",
                           meta=read_metadata(path))


def read_command_log(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(time_s, cmd_us) of the ``/thrust_stand/command`` messages, sorted by time."""
    rows = [(_field(d, "time_s"), _field(d, "cmd_us", "pwm_us")) for d, _ in _iter_json(path, "thrust_stand/command")]
    a = np.array([r for r in rows if all(math.isfinite(x) for x in r)], dtype=float).reshape(-1, 2)
    if a.shape[0] == 0:
        raise RecordError(f"{Path(path).name}: no '{COMMAND_TOPIC}' messages")
    a = a[np.argsort(a[:, 0], kind="stable")]
    return a[:, 0], a[:, 1]
