"""The MCAP log of a MAVLink run (``quadlink vehicle``, ``offboard``, ``hil``): every frame of every link.

``add_log_args`` gives a command ``--log PATH`` / ``--no-log``; ``open_run_logger`` opens the log
(default ``runs/<command>-<time>.mcap``) with a ``quadlink`` metadata record (command, command line,
versions, airframe) and the airframe TOML as an attachment, and hooks every link so that each raw
frame (as received, with its receive time, per direction) and its decoded message are logged; link
events (disconnect, reconnect, peer change) go to ``/events``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any


def add_log_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--log", metavar="MCAP", help="write the MCAP log here (default runs/<command>-<time>.mcap)")
    p.add_argument("--no-log", action="store_true", help="do not write an MCAP log")


def default_log_path(command: str) -> str:
    os.makedirs("runs", exist_ok=True)
    return os.path.join("runs", f"{command}-{time.strftime('%Y%m%d-%H%M%S')}.mcap")


def attach_link(logger: Any, link: Any, name: str | None = None) -> None:
    """Log every frame of ``link`` (both directions) and its connection events."""
    lname = name or getattr(link, "name", None) or "link"
    lname = "".join(c if c.isalnum() or c in "-_" else "_" for c in lname)

    def frame(direction: str, t_s: float, raw: bytes, msg: Any) -> None:
        logger.log_mavlink(lname, direction, t_s, raw, msg)

    def event(ev: str, detail: str) -> None:
        logger.log_event({"time_s": time.monotonic(), "type": f"link_{ev}", "link": lname, "detail": str(detail)})

    link.on_frame(frame)
    if hasattr(link, "on_event"):
        link.on_event(event)


def open_run_logger(args: argparse.Namespace, command: str, *, links: list[Any] = (),
                    airframe: Any | None = None) -> Any | None:
    """The run's ``McapLogger`` (None with ``--no-log``), hooked to ``links``; a bad path is a UsageError."""
    from quadlink.cli.main import UsageError
    from quadlink.log.writer import McapLogger

    if getattr(args, "no_log", False):
        return None
    path = getattr(args, "log", None) or default_log_path(command)
    meta: dict[str, Any] = {"command": command, "command_line": sys.argv, "start_unix_s": time.time()}
    attachments: dict[str, bytes] = {}
    if airframe is not None:
        meta["airframe"] = airframe.name
        src = Path(str(getattr(airframe, "source", "")))
        if src.is_file():
            attachments["airframe.toml"] = src.read_bytes()
    try:
        logger = McapLogger(path, metadata=meta, attachments=attachments or None)
    except OSError as exc:
        raise UsageError(f"cannot write the log {path}: {exc}") from None
    for i, ln in enumerate(links):
        attach_link(logger, ln, getattr(ln, "name", None) or f"link{i}")
    return logger
