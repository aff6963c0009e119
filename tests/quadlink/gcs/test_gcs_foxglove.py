"""Live Foxglove: a protocol-level WebSocket client (subprotocol ``foxglove.sdk.v1``) subscribes to the
sink's channels and receives the closed loop's messages, while the same run writes its MCAP (tee)."""

import json
import struct
import threading
import time

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install foxglove-sdk)")
ws_client = pytest.importorskip("websockets.sync.client", reason="websockets not installed (pip install websockets)")

from quadlink.gcs.foxglove_live import FoxgloveSink, Tee  # noqa: E402
from quadlink.log.reader import read_contents  # noqa: E402
from quadlink.log.writer import McapLogger  # noqa: E402
from sitl.samples import TruthState  # noqa: E402


class Client:
    """ws-protocol client: collects advertised channels, subscribes to ``want`` topics, keeps binary
    MessageData frames (opcode 1, subscription id u32, log time u64 ns, payload)."""

    def __init__(self, url: str, want: set[str]):
        self.ws = ws_client.connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=10).__enter__()
        self.want = want
        self.channels: dict[int, dict] = {}
        self.subs: dict[int, str] = {}
        self.got: dict[str, list[tuple[int, dict]]] = {}
        self.server_info: dict | None = None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        next_sub = 1
        while not self._stop.is_set():
            try:
                m = self.ws.recv(timeout=0.1)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - closed
                return
            if isinstance(m, bytes):
                op, sub, t_ns = struct.unpack_from("<BIQ", m)
                if op == 1 and sub in self.subs:
                    self.got.setdefault(self.subs[sub], []).append((t_ns, json.loads(m[13:])))
                continue
            msg = json.loads(m)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                subs = []
                for c in msg["channels"]:
                    self.channels[c["id"]] = c
                    if c["topic"] in self.want:
                        subs.append({"id": next_sub, "channelId": c["id"]})
                        self.subs[next_sub] = c["topic"]
                        next_sub += 1
                if subs:
                    self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def wait(self, cond, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not cond():
            time.sleep(0.02)
        return cond()

    def close(self):
        self._stop.set()
        self.ws.close()
        self.thread.join(2)


def test_sink_serves_samples_and_tf():
    sink = FoxgloveSink(port=0, topics={})  # channels created on first use
    z = np.zeros(3)
    tr = TruthState(1.0, np.arange(12.0), np.array([1.0, 0, 0, 0]), z, z, z, np.zeros(4), z)
    sink.log_sample("/truth/state", tr, 1.0)  # advertises /truth/state and /tf
    c = Client(sink.url, {"/truth/state", "/tf"})
    try:
        assert c.wait(lambda: len(c.subs) == 2)
        i = 0
        assert c.wait(lambda: (sink.log_sample("/truth/state", tr, 2.0 + i * 0.01) or len(c.got) == 2))
        assert c.server_info is not None and c.server_info["name"] == "quadlink"
        ch = {v["topic"]: v for v in c.channels.values()}
        assert ch["/truth/state"]["schemaName"] == "quadlink.TruthState" and ch["/truth/state"]["encoding"] == "json"
        assert ch["/tf"]["schemaName"] == "foxglove.FrameTransform"
        t_ns, msg = c.got["/truth/state"][0]
        assert t_ns == 2_000_000_000 and msg["state"][:3] == [0.0, 1.0, 2.0]
        tf = c.got["/tf"][0][1]  # NED (0, 1, 2) -> ENU (x = pe, y = pn, z = -pd)
        assert tf["translation"] == {"x": 1.0, "y": 0.0, "z": -2.0} and tf["child_frame_id"] == "base_link"
        with pytest.raises(Exception, match="400"):  # only the current subprotocol is spoken (docs/gcs.md)
            ws_client.connect(sink.url, subprotocols=["foxglove.websocket.v1"], open_timeout=5)
    finally:
        c.close()
        sink.close()


def test_closed_loop_tee_to_mcap_and_foxglove(tmp_path):
    from quadlink.sim.runner import ClosedLoop
    from quadlink.sim.scenarios import make_scenario
    from sitl.airframe import load_airframe

    sink = FoxgloveSink(port=0)
    path = tmp_path / "run.mcap"
    mcap = McapLogger(path, metadata={"test": "tee"})
    c = Client(sink.url, {"/estimate/state", "/motors/command"})
    try:
        loop = ClosedLoop(load_airframe("quad_x_450"), make_scenario("hover"), logger=Tee(mcap, sink))
        loop.run(1.5, realtime=True)  # paced, so the client subscribes while the run goes on
        mcap.close()
        assert c.wait(lambda: len(c.got.get("/estimate/state", [])) > 5 and "/motors/command" in c.got)
    finally:
        c.close()
        sink.close()
    est = c.got["/estimate/state"]
    assert all(b[0] > a[0] for a, b in zip(est, est[1:], strict=False))  # simulated log time, increasing
    assert {"euler_rad", "pd_m", "nis"} <= set(est[-1][1])
    _, counts = read_contents(path)
    assert counts["/estimate/state"] > len(est) - 1 and counts["/truth/state"] > 0
    assert {v["topic"] for v in c.channels.values()} >= {"/estimate/state", "/truth/state", "/tf", "/sensors/imu"}


def test_tee_drops_a_failing_sink():
    class Bad:
        def log_sample(self, *a):
            raise RuntimeError("boom")

        def close(self):
            pass

    class Good:
        n = 0

        def log_sample(self, *a):
            self.n += 1

        def log_event(self, *a):
            self.n += 1

        def close(self):
            pass

    g = Good()
    t = Tee(Bad(), g, None)
    t.log_sample("/x", {}, 0.0)
    t.log_sample("/x", {}, 0.1)
    t.log_event({"type": "e"})
    assert g.n == 3 and len(t.sinks) == 1 and "boom" in t.errors[0]


def test_sim_cli_foxglove_flag(capsys):
    from quadlink.cli.main import main

    assert main(["sim", "--duration", "1", "--foxglove", "0", "--no-log", "--json"]) == 0
    cap = capsys.readouterr()
    assert "foxglove: live on ws://127.0.0.1:" in cap.err and "foxglove.sdk.v1" in cap.err
    m = json.loads(cap.out.splitlines()[-1])
    assert m["crashed"] is False and m["realtime_factor"] < 2.0  # --foxglove paces to the wall clock
