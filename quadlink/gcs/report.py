"""``quadlink report``: the plots of a run from its MCAP log, without opening Foxglove.

Panels: height (truth, estimate, setpoint), attitude (truth, estimate, setpoint, and an imported
log's ``/reference/*/attitude``), motors (ESC command [µs] and thrust [N]), estimator health (NIS per
sensor at each new value, cumulative rejected samples per sensor) and, when the log has MAVLink
channels, link statistics (receive rate per message type from the decoded channels, frames lost from
MAVLink sequence gaps per (sysid, compid)). HTML output is one self-contained file: the panels as
base64 PNGs and a summary table; PNG output stacks the panels in one image.
"""

from __future__ import annotations

import base64
import html
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadlink.log.reader import LogContents, read_log

RAD2DEG = 180.0 / math.pi


def _arr(rows: list, k: int | None = None) -> np.ndarray:
    vals = [np.nan if v is None else v for v in rows]
    if k is None:
        return np.array(vals, dtype=float)
    return np.array([[np.nan if x is None else x for x in (v if isinstance(v, list) else [np.nan] * k)]
                     for v in vals], dtype=float).reshape(-1, k)


@dataclass
class RunData:
    """What a report needs, read from one log in one pass."""

    path: str
    metadata: dict[str, str] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    truth_t: list[float] = field(default_factory=list)
    truth_x: list[list[float]] = field(default_factory=list)
    est_t: list[float] = field(default_factory=list)
    est_euler: list[list[float]] = field(default_factory=list)
    est_pd: list[float] = field(default_factory=list)
    est_healthy: list[bool] = field(default_factory=list)
    nis: dict[str, tuple[list[float], list[float]]] = field(default_factory=dict)
    rejected: dict[str, tuple[list[float], list[float]]] = field(default_factory=dict)
    sp_t: list[float] = field(default_factory=list)
    sp: list[list[float]] = field(default_factory=list)
    cmd_t: list[float] = field(default_factory=list)
    cmd_us: list[list[float]] = field(default_factory=list)
    thr_t: list[float] = field(default_factory=list)
    thr_n: list[list[float]] = field(default_factory=list)
    ref: dict[str, tuple[list[float], list[list[float]]]] = field(default_factory=dict)
    mav_type_t: dict[str, list[float]] = field(default_factory=dict)
    mav_frames: dict[str, int] = field(default_factory=dict)
    mav_lost_t: list[float] = field(default_factory=list)
    mav_lost: list[int] = field(default_factory=list)
    mav_span: list[float] = field(default_factory=list)  # [first, last] inbound frame time
    events: list[dict] = field(default_factory=list)

    @property
    def has_mavlink(self) -> bool:
        return bool(self.mav_frames)


def _euler_of(msg: dict) -> list[float] | None:
    """Attitude of a reference message: ``euler_rad`` or roll/pitch/yaw [rad]."""
    e = msg.get("euler_rad")
    if isinstance(e, list) and len(e) == 3:
        return e
    if all(k in msg for k in ("roll", "pitch", "yaw")):
        return [msg["roll"], msg["pitch"], msg["yaw"]]
    if all(k in msg for k in ("roll_rad", "pitch_rad", "yaw_rad")):
        return [msg["roll_rad"], msg["pitch_rad"], msg["yaw_rad"]]
    return None


def _mav_seq(raw: bytes) -> tuple[int, int, int] | None:
    """(seq, sysid, compid) of a raw MAVLink v1/v2 frame."""
    if len(raw) >= 8 and raw[0] == 0xFD:
        return raw[4], raw[5], raw[6]
    if len(raw) >= 6 and raw[0] == 0xFE:
        return raw[2], raw[3], raw[4]
    return None


def load_run(path: str | Path) -> RunData:
    """Read ``path`` (a quadlink MCAP; a truncated file is read up to the damage)."""
    contents = LogContents()
    d = RunData(str(path))
    last_seq: dict[tuple[str, int, int], int] = {}
    lost = 0
    last_nis: dict[str, float] = {}
    for topic, t, m in read_log(path, contents=contents, allow_truncated=True):
        d.counts[topic] = d.counts.get(topic, 0) + 1
        if topic == "/truth/state":
            d.truth_t.append(t)
            d.truth_x.append(m.get("state"))
        elif topic == "/estimate/state":
            d.est_t.append(t)
            d.est_euler.append(m.get("euler_rad"))
            d.est_pd.append(m.get("pd_m"))
            d.est_healthy.append(bool(m.get("healthy", True)))
            for k, v in (m.get("nis") or {}).items():
                if v is not None and last_nis.get(k) != v:
                    last_nis[k] = v
                    ts, vs = d.nis.setdefault(k, ([], []))
                    ts.append(t)
                    vs.append(float(v))
            for k, v in (m.get("rejected") or {}).items():
                ts, vs = d.rejected.setdefault(k, ([], []))
                if not vs or vs[-1] != v:
                    ts.append(t)
                    vs.append(float(v or 0))
        elif topic == "/control/setpoint":
            d.sp_t.append(t)
            d.sp.append([m.get("pd_m"), m.get("roll_rad"), m.get("pitch_rad"), m.get("yaw_rad")])
        elif topic == "/motors/command":
            d.cmd_t.append(t)
            d.cmd_us.append(m.get("cmd_us"))
        elif topic == "/motors/thrust":
            d.thr_t.append(t)
            d.thr_n.append(m.get("thrust_n"))
        elif topic.startswith("/reference/") and topic.endswith("/attitude"):
            e = _euler_of(m)
            if e is not None:
                ts, es = d.ref.setdefault(topic.split("/")[2], ([], []))
                ts.append(t)
                es.append(e)
        elif topic == "/events":
            d.events.append(m)
        elif topic.startswith("/mavlink/"):
            parts = topic.split("/")
            if len(parts) == 4 and parts[3] in ("in", "out"):
                d.mav_frames[topic] = d.mav_frames.get(topic, 0) + 1
                if parts[3] == "in":
                    d.mav_span[:] = [d.mav_span[0] if d.mav_span else t, t]
                    s = _mav_seq(bytes(m.get("raw", b"")))
                    if s is not None:
                        key = (parts[2], s[1], s[2])
                        prev = last_seq.get(key)
                        if prev is not None and s[0] != prev:
                            gap = (s[0] - prev - 1) % 256
                            if gap:
                                lost += gap
                                d.mav_lost_t.append(t)
                                d.mav_lost.append(lost)
                        last_seq[key] = s[0]
            elif len(parts) == 5 and parts[3] == "decoded":
                d.mav_type_t.setdefault(parts[4], []).append(t)
    d.metadata = dict(contents.metadata.get("quadlink", {}))
    return d


# ------------------------------------------------------------------ summary
def summary(d: RunData) -> dict[str, Any]:
    """The numbers of the summary table."""
    out: dict[str, Any] = {}
    for k in ("airframe", "scenario", "controller", "estimator", "seed"):
        if k in d.metadata:
            out[k] = d.metadata[k].strip('"')
    ts = [x[0] for x in (d.truth_t, d.est_t, d.cmd_t) if x] + [x[-1] for x in (d.truth_t, d.est_t, d.cmd_t) if x]
    out["duration_s"] = (max(ts) - min(ts)) if ts else 0.0
    out["messages"] = sum(d.counts.values())
    if d.truth_t and d.est_t:
        tt, x = np.array(d.truth_t), _arr(d.truth_x, 12)
        te, ee, pe = np.array(d.est_t), _arr(d.est_euler, 3), _arr(d.est_pd)
        err_e = np.array([np.interp(te, tt, x[:, 6 + i]) for i in range(3)]).T - ee
        err_e = (err_e + np.pi) % (2 * np.pi) - np.pi
        out["attitude_estimate_rms_deg"] = [float(v) for v in np.sqrt(np.nanmean(err_e**2, axis=0)) * RAD2DEG]
        out["height_estimate_rms_m"] = float(np.sqrt(np.nanmean((np.interp(te, tt, x[:, 2]) - pe) ** 2)))
    if d.truth_t:
        x = _arr(d.truth_x, 12)
        out["max_tilt_deg"] = float(np.nanmax(np.degrees(np.arccos(np.clip(np.cos(x[:, 6]) * np.cos(x[:, 7]), -1, 1)))))
        out["max_height_m"] = float(np.nanmax(-x[:, 2]))
        if d.sp_t:
            tt = np.array(d.truth_t)
            sp = _arr(d.sp, 4)
            h_err = np.interp(np.array(d.sp_t), tt, x[:, 2]) - sp[:, 0]
            out["height_tracking_rms_m"] = float(np.sqrt(np.nanmean(h_err**2)))
    if d.nis:
        out["nis_mean"] = {k: float(np.mean(v)) for k, (_, v) in sorted(d.nis.items())}
    if d.rejected:
        out["rejected"] = {k: int(v[-1]) for k, (_, v) in sorted(d.rejected.items()) if v and v[-1]}
    if d.est_healthy:
        out["estimator_unhealthy_fraction"] = float(1.0 - np.mean(d.est_healthy))
    if d.has_mavlink:
        out["mavlink_frames"] = dict(d.mav_frames)
        rx = sum(v for k, v in d.mav_frames.items() if k.endswith("/in"))
        n_lost = d.mav_lost[-1] if d.mav_lost else 0
        out["mavlink_lost"] = int(n_lost)
        out["mavlink_loss_pct"] = float(100.0 * n_lost / (rx + n_lost)) if rx + n_lost else 0.0
    kinds: dict[str, int] = {}
    for ev in d.events:
        k = str(ev.get("type") or ev.get("kind") or "event")
        kinds[k] = kinds.get(k, 0) + 1
    if kinds:
        out["events"] = kinds
    return out


# ------------------------------------------------------------------ panels
def _panel_height(d: RunData, ax) -> bool:
    drawn = False
    if d.truth_t:
        ax.plot(d.truth_t, -_arr(d.truth_x, 12)[:, 2], label="truth", lw=1.2)
        drawn = True
    if d.est_t:
        ax.plot(d.est_t, -_arr(d.est_pd), label="estimate", lw=1.0)
        drawn = True
    if d.sp_t:
        ax.plot(d.sp_t, -_arr(d.sp, 4)[:, 0], "--", label="setpoint", lw=1.0)
        drawn = True
    ax.set_ylabel("height [m]")
    ax.set_title("height: truth vs estimate vs setpoint")
    return drawn


def _panel_attitude(d: RunData, axes) -> bool:
    names = ("roll", "pitch", "yaw")
    drawn = False
    x = _arr(d.truth_x, 12) if d.truth_t else None
    e = _arr(d.est_euler, 3) if d.est_t else None
    sp = _arr(d.sp, 4) if d.sp_t else None
    for i, ax in enumerate(axes):
        if x is not None:
            ax.plot(d.truth_t, x[:, 6 + i] * RAD2DEG, label="truth", lw=1.2)
            drawn = True
        if e is not None:
            ax.plot(d.est_t, e[:, i] * RAD2DEG, label="estimate", lw=1.0)
            drawn = True
        if sp is not None:
            ax.plot(d.sp_t, sp[:, 1 + i] * RAD2DEG, "--", label="setpoint", lw=1.0)
        for src, (ts, es) in d.ref.items():
            ax.plot(ts, _arr(es, 3)[:, i] * RAD2DEG, ":", label=f"{src} (vehicle)", lw=1.0)
            drawn = True
        ax.set_ylabel(f"{names[i]} [deg]")
    axes[0].set_title("attitude: truth vs estimate vs setpoint")
    return drawn


def _panel_motors(d: RunData, axes) -> bool:
    drawn = False
    if d.cmd_t:
        c = np.array([r if isinstance(r, list) else [] for r in d.cmd_us], dtype=object)
        n = max((len(r) for r in c), default=0)
        cm = _arr(list(d.cmd_us), n) if n else None
        if cm is not None:
            for i in range(n):
                axes[0].plot(d.cmd_t, cm[:, i], lw=0.8, label=f"motor {i + 1}")
            drawn = True
    axes[0].set_ylabel("ESC command [µs]")
    axes[0].set_title("motors")
    if d.thr_t:
        n = max((len(r) for r in d.thr_n if isinstance(r, list)), default=0)
        th = _arr(d.thr_n, n)
        for i in range(n):
            axes[1].plot(d.thr_t, th[:, i], lw=0.8, label=f"rotor {i + 1}")
        drawn = True
    axes[1].set_ylabel("thrust [N]")
    return drawn


def _panel_estimator(d: RunData, axes) -> bool:
    drawn = False
    for k, (ts, vs) in sorted(d.nis.items()):
        axes[0].semilogy(ts, np.maximum(vs, 1e-6), ".", ms=2, label=k)
        drawn = True
    axes[0].set_ylabel("NIS")
    axes[0].set_title("estimator health: NIS per sensor, rejected samples")
    for k, (ts, vs) in sorted(d.rejected.items()):
        if vs and vs[-1] > 0:
            axes[1].step(ts, vs, where="post", label=k)
            drawn = True
    axes[1].set_ylabel("rejected (cumulative)")
    return drawn


def _panel_link(d: RunData, axes) -> bool:
    if not d.has_mavlink:
        return False
    top = sorted(d.mav_type_t.items(), key=lambda kv: -len(kv[1]))[:8]
    for name, ts in top:
        ts = np.asarray(ts)
        if len(ts) < 2:
            continue
        edges = np.arange(math.floor(ts[0]), math.ceil(ts[-1]) + 1.0, 1.0)
        if len(edges) < 2:
            continue
        h, _ = np.histogram(ts, edges)
        axes[0].step(edges[:-1], h, where="post", label=name, lw=0.9)
    axes[0].set_ylabel("rx rate [msg/s]")
    axes[0].set_title("MAVLink link: receive rate per message, frames lost (sequence gaps)")
    if d.mav_lost_t:
        t0, t1 = d.mav_span
        axes[1].step([t0, *d.mav_lost_t, t1], [0, *d.mav_lost, d.mav_lost[-1]], where="post", color="C3")
        axes[1].set_ylim(bottom=0)
    else:
        axes[1].text(0.5, 0.5, "no frames lost", transform=axes[1].transAxes, ha="center")
    axes[1].set_ylabel("lost frames (cum.)")
    return True


PANELS = (("height", 1, _panel_height), ("attitude", 3, _panel_attitude), ("motors", 2, _panel_motors),
          ("estimator", 2, _panel_estimator), ("link", 2, _panel_link))


def _figure(n_rows: int, title: str | None = None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(n_rows, 1, figsize=(10, 2.3 * n_rows + 0.6), sharex=True, squeeze=False)
    if title:
        fig.suptitle(title)
    return fig, list(axes[:, 0])


def _finish(fig, axes) -> bytes:
    import matplotlib.pyplot as plt

    for ax in axes:
        ax.grid(True, alpha=0.3)
        h, _ = ax.get_legend_handles_labels()
        if h:
            ax.legend(loc="upper right", fontsize=7, ncol=min(4, len(h)))
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout(rect=(0, 0, 1, 0.985) if fig._suptitle is not None else (0, 0, 1, 1))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def panel_pngs(d: RunData) -> list[tuple[str, bytes]]:
    """One PNG per panel that has data: ``[(name, png_bytes), ...]``."""
    out = []
    for name, rows, fn in PANELS:
        fig, axes = _figure(rows)
        ok = fn(d, axes[0] if rows == 1 else axes)
        if ok:
            out.append((name, _finish(fig, axes)))
        else:
            import matplotlib.pyplot as plt

            plt.close(fig)
    return out


def combined_png(d: RunData, title: str) -> bytes:
    """Every panel with data stacked in one PNG."""
    use = []
    for name, rows, fn in PANELS:
        if name == "link" and not d.has_mavlink:
            continue
        use.append((name, rows, fn))
    fig, axes = _figure(sum(r for _, r, _ in use), title)
    i = 0
    for _name, rows, fn in use:
        part = axes[i:i + rows]
        fn(d, part[0] if rows == 1 else part)
        i += rows
    return _finish(fig, axes)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v)
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    return str(v)


def render_html(d: RunData, title: str) -> str:
    """One self-contained HTML page: summary table, topic counts, the panels as embedded PNGs."""
    s = summary(d)
    rows = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(_fmt(v))}</td></tr>" for k, v in s.items())
    counts = "\n".join(f"<tr><td>{html.escape(t)}</td><td>{n}</td></tr>" for t, n in sorted(d.counts.items()))
    imgs = "\n".join(f'<h2>{html.escape(n)}</h2><img alt="{html.escape(n)}" '
                     f'src="data:image/png;base64,{base64.b64encode(p).decode()}">' for n, p in panel_pngs(d))
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;margin:1.5em;max-width:1000px}}table{{border-collapse:collapse}}
th,td{{border:1px solid #ccc;padding:2px 8px;text-align:left;font-size:90%}}img{{max-width:100%}}</style></head>
<body><h1>{html.escape(title)}</h1>
<h2>summary</h2><table>{rows}</table>
{imgs}
<h2>topics</h2><table><tr><th>topic</th><th>messages</th></tr>{counts}</table>
</body></html>
"""


def write_report(log: str | Path, out: str | Path) -> dict[str, Any]:
    """Write the report of ``log`` to ``out`` (.html or .png); returns the summary (with ``out``)."""
    out = Path(out)
    d = load_run(log)
    if not d.counts:
        raise ValueError(f"{log}: no messages")
    title = f"quadlink report: {Path(log).name}"
    if out.suffix.lower() == ".png":
        out.write_bytes(combined_png(d, title))
    elif out.suffix.lower() in (".html", ".htm"):
        out.write_text(render_html(d, title))
    else:
        raise ValueError(f"{out}: output must end in .html or .png")
    s = summary(d)
    s["out"] = str(out)
    return s
