"""Scenarios of ``quadlink sim``: setpoint schedules, wind, sensor faults and model mismatch.

Every scenario starts on the ground with the motors at minimum, arms at ``arm_time_s`` (after the
estimator has initialized from the first accelerometer samples, seed 000), takes off with a smooth
height ramp to 1 m and then does its own thing.

Position scenarios (``position_source`` "gps" or "mocap") also give a horizontal target: a fixed point
(``hold_position_ned_m``) or a moving reference along ``waypoints`` (straight legs flown with a trapezoidal
speed profile: ``waypoint_accel_m_s2`` up to ``waypoint_speed_m_s``, a stop and ``waypoint_dwell_s`` at
each corner), with the reference velocity as feed-forward; ``quadlink.guidance.PositionLoop`` (Beard
eqs. 60-68) turns it into roll/pitch commands from the estimated position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from quadlink.samples import Setpoint
from sitl.environment import Gust

DEG = math.pi / 180.0
# shared read-only defaults: a Setpoint per control tick must not allocate two arrays
_NAN3 = np.full(3, np.nan)
_ZERO3 = np.zeros(3)
_NAN3.flags.writeable = False
_ZERO3.flags.writeable = False


def _slot_setters(cls: type) -> tuple | None:
    """The slot setters of a frozen slots dataclass in field order (None if it is not one, or has a
    ``__post_init__``): ``object.__new__`` plus these build what its ``__init__`` builds (which sets each field
    with ``object.__setattr__``) at a third of the cost, once per control tick."""
    names = tuple(f.name for f in fields(cls))
    if getattr(cls, "__slots__", None) != names or hasattr(cls, "__post_init__"):
        return None
    return tuple(getattr(cls, n).__set__ for n in names)


_SP_SET = _slot_setters(Setpoint)


@dataclass(frozen=True)
class Step:
    """A setpoint change at ``time_s``: any of height_m, roll_deg, pitch_deg, yaw_deg."""

    time_s: float
    height_m: float | None = None
    roll_deg: float | None = None
    pitch_deg: float | None = None
    yaw_deg: float | None = None


@dataclass(frozen=True)
class Scenario:
    """What a closed-loop run does; see ``SCENARIOS``."""

    name: str
    description: str
    default_duration_s: float
    arm_time_s: float = 0.5
    takeoff_height_m: float = 1.0
    takeoff_duration_s: float = 2.5
    steps: tuple[Step, ...] = ()
    gusts: tuple[Gust, ...] = ()
    sensor_faults: dict[str, dict[str, Any]] = field(default_factory=dict)
    mass_factor: float = 1.0
    #: the roll step whose settling time and overshoot the metrics report: (start_s, end_s, target_deg)
    measure_roll_step: tuple[float, float, float] | None = None
    #: window (start_s, end_s) of the sustained-tilt phase, for the estimator metrics
    tilt_window_s: tuple[float, float] | None = None
    #: where the estimator's horizontal position comes from: "none" (attitude setpoints only), the suite's
    #: "gps", or a "mocap" system (``sitl.mocap``; the GPS is then not fused: indoors)
    position_source: str = "none"
    #: horizontal (north, east) target [m] held from take-off on
    hold_position_ned_m: tuple[float, float] | None = None
    #: corners (north, east) [m] of a path flown from ``waypoints_start_s`` (the first is the start point)
    waypoints: tuple[tuple[float, float], ...] = ()
    waypoints_start_s: float = 4.5
    waypoint_speed_m_s: float = 1.0
    waypoint_accel_m_s2: float = 1.0
    waypoint_dwell_s: float = 0.5
    #: a corner counts as reached when the true position came this close [m]
    corner_tolerance_m: float = 0.3
    #: ``sitl.mocap.MocapConfig`` overrides (rate_hz, pos_noise_m, latency_s, dropout_prob, outages_s, ...)
    mocap: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.position_source not in ("none", "gps", "mocap"):
            raise ValueError(f"position_source must be none, gps or mocap, got {self.position_source!r}")
        if self.has_position_target and self.position_source == "none":
            raise ValueError(f"scenario {self.name!r} has a position target but position_source 'none'")
        if self.waypoints and min(self.waypoint_speed_m_s, self.waypoint_accel_m_s2) <= 0:
            raise ValueError("waypoint_speed_m_s and waypoint_accel_m_s2 must be > 0")
        # cached for ``setpoint`` (not fields: equality, hash and repr are unchanged): the steps with their angles
        # already in radians (the same products the loop would form each call), and whether there is a target
        steps_rad = tuple((s.time_s, s.height_m, None if s.roll_deg is None else s.roll_deg * DEG,
                           None if s.pitch_deg is None else s.pitch_deg * DEG,
                           None if s.yaw_deg is None else s.yaw_deg * DEG) for s in self.steps)
        object.__setattr__(self, "_steps_rad", steps_rad)
        object.__setattr__(self, "_has_target", self.has_position_target)

    @property
    def has_position_target(self) -> bool:
        return self.hold_position_ned_m is not None or bool(self.waypoints)

    @property
    def airborne_from_s(self) -> float:
        """Time after which the vehicle should hold its height setpoint (take-off done + 1 s)."""
        return self.arm_time_s + self.takeoff_duration_s + 1.0

    def setpoint(self, t_s: float) -> Setpoint:
        """The setpoint at ``t_s`` (height ramp during take-off, then the step schedule)."""
        t0 = self.arm_time_s
        if t_s <= t0:
            h = 0.0
        elif t_s < t0 + self.takeoff_duration_s:
            x = (t_s - t0) / self.takeoff_duration_s
            h = self.takeoff_height_m * (3 * x * x - 2 * x * x * x)  # smoothstep
        else:
            h = self.takeoff_height_m
        roll = pitch = yaw = 0.0
        for ts, hs, rs, ps, ys in self._steps_rad:
            if t_s >= ts:
                h = hs if hs is not None else h
                roll = rs if rs is not None else roll
                pitch = ps if ps is not None else pitch
                yaw = ys if ys is not None else yaw
        if not self._has_target:
            pos, vel = _NAN3, _ZERO3
        else:
            (pn, pe), (vn, ve) = self.horizontal_reference(t_s)
            pos, vel = np.array([pn, pe, -h]), np.array([vn, ve, 0.0])
        if _SP_SET is None:
            return Setpoint(t_s, -h, roll, pitch, yaw, pos, vel)
        s_t, s_pd, s_r, s_p, s_y, s_pos, s_vel = _SP_SET
        sp = object.__new__(Setpoint)
        s_t(sp, t_s)
        s_pd(sp, -h)
        s_r(sp, roll)
        s_p(sp, pitch)
        s_y(sp, yaw)
        s_pos(sp, pos)
        s_vel(sp, vel)
        return sp

    def horizontal_reference(self, t_s: float) -> tuple[tuple[float, float], tuple[float, float]]:
        """Reference (north, east) position [m] and velocity [m/s] at ``t_s`` (hold point or path)."""
        if not self.waypoints:
            pn, pe = self.hold_position_ned_m if self.hold_position_ned_m is not None else (0.0, 0.0)
            return (float(pn), float(pe)), (0.0, 0.0)
        tau = t_s - self.waypoints_start_s
        wps = self.waypoints
        for a, b in zip(wps[:-1], wps[1:], strict=True):
            length = math.hypot(b[0] - a[0], b[1] - a[1])
            t_leg = _trapezoid_time(length, self.waypoint_speed_m_s, self.waypoint_accel_m_s2)
            if tau < t_leg:
                s, v = _trapezoid(max(tau, 0.0), length, self.waypoint_speed_m_s, self.waypoint_accel_m_s2)
                ux, uy = ((b[0] - a[0]) / length, (b[1] - a[1]) / length) if length > 0 else (0.0, 0.0)
                if tau < 0.0:
                    v = 0.0
                return (a[0] + s * ux, a[1] + s * uy), (v * ux, v * uy)
            tau -= t_leg + self.waypoint_dwell_s
            if tau < 0.0:  # dwelling at b
                return (float(b[0]), float(b[1])), (0.0, 0.0)
        return (float(wps[-1][0]), float(wps[-1][1])), (0.0, 0.0)

    def corner_times_s(self) -> list[float]:
        """When the reference arrives at each waypoint after the first."""
        t = self.waypoints_start_s
        out = []
        for a, b in zip(self.waypoints[:-1], self.waypoints[1:], strict=True):
            t += _trapezoid_time(math.hypot(b[0] - a[0], b[1] - a[1]), self.waypoint_speed_m_s,
                                 self.waypoint_accel_m_s2)
            out.append(t)
            t += self.waypoint_dwell_s
        return out


def _trapezoid_time(length: float, v_max: float, a_max: float) -> float:
    """Duration of a rest-to-rest move of ``length`` with speed and acceleration limits."""
    if length * a_max >= v_max * v_max:
        return length / v_max + v_max / a_max
    return 2.0 * math.sqrt(length / a_max)


def _trapezoid(t: float, length: float, v_max: float, a_max: float) -> tuple[float, float]:
    """(distance, speed) at ``t`` of the rest-to-rest trapezoidal (or triangular) profile."""
    v_peak = min(v_max, math.sqrt(length * a_max))
    t_acc = v_peak / a_max
    t_total = _trapezoid_time(length, v_max, a_max)
    if t <= t_acc:
        return 0.5 * a_max * t * t, a_max * t
    if t >= t_total:
        return length, 0.0
    if t <= t_total - t_acc:
        return 0.5 * a_max * t_acc * t_acc + v_peak * (t - t_acc), v_peak
    r = t_total - t
    return length - 0.5 * a_max * r * r, a_max * r


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("hover", "start on the ground, take off to 1 m, hold", 20.0),
        Scenario(
            "step",
            "height 1 -> 2 m, then +-10 deg roll and pitch steps, then a 45 deg yaw step",
            26.0,
            steps=(
                Step(6.0, height_m=2.0),
                Step(10.0, roll_deg=10.0),
                Step(11.5, roll_deg=0.0),
                Step(13.0, roll_deg=-10.0),
                Step(14.5, roll_deg=0.0),
                Step(16.0, pitch_deg=10.0),
                Step(17.5, pitch_deg=0.0),
                Step(19.0, pitch_deg=-10.0),
                Step(20.5, pitch_deg=0.0),
                Step(22.0, yaw_deg=45.0),
            ),
            measure_roll_step=(10.0, 11.5, 10.0),
        ),
        Scenario(
            "gust",
            "a 5 m/s wind gust while hovering",
            16.0,
            gusts=(Gust(7.0, 2.0, (5.0, 0.0, 0.0)),),
        ),
        Scenario(
            "sensor-faults",
            "rangefinder dropouts and outliers, IMU spikes, while hovering",
            16.0,
            sensor_faults={
                "rangefinder": {"dropout_prob": 0.2, "outlier_prob": 0.05},
                "imu": {"spike_prob": 0.002},
            },
        ),
        Scenario("mass-mismatch", "the vehicle is 20 % heavier than the controller believes", 20.0, mass_factor=1.2),
        Scenario(
            "sustained-tilt",
            "steady forward flight at -5 deg pitch for 10 s (accelerometer sees thrust and rotor drag)",
            20.0,
            steps=(Step(6.0, pitch_deg=-5.0), Step(16.0, pitch_deg=0.0)),
            tilt_window_s=(6.0, 16.0),
        ),
        Scenario(
            "position-hold",
            "hold (0, 0, -1) m on motion-capture position against a 5 m/s wind gust",
            16.0,
            gusts=(Gust(7.0, 2.0, (5.0, 0.0, 0.0)),),
            position_source="mocap",
            hold_position_ned_m=(0.0, 0.0),
        ),
        Scenario(
            "position-hold-gps",
            "hold (0, 0, -1) m on GPS position (noisy, wandering) against a 5 m/s wind gust",
            16.0,
            gusts=(Gust(7.0, 2.0, (5.0, 0.0, 0.0)),),
            position_source="gps",
            hold_position_ned_m=(0.0, 0.0),
        ),
        Scenario(
            "waypoints",
            "a 2 m square at 1 m/s (stop at each corner) on motion-capture position",
            24.0,
            position_source="mocap",
            waypoints=((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0)),
        ),
    )
}


def make_scenario(name: str) -> Scenario:
    """The named scenario; ValueError listing the known ones otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r} (known: {', '.join(SCENARIOS)})") from None
