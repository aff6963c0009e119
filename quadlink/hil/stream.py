"""Which HIL messages go out after a plant period, shared by the PX4 SITL and PX4 HITL backends.

Every period: one HIL_SENSOR (IMU always; mag and baro groups only when a new sample arrived in the
period, which is what PX4's receivers expect from ``fields_updated``). HIL_GPS at ``gps_rate_hz`` on
the simulated clock, from the latest GPS fix. DISTANCE_SENSOR for every new rangefinder sample
(dropouts are not sent). HIL_STATE_QUATERNION at ``state_interval_s`` when set. HEARTBEAT at 1 Hz.
"""

from __future__ import annotations

import math

from quadlink.hil import messages
from quadlink.hil.bridge import BridgeStats, PeriodSamples
from sitl.samples import GpsSample


def _advance(next_s: float, period_s: float, now_s: float) -> float:
    """Next due time on a fixed grid; skips ahead (no burst) when more than a period was missed."""
    nxt = next_s + period_s
    return nxt if nxt > now_s + 1e-9 else now_s + period_s


class SensorStream:
    """Encodes a period's samples and sends them through ``link`` (anything with ``send`` and ``mav``)."""

    def __init__(
        self,
        link,
        stats: BridgeStats,
        *,
        gps_rate_hz: float = 10.0,
        state_interval_s: float | None = None,
        home: messages.Home | None = None,
        sensor_id: int = 0,
    ) -> None:
        self.link = link
        self.stats = stats
        self.gps_period_s = 1.0 / gps_rate_hz if gps_rate_hz > 0 else math.inf
        self.state_interval_s = state_interval_s
        self.home = home or messages.Home()
        self.sensor_id = sensor_id
        self.reset_schedule()

    def reset_schedule(self) -> None:
        self.next_gps_s = 0.0
        self.next_state_s = 0.0
        self.next_heartbeat_s = 0.0
        self.latest_gps: GpsSample | None = None
        self.last_time_usec = -1

    def _send(self, msg) -> None:
        if msg is None:
            return
        if self.link.send(msg):
            self.stats.frames_out += 1
        else:
            self.stats.bump("send_failed")

    def emit(self, period: PeriodSamples, time_s: float, *, time_unix_usec: int) -> int:
        """Send what is due at simulated ``time_s``; returns the HIL_SENSOR ``time_usec`` used."""
        mav = self.link.mav
        time_usec = int(round(time_s * 1e6))
        if time_usec <= self.last_time_usec:  # never repeat or go back (PX4 SITL takes this as its clock)
            time_usec = self.last_time_usec + 1
            self.stats.bump("time_usec_bumped")
        self.last_time_usec = time_usec
        if period.imu is None:
            self.stats.bump("no_imu_yet")
        self._send(messages.hil_sensor(mav, time_usec, period.imu, period.mag, period.baro, self.sensor_id))
        if period.gps is not None:
            self.latest_gps = period.gps
        eps = 1e-9
        if self.latest_gps is not None and time_s + eps >= self.next_gps_s:
            self._send(messages.hil_gps(mav, self.latest_gps, time_unix_usec))
            self.next_gps_s = _advance(self.next_gps_s, self.gps_period_s, time_s)
        if period.range is not None:
            self._send(messages.distance_sensor(mav, period.range, time_usec // 1000, self.sensor_id))
        if self.state_interval_s is not None and time_s + eps >= self.next_state_s:
            self._send(messages.hil_state_quaternion(mav, period.truth, time_usec, self.home))
            self.next_state_s = _advance(self.next_state_s, self.state_interval_s, time_s)
        if time_s + eps >= self.next_heartbeat_s:
            self._send(messages.heartbeat(mav))
            self.next_heartbeat_s = time_s + 1.0
        return time_usec
