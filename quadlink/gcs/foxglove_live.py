"""Live Foxglove: the MCAP log's topics served over a WebSocket (``quadlink sim --foxglove [PORT]``).

:class:`FoxgloveSink` has the logger interface the closed loop calls (``log_sample(topic, sample, t)``,
``log_event(event)``, ``close()``), so a run publishes to a file and a live viewer at once through
:class:`Tee`. Topics, schema names, JSON encoding and ``/tf`` (``foxglove.FrameTransform``, world ENU
<- base_link FLU, converted as the MCAP writer does) are those of :mod:`quadlink.log.writer`.

The server is foxglove-sdk's (``pip install foxglove-sdk``) on 127.0.0.1; it speaks the
``foxglove.sdk.v1`` WebSocket subprotocol that current Foxglove apps (desktop and web) use: open
"Open connection" -> "Foxglove WebSocket" -> ``ws://127.0.0.1:PORT``. Messages are published with
their simulated log time; a channel without subscribers costs one check and no encoding.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from quadlink.log import schemas as S
from quadlink.log.writer import McapLogger, encode_json

DEFAULT_PORT = 8765


def sim_topics() -> dict[str, type]:
    """The closed loop's sample topics and their sample types (``quadlink.sim.runner``)."""
    from quadlink.samples import (
        BaroSample,
        EscCommand,
        GpsSample,
        ImuSample,
        MagSample,
        MotorThrusts,
        RangeSample,
        Setpoint,
        StateEstimate,
        TruthState,
        Wrench,
    )

    return {"/truth/state": TruthState, "/sensors/imu": ImuSample, "/sensors/range": RangeSample,
            "/sensors/baro": BaroSample, "/sensors/mag": MagSample, "/sensors/gps": GpsSample,
            "/estimate/state": StateEstimate, "/control/setpoint": Setpoint, "/control/wrench": Wrench,
            "/motors/thrust": MotorThrusts, "/motors/command": EscCommand}


class FoxgloveUnavailable(RuntimeError):
    """foxglove-sdk is not installed."""


def _import_foxglove():
    try:
        import foxglove
    except ImportError:
        raise FoxgloveUnavailable("live Foxglove needs foxglove-sdk: pip install foxglove-sdk") from None
    return foxglove


class FoxgloveSink:
    """A foxglove-sdk WebSocket server (own context) publishing quadlink samples by topic."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", name: str = "quadlink",
                 tf: bool = True, topics: dict[str, type] | None = None) -> None:
        fg = _import_foxglove()
        import logging

        lg = logging.getLogger("foxglove")  # the SDK logs through Python logging per message at debug level:
        if lg.level == logging.NOTSET:  # keep it at warnings unless the user chose a level
            lg.setLevel(logging.WARNING)
        self._fg = fg
        self.context = fg.Context()
        self.server = fg.start_server(name=name, host=host, port=port, context=self.context)
        self.port = int(self.server.port)
        self.host = host
        self.tf = tf
        self._channels: dict[str, Any] = {}
        self.published = 0
        self._closed = False
        # Channels known up front are advertised to a client when it connects, so a viewer opened before
        # (or during) the run sees every topic at once; ``topics`` None = the closed loop's topics.
        for topic, cls in (sim_topics() if topics is None else topics).items():
            self._channel(topic, f"quadlink.{cls.__name__}", S.dataclass_schema(cls))
        if tf:
            self._channel("/tf", "foxglove.FrameTransform", S.FOXGLOVE_FRAME_TRANSFORM)
        self._channel("/events", "quadlink.Event", S.EVENT)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _channel(self, topic: str, schema_name: str, schema: dict) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            fg = self._fg
            sch = fg.Schema(name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode())
            ch = self._channels[topic] = fg.Channel(topic, schema=sch, message_encoding="json", context=self.context)
        return ch

    def _schema_for(self, topic: str, sample: Any) -> tuple[str, dict]:
        cls = type(sample)
        if dataclasses.is_dataclass(cls):
            return f"quadlink.{cls.__name__}", S.dataclass_schema(cls)
        if topic == "/events":
            return "quadlink.Event", S.EVENT
        return "object", S.GENERIC_OBJECT

    def log_sample(self, topic: str, sample: Any, log_time_s: float) -> None:
        """Publish ``sample`` (a sample dataclass or a JSON-able dict) on ``topic`` at ``log_time_s`` [s]."""
        if self._closed:
            return
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channel(topic, *self._schema_for(topic, sample))
        t_ns = int(log_time_s * 1e9 + 0.5) if log_time_s > 0 else 0
        if ch.has_sinks():
            ch.log(bytes(encode_json(sample)), log_time=t_ns)
            self.published += 1
        if self.tf and topic == "/truth/state" and hasattr(sample, "quat_wxyz") and hasattr(sample, "state"):
            tfc = self._channels.get("/tf") or self._channel("/tf", "foxglove.FrameTransform",
                                                             S.FOXGLOVE_FRAME_TRANSFORM)
            if tfc.has_sinks():
                msg = McapLogger._tf_msg(log_time_s, sample.state[:3], sample.quat_wxyz, "base_link")
                tfc.log(bytes(encode_json(msg)), log_time=t_ns)
                self.published += 1

    def log_event(self, event: Any, log_time_s: float | None = None) -> None:
        if log_time_s is None:
            t = event.get("time_s") if isinstance(event, dict) else getattr(event, "time_s", None)
            log_time_s = float(t) if isinstance(t, (int, float)) and t == t else 0.0
        self.log_sample("/events", event, log_time_s)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.server.stop()


class Tee:
    """Forward every logger call to several sinks (e.g. the MCAP logger and a :class:`FoxgloveSink`).

    A sink that raises is dropped (and reported in ``errors``) so a viewer never stops the run."""

    def __init__(self, *sinks: Any) -> None:
        self.sinks = [s for s in sinks if s is not None]
        self.errors: list[str] = []

    def _each(self, name: str, *a: Any) -> None:
        for s in list(self.sinks):
            try:
                getattr(s, name)(*a)
            except Exception as exc:  # noqa: BLE001
                self.sinks.remove(s)
                self.errors.append(f"{type(s).__name__}.{name}: {exc}")

    def log_sample(self, topic: str, sample: Any, log_time_s: float) -> None:
        self._each("log_sample", topic, sample, log_time_s)

    def log_event(self, event: Any, log_time_s: float | None = None) -> None:
        self._each("log_event", event, log_time_s)

    def close(self) -> None:
        for s in self.sinks:
            s.close()


def open_live_logger(port: int, logger: Any = None, stream: Any = None) -> Tee:
    """A :class:`Tee` of ``logger`` (may be None) and a new :class:`FoxgloveSink` on ``port``; prints the
    URL on ``stream`` (default stderr). No foxglove-sdk or a busy port -> ``UsageError``."""
    import sys

    from quadlink.cli.main import UsageError

    try:
        sink = FoxgloveSink(port)
    except FoxgloveUnavailable as exc:
        raise UsageError(str(exc)) from None
    except (RuntimeError, OSError, ValueError, OverflowError) as exc:
        raise UsageError(f"--foxglove {port}: cannot serve: {exc}") from None
    print(f"foxglove: live on {sink.url} (Foxglove app: Open connection -> Foxglove WebSocket, "
          "protocol foxglove.sdk.v1)", file=stream if stream is not None else sys.stderr, flush=True)
    return Tee(logger, sink)
