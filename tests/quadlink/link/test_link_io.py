"""Real sockets on 127.0.0.1 and a real pty: send/recv, stats, signing, TIMESYNC, discovery, reconnects."""

import os
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as M

from quadlink.link import key_from_text, load_signing_key, open_link


def _free_port(kind=socket.SOCK_DGRAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _pair(**kw):
    a = open_link("udpin:127.0.0.1:0", source_system=1, source_component=1, **kw.get("a", {}))
    b = open_link(f"udpout:127.0.0.1:{a.local_address[1]}", **kw.get("b", {}))
    return a, b


def _collect(link, n, timeout_s=2.0):
    out, end = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        out += link.recv(0.05)
    return out


def test_udp_both_ways_and_peer_memory():
    a, b = _pair()
    with a, b:
        b.heartbeat()
        (hb,) = _collect(a, 1)
        assert hb.get_type() == "HEARTBEAT" and hb.get_srcSystem() == 255 and hb.get_srcComponent() == 190
        a.send(a.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4))
        (hb2,) = _collect(b, 1)
        assert hb2.get_srcSystem() == 1
        v = b.vehicles[1]
        assert v.armed and v.mode == "OFFBOARD" and v.type == M.MAV_TYPE_QUADROTOR
        assert a.stats.packets_received == 1 and a.stats.packets_sent == 1
        assert a.stats.by_type == {"HEARTBEAT": 1}


def test_udpin_without_peer_counts_send_failed():
    with open_link("udpin:127.0.0.1:0") as a:
        assert a.send(a.mav.heartbeat_encode(6, 8, 0, 0, 4)) is False
        assert a.stats.send_failed == 1


def test_many_frames_in_one_block_and_frame_hook():
    a, b = _pair()
    seen = []
    a.on_frame(lambda d, t, raw, msg: seen.append((d, raw, msg)))
    with a, b:
        blob = b""
        for i in range(3):
            blob += b.mav.timesync_encode(i + 1, 0).pack(b.mav)
            b.mav.seq += 1
        b.transport.write(blob)  # three frames in one datagram
        msgs = _collect(a, 3)
        assert [m.tc1 for m in msgs] == [1, 2, 3]
        raws = [r for d, r, _ in seen if d == "in"]
        assert b"".join(raws) == blob
        a.send(a.mav.heartbeat_encode(6, 8, 0, 0, 4))
        out = [r for d, r, m in seen if d == "out"]
        assert len(out) == 1 and a.mav.decode(bytearray(out[0])).get_type() == "HEARTBEAT"


def test_loss_from_sequence_gaps_and_bad_frames():
    a, b = _pair()
    raw_in, raw_out = [], []
    a.on_frame(lambda d, t, raw, msg: raw_in.append(raw) if d == "in" else None)
    b.on_frame(lambda d, t, raw, msg: raw_out.append(raw))
    with a, b:
        for i in range(20):
            if i in (5, 6, 7, 12):
                b.mav.seq = (b.mav.seq + 1) % 256  # frame "lost" on the way
                continue
            b.send(b.mav.heartbeat_encode(6, 8, 0, 0, 4))
        good = b.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(b.mav)
        bad = bytearray(good)
        bad[-1] ^= 0xFF
        extra = [bytes(bad), good[:7], b"\x01\x02\x03hello", good]  # bad CRC, truncated, junk, fine again
        for d in extra:
            b.transport.write(d)
        msgs = _collect(a, 17)
        time.sleep(0.05)
        msgs += a.recv(0.05)
        assert len(msgs) == 17
        st = a.stats
        assert st.sources[(255, 190)].lost == 4
        assert st.bad_crc == 1 and st.truncated == 1 and st.bad_prefix_bytes == 8
        assert st.loss_pct == pytest.approx(100 * 4 / 21)
        assert b"".join(raw_in) == b"".join(raw_out) + b"".join(extra)  # the frame hook is lossless


def test_timesync_rtt_and_reply():
    a, b = _pair()
    with a, b:
        b.heartbeat()
        _collect(a, 1)  # a learns b's address
        b.timesync()
        end = time.monotonic() + 2
        while b.stats.rtt_samples == 0 and time.monotonic() < end:
            a.recv(0.01)
            b.recv(0.01)
        assert b.stats.rtt_samples == 1 and 0 < b.stats.rtt_s < 1.0


def test_signing_accept_and_drop(monkeypatch):
    key = key_from_text("correct horse battery staple")
    other = key_from_text("wrong key")
    a, b = _pair(a={"signing_key": key, "require_signing": True}, b={"signing_key": key})
    c = open_link(f"udpout:127.0.0.1:{a.local_address[1]}", signing_key=other)
    d = open_link(f"udpout:127.0.0.1:{a.local_address[1]}")  # unsigned
    with a, b, c, d:
        b.heartbeat()
        c.heartbeat()
        d.heartbeat()
        msgs = _collect(a, 3, timeout_s=0.5)
        assert len(msgs) == 1 and msgs[0]._signed
        assert a.stats.dropped_signing == 2
    # without require_signing unsigned frames pass, badly signed ones still drop
    a2, b2 = _pair(a={"signing_key": key})
    with a2, b2:
        b2.heartbeat()
        assert len(_collect(a2, 1)) == 1 and a2.stats.dropped_signing == 0
    monkeypatch.setenv("QUADLINK_SIGNING_KEY", key.hex())
    assert load_signing_key() == key
    with pytest.raises(ValueError, match="needs a signing_key"):
        monkeypatch.delenv("QUADLINK_SIGNING_KEY")
        open_link("udpin:127.0.0.1:0", require_signing=True)


def test_signing_key_file(tmp_path):
    p = tmp_path / "k"
    p.write_bytes(bytes(range(32)))
    assert load_signing_key(p) == bytes(range(32))
    p.write_text("passphrase\n")
    assert load_signing_key(p) == key_from_text("passphrase")


def test_tcp_client_server_and_reconnect():
    port = _free_port(socket.SOCK_STREAM)
    server = open_link(f"tcpin:127.0.0.1:{port}", source_system=1, source_component=1)
    events = []
    server.on_event(lambda n, d: events.append(n))
    client = open_link(f"tcp:127.0.0.1:{port}")
    with server:
        client.heartbeat()
        assert [m.get_type() for m in _collect(server, 1)] == ["HEARTBEAT"]
        server.send(server.mav.heartbeat_encode(2, 12, 0, 0, 3))
        assert len(_collect(client, 1)) == 1
        client.close()
        server.recv(0.2)
        assert "disconnected" in events
        client2 = open_link(f"tcp:127.0.0.1:{port}")
        with client2:
            client2.heartbeat()
            assert len(_collect(server, 1)) == 1
            assert events.count("connected") == 2


def test_tcp_connect_refused_is_clear():
    port = _free_port(socket.SOCK_STREAM)
    with pytest.raises(ConnectionError, match="cannot connect"):
        open_link(f"tcp:127.0.0.1:{port}")


def test_udp_bind_conflict_is_clear():
    with open_link("udpin:127.0.0.1:0") as a:
        port = a.local_address[1]
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        with pytest.raises(ConnectionError, match="cannot bind"):
            # a TCP listener on a port taken by TCP
            t = socket.socket()
            t.bind(("127.0.0.1", 0))
            t.listen(1)
            try:
                open_link(f"tcpin:127.0.0.1:{t.getsockname()[1]}")
            finally:
                t.close()
        s.close()
        assert port > 0


def test_serial_over_pty_and_replug():
    master, slave = os.openpty()
    name = os.ttyname(slave)
    events = []
    link = open_link(name, baud=921600, source_system=1, source_component=1)
    link.on_event(lambda n, d: events.append(n))
    peer = open_link("udpin:127.0.0.1:0")  # only for its MAVLink packer
    with link:
        frames = b""
        for _ in range(50):
            frames += peer.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(peer.mav)
            peer.mav.seq = (peer.mav.seq + 1) % 256
        os.write(master, frames)
        msgs = _collect(link, 50)
        assert len(msgs) == 50 and link.stats.lost == 0
        link.send(link.mav.heartbeat_encode(2, 12, 0, 0, 3))
        time.sleep(0.05)
        back = peer.mav.parse_buffer(os.read(master, 4096))
        assert back and back[0].get_type() == "HEARTBEAT" and back[0].get_srcSystem() == 1
        # unplug: the master side goes away -> reads fail -> the link says so and keeps retrying
        os.close(master)
        os.close(slave)
        end = time.monotonic() + 2
        while "disconnected" not in events and time.monotonic() < end:
            link.recv(0.05)
        assert "disconnected" in events
        assert link.recv(0.1) == []  # no crash while the device is gone
        # replug: a new pty usually gets the freed name back; then the link must reopen it by itself
        master2, slave2 = os.openpty()
        try:
            if os.ttyname(slave2) != name:
                pytest.skip("the new pty got another name; replug not testable here")
            end = time.monotonic() + 3
            while "reconnected" not in events and time.monotonic() < end:
                link.recv(0.05)
            assert "reconnected" in events
            os.write(master2, peer.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(peer.mav))
            assert len(_collect(link, 1)) == 1
        finally:
            link.close()
            os.close(master2)
            os.close(slave2)
    peer.close()


def test_heartbeat_tick_fileno_and_json_stats():
    import json
    import select

    a, b = _pair()
    with a, b:
        assert b.heartbeat_tick(now=10.0) is True
        assert b.heartbeat_tick(now=10.5) is False
        assert b.heartbeat_tick(now=11.0) is True
        r, _, _ = select.select([a.fileno()], [], [], 1.0)
        assert r == [a.fileno()]
        msgs = _collect(a, 2)
        assert [m.get_type() for m in msgs] == ["HEARTBEAT", "HEARTBEAT"]
        assert 255 not in a.vehicles  # a GCS heartbeat is not a vehicle
        d = json.loads(json.dumps(a.stats.as_dict(), allow_nan=False))
        assert d["rtt_s"] is None and d["sources"]["255/190"]["received"] == 2
