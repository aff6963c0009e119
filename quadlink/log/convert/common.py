"""What every importer returns: time-ordered samples on the live path's topics, plus references."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from quadlink.log import schemas as S


class LogImportError(ValueError):
    """An input log that cannot be imported (path, reason)."""


@dataclass
class ImportedLog:
    """Samples in time order: ``items`` of (time_s, topic, sample-dataclass-or-dict)."""

    source: str  # "ulog" | "dataflash" | "tlog" | "mcap"
    path: str
    items: list[tuple[float, str, Any]] = field(default_factory=list)
    metadata: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    raw_mavlink: list[tuple[float, bytes]] = field(default_factory=list)  # tlog: (time_s, frame)

    def add(self, t: float, topic: str, sample: Any) -> None:
        if t is None or not math.isfinite(t):
            return
        self.items.append((float(t), topic, sample))

    def sort(self) -> None:
        self.items.sort(key=lambda it: it[0])  # stable: equal times keep reading order

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for _t, topic, _s in self.items:
            out[topic] = out.get(topic, 0) + 1
        return out

    def warn(self, msg: str) -> None:
        if msg not in self.warnings:
            self.warnings.append(msg)

    def check_sensors(self) -> None:
        """Warnings for what the live path would have but this log lacks."""
        c = self.counts()
        for topic, what in (("/sensors/imu", "IMU"), ("/sensors/range", "rangefinder"), ("/sensors/baro", "barometer"),
                            ("/sensors/mag", "magnetometer"), ("/sensors/gps", "GPS")):
            if not c.get(topic):
                self.warn(f"no {what} data in this log ({topic} empty)")
        if not any(t.startswith("/reference/") for t in c):
            self.warn("no autopilot attitude estimate in this log (no /reference/* topic)")


def reference(t: float, roll: float, pitch: float, yaw: float, height_m: float = math.nan,
              vz_m_s: float = math.nan, source: str = "") -> dict:
    """A ``quadlink.ReferenceAttitude`` message (NaN -> null on write)."""
    return {"time_s": t, "roll_rad": roll, "pitch_rad": pitch, "yaw_rad": yaw, "height_m": height_m,
            "vz_m_s": vz_m_s, "source": source}


REFERENCE_SCHEMA = S.REFERENCE_ATTITUDE
