"""The closed loop in process (``quadlink sim``), flying the plant from noisy sensors.

One clock, the plant's simulated time. Each iteration steps the plant (compiled, many physics steps)
to the next event — the earliest sensor sample or control tick — then feeds the sensor samples to the
estimator (IMU -> predict, others -> correct, Beard Algorithm 2) and, on a control tick, runs
controller -> mixer -> motor-model inverse and sets the ESC command. The stages are the same objects
that ``quadlink offboard`` wires to MAVLink and ``quadlink replay`` feeds from a log.

Position scenarios (``Scenario.position_source`` "gps" or "mocap") add the outer loop of Beard §7
(``quadlink.guidance.PositionLoop``, eqs. 60-68) between the scenario's setpoint and the controller, on
the estimated position (never truth); "mocap" also polls a ``sitl.mocap.Mocap`` on the same clock and
feeds its samples to the estimator (the suite then has no GPS: indoors).
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadlink.control import ControlChain, Mixer, MotorInverse, make_controller
from quadlink.control.chain import ROW_SATURATED
from quadlink.estimation import make_estimator
from quadlink.estimation._ekf_kernels import XP, XV
from quadlink.estimation.estimate_row import ROW_EULER, ROW_HEALTHY, ROW_NIS, ROW_SENSORS, ROW_SIZE, ROW_X
from quadlink.guidance.position_loop import PositionLoop
from quadlink.samples import ImuSample, Setpoint, StateEstimate
from quadlink.sim.scenarios import Scenario
from quadlink.sim.tick_log import SEGMENT_ROWS, TickLog, flush_ticks_for
from sitl import _kernels as PK
from sitl.airframe import Airframe
from sitl.environment import Gust, Wind
from sitl.mocap import Mocap
from sitl.plant import Plant
from sitl.samples import EscCommand
from sitl.segment import IMU_ROW_WIDTH, ImuSegments, imu_of, imu_samples
from sitl.sensors import SENSOR_NAMES, SensorSuite

RAD2DEG = 180.0 / math.pi
_PD, _VD = ROW_X + XP + 2, ROW_X + XV + 2  # p_d, v_d in the estimate row
_R_X = PK.R_X  # the 12-state truth in the plant's truth row
_NIS_RANGE, _NIS_ACCEL = ROW_NIS + ROW_SENSORS.index("range"), ROW_NIS + ROW_SENSORS.index("accel")


@dataclass
class SimResult:
    """Time series at the control rate and the scenario's metrics."""

    metrics: dict[str, Any]
    series: dict[str, np.ndarray]
    events: list[dict] = field(default_factory=list)


class ClosedLoop:
    """Plant + sensors + estimator + controller + mixer + inverse, stepped on one simulated clock.

    ``airframe`` is what the controller and estimator believe; the plant flies
    ``airframe.with_mass(m * scenario.mass_factor)`` (the mass-mismatch scenario).
    ``logger`` (optional) receives every stage's samples: ``logger.log_sample(topic, sample, t_s)``.
    ``true_airframe`` (optional) replaces that plant airframe (``quadlink batch``: perturbed airframes).
    """

    def __init__(
        self,
        airframe: Airframe,
        scenario: Scenario,
        *,
        controller: str = "lqr",
        estimator: str = "ekf",
        seed: int = 0,
        physics_hz: float = 1000.0,
        control_hz: float = 250.0,
        logger: Any | None = None,
        truth_log_hz: float = 100.0,
        true_airframe: Airframe | None = None,
    ) -> None:
        self.airframe = airframe
        self.scenario = scenario
        self.controller_name = controller
        self.estimator_name = estimator
        self.seed = seed
        self.physics_hz = physics_hz
        self.control_hz = control_hz
        self.logger = logger
        self.truth_log_hz = truth_log_hz
        self.true_airframe = true_airframe or airframe.with_mass(airframe.mass_kg * scenario.mass_factor)
        self.plant = Plant(self.true_airframe, physics_hz=physics_hz, seed=seed, wind=self._wind())
        # indoors on motion capture there is no GPS fix (and each sensor has its own seeded streams, so
        # leaving the GPS out changes no other sensor's samples)
        no_gps = scenario.position_source == "mocap"
        self.sensors = SensorSuite(self.true_airframe, seed=seed, overrides=scenario.sensor_faults or None,
                                   enabled=set(SENSOR_NAMES) - {"gps"} if no_gps else None)
        self.estimator = make_estimator(estimator, airframe=airframe)
        self.controller = make_controller(controller, airframe, rate_hz=control_hz)
        self.mixer = Mixer(airframe)
        self.inverse = MotorInverse(airframe)
        self.chain = ControlChain(self.controller, self.mixer, self.inverse)  # the three in one compiled call
        self.idle_cmd_us = np.full(airframe.n_rotors, airframe.motor.pwm_min_us)
        self.position_loop = PositionLoop(rate_hz=control_hz) if scenario.has_position_target else None
        self.mocap = Mocap.from_table(scenario.mocap, seed=seed) if scenario.position_source == "mocap" else None
        self.use_segments = True  # False: every event per event (the reference path of the segment tests)
        self.log_window_wall_s = 0.25  # a deferred log's window is written after at most this much wall time
        if self.mocap is not None and not hasattr(self.estimator, "correct_position"):
            raise ValueError(f"position_source 'mocap' needs an estimator that fuses positions (ekf), "
                             f"not {estimator!r}")

    def _wind(self) -> Wind:
        gusts = tuple(Gust(g.start_s, g.duration_s, tuple(g.amplitude_ned_m_s)) for g in self.scenario.gusts)
        return Wind(gusts=gusts)

    # ------------------------------------------------------------------------------------------ run
    def run(self, duration_s: float | None = None, realtime: bool = False) -> SimResult:
        """Fly the scenario for ``duration_s`` simulated seconds; ``realtime`` paces to the wall clock."""
        duration_s = float(duration_s if duration_s is not None else self.scenario.default_duration_s)
        sc = self.scenario
        plant, sensors, est, logger = self.plant, self.sensors, self.estimator, self.logger
        dt_ctrl = 1.0 / self.control_hz
        n_ticks = int(math.floor(duration_s * self.control_hz + 1e-9))
        rec = _Recorder(n_ticks, self.airframe.n_rotors, len(plant.truth_row()), self.chain, self.idle_cmd_us)
        cmd_us = self.idle_cmd_us.copy()
        plant.set_command(cmd_us)
        armed = False
        tick = 0
        next_ctrl = 0.0
        truth_every = max(1, int(round(self.control_hz / self.truth_log_hz)))
        latest: StateEstimate | None = None
        mocap, pos_loop = self.mocap, self.position_loop
        _warm_up(self)
        gc.freeze()  # what is alive now (modules, numba, the stages) is not traversed by collections in the loop
        wall0 = time.perf_counter()
        # hot loop: bound methods in locals, the plant clock read once per event
        advance_to, poll, predict, process = plant.advance_to, sensors.poll, est.predict, est.process
        predict_batch, chain = est.predict_batch, self.chain
        cmd_slice = chain.cmd_slice
        by_row = hasattr(est, "estimate_row")
        estimate_row = est.estimate_row if by_row else None
        tl = None  # a logger with row channels: deferred batches (quadlink.sim.tick_log); else one call a message
        if logger is not None and hasattr(logger, "window_writer"):
            tl = TickLog(logger, rec, self.airframe.n_rotors, estimate_rows=by_row, truth_every=truth_every,
                         idle_cmd_us=self.idle_cmd_us, chain_layout=chain.row_layout(),
                         flush_ticks=flush_ticks_for(self.control_hz, realtime),
                         check_ticks=max(1, int(round(self.control_hz))),  # window age checked every simulated s
                         flush_wall_s=self.log_window_wall_s)
        next_check = tl.check_ticks if tl is not None else -1
        # the log's IMU buffer and per-type sensor lists as locals (the loop writes them, TickLog takes them)
        imu_buf, imu_limit = (tl.imu_buf, tl.imu_limit) if tl is not None else (None, -1)
        sens_of = tl.sensor_lists if tl is not None else {}
        # StateEstimate objects only for what takes them: the position loop, a logger without row channels
        want_obj = pos_loop is not None or (logger is not None and tl is None)
        # IMU-only events between ticks run as compiled segments (sitl.segment, bit-identical to the
        # per-event path below, which handles every other event); paced runs stay per event
        segs = (ImuSegments(plant, sensors) if imu_of(sensors) is not None and not realtime and self.use_segments
                else None)
        seg_rows = np.empty((SEGMENT_ROWS, IMU_ROW_WIDTH))
        t_stop = math.inf
        while tick < n_ticks:
            at_tick = False
            if segs is not None:
                if mocap is not None:
                    t_stop = mocap.next_time_s
                if tl is None:
                    rows, k0 = seg_rows, 0
                else:  # straight into the log's IMU buffer, from row k0
                    if tl.k > imu_limit:  # a segment could overrun the buffer
                        tl.flush()
                    rows, k0 = imu_buf, tl.k
                n_seg, at_tick = segs.advance(t_stop, next_ctrl, rows, k0)
                if n_seg:
                    predict_batch(rows[k0:k0 + n_seg, :7])  # [t, gyro, accel] columns of the IMU rows
                    if tl is not None:
                        tl.k = k0 + n_seg  # the rows are the ImuSample fields in order, logged as they are
                    elif logger is not None:
                        for s in imu_samples(rows[:n_seg]):
                            logger.log_sample("/sensors/imu", s, s.time_s)
            if at_tick:  # the segment ended at the control tick and nothing else is due: straight to control
                now = plant.time_s
            else:
                t_sens = sensors.next_time_s
                t_next = t_sens if t_sens < next_ctrl else next_ctrl
                if mocap is not None:
                    t_next = min(t_next, mocap.next_time_s)
                advance_to(t_next)
                now = plant.time_s
                if realtime:
                    lag = now - (time.perf_counter() - wall0)
                    if lag > 0:
                        time.sleep(lag)
                if t_sens <= now + 1e-9:
                    for s in poll(plant.truth()):
                        if type(s) is ImuSample:
                            predict(s)
                        else:
                            process(s)
                        if tl is not None:
                            if type(s) is ImuSample:
                                tl.imu_sample(s)
                            else:
                                lst = sens_of.get(type(s))
                                if lst is not None:  # a row topic, logged at the sample's own time
                                    lst.append(s)
                                else:
                                    tl.sample(_sensor_topic(s), s, s.time_s)
                        elif logger is not None:
                            logger.log_sample(_sensor_topic(s), s, s.time_s)
                if mocap is not None and mocap.next_time_s <= now + 1e-9:
                    for s in mocap.poll(plant.truth()):
                        process(s)
                        if tl is not None:
                            tl.sample("/sensors/mocap", s, now)  # delivery time (latency)
                        elif logger is not None:
                            logger.log_sample("/sensors/mocap", s, now)
            if next_ctrl <= now + 1e-9:
                t = now
                sp = sc.setpoint(t)
                if by_row:  # the estimate as a row, straight into the recorder (no StateEstimate unless wanted)
                    erow = estimate_row(rec.est_rows[tick])
                    healthy = erow.item(ROW_HEALTHY) != 0.0
                    latest = est.estimate() if want_obj else None
                else:
                    latest = est.estimate()
                    rec.add_estimate(tick, latest)
                    healthy = latest.healthy
                if not armed and t >= sc.arm_time_s and healthy:
                    armed = True
                    chain.reset()
                    if pos_loop is not None:
                        pos_loop.reset()
                sp_ref = sp
                if armed and pos_loop is not None:
                    sp = pos_loop.update(latest, sp)  # Beard eqs. 60-68: roll/pitch from the position error
                if armed:  # controller -> mixer -> motor inverse, one compiled call
                    if latest is None:
                        phi, theta, psi, p, q, r = erow[ROW_EULER:ROW_EULER + 6].tolist()  # Euler, rates
                        row = chain.step_values(phi, theta, psi, p, q, r, erow.item(_PD), erow.item(_VD), healthy, sp)
                    else:
                        row = chain.step(latest, sp)
                    cmd_us = row[cmd_slice]
                    saturated = row.item(ROW_SATURATED) != 0.0
                else:
                    cmd_us = self.idle_cmd_us
                    saturated = False
                plant.set_command(cmd_us)
                rec.add(tick, t, plant.truth_row(), sp, row if armed else None, saturated, armed)
                if pos_loop is not None:
                    rec.add_position(tick, sp_ref, latest)
                if tl is not None:
                    if not by_row:
                        tl.estimate(latest)
                    if tick + 1 == next_check:  # is the window due? (quadlink.sim.tick_log.TickLog.maybe_flush)
                        next_check += tl.check_ticks
                        tl.maybe_flush()
                elif logger is not None:
                    if tick % truth_every == 0:
                        logger.log_sample("/truth/state", plant.truth(), t)
                    logger.log_sample("/estimate/state", latest, t)
                    logger.log_sample("/control/setpoint", sp, t)
                    if armed:
                        w, thrusts, cmd = chain.samples(row, latest.time_s)
                        logger.log_sample("/control/wrench", w, t)
                        logger.log_sample("/motors/thrust", thrusts, t)
                    else:
                        cmd = EscCommand(t, self.idle_cmd_us)
                    logger.log_sample("/motors/command", cmd, t)
                tick += 1
                next_ctrl = tick * dt_ctrl
                if plant.crashed:
                    rec.truncate(tick)
                    break
        if tl is not None:
            tl.close()  # the last window (inside the timed run: logging is part of its cost)
        wall = time.perf_counter() - wall0
        gc.unfreeze()
        if logger is not None:
            for ev in plant.events:
                logger.log_event(ev)
        series = rec.series()
        metrics = compute_metrics(series, sc, self.airframe, plant)
        metrics.update(
            scenario=sc.name,
            controller=self.controller_name,
            estimator=self.estimator_name,
            seed=self.seed,
            duration_s=float(series["time_s"][-1] + dt_ctrl) if len(series["time_s"]) else 0.0,
            realtime_factor=float(plant.time_s / wall) if wall > 0 else None,
        )
        return SimResult(metrics=metrics, series=series, events=list(plant.events))


_WARM: set[tuple[str, str, str]] = set()


def _warm_up(loop: ClosedLoop) -> None:
    """Compile the numba kernels of this configuration before the clock starts (once per process).

    With a cold numba cache (a fresh install) the first calls compile for several seconds; a throwaway
    run of a copy of the loop, long enough to initialize the estimator and arm (so every kernel of the
    estimator and controller has been called), moves that out of the timed run, so ``realtime_factor``
    measures the loop. With a warm cache it costs a few tens of milliseconds.
    """
    key = (loop.controller_name, loop.estimator_name, loop.scenario.position_source)
    if key in _WARM:
        return
    _WARM.add(key)
    warm = ClosedLoop(loop.airframe, loop.scenario, controller=loop.controller_name, estimator=loop.estimator_name,
                      seed=loop.seed, physics_hz=loop.physics_hz, control_hz=loop.control_hz)
    warm.run(loop.scenario.arm_time_s + 0.3)


def _sensor_topic(sample: Any) -> str:
    return _TOPICS.get(type(sample).__name__, "/sensors/other")


_TOPICS = {
    "ImuSample": "/sensors/imu",
    "RangeSample": "/sensors/range",
    "BaroSample": "/sensors/baro",
    "MagSample": "/sensors/mag",
    "GpsSample": "/sensors/gps",
    "PositionSample": "/sensors/mocap",
}


class _Recorder:
    """Preallocated time series at the control rate (per tick: a few item writes and list appends), also what
    the deferred log (``quadlink.sim.tick_log``) writes each tick's messages from."""

    def __init__(self, n: int, n_rotors: int, truth_width: int, chain: ControlChain, idle_cmd_us: np.ndarray) -> None:
        self.n = n
        self.n_rotors = n_rotors
        self.time_s = np.zeros(n)
        self.truth = np.zeros((n, truth_width))  # the plant's truth row at each tick (``sitl._kernels.R_*``)
        self.est_rows = np.full((n, ROW_SIZE), np.nan)  # ``Ekf.estimate_row`` rows (other estimators: a few columns)
        self.sps: list[Setpoint] = []  # the setpoint each tick's controller got
        self.ctrl: list[np.ndarray | None] = []  # each tick's control-chain row (never reused), None before arming
        self._motor, self._cmd, self._idle = chain.motor_slice, chain.cmd_slice, idle_cmd_us
        self.saturated = np.zeros(n, dtype=bool)
        self.armed = np.zeros(n, dtype=bool)
        self.sp_pos: np.ndarray | None = None  # position scenarios: reference (N, E), estimate (N, E)
        self.est_pos: np.ndarray | None = None

    def add_estimate(self, i: int, est: StateEstimate) -> None:
        """The recorded columns of an estimate given as an object (estimators without ``estimate_row``)."""
        r = self.est_rows[i]
        r[0] = est.time_s  # ROW_TIME
        r[ROW_EULER:ROW_EULER + 3] = est.euler_rad
        r[_PD] = est.pd_m
        r[_VD] = est.vd_m_s
        r[_NIS_RANGE] = est.nis.get("range", np.nan)
        r[_NIS_ACCEL] = est.nis.get("accel", np.nan)

    def add_position(self, i: int, sp: Setpoint, est: StateEstimate) -> None:
        if self.sp_pos is None:
            self.sp_pos = np.full((self.n, 2), np.nan)
            self.est_pos = np.full((self.n, 2), np.nan)
        self.sp_pos[i] = sp.pos_ned_m[:2]
        self.est_pos[i] = est.pos_ned_m[:2]

    def add(self, i: int, t: float, truth_row: np.ndarray, sp: Setpoint, ctrl_row: np.ndarray | None,
            saturated: bool, armed: bool) -> None:
        """Tick ``i``: the plant's truth row (copied), the setpoint and control-chain row (kept by reference)."""
        self.time_s[i] = t
        self.truth[i] = truth_row
        self.sps.append(sp)
        self.ctrl.append(ctrl_row)
        if saturated:
            self.saturated[i] = True
        if armed:
            self.armed[i] = True

    def truncate(self, n: int) -> None:
        self.n = n

    def series(self) -> dict[str, np.ndarray]:
        n = self.n
        k = self.n_rotors
        sps = self.sps[:n]
        thrust, cmd = np.zeros((n, k)), np.tile(self._idle, (n, 1)).astype(float)
        on = [i for i, r in enumerate(self.ctrl[:n]) if r is not None]
        if on:
            rows = np.array([self.ctrl[i] for i in on])
            thrust[on], cmd[on] = rows[:, self._motor], rows[:, self._cmd]
        return {
            "time_s": self.time_s[:n],
            "truth_state": self.truth[:n, _R_X:_R_X + 12],
            "est_euler_rad": self.est_rows[:n, ROW_EULER:ROW_EULER + 3],
            "est_pd_m": self.est_rows[:n, _PD],
            "est_vd_m_s": self.est_rows[:n, _VD],
            "setpoint": np.array([(s.pd_m, s.roll_rad, s.pitch_rad, s.yaw_rad) for s in sps], float).reshape(-1, 4),
            "thrust_n": thrust,
            "cmd_us": cmd,
            "saturated": self.saturated[:n],
            "armed": self.armed[:n],
            "nis_range": self.est_rows[:n, _NIS_RANGE],
            "nis_accel": self.est_rows[:n, _NIS_ACCEL],
            **({} if self.sp_pos is None else {"setpoint_pos_ne_m": self.sp_pos[:n], "est_pos_ne_m": self.est_pos[:n]}),
        }


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def step_response(t: np.ndarray, y: np.ndarray, t0: float, t1: float, y0: float, y1: float,
                  band: float = 0.02) -> tuple[float | None, float, float]:
    """Settling time, overshoot [%] and steady-state offset of ``y`` for a commanded step y0 -> y1 at t0.

    As MATLAB's ``stepinfo``: settling (to ±band of the step size) and overshoot are measured against the
    response's own final value (mean over the last 0.25 s before ``t1``); the offset of that final value
    from the command (estimator bias, drag droop) is returned separately. Settling time is None when the
    response is still outside the band at ``t1``.
    """
    m = (t >= t0) & (t < t1)
    if not np.any(m):
        return None, float("nan"), float("nan")
    tt, yy = t[m] - t0, y[m]
    final = float(np.mean(yy[tt >= tt[-1] - 0.25]))
    size = final - y0
    if abs(size) < 1e-9:
        return None, float("nan"), final - y1
    z = (yy - y0) / size
    overshoot = max(0.0, float(np.max(z) - 1.0) * 100.0)
    outside = np.nonzero(np.abs(z - 1.0) > band * abs((y1 - y0) / size))[0]
    if len(outside) == 0:
        return 0.0, overshoot, final - y1
    last = outside[-1]
    if last == len(z) - 1:
        return None, overshoot, final - y1
    return float(tt[last + 1]), overshoot, final - y1


def compute_metrics(series: dict[str, np.ndarray], sc: Scenario, airframe: Airframe, plant: Plant) -> dict:
    """The ``--json`` metrics of issue #3 from the recorded series."""
    t = series["time_s"]
    x = series["truth_state"]
    sp = series["setpoint"]
    crashed = bool(plant.crashed)
    out: dict[str, Any] = {"crashed": crashed}
    if len(t) == 0:
        return out
    airborne = t >= sc.airborne_from_s
    h_err = (-x[:, 2]) - (-sp[:, 0])
    if np.any(airborne):
        out["altitude_rms_error_m"] = float(np.sqrt(np.mean(h_err[airborne] ** 2)))
        last = t >= t[-1] - 1.0
        out["altitude_final_error_m"] = float(abs(np.mean(h_err[last])))
    else:
        out["altitude_rms_error_m"] = None
        out["altitude_final_error_m"] = None
    out["tilt_max_deg"] = float(np.max(np.degrees(np.arccos(np.clip(np.cos(x[:, 6]) * np.cos(x[:, 7]), -1, 1)))))
    flying = t >= sc.arm_time_s
    e = series["est_euler_rad"]
    err = _wrap(e[flying] - x[flying, 6:9])
    rms = np.sqrt(np.mean(err**2, axis=0)) * RAD2DEG if np.any(flying) else np.full(3, np.nan)
    out["attitude_estimate_rms_deg"] = {"roll": float(rms[0]), "pitch": float(rms[1]), "yaw": float(rms[2])}
    out["altitude_estimate_rms_m"] = (
        float(np.sqrt(np.mean((series["est_pd_m"][flying] - x[flying, 2]) ** 2))) if np.any(flying) else None
    )
    if sc.tilt_window_s is not None:
        w = (t >= sc.tilt_window_s[0]) & (t < sc.tilt_window_s[1])
        errw = _wrap(e[w] - x[w, 6:9]) * RAD2DEG
        out["tilt_window_attitude_estimate_rms_deg"] = {
            "roll": float(np.sqrt(np.mean(errw[:, 0] ** 2))),
            "pitch": float(np.sqrt(np.mean(errw[:, 1] ** 2))),
        }
        out["tilt_window_ground_speed_m_s"] = float(np.mean(np.abs(x[w, 3])))
    if sc.measure_roll_step is not None:
        t0, t1, target = sc.measure_roll_step
        settle, over, offset = step_response(t, x[:, 6], t0, t1, 0.0, math.radians(target))
        out["settling_time_s"] = settle
        out["overshoot_pct"] = over
        out["step_steady_state_offset_deg"] = math.degrees(offset)
    else:
        out["settling_time_s"] = None
        out["overshoot_pct"] = None
    armed = series["armed"]
    out["saturation_fraction"] = float(np.mean(series["saturated"][armed])) if np.any(armed) else 0.0
    out["hard_landings"] = sum(1 for ev in plant.events if ev.get("type") == "hard_landing")
    if "setpoint_pos_ne_m" in series:
        out.update(position_metrics(series, sc))
    return out


def position_metrics(series: dict[str, np.ndarray], sc: Scenario) -> dict[str, Any]:
    """Horizontal tracking of a position scenario: truth vs the reference, over the airborne part.

    ``horizontal_rms_error_m`` / ``horizontal_max_error_m``; with gusts ``gust_max_deviation_m`` (from the
    first gust's start to 3 s after the last one ends); with waypoints the closest approach to every corner
    around the time the reference arrives there (``corner_min_distance_m``) and ``corners_reached`` (all
    within ``corner_tolerance_m``); and the estimator's horizontal RMS error ``horizontal_estimate_rms_m``.
    """
    t = series["time_s"]
    x = series["truth_state"]
    ref = series["setpoint_pos_ne_m"]
    err = np.hypot(x[:, 0] - ref[:, 0], x[:, 1] - ref[:, 1])
    air = t >= sc.airborne_from_s
    out: dict[str, Any] = {"position_source": sc.position_source}
    if not np.any(air):
        out.update(horizontal_rms_error_m=None, horizontal_max_error_m=None)
        return out
    out["horizontal_rms_error_m"] = float(np.sqrt(np.mean(err[air] ** 2)))
    out["horizontal_max_error_m"] = float(np.max(err[air]))
    est = series["est_pos_ne_m"][air]
    est_err = np.hypot(est[:, 0] - x[air, 0], est[:, 1] - x[air, 1])
    out["horizontal_estimate_rms_m"] = (float(np.sqrt(np.mean(est_err[np.isfinite(est_err)] ** 2)))
                                        if np.any(np.isfinite(est_err)) else None)
    out["horizontal_estimate_valid_fraction"] = float(np.mean(np.isfinite(est_err)))
    if sc.gusts:
        g0 = min(g.start_s for g in sc.gusts)
        g1 = max(g.start_s + g.duration_s for g in sc.gusts) + 3.0
        w = (t >= g0) & (t <= g1)
        out["gust_max_deviation_m"] = float(np.max(err[w])) if np.any(w) else None
    if sc.waypoints:
        d = []
        for c, tc in zip(sc.waypoints[1:], sc.corner_times_s(), strict=True):
            w = (t >= tc - 1.0) & (t <= tc + sc.waypoint_dwell_s + 1.5)  # around the reference's arrival
            d.append(float(np.min(np.hypot(x[w, 0] - c[0], x[w, 1] - c[1]))) if np.any(w) else float("inf"))
        out["corner_min_distance_m"] = d
        out["corners_reached"] = bool(all(v <= sc.corner_tolerance_m for v in d))
    return out
