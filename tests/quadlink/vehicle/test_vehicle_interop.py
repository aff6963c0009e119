"""Third-party clients take the built-in vehicle for a PX4 quadrotor (skipped when they are not installed).

MAVSDK 4.x (the native ``mavsdk`` binding; ``pip install mavsdk``) runs fully offline here.
"""

import math
import socket
import threading
import time

import numpy as np
import pytest

from quadlink.link import convert, open_link
from quadlink.vehicle import BuiltinVehicle
from sitl.samples import ImuSample

pytestmark = pytest.mark.peer


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _wait(cond, timeout_s=5.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return False


@pytest.fixture
def mavsdk_rig():
    mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python 4.x not installed (pip install mavsdk)")
    if not hasattr(mavsdk, "Mavsdk") or not hasattr(mavsdk, "Configuration"):
        pytest.skip("needs the native MAVSDK binding (mavsdk >= 4)")
    port = _free_udp_port()
    m = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
    m.add_any_connection(f"udpin://127.0.0.1:{port}")
    link = open_link(f"udpout:127.0.0.1:{port}")  # as PX4 does towards 14540/14550
    v = BuiltinVehicle(link)
    stop = threading.Event()

    def loop():
        t = 0.0
        while not stop.is_set():  # a bridge stand-in: level, at rest, 250 Hz sensor clock
            t += 0.004
            v.step(timeout_s=0.004)
            v._on_hil_sensor(link, link.mav.decode(bytearray(convert.hil_sensor_from_samples(
                link.mav, ImuSample(t, np.zeros(3), np.array([0.0, 0.0, -9.80665]))).pack(link.mav))), v.clock())

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    system = m.first_autopilot(10.0)
    try:
        assert system is not None, "MAVSDK did not discover the built-in vehicle"
        yield mavsdk, system, v
    finally:
        stop.set()
        th.join(5)
        m.destroy()
        link.close()


def test_mavsdk_sees_px4_quadrotor_params_arm_offboard(mavsdk_rig):
    mavsdk, system, v = mavsdk_rig
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import ActuatorControl, ActuatorControlGroup, Offboard
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    assert system.autopilot_type() == mavsdk.Autopilot.PX4
    assert system.vehicle_type() == mavsdk.Vehicle.MULTICOPTER
    par, act, tel, off = Param(system), Action(system), Telemetry(system), Offboard(system)
    assert par.get_param_int("PWM_MAIN_MIN") == 1000  # bytewise int encoding, as PX4
    assert par.get_param_float("COM_OF_LOSS_T") == pytest.approx(0.5)
    par.set_param_int("PWM_MAIN_MAX", 1950)
    assert v.params.value("PWM_MAIN_MAX") == 1950
    assert _wait(lambda: tel.flight_mode() == FlightMode.MANUAL)
    act.arm()
    assert _wait(lambda: tel.armed()) and v.armed
    controls = [0.25, 0.25, 0.25, 0.25, math.nan, math.nan, math.nan, math.nan]
    off.set_actuator_control(ActuatorControl([ActuatorControlGroup(controls), ActuatorControlGroup([math.nan] * 8)]))
    off.start()
    assert _wait(lambda: tel.flight_mode() == FlightMode.OFFBOARD) and v.offboard
    assert _wait(lambda: v.counters["targets_accepted"] > 5)
    assert v.motors == pytest.approx([0.25] * 4)
    off.stop()
    act.disarm()
    assert _wait(lambda: not tel.armed()) and not v.armed
    assert v.counters["handler_errors"] == 0


def test_mavproxy_detects_arms_and_fetches_params(tmp_path):
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    exe = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
    if not Path(exe).exists():
        pytest.skip("MAVProxy not installed (pip install mavproxy)")
    link = open_link("udpin:127.0.0.1:0")
    v = BuiltinVehicle(link, preflight_checks=False)
    stop = threading.Event()
    th = threading.Thread(target=v.run, kwargs={"should_stop": stop.is_set}, daemon=True)
    th.start()
    out_file = tmp_path / "mavproxy.out"
    with open(out_file, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, exe, f"--master=udpout:127.0.0.1:{link.local_address[1]}", "--non-interactive",
             "--cmd=param fetch; arm throttle", f"--state-basedir={tmp_path}"],
            stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=tmp_path)
        try:
            ok = _wait(lambda: v.armed and "Received 13 parameters" in out_file.read_text(), timeout_s=40)
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
            stop.set()
            th.join(5)
            link.close()
    text = out_file.read_text()
    assert ok, text[-2000:]
    assert "Detected vehicle 1:1" in text and "MANUAL" in text  # PX4 custom mode decoded as PX4's
    assert "COMPONENT_ARM_DISARM: ACCEPTED" in text
    assert "PWM_MAIN_MIN" in (tmp_path / "mav.parm").read_text()
