"""Benchmark MCAP logging and replay: write rate, closed-loop logging overhead, replay speed.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/bench_log.py [--sim-seconds 10] [--messages 100000]

1. write rate [msg/s] of ``McapLogger.log_sample`` on the closed loop's message mix (IMU, estimate,
   setpoint, wrench, thrust, command, truth+tf, baro/mag/range), against mcap-python's ``Writer`` fed
   the same pre-encoded JSON (encoding excluded there, so it is a lower bound of its cost);
2. logging overhead on the closed loop (``quadlink.sim.runner.ClosedLoop``, hover, LQR + EKF) in this process:
   wall and CPU time of loop + close with the writer process (``quadlink.log.procwriter``, the ``quadlink sim``
   default on 2+ cores; its CPU is reported separately) and with the in-process logger (chunks compressed and
   written by its writer thread) vs without (best of ``--repeats``). Here the writer's interpreter start (~0.2 s
   CPU) overlaps the timed loop; in ``quadlink sim`` it overlaps building the loop (section 4). Threads and
   processes help only when a core is free (loadavg printed);
3. replay speed [x real time] of a ``--replay-seconds`` closed-loop log with ``--check`` (estimator +
   controller re-run), bulk (the default for a sim row log) and per message: the loop's speed
   (``ReplayReport.speed_x``) and end to end (read + run + compare, wall and CPU);
4. the issue's measure (``--cli-runs``): ``quadlink sim --scenario hover`` with and without ``--log`` as a user runs
   it, alternating fresh processes; overhead of the median ``realtime_factor`` and of the whole command's wall time;
5. row write rate: per-row cost [µs] of ``RowWriter.append`` and ``RowWriter.extend`` (blocks of 2 and
   100 rows) for a 13-float IMU-like and a 45-float estimator-like row (``--rows`` rows, encode + write +
   close included), against ``log_sample`` of the JSON ``ImuSample`` / ``StateEstimate``; best of
   ``--row-repeats`` and the median ("typical"). ``--only-rows`` runs just this section.
The machine is shared and noisy: figures vary by tens of percent. LAST line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from quadlink import samples as qs  # noqa: E402
from quadlink.log.rows import RowSchema  # noqa: E402
from quadlink.log.writer import McapLogger, encoder_for  # noqa: E402
from sitl.rotations import euler_to_quat  # noqa: E402


def message_mix(t: float) -> list[tuple[str, object]]:
    """One 250 Hz control tick's worth of messages of the closed loop (~1.7k msg per simulated s)."""
    imu = qs.ImuSample(t, np.array([0.01, 0.02, 0.03]), np.array([0.0, 0.0, -9.81]))
    est = qs.StateEstimate(t, np.zeros(3), np.zeros(3), -1.0, 0.0, quat_wxyz=np.array([1.0, 0, 0, 0]),
                           cov_diag=np.ones(15), state_names=tuple(f"s{i}" for i in range(15)),
                           innovations={"range": 0.1}, nis={"range": 0.5})
    out = [("/sensors/imu", imu), ("/sensors/imu", imu), ("/estimate/state", est),
           ("/control/setpoint", qs.Setpoint(t, -1.0)), ("/control/wrench", qs.Wrench(t, 11.0, np.zeros(3))),
           ("/motors/thrust", qs.MotorThrusts(t, np.full(4, 2.9))),
           ("/motors/command", qs.EscCommand(t, np.full(4, 1500.0)))]
    return out


def bench_write(n_ticks: int, tmp: Path) -> dict:
    ticks = [message_mix(k / 250.0) for k in range(min(n_ticks, 2000))]
    truth = qs.TruthState(0.0, np.zeros(12), euler_to_quat(0.0, 0.0, 0.1), np.zeros(3), np.zeros(3), np.zeros(3),
                          np.zeros(4), np.zeros(3))
    lg = McapLogger(tmp / "w.mcap", metadata={"bench": True})
    n = 0
    t0 = time.perf_counter()
    for k in range(n_ticks):
        t = k / 250.0
        for topic, s in ticks[k % len(ticks)]:
            lg.log_sample(topic, s, t)
            n += 1
        if k % 2 == 0:
            lg.log_sample("/truth/state", truth, t)  # + /tf
            n += 2
    lg.close()
    dt = time.perf_counter() - t0
    ours = n / dt
    # mcap-python Writer, pre-encoded payloads (JSON encoding not counted)
    from mcap.writer import Writer

    payloads = [[(topic, encoder_for(type(s))(s)) for topic, s in tick] for tick in ticks]
    with open(tmp / "m.mcap", "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        chans: dict[str, int] = {}
        m = 0
        t0 = time.perf_counter()
        for k in range(n_ticks):
            tns = k * 4_000_000
            for topic, data in payloads[k % len(payloads)]:
                cid = chans.get(topic)
                if cid is None:
                    cid = chans[topic] = w.register_channel(topic, "json", sid)
                w.add_message(cid, tns, data, tns)
                m += 1
        w.finish()
        dt_m = time.perf_counter() - t0
    return {"quadlink_msg_s": ours, "mcap_python_preencoded_msg_s": m / dt_m, "messages": n,
            "bytes_per_msg": (tmp / "w.mcap").stat().st_size / n}


def _cpu() -> tuple[float, float]:
    """(this process, its waited-for children) CPU time [s]: the writer process is a child."""
    import resource

    me, ch = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, ch.ru_utime + ch.ru_stime


def bench_closed_loop(sim_s: float, repeats: int, tmp: Path) -> dict:
    try:
        import argparse as ap

        from quadlink.log.session import open_sim_logger
        from quadlink.sim.runner import ClosedLoop
        from quadlink.sim.scenarios import make_scenario
        from sitl.airframe import load_airframe
    except ImportError as exc:
        return {"mode": f"unavailable ({exc})"}
    af = load_airframe("quad_x_450")
    args = ap.Namespace(estimator="ekf", controller="lqr", seed=0, control_hz=250.0, physics_hz=1000.0,
                        scenario="hover")
    ClosedLoop(af, make_scenario("hover"), seed=0).run(1.0)  # warm-up (numba caches, imports)
    modes = {"off": None, "inproc": False, "process": True}  # process: quadlink.log.procwriter (sim default)
    best = {m: {"wall": 1e9, "cpu": 1e9, "cpu_child": 1e9} for m in modes}
    msgs = 0
    for _ in range(repeats):  # interleaved, best of each: the machine is shared
        for m, proc in modes.items():
            lg = None if proc is None else open_sim_logger(tmp / "sim.mcap", airframe=af, args=args, signals=False,
                                                           process=proc)
            (c0, k0), t0 = _cpu(), time.perf_counter()
            ClosedLoop(af, make_scenario("hover"), seed=0, logger=lg).run(sim_s)
            if lg is not None:
                lg.close()  # included: the last chunk, summary, fsync (and waiting for the writer process)
                msgs = lg.message_count
            (c1, k1), w = _cpu(), time.perf_counter() - t0
            b = best[m]
            b["wall"], b["cpu"] = min(b["wall"], w), min(b["cpu"], c1 - c0)
            b["cpu_child"] = min(b["cpu_child"], k1 - k0)
    off = best["off"]
    out: dict = {"mode": "closed loop (quadlink.sim ClosedLoop, hover, lqr+ekf)", "sim_s": sim_s,
                 "wall_no_log_s": off["wall"], "cpu_no_log_s": off["cpu"],
                 "realtime_factor_no_log": sim_s / off["wall"], "messages": msgs, "msg_per_sim_s": msgs / sim_s,
                 "free_cores_hint": f"loadavg {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"}
    for m in ("inproc", "process"):
        b = best[m]
        out[m] = {"wall_log_s": b["wall"], "overhead_pct": 100.0 * (b["wall"] / off["wall"] - 1.0),
                  "cpu_log_s": b["cpu"], "cpu_overhead_pct": 100.0 * (b["cpu"] / off["cpu"] - 1.0),
                  "writer_process_cpu_s": b["cpu_child"],
                  "total_cpu_overhead_pct": 100.0 * ((b["cpu"] + b["cpu_child"]) / off["cpu"] - 1.0)}
    return out


def bench_cli(runs: int, duration_s: float, tmp: Path) -> dict:
    """The issue's own measure: ``quadlink sim --scenario hover --duration D --json`` with ``--no-log`` and with
    ``--log``, ``runs`` times each, alternating (fresh processes, as a user runs it). Overhead from the median
    ``realtime_factor`` (the loop, ``tl.close()`` included; the writer process starts while the loop is built)
    and from the median wall time of the whole command (imports, the writer's start and the file's close too)."""
    import statistics
    import subprocess

    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1",
               PYTHONPATH=str(repo) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    rtf: dict[str, list[float]] = {"no_log": [], "log": []}
    wall: dict[str, list[float]] = {"no_log": [], "log": []}
    for _ in range(runs):
        for mode, extra in (("no_log", ["--no-log"]), ("log", ["--log", str(tmp / "cli.mcap")])):
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "quadlink.cli.main", "sim", "--scenario", "hover", "--duration",
                                str(duration_s), "--json", *extra], capture_output=True, text=True, env=env, cwd=repo)
            wall[mode].append(time.perf_counter() - t0)
            if r.returncode != 0:
                return {"error": r.stderr[-500:]}
            rtf[mode].append(float(json.loads(r.stdout.strip().splitlines()[-1])["realtime_factor"]))
    med = {m: statistics.median(v) for m, v in rtf.items()}
    wmed = {m: statistics.median(v) for m, v in wall.items()}
    return {"runs": runs, "duration_s": duration_s, "rtf_no_log": rtf["no_log"], "rtf_log": rtf["log"],
            "rtf_no_log_median": med["no_log"], "rtf_log_median": med["log"],
            "overhead_pct_median": 100.0 * (med["no_log"] / med["log"] - 1.0),
            "overhead_pct_per_pair": [100.0 * (a / b - 1.0) for a, b in zip(rtf["no_log"], rtf["log"], strict=True)],
            "command_wall_s_median": wmed, "command_overhead_pct": 100.0 * (wmed["log"] / wmed["no_log"] - 1.0),
            "loadavg_1min": os.getloadavg()[0]}


def bench_replay(sim_s: float, tmp: Path, repeats: int = 3) -> dict:
    """Log a ``sim_s`` closed-loop run (in-process logger), replay it with ``--check``: the bulk row replay
    (``quadlink.log.replay_rows``, what ``quadlink replay`` takes for such a log; best of ``repeats``) and the
    per-message path (``bulk=False``) on the same file."""
    import argparse as ap

    from quadlink.log.replay import replay_log
    from quadlink.log.session import open_sim_logger
    from quadlink.sim.runner import ClosedLoop
    from quadlink.sim.scenarios import make_scenario
    from sitl.airframe import load_airframe

    af = load_airframe("quad_x_450")
    args = ap.Namespace(estimator="ekf", controller="lqr", seed=0, control_hz=250.0, physics_hz=1000.0,
                        scenario="hover")
    log = tmp / "replay.mcap"
    lg = open_sim_logger(log, airframe=af, args=args, signals=False, process=False)
    ClosedLoop(af, make_scenario("hover"), seed=0, logger=lg).run(sim_s)
    lg.close()
    replay_log(log, bulk=True)  # warm-up: imports, numba caches, the controller design
    out: dict = {}
    for mode, bulk in (("bulk", True), ("per_message", False)):  # the default takes bulk for a sim row log
        best = None
        for _ in range(repeats if bulk else 1):
            c0, t0 = time.process_time(), time.perf_counter()
            rep = replay_log(log, bulk=bulk)
            cpu, wall = time.process_time() - c0, time.perf_counter() - t0
            if best is None or wall < best[2]:
                best = (rep, cpu, wall)
        rep, cpu, wall = best
        out[mode] = {"replay_ok": rep.ok, "replay_log_s": rep.log_duration_s, "replay_loop_wall_s": rep.wall_s,
                     "replay_speed_x": rep.speed_x, "end_to_end_wall_s": wall, "end_to_end_cpu_s": cpu,
                     "end_to_end_speed_x": rep.log_duration_s / wall if wall > 0 else None,
                     "end_to_end_speed_x_cpu": rep.log_duration_s / cpu if cpu > 0 else None}
    return out


IMU_ROW = RowSchema("quadlink_msgs/msg/ImuRow", [("time_s", "float64", 1), ("gyro_frd_rad_s", "float64", 3),
                                                 ("accel_frd_m_s2", "float64", 3), ("temp_c", "float64", 1),
                                                 ("gyro_bias_rad_s", "float64", 3), ("dt_s", "float64", 1),
                                                 ("truth_spike", "bool", 1)])
EST_ROW = RowSchema("quadlink_msgs/msg/EstimateRow", [("time_s", "float64", 1), ("quat_wxyz", "float64", 4),
                                                      ("pos_ned_m", "float64", 3), ("vel_ned_m_s", "float64", 3),
                                                      ("cov_diag", "float64", 15), ("innov", "float64", 19)])


def _row_run(tmp: Path, schema: RowSchema, mode: str, n_rows: int) -> tuple[float, float]:
    """(wall, CPU) seconds per row of one run: logger open outside the clock; rows + close inside."""
    rng = np.random.default_rng(1)
    vals = rng.standard_normal((1000, schema.width))
    lg = McapLogger(tmp / "rows.mcap", metadata={"bench": True}, fsync=False)
    rw = lg.row_writer("/rows", schema)
    if mode == "append":
        rows = [vals[i] for i in range(1000)]
        c0, t0 = time.process_time(), time.perf_counter()
        for i in range(n_rows):
            rw.append(i * 1e-3, rows[i % 1000])
    else:
        k = int(mode[len("extend"):])
        blocks = [vals[j:j + k] for j in range(0, 1000 - k + 1, k)]
        ts = [np.arange(j, j + k) * 1e-3 for j in range(len(blocks))]
        nb = n_rows // k
        c0, t0 = time.process_time(), time.perf_counter()
        for i in range(nb):
            rw.extend(ts[i % len(ts)], blocks[i % len(blocks)])
        n_rows = nb * k
    lg.close()
    return (time.perf_counter() - t0) / n_rows, (time.process_time() - c0) / n_rows


def _json_run(tmp: Path, topic: str, sample: object, n: int) -> tuple[float, float]:
    lg = McapLogger(tmp / "json.mcap", metadata={"bench": True}, fsync=False)
    c0, t0 = time.process_time(), time.perf_counter()
    for i in range(n):
        lg.log_sample(topic, sample, i * 1e-3)
    lg.close()
    return (time.perf_counter() - t0) / n, (time.process_time() - c0) / n


def bench_rows(n_rows: int, repeats: int, tmp: Path) -> dict:
    """Per-row cost [µs] of the row channel vs log_sample (best of ``repeats`` and median)."""
    out: dict = {"rows": n_rows, "repeats": repeats}
    mix = message_mix(0.0)
    json_samples = {"imu": ("/sensors/imu", mix[0][1]), "est": ("/estimate/state", mix[2][1])}
    def put(name: str, runs: list[tuple[float, float]]) -> None:
        for j, what in ((0, "us"), (1, "cpu_us")):
            xs = sorted(r[j] * 1e6 for r in runs)
            out[f"{name}_{what}_best"] = xs[0]
            out[f"{name}_{what}_typical"] = xs[len(xs) // 2]

    for key, schema in (("imu13", IMU_ROW), ("est45", EST_ROW)):
        for mode in ("append", "extend2", "extend100"):
            put(f"{key}_{mode}", [_row_run(tmp, schema, mode, n_rows) for _ in range(repeats)])
        topic, sample = json_samples[key[:3]]
        put(f"{key}_json_log_sample", [_json_run(tmp, topic, sample, max(2000, n_rows // 5)) for _ in range(repeats)])
    out["loadavg_1min"] = os.getloadavg()[0]
    return out


def print_rows(x: dict) -> None:
    print(f"row write rate ({x['rows']} rows, best / typical of {x['repeats']}, "
          f"loadavg {x['loadavg_1min']:.1f}) [µs/row], wall; CPU")
    for key, label in (("imu13", "13-float IMU row"), ("est45", "45-float estimate row")):
        for mode in ("append", "extend2", "extend100", "json_log_sample"):
            k = f"{key}_{mode}"
            print(f"{'  ' + label + ' ' + mode:46s} {x[k + '_us_best']:.3f} / {x[k + '_us_typical']:.3f}; "
                  f"{x[k + '_cpu_us_best']:.3f} / {x[k + '_cpu_us_typical']:.3f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-seconds", type=float, default=10.0)
    ap.add_argument("--ticks", type=int, default=20000, help="250 Hz ticks for the write-rate test")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--replay-seconds", type=float, default=60.0, help="length of the replayed closed-loop run")
    ap.add_argument("--rows", type=int, default=200_000, help="rows per run of the row write-rate test")
    ap.add_argument("--row-repeats", type=int, default=5)
    ap.add_argument("--only-rows", action="store_true", help="run only the row write-rate section")
    ap.add_argument("--cli-runs", type=int, default=5,
                    help="alternating `quadlink sim` runs with and without --log (0: skip)")
    ap.add_argument("--cli-seconds", type=float, default=60.0, help="simulated seconds of each `quadlink sim` run")
    a = ap.parse_args()
    if a.only_rows:
        with tempfile.TemporaryDirectory(prefix="bench_log_") as d:
            x = bench_rows(a.rows, a.row_repeats, Path(d))
        print_rows(x)
        print(json.dumps({"rows": x}))
        return 0
    with tempfile.TemporaryDirectory(prefix="bench_log_") as d:
        tmp = Path(d)
        res: dict = {"write": bench_write(a.ticks, tmp)}
        res["rows"] = bench_rows(a.rows, a.row_repeats, tmp)
        res["closed_loop"] = bench_closed_loop(a.sim_seconds, a.repeats, tmp)
        if "messages" in res["closed_loop"]:
            res["replay"] = bench_replay(a.replay_seconds, tmp)
        if a.cli_runs > 0:
            res["cli"] = bench_cli(a.cli_runs, a.cli_seconds, tmp)
    w, c, r = res["write"], res["closed_loop"], res.get("replay", {})
    print(f"{'metric':46s} value")
    print(f"{'McapLogger.log_sample [msg/s]':46s} {w['quadlink_msg_s']:,.0f}")
    print(f"{'mcap-python Writer, pre-encoded [msg/s]':46s} {w['mcap_python_preencoded_msg_s']:,.0f}")
    print(f"{'bytes per message (lz4)':46s} {w['bytes_per_msg']:.0f}")
    if "inproc" in c:
        print(f"{'closed loop wall / CPU, no log [s]':46s} {c['wall_no_log_s']:.2f} / {c['cpu_no_log_s']:.2f} "
              f"({c['sim_s']:.0f} sim s, {c['realtime_factor_no_log']:.1f}x real time, "
              f"{c['msg_per_sim_s']:.0f} msg/sim s)")
        for m in ("inproc", "process"):
            x = c[m]
            print(f"{'logging overhead ' + m + ': wall / CPU / +writer [%]':46s} {x['overhead_pct']:.1f} / "
                  f"{x['cpu_overhead_pct']:.1f} / {x['total_cpu_overhead_pct']:.1f}")
        print(f"{'machine':46s} {c['free_cores_hint']}")
    else:
        print(f"closed loop: {c['mode']}")
    for mode, x in r.items():
        print(f"{'replay --check ' + mode + ': loop / end to end [x]':46s} {x['replay_speed_x']:.1f} / "
              f"{x['end_to_end_speed_x']:.1f} (ok={x['replay_ok']}, {x['replay_log_s']:.0f} s log; end to end = "
              f"read + run + check, wall)")
    x = res.get("cli")
    if x and "error" not in x:
        label = f"quadlink sim {x['duration_s']:.0f} s: rtf no log / log (median of {x['runs']})"
        print(f"{label:46s} {x['rtf_no_log_median']:.1f} / {x['rtf_log_median']:.1f}")
        print(f"{'  logging overhead, loop / whole command [%]':46s} {x['overhead_pct_median']:.1f} / "
              f"{x['command_overhead_pct']:.1f} (per pair: "
              f"{', '.join(f'{v:.1f}' for v in x['overhead_pct_per_pair'])}; loadavg {x['loadavg_1min']:.1f})")
    elif x:
        print(f"quadlink sim: {x['error']}")
    print_rows(res["rows"])
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
