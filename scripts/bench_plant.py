"""Benchmark: simulated seconds per wall-clock second of the plant with all sensors, 1 kHz physics, one core.

Measures
  * plant only (compiled steps, no recording),
  * batch path: ``Plant.simulate`` (truth recorded at the fastest sensor's rate) + ``SensorSuite.sample_batch``,
  * per-event path: step to each sensor time (``suite.next_time_s``), ``Plant.truth()``, ``suite.poll()``,
    also as CPU µs per sensor event (one per IMU sample: every sensor's grid is on the IMU's), the closed
    loop's plant + sensor share (``quadlink sim`` adds estimator and controller),
  * RotorPy (optional ``bench`` extra) vehicle + IMU per step at 1 kHz and 100 Hz (null when absent).
The scenario is a hover 20 m up in a 3 m/s wind with Dryden turbulence and a gust (everything switched on).

    OPENBLAS_NUM_THREADS=1 python scripts/bench_plant.py [--quick]

Prints a table; the last line is one JSON object. Wall-clock figures on a shared machine are noisy: each
figure is the best of a few repeats (``time.perf_counter``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from sitl.airframe import load_airframe  # noqa: E402
from sitl.environment import Gust, Turbulence, Wind  # noqa: E402
from sitl.plant import Plant  # noqa: E402

PHYSICS_HZ = 1000.0


def _scenario():
    af = load_airframe()
    wind = Wind(constant_ned_m_s=(3.0, 0.0, 0.0), gusts=(Gust(1.0, 2.0, (0.0, 2.0, 0.0)),),
                turbulence=Turbulence(sigma_h_m_s=1.0, sigma_v_m_s=0.5))
    hover_us = af.motor.inverse_us(af.hover_thrust_per_rotor_n / af.thrust_scale)
    x0 = np.zeros(12)
    x0[2] = -20.0
    return af, wind, hover_us, x0


CPU: dict[str, float] = {}  # the same figures from process CPU time (robust to a crowded machine)


def _best(fn, repeats: int, key: str) -> float:
    """Best wall time [s] of ``repeats`` calls of fn(); the best CPU time goes to CPU[key]."""
    best = best_cpu = float("inf")
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    CPU[key] = best_cpu
    return best


def bench_plant_only(duration_s: float, repeats: int) -> float:
    af, wind, hover_us, x0 = _scenario()
    p = Plant(af, physics_hz=PHYSICS_HZ, seed=1, wind=wind)
    p.reset(x0, cmd_us=hover_us)
    p.step(10)  # compile / load cache
    n = int(duration_s * PHYSICS_HZ)

    def run():
        p.reset(x0, cmd_us=hover_us)
        p.step(n)

    f = duration_s / _best(run, repeats, 'plant_only')
    CPU['plant_only'] = duration_s / CPU['plant_only']
    return f


def _suite(af):
    try:
        from sitl.sensors import SensorSuite
    except ImportError as exc:  # the sensors are written in parallel; report instead of failing
        print(f"# sitl.sensors.SensorSuite not available: {exc}", file=sys.stderr)
        return None
    return SensorSuite(af, seed=0)


def bench_batch(duration_s: float, repeats: int) -> tuple[float | None, float, dict]:
    af, wind, hover_us, x0 = _scenario()
    p = Plant(af, physics_hz=PHYSICS_HZ, seed=1, wind=wind)
    p.reset(x0, cmd_us=hover_us)
    p.simulate(0.01, hover_us, PHYSICS_HZ)  # compile / load cache
    counts: dict = {}
    plant_only_rec = []

    def run_plant():
        p.reset(x0, cmd_us=hover_us)
        p.simulate(duration_s, hover_us, PHYSICS_HZ)

    plant_only_rec.append(duration_s / _best(run_plant, repeats, "recorded"))
    CPU["recorded"] = duration_s / CPU["recorded"]
    if _suite(af) is None:
        return None, plant_only_rec[0], counts
    # truth is recorded at the fastest sensor's rate (the IMU's) when that divides the physics rate
    rec_hz = max(_suite(af).rates_hz.values())
    if abs(PHYSICS_HZ / rec_hz - round(PHYSICS_HZ / rec_hz)) > 1e-9:
        rec_hz = PHYSICS_HZ
    counts["record_hz"] = rec_hz
    _suite(af).sample_batch(p.simulate(0.05, hover_us, rec_hz))  # warm up the sensors' own code

    def run():
        p.reset(x0, cmd_us=hover_us)
        suite = _suite(af)
        out = suite.sample_batch(p.simulate(duration_s, hover_us, rec_hz))
        counts.update({k: len(v) for k, v in out.items()})

    f = duration_s / _best(run, repeats, "batch")
    CPU["batch"] = duration_s / CPU["batch"]
    return f, plant_only_rec[0], counts


def bench_per_event(duration_s: float, repeats: int) -> tuple[float | None, dict]:
    af, wind, hover_us, x0 = _scenario()
    p = Plant(af, physics_hz=PHYSICS_HZ, seed=1, wind=wind)
    if _suite(af) is None:
        return None, {}
    counts: dict = {}

    def run():
        p.reset(x0, cmd_us=hover_us)
        suite = _suite(af)
        n = events = 0
        while True:
            t_next = suite.next_time_s
            if t_next > duration_s:
                break
            p.advance_to(t_next)
            p.set_command(hover_us)
            n += len(suite.poll(p.truth()))
            events += 1
        counts["samples"] = n
        counts["events"] = events

    run()  # warm up
    f = duration_s / _best(run, repeats, "per_event")
    counts["us_per_event_cpu"] = CPU["per_event"] / counts["events"] * 1e6
    counts["us_per_event_wall"] = duration_s / f / counts["events"] * 1e6
    CPU["per_event"] = duration_s / CPU["per_event"]
    return f, counts


def bench_rotorpy(rate_hz: float, duration_s: float, repeats: int) -> float | None:
    try:
        from rotorpy.sensors.imu import Imu
        from rotorpy.vehicles.hummingbird_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except Exception as exc:  # noqa: BLE001 - any import failure means "not available"
        print(f"# rotorpy not available: {exc}", file=sys.stderr)
        return None
    vehicle = Multirotor(quad_params)
    imu = Imu(sampling_rate=rate_hz)
    hover = np.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))
    state0 = {"x": np.array([0.0, 0.0, 20.0]), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]),
              "w": np.zeros(3), "wind": np.array([3.0, 0.0, 0.0]), "rotor_speeds": np.full(4, hover)}
    control = {"cmd_motor_speeds": np.full(4, hover)}
    dt = 1.0 / rate_hz
    n = int(duration_s * rate_hz)

    def run():
        s = {k: v.copy() for k, v in state0.items()}
        for _ in range(n):
            sdot = vehicle.statedot(s, control, dt)
            imu.measurement(s, sdot, with_noise=True)
            s = vehicle.step(s, control, dt)

    key = f"rotorpy_{int(rate_hz)}"
    f = duration_s / _best(run, repeats, key)
    CPU[key] = duration_s / CPU[key]
    return f


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (CI smoke)")
    args = ap.parse_args(argv)
    q = args.quick
    reps = 2 if q else 3
    plant_only = bench_plant_only(5.0 if q else 20.0, reps)
    batch, plant_rec, counts = bench_batch(5.0 if q else 20.0, reps)
    per_event, ev_counts = bench_per_event(1.0 if q else 4.0, reps)
    rp_1k = bench_rotorpy(1000.0, 0.2 if q else 1.0, 1)
    rp_100 = bench_rotorpy(100.0, 1.0 if q else 5.0, 1)

    def fmt(v):
        return "n/a" if v is None else f"{v:10.1f}x"

    rows = [("plant only (compiled steps)", plant_only, "plant_only"),
            ("plant, truth recorded at 1 kHz (simulate)", plant_rec, "recorded"),
            ("batch: simulate + SensorSuite.sample_batch", batch, "batch"),
            ("per event: advance_to + truth() + poll()", per_event, "per_event"),
            ("RotorPy 3.x vehicle + IMU at 1 kHz", rp_1k, "rotorpy_1000"),
            ("RotorPy 3.x vehicle + IMU at 100 Hz", rp_100, "rotorpy_100")]
    print(f"{'path (1 kHz physics, one core)':48s} {'sim s / wall s':>14s} {'sim s / CPU s':>14s}")
    for label, v, key in rows:
        print(f"{label:48s} {fmt(v):>14s} {fmt(CPU.get(key) if v is not None else None):>14s}")
    print(f"# load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    if counts:
        print("# batch: truth recorded at {} Hz; samples per run: ".format(counts.pop("record_hz"))
              + ", ".join(f"{k}={v}" for k, v in counts.items()))
    if ev_counts:
        print(f"# per-event samples per run: {ev_counts['samples']} in {ev_counts['events']} sensor events; "
              f"advance_to + set_command + truth() + poll(): {ev_counts['us_per_event_cpu']:.1f} µs CPU "
              f"({ev_counts['us_per_event_wall']:.1f} µs wall) per sensor event")

    def r(v):
        return None if v is None else round(v, 2)

    print(json.dumps({
        "plant_realtime_factor": r(batch),
        "plant_realtime_factor_per_event": r(per_event),
        "plant_only_realtime_factor": r(plant_only),
        "plant_recorded_realtime_factor": r(plant_rec),
        "rotorpy_realtime_factor_1khz": r(rp_1k),
        "rotorpy_realtime_factor_100hz": r(rp_100),
        "plant_realtime_factor_cpu": r(CPU.get("batch") if batch is not None else None),
        "plant_realtime_factor_per_event_cpu": r(CPU.get("per_event") if per_event is not None else None),
        "per_event_us_per_sensor_event_cpu": r(ev_counts.get("us_per_event_cpu")),
        "per_event_us_per_sensor_event_wall": r(ev_counts.get("us_per_event_wall")),
        "physics_hz": PHYSICS_HZ,
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
