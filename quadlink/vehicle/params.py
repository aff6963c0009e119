"""The built-in vehicle's parameter set (PX4 names), served over the MAVLink parameter protocol."""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadlink.link.params import INT32, INT_TYPES, REAL32


@dataclass
class Param:
    name: str
    value: float | int
    type: int  # MAV_PARAM_TYPE_*
    doc: str = ""


def default_params(sysid: int = 1) -> list[Param]:
    """SYS_HITL, MAV_SYS_ID, COM_OF_LOSS_T, PWM_MAIN_MIN/MAX, HIL_ACT_FUNC1..4 (PX4 output functions
    101..104 = Motor 1..4), and a few identity parameters MAVSDK/QGC look at."""
    ps = [
        Param("SYS_HITL", 1, INT32, "1: HITL enabled (sensors come from HIL_SENSOR)"),
        Param("SYS_AUTOSTART", 1001, INT32, "airframe: HIL quadcopter X"),
        Param("MAV_SYS_ID", sysid, INT32, "MAVLink system id (takes effect on restart)"),
        Param("MAV_TYPE", 2, INT32, "MAV_TYPE_QUADROTOR"),
        Param("COM_OF_LOSS_T", 0.5, REAL32, "offboard loss timeout [s]: motors to idle after it"),
        Param("COM_ARM_WO_GPS", 1, INT32, "allow arming without GPS"),
        Param("PWM_MAIN_MIN", 1000, INT32, "PWM at output 0 [us]"),
        Param("PWM_MAIN_MAX", 2000, INT32, "PWM at output 1 [us]"),
    ]
    ps += [Param(f"HIL_ACT_FUNC{i}", 100 + i, INT32, f"HIL output {i} function: Motor {i}") for i in range(1, 5)]
    ps.append(Param("HIL_ACT_REV", 0, INT32, "reversed outputs bitmask"))
    return ps


class ParamStore:
    """Ordered parameters with index lookup; ``set`` converts to the declared type."""

    def __init__(self, params: list[Param]):
        self._list = list(params)
        self._by_name = {p.name: i for i, p in enumerate(self._list)}

    def __len__(self) -> int:
        return len(self._list)

    def __iter__(self):
        return iter(self._list)

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def index(self, name: str) -> int:
        return self._by_name[name]

    def at(self, i: int) -> Param:
        return self._list[i]

    def get(self, name: str) -> Param:
        return self._list[self._by_name[name]]

    def value(self, name: str, default=None):
        i = self._by_name.get(name)
        return default if i is None else self._list[i].value

    def set(self, name: str, value: float | int) -> Param:
        """Set ``name``; raises KeyError if unknown, ValueError if not finite."""
        p = self.get(name)
        if not math.isfinite(float(value)):
            raise ValueError(f"parameter {name}: value {value} is not finite")
        p.value = int(value) if p.type in INT_TYPES else float(value)
        return p
