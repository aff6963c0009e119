"""The terminal view as a person uses it: ``quadlink vehicle --tui`` and ``quadlink status --tui`` in tmux,
keys sent with send-keys, the screen read with capture-pane ('a' then 'y' arms the vehicle, 'q' quits)."""

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux not installed (apt-get install -y tmux)")

QUADLINK = [sys.executable, "-m", "quadlink.cli.main"]


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Tmux:
    def __init__(self, tmp: Path):
        self.sock = f"quadlink-test-{os.getpid()}"
        self.tmp = tmp
        self.started = False

    def tmux(self, *a: str) -> str:
        return subprocess.run(["tmux", "-L", self.sock, *a], capture_output=True, text=True, timeout=10).stdout

    def window(self, name: str, argv: list[str]) -> None:
        # the command runs in a real terminal (the tmux pane); "; sleep" keeps the last screen readable
        cmd = " ".join(argv) + f"; echo EXIT=$? > {self.tmp / name}.rc; sleep 30"
        env = f"env OPENBLAS_NUM_THREADS=1 TERM=xterm-256color PYTHONPATH={Path.cwd()} "
        if not self.started:
            self.tmux("new-session", "-d", "-s", "t", "-n", name, "-x", "130", "-y", "45", env + cmd)
            self.started = True
        else:
            self.tmux("new-window", "-t", "t", "-n", name, env + cmd)

    def screen(self, name: str) -> str:
        return self.tmux("capture-pane", "-p", "-t", f"t:{name}")

    def wait(self, name: str, text: str, timeout: float = 45.0) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            s = self.screen(name)
            if text in s:
                return s
            time.sleep(0.3)
        raise AssertionError(f"'{text}' not on the {name} screen after {timeout} s:\n{self.screen(name)}")

    def keys(self, name: str, *k: str) -> None:
        self.tmux("send-keys", "-t", f"t:{name}", *k)

    def kill(self) -> None:
        subprocess.run(["tmux", "-L", self.sock, "kill-server"], capture_output=True, timeout=10)


@pytest.fixture
def tmux(tmp_path):
    t = Tmux(tmp_path)
    try:
        yield t
    finally:
        t.kill()


def test_status_tui_shows_vehicle_and_arms_it(tmux, tmp_path):
    port = _free_udp_port()
    tmux.window("veh", QUADLINK + ["vehicle", "--connect", f"udpin:127.0.0.1:{port}", "--no-preflight",
                                   "--duration", "90", "--tui"])
    tmux.window("gcs", QUADLINK + ["status", f"udpout:127.0.0.1:{port}", "--tui"])
    s = tmux.wait("gcs", "vehicle 1/1 quadrotor px4: mode MANUAL disarmed")
    assert "attitude (vehicle): roll" in s and "[a] arm  [d] disarm  [q] quit" in s
    tmux.wait("gcs", "rtt ")  # TIMESYNC round trip measured
    tmux.keys("gcs", "a")
    tmux.wait("gcs", ">>> ARM vehicle? press 'y' to confirm")
    assert "ARMED" not in tmux.screen("gcs").split("seen")[0]
    tmux.keys("gcs", "y")
    s = tmux.wait("gcs", "mode MANUAL ARMED")
    assert "arm/disarm: accepted" in s
    # the vehicle's own view shows the same state (its HEARTBEAT) and the event
    s = tmux.wait("veh", "ARMED")
    assert "quadlink vehicle sysid 1" in s and "armed" in s
    tmux.keys("gcs", "d")
    tmux.keys("gcs", "y")
    tmux.wait("gcs", "mode MANUAL disarmed")
    tmux.keys("gcs", "q")
    end = time.monotonic() + 15
    while time.monotonic() < end and not (tmp_path / "gcs.rc").exists():
        time.sleep(0.2)
    assert (tmp_path / "gcs.rc").read_text().strip() == "EXIT=0"
    tmux.keys("veh", "q")
    end = time.monotonic() + 15
    while time.monotonic() < end and not (tmp_path / "veh.rc").exists():
        time.sleep(0.2)
    assert (tmp_path / "veh.rc").read_text().strip() == "EXIT=0"
    assert "armed" in tmux.screen("veh")  # the final summary printed after the view closed
