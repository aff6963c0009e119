"""``quadlink status CONN``: vehicles seen, mode, armed, link statistics, attitude, motors, failsafe.

On a terminal: the full-screen live view (``quadlink.gcs.tui``) until 'q'; 'a' then 'y' arms, 'd' then
'y' disarms the vehicle (COMMAND_LONG COMPONENT_ARM_DISARM). Not on a terminal, in CI or with
``--no-tui``: one line per second for ``--duration`` seconds (default 5). ``--json`` prints one JSON
object at the end. Exit 0 when a vehicle was seen, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

DEFAULT_LINE_DURATION_S = 5.0


def add_parser(sub: argparse._SubParsersAction) -> None:
    from quadlink.gcs.live import add_live_args

    p = sub.add_parser("status", help="live view of the vehicles on a MAVLink connection: mode, armed, link, attitude")
    p.add_argument("connect", help="connection, e.g. udpin:0.0.0.0:14550")
    p.add_argument("--baud", type=int, default=None, help="serial baud rate")
    p.add_argument("--duration", type=float, default=None,
                   help=f"listen this long [s] (0 = until Ctrl-C/'q'; default {DEFAULT_LINE_DURATION_S:g} s for "
                        "line output, until 'q' in the TUI)")
    p.add_argument("--sysid", type=int, default=255, help="our MAVLink system id")
    p.add_argument("--signing-key", default=None, help="key file, hex or passphrase (else $QUADLINK_SIGNING_KEY)")
    p.add_argument("--request-streams", action="store_true",
                   help="ask the vehicle for SERVO_OUTPUT_RAW and DISTANCE_SENSOR at 5 Hz (motors, height)")
    add_live_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=run)


def _request_streams(link, model) -> None:
    from pymavlink.dialects.v20 import common as M

    for v in model.vehicles.values():
        for msgid in (M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, M.MAVLINK_MSG_ID_DISTANCE_SENSOR):
            link.send(link.mav.command_long_encode(v.sysid, v.compid, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                   msgid, 200_000, 0, 0, 0, 0, 0))


def run(args: argparse.Namespace) -> int:
    from quadlink.cli.vehicle import open_links
    from quadlink.gcs.live import attach_live_view
    from quadlink.gcs.model import GcsModel, send_arm

    (link,) = open_links([args.connect], args, args.sysid, 190)
    model = GcsModel(title=f"quadlink status {link.name}")
    model.add_link(link)

    def on_action(action: str) -> None:
        v = model.vehicle()
        if v is None:
            model.note(f"{action}: no vehicle")
            return
        send_arm(link, v.sysid, action == "arm", v.compid)
        model.note(f"{action} command sent to {v.sysid}")

    out = sys.stderr if args.json else sys.stdout
    view = attach_live_view(args, model, on_action=on_action, line_period_s=1.0, stream=out)
    duration = args.duration if args.duration is not None else (0.0 if view.is_tui else DEFAULT_LINE_DURATION_S)
    end = None if duration <= 0 else time.monotonic() + duration
    next_sync = time.monotonic()
    requested: set[int] = set()
    try:
        while end is None or time.monotonic() < end:
            now = time.monotonic()
            link.heartbeat_tick(now)
            link.recv(0.02)
            if now >= next_sync:
                next_sync = now + 1.0
                link.timesync()
            if args.request_streams and set(model.vehicles) - requested:
                _request_streams(link, model)
                requested |= set(model.vehicles)
            if view.poll():
                break
    except KeyboardInterrupt:
        pass
    finally:
        view.close()
        link.close()
    if args.json:
        print(json.dumps(model.as_dict(), default=float))
    else:
        print(model.summary_line())
        if not model.vehicles:
            print("no vehicle seen")
    return 0 if model.vehicles else 1
