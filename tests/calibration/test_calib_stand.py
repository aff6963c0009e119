"""Excitation plans, the simulated stand -> MCAP -> identify pipeline, alignment, and the MAVLink motor test
against a real pymavlink responder on 127.0.0.1 UDP."""

from __future__ import annotations

import json
import socket
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.align import align_record
from calibration.excitation import KINDS, PlanError, PlanSpec, make_plan, read_plan
from calibration.readers import read_log
from calibration.readers.mcap_log import read_command_log, read_mcap
from quadlink.cli.main import main
from quadlink.cli.thrust_stand import run_motor_test


@settings(max_examples=25, deadline=None)
@given(kind=st.sampled_from(KINDS), lo=st.floats(900, 1200), span=st.floats(250, 1000), step=st.floats(50, 600),
       seed=st.integers(0, 1000))
def test_plans_stay_within_limits(kind, lo, span, step, seed):
    hi = lo + span
    spec = PlanSpec(kind=kind, pwm_min=lo, pwm_max=hi, max_step=step, n_random=10, prbs_amplitude=min(80, span / 3),
                    seed=seed)
    t, u = make_plan(spec)
    assert u.min() >= lo - 0.06 and u.max() <= hi + 0.06
    assert np.abs(np.diff(u)).max() <= step + 0.11
    assert u[0] == pytest.approx(lo, abs=0.06) and u[-1] == pytest.approx(lo, abs=0.06)  # ramps at both ends
    t2, u2 = make_plan(spec)
    np.testing.assert_array_equal(u, u2)  # seeded


def test_plan_refuses_impossible_prbs():
    with pytest.raises(PlanError):
        make_plan(PlanSpec(kind="prbs", pwm_min=1000, pwm_max=1100, prbs_center=1090, prbs_amplitude=50))


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("stand")
    plan, run = d / "plan.csv", d / "run.mcap"
    assert main(["thrust-stand", "plan", "--kind", "mixed", "--n-random", "25", "--seed", "5", "--out", str(plan)]) == 0
    assert main(["thrust-stand", "run", str(plan), "--sim", "--out", str(run), "--dead-time-s", "0.02",
                 "--seed", "2"]) == 0
    return plan, run


def test_sim_run_identify_json(sim_run, tmp_path, capsys):
    plan, run = sim_run
    t, u = read_plan(plan)
    ct, cu = read_command_log(run)
    assert cu[0] == u[0] and set(np.unique(cu)) <= set(np.unique(u))
    rec = read_mcap(run)
    truth = json.loads(rec.meta["true_model"])
    capsys.readouterr()
    out = tmp_path / "motor.toml"
    png = tmp_path / "fit.png"
    rc = main(["identify", str(run), "--json", "--out", str(out), "--plot", str(png), "--mass-kg", "1.2"])
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and out.exists() and png.stat().st_size > 10_000
    assert rep["time_constant_s"] == pytest.approx(truth["time_constant_s"], rel=0.07)
    assert rep["time_constant_down_s"] == pytest.approx(truth["time_constant_down_s"], rel=0.07)
    assert rep["dead_time_s"] == pytest.approx(0.02, abs=0.002)
    assert rep["gamma"] == pytest.approx(truth["gamma_m"], rel=0.05)
    assert rep["fit"]["validation_r2"] > 0.999
    assert rep["exports"]["hover"]["reachable"]


def test_align_external_stand_csv(sim_run, tmp_path):
    _, run = sim_run
    rec = read_mcap(run)
    ext = tmp_path / "stand.csv"
    shift = 123.456  # the stand's own clock
    with open(ext, "w") as fh:
        fh.write("time_s,thrust_n\n")
        for a, b in zip(rec.time_s, rec.thrust_n, strict=True):
            fh.write(f"{a + shift:.5f},{b:.5f}\n")
    stand = read_log(ext, require_command=False)
    aligned, offset = align_record(stand, run)
    # the clock offset, up to the motor's own latency (20 ms dead time + a fraction of τ) which it absorbs
    assert -shift - 0.02 - 0.02 <= offset <= -shift + 0.001
    assert aligned.input_unit == "us" and np.isfinite(aligned.cmd).all()


class Responder:
    """A tiny autopilot: heartbeats, acks COMMAND_LONG, records every DO_MOTOR_TEST; can go silent."""

    def __init__(self, port: int, silent_after: int | None = None, result: int = 0):
        from pymavlink import mavutil

        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
        self.commands: list[tuple] = []
        self.silent_after = silent_after
        self.result = result
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._loop, daemon=True)
        self.th.start()

    def _loop(self):
        ml = self.m.mav
        last_hb = 0.0
        t_end = time.monotonic() + 20
        while not self.stop.is_set() and time.monotonic() < t_end:
            silent = self.silent_after is not None and len(self.commands) >= self.silent_after
            msg = self.m.recv_match(blocking=True, timeout=0.02)
            if msg is not None and msg.get_type() == "COMMAND_LONG" and msg.command == 209:
                self.commands.append((msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6))
                if not silent:
                    ml.command_ack_send(209, self.result)
            peer = getattr(self.m, "clients", None) or getattr(self.m, "last_address", None)
            if not silent and time.monotonic() - last_hb > 0.2 and peer:
                ml.heartbeat_send(2, 3, 0, 0, 4)
                last_hb = time.monotonic()

    def close(self):
        self.stop.set()
        self.th.join(timeout=5)
        self.m.close()


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def test_motor_test_over_udp(tmp_path):
    port = _free_port()
    resp = Responder(port)
    try:
        t = np.array([0.0, 0.3, 0.6, 0.9])
        u = np.array([1100.0, 1200.0, 1300.0, 1300.0])
        res = run_motor_test(f"udpout:127.0.0.1:{port}", 3, t, u, str(tmp_path / "hw.mcap"), pwm_min=1000,
                             heartbeat_wait_s=5)
        time.sleep(0.2)
    finally:
        resp.close()
    assert res.aborted is None and res.acked > 0
    cmds = resp.commands
    assert {c[0] for c in cmds} == {3.0} and {c[1] for c in cmds} == {1.0}  # motor 3, MOTOR_TEST_THROTTLE_PWM
    assert {c[5] for c in cmds} == {0.0}  # MOTOR_TEST_ORDER_DEFAULT
    pwms = [c[2] for c in cmds]
    assert {1100.0, 1200.0, 1300.0} <= set(pwms) and pwms[-1] == 1000.0
    lt, lu = read_command_log(tmp_path / "hw.mcap")
    assert lu[-1] == 1000.0 and lt.size == res.sent


def test_motor_test_lost_link_stops_motor(tmp_path):
    port = _free_port()
    resp = Responder(port, silent_after=3)
    try:
        t = np.array([0.0, 10.0])
        u = np.array([1400.0, 1400.0])
        res = run_motor_test(f"udpout:127.0.0.1:{port}", 1, t, u, str(tmp_path / "hw.mcap"), pwm_min=1000,
                             link_timeout_s=0.5, heartbeat_wait_s=5)
        time.sleep(0.2)
    finally:
        resp.close()
    assert res.aborted is not None and "lost link" in res.aborted
    assert res.duration_s < 5
    assert resp.commands[-1][2] == 1000.0


def test_identify_align_to_cli(sim_run, tmp_path, capsys):
    _, run = sim_run
    rec = read_mcap(run)
    ext = tmp_path / "stand.csv"
    with open(ext, "w") as fh:  # a Tyto-style export without an ESC column, on its own clock
        fh.write("\ufeffTime (s),Thrust (gf),Torque (N·m),\n")
        for a, b, q in zip(rec.time_s, rec.thrust_n, rec.torque_nm, strict=True):
            fh.write(f"{a + 40.0:.5f},{b / 9.80665e-3:.4f},{q:.6f},\n")
    capsys.readouterr()
    rc = main(["identify", str(ext), "--align-to", str(run), "--json"])
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and any("aligned to" in n for n in rep["notes"])
    assert rep["time_constant_s"] is not None and rep["fit"]["validation_r2"] > 0.99


def test_mcap_reader_is_tolerant(tmp_path):
    """Foreign writer: other topics, a prefixed topic, missing torque, null thrust, pwm_us, no time_s."""
    from mcap.writer import Writer

    p = tmp_path / "foreign.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        ch = w.register_channel("/bench/thrust_stand/sample", "json", sid)
        other = w.register_channel("/sensors/imu", "json", sid)
        for i in range(400):
            cmd = 1000.0 if i < 200 else 1500.0
            d = {"pwm_us": cmd, "thrust_n": None if i % 7 == 0 else (0.0 if cmd == 1000 else 5.0)}
            w.add_message(ch, i * 10_000_000, json.dumps(d).encode(), i * 10_000_000)
            w.add_message(other, i * 10_000_000, b"{\"a\": 1}", i * 10_000_000)
        w.add_message(ch, 4_000_000_000, b"not json", 4_000_000_000)
        w.finish()
    rec = read_log(p)
    assert rec.fmt == "mcap" and len(rec) == 400 and rec.torque_nm is None
    assert rec.time_s[-1] == pytest.approx(3.99) and np.isnan(rec.thrust_n[0])


def test_thrust_stand_run_connect_cli(tmp_path, capsys):
    port = _free_port()
    resp = Responder(port)
    plan = tmp_path / "p.csv"
    plan.write_text("time_s,pwm_us\n0,1000\n0.2,1150\n0.5,1150\n")
    try:
        rc = main(["thrust-stand", "run", str(plan), "--connect", f"udpout:127.0.0.1:{port}", "--motor", "2",
                   "--out", str(tmp_path / "hw.mcap"), "--json"])
    finally:
        resp.close()
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and out["aborted"] is None and out["last_cmd_us"] == 1000.0
    assert {c[0] for c in resp.commands} == {2.0}


def test_motor_test_denied_aborts(tmp_path):
    port = _free_port()
    resp = Responder(port, result=2)  # MAV_RESULT_DENIED
    try:
        res = run_motor_test(f"udpout:127.0.0.1:{port}", 1, np.array([0.0, 5.0]), np.array([1300.0, 1300.0]),
                             str(tmp_path / "hw.mcap"), heartbeat_wait_s=5)
        time.sleep(0.2)
    finally:
        resp.close()
    assert res.aborted is not None and "denied" in res.aborted and res.duration_s < 3
    assert resp.commands[-1][2] == 1000.0
