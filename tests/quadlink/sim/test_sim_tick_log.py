"""The closed loop's deferred row log (quadlink.sim.tick_log, written in process or by the writer process) holds
the same messages, in the same call order, as logging every message through ``log_sample`` when it happens."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time

import pytest

from quadlink.log.procwriter import ProcessLogger
from quadlink.log.reader import read_log
from quadlink.log.writer import McapLogger
from quadlink.sim.runner import ClosedLoop
from quadlink.sim.scenarios import make_scenario
from sitl.airframe import load_airframe


class _JsonOnly:
    """The same logger without the deferred window path: the loop falls back to one ``log_sample`` per message."""

    def __init__(self, lg: McapLogger) -> None:
        self._lg = lg

    def __getattr__(self, name: str):
        if name == "window_writer":
            raise AttributeError(name)
        return getattr(self._lg, name)


def _same(a, b) -> bool:
    """Decoded values equal; NaN (a row) and null (JSON) both mean "no value"."""
    def nan(v):
        return v is None or (isinstance(v, float) and math.isnan(v))

    if nan(a) and nan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def _messages(path):
    return [(tp, t, m) for tp, t, m in read_log(path, order="call") if tp != "/log"]


@pytest.mark.parametrize(("scenario", "controller", "duration_s", "writer"), [
    ("sensor-faults", "lqr", 3.0, "inproc"),  # range dropouts and outliers, IMU spikes
    ("position-hold-gps", "pid", 2.5, "inproc"),  # GPS, the position loop
    ("position-hold", "lqr", 2.5, "inproc"),  # motion capture (logged at its delivery time, JSON)
    ("sensor-faults", "pd", 9.0, "process"),  # the windows written by the writer process (one per simulated s)
    ("position-hold", "lqr", 2.5, "process"),
])
def test_deferred_rows_equal_per_call_log(tmp_path, scenario, controller, duration_s, writer):
    af = load_airframe()
    logs = {}
    for mode in ("rows", "per_call"):
        path = tmp_path / f"{mode}.mcap"
        if mode == "rows" and writer == "process":
            lg = ProcessLogger(path, metadata={"test": mode})
        else:
            lg = McapLogger(path, metadata={"test": mode})
        logger = lg if mode == "rows" else _JsonOnly(lg)
        loop = ClosedLoop(af, make_scenario(scenario), seed=2, controller=controller, logger=logger)
        if writer == "process":
            loop.log_window_wall_s = 0.0  # a window at every check (each simulated second): many windows
        loop.run(duration_s)
        lg.close()
        logs[mode] = _messages(path)
    rows, ref = logs["rows"], logs["per_call"]
    assert len(rows) == len(ref) > 1000
    topics = {tp for tp, _t, _m in rows}
    assert {"/sensors/imu", "/sensors/baro", "/sensors/mag", "/sensors/range", "/estimate/state", "/tf",
            "/control/setpoint", "/control/wrench", "/motors/thrust", "/motors/command", "/truth/state"} <= topics
    for i, ((tp_a, t_a, m_a), (tp_b, t_b, m_b)) in enumerate(zip(rows, ref, strict=True)):
        assert (tp_a, t_a) == (tp_b, t_b), f"message {i}: {tp_a} at {t_a} vs {tp_b} at {t_b}"
        assert _same(m_a, m_b), f"message {i} ({tp_a} at {t_a}): {m_a} != {m_b}"


class _Windows:
    """A logger that only counts the closed loop's windows (ticks per window)."""

    def __init__(self) -> None:
        self.ticks: list[int] = []

    def window_writer(self, config):
        return lambda w: self.ticks.append(len(w["t"]))

    def add_close_hook(self, fn) -> None:
        self.hook = fn

    def remove_close_hook(self, fn) -> None:
        self.hook = None

    def log_event(self, ev) -> None:
        pass


@pytest.mark.parametrize(("wall_s", "expected"), [
    (math.inf, [2000, 2000, 1000]),  # 20 s at 250 Hz: windows of 8 simulated seconds, the rest at the end
    (0.0, [250] * 20),  # past the wall-time bound at every check: a window per simulated second
])
def test_window_closes_after_8_sim_s_or_its_wall_time(wall_s, expected):
    af = load_airframe()
    lg = _Windows()
    loop = ClosedLoop(af, make_scenario("hover"), seed=1, logger=lg)
    loop.log_window_wall_s = wall_s
    loop.run(20.0)
    assert lg.ticks == expected


def test_close_mid_run_writes_pending_window(tmp_path):
    """A logger closed while ticks are pending (what SIGINT's handler does) still gets them."""
    af = load_airframe()
    path = tmp_path / "mid.mcap"
    lg = McapLogger(path, metadata={})
    loop = ClosedLoop(af, make_scenario("hover"), seed=1, logger=lg)
    closed_at = {}
    orig = loop.plant.set_command
    state = {"n": 0}

    def set_command(cmd):  # close the logger from inside the loop, after 300 ticks (mid-window)
        state["n"] += 1
        if state["n"] == 301 and not closed_at:
            closed_at["t"] = loop.plant.time_s
            lg.close()
        orig(cmd)

    loop.plant.set_command = set_command
    loop.run(3.0)
    msgs = _messages(path)
    est = [t for tp, t, _m in msgs if tp == "/estimate/state"]
    assert len(est) >= 299  # the ticks done before close() are in the file
    assert max(est) <= closed_at["t"] + 1e-9


def test_sigint_finishes_the_file(tmp_path):
    path = tmp_path / "int.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "quadlink.cli.main", "sim", "--duration", "600", "--realtime",
                             "--log", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        end = time.monotonic() + 60.0  # start-up (1-5 s), then until chunks of paced flight are on disk
        while time.monotonic() < end and (not path.exists() or path.stat().st_size < 100_000):
            time.sleep(0.2)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    msgs = _messages(path)  # a finished file: summary and footer, readable without recovery
    est = [t for tp, t, _m in msgs if tp == "/estimate/state"]
    imu = [t for tp, t, _m in msgs if tp == "/sensors/imu"]
    assert est and imu and max(est) > 0.5
