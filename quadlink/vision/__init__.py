"""Vision-based tracking of a ground target (Beard §5.3, §6.6, §7.1, §7.4-7.6): relative EKF, outer loops,
the ``track-target`` scenario."""

from quadlink.vision.controllers import (
    AltitudeGains,
    LateralGains,
    LateralTracking,
    RelativeHeadingHold,
    VisionAltitudeHold,
    attitude_from_accel,
)
from quadlink.vision.relative_ekf import (
    RelativeEkf,
    RelativeEkfConfig,
    TargetMotion,
    numerical_jacobian,
    target_accel_v1,
    target_v1_rate,
)
from quadlink.vision.tracking import TrackingLoop, run_tracking, track_target_json, tracking_metrics

__all__ = [
    "AltitudeGains", "LateralGains", "LateralTracking", "RelativeEkf", "RelativeEkfConfig", "RelativeHeadingHold",
    "TargetMotion", "TrackingLoop", "VisionAltitudeHold", "attitude_from_accel", "numerical_jacobian",
    "run_tracking", "target_accel_v1", "target_v1_rate", "track_target_json", "tracking_metrics",
]
