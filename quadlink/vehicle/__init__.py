"""The built-in vehicle: a stand-in PX4 quadrotor flight controller (pass-through mixer)."""

from quadlink.vehicle.params import Param, ParamStore, default_params  # noqa: F401
from quadlink.vehicle.vehicle import DEFAULT_STREAMS, BuiltinVehicle  # noqa: F401
