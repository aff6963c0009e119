"""The state a ground-station view shows, updated from MAVLink messages and from quadlink's estimator.

No terminal, no sockets: :class:`GcsModel` is fed with ``on_message`` (pymavlink messages, in or out of a
link), ``on_estimate`` (a :class:`quadlink.samples.StateEstimate`), ``on_truth``/``on_motors`` (the
built-in plant) and ``on_event``; ``lines()`` renders it as text (the TUI draws these lines, the tests
read them), ``summary_line()`` is the one-line form for non-terminal output, ``as_dict()`` the JSON form.
Keys go through ``key()``: 'a' / 'd' ask for arming / disarming and only a following 'y' confirms
(anything else cancels), 'q' quits. The confirmed action is returned for the caller to carry out.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as M

from quadlink.link import px4

#: Failsafe words in STATUSTEXT (PX4 "Failsafe enabled: ...", our vehicle "Offboard lost: ...").
FAILSAFE_WORDS = ("failsafe", "offboard lost", "link lost", "connection lost")
STALE_S = 3.0


def _enum_name(enum: str, value: int, prefix: str) -> str:
    e = M.enums.get(enum, {}).get(value)
    return e.name[len(prefix):].lower() if e is not None and e.name.startswith(prefix) else str(value)


@dataclass
class VehicleView:
    """One vehicle as its messages describe it (SI units: rad, m; motors as sent)."""

    sysid: int
    compid: int = 1
    type: int = 0
    autopilot: int = 0
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    last_seen: float = -math.inf
    attitude_rad: tuple[float, float, float] | None = None  # the vehicle's own ATTITUDE
    height_m: float | None = None  # DISTANCE_SENSOR (downward) or LOCAL_POSITION_NED
    height_source: str = ""
    motors: list[float] | None = None
    motors_unit: str = ""
    failsafe: str = ""  # last failsafe text, "" when none
    sensors_ok: bool | None = None  # SYS_STATUS: every enabled sensor healthy
    landed: str = ""
    #: ESTIMATOR_STATUS innovation test ratios (PX4 EKF2: > 1 means the measurement is rejected)
    test_ratios: dict[str, float] = field(default_factory=dict)

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> str:
        if self.autopilot == M.MAV_AUTOPILOT_PX4 and self.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return px4.mode_name(self.custom_mode)
        return f"custom_{self.custom_mode}"

    @property
    def type_name(self) -> str:
        return _enum_name("MAV_TYPE", self.type, "MAV_TYPE_")

    @property
    def autopilot_name(self) -> str:
        return _enum_name("MAV_AUTOPILOT", self.autopilot, "MAV_AUTOPILOT_")


@dataclass
class EstimateView:
    """quadlink's own estimate (EKF/tilt) or the plant's truth, as shown next to the vehicle's ATTITUDE."""

    source: str
    time_s: float
    euler_rad: tuple[float, float, float]
    height_m: float
    healthy: bool = True
    nis: dict[str, float] = field(default_factory=dict)
    innovations: dict[str, float] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)


class GcsModel:
    """Everything the live view shows. ``clock`` gives "now" for ages (default ``time.monotonic``)."""

    def __init__(self, title: str = "quadlink", clock: Callable[[], float] = time.monotonic,
                 can_arm: bool = False) -> None:
        self.title = title
        self.clock = clock
        self.can_arm = can_arm
        self.vehicles: dict[int, VehicleView] = {}
        self.links: list[Any] = []  # quadlink.link.Link objects whose stats are shown
        self.estimate: EstimateView | None = None
        self.truth: EstimateView | None = None
        self.motors: list[float] | None = None  # quadlink's own motor outputs (offboard / plant)
        self.motors_unit = ""
        self.motors_source = "quadlink"
        self.extra: dict[str, Any] = {}  # free "key: value" lines (runner state, bridge counters)
        self.messages: deque[tuple[float, str]] = deque(maxlen=8)  # events and STATUSTEXT, newest last
        self.sources: list[Callable[[GcsModel, float], None]] = []  # polled by the view before drawing
        self.pending: str | None = None  # "arm"/"disarm" awaiting 'y'
        self.quit = False
        self.messages_seen = 0

    # ------------------------------------------------------------------ inputs
    def add_link(self, link: Any) -> None:
        """Show ``link``'s statistics and feed every decoded frame in and out of it to :meth:`on_message`."""
        self.links.append(link)

        def hook(direction: str, t: float, raw: bytes, msg: Any) -> None:
            if msg is not None:
                self.on_message(msg, t)

        link.on_frame(hook)

    def refresh(self, now: float | None = None) -> None:
        """Pull from the registered sources (callables ``f(model, now)``); a failing source is dropped
        into the message list, never raised."""
        now = self.clock() if now is None else now
        for src in list(self.sources):
            try:
                src(self, now)
            except Exception as exc:  # noqa: BLE001 - the view must not stop the run it watches
                self.sources.remove(src)
                self.note(f"view source failed: {type(exc).__name__}: {exc}", now)

    def note(self, text: str, now: float | None = None) -> None:
        self.messages.append((self.clock() if now is None else now, text))

    def on_event(self, t: float, name: str, detail: str = "") -> None:
        self.note(f"{name} {detail}".strip())

    def vehicle(self, sysid: int | None = None) -> VehicleView | None:
        """The vehicle ``sysid``, or the first seen."""
        if sysid is not None:
            return self.vehicles.get(sysid)
        return next(iter(self.vehicles.values()), None)

    def on_message(self, msg: Any, now: float | None = None) -> None:
        """Update from one pymavlink message (bad data and unknown types are ignored)."""
        try:
            mtype = msg.get_type()
        except Exception:  # noqa: BLE001
            return
        if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
            return
        now = self.clock() if now is None else now
        self.messages_seen += 1
        sysid = msg.get_srcSystem()
        if mtype == "HEARTBEAT":
            if msg.type == M.MAV_TYPE_GCS or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                return
            v = self.vehicles.get(sysid)
            if v is None:
                v = self.vehicles[sysid] = VehicleView(sysid)
                self.note(f"vehicle {sysid} seen", now)
            elif v.compid == M.MAV_COMP_ID_AUTOPILOT1 and msg.get_srcComponent() != v.compid:
                return
            was_armed = v.armed
            v.compid, v.type, v.autopilot = msg.get_srcComponent(), msg.type, msg.autopilot
            v.base_mode, v.custom_mode, v.system_status, v.last_seen = msg.base_mode, msg.custom_mode, \
                msg.system_status, now
            if v.armed != was_armed:
                self.note(f"vehicle {sysid} {'ARMED' if v.armed else 'disarmed'}", now)
            return
        v = self.vehicles.get(sysid)
        if v is None:
            return
        if mtype == "ATTITUDE":
            v.attitude_rad = (float(msg.roll), float(msg.pitch), float(msg.yaw))
        elif mtype == "DISTANCE_SENSOR":
            if msg.orientation == M.MAV_SENSOR_ROTATION_PITCH_270 and msg.current_distance < 65535:
                v.height_m, v.height_source = msg.current_distance * 0.01, "range"  # cm -> m
        elif mtype == "LOCAL_POSITION_NED":
            v.height_m, v.height_source = -float(msg.z), "local_pos"
        elif mtype == "SERVO_OUTPUT_RAW":
            v.motors = [float(getattr(msg, f"servo{i}_raw")) for i in range(1, 9)]
            while v.motors and v.motors[-1] == 0:
                v.motors.pop()
            v.motors_unit = "us"
        elif mtype == "HIL_ACTUATOR_CONTROLS":
            c = [float(x) for x in msg.controls]
            n = max((i + 1 for i, x in enumerate(c) if x != 0.0), default=4)
            v.motors, v.motors_unit = c[:max(n, 4)], "norm"
        elif mtype == "SYS_STATUS":
            en = msg.onboard_control_sensors_enabled
            v.sensors_ok = (msg.onboard_control_sensors_health & en) == en
        elif mtype == "ESTIMATOR_STATUS":
            v.test_ratios = {k: float(getattr(msg, f"{k}_ratio")) for k in ("vel", "pos_horiz", "pos_vert", "mag",
                                                                              "hagl", "tas")}
        elif mtype == "EXTENDED_SYS_STATE":
            v.landed = _enum_name("MAV_LANDED_STATE", msg.landed_state, "MAV_LANDED_STATE_")
        elif mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
            text = text.rstrip("\x00")
            self.note(f"[{sysid}] {text}", now)
            if any(w in text.lower() for w in FAILSAFE_WORDS):
                v.failsafe = text
        elif mtype == "COMMAND_ACK":
            if msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                res = _enum_name("MAV_RESULT", msg.result, "MAV_RESULT_")
                self.note(f"[{sysid}] arm/disarm: {res}", now)

    def on_estimate(self, est: Any, source: str = "quadlink") -> None:
        """quadlink's estimate (a ``StateEstimate``): attitude, height and estimator health."""
        self.estimate = EstimateView(source, float(est.time_s), tuple(float(x) for x in est.euler_rad),
                                     -float(est.pd_m), bool(est.healthy), dict(est.nis), dict(est.innovations),
                                     dict(est.rejected))

    def on_truth(self, time_s: float, euler_rad: Any, height_m: float, source: str = "plant") -> None:
        """The built-in plant's true attitude and height (HIL)."""
        self.truth = EstimateView(source, float(time_s), tuple(float(x) for x in euler_rad), float(height_m))

    def on_motors(self, values: Any, unit: str, source: str = "quadlink") -> None:
        """quadlink's own motor outputs (``unit`` "us", "norm" or "N"; ``source`` names who drives them)."""
        self.motors, self.motors_unit, self.motors_source = [float(x) for x in values], unit, source

    # ------------------------------------------------------------------ keys
    def key(self, ch: str) -> str | None:
        """Handle one key; returns the confirmed action ("arm", "disarm", "quit") or None."""
        if ch == "q":
            self.quit = True
            self.pending = None
            return "quit"
        if self.pending is not None:
            action, self.pending = self.pending, None
            if ch in ("y", "Y"):
                self.note(f"{action} confirmed")
                return action
            self.note(f"{action} cancelled")
            return None
        if ch in ("a", "d"):
            if not self.can_arm:
                self.note("arming keys are not available here")
                return None
            self.pending = "arm" if ch == "a" else "disarm"
        return None

    # ------------------------------------------------------------------ output
    def _link_lines(self) -> list[str]:
        out = []
        for ln in self.links:
            st = ln.stats
            rtt = f"{st.rtt_s * 1e3:.1f} ms" if not math.isnan(st.rtt_s) else "-"
            out.append(f"link {ln.name}: rx {st.packets_received} tx {st.packets_sent} loss {st.loss_pct:.1f}% "
                       f"bad {st.errors} rtt {rtt}")
            rates = sorted(st.rates_hz().items(), key=lambda kv: -kv[1])
            if rates:
                out.append("  rates: " + "  ".join(f"{k} {v:.0f}/s" for k, v in rates[:8]))
        return out

    @staticmethod
    def _att(a: tuple[float, float, float] | None) -> str:
        if a is None:
            return "-"
        return "roll {:+6.1f} pitch {:+6.1f} yaw {:+6.1f} deg".format(*(math.degrees(x) for x in a))

    @staticmethod
    def _motors(values: list[float] | None, unit: str) -> str:
        if not values:
            return "-"
        fmt = "{:.0f}" if unit == "us" else "{:.2f}"
        return " ".join(fmt.format(x) for x in values) + f" [{unit}]"

    def lines(self, now: float | None = None) -> list[str]:
        """The view as text lines (what the TUI draws)."""
        now = self.clock() if now is None else now
        out = [f"{self.title}"]
        if not self.vehicles:
            out.append("no vehicle seen yet")
        for v in self.vehicles.values():
            age = now - v.last_seen
            stale = " (STALE)" if age > STALE_S else ""
            out.append(f"vehicle {v.sysid}/{v.compid} {v.type_name} {v.autopilot_name}: mode {v.mode} "
                       f"{'ARMED' if v.armed else 'disarmed'}  seen {age:.1f}s ago{stale}")
            out.append(f"  attitude (vehicle): {self._att(v.attitude_rad)}")
            h = f"{v.height_m:.2f} m ({v.height_source})" if v.height_m is not None else "-"
            sens = {None: "-", True: "ok", False: "UNHEALTHY"}[v.sensors_ok]
            out.append(f"  height (vehicle): {h}  sensors {sens}  landed {v.landed or '-'}")
            out.append(f"  motors (vehicle): {self._motors(v.motors, v.motors_unit)}")
            out.append(f"  failsafe: {v.failsafe or 'none'}")
            if v.test_ratios:
                out.append("  estimator test ratios (vehicle): "
                           + " ".join(f"{k} {r:.2f}{'!' if r > 1 else ''}" for k, r in v.test_ratios.items()))
        for ev in (self.estimate, self.truth):
            if ev is None:
                continue
            out.append(f"{ev.source}: {self._att(ev.euler_rad)}  height {ev.height_m:.2f} m  t {ev.time_s:.1f} s"
                       + ("" if ev.healthy else "  UNHEALTHY"))
            if ev.nis or ev.rejected:
                nis = " ".join(f"{k} {v:.2f}" for k, v in sorted(ev.nis.items()) if v == v)
                inn = " ".join(f"{k} {v:+.3f}" for k, v in sorted(ev.innovations.items()) if v == v)
                rej = " ".join(f"{k} {v}" for k, v in sorted(ev.rejected.items()))
                out.append(f"  NIS: {nis or '-'}  innovations: {inn or '-'}  rejected: {rej or '0'}")
        if self.motors is not None:
            out.append(f"motors ({self.motors_source}): {self._motors(self.motors, self.motors_unit)}")
        for k, v in self.extra.items():
            out.append(f"{k}: {v}")
        out.extend(self._link_lines())
        out.append("-" * 20)
        for t, text in list(self.messages)[-6:]:
            out.append(f"  {now - t:5.1f}s ago  {text}")
        if self.pending:
            out.append(f">>> {self.pending.upper()} vehicle? press 'y' to confirm, any other key cancels")
        keys = "[a] arm  [d] disarm  [q] quit" if self.can_arm else "[q] quit"
        out.append(keys)
        return out

    def summary_line(self, now: float | None = None) -> str:
        """One line for non-terminal output (``--no-tui``)."""
        now = self.clock() if now is None else now
        parts = []
        for ln in self.links:
            st = ln.stats
            s = f"rx {st.packets_received} tx {st.packets_sent} loss {st.loss_pct:.1f}% bad {st.errors}"
            if not math.isnan(st.rtt_s):
                s += f" rtt {st.rtt_s * 1e3:.1f} ms"
            parts.append(s)
        for v in self.vehicles.values():
            s = f"sys {v.sysid}: {v.mode} {'ARMED' if v.armed else 'disarmed'} seen {now - v.last_seen:.1f}s ago"
            if v.attitude_rad is not None:
                s += " roll {:+.1f} pitch {:+.1f} yaw {:+.1f} deg".format(*(math.degrees(x) for x in v.attitude_rad))
            if v.failsafe:
                s += f" FAILSAFE '{v.failsafe}'"
            parts.append(s)
        if self.estimate is not None:
            e = self.estimate
            parts.append(f"{e.source}: h {e.height_m:.2f} m roll {math.degrees(e.euler_rad[0]):+.1f} "
                         f"pitch {math.degrees(e.euler_rad[1]):+.1f}")
        return " | ".join(parts) if parts else "no data"

    def as_dict(self, now: float | None = None) -> dict:
        now = self.clock() if now is None else now
        vs = {str(s): {"type": v.type, "type_name": v.type_name, "autopilot": v.autopilot,
                       "autopilot_name": v.autopilot_name, "mode": v.mode, "armed": v.armed,
                       "custom_mode": v.custom_mode, "last_seen_s_ago": now - v.last_seen,
                       "attitude_rad": list(v.attitude_rad) if v.attitude_rad is not None else None,
                       "height_m": v.height_m, "motors": v.motors, "motors_unit": v.motors_unit,
                       "failsafe": v.failsafe or None, "sensors_ok": v.sensors_ok,
                       "estimator_test_ratios": v.test_ratios or None}
              for s, v in self.vehicles.items()}
        out: dict[str, Any] = {"vehicles": vs}
        if self.links:
            out["link"] = self.links[0].stats.as_dict()
        if self.estimate is not None:
            e = self.estimate
            out["estimate"] = {"euler_rad": list(e.euler_rad), "height_m": e.height_m, "healthy": e.healthy,
                               "nis": e.nis, "rejected": e.rejected}
        return out


def send_arm(link: Any, target_system: int, arm: bool, target_component: int = 1) -> None:
    """COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM (param1 1 = arm, 0 = disarm) to ``target_system``."""
    link.send(link.mav.command_long_encode(target_system, target_component, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                           1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0))
