"""ArduPilot DataFlash (.bin) -> quadlink samples, via pymavlink's DFReader.

Messages used: ``IMU`` (first IMU; GyrX.. [rad/s], AccX.. [m/s²], FRD), ``BARO`` (Press [Pa], Temp
[degC], Alt [m]), ``MAG`` (MagX.. [mGauss]), ``RFND`` (Dist [m]; older logs [cm] as ``Dist`` ints are
not distinguishable, so firmware >= 3.6 is assumed), ``GPS``; references ``ATT`` (autopilot AHRS,
[deg]) with height and vertical speed from ``XKF1``/``NKF1`` (EKF3/EKF2: PD, VD) or ``POS``; truth from
``SIM`` (Roll, Pitch, Yaw [deg], Alt) in SITL logs. Time = ``TimeUS`` [µs] since boot.
The log's vehicle type (ArduCopter, ArduPlane, Rover, ...) is reported; a non-copter log is imported
with a warning.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from quadlink.log.convert import units as U
from quadlink.log.convert.common import ImportedLog, LogImportError, reference
from sitl.samples import BaroSample, GpsSample, ImuSample, MagSample, RangeSample

_MAV_TYPES = {1: "fixed wing (ArduPlane)", 2: "quadrotor (ArduCopter)", 10: "ground rover (Rover)",
              12: "submarine (ArduSub)", 13: "hexarotor", 14: "octorotor", 4: "helicopter", 15: "tricopter"}
_COPTER = {2, 13, 14, 15, 4}


def read_dataflash(path: str | Path) -> ImportedLog:
    """Import a DataFlash .bin log; warnings name what is missing or odd."""
    try:
        from pymavlink import DFReader
    except ImportError as exc:  # pragma: no cover
        raise LogImportError("reading DataFlash logs needs pymavlink") from exc
    try:
        df = DFReader.DFReader_binary(str(path), zero_time_base=False)
    except Exception as exc:  # noqa: BLE001 - DFReader raises assorted errors on bad input
        raise LogImportError(f"{path}: not a readable DataFlash log ({type(exc).__name__}: {exc})") from None
    log = ImportedLog("dataflash", str(path))
    log.metadata.update(autopilot="ArduPilot", time_base="DataFlash TimeUS, seconds since boot")
    height = vz = math.nan
    have_ekf = False
    versions = []
    n_bad = 0
    while True:
        try:
            m = df.recv_msg()
        except Exception:  # noqa: BLE001 - a corrupt record ends the readable part
            log.warn("DataFlash log ends in a corrupt record; imported what came before it")
            break
        if m is None:
            break
        typ = m.get_type()
        try:
            tus = getattr(m, "TimeUS", None)
            if tus is None:
                if typ == "MSG":
                    versions.append(str(m.Message))
                continue
            t = float(tus) * U.US
            if typ == "IMU" and getattr(m, "I", 0) in (0, None):
                log.add(t, "/sensors/imu", ImuSample(t, np.array([m.GyrX, m.GyrY, m.GyrZ], dtype=float),
                                                     np.array([m.AccX, m.AccY, m.AccZ], dtype=float),
                                                     float(getattr(m, "T", 25.0))))
            elif typ == "BARO" and getattr(m, "I", 0) in (0, None):
                p = float(m.Press) * U.PA_TO_HPA
                log.add(t, "/sensors/baro", BaroSample(t, p, float(m.Temp), U.pressure_altitude_m(p)))
            elif typ == "MAG" and getattr(m, "I", 0) in (0, None):
                mag = np.array([m.MagX, m.MagY, m.MagZ], dtype=float) * U.MGAUSS_TO_GAUSS
                log.add(t, "/sensors/mag", MagSample(t, mag))
            elif typ == "RFND" and getattr(m, "Instance", 0) in (0, None):
                d = float(m.Dist)
                ok = math.isfinite(d) and d > 0 and int(getattr(m, "Stat", 4)) == 4
                log.add(t, "/sensors/range", RangeSample(t, d if ok else math.nan, ok, "ok" if ok else "out_of_range"))
            elif typ == "GPS" and getattr(m, "I", 0) in (0, None):
                crs = float(m.GCrs) * U.DEG
                spd = float(m.Spd)
                v = np.array([spd * math.cos(crs), spd * math.sin(crs), float(m.VZ)])
                log.add(t, "/sensors/gps", GpsSample(t, float(m.Lat), float(m.Lng), float(m.Alt), v, int(m.Status),
                                                     float(getattr(m, "HDop", 1.0)), 1.5, int(m.NSats)))
            elif typ in ("XKF1", "NKF1") and getattr(m, "C", 0) in (0, None):
                have_ekf = True
                height, vz = -float(m.PD), float(m.VD)
            elif typ == "POS" and not have_ekf:
                height = float(getattr(m, "RelOriginAlt", math.nan))
            elif typ == "ATT":
                log.add(t, "/reference/ardupilot/attitude", reference(
                    t, float(m.Roll) * U.DEG, float(m.Pitch) * U.DEG, U.wrap_pi(float(m.Yaw) * U.DEG), height, vz,
                    "dataflash:ATT"))
            elif typ == "SIM":
                log.add(t, "/reference/truth/attitude", reference(
                    t, float(m.Roll) * U.DEG, float(m.Pitch) * U.DEG, U.wrap_pi(float(m.Yaw) * U.DEG),
                    float(getattr(m, "Alt", math.nan)), math.nan, "dataflash:SIM"))
            elif typ == "MSG":
                versions.append(str(m.Message))
        except (AttributeError, TypeError, ValueError):
            n_bad += 1
    if n_bad:
        log.warn(f"{n_bad} DataFlash records with missing or malformed fields were skipped")
    mav_type = getattr(df, "mav_type", None)
    vehicle = _MAV_TYPES.get(mav_type, f"MAV_TYPE {mav_type}")
    fw = next((v for v in versions if v.startswith(("ArduCopter", "ArduPlane", "ArduRover", "ArduSub", "Rover"))), "")
    log.metadata.update(vehicle_type=vehicle, firmware=fw)
    if mav_type not in _COPTER:
        log.warn(f"this DataFlash log is from a {vehicle}{' ' + fw if fw else ''}, not a multicopter: sensors "
                 "are imported, but quadlink's quadrotor EKF/airframe assumptions may not hold")
    log.sort()
    log.check_sensors()
    return log
