"""Lockstep over MAVLink, three processes (bridge <-> vehicle <-> offboard) on 127.0.0.1.

    python scripts/bench_lockstep.py [--duration 8] [--repeats 1] [--only udp|pty]

Flies the hover scenario with ``quadlink sim --transport mavlink``'s machinery, over UDP and with the
bridge <-> vehicle hop on a pty pair at 921600 baud, and reports plant lockstep steps per second
(target >= 1000) and the sensor -> actuator latency (HIL_SENSOR sent -> the HIL_ACTUATOR_CONTROLS
answering it received, p50/p99; target p99 <= 2 ms). The machine may be shared: the CPU time of the
three processes per step is reported too, and ``cpu_normalized_steps_per_s`` = steps / total CPU
seconds (the rate if the three ran back to back on one otherwise idle core, wake-ups not counted).
Prints a table and, as the last line, one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

TARGET_STEPS_PER_S = 1000.0
TARGET_P99_MS = 2.0


def bench(kind: str, duration_s: float) -> dict:
    from quadlink.sim.mavlink_transport import MavlinkSimConfig, run_mavlink_sim

    m = run_mavlink_sim(MavlinkSimConfig(scenario="hover", duration_s=duration_s, serial_pty=kind == "pty")).metrics
    lk = m["link"]
    steps = lk["steps"]
    return {
        "transport": lk["kind"], "steps": steps, "crashed": m["crashed"],
        "steps_per_s": lk["loop_rate_hz"], "cpu_normalized_steps_per_s": lk["cpu_normalized_loop_rate_hz"],
        "cpu_us_per_step": {k: 1e6 * v / steps for k, v in lk["cpu_s"].items()},
        "latency_p50_ms": lk["latency_ms"]["p50"], "latency_p99_ms": lk["latency_ms"]["p99"],
        "latency_max_ms": lk["latency_ms"]["max"], "frames_dropped": lk["frames_dropped"],
        "bad_frames": lk["bad_frames"], "startup_s": lk["wall_s"]["startup"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=8.0, help="simulated seconds per run (250 steps/s)")
    ap.add_argument("--repeats", type=int, default=1, help="runs per transport; the best run is reported")
    ap.add_argument("--only", choices=["udp", "pty"], default=None)
    a = ap.parse_args()
    kinds = [a.only] if a.only else ["udp", "pty"]
    rows = []
    for kind in kinds:
        runs = [bench(kind, a.duration) for _ in range(max(1, a.repeats))]
        best = max(runs, key=lambda r: r["steps_per_s"] or 0.0)
        best["runs"] = len(runs)
        rows.append(best)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    print(f"lockstep over MAVLink, 3 processes, hover {a.duration:g} s sim; load average {load:.2f}, "
          f"{os.cpu_count()} CPUs")
    print(f"{'transport':12s} {'steps':>6s} {'steps/s':>8s} {'cpu-norm/s':>10s} {'bridge µs':>9s} {'vehicle µs':>10s} "
          f"{'offb µs':>8s} {'p50 ms':>7s} {'p99 ms':>7s} {'max ms':>7s} {'lost':>5s} {'bad':>4s}")
    for r in rows:
        c = r["cpu_us_per_step"]
        print(f"{r['transport']:12s} {r['steps']:6d} {r['steps_per_s']:8.0f} {r['cpu_normalized_steps_per_s']:10.0f} "
              f"{c['bridge']:9.0f} {c['vehicle']:10.0f} {c['offboard']:8.0f} {r['latency_p50_ms']:7.2f} "
              f"{r['latency_p99_ms']:7.2f} {r['latency_max_ms']:7.1f} {r['frames_dropped']:5d} {r['bad_frames']:4d}")
    print(f"targets: >= {TARGET_STEPS_PER_S:.0f} steps/s, p99 <= {TARGET_P99_MS:g} ms")
    out = {
        "bench": "lockstep", "duration_s": a.duration, "load_average": load, "cpus": os.cpu_count(),
        "target_steps_per_s": TARGET_STEPS_PER_S, "target_p99_ms": TARGET_P99_MS,
        "results": {r["transport"]: r for r in rows},
        "meets_targets": {r["transport"]: {"steps_per_s": r["steps_per_s"] >= TARGET_STEPS_PER_S,
                                           "cpu_normalized_steps_per_s":
                                               r["cpu_normalized_steps_per_s"] >= TARGET_STEPS_PER_S,
                                           "latency_p99": r["latency_p99_ms"] <= TARGET_P99_MS} for r in rows},
    }
    print(json.dumps(out))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
