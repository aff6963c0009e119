"""Deterministic replay: feed a log's recorded estimator/controller inputs through the CURRENT code.

Messages are read in the order they were logged (``quadlink sim`` logs each input before the outputs
that depend on it): file order, or — when the log has CDR row channels, which are written in blocks — the
writer's global MCAP sequence. The pipeline (``ReplayPipeline``) consumes:

* ``/sensors/imu`` -> ``estimator.predict``; other ``/sensors/*`` -> ``estimator.update``
  (or, for a live run without ``/sensors/*``, the samples decoded from ``/mavlink/<link>/in``);
* a recorded ``/estimate/state`` -> the pipeline's current ``estimator.estimate()`` (same log time);
* ``/control/setpoint`` -> controller(latest estimate, setpoint) -> ``Mixer.allocate`` ->
  ``MotorInverse.command``, producing ``/control/wrench``, ``/motors/thrust`` and ``/motors/command``
  at the setpoint's log time. Before arming (log time < first recorded ``/control/wrench``, or the
  metadata's ``arm_time_s``) only the idle ``/motors/command`` is produced, and the controller is
  ``reset()`` when it arms — the same schedule as ``quadlink.sim.runner.ClosedLoop``.

``--check`` compares recomputed and recorded messages of the same topic and log time, field by field
on their decoded JSON (so NaN/None and float round-trips are identical to the file's): exit 1 with the
topic, first divergent time, field and largest error when any differs beyond the tolerance.

Metadata keys the pipeline is built from (record ``quadlink``): ``airframe`` (name; an attached
``airframe*.toml`` wins), ``estimator``, ``estimator_config``, ``controller``, ``controller_config``,
``control_hz``, optional ``arm_time_s``, ``idle_us``.
"""

from __future__ import annotations

import dataclasses
import math
import time
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from quadlink import samples as qs
from quadlink.log.reader import LogContents, LogError, read_log
from quadlink.log.writer import encoder_for
from sitl.mocap import PositionSample

try:
    import orjson

    _loads = orjson.loads
except ImportError:  # pragma: no cover
    import json

    _loads = json.loads

TOPIC_TYPES: dict[str, type] = {
    "/sensors/imu": qs.ImuSample, "/sensors/range": qs.RangeSample, "/sensors/baro": qs.BaroSample,
    "/sensors/mag": qs.MagSample, "/sensors/gps": qs.GpsSample, "/truth/state": qs.TruthState,
    "/estimate/state": qs.StateEstimate, "/control/setpoint": qs.Setpoint, "/control/wrench": qs.Wrench,
    "/motors/thrust": qs.MotorThrusts, "/motors/command": qs.EscCommand,
    "/sensors/mocap": PositionSample,
}
CHECK_TOPICS = ("/estimate/state", "/control/wrench", "/motors/thrust", "/motors/command")


# ------------------------------------------------------------------ dict -> sample
def _field_decoder(tp: Any):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    optional = origin in (typing.Union, __import__("types").UnionType) and type(None) in args
    base = next((a for a in args if a is not type(None)), tp) if optional else tp
    if base is np.ndarray:
        def dec(v):
            if v is None:
                return None if optional else np.zeros(0)
            return np.array([math.nan if x is None else x for x in v], dtype=float)
        return dec
    if base is float:
        return lambda v: math.nan if v is None else float(v)
    if base is int:
        return lambda v: 0 if v is None else int(v)
    if base is bool:
        return lambda v: bool(v)
    if typing.get_origin(base) is tuple:
        return lambda v: tuple(v or ())
    if typing.get_origin(base) is dict:
        return lambda v: {k: (math.nan if x is None else x) for k, x in (v or {}).items()}
    return lambda v: v


_DECODERS: dict[type, dict[str, Any]] = {}
_FAST: dict[type, Any] = {}


def _fast_decoder(cls: type, decs: dict[str, Any]) -> Any:
    """``d -> cls(...)`` when ``d`` has exactly the dataclass's init fields (what the logger writes):
    float fields inline, float arrays by one ``np.array(v, dtype=float)`` (None -> NaN, as ``_field_decoder``),
    other fields through their decoder; None (use the generic path) for any other key set."""
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init]
    if len(fields) != len(dataclasses.fields(cls)):
        return None
    args = []
    for f in fields:
        tp = hints[f.name]
        if tp is float:
            args.append(f"(_nan if d[{f.name!r}] is None else float(d[{f.name!r}]))")
        elif tp is np.ndarray:
            args.append(f"(_z() if d[{f.name!r}] is None else _arr(d[{f.name!r}], dtype=float))")
        else:
            args.append(f"_decs[{f.name!r}](d[{f.name!r}])")
    src = (f"def _dec(d):\n    if len(d) != {len(fields)}:\n        return None\n"
           f"    try:\n        return _cls({', '.join(args)})\n    except (KeyError, TypeError, ValueError):\n"
           f"        return None\n")
    ns: dict[str, Any] = {"_cls": cls, "_nan": math.nan, "_arr": np.array, "_z": lambda: np.zeros(0), "_decs": decs}
    exec(src, ns)  # noqa: S102 - generated from dataclass field names only
    return ns["_dec"]


def sample_from_dict(topic: str, d: dict) -> Any:
    """The sample dataclass of ``topic`` rebuilt from its logged JSON (None -> NaN); None if unknown."""
    cls = TOPIC_TYPES.get(topic)
    if cls is None:
        return None
    decs = _DECODERS.get(cls)
    if decs is None:
        hints = typing.get_type_hints(cls)
        decs = {f.name: _field_decoder(hints[f.name]) for f in dataclasses.fields(cls)}
        _DECODERS[cls] = decs
        _FAST[cls] = _fast_decoder(cls, decs)
    fast = _FAST[cls]
    if fast is not None:
        out = fast(d)
        if out is not None:
            return out
    kw = {k: dec(d[k]) for k, dec in decs.items() if k in d}
    try:
        return cls(**kw)
    except TypeError as exc:
        raise LogError(f"{topic}: message does not fit {cls.__name__}: {exc}") from None


def sample_to_dict(sample: Any) -> dict:
    """The JSON-decoded form of a sample exactly as the logger writes it."""
    return _loads(encoder_for(type(sample))(sample))


# ------------------------------------------------------------------ pipeline
class ReplayPipeline(Protocol):
    """Stages fed from a log. ``feed`` returns the outputs it produced: [(topic, sample)]."""

    def feed(self, topic: str, sample: Any, log_time_s: float) -> list[tuple[str, Any]]: ...


@dataclass
class StagePipeline:
    """Estimator -> controller -> mixer -> motor inverse, scheduled like ``ClosedLoop`` (module doc)."""

    estimator: Any
    controller: Any
    mixer: Any
    inverse: Any
    n_rotors: int
    idle_us: float
    arm_time_s: float = math.inf
    armed: bool = False
    _latest: Any = None  # estimate() since the last input (estimate() is a pure read of the filter)

    def _estimate(self) -> Any:
        if self._latest is None:
            self._latest = self.estimator.estimate()
        return self._latest

    def feed(self, topic: str, sample: Any, log_time_s: float) -> list[tuple[str, Any]]:
        if topic == "/sensors/imu":
            self._latest = None
            self.estimator.predict(sample)
            return []
        if topic.startswith("/sensors/"):
            self._latest = None
            self.estimator.update(sample)
            return []
        if topic == "/estimate/state":
            return [("/estimate/state", self._estimate())]
        if topic == "/control/setpoint":
            t = log_time_s
            latest = self._estimate()
            if not self.armed and t >= self.arm_time_s - 1e-12 and latest.healthy:
                self.armed = True
                self.controller.reset()
            if not self.armed:
                return [("/motors/command", qs.EscCommand(sample.time_s, np.full(self.n_rotors, self.idle_us)))]
            w = self.controller.update(latest, sample)
            thrusts = self.mixer.allocate(w)
            cmd = self.inverse.command(thrusts)
            return [("/control/wrench", w), ("/motors/thrust", thrusts), ("/motors/command", cmd)]
        return []


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def airframe_from_log(meta: dict, contents: LogContents):
    """The airframe the run's controller believed: an attached ``airframe*.toml``, else by name."""
    from sitl.airframe import airframe_from_dict, load_airframe

    for name, data in contents.attachments.items():
        if name.endswith(".toml") and name.startswith("airframe"):
            return airframe_from_dict(tomllib.loads(data.decode()), source=f"<log attachment {name}>")
    return load_airframe(meta.get("airframe") or "quad_x_450")


def pipeline_from_metadata(meta: dict, contents: LogContents, *, overrides: dict | None = None,
                           arm_time_s: float | None = None) -> StagePipeline:
    """Build the stages with ``make_estimator``/``make_controller`` from the log's metadata (+ overrides)."""
    from quadlink.control import Mixer, MotorInverse, make_controller
    from quadlink.estimation import make_estimator

    meta = _merge(meta, overrides or {})
    af = airframe_from_log(meta, contents)
    est_name = meta.get("estimator", "ekf")
    est = make_estimator(est_name, airframe=af, config=meta.get("estimator_config") or None)
    ctrl = make_controller(meta.get("controller", "lqr"), af, config=meta.get("controller_config") or None,
                           rate_hz=float(meta.get("control_hz", 250.0)))
    arm = meta.get("arm_time_s", arm_time_s)
    return StagePipeline(est, ctrl, Mixer(af), MotorInverse(af), af.n_rotors,
                         float(meta.get("idle_us", af.motor.pwm_min_us)), math.inf if arm is None else float(arm))


# ------------------------------------------------------------------ comparison
def _diff(a: Any, b: Any, path: str) -> tuple[float, str]:
    """(largest scaled error, field) between a recorded and a recomputed JSON value."""
    if isinstance(a, dict) and isinstance(b, dict):
        worst, where = 0.0, ""
        for k in a.keys() | b.keys():
            if k not in a or k not in b:
                return math.inf, f"{path}.{k}"
            e, w = _diff(a[k], b[k], f"{path}.{k}" if path else k)
            if e > worst:
                worst, where = e, w
        return worst, where
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return math.inf, f"{path} (length {len(a)} vs {len(b)})"
        worst, where = 0.0, ""
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            e, w = _diff(x, y, f"{path}[{i}]")
            if e > worst:
                worst, where = e, w
        return worst, where
    if isinstance(a, bool) or isinstance(b, bool) or isinstance(a, str) or a is None or b is None:
        return (0.0, "") if a == b else (math.inf, path)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        d = abs(float(a) - float(b))
        return (d / max(1.0, abs(float(a))), path) if d else (0.0, "")
    return (0.0, "") if a == b else (math.inf, path)


@dataclass
class TopicCheck:
    recorded: int = 0
    replayed: int = 0
    compared: int = 0
    max_error: float = 0.0
    max_error_field: str = ""
    max_error_time_s: float | None = None
    first_divergence_s: float | None = None
    first_divergence_field: str = ""
    missing: int = 0  # recorded, not recomputed
    extra: int = 0  # recomputed, not recorded


@dataclass
class ReplayReport:
    path: str
    ok: bool
    checked: bool
    tolerance: float
    topics: dict[str, TopicCheck] = field(default_factory=dict)
    inputs: dict[str, int] = field(default_factory=dict)
    input_source: str = ""
    log_duration_s: float = 0.0
    wall_s: float = 0.0
    frames_sent: int = 0

    @property
    def speed_x(self) -> float | None:
        return self.log_duration_s / self.wall_s if self.wall_s > 0 else None

    def to_dict(self) -> dict:
        return {"path": self.path, "ok": self.ok, "checked": self.checked, "tolerance": self.tolerance,
                "input_source": self.input_source, "inputs": self.inputs, "log_duration_s": self.log_duration_s,
                "wall_s": self.wall_s, "speed_x": self.speed_x, "frames_sent": self.frames_sent,
                "topics": {k: dataclasses.asdict(v) for k, v in self.topics.items()}}

    def summary_lines(self) -> list[str]:
        lines = []
        for topic, c in self.topics.items():
            state = "ok" if (c.first_divergence_s is None and not c.missing and not c.extra) else "DIFFERS"
            line = (f"{topic:18s} {state:8s} recorded {c.recorded}, replayed {c.replayed}, "
                    f"largest error {c.max_error:.3g}" + (f" ({c.max_error_field} at t={c.max_error_time_s:.4f} s)"
                                                          if c.max_error and c.max_error_time_s is not None else ""))
            if c.first_divergence_s is not None:
                line += f"; first divergence t={c.first_divergence_s:.4f} s in {c.first_divergence_field}"
            if c.missing or c.extra:
                line += f"; {c.missing} recorded without replay, {c.extra} replayed without record"
            lines.append(line)
        return lines


def _mavlink_inputs(messages: list[tuple[str, float, dict]]) -> dict[int, list[tuple[str, Any]]]:
    """Sensor samples decoded from the inbound raw MAVLink of a live run, keyed by message index."""
    from pymavlink.dialects.v20 import ardupilotmega as dialect

    from quadlink.log.convert.tlog_in import IMU_PRIORITY, message_time_s, samples_from_mavlink

    mav = dialect.MAVLink(None)
    mav.robust_parsing = True
    decoded: list[tuple[int, float, Any]] = []
    for i, (topic, t, msg) in enumerate(messages):
        if topic.startswith("/mavlink/") and topic.endswith("/in") and "raw" in msg:
            for m in mav.parse_buffer(msg["raw"]) or []:
                if m.get_type() != "BAD_DATA":
                    decoded.append((i, t, m))
    present = {m.get_type() for _i, _t, m in decoded}
    src = next((s for s in IMU_PRIORITY if s in present), None)
    out: dict[int, list[tuple[str, Any]]] = {}
    for i, t, m in decoded:
        for topic, s in samples_from_mavlink(m, message_time_s(m, t)[0], src):  # the message's own boot time
            out.setdefault(i, []).append((topic, s))
    return out


def _metadata(contents: LogContents) -> dict[str, Any]:
    """The ``quadlink`` metadata record, values JSON-decoded where they are JSON."""
    meta: dict[str, Any] = {}
    for k, v in contents.metadata.get("quadlink", {}).items():
        try:
            meta[k] = _loads(v)
        except ValueError:
            meta[k] = v
    return meta


def replay_log(path: str | Path, *, check: bool = True, tolerance: float = 1e-9, speed: float | None = None,
               out_conn: str | None = None, overrides: dict | None = None,
               pipeline: ReplayPipeline | None = None, bulk: bool | None = None) -> ReplayReport:
    """Replay ``path`` through ``pipeline`` (default: built from the log's metadata) and compare.

    ``bulk`` (default: when it applies) replays a row log of ``quadlink sim`` through ``replay_rows`` — the
    same stages and numbers, read and compared as arrays; False forces the per-message path."""
    if bulk is not False and pipeline is None and speed is None and out_conn is None:
        from quadlink.log.replay_rows import replay_rows

        def build(meta: dict, contents: LogContents, arm: float | None) -> StagePipeline:
            try:
                return pipeline_from_metadata(meta, contents, overrides=overrides, arm_time_s=arm)
            except (ValueError, KeyError, OSError) as exc:
                raise LogError(f"{path}: cannot build the replay pipeline from the log's metadata: {exc}") from None

        rep = replay_rows(path, check=check, tolerance=tolerance, overrides=overrides, report_cls=ReplayReport,
                          check_cls=TopicCheck, meta_of=_metadata, pipeline_of=build)
        if rep is not None:
            if check and not rep.topics:
                raise LogError(f"{path}: nothing to check (no {', '.join(CHECK_TOPICS)} recorded)")
            return rep
        if bulk:
            raise LogError(f"{path}: not a row log of quadlink sim (bulk replay needs row sensors and ticks)")
    contents = LogContents()
    messages = list(read_log(path, contents=contents, order="auto"))  # the order the run logged in
    meta = _metadata(contents)
    has_sensors = any(tp.startswith("/sensors/") for tp, _t, _m in messages)
    first_wrench = next((t for tp, t, _m in messages if tp == "/control/wrench"), None)
    if pipeline is None:
        try:
            pipeline = pipeline_from_metadata(meta, contents, overrides=overrides, arm_time_s=first_wrench)
        except (ValueError, KeyError, OSError) as exc:
            raise LogError(f"{path}: cannot build the replay pipeline from the log's metadata: {exc}") from None
    report = ReplayReport(str(path), True, check, tolerance)
    mav_inputs: dict[int, list[tuple[str, Any]]] = {}
    if has_sensors:
        report.input_source = "/sensors/*"
    else:
        report.input_source = "inbound MAVLink"
        mav_inputs = _mavlink_inputs(messages)
        if not mav_inputs:
            raise LogError(f"{path}: no /sensors/* topics and no decodable inbound MAVLink: nothing to replay")
    recorded: dict[str, dict[int, list[dict]]] = {tp: {} for tp in CHECK_TOPICS}
    replayed: dict[str, dict[int, list[dict]]] = {tp: {} for tp in CHECK_TOPICS}
    sender = None
    if out_conn:
        from pymavlink import mavutil

        try:
            sender = mavutil.mavlink_connection(out_conn, input=False)
        except Exception as exc:  # noqa: BLE001
            raise LogError(f"--out {out_conn}: cannot open ({exc})") from None
        if speed is None:
            speed = 1.0
    stage = type(pipeline) is StagePipeline
    t_first = min((t for _tp, t, _m in messages), default=0.0)
    t_last = max((t for _tp, t, _m in messages), default=0.0)
    wall0 = time.perf_counter()
    for i, (topic, t, msg) in enumerate(messages):
        if speed:
            lag = (t - t_first) / speed - (time.perf_counter() - wall0)
            if lag > 0:
                time.sleep(lag)
        if sender is not None and topic.startswith("/mavlink/") and "raw" in msg:
            sender.write(msg["raw"])
            report.frames_sent += 1
        if topic in recorded:
            recorded[topic].setdefault(round(t * 1e9), []).append(msg)
        if i in mav_inputs:
            feeds = mav_inputs[i]
        elif topic == "/estimate/state" and stage:  # StagePipeline does not read the recorded estimate
            feeds = [(topic, None)]
        elif topic in ("/estimate/state", "/control/setpoint") or (has_sensors and topic.startswith("/sensors/")):
            sample = sample_from_dict(topic, msg)
            feeds = [(topic, sample)] if sample is not None else []
        else:
            continue
        for in_topic, sample in feeds:
            report.inputs[in_topic] = report.inputs.get(in_topic, 0) + 1
            for out_topic, out in pipeline.feed(in_topic, sample, t):
                if out_topic in replayed:
                    replayed[out_topic].setdefault(round(t * 1e9), []).append(sample_to_dict(out) if check else out)
    report.wall_s = time.perf_counter() - wall0
    report.log_duration_s = t_last - t_first
    if sender is not None:
        try:
            sender.close()
        except Exception:  # noqa: BLE001
            pass
    if not check:
        return report
    for topic in CHECK_TOPICS:
        rec, rep = recorded[topic], replayed[topic]
        c = TopicCheck(recorded=sum(map(len, rec.values())), replayed=sum(map(len, rep.values())))
        if not c.recorded and not c.replayed:
            continue
        for tns in sorted(rec.keys() | rep.keys()):
            a, b = rec.get(tns, []), rep.get(tns, [])
            if len(a) != len(b):
                c.missing += max(0, len(a) - len(b))
                c.extra += max(0, len(b) - len(a))
                if c.first_divergence_s is None:
                    c.first_divergence_s, c.first_divergence_field = tns * 1e-9, "(message count)"
            for x, y in zip(a, b, strict=False):
                c.compared += 1
                e, where = (0.0, "") if x == y else _diff(x, y, "")  # equal JSON: C-speed fast path
                if e > c.max_error:
                    c.max_error, c.max_error_field, c.max_error_time_s = e, where, tns * 1e-9
                if e > tolerance and c.first_divergence_s is None:
                    c.first_divergence_s, c.first_divergence_field = tns * 1e-9, where
        report.topics[topic] = c
        if c.first_divergence_s is not None or c.missing or c.extra:
            report.ok = False
    if not report.topics:
        raise LogError(f"{path}: nothing to check (no {', '.join(CHECK_TOPICS)} recorded)")
    return report
