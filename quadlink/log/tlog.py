"""Export the raw MAVLink channels of a quadlink MCAP to a classic .tlog.

A .tlog is what MAVProxy, QGroundControl and MAVExplorer read: for each frame, an 8-byte big-endian
UNIX time [µs] followed by the frame's bytes as on the wire. UNIX time = the MCAP's ``start_unix_s``
metadata (the wall time at log time 0) + the frame's log time; a log without it (imports) starts at
``start_unix_s`` given here or 0.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from quadlink.log.reader import LogError, McapScanner

_TS = struct.Struct(">Q")


@dataclass
class TlogReport:
    out: str
    frames: int
    topics: list[str]
    start_unix_s: float


def export_tlog(mcap_path: str | Path, out: str | Path, *, link: str | None = None,
                directions: tuple[str, ...] = ("in", "out"), start_unix_s: float | None = None) -> TlogReport:
    """Write every raw frame of ``/mavlink/<link>/<direction>`` (all links by default) in log order."""
    sc = McapScanner(mcap_path)
    frames: list[tuple[int, bytes]] = []
    topics: set[str] = set()
    for cid, t, data in sc.messages():
        ch = sc.contents.channels.get(cid)
        if ch is None or ch.message_encoding != "mavlink":
            continue
        parts = ch.topic.strip("/").split("/")
        if len(parts) != 3 or parts[0] != "mavlink" or parts[2] not in directions:
            continue
        if link is not None and parts[1] != link:
            continue
        topics.add(ch.topic)
        frames.append((t, data))
    if not frames:
        raise LogError(f"{mcap_path}: no raw MAVLink channels (/mavlink/<link>/in|out) to export")
    if start_unix_s is None:
        try:
            start_unix_s = float(sc.contents.metadata.get("quadlink", {}).get("start_unix_s", 0.0))
        except ValueError:
            start_unix_s = 0.0
    base_us = int(round(start_unix_s * 1e6))
    frames.sort(key=lambda f: f[0])
    with open(out, "wb") as fh:
        for t, data in frames:
            fh.write(_TS.pack(base_us + t // 1000))
            fh.write(data)
    return TlogReport(str(out), len(frames), sorted(topics), start_unix_s)
