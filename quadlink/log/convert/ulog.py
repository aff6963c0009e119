"""PX4 ULog (.ulg) -> quadlink samples, via pyulog.

Topics used (multi-instance 0 unless said): ``sensor_combined`` (IMU; old logs also carry
``magnetometer_ga`` and ``baro_alt_meter`` with their ``*_timestamp_relative`` offsets),
``vehicle_air_data`` or ``sensor_baro`` (baro), ``vehicle_magnetometer`` or ``sensor_mag`` (mag),
``distance_sensor`` (range), ``vehicle_gps_position`` or ``sensor_gps`` (GPS); references
``vehicle_attitude`` + ``vehicle_local_position`` (PX4's EKF2) and, in simulation,
``vehicle_attitude_groundtruth`` + ``vehicle_local_position_groundtruth`` (truth). Time = ULog
``timestamp`` [µs] since PX4 boot (in SITL, PX4's clock may start at the host's UNIX time).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from quadlink.log.convert import units as U
from quadlink.log.convert.common import ImportedLog, LogImportError, reference
from sitl.samples import BaroSample, GpsSample, ImuSample, MagSample, RangeSample

_REL_INVALID = 2147483647  # sensor_combined *_timestamp_relative "no new sample"


def _topic(ulog, name: str, multi: int = 0):
    for d in ulog.data_list:
        if d.name == name and d.multi_id == multi:
            return d.data
    return None


def _vec(d: dict, base: str, n: int = 3) -> np.ndarray | None:
    keys = [f"{base}[{i}]" for i in range(n)]
    if not all(k in d for k in keys):
        return None
    return np.column_stack([np.asarray(d[k], dtype=float) for k in keys])


def read_ulog(path: str | Path) -> ImportedLog:
    """Import a ULog; warnings name what is missing."""
    try:
        from pyulog import ULog
    except ImportError as exc:  # pragma: no cover
        raise LogImportError("reading .ulg needs pyulog (pip install pyulog)") from exc
    try:
        ulog = ULog(str(path))
    except Exception as exc:  # noqa: BLE001 - pyulog raises bare Exceptions on bad files
        raise LogImportError(f"{path}: not a readable ULog ({type(exc).__name__}: {exc})") from None
    log = ImportedLog("ulog", str(path))
    ver = ulog.msg_info_dict.get("ver_sw", "")
    log.metadata.update(
        autopilot="PX4", sys_name=str(ulog.msg_info_dict.get("sys_name", "")), ver_sw=str(ver),
        airframe=str(ulog.initial_parameters.get("SYS_AUTOSTART", "")), start_timestamp_us=int(ulog.start_timestamp),
        time_base="ULog timestamp, seconds since PX4 boot",
    )
    sc = _topic(ulog, "sensor_combined")
    if sc is None:
        log.warn("no sensor_combined topic: no IMU data")
    else:
        t = (np.asarray(sc["timestamp"], dtype=float) * U.US).tolist()
        gyro = _vec(sc, "gyro_rad")
        acc = _vec(sc, "accelerometer_m_s2")
        if gyro is None or acc is None:
            log.warn("sensor_combined without gyro_rad/accelerometer_m_s2: no IMU data")
        else:
            rel = np.asarray(sc.get("accelerometer_timestamp_relative", np.zeros(len(t))), dtype=float)
            for i in range(len(t)):
                if rel[i] == _REL_INVALID:
                    continue
                log.add(t[i], "/sensors/imu", ImuSample(t[i], gyro[i].copy(), acc[i].copy()))
        mag = _vec(sc, "magnetometer_ga")
        if mag is not None and _topic(ulog, "vehicle_magnetometer") is None:
            rel = np.asarray(sc["magnetometer_timestamp_relative"], dtype=float)
            last = None
            for i in range(len(t)):
                if rel[i] == _REL_INVALID or not np.all(np.isfinite(mag[i])):
                    continue
                if last is not None and np.array_equal(mag[i], last):
                    continue  # repeated value: no new magnetometer sample in this row
                last = mag[i]
                tm = t[i] + float(rel[i]) * U.US
                log.add(tm, "/sensors/mag", MagSample(tm, mag[i].copy()))
        if "baro_alt_meter" in sc and _topic(ulog, "vehicle_air_data") is None:
            rel = np.asarray(sc["baro_timestamp_relative"], dtype=float)
            alt = np.asarray(sc["baro_alt_meter"], dtype=float)
            temp = np.asarray(sc.get("baro_temp_celcius", np.full(len(t), 15.0)), dtype=float)
            last = None
            n0 = len(log.items)
            for i in range(len(t)):
                if rel[i] == _REL_INVALID or not math.isfinite(alt[i]) or alt[i] == last:
                    continue
                last = alt[i]
                tb = t[i] + float(rel[i]) * U.US
                log.add(tb, "/sensors/baro", BaroSample(tb, U.hpa_from_pressure_altitude(alt[i]), float(temp[i]),
                                                       float(alt[i])))
            if len(log.items) > n0:
                log.warn("baro: this log stores pressure altitude only; pressure [hPa] derived from it (ISA)")
    ad = _topic(ulog, "vehicle_air_data")
    if ad is not None:
        t = (np.asarray(ad["timestamp_sample" if "timestamp_sample" in ad else "timestamp"], float) * U.US).tolist()
        for i in range(len(t)):
            p = float(ad["baro_pressure_pa"][i]) * U.PA_TO_HPA if "baro_pressure_pa" in ad else \
                U.hpa_from_pressure_altitude(float(ad["baro_alt_meter"][i]))
            log.add(t[i], "/sensors/baro", BaroSample(t[i], p, float(ad.get("baro_temp_celcius", [15.0] * len(t))[i]),
                                                     U.pressure_altitude_m(p)))
    vm = _topic(ulog, "vehicle_magnetometer")
    if vm is not None:
        t = (np.asarray(vm["timestamp_sample" if "timestamp_sample" in vm else "timestamp"], float) * U.US).tolist()
        mag = _vec(vm, "magnetometer_ga")
        if mag is not None:
            for i in range(len(t)):
                log.add(t[i], "/sensors/mag", MagSample(t[i], mag[i].copy()))
    ds = _topic(ulog, "distance_sensor")
    if ds is not None:
        t = (np.asarray(ds["timestamp"], dtype=float) * U.US).tolist()
        for i in range(len(t)):
            r = float(ds["current_distance"][i])
            lo, hi = float(ds["min_distance"][i]), float(ds["max_distance"][i])
            ok = math.isfinite(r) and lo <= r <= hi
            log.add(t[i], "/sensors/range", RangeSample(t[i], r if ok else math.nan, ok, "ok" if ok else "out_of_range",
                                                       lo, hi))
    gps = _topic(ulog, "vehicle_gps_position") or _topic(ulog, "sensor_gps")
    if gps is not None and "latitude_deg" in gps:
        t = (np.asarray(gps["timestamp"], dtype=float) * U.US).tolist()
        for i in range(len(t)):
            v = np.array([gps["vel_n_m_s"][i], gps["vel_e_m_s"][i], gps["vel_d_m_s"][i]], dtype=float)
            log.add(t[i], "/sensors/gps", GpsSample(
                t[i], float(gps["latitude_deg"][i]), float(gps["longitude_deg"][i]), float(gps["altitude_msl_m"][i]), v,
                int(gps["fix_type"][i]), float(gps["eph"][i]), float(gps["epv"][i]), int(gps["satellites_used"][i])))
    elif gps is not None and "lat" in gps:
        t = (np.asarray(gps["timestamp"], dtype=float) * U.US).tolist()
        for i in range(len(t)):
            v = np.array([gps["vel_n_m_s"][i], gps["vel_e_m_s"][i], gps["vel_d_m_s"][i]], dtype=float)
            log.add(t[i], "/sensors/gps", GpsSample(
                t[i], gps["lat"][i] * U.DEGE7, gps["lon"][i] * U.DEGE7, gps["alt"][i] * U.MM_TO_M, v,
                int(gps["fix_type"][i]), float(gps["eph"][i]), float(gps["epv"][i]), int(gps["satellites_used"][i])))
    for suffix, src in (("", "px4"), ("_groundtruth", "truth")):
        att = _topic(ulog, f"vehicle_attitude{suffix}")
        lpos = _topic(ulog, f"vehicle_local_position{suffix}")
        if att is None:
            if src == "px4":
                log.warn("no vehicle_attitude: no PX4 attitude reference")
            continue
        q = _vec(att, "q", 4)
        t = (np.asarray(att["timestamp"], dtype=float) * U.US).tolist()
        lt = np.asarray(lpos["timestamp"], dtype=float) * U.US if lpos is not None else np.zeros(0)
        z = np.asarray(lpos["z"], dtype=float) if lpos is not None else None
        vz = np.asarray(lpos["vz"], dtype=float) if lpos is not None else None
        for i in range(len(t)):
            r, p, y = U.quat_to_euler_wxyz(q[i])
            h = vzi = math.nan
            if z is not None and len(lt):
                j = int(np.searchsorted(lt, t[i], side="right")) - 1
                if j >= 0:
                    h, vzi = -float(z[j]), float(vz[j])
            ref = reference(t[i], r, p, y, h, vzi, f"ulog:vehicle_attitude{suffix}")
            log.add(t[i], f"/reference/{src}/attitude", ref)
    log.sort()
    log.check_sensors()
    return log
