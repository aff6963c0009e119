"""HIL bridge: the built-in plant (``sitl``) as the simulator of a vehicle, one backend per peer.

- :class:`Px4HitlBackend` — a real PX4 flight controller in HITL (SYS_HITL = 1), serial or UDP,
  paced to the wall clock.
- :class:`Px4SitlBackend` — PX4 SITL's ``simulator_mavlink`` connects to us on TCP 4560; lockstep.
- :class:`ArduPilotJsonBackend` — ArduPilot SITL ``--model JSON`` on UDP 9002; lockstep.

Shared: :mod:`quadlink.hil.bridge` (plant + sensors + pacing + statistics), :mod:`quadlink.hil.messages`
(samples -> HIL_* MAVLink, HIL_ACTUATOR_CONTROLS -> ESC µs), :mod:`quadlink.hil.stream` (what is sent when).
"""

from quadlink.hil.ardupilot_json import (
    ArduPilotJsonBackend,
    BadServoPacket,
    ServoPacket,
    json_frame,
    parse_servo_packet,
)
from quadlink.hil.bridge import BridgeStats, Pacer, PeriodSamples, SimVehicle
from quadlink.hil.messages import (
    ActuatorFrame,
    BadActuatorMessage,
    Home,
    decode_actuator_controls,
    line_budget,
    parse_channel_map,
)
from quadlink.hil.px4_hitl import Px4HitlBackend
from quadlink.hil.px4_sitl import Px4SitlBackend, sensor_period_s

__all__ = [
    "ActuatorFrame", "ArduPilotJsonBackend", "BadActuatorMessage", "BadServoPacket", "BridgeStats", "Home", "Pacer",
    "PeriodSamples", "Px4HitlBackend", "Px4SitlBackend", "ServoPacket", "SimVehicle", "decode_actuator_controls",
    "json_frame", "line_budget", "parse_channel_map", "parse_servo_packet", "sensor_period_s",
]
