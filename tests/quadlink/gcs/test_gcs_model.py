"""GcsModel fed with real pymavlink frames and a real built-in vehicle over UDP; keys; views; progress."""

import argparse
import io
import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as M

from quadlink.gcs.live import LiveSession, attach_live_view, want_tui
from quadlink.gcs.model import GcsModel, send_arm
from quadlink.gcs.progress import Busy, Progress, track
from quadlink.gcs.tui import LineView
from quadlink.link import open_link, px4
from quadlink.samples import StateEstimate
from quadlink.vehicle import BuiltinVehicle


def _wire(msgs, sysid=1):
    """Pack with a sender and parse with a receiver, as on a link."""
    tx = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
    rx = M.MAVLink(None)
    out = []
    for m in msgs:
        out += rx.parse_buffer(m.pack(tx)) or []
    return out


def _hb(mav, armed=False):
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, px4.custom_mode(px4.MAIN_OFFBOARD),
                                M.MAV_STATE_ACTIVE)


def test_model_from_messages():
    mav = M.MAVLink(None)
    t = [100.0]
    model = GcsModel(title="t", clock=lambda: t[0])
    for m in _wire([mav.attitude_encode(0, 0.1, 0.2, 0.3, 0, 0, 0)]):
        model.on_message(m)
    assert model.vehicles == {}  # telemetry before a HEARTBEAT does not invent a vehicle
    msgs = _wire([_hb(mav), mav.attitude_encode(0, 0.1, -0.2, 0.3, 0, 0, 0),
                  mav.distance_sensor_encode(0, 10, 1000, 123, 0, 0, M.MAV_SENSOR_ROTATION_PITCH_270, 0),
                  mav.servo_output_raw_encode(0, 0, 1100, 1200, 1300, 1400, 0, 0, 0, 0),
                  mav.statustext_encode(M.MAV_SEVERITY_CRITICAL, b"Offboard lost: motors to idle"),
                  mav.estimator_status_encode(0, 0, 0.2, 0.3, 1.5, 0.1, 0.0, 0.0, 0.5, 0.5),
                  _hb(mav, armed=True)], sysid=7)
    for m in msgs:
        model.on_message(m)
    # a GCS heartbeat is not a vehicle, bad data is ignored
    model.on_message(_wire([mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)], 255)[0])
    model.on_message(object())
    v = model.vehicle()
    assert list(model.vehicles) == [7] and v.armed and v.mode == "OFFBOARD"
    assert v.type_name == "quadrotor" and v.autopilot_name == "px4"
    assert v.attitude_rad == (np.float32(0.1), np.float32(-0.2), np.float32(0.3))
    assert math.isclose(v.height_m, 1.23) and v.motors == [1100, 1200, 1300, 1400]
    assert v.failsafe.startswith("Offboard lost")
    est = StateEstimate(time_s=3.0, euler_rad=np.array([0.01, 0.02, 0.03]), rates_frd_rad_s=np.zeros(3), pd_m=-0.9,
                        vd_m_s=0.0, nis={"range": 0.5}, innovations={"range": 0.01}, rejected={"range": 2})
    model.on_estimate(est, source="quadlink ekf")
    text = "\n".join(model.lines())
    assert "vehicle 7/1 quadrotor px4: mode OFFBOARD ARMED" in text
    assert "pitch  -11.5" in text and "1.23 m (range)" in text and "1100 1200 1300 1400 [us]" in text
    assert "failsafe: Offboard lost" in text and "quadlink ekf:" in text and "height 0.90 m" in text
    assert "NIS: range 0.50" in text and "rejected: range 2" in text
    assert "vehicle 7 ARMED" in text  # the arming transition is noted
    assert "estimator test ratios (vehicle): vel 0.20 pos_horiz 0.30 pos_vert 1.50!" in text
    t[0] = 110.0
    assert "(STALE)" in "\n".join(model.lines())
    line = model.summary_line()
    assert "sys 7: OFFBOARD ARMED" in line and "FAILSAFE" in line and "\n" not in line
    d = model.as_dict()
    assert d["vehicles"]["7"]["armed"] is True and d["estimate"]["height_m"] == 0.9


def test_keys_need_confirmation():
    m = GcsModel()
    assert m.key("a") is None and m.pending is None  # no arming without an action
    m.can_arm = True
    assert m.key("a") is None and m.pending == "arm"
    assert "press 'y' to confirm" in "\n".join(m.lines())
    assert m.key("n") is None and m.pending is None  # anything else cancels
    assert m.key("a") is None and m.key("y") == "arm"
    assert m.key("d") is None and m.key("Y") == "disarm"
    assert m.key("x") is None
    assert m.key("q") == "quit" and m.quit


def test_view_choice(monkeypatch):
    ns = argparse.Namespace
    monkeypatch.delenv("CI", raising=False)
    assert want_tui(ns(tui=True)) and not want_tui(ns(tui=False))
    assert not want_tui(ns(tui=None, json=False))  # pytest's stdout is not a terminal
    monkeypatch.setenv("CI", "true")
    assert not want_tui(ns(tui=None))
    out = io.StringIO()
    view = attach_live_view(ns(tui=False), GcsModel(), line_period_s=0.0, stream=out)
    assert isinstance(view, LineView) and not view.poll()
    assert out.getvalue().strip() == "no data"
    live = LiveSession(ns(tui=False), "x", stream=out)
    live.start()
    live.on_event(1.5, "armed", "forced")
    assert "[     1.500] armed forced" in out.getvalue() and live.poll() is False
    live.close()


def test_model_on_a_real_link_arms_the_builtin_vehicle():
    """The status path without a terminal: built-in vehicle on UDP, a GCS link tapped by the model,
    'a' + 'y' -> COMMAND_LONG -> the vehicle arms and the model sees it in the HEARTBEAT."""
    vlink = open_link("udpin:127.0.0.1:0", source_system=1, source_component=1)
    port = vlink.local_address[1]
    gcs = open_link(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        v = BuiltinVehicle(vlink, preflight_checks=False)
        model = GcsModel(can_arm=True)
        model.add_link(gcs)

        def pump(cond, timeout=5.0):
            end = time.monotonic() + timeout
            while time.monotonic() < end and not cond():
                gcs.heartbeat_tick()
                gcs.recv(0.0)
                v.step(timeout_s=0.01)
            return cond()

        assert pump(lambda: model.vehicle() is not None and model.vehicle().attitude_rad is not None)
        assert model.key("a") is None and model.key("y") == "arm"
        vv = model.vehicle()
        send_arm(gcs, vv.sysid, True, vv.compid)
        assert pump(lambda: model.vehicle().armed)
        assert v.armed
        text = "\n".join(model.lines())
        assert "ARMED" in text and "arm/disarm: accepted" in text and "rates:" in text
        assert gcs.stats.packets_received > 0
    finally:
        gcs.close()
        vlink.close()


def test_progress_silent_when_not_a_terminal():
    s = io.StringIO()
    with Progress(10, "x", stream=s) as bar:
        bar.update(5)
    assert s.getvalue() == ""
    assert list(track(range(3), stream=s)) == [0, 1, 2] and s.getvalue() == ""
    with Busy("y", stream=s):
        time.sleep(0.05)
    assert s.getvalue() == ""


def test_progress_draws_when_enabled():
    s = io.StringIO()
    bar = Progress(4, "runs", stream=s, enabled=True, max_hz=1e6)
    bar.update(1)
    assert "1/4" in s.getvalue() and " 25%" in s.getvalue() and "runs" in s.getvalue()
    bar.set(4)
    bar.close()
    assert "[" + "#" * 30 + "]" in s.getvalue() and s.getvalue().endswith("\n")
    b = io.StringIO()
    with Busy("replay x", stream=b, enabled=True, period_s=0.01):
        time.sleep(0.1)
    assert "replay x" in b.getvalue()
