#!/usr/bin/env python3
"""Link-layer figures: parse_buffer vs parse_char, packing, UDP round trip, serial (pty) throughput.

    python scripts/bench_link.py                 # pty run 10 s
    python scripts/bench_link.py --duration 60   # the issue's figure

1. parse: N HIL_SENSOR frames parsed byte by byte (``parse_char``) and in 64 KiB blocks (``parse_buffer``).
2. pack: HIL_SENSOR frames packed per second.
3. UDP loopback round trip: HIL_SENSOR -> built-in vehicle (its own process) -> HIL_ACTUATOR_CONTROLS,
   p50/p99 latency.
4. pty at the serial baud: a writer sends full 77-byte HIL_SENSOR frames at --rate Hz (1000 Hz x 77 B x
   10 bit = 83.6 % of 921600 baud) to a Link opened on the pty's slave end in another process; counts lost
   (sequence gaps), bad and received frames. A pty does not throttle to the baud rate: this measures the
   software path (block reads + parse_buffer) at the line's frame rate, with check_line_rate guarding
   the line itself.
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import time

import numpy as np
from pymavlink.dialects.v20 import common as M

from quadlink.link import check_line_rate, open_link
from quadlink.link.linerate import BITS_PER_BYTE_8N1


def hil_sensor(mav, i: int):
    """A full-length HIL_SENSOR (every field non-zero, so MAVLink 2 trims nothing: 77 bytes)."""
    return mav.hil_sensor_encode(i * 1000 + 1, 0.01, -0.02, -9.81, 0.001, 0.002, -0.003, 0.2, 0.01, 0.4, 1013.25,
                                 0.01, 12.5, 25.0, 0x1FFF, 1)


def bench_parse(n: int) -> dict:
    mav = M.MAVLink(None, 1, 1)
    frames = []
    for i in range(n):
        frames.append(hil_sensor(mav, i).pack(mav))
        mav.seq = (mav.seq + 1) % 256
    blob = b"".join(frames)
    frame_len = len(frames[0])
    p = M.MAVLink(None)
    p.robust_parsing = True
    n_char = min(n, 3000)
    part = blob[: n_char * frame_len]
    t = time.perf_counter()
    got_c = 0
    for b in part:
        if p.parse_char(bytes((b,))) is not None:
            got_c += 1
    dt_c = time.perf_counter() - t
    p = M.MAVLink(None)
    p.robust_parsing = True
    t = time.perf_counter()
    got_b = 0
    for k in range(0, len(blob), 65536):
        got_b += len(p.parse_buffer(blob[k:k + 65536]) or [])
    dt_b = time.perf_counter() - t
    assert got_c == n_char and got_b == n
    t = time.perf_counter()
    for i in range(n):
        hil_sensor(mav, i).pack(mav)
    dt_p = time.perf_counter() - t
    return {"frame_bytes": frame_len, "parse_char_msg_s": got_c / dt_c, "parse_buffer_msg_s": got_b / dt_b,
            "pack_msg_s": n / dt_p}


def _vehicle_proc(port_q, stop_s: float) -> None:
    from quadlink.vehicle import BuiltinVehicle

    link = open_link("udpin:127.0.0.1:0")
    port_q.put(link.local_address[1])
    BuiltinVehicle(link).run(duration_s=stop_s, poll_s=0.01)
    link.close()


def bench_rtt(n: int) -> dict:
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    proc = ctx.Process(target=_vehicle_proc, args=(q, 60.0), daemon=True)
    proc.start()
    try:
        port = q.get(timeout=30)
        link = open_link(f"udpout:127.0.0.1:{port}", source_system=1, source_component=51)
        lat = []
        lost = 0
        for i in range(n + 50):
            t0 = time.perf_counter()
            link.send(hil_sensor(link.mav, i))
            m = link.recv_match("HIL_ACTUATOR_CONTROLS", timeout_s=0.5)
            if m is None:
                lost += 1
                continue
            if i >= 50:  # warm-up
                lat.append(time.perf_counter() - t0)
        link.close()
    finally:
        proc.terminate()
        proc.join(5)
    a = np.array(lat) * 1e3
    return {"rtt_n": len(lat), "rtt_lost": lost, "rtt_p50_ms": float(np.percentile(a, 50)),
            "rtt_p99_ms": float(np.percentile(a, 99)), "rtt_max_ms": float(a.max())}


def _pty_reader(name: str, baud: int, duration_s: float, q) -> None:
    link = open_link(name, baud=baud)
    n = 0
    end = time.monotonic() + duration_s
    idle_since = None
    while True:
        msgs = link.recv(0.05)
        n += sum(1 for m in msgs if m.get_type() == "HIL_SENSOR")
        now = time.monotonic()
        if msgs:
            idle_since = None
        elif now > end:
            idle_since = idle_since or now
            if now - idle_since > 0.5:
                break
    st = link.stats
    q.put({"received": n, "lost": st.lost, "bad": st.errors, "bad_prefix_bytes": st.bad_prefix_bytes})
    link.close()


def bench_pty(duration_s: float, rate_hz: float, baud: int) -> dict:
    mav = M.MAVLink(None, 1, 1)
    frame_len = len(hil_sensor(mav, 0).pack(mav))
    reason = check_line_rate(baud, frame_len, rate_hz, raise_error=False)
    master, slave = os.openpty()
    name = os.ttyname(slave)
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    proc = ctx.Process(target=_pty_reader, args=(name, baud, duration_s + 0.5, q), daemon=True)
    proc.start()
    time.sleep(1.0)  # reader opened the port
    n = int(duration_s * rate_hz)
    period = 1.0 / rate_hz
    t0 = time.perf_counter()
    late = 0
    for i in range(n):
        target = t0 + i * period
        while True:
            d = target - time.perf_counter()
            if d <= 0:
                break
            time.sleep(d if d > 0.002 else 0)
        if time.perf_counter() - target > 0.01:
            late += 1
        buf = hil_sensor(mav, i).pack(mav)
        mav.seq = (mav.seq + 1) % 256
        os.write(master, buf)
    wall = time.perf_counter() - t0
    res = q.get(timeout=duration_s + 30)
    proc.join(5)
    os.close(master)
    os.close(slave)
    return {"pty_sent": n, "pty_received": res["received"], "pty_lost": n - res["received"],
            "pty_seq_gaps": res["lost"], "pty_bad": res["bad"], "pty_rate_hz": n / wall, "pty_late_sends": late,
            "pty_line_use_pct": 100.0 * rate_hz * frame_len * BITS_PER_BYTE_8N1 / baud, "pty_frame_bytes": frame_len,
            "pty_baud": baud, "pty_duration_s": duration_s, "line_rate_check": reason or "fits"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="pty run length [s]")
    ap.add_argument("--rate", type=float, default=1000.0, help="pty HIL_SENSOR rate [Hz]")
    ap.add_argument("--baud", type=int, default=921600)
    ap.add_argument("--n-parse", type=int, default=20000)
    ap.add_argument("--n-rtt", type=int, default=2000)
    args = ap.parse_args()
    out = {}
    out.update(bench_parse(args.n_parse))
    out.update(bench_rtt(args.n_rtt))
    out.update(bench_pty(args.duration, args.rate, args.baud))
    print(f"{'figure':24s} value")
    for k, v in out.items():
        print(f"{k:24s} {v:.4g}" if isinstance(v, float) else f"{k:24s} {v}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
