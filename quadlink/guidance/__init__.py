"""Outer loops on top of the attitude/height controller: position (Beard §7 eqs. 60-68)."""

from quadlink.guidance.position_loop import PositionLoop, PositionLoopGains

__all__ = ["PositionLoop", "PositionLoopGains"]
