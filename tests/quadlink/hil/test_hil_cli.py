"""``quadlink hil``: usage errors exit 2, a run without a peer exits 1 with a JSON last line, a run with one 0."""

from __future__ import annotations

import json
import socket
import struct
import threading
import time

import pytest

from quadlink.cli.main import main


@pytest.mark.parametrize("argv", [
    ["hil", "--peer", "px4-hitl"],  # HITL needs --connect
    ["hil", "--peer", "px4-sitl", "--connect", "udpin:127.0.0.1:0"],  # PX4 SITL connects to us over TCP
    ["hil", "--peer", "ardupilot-json", "--connect", "tcpin:127.0.0.1:0"],
    ["hil", "--peer", "px4-hitl", "--connect", "/dev/quadlink-none", "--baud", "57600"],  # line too slow
    ["hil", "--peer", "px4-sitl", "--channel-map", "1,2,3"],
    ["hil", "--peer", "px4-sitl", "--airframe", "no_such_airframe"],
    ["hil", "--peer", "px4-sitl", "--connect", "tcpin:127.0.0.1:0", "--duration", "-1"],
])
def test_usage_errors_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "quadlink hil:" in capsys.readouterr().err


def test_no_peer_exits_1_with_json(capsys):
    rc = main(["hil", "--peer", "ardupilot-json", "--connect", "udpin:127.0.0.1:0", "--connect-timeout", "0.3",
               "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 1
    rep = json.loads(out[-1])
    assert rep["ok"] is False and rep["frames_in"] == 0 and rep["backend"] == "ardupilot-json"
    assert rep["extra"]["connect_timeouts"] == 1


def test_px4_sitl_no_peer_exits_1(capsys):
    rc = main(["hil", "--peer", "px4-sitl", "--connect", "tcpin:127.0.0.1:0", "--connect-timeout", "0.3", "--json"])
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 1 and rep["extra"]["connect_timeouts"] == 1 and rep["steps"] == 0


def test_ardupilot_run_exits_0(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    result = {}
    th = threading.Thread(target=lambda: result.setdefault("rc", main(
        ["hil", "--peer", "ardupilot-json", "--connect", f"udpin:127.0.0.1:{port}", "--duration", "0.1", "--json"])))
    th.start()
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.settimeout(0.2)
    k = 0
    deadline = time.monotonic() + 20
    while th.is_alive() and time.monotonic() < deadline:
        cli.sendto(struct.pack("<HHI16H", 18458, 400, k, *([1000] * 16)), ("127.0.0.1", port))
        try:
            cli.recv(65536)
            k += 1
        except TimeoutError:
            pass
    th.join(timeout=5)
    cli.close()
    assert result["rc"] == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep["ok"] and rep["steps"] == 40 and rep["sim_time_s"] == pytest.approx(0.1)
