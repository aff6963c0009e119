"""PX4 SITL as a peer: the built-in plant as PX4's simulator on TCP 4560, in lockstep.

What PX4 does (``src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp``): ``simulator_mavlink``
*connects* as a TCP client to port 4560 (``connect()`` in a retry loop) — so the simulator listens —
then sends a HEARTBEAT ("to initiate the SITL simulator to start sending sensor data") and a
COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION (param2 = 5000 µs) for ground
truth. Every HIL_SENSOR with ``id`` 0 sets PX4's clock to its ``time_usec`` (``px4_clock_settime``)
and advances lockstep; PX4's startup script waits until the first one arrived. After the modules
have run, it answers with HIL_ACTUATOR_CONTROLS (``flags`` bit 0 = lockstep build, ``mode & 128`` =
armed, ``controls`` = motors in [0, 1]).

The loop here, as PX4's own simulators (Gazebo's mavlink interface) do it: until the first
HIL_ACTUATOR_CONTROLS with the lockstep flag, the plant free-runs at the wall clock — PX4 publishes
no actuator outputs before its mixer has run, so waiting for one would deadlock its boot. From then
on, exactly one plant step of one sensor period (4 ms at 250 Hz; the period is rounded to whole µs so
``time_usec`` advances by exactly the same integer each step) per HIL_ACTUATOR_CONTROLS, and no step
without one. A HIL_ACTUATOR_CONTROLS with NaN or absurd controls is counted as bad and its command
dropped (the previous command is held), but its lockstep tick is honoured — otherwise PX4 would wait
forever for the next HIL_SENSOR. ``realtime_factor`` paces lockstep to the wall clock (1.0 = real
time, 0 = as fast as PX4 goes). A new TCP connection (PX4 restarted) resets the plant to t = 0.
"""

from __future__ import annotations

import threading
import time

from pymavlink.dialects.v20 import common as mavlink

from quadlink.hil import messages
from quadlink.hil.bridge import BridgeStats, Pacer, SimVehicle, finish_link_stats
from quadlink.hil.stream import SensorStream
from sitl.airframe import Airframe

DEFAULT_CONNECT = "tcpin:127.0.0.1:4560"


def sensor_period_s(rate_hz: float) -> float:
    """The sensor/lockstep period rounded to whole microseconds (exact integer time_usec steps)."""
    if not rate_hz > 0:
        raise ValueError(f"sensor rate must be > 0 Hz, got {rate_hz}")
    us = round(1e6 / rate_hz)
    if us < 1:
        raise ValueError(f"sensor rate {rate_hz} Hz is above 1 MHz")
    return us / 1e6


class Px4SitlBackend:
    """The simulator side of PX4 SITL's ``simulator_mavlink`` (TCP server, lockstep)."""

    name = "px4-sitl"

    def __init__(
        self,
        airframe: Airframe,
        *,
        connect: str = DEFAULT_CONNECT,
        sensor_rate_hz: float = 250.0,
        gps_rate_hz: float = 10.0,
        channel_map: tuple[int, ...] | None = None,
        physics_hz: float = 1000.0,
        seed: int = 0,
        sensor_overrides: dict | None = None,
        realtime_factor: float = 1.0,
        home: messages.Home | None = None,
        source_system: int = 1,
        source_component: int = 200,
        link=None,
    ) -> None:
        from quadlink.link import open_link

        self.airframe = airframe
        self.period_s = sensor_period_s(sensor_rate_hz)
        self.channel_map = messages.resolve_channel_map(channel_map, airframe.n_rotors, 16,
                                                        "HIL_ACTUATOR_CONTROLS has 16 controls")
        if realtime_factor < 0:
            raise ValueError("realtime_factor must be >= 0 (0 = as fast as possible)")
        self.realtime_factor = realtime_factor
        self.vehicle = SimVehicle(airframe, period_s=self.period_s, physics_hz=physics_hz, seed=seed,
                                  sensor_overrides=sensor_overrides, imu_rate_hz=1.0 / self.period_s)
        self.link = link if link is not None else open_link(
            connect, source_system=source_system, source_component=source_component, name="px4-sitl")
        self.stats = BridgeStats(self.name)
        self.stream = SensorStream(self.link, self.stats, gps_rate_hz=gps_rate_hz, state_interval_s=None,
                                   home=home or self.vehicle.home)
        self._connected_events = 0
        self.link.on_event(self._on_link_event)
        self._restart()
        self.unix_t0_us = int(time.time() * 1e6)

    # -------------------------------------------------------------------------------- state
    def _fold_pacers(self) -> None:
        for p in (getattr(self, "pacer", None), getattr(self, "free_pacer", None)):
            if p is not None:
                self.stats.late_steps += p.late_steps
                self.stats.resyncs += p.resyncs
                self.stats.max_lag_s = max(self.stats.max_lag_s, p.max_lag_s)
        self.pacer = self.free_pacer = None

    def _restart(self) -> None:
        self._fold_pacers()
        self.lockstep = False
        self.heartbeat_answered = False
        self.peer_seen = False
        self.armed = False
        self.stream.reset_schedule()
        self.stream.state_interval_s = None
        self.pacer: Pacer | None = None  # lockstep pacing (realtime_factor > 0)
        self.free_pacer: Pacer | None = None  # wall-clock free-run before the first lockstep tick

    def _on_link_event(self, name: str, detail: str) -> None:
        if name != "connected":
            return
        self._connected_events += 1
        if self._connected_events > 1:  # PX4 restarted: start the vehicle and the clock over
            self.stats.bump("reconnects")
            self.vehicle.reset()
            self._restart()

    @property
    def address(self) -> tuple | None:
        return self.link.local_address

    def close(self) -> None:
        self.link.close()

    # -------------------------------------------------------------------------------- messages
    def _handle(self, msg) -> bool:
        """Handle one message; True when it is a lockstep tick (step the plant once)."""
        st = self.stats
        st.frames_in += 1
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self.peer_seen = True
            if not self.heartbeat_answered:
                self.heartbeat_answered = True
                self.stream._send(messages.heartbeat(self.link.mav))
            return False
        if mtype == "COMMAND_LONG":
            if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                self._set_interval(msg)
            return False
        if mtype != "HIL_ACTUATOR_CONTROLS":
            return False
        self.peer_seen = True
        try:
            frame = messages.decode_actuator_controls(
                msg, self.channel_map, self.airframe.motor.pwm_min_us, self.airframe.motor.pwm_max_us)
        except messages.BadActuatorMessage:
            st.bump("bad_actuator_msgs")
            return self.lockstep  # hold the command, still honour the tick
        self.armed = frame.armed
        self.vehicle.set_command(frame.cmd_us)
        if frame.lockstep and not self.lockstep:
            self.lockstep = True
            st.extra["lockstep_from_s"] = self.vehicle.time_s
        elif not frame.lockstep:
            st.bump("non_lockstep_actuator_msgs")
        return self.lockstep

    def _set_interval(self, msg) -> None:
        result = mavlink.MAV_RESULT_ACCEPTED
        if int(msg.param1) == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            if msg.param2 > 0:
                self.stream.state_interval_s = max(float(msg.param2) * 1e-6, self.period_s)
            elif msg.param2 < 0:
                self.stream.state_interval_s = None
            else:
                self.stream.state_interval_s = self.period_s  # 0 = default rate: every step
            self.stats.extra["state_interval_s"] = self.stream.state_interval_s
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        self.stream._send(self.link.mav.command_ack_encode(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, result))

    def _step_and_send(self) -> None:
        st = self.stats
        samples = self.vehicle.step()
        st.steps += 1
        if self.armed:
            st.armed_time_s += self.period_s
        t = self.vehicle.time_s
        st.sim_time_s = t
        self.stream.emit(samples, t, time_unix_usec=self.unix_t0_us + int(round(t * 1e6)))

    # -------------------------------------------------------------------------------- loop
    def serve(
        self,
        *,
        duration_s: float | None = None,
        idle_timeout_s: float | None = 10.0,
        connect_timeout_s: float | None = None,
        stop: threading.Event | None = None,
    ) -> BridgeStats:
        """Run until ``duration_s`` of simulated time, ``stop``, no PX4 within ``connect_timeout_s``, or
        no message for ``idle_timeout_s`` once PX4 is there. Returns the statistics."""
        st = self.stats
        wall0 = time.monotonic()
        last_rx = wall0

        def done() -> bool:
            return duration_s is not None and self.vehicle.time_s >= duration_s - 1e-9

        while not done() and not (stop is not None and stop.is_set()):
            now = time.monotonic()
            if not self.peer_seen:
                if connect_timeout_s is not None and now - wall0 > connect_timeout_s:
                    st.bump("connect_timeouts")
                    break
                timeout = 0.05
            elif not self.lockstep:
                # free-run at the wall clock until PX4's first lockstep HIL_ACTUATOR_CONTROLS
                if self.free_pacer is None:
                    self.free_pacer = Pacer(self.period_s)
                timeout = self.free_pacer.time_to_next()
            else:
                timeout = 0.1
            if self.peer_seen and idle_timeout_s is not None and now - last_rx > idle_timeout_s:
                st.bump("idle_timeouts")
                break
            for m in self.link.recv(max(0.0, timeout)):
                last_rx = time.monotonic()
                if self._handle(m) and self.lockstep:
                    self._tick()  # one lockstep step per HIL_ACTUATOR_CONTROLS
                    if done():
                        break
            if self.peer_seen and not self.lockstep and self.free_pacer is not None and self.free_pacer.due():
                self._step_and_send()
                self.free_pacer.mark_step()
        st.wall_time_s = time.monotonic() - wall0
        self._fold_pacers()
        finish_link_stats(st, self.link)
        return st

    def _tick(self) -> None:
        """One lockstep step, paced to ``realtime_factor`` when > 0."""
        if self.realtime_factor > 0:
            if self.pacer is None:
                self.pacer = Pacer(self.period_s, realtime_factor=self.realtime_factor)
            self.pacer.wait()
            self._step_and_send()
            self.pacer.mark_step()
        else:
            self._step_and_send()
