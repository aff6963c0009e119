"""Offboard estimation and control over MAVLink (``OffboardRunner``)."""

from quadlink.offboard.runner import CONTROL, STOPPED, WAIT_ARMED, WAIT_SENSORS, WAIT_VEHICLE, OffboardRunner  # noqa: F401
