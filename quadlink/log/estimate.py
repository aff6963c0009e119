"""``quadlink estimate LOG``: run quadlink's estimator on a log's sensors and score it against references.

The log (.ulg, DataFlash .bin, .tlog or quadlink MCAP) is imported with ``quadlink.log.convert``; its
IMU samples drive ``predict`` and its rangefinder, baro and mag samples ``update`` (GPS is not fed: the
comparison is of attitude and height). The estimate is sampled after every IMU sample. Against every
reference the log carries (the autopilot's own estimate ``/reference/<autopilot>/attitude``, simulator
truth ``/reference/truth/attitude``), at each reference time the latest estimate is compared:
RMS of roll, pitch and (wrapped) yaw error [deg], and of height after removing the mean offset
(the two filters' height datums differ) [m]. The first ``settle_s`` seconds after the estimator reports
healthy are skipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadlink.log.convert import LogImportError, read_any

RAD2DEG = 180.0 / math.pi


@dataclass
class EstimateResult:
    path: str
    source: str
    estimator: str
    series: dict[str, np.ndarray]  # time_s, roll_rad, pitch_rad, yaw_rad, z_m (NED down), vz_m_s
    references: dict[str, dict[str, Any]] = field(default_factory=dict)
    primary: str | None = None
    warnings: list[str] = field(default_factory=list)
    inputs: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"input": self.path, "format": self.source, "estimator": self.estimator,
                               "reference": self.primary, "inputs": self.inputs, "warnings": self.warnings}
        prim = self.references.get(self.primary or "", {})
        for k in ("roll_rms_deg", "pitch_rms_deg", "yaw_rms_deg", "height_rms_m", "samples"):
            out[k] = prim.get(k)
        out["references"] = self.references
        return out


def _rms(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if len(x) else None


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def estimate_log(path: str | Path, *, estimator: str = "ekf", airframe: str = "quad_x_450",
                 config: dict | None = None, settle_s: float = 2.0) -> EstimateResult:
    """Run ``estimator`` on ``path``'s sensors; scores per reference (module doc)."""
    from quadlink.estimation import make_estimator
    from sitl.airframe import load_airframe

    log = read_any(path)
    counts = log.counts()
    if not counts.get("/sensors/imu"):
        raise LogImportError(f"{path}: the log has no IMU data, nothing to estimate from"
                             + (f" ({'; '.join(log.warnings)})" if log.warnings else ""))
    est = make_estimator(estimator, airframe=load_airframe(airframe), config=config)
    if not counts.get("/sensors/mag"):
        log.warn("no magnetometer: yaw is unobserved, its error is not meaningful")
    if not counts.get("/sensors/range") and not counts.get("/sensors/baro"):
        log.warn("no rangefinder or barometer: height is unobserved")
    ts, eul, pd, vd, healthy = [], [], [], [], []
    refs: dict[str, list[tuple[float, dict]]] = {}
    inputs: dict[str, int] = {}
    fed = ("/sensors/imu", "/sensors/range", "/sensors/baro", "/sensors/mag")
    for t, topic, s in log.items:
        if topic == "/sensors/imu":
            est.predict(s)
            e = est.estimate()
            ts.append(t)
            eul.append(e.euler_rad)
            pd.append(e.pd_m)
            vd.append(e.vd_m_s)
            healthy.append(bool(e.healthy))
        elif topic in fed:
            est.update(s)
        elif topic.startswith("/reference/"):
            refs.setdefault(topic.split("/")[2], []).append((t, s))
            continue
        else:
            continue
        inputs[topic] = inputs.get(topic, 0) + 1
    t_est = np.asarray(ts)
    eul_a = np.asarray(eul, dtype=float).reshape(-1, 3)
    series = {"time_s": t_est, "roll_rad": eul_a[:, 0], "pitch_rad": eul_a[:, 1], "yaw_rad": eul_a[:, 2],
              "z_m": np.asarray(pd, dtype=float), "vz_m_s": np.asarray(vd, dtype=float)}
    h = np.asarray(healthy)
    span = float(t_est[-1] - t_est[0]) if len(t_est) > 1 else 0.0
    if span < 4 * settle_s:
        settle_s = span / 4
        log.warn(f"short log ({span:.1f} s of IMU): only the first {settle_s:.2f} s are left out of the scores")
    height_observed = bool(counts.get("/sensors/range") or counts.get("/sensors/baro"))
    t_ok = t_est[np.argmax(h)] + settle_s if h.any() else math.inf
    if not h.any():
        log.warn("the estimator never reported healthy")
    res = EstimateResult(str(path), log.source, estimator, series, warnings=log.warnings, inputs=inputs)
    for src, items in refs.items():
        tr = np.array([t for t, _ in items])
        j = np.searchsorted(t_est, tr, side="right") - 1
        keep = (j >= 0) & (tr >= t_ok)
        if not keep.any():
            res.references[src] = {"samples": 0, "note": "no reference samples after the estimator settled"}
            continue
        jj = j[keep]
        sel = [items[i][1] for i in np.nonzero(keep)[0]]

        def col(key: str, sel=sel) -> np.ndarray:
            return np.array([math.nan if m.get(key) is None else m.get(key) for m in sel], dtype=float)

        d_roll = _wrap(series["roll_rad"][jj] - col("roll_rad"))
        d_pitch = _wrap(series["pitch_rad"][jj] - col("pitch_rad"))
        d_yaw = _wrap(series["yaw_rad"][jj] - col("yaw_rad"))
        dh = -series["z_m"][jj] - col("height_m")
        fin = np.isfinite(dh)
        off = float(np.mean(dh[fin])) if fin.any() else None
        block = {
            "samples": int(keep.sum()),
            "source": sel[0].get("source", src),
            "roll_rms_deg": None if _rms(d_roll) is None else _rms(d_roll) * RAD2DEG,
            "pitch_rms_deg": None if _rms(d_pitch) is None else _rms(d_pitch) * RAD2DEG,
            "yaw_rms_deg": None if _rms(d_yaw) is None else _rms(d_yaw) * RAD2DEG,
            "height_rms_m": _rms(dh - off) if off is not None and height_observed else None,
            "height_offset_m": off if height_observed else None,
            "from_s": float(tr[keep][0]), "to_s": float(tr[keep][-1]),
        }
        res.references[src] = block
    if not refs:
        log.warn("the log has no reference attitude (autopilot estimate or truth): nothing to score against")
    order = ["truth"] + [k for k in res.references if k != "truth"]
    res.primary = next((k for k in order if res.references.get(k, {}).get("samples")), None)
    return res


def write_csv(res: EstimateResult, out: str | Path) -> None:
    """Columns time_s, roll_rad, pitch_rad, yaw_rad, z_m (NED down), vz_m_s — the log's own time base."""
    s = res.series
    arr = np.column_stack([s["time_s"], s["roll_rad"], s["pitch_rad"], s["yaw_rad"], s["z_m"], s["vz_m_s"]])
    np.savetxt(out, arr, delimiter=",", header="time_s,roll_rad,pitch_rad,yaw_rad,z_m,vz_m_s", comments="",
               fmt="%.9g")


def plot(res: EstimateResult, out: str | Path) -> None:
    """Attitude and height of the estimate against every reference, to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = read_any(res.path)
    refs: dict[str, list[dict]] = {}
    for _t, topic, s in log.items:
        if topic.startswith("/reference/"):
            refs.setdefault(topic.split("/")[2], []).append(s)
    s = res.series
    fig, ax = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for i, (k, lab) in enumerate((("roll_rad", "roll"), ("pitch_rad", "pitch"), ("yaw_rad", "yaw"))):
        ax[i].plot(s["time_s"], np.degrees(s[k]), label=f"quadlink {res.estimator}", lw=0.8)
        for src, items in refs.items():
            ax[i].plot([m["time_s"] for m in items],
                       np.degrees([np.nan if m.get(k) is None else m[k] for m in items]), label=src, lw=0.8)
        ax[i].set_ylabel(f"{lab} [deg]")
    ax[3].plot(s["time_s"], -s["z_m"], label=f"quadlink {res.estimator}", lw=0.8)
    for src, items in refs.items():
        ax[3].plot([m["time_s"] for m in items], [np.nan if m.get("height_m") is None else m["height_m"]
                                                  for m in items], label=src, lw=0.8)
    ax[3].set_ylabel("height [m]")
    ax[3].set_xlabel("time since boot [s]")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[0].set_title(f"{Path(res.path).name}: quadlink estimate vs references")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
