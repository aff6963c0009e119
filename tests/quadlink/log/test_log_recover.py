"""Crash safety: SIGKILL mid-run loses at most ~1 s after `quadlink log recover`; SIGTERM finishes the file."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from quadlink.log.reader import LogContents, LogTruncatedError, read_contents, read_log
from quadlink.log.recover import recover

WRITER = r'''
import sys, time, numpy as np
from quadlink.log.writer import McapLogger, install_signal_finish
from quadlink.samples import ImuSample
lg = McapLogger(sys.argv[1], metadata={"test": "kill"}, flush_interval_s=1.0)
install_signal_finish(lg)
imu = ImuSample(0.0, np.zeros(3), np.array([0, 0, -9.81]))
t0 = time.monotonic()
print("ready", flush=True)
while True:
    t = time.monotonic() - t0
    lg.log_sample("/sensors/imu", imu, t)
    time.sleep(0.0005)
'''


def _run_cli(module: str, argv: list[str]) -> tuple[int, str, str]:
    """Run one quadlink subcommand module the way quadlink.cli.main does (exit code, stdout, stderr)."""
    import contextlib
    import importlib
    import io

    from quadlink.cli.main import UsageError

    mod = importlib.import_module(f"quadlink.cli.{module}")
    p = argparse.ArgumentParser(prog="quadlink")
    sub = p.add_subparsers(dest="command")
    mod.add_parser(sub)
    args = p.parse_args(argv)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = int(args.func(args) or 0)
        except UsageError as exc:
            print(f"quadlink {args.command}: {exc}", file=sys.stderr)
            rc = 2
    return rc, out.getvalue(), err.getvalue()


def _start(path: Path) -> tuple[subprocess.Popen, float]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()
    assert line.strip() == "ready"
    return proc, time.monotonic()


def test_sigkill_then_recover_keeps_all_but_the_last_second(tmp_path):
    path = tmp_path / "killed.mcap"
    proc, t_start = _start(path)
    try:
        time.sleep(3.5)
        elapsed = time.monotonic() - t_start
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    with pytest.raises(LogTruncatedError):
        list(read_log(path))
    rc, out, _err = _run_cli("log", ["log", "recover", str(path), "--out", str(tmp_path / "fixed.mcap"), "--json"])
    assert rc == 0
    res = json.loads(out.strip().splitlines()[-1])
    assert not res["was_complete"]
    contents, counts = read_contents(tmp_path / "fixed.mcap", allow_truncated=False)
    assert contents.complete
    times = [t for _tp, t, _m in read_log(tmp_path / "fixed.mcap", ["/sensors/imu"])]
    assert times and times[-1] >= elapsed - 1.5, (times[-1], elapsed)
    assert contents.metadata["quadlink"]["test"] == "kill"
    # the recovered file is itself valid for every reader path
    assert counts["/sensors/imu"] == len(times) == res["messages"] - counts.get("/log", 0)


def test_sigterm_finishes_the_file(tmp_path):
    path = tmp_path / "term.mcap"
    proc, _t = _start(path)
    try:
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 128 + signal.SIGTERM
    contents = LogContents()
    n = sum(1 for _ in read_log(path, contents=contents))
    assert contents.complete and n > 100


def test_recover_of_a_complete_file_copies_it(tmp_path):
    from quadlink.log.writer import McapLogger
    from quadlink.samples import Wrench

    path = tmp_path / "ok.mcap"
    with McapLogger(path, metadata={"a": "b"}, attachments={"x.txt": b"1"}) as lg:
        for i in range(10):
            import numpy as np
            lg.log_sample("/control/wrench", Wrench(i * 0.1, 1.0, np.zeros(3)), i * 0.1)
    r = recover(path)
    assert r.complete and r.out_path.name == "ok.recovered.mcap"
    c, counts = read_contents(r.out_path, allow_truncated=False)
    assert counts == read_contents(path)[1]
    assert c.attachments == {"x.txt": b"1"}


def test_cli_bad_files_exit_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap at all")
    for argv in (["log", "info", str(bad)], ["log", "recover", str(bad)], ["log", "info", str(tmp_path / "none.mcap")]):
        rc, _out, err = _run_cli("log", argv)
        assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_cli_info_of_truncated_file_says_so(tmp_path):
    import numpy as np

    from quadlink.log.writer import McapLogger
    from quadlink.samples import MagSample

    path = tmp_path / "x.mcap"
    with McapLogger(path, metadata={}, chunk_size=2048) as lg:
        for i in range(500):
            lg.log_sample("/sensors/mag", MagSample(i * 0.02, np.ones(3)), i * 0.02)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.6)])
    rc, out, _ = _run_cli("log", ["log", "info", str(path), "--json"])
    info = json.loads(out.strip().splitlines()[-1])
    assert rc == 0 and not info["complete"] and "recover" in info["problem"]
    assert 0 < info["topics"]["/sensors/mag"]["messages"] < 500
