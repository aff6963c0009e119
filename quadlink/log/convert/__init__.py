"""Import autopilot logs (PX4 .ulg, ArduPilot DataFlash .bin, MAVLink .tlog) as quadlink MCAP.

``read_any(path) -> ImportedLog`` picks the reader by magic bytes / extension; ``convert_log(IN, OUT)``
writes the quadlink MCAP with the SAME sensor topics the live path produces (``/sensors/imu`` as
ImuSample JSON etc.), the autopilot's estimate as ``/reference/<source>/attitude`` and simulator truth
as ``/reference/truth/attitude``; log time = the log's own time since boot. An MCAP output of
``convert run.mcap run.tlog`` is the reverse: ``quadlink.log.tlog.export_tlog``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from quadlink.log.convert.common import REFERENCE_SCHEMA, ImportedLog, LogImportError

ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_HEAD = b"\xa3\x95"


def detect_format(path: str | Path) -> str:
    """"ulog" | "dataflash" | "tlog" | "mcap" from magic bytes, then extension."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            head = fh.read(16)
    except FileNotFoundError:
        raise LogImportError(f"{p}: no such file") from None
    except OSError as exc:
        raise LogImportError(f"{p}: cannot read: {exc.strerror}") from None
    if head.startswith(b"\x89MCAP0"):
        return "mcap"
    if head.startswith(ULOG_MAGIC[:4]):
        return "ulog"
    if head.startswith(DATAFLASH_HEAD):
        return "dataflash"
    ext = p.suffix.lower()
    if ext in (".tlog", ".mavlink"):
        return "tlog"
    if ext in (".bin", ".log") :
        return "dataflash"
    if len(head) >= 9 and head[8] in (0xFE, 0xFD):
        return "tlog"
    raise LogImportError(f"{p}: unknown log format (expected .ulg, DataFlash .bin, .tlog or .mcap)")


def read_any(path: str | Path) -> ImportedLog:
    """Import any supported log (MCAP too: its /sensors/* and /reference/* topics)."""
    fmt = detect_format(path)
    if fmt == "ulog":
        from quadlink.log.convert.ulog import read_ulog
        return read_ulog(path)
    if fmt == "dataflash":
        from quadlink.log.convert.dataflash import read_dataflash
        return read_dataflash(path)
    if fmt == "tlog":
        from quadlink.log.convert.tlog_in import read_tlog
        return read_tlog(path)
    return read_mcap(path)


def read_mcap(path: str | Path) -> ImportedLog:
    """A quadlink MCAP's sensor samples (as dataclasses) and references (truth from /truth/state)."""
    import math

    from quadlink.log.reader import LogError, log_metadata, read_log
    from quadlink.log.replay import sample_from_dict

    log = ImportedLog("mcap", str(path))
    try:
        log.metadata.update(log_metadata(path))
        for topic, t, msg in read_log(path, ["/sensors/*", "/reference/*", "/truth/state", "/estimate/state"]):
            if topic.startswith("/sensors/"):
                s = sample_from_dict(topic, msg)
                if s is not None:
                    log.add(t, topic, s)
            elif topic.startswith("/reference/"):
                log.add(t, topic, msg)
            elif topic == "/truth/state":
                st = msg.get("state") or [math.nan] * 12
                vned = msg.get("vel_ned_m_s") or [math.nan] * 3
                f = [math.nan if v is None else v for v in st]
                log.add(t, "/reference/truth/attitude", {"time_s": t, "roll_rad": f[6], "pitch_rad": f[7],
                                                         "yaw_rad": f[8], "height_m": -f[2],
                                                         "vz_m_s": vned[2] if vned[2] is not None else math.nan,
                                                         "source": "mcap:/truth/state"})
            elif topic == "/estimate/state":
                e = msg.get("euler_rad") or [math.nan] * 3
                pd = msg.get("pd_m")
                vd = msg.get("vd_m_s")
                log.add(t, "/reference/recorded_estimate/attitude", {
                    "time_s": t, "roll_rad": e[0], "pitch_rad": e[1], "yaw_rad": e[2],
                    "height_m": -pd if pd is not None else math.nan, "vz_m_s": vd if vd is not None else math.nan,
                    "source": "mcap:/estimate/state"})
    except LogError as exc:
        raise LogImportError(str(exc)) from None
    log.sort()
    log.check_sensors()
    return log


@dataclass
class ConvertReport:
    out: str
    source: str
    counts: dict[str, int]
    warnings: list[str]
    metadata: dict


def write_imported(log: ImportedLog, out: str | Path, *, command_line: list[str] | None = None) -> ConvertReport:
    """Write an ImportedLog as quadlink MCAP."""
    from quadlink.log.writer import McapLogger

    meta = {"imported_from": log.path, "source_format": log.source, "warnings": log.warnings, **log.metadata}
    if command_line is not None:
        meta["command_line"] = command_line
    src = Path(log.path)
    atts = {f"import_report_{src.stem}.json": json.dumps({"warnings": log.warnings, "counts": log.counts(),
                                                          "metadata": log.metadata}, default=str).encode()}
    with McapLogger(out, metadata=meta, attachments=atts, tf=False, fsync=False) as lg:
        raw = log.raw_mavlink
        ri = 0
        for t, topic, s in log.items:
            while ri < len(raw) and raw[ri][0] <= t:
                lg.log_mavlink("tlog", "in", raw[ri][0], raw[ri][1])
                ri += 1
            if topic.startswith("/reference/"):
                lg.log_json(topic, s, t, schema_name="quadlink.ReferenceAttitude", schema=REFERENCE_SCHEMA)
            else:
                lg.log_sample(topic, s, t)
        for t, fr in raw[ri:]:
            lg.log_mavlink("tlog", "in", t, fr)
        for w in log.warnings:
            lg.log_text(w, level=3, name="quadlink.convert", time_s=log.items[0][0] if log.items else 0.0)
    counts = log.counts()
    if raw:
        counts["/mavlink/tlog/in"] = len(raw)
    return ConvertReport(str(out), log.source, counts, list(log.warnings), dict(log.metadata))


def convert_log(inp: str | Path, out: str | Path, *, command_line: list[str] | None = None) -> ConvertReport:
    """Convert IN (.ulg/.bin/.tlog) to quadlink MCAP OUT."""
    if Path(inp).resolve() == Path(out).resolve():
        raise LogImportError("input and output are the same file")
    log = read_any(inp)
    if log.source == "mcap":
        raise LogImportError("input is already MCAP (to export MAVLink, give an output ending in .tlog)")
    return write_imported(log, out, command_line=command_line)


__all__ = ["ConvertReport", "ImportedLog", "LogImportError", "convert_log", "detect_format", "read_any",
           "read_mcap", "write_imported"]
