"""quadlink: HIL bridge, offboard estimation and control, and thrust-stand identification.

Layers (dependencies point down, no cycles): ``quadlink`` -> ``calibration`` -> ``sitl``.
"""

__version__ = "0.1.0"
