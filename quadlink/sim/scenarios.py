"""Scenarios of ``quadlink sim``: setpoint schedules, wind, sensor faults and model mismatch.

Every scenario starts on the ground with the motors at minimum, arms at ``arm_time_s`` (after the
estimator has initialized from the first accelerometer samples, seed 000), takes off with a smooth
height ramp to 1 m and then does its own thing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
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
        for s in self.steps:
            if t_s >= s.time_s:
                h = s.height_m if s.height_m is not None else h
                roll = s.roll_deg * DEG if s.roll_deg is not None else roll
                pitch = s.pitch_deg * DEG if s.pitch_deg is not None else pitch
                yaw = s.yaw_deg * DEG if s.yaw_deg is not None else yaw
        return Setpoint(t_s, -h, roll, pitch, yaw, _NAN3, _ZERO3)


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
    )
}


def make_scenario(name: str) -> Scenario:
    """The named scenario; ValueError listing the known ones otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r} (known: {', '.join(SCENARIOS)})") from None
