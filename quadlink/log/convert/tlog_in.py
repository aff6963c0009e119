"""MAVLink telemetry log (.tlog) -> quadlink samples, via pymavlink.

A .tlog is a sequence of (8-byte big-endian UNIX µs timestamp, MAVLink frame). The logger's wall-clock
stamps are NOT used (they are often wrong: unsynchronized laptops, clock jumps); time comes from the
messages' own ``time_boot_ms`` [ms] / ``time_usec`` [µs] fields (time since the autopilot's boot).
Messages without a time field (e.g. ArduPilot ``SIMSTATE``) take the latest boot time seen.

Sensors: ``HIGHRES_IMU`` > ``HIL_SENSOR`` > ``SCALED_IMU`` > ``SCALED_IMU2`` (the best source present
is used for IMU, mag and baro), ``SCALED_PRESSURE``, ``DISTANCE_SENSOR`` (downward, orientation 25),
``GPS_RAW_INT``; references ``ATTITUDE`` + ``LOCAL_POSITION_NED`` (autopilot estimate); truth from
``SIMSTATE`` (ArduPilot SITL) or ``HIL_STATE_QUATERNION``. This module also converts one decoded
MAVLink message into samples for replay of a live run's inbound MAVLink (``samples_from_mavlink``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from quadlink.log.convert import units as U
from quadlink.log.convert.common import ImportedLog, LogImportError, reference
from sitl.samples import BaroSample, GpsSample, ImuSample, MagSample, RangeSample

IMU_PRIORITY = ("HIGHRES_IMU", "HIL_SENSOR", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")
_UNIX_US = 1e14  # a time_usec beyond ~3 years is a UNIX time, not time since boot
MAV_SENSOR_ROTATION_PITCH_270 = 25  # downward-facing


def _imu_samples(typ: str, m: Any, t: float) -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    if typ in ("HIGHRES_IMU", "HIL_SENSOR"):
        upd = int(getattr(m, "fields_updated", 0)) or 0x1FFF
        if upd & 0x3F:
            out.append(("/sensors/imu", ImuSample(t, np.array([m.xgyro, m.ygyro, m.zgyro], dtype=float),
                                                   np.array([m.xacc, m.yacc, m.zacc], dtype=float),
                                                   float(getattr(m, "temperature", 25.0)))))
        if upd & 0x1C0:
            out.append(("/sensors/mag", MagSample(t, np.array([m.xmag, m.ymag, m.zmag], dtype=float))))
        if upd & 0x200 and m.abs_pressure > 0:
            p = float(m.abs_pressure)
            out.append(("/sensors/baro", BaroSample(t, p, float(m.temperature), U.pressure_altitude_m(p))))
    else:  # SCALED_IMU*: mG, mrad/s, mgauss
        out.append(("/sensors/imu", ImuSample(
            t, np.array([m.xgyro, m.ygyro, m.zgyro], dtype=float) * U.MRAD_TO_RAD,
            np.array([m.xacc, m.yacc, m.zacc], dtype=float) * U.MG_TO_M_S2,
            float(getattr(m, "temperature", 2500)) * U.CDEGC_TO_DEGC if hasattr(m, "temperature") else 25.0)))
        out.append(("/sensors/mag", MagSample(t, np.array([m.xmag, m.ymag, m.zmag], dtype=float) * U.MGAUSS_TO_GAUSS)))
    return out


def samples_from_mavlink(m: Any, t: float, imu_source: str | None = None) -> list[tuple[str, Any]]:
    """Sensor samples [(topic, sample)] that one decoded MAVLink message carries (SI, FRD)."""
    typ = m.get_type()
    if typ in IMU_PRIORITY:
        if imu_source is not None and typ != imu_source:
            return []
        return _imu_samples(typ, m, t)
    if typ == "SCALED_PRESSURE" and imu_source not in ("HIGHRES_IMU", "HIL_SENSOR"):
        p = float(m.press_abs)
        return [("/sensors/baro", BaroSample(t, p, float(m.temperature) * U.CDEGC_TO_DEGC, U.pressure_altitude_m(p)))]
    if typ == "DISTANCE_SENSOR" and int(m.orientation) == MAV_SENSOR_ROTATION_PITCH_270:
        lo, hi, d = m.min_distance * U.CM_TO_M, m.max_distance * U.CM_TO_M, m.current_distance * U.CM_TO_M
        ok = lo <= d <= hi and d > 0
        return [("/sensors/range", RangeSample(t, d if ok else math.nan, ok, "ok" if ok else "out_of_range", lo, hi))]
    if typ == "GPS_RAW_INT":
        crs = (m.cog * 0.01 if m.cog != 65535 else 0.0) * U.DEG
        spd = m.vel * U.CM_TO_M if m.vel != 65535 else 0.0
        v = np.array([spd * math.cos(crs), spd * math.sin(crs), math.nan])
        return [("/sensors/gps", GpsSample(t, m.lat * U.DEGE7, m.lon * U.DEGE7, m.alt * U.MM_TO_M, v, int(m.fix_type),
                                           m.eph * 0.01 if m.eph != 65535 else math.nan,
                                           m.epv * 0.01 if m.epv != 65535 else math.nan, int(m.satellites_visible)))]
    return []


def message_time_s(m: Any, last_t: float) -> tuple[float, bool]:
    """(time since boot [s], whether the message carried its own time)."""
    tb = getattr(m, "time_boot_ms", None)
    if tb is not None:
        return float(tb) * U.MS, True
    tu = getattr(m, "time_usec", None)
    if tu is not None and 0 < tu < _UNIX_US:
        return float(tu) * U.US, True
    return last_t, False


def read_tlog(path: str | Path) -> ImportedLog:
    """Import a .tlog; the raw frames are kept (``raw_mavlink``) for ``/mavlink/tlog/in``."""
    try:
        from pymavlink import mavutil
    except ImportError as exc:  # pragma: no cover
        raise LogImportError("reading .tlog needs pymavlink") from exc
    path = Path(path)
    if not path.is_file():
        raise LogImportError(f"{path}: no such file")
    try:
        conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
    except Exception as exc:  # noqa: BLE001
        raise LogImportError(f"{path}: cannot open as a MAVLink log ({exc})") from None
    log = ImportedLog("tlog", str(path))
    log.metadata.update(time_base="message time_boot_ms/time_usec, seconds since autopilot boot")
    msgs: list[tuple[float, Any]] = []
    last_t = 0.0
    n_untimed_before = 0
    seen_time = False
    n_bad = 0
    present: set[str] = set()
    wall = []
    while True:
        try:
            m = conn.recv_msg()
        except Exception:  # noqa: BLE001 - a broken frame/timestamp: skip on
            n_bad += 1
            if n_bad > 10000:
                break
            continue
        if m is None:
            break
        typ = m.get_type()
        if typ == "BAD_DATA":
            n_bad += 1
            continue
        wall.append(getattr(m, "_timestamp", 0.0))
        t, own = message_time_s(m, last_t)
        if own:
            if seen_time and t < last_t - 5.0:
                log.warn(f"autopilot clock went back {last_t - t:.1f} s at t={t:.3f} s (reboot?)")
            last_t, seen_time = t, True
        elif not seen_time:
            n_untimed_before += 1
        present.add(typ)
        msgs.append((t, m))
        try:
            log.raw_mavlink.append((t, bytes(m.get_msgbuf())))
        except Exception:  # noqa: BLE001
            pass
    if not msgs:
        raise LogImportError(f"{path}: no MAVLink messages found (not a .tlog?)")
    if n_bad:
        log.warn(f"{n_bad} unparseable bytes/frames skipped")
    w = np.asarray(wall, dtype=float)
    if len(w) > 1 and (np.any(np.diff(w) < -1e-3) or w[0] < 1e8 or w[-1] > 4.1e9):
        log.warn("the .tlog wall-clock stamps are broken (non-monotonic or implausible); ignored, "
                 "message boot times used")
    imu_src = next((s for s in IMU_PRIORITY if s in present), None)
    if imu_src is None:
        log.warn("no HIGHRES_IMU, HIL_SENSOR or SCALED_IMU messages: no IMU data (RAW_IMU is in raw sensor units)")
    log.metadata["imu_source"] = imu_src or ""
    height = vz = math.nan
    for t, m in msgs:
        typ = m.get_type()
        try:
            for topic, s in samples_from_mavlink(m, t, imu_src):
                log.add(t, topic, s)
            if typ == "LOCAL_POSITION_NED":
                height, vz = -float(m.z), float(m.vz)
            elif typ == "ATTITUDE":
                log.add(t, "/reference/mavlink/attitude", reference(t, m.roll, m.pitch, m.yaw, height, vz,
                                                                     "tlog:ATTITUDE"))
            elif typ == "SIMSTATE":
                log.add(t, "/reference/truth/attitude", reference(t, m.roll, m.pitch, m.yaw, source="tlog:SIMSTATE"))
            elif typ == "HIL_STATE_QUATERNION":
                r, p, y = U.quat_to_euler_wxyz(np.asarray(m.attitude_quaternion, dtype=float))
                log.add(t, "/reference/truth/attitude", reference(t, r, p, y, m.alt * U.MM_TO_M, m.vz * U.CM_TO_M,
                                                                   "tlog:HIL_STATE_QUATERNION"))
            elif typ == "HEARTBEAT" and "autopilot" not in log.metadata and m.type != 6:  # 6 = GCS
                log.metadata.update(autopilot=str(m.autopilot), mav_type=int(m.type))
        except (AttributeError, TypeError, ValueError):
            log.warn(f"malformed {typ} message(s) skipped")
    if n_untimed_before:
        log.warn(f"{n_untimed_before} messages before the first timed message were put at t=0")
    log.sort()
    log.check_sensors()
    return log
