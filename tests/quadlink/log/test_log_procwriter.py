"""The writer-process logger (``quadlink.log.procwriter``) writes what the in-process logger writes."""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from quadlink import samples as qs
from quadlink.log import replay as R
from quadlink.log.procwriter import ProcessLogger
from quadlink.log.reader import read_log
from quadlink.log.writer import LoggerError, McapLogger

REPO = Path(__file__).resolve().parents[3]


def _messages(path: Path) -> list[tuple[str, float, dict]]:
    return [(tp, t, m) for tp, t, m in read_log(path) if tp != "/log"]


def _same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(x == y for x, y in zip(a, b, strict=True))


def _json_shape(v):
    """A decoded message as its JSON channel gives it: NaN -> None (row channels keep NaN)."""
    if isinstance(v, dict):
        return {k: _json_shape(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return type(v)(_json_shape(x) for x in v)
    return None if isinstance(v, float) and math.isnan(v) else v


def test_closed_loop_log_identical_to_in_process(tmp_path: Path) -> None:
    from quadlink.log.session import open_sim_logger
    from quadlink.sim.runner import ClosedLoop
    from quadlink.sim.scenarios import make_scenario
    from sitl.airframe import load_airframe

    af = load_airframe("quad_x_450")
    args = argparse.Namespace(estimator="ekf", controller="lqr", seed=0, control_hz=250.0, physics_hz=1000.0,
                              scenario="hover")
    out = {}
    for proc in (False, True):
        p = tmp_path / f"run_{proc}.mcap"
        lg = open_sim_logger(p, airframe=af, args=args, signals=False, process=proc)
        assert isinstance(lg, ProcessLogger) is proc
        ClosedLoop(af, make_scenario("hover"), seed=0, logger=lg).run(1.5)
        lg.close()
        out[proc] = ([(tp, t, _json_shape(m)) for tp, t, m in read_log(p, order="call")], lg.message_count,
                     sorted(lg.topics))
    # same topics, times, contents, in the same call order (both write the loop's windows as CDR rows: in
    # process, or pickled to the writer process)
    assert _same(out[False][0], out[True][0])
    assert out[False][1] == out[True][1] == len(out[True][0])
    assert out[False][2] == out[True][2]
    rep = R.replay_log(tmp_path / "run_True.mcap")
    assert rep.ok and rep.topics["/motors/command"].compared > 300
    assert rep.input_source.endswith("(rows)")  # a row log: the bulk replay


def _feed(lg) -> None:
    rej = {"range": 0}
    est = qs.StateEstimate(0.01, np.zeros(3), np.zeros(3), -1.0, 0.0, rejected=rej, nis={"range": math.nan})
    lg.log_sample("/estimate/state", est, 0.01)
    rej["range"] = 5  # mutated between the two logs: each message keeps the value at its log time
    lg.log_sample("/estimate/state", est, 0.02)
    for k in range(50):
        t = 0.03 + k * 0.002
        lg.log_sample("/sensors/imu", qs.ImuSample(t, np.array([0.1, -0.0, math.nan]), np.array([0.0, 1e-300, -9.81]),
                                                   truth_gyro_frd_rad_s=None if k % 2 else np.ones(3)), t)
        lg.log_sample("/motors/command", qs.EscCommand(t, np.arange(4, dtype=np.int64) + k), t)  # int array
        lg.log_sample("/ragged", qs.EscCommand(t, np.zeros(1 + k % 3)), t)  # lengths differ
        lg.log_sample("/weird", qs.EscCommand(t, np.zeros((1, 3))), t)  # 2-D, same len as a (1,) array
        lg.log_sample("/weird", qs.EscCommand(t + 1e-4, np.zeros(1)), t + 1e-4)
    lg.log_event({"time_s": 0.05, "kind": "gust", "amplitude": [1.0, 2.0]})
    lg.log_json("/reference/x/attitude", {"roll_rad": 0.1, "note": "ü"}, 0.06, schema_name="ref")
    lg.log_sample("/control/setpoint", {"pd_m": -1.0}, 0.07)  # a dict, then a dataclass on the same topic
    lg.log_sample("/control/setpoint", qs.Setpoint(0.08, -1.0), 0.08)
    lg.log_text("done", level=3, time_s=0.09)
    lg.add_metadata("extra", {"a": 1})


def test_api_mix_and_fallback_columns_identical(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    with McapLogger(a, metadata={"x": 1}) as lg:
        _feed(lg)
    with ProcessLogger(b, metadata={"x": 1}, batch=7) as lg:  # small batches: class switches mid-batch
        _feed(lg)
    ma, mb = _messages(a), _messages(b)
    assert _same(ma, mb)
    est = [m for tp, _t, m in mb if tp == "/estimate/state"]
    assert [e["rejected"]["range"] for e in est] == [0, 5]  # each copied when logged
    assert any(tp == "/tf" for tp, _t, _m in mb) is False
    assert lg.message_count == len(list(read_log(b)))


def test_bad_path_fails_at_construction(tmp_path: Path) -> None:
    with pytest.raises(LoggerError, match="cannot write"):
        ProcessLogger(tmp_path / "no" / "such" / "dir.mcap", metadata={})


def test_killed_parent_leaves_a_finished_file(tmp_path: Path) -> None:
    p = tmp_path / "killed.mcap"
    code = textwrap.dedent(f"""
        import os, signal, numpy as np
        from quadlink import samples as qs
        from quadlink.log.procwriter import ProcessLogger
        lg = ProcessLogger({str(p)!r}, metadata={{}}, batch=100)
        for k in range(1000):
            lg.log_sample("/sensors/imu", qs.ImuSample(k * 0.002, np.zeros(3), np.ones(3)), k * 0.002)
        lg.sync()  # everything in the pipe (the sender thread has written it)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r = subprocess.run([sys.executable, "-c", code], env=env, timeout=60, capture_output=True)
    assert r.returncode == -9
    deadline = time.monotonic() + 20
    while True:  # the writer finishes the file on EOF of its pipe
        try:
            msgs = [m for m in read_log(p) if m[0] == "/sensors/imu"]
            break
        except Exception:  # noqa: BLE001 - not finished yet
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    assert len(msgs) == 1000  # everything in the pipe before the kill


def test_fast_decoder_matches_generic(tmp_path: Path) -> None:
    """``sample_from_dict``'s generated fast path builds the same samples as the per-field decoders."""
    s = qs.StateEstimate(0.5, np.array([0.1, math.nan, -0.0]), np.zeros(3), -1.0, 0.2, quat_wxyz=None,
                         cov_diag=np.ones(15), state_names=("a", "b"), innovations={"range": math.nan},
                         rejected={"range": 2})
    d = R.sample_to_dict(s)
    fast = R.sample_from_dict("/estimate/state", d)
    decs = R._DECODERS[qs.StateEstimate]
    slow = qs.StateEstimate(**{k: dec(d[k]) for k, dec in decs.items() if k in d})
    for f in dataclasses.fields(qs.StateEstimate):
        x, y = getattr(fast, f.name), getattr(slow, f.name)
        if isinstance(y, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)
            assert np.array_equal(np.signbit(x), np.signbit(y))
        elif isinstance(y, dict):
            assert x.keys() == y.keys()
        else:
            assert type(x) is type(y) and (x == y or (x != x and y != y))
    partial = {k: v for k, v in d.items() if k != "cov_diag"}  # a key missing: the generic path
    assert R.sample_from_dict("/estimate/state", partial).cov_diag.shape == (0,)
