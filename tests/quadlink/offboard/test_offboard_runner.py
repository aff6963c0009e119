"""The offboard runner against the built-in vehicle over real UDP sockets (bridge stand-in feeds HIL_SENSOR)."""

import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from quadlink.link import convert, open_link, px4
from quadlink.offboard import CONTROL, STOPPED, WAIT_ARMED, OffboardRunner
from quadlink.samples import Setpoint, Wrench
from quadlink.vehicle import BuiltinVehicle
from sitl.airframe import load_airframe
from sitl.samples import ImuSample, RangeSample

AF = load_airframe("quad_x_450")
G = 9.80665


class Rig:
    """Vehicle with a bridge link and a GCS link; the runner on the GCS side; all on 127.0.0.1."""

    def __init__(self, **runner_kw):
        self.sim = open_link("udpin:127.0.0.1:0")
        self.gcs = open_link("udpin:127.0.0.1:0")
        self.vehicle = BuiltinVehicle([self.gcs], sim_link=self.sim)
        self.bridge = open_link(f"udpout:127.0.0.1:{self.sim.local_address[1]}", source_system=1,
                                source_component=51)
        self.olink = open_link(f"udpout:127.0.0.1:{self.gcs.local_address[1]}", source_system=255,
                               source_component=191)
        self.sent = []
        self.olink.on_frame(lambda d, t, raw, msg: self.sent.append(msg) if d == "out" else None)
        self.runner = OffboardRunner(self.olink, AF, **runner_kw)
        self.t = 0.0
        self.roll = 0.0
        self.vehicle_alive = True

    def fly(self, wall_s: float, until=None):
        end = time.monotonic() + wall_s
        i = 0
        while time.monotonic() < end:
            if self.vehicle_alive:
                self.t += 0.004
                f = G * np.array([0.0, -math.sin(self.roll), -math.cos(self.roll)])
                self.bridge.send(convert.hil_sensor_from_samples(self.bridge.mav, ImuSample(self.t, np.zeros(3), f)))
                if i % 12 == 0:
                    self.bridge.send(convert.distance_sensor_from_range(self.bridge.mav,
                                                                        RangeSample(self.t, 0.3, True)))
                self.vehicle.step(timeout_s=0.0)
                self.bridge.recv(0.0)
            self.runner.step(timeout_s=0.001)
            i += 1
            if until is not None and until():
                return True
        return False

    def close(self):
        for ln in (self.sim, self.gcs, self.bridge, self.olink):
            ln.close()


@pytest.fixture
def rig_factory():
    rigs = []

    def make(**kw):
        r = Rig(**kw)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


def _targets(sent):
    return [m for m in sent if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]


def test_arm_flag_arms_and_flies_with_pwm_clamp(rig_factory):
    rig = rig_factory(arm=True, max_pwm_us=1500, setpoint=Setpoint(0.0, pd_m=-1.0))
    assert rig.fly(15.0, until=lambda: rig.vehicle.counters["targets_accepted"] > 100)
    r, v = rig.runner, rig.vehicle
    assert r.state == CONTROL and v.armed and v.offboard
    reqs = [m for m in rig.sent if m.get_type() == "COMMAND_LONG" and m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert {int(m.param1) for m in reqs} == {M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAVLINK_MSG_ID_DISTANCE_SENSOR}
    assert v.intervals[M.MAVLINK_MSG_ID_HIGHRES_IMU] == pytest.approx(1 / 250)
    cap = (1500 - AF.motor.pwm_min_us) / (AF.motor.pwm_max_us - AF.motor.pwm_min_us)
    ts = _targets(rig.sent)
    assert all(m.target_system == 1 and m.group_mlx == 0 for m in ts)
    assert max(max(m.controls[:4]) for m in ts) <= cap + 1e-6
    assert max(max(m.controls[:4]) for m in ts) > 0.3  # it commands thrust once flying
    assert v.motors.max() <= cap + 1e-6
    r.shutdown("test end")
    rig.fly(0.3)
    assert not v.armed and r.state == STOPPED


def test_waits_for_operator_and_never_spins_before(rig_factory):
    rig = rig_factory(arm=False)
    rig.fly(2.0, until=lambda: rig.runner.state == WAIT_ARMED and len(_targets(rig.sent)) > 10)
    assert rig.runner.state == WAIT_ARMED
    rig.fly(0.5)
    assert not rig.vehicle.armed
    assert all(max(m.controls) == 0.0 for m in _targets(rig.sent))  # minimum only: PX4's offboard signal
    assert not any(m.get_type() == "COMMAND_LONG" and m.command == M.MAV_CMD_COMPONENT_ARM_DISARM
                   for m in rig.sent)
    # the operator arms from a ground station
    op = open_link(f"udpout:127.0.0.1:{rig.gcs.local_address[1]}", source_system=254)
    try:
        op.send(op.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        assert rig.fly(10.0, until=lambda: rig.runner.state == CONTROL)
        assert rig.vehicle.offboard  # the runner switched the mode after the operator armed
        assert rig.fly(5.0, until=lambda: rig.vehicle.counters["targets_accepted"] > 20)
    finally:
        op.close()


def test_tilt_cut_disarms(rig_factory):
    rig = rig_factory(arm=True)
    assert rig.fly(15.0, until=lambda: rig.runner.state == CONTROL)
    rig.roll = math.radians(75)
    assert rig.fly(10.0, until=lambda: rig.runner.state == STOPPED)
    assert rig.runner.stop_reason.startswith("cut: tilt")
    rig.fly(0.3)
    assert not rig.vehicle.armed
    last = _targets(rig.sent)[-1]
    assert max(last.controls) == 0.0


def test_link_loss_stops_and_requests_disarm(rig_factory):
    rig = rig_factory(arm=True, link_timeout_s=0.5)
    assert rig.fly(15.0, until=lambda: rig.runner.state == CONTROL)
    rig.vehicle_alive = False
    assert rig.fly(3.0, until=lambda: rig.runner.state == STOPPED)
    assert rig.runner.stop_reason.startswith("link lost")
    n = len(_targets(rig.sent))
    rig.fly(0.3)
    assert len(_targets(rig.sent)) == n  # commanding stopped
    disarm = [m for m in rig.sent if m.get_type() == "COMMAND_LONG" and m.command == M.MAV_CMD_COMPONENT_ARM_DISARM]
    assert disarm and disarm[-1].param1 == 0
    rig.vehicle.step(timeout_s=0.05)  # the vehicle comes back and reads the queued disarm
    assert not rig.vehicle.armed


def test_attitude_target_output(rig_factory):
    rig = rig_factory(arm=True, output="attitude-target")
    # PX4 v1.14 flies SET_ATTITUDE_TARGET; the built-in pass-through vehicle only counts it as offboard signal
    rig.fly(6.0, until=lambda: rig.runner.state == CONTROL and rig.runner.stats.targets_sent > 20)
    att = [m for m in rig.sent if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert rig.runner.stats.targets_sent > 20 and rig.vehicle.counters["attitude_targets"] > 0
    flying = att[-1]
    assert flying.type_mask == 128 and 0.0 < flying.thrust <= 1.0
    assert flying.target_system == 1


class StandInController:
    """A minimal controller for the plumbing test: constant hover-ish thrust, no torque."""

    def __init__(self):
        self.calls = 0

    def update(self, est, sp):
        self.calls += 1
        return Wrench(est.time_s, 0.6 * AF.mass_kg * G, np.zeros(3))


def test_plumbing_with_stand_in_controller(rig_factory):
    ctl = StandInController()
    stages = []
    rig = rig_factory(arm=True, controller=ctl, estimator="tilt", rate_hz=50.0,
                      on_stage=lambda name, obj: stages.append(name))
    assert rig.fly(15.0, until=lambda: ctl.calls >= 20)
    ts = _targets(rig.sent)[-1]
    expect_us = AF.motor.inverse_us(0.6 * AF.mass_kg * G / 4)
    x = (expect_us - AF.motor.pwm_min_us) / (AF.motor.pwm_max_us - AF.motor.pwm_min_us)
    assert ts.controls[:4] == pytest.approx([x] * 4, abs=1e-4)
    assert {"estimate", "wrench", "thrusts", "esc"} <= set(stages)
    # control at 50 Hz on the IMU clock (IMU at 250 Hz): about one control step per 5 IMU samples
    r = rig.runner
    assert r.stats.control_steps <= r.stats.imu / 4


def test_bad_arguments():
    with open_link("udpin:127.0.0.1:0") as ln:
        with pytest.raises(ValueError, match="output"):
            OffboardRunner(ln, AF, controller=StandInController(), estimator="tilt", output="servo")
        with pytest.raises(ValueError, match="imu_message"):
            OffboardRunner(ln, AF, controller=StandInController(), estimator="tilt", imu_message="IMU")


def test_px4_mode_helpers():
    assert px4.custom_mode(px4.MAIN_OFFBOARD) == 6 << 16 and px4.is_offboard(6 << 16)
    assert px4.mode_name(px4.custom_mode(7)) == "STABILIZED"
