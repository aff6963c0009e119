"""PX4 HITL: a real flight controller (SYS_HITL = 1) flies the built-in plant over serial or UDP.

In HITL PX4's ``MavlinkReceiver`` takes HIL_SENSOR, HIL_GPS and DISTANCE_SENSOR as its sensors and
stamps them with its own ``hrt_absolute_time()`` — it ignores ``time_usec`` and runs on its own clock.
So the plant here runs paced to the wall clock (:class:`~quadlink.hil.bridge.Pacer`): one step of one
sensor period per period of real time, late steps and the largest lag reported; when behind, steps
run back to back until caught up. PX4 streams HIL_ACTUATOR_CONTROLS (``MavlinkStreamHILActuatorControls``)
from ``actuator_outputs_sim``: motor outputs in [0, 1] mapped to µs with the airframe's motor range,
``mode & 128`` armed, and ``flags`` a bitmask of the outputs whose HIL_ACT_FUNCn is a motor (not the
lockstep flag of SITL). The newest command is held until the next message.

Line rate: on a serial line every byte costs 10 bits (8N1); the configured stream (HIL_SENSOR 77 bytes
at the sensor rate, HIL_GPS, DISTANCE_SENSOR, optional HIL_STATE_QUATERNION, HEARTBEAT) must fit in
the baud rate, or the bridge refuses to start (:class:`quadlink.link.LineRateError`).

Ground station: with ``gcs`` (e.g. ``udpout:127.0.0.1:14550``) the bridge is the board's MAVLink gateway,
as jMAVSim is in PX4's HITL setup: every good frame from the board is forwarded unchanged to the ground
station and every frame from the ground station to the board (on a serial line that traffic shares the
baud rate with the HIL stream).

HIL_STATE_QUATERNION is off by default: in HITL PX4 publishes it as its *own* attitude and position
(``handle_message_hil_state_quaternion``), replacing the estimator — only for debugging control.
"""

from __future__ import annotations

import threading
import time

from quadlink.hil import messages
from quadlink.hil.bridge import BridgeStats, Pacer, SimVehicle, finish_link_stats
from quadlink.hil.px4_sitl import sensor_period_s
from quadlink.hil.stream import SensorStream
from sitl.airframe import Airframe

MAV_MODE_FLAG_HIL_ENABLED = 32


class Px4HitlBackend:
    """Stream the plant's sensors to a PX4 flight controller in HITL mode and fly its motor outputs."""

    name = "px4-hitl"

    def __init__(
        self,
        airframe: Airframe,
        *,
        connect: str,
        baud: int | None = None,
        sensor_rate_hz: float = 250.0,
        gps_rate_hz: float = 10.0,
        state_rate_hz: float = 0.0,
        channel_map: tuple[int, ...] | None = None,
        physics_hz: float = 1000.0,
        seed: int = 0,
        sensor_overrides: dict | None = None,
        home: messages.Home | None = None,
        source_system: int = 1,
        source_component: int = 200,
        link=None,
        gcs: str | None = None,
    ) -> None:
        from quadlink.link import LineRateError, open_link, parse_connection

        self.airframe = airframe
        self.period_s = sensor_period_s(sensor_rate_hz)
        self.channel_map = messages.resolve_channel_map(channel_map, airframe.n_rotors, 16,
                                                        "HIL_ACTUATOR_CONTROLS has 16 controls")
        spec = link.spec if link is not None else parse_connection(connect, baud=baud)
        self.vehicle = SimVehicle(airframe, period_s=self.period_s, physics_hz=physics_hz, seed=seed,
                                  sensor_overrides=sensor_overrides, imu_rate_hz=1.0 / self.period_s)
        self.budget = messages.line_budget(
            1.0 / self.period_s, gps_rate_hz,
            self.vehicle.sensors.rates_hz.get("rangefinder", 0.0), state_rate_hz,
            baud=spec.baud if spec.kind == "serial" else None)
        if self.budget.utilization > 1.0:
            raise LineRateError(
                f"{spec.baud} baud carries {self.budget.capacity_bytes_per_s:.0f} B/s but the HIL stream needs "
                f"{self.budget.bytes_per_s:.0f} B/s ({100 * self.budget.utilization:.0f} %): lower --sensor-rate "
                f"(HIL_SENSOR is {messages.HIL_SENSOR_FRAME_BYTES} bytes) or raise the baud rate")
        self.link = link if link is not None else open_link(
            connect, baud=baud, source_system=source_system, source_component=source_component, name="px4-hitl")
        self.stats = BridgeStats(self.name)
        self.stats.extra["line_utilization"] = self.budget.utilization
        self.stream = SensorStream(self.link, self.stats, gps_rate_hz=gps_rate_hz,
                                   state_interval_s=1.0 / state_rate_hz if state_rate_hz > 0 else None,
                                   home=home or self.vehicle.home)
        self.armed = False
        self.unix_t0_us = int(time.time() * 1e6)
        self.gcs = None
        if gcs is not None:
            try:
                self.gcs = open_link(gcs, source_system=source_system, source_component=source_component, name="gcs")
            except Exception:
                self.link.close()
                raise
            self.link.on_frame(self._fc_to_gcs)
            self.gcs.on_frame(self._gcs_to_fc)

    @property
    def address(self) -> tuple | None:
        return self.link.local_address

    def close(self) -> None:
        self.link.close()
        if self.gcs is not None:
            self.gcs.close()

    # ------------------------------------------------------------------ ground station gateway
    def _fc_to_gcs(self, direction: str, _t: float, raw: bytes, msg) -> None:
        """Every good frame from the board goes to the ground station unchanged (jMAVSim's gateway)."""
        if direction == "in" and msg is not None and msg.get_type() != "BAD_DATA":
            if self.gcs.transport.write(raw):
                self.stats.bump("gcs_forwarded_down")

    def _gcs_to_fc(self, direction: str, _t: float, raw: bytes, msg) -> None:
        """Every good frame from the ground station goes to the board unchanged."""
        if direction == "in" and msg is not None and msg.get_type() != "BAD_DATA":
            if self.link.transport.write(raw):
                self.stats.bump("gcs_forwarded_up")

    def _handle(self, msg) -> None:
        st = self.stats
        st.frames_in += 1
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            if msg.autopilot == 12:  # MAV_AUTOPILOT_PX4
                st.extra["fc_hil_enabled"] = bool(msg.base_mode & MAV_MODE_FLAG_HIL_ENABLED)
            return
        if mtype != "HIL_ACTUATOR_CONTROLS":
            return
        try:
            frame = messages.decode_actuator_controls(
                msg, self.channel_map, self.airframe.motor.pwm_min_us, self.airframe.motor.pwm_max_us)
        except messages.BadActuatorMessage:
            st.bump("bad_actuator_msgs")
            return
        st.bump("actuator_msgs")
        st.extra["motor_output_mask"] = frame.flags
        if frame.armed and not self.armed:
            st.bump("arm_events")
        self.armed = frame.armed
        self.vehicle.set_command(frame.cmd_us)

    def serve(self, *, duration_s: float | None = None, stop: threading.Event | None = None) -> BridgeStats:
        """Run paced to the wall clock for ``duration_s`` seconds (None: until ``stop``)."""
        st = self.stats
        pacer = Pacer(self.period_s)
        wall0 = time.monotonic()
        while True:
            if stop is not None and stop.is_set():
                break
            if duration_s is not None and self.vehicle.time_s >= duration_s - 1e-9:
                break
            if self.gcs is not None:
                self.gcs.poll()  # frames are forwarded by the on_frame hook
            for m in self.link.recv(max(0.0, min(pacer.time_to_next(), 0.002 if self.gcs else 1.0))):
                self._handle(m)
            if not pacer.due():
                continue
            samples = self.vehicle.step()
            st.steps += 1
            if self.armed:
                st.armed_time_s += self.period_s
            t = self.vehicle.time_s
            st.sim_time_s = t
            self.stream.emit(samples, t, time_unix_usec=self.unix_t0_us + int(round(t * 1e6)))
            pacer.mark_step()
        st.wall_time_s = time.monotonic() - wall0
        st.late_steps, st.max_lag_s, st.resyncs = pacer.late_steps, pacer.max_lag_s, pacer.resyncs
        finish_link_stats(st, self.link)
        return st
