"""Scenario ``track-target``: follow a ground robot driving a curve at 1 m/s, 2 m above it, from the camera.

``TrackingLoop`` is ``quadlink.sim.runner.ClosedLoop`` (same plant, sensors, main EKF, inner controller,
mixer and motor inverse, built by its constructor) plus a ground robot (``sitl.target``), a down-looking
camera (``sitl.camera``), the relative EKF and the vision outer loops (``quadlink.vision``). Its run loop
is ClosedLoop's event loop with the camera as one more event source (ClosedLoop.run has no hook for it):

* IMU -> main EKF predict and relative-EKF predict (attitude from the latest main estimate, the sample's
  specific force with the estimated z bias removed); rangefinder -> both EKFs; other sensors -> main EKF;
* camera frame (30 Hz) -> relative EKF (initialized from the first detection by inverting the projection
  at the estimated height) and the vision altitude hold (eq. 72);
* control tick: during take-off the scenario's height ramp (2 m), level; then the vision loops:
  u_x, u_y from the relative position (+ m̈ with feed-forward), u_z from eq. 72, φᶜ, θᶜ from eqs. 67-68,
  ψᶜ from the relative heading; u_z drives a height reference (v_ref += u_z dt, p_ref += v_ref dt) that
  the inner LQR follows with its own acceleration feed-forward. Without a detection for
  ``lost_after_s`` the vehicle levels and holds its height.

"With feed-forward" means the robot communicates V_t, u_1, u_2 (Beard §7.6): the relative EKF uses them
in its prediction and the controllers add m̈ and the heading lead. "Without" is the same run (same seed,
same noise) with none of it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadlink.samples import ImuSample, MotorThrusts, RangeSample, Setpoint, StateEstimate, Wrench
from quadlink.sim.runner import ClosedLoop
from quadlink.sim.scenarios import Scenario
from quadlink.vision.controllers import (
    AltitudeGains,
    LateralGains,
    LateralTracking,
    RelativeHeadingHold,
    VisionAltitudeHold,
    attitude_from_accel,
)
from quadlink.vision.relative_ekf import RelativeEkf, RelativeEkfConfig, TargetMotion, target_accel_v1
from sitl.airframe import Airframe, load_airframe
from sitl.camera import Camera, CameraConfig
from sitl.target import GroundTarget, curve

TRACK_HEIGHT_M = 2.0
DEFAULT_DURATION_S = 30.0


def track_target_scenario(duration_s: float = DEFAULT_DURATION_S) -> Scenario:
    """The take-off part of ``track-target`` (ramp to 2 m); the rest is the vision loops."""
    return Scenario("track-target", "follow a ground robot driving a curve at 1 m/s, 2 m above it, from a camera",
                    duration_s, arm_time_s=0.5, takeoff_height_m=TRACK_HEIGHT_M, takeoff_duration_s=3.0)


@dataclass(frozen=True)
class TrackingConfig:
    """Timing and gains of the tracking loop."""

    vision_from_s: float = 2.0       # lateral and heading vision loops from here (1 m up, target in view)
    altitude_from_s: float = 4.0     # vision altitude hold (eq. 72) from here (take-off ramp done)
    target_start_s: float = 5.0      # the robot starts driving
    turn_rate_rad_s: float = 0.3     # "drive a curve at 1 m/s": constant turn after a short straight
    speed_m_s: float = 1.0
    lost_after_s: float = 1.0
    max_ref_speed_m_s: float = 1.0
    max_ref_offset_m: float = 0.5
    metrics_from_s: float | None = None  # default: target_start_s


class TrackingLoop(ClosedLoop):
    """ClosedLoop + target + camera + relative EKF + vision controllers (module docstring)."""

    def __init__(self, airframe: Airframe | None = None, *, feedforward: bool = True, seed: int = 0,
                 duration_s: float = DEFAULT_DURATION_S, camera: CameraConfig | None = None,
                 target: GroundTarget | None = None, config: TrackingConfig | None = None,
                 lateral: LateralGains | None = None, ekf_config: RelativeEkfConfig | None = None,
                 physics_hz: float = 1000.0, control_hz: float = 250.0) -> None:
        airframe = airframe or load_airframe()
        super().__init__(airframe, track_target_scenario(duration_s), controller="lqr", estimator="ekf", seed=seed,
                         physics_hz=physics_hz, control_hz=control_hz)
        self.feedforward = bool(feedforward)
        self.cfg = config or TrackingConfig()
        c = self.cfg
        self.target = target or curve(start_s=c.target_start_s, speed_m_s=c.speed_m_s,
                                      turn_rate_rad_s=c.turn_rate_rad_s)
        self.camera = Camera(camera or CameraConfig(drop_prob=0.05), seed=seed, target_size_m=self.target.size_m)
        f = self.camera.focal_px
        self.rel_ekf = RelativeEkf(f, self.target.size_m, ekf_config or RelativeEkfConfig())
        self.altitude = VisionAltitudeHold(AltitudeGains.from_bandwidth(f * self.target.size_m, TRACK_HEIGHT_M))
        self.lateral = LateralTracking(lateral)
        self.heading = RelativeHeadingHold(RelativeHeadingHold.inner_loop_lead_s(self.controller))

    def _motion(self) -> TargetMotion | None:
        if not self.feedforward:
            return None
        s = self.target.state()
        return TargetMotion(s.speed_m_s, s.u1_m_s2, s.u2_rad_s)

    def run(self, duration_s: float | None = None, realtime: bool = False) -> dict[str, Any]:  # type: ignore[override]
        """Fly; returns the metrics dict (``tracking_rms_error_m``, ``detection_fraction``, ``crashed``, ...)."""
        duration_s = float(duration_s if duration_s is not None else self.scenario.default_duration_s)
        sc, c = self.scenario, self.cfg
        plant, sensors, est, ctrl = self.plant, self.sensors, self.estimator, self.controller
        cam, tgt, rel = self.camera, self.target, self.rel_ekf
        dt_ctrl = 1.0 / self.control_hz
        n_ticks = int(math.floor(duration_s * self.control_hz + 1e-9))
        t_from = c.metrics_from_s if c.metrics_from_s is not None else c.target_start_s
        plant.set_command(self.idle_cmd_us)
        armed = False
        tick = 0
        next_ctrl = 0.0
        latest: StateEstimate | None = None
        t_imu_prev: float | None = None
        last_det = -math.inf
        u_z = 0.0
        ref_pd = ref_vd = math.nan
        err_h: list[float] = []
        est_err: list[float] = []
        rows: list[tuple[float, ...]] = []
        frames = dets = 0
        wall0 = time.perf_counter()
        while tick < n_ticks:
            # camera frames fall between physics steps (30 Hz vs 1 kHz): take them on the next step
            t_cam = math.ceil(cam.next_time_s * self.physics_hz - 1e-6) / self.physics_hz
            t_next = min(sensors.next_time_s, next_ctrl, t_cam)
            plant.advance_to(t_next)
            t = plant.time_s
            truth = None
            if sensors.next_time_s <= t + 1e-9:
                truth = plant.truth()
                for s in sensors.poll(truth):
                    if isinstance(s, ImuSample):
                        est.predict(s)
                        if latest is not None and t_imu_prev is not None and latest.healthy:
                            phi, theta = float(latest.euler_rad[0]), float(latest.euler_rad[1])
                            q, r = float(latest.rates_frd_rad_s[1]), float(latest.rates_frd_rad_s[2])
                            psi_rate = (q * math.sin(phi) + r * math.cos(phi)) / math.cos(theta)
                            fb = np.array(s.accel_frd_m_s2, dtype=float)
                            fb[2] -= latest.accel_bias_z_m_s2
                            rel.predict(s.time_s - t_imu_prev, phi, theta, psi_rate, fb, self._motion())
                        t_imu_prev = s.time_s
                    else:
                        est.update(s)
                        if isinstance(s, RangeSample) and s.valid and latest is not None:
                            rel.correct_range(s.range_m, float(latest.euler_rad[0]), float(latest.euler_rad[1]))
            if t_cam <= t + 1e-9:
                tgt.advance_to(t)
                if truth is None:
                    truth = plant.truth()
                ts = tgt.state()
                frame = cam.poll(t, truth.state, ts.pos_ned_m, ts.heading_rad)
                if frame is not None and t >= t_from:
                    frames += 1
                    dets += int(frame.detected)
                if frame is not None and frame.detected and latest is not None and latest.healthy:
                    phi, theta = float(latest.euler_rad[0]), float(latest.euler_rad[1])
                    if not rel.initialized:
                        rel.initialize_from_camera(frame, phi, theta, max(-float(latest.pd_m), 0.1))
                    else:
                        rel.correct_camera(frame, phi, theta)
                    last_det = t
                    if t >= c.altitude_from_s:
                        u_z = self.altitude.update(t, frame.eps_s_px, float(latest.vd_m_s))
            if next_ctrl <= t + 1e-9:
                tgt.advance_to(t)
                if truth is None:
                    truth = plant.truth()
                latest = est.estimate()
                sp = sc.setpoint(t)
                if t >= c.vision_from_s and latest.healthy:
                    if t < c.altitude_from_s:  # lateral/heading from vision, height still on the take-off ramp
                        ref_pd, ref_vd = float(sp.pd_m), 0.0
                        sp_v, _, _ = self._vision_setpoint(t, latest, 0.0, ref_pd, ref_vd, last_det, dt_ctrl)
                        sp = Setpoint(t, sp.pd_m, sp_v.roll_rad, sp_v.pitch_rad, sp_v.yaw_rad)
                    else:
                        sp, ref_pd, ref_vd = self._vision_setpoint(t, latest, u_z, ref_pd, ref_vd, last_det, dt_ctrl)
                if not armed and t >= sc.arm_time_s and latest.healthy:
                    armed = True
                    ctrl.reset()
                if armed:
                    w = ctrl.update(latest, sp)
                    thrusts = self.mixer.allocate(w)
                    cmd_us = self.inverse.command(thrusts).cmd_us
                else:
                    w = Wrench(t, 0.0, np.zeros(3))
                    thrusts = MotorThrusts(t, np.zeros(self.airframe.n_rotors), False)
                    cmd_us = self.idle_cmd_us
                plant.set_command(cmd_us)
                x = truth.state
                ts = tgt.state()
                d = ts.pos_ned_m[:2] - x[:2]
                rows.append((t, d[0], d[1], -x[2], ts.heading_rad - x[8], *rel.x[:3], rel.x[6], sp.roll_rad,
                             sp.pitch_rad, sp.yaw_rad, float(armed)))
                if t >= t_from:
                    err_h.append(float(np.hypot(d[0], d[1])))
                    if rel.initialized:
                        cp, sp_ = math.cos(x[8]), math.sin(x[8])
                        p_true = np.array([cp * d[0] + sp_ * d[1], -sp_ * d[0] + cp * d[1]])
                        est_err.append(float(np.hypot(*(rel.x[:2] - p_true))))
                tick += 1
                next_ctrl = tick * dt_ctrl
                if plant.crashed:
                    break
        wall = time.perf_counter() - wall0
        cols = ("time_s", "d_north_m", "d_east_m", "height_m", "rel_heading_rad", "est_p_x_m", "est_p_y_m",
                "est_p_z_m", "est_rel_heading_rad", "sp_roll_rad", "sp_pitch_rad", "sp_yaw_rad", "armed")
        arr = np.array(rows, dtype=float).reshape(-1, len(cols))
        #: time series at the control rate (truth target - vehicle in NED, estimates in vehicle-1, setpoints)
        self.series = {k: arr[:, i] for i, k in enumerate(cols)}
        e = np.array(err_h)
        ee = np.array(est_err)
        return {
            "feedforward": self.feedforward,
            "seed": self.seed,
            "duration_s": float(plant.time_s),
            "crashed": bool(plant.crashed),
            "tracking_rms_error_m": float(np.sqrt(np.mean(e**2))) if len(e) else None,
            "tracking_max_error_m": float(np.max(e)) if len(e) else None,
            "relative_estimate_rms_error_m": float(np.sqrt(np.mean(ee**2))) if len(ee) else None,
            "detection_fraction": dets / frames if frames else 0.0,
            "frames": frames,
            "relative_ekf_rejected": dict(rel.rejected),
            "relative_ekf_reinitializations": rel.reinitializations,
            "realtime_factor": float(plant.time_s / wall) if wall > 0 else None,
        }

    def _vision_setpoint(self, t: float, est: StateEstimate, u_z: float, ref_pd: float, ref_vd: float,
                         last_det: float, dt: float) -> tuple[Setpoint, float, float]:
        c, rel = self.cfg, self.rel_ekf
        phi, theta, psi = (float(v) for v in est.euler_rad)
        pd = float(est.pd_m)
        tracking = rel.initialized and (t - last_det) <= c.lost_after_s
        if not tracking:
            self.lateral.reset()
            u_z = 0.0
        ref_vd = max(-c.max_ref_speed_m_s, min(c.max_ref_speed_m_s, ref_vd + u_z * dt))
        ref_pd = max(pd - c.max_ref_offset_m, min(pd + c.max_ref_offset_m, ref_pd + ref_vd * dt))
        if not tracking:
            ref_vd *= math.exp(-dt / 0.5)
            return Setpoint(t, ref_pd, 0.0, 0.0, psi, vel_ned_m_s=np.array([0.0, 0.0, ref_vd])), ref_pd, ref_vd
        motion = self._motion()
        ff = target_accel_v1(motion, rel.rel_heading_rad) if motion is not None else None
        u_xy = self.lateral.update(dt, rel.x[0:2], rel.x[3:5], ff)
        lim = math.radians(self.lateral.gains.max_tilt_deg)
        roll_c, pitch_c = attitude_from_accel(float(u_xy[0]), float(u_xy[1]), u_z, lim)
        yaw_c = self.heading.update(psi, rel.rel_heading_rad, motion.u2_rad_s if motion is not None else None)
        sp = Setpoint(t, ref_pd, roll_c, pitch_c, yaw_c, vel_ned_m_s=np.array([0.0, 0.0, ref_vd]))
        return sp, ref_pd, ref_vd


def run_tracking(feedforward: bool, seed: int = 0, duration_s: float | None = None, **kw: Any) -> dict[str, Any]:
    """One ``track-target`` run; metrics: ``tracking_rms_error_m`` (truth, horizontal), ``detection_fraction``,
    ``crashed``, ..."""
    d = float(duration_s if duration_s is not None else DEFAULT_DURATION_S)
    return TrackingLoop(feedforward=feedforward, seed=seed, duration_s=d, **kw).run(d)


def tracking_metrics(seed: int = 0, duration_s: float | None = None, **kw: Any) -> dict[str, Any]:
    """Both runs on the same seed and the relative RMS improvement from feed-forward [%]."""
    with_ff = run_tracking(True, seed, duration_s, **kw)
    without = run_tracking(False, seed, duration_s, **kw)
    a, b = with_ff["tracking_rms_error_m"], without["tracking_rms_error_m"]
    gain = 100.0 * (b - a) / b if (a is not None and b) else None
    return {"with_feedforward": with_ff, "without_feedforward": without, "feedforward_gain_pct": gain}


def track_target_json(seed: int = 0, duration_s: float | None = None) -> dict[str, Any]:
    """The ``quadlink sim --scenario track-target --json`` object (two runs: with and without feed-forward)."""
    return json_from_metrics(tracking_metrics(seed, duration_s))


def json_from_metrics(m: dict[str, Any]) -> dict[str, Any]:
    """``tracking_metrics`` output -> the flat ``--json`` object."""
    w, n = m["with_feedforward"], m["without_feedforward"]
    return {
        "scenario": "track-target",
        "seed": int(w["seed"]),
        "duration_s": w["duration_s"],
        "tracking_rms_error_m": {"feedforward": w["tracking_rms_error_m"], "no_feedforward": n["tracking_rms_error_m"]},
        "tracking_max_error_m": {"feedforward": w["tracking_max_error_m"], "no_feedforward": n["tracking_max_error_m"]},
        "detection_fraction": {"feedforward": w["detection_fraction"], "no_feedforward": n["detection_fraction"]},
        "relative_estimate_rms_error_m": {"feedforward": w["relative_estimate_rms_error_m"],
                                          "no_feedforward": n["relative_estimate_rms_error_m"]},
        "crashed": bool(w["crashed"] or n["crashed"]),
        "feedforward_gain_pct": m["feedforward_gain_pct"],
    }
