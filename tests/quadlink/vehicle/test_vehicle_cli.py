"""``quadlink vehicle`` in its own process, driven by ``quadlink params`` and ``quadlink status`` (real UDP)."""

import argparse
import importlib
import json
import socket
import subprocess
import sys

import pytest

from quadlink.cli.main import UsageError


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _run(module: str, argv: list[str]) -> int:
    """Parse and run one subcommand module on its own (independent of the other registered subcommands)."""
    mod = importlib.import_module(f"quadlink.cli.{module}")
    p = argparse.ArgumentParser(prog="quadlink")
    mod.add_parser(p.add_subparsers(dest="command"))
    args = p.parse_args(argv)
    return args.func(args)


RUNNER = ("import argparse, sys, quadlink.cli.vehicle as v; p = argparse.ArgumentParser(); "
          "v.add_parser(p.add_subparsers(dest='command')); a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))")


@pytest.fixture(scope="module")
def vehicle_port():
    port = _free_udp_port()
    proc = subprocess.Popen([sys.executable, "-c", RUNNER, "vehicle", "--connect", f"udpin:127.0.0.1:{port}",
                             "--duration", "25", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield port, proc
    finally:
        proc.terminate()
        proc.wait(10)


def test_params_get_set_dump_load(vehicle_port, tmp_path, capsys):
    port, _ = vehicle_port
    conn = f"udpout:127.0.0.1:{port}"
    assert _run("params", ["params", conn, "get", "PWM_MAIN_MIN", "--json", "--timeout", "10"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["params"] == {"PWM_MAIN_MIN": 1000}
    assert _run("params", ["params", conn, "set", "COM_OF_LOSS_T", "0.75", "--json", "--timeout", "10"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["params"]["COM_OF_LOSS_T"] == pytest.approx(0.75)
    f = tmp_path / "p.txt"
    assert _run("params", ["params", conn, "dump", str(f), "--timeout", "10"]) == 0
    text = f.read_text()
    assert "SYS_HITL 1 INT32" in text and "HIL_ACT_FUNC4 104 INT32" in text and "COM_OF_LOSS_T 0.75" in text
    load = tmp_path / "l.txt"
    load.write_text("# set two\nPWM_MAIN_MAX 1900\nMAV_SYS_ID 1 INT32\n")
    assert _run("params", ["params", conn, "load", str(load), "--json", "--timeout", "10"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["params"] == {"PWM_MAIN_MAX": 1900, "MAV_SYS_ID": 1}
    assert _run("params", ["params", conn, "get", "NO_SUCH", "--timeout", "1"]) == 1


def test_status_lists_the_vehicle(vehicle_port, capsys):
    port, _ = vehicle_port
    assert _run("status", ["status", f"udpout:127.0.0.1:{port}", "--duration", "2.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.splitlines()[-1])
    v = out["vehicles"]["1"]
    assert v["mode"] == "MANUAL" and v["armed"] is False and v["autopilot"] == 12 and v["type"] == 2
    assert out["link"]["packets_received"] > 3 and out["link"]["rtt_s"] > 0
    assert v["attitude_rad"] is not None


def test_bad_usage():
    with pytest.raises(UsageError, match="unknown form"):
        _run("params", ["params", "nonsense", "get", "X"])
    with pytest.raises(UsageError, match="takes 2"):
        _run("params", ["params", "udpout:127.0.0.1:9", "set", "X"])
    with pytest.raises(UsageError, match="port"):
        _run("offboard", ["offboard", "--connect", "udpin:127.0.0.1:notaport"])
    with pytest.raises(UsageError, match="115200 baud carries at most"):
        _run("offboard", ["offboard", "--connect", "/dev/ttyUSB9,115200", "--imu-rate", "250"])
    with pytest.raises(UsageError, match="sysid"):
        _run("vehicle", ["vehicle", "--connect", "udpin:127.0.0.1:0", "--sysid", "300"])


def test_status_nothing_there(capsys):
    assert _run("status", ["status", f"udpin:127.0.0.1:{_free_udp_port()}", "--duration", "0.3"]) == 1
    assert "no vehicle seen" in capsys.readouterr().out


def test_offboard_without_vehicle_exits_1(capsys):
    port = _free_udp_port()
    rc = _run("offboard", ["offboard", "--connect", f"udpin:127.0.0.1:{port}", "--estimator", "tilt",
                           "--duration", "0.5", "--json"])
    assert rc == 1
    out = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert out["reached_control"] is False and out["targets_sent"] == 0
