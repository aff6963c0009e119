"""``quadlink params CONN get NAME | set NAME VALUE | dump FILE | load FILE`` over the MAVLink parameter protocol.

Integer parameters are decoded bytewise for PX4 vehicles (HEARTBEAT autopilot = PX4) and as a C cast
otherwise (ArduPilot). Dump files are text, one ``NAME VALUE TYPE`` per line (``#`` comments).
Exit codes: 0 ok, 1 no answer / verification failed, 2 bad usage.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("params", help="get/set/dump/load vehicle parameters (MAVLink parameter protocol)")
    p.add_argument("connect", help="connection, e.g. udpout:127.0.0.1:14540")
    p.add_argument("action", choices=("get", "set", "dump", "load"))
    p.add_argument("args", nargs="*", help="NAME | NAME VALUE | FILE")
    p.add_argument("--baud", type=int, default=None, help="serial baud rate")
    p.add_argument("--target-system", type=int, default=None, help="vehicle sysid (default: the first seen)")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for answers")
    p.add_argument("--sysid", type=int, default=255, help="our MAVLink system id")
    p.add_argument("--signing-key", default=None, help="key file, hex or passphrase (else $QUADLINK_SIGNING_KEY)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=run)


class ParamClient:
    """Minimal parameter-protocol client on a :class:`quadlink.link.Link`."""

    def __init__(self, link, target_system: int, target_component: int = 1, bytewise: bool = True):
        self.link, self.ts, self.tc, self.bytewise = link, target_system, target_component, bytewise
        self.types: dict[str, int] = {}

    def _values(self, timeout_s: float, want: str | None = None, count: bool = False) -> dict[str, tuple]:
        from quadlink.link.params import decode_param_value, param_id_str

        got: dict[str, tuple] = {}
        total = None
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for m in self.link.recv(0.05):
                if m.get_type() != "PARAM_VALUE" or m.get_srcSystem() != self.ts:
                    continue
                name = param_id_str(m.param_id)
                got[name] = (decode_param_value(m.param_value, m.param_type, bytewise=self.bytewise), m.param_type)
                self.types[name] = m.param_type
                total = m.param_count
                if want is not None and name == want:
                    return got
                end = max(end, time.monotonic() + 0.5) if count else end
            if count and total is not None and len(got) >= total:
                return got
        return got

    def get(self, name: str, timeout_s: float = 3.0):
        self.link.send(self.link.mav.param_request_read_encode(self.ts, self.tc, name.encode(), -1))
        got = self._values(timeout_s, want=name)
        return got.get(name)

    def dump(self, timeout_s: float = 3.0) -> dict[str, tuple]:
        self.link.send(self.link.mav.param_request_list_encode(self.ts, self.tc))
        return self._values(timeout_s, count=True)

    def set(self, name: str, value: float, param_type: int | None = None, timeout_s: float = 3.0):
        from quadlink.link.params import encode_param_value

        if param_type is None:
            cur = self.types.get(name) or (self.get(name, timeout_s) or (None, None))[1]
            if cur is None:
                return None
            param_type = cur
        wire = encode_param_value(value, param_type, bytewise=self.bytewise)
        self.link.send(self.link.mav.param_set_encode(self.ts, self.tc, name.encode(), wire, param_type))
        return self._values(timeout_s, want=name).get(name)


def _wait_vehicle(link, target: int | None, timeout_s: float):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        link.heartbeat_tick()
        link.recv(0.05)
        if target is not None and target in link.vehicles:
            return link.vehicles[target]
        if target is None and link.vehicles:
            return next(iter(link.vehicles.values()))
    return None


def run(args: argparse.Namespace) -> int:
    from quadlink.cli.main import UsageError
    from quadlink.cli.vehicle import open_links
    from quadlink.link import mavlink as M
    from quadlink.link.params import TYPE_NAMES

    need = {"get": 1, "set": 2, "dump": 1, "load": 1}[args.action]
    if len(args.args) != need:
        raise UsageError(f"params {args.action} takes {need} argument(s), got {len(args.args)}")
    value = None
    if args.action == "set":
        try:
            value = float(args.args[1])
        except ValueError:
            raise UsageError(f"value '{args.args[1]}' is not a number") from None
    entries = []
    if args.action == "load":
        path = Path(args.args[0])
        if not path.is_file():
            raise UsageError(f"no such file: {path}")
        for n, line in enumerate(path.read_text().splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            parts = line.replace(",", " ").split()
            try:
                entries.append((parts[0], float(parts[1])))
            except (IndexError, ValueError):
                raise UsageError(f"{path}:{n}: expected NAME VALUE [TYPE]") from None
    (link,) = open_links([args.connect], args, args.sysid, 190)
    try:
        v = _wait_vehicle(link, args.target_system, args.timeout)
        if v is None:
            print("no vehicle answered")
            return 1
        client = ParamClient(link, v.sysid, v.compid, bytewise=v.autopilot == M.MAV_AUTOPILOT_PX4)
        out: dict = {"target_system": v.sysid}
        ok = True
        if args.action == "get":
            r = client.get(args.args[0], args.timeout)
            ok = r is not None
            out["params"] = {args.args[0]: r[0]} if ok else {}
        elif args.action == "set":
            r = client.set(args.args[0], value, timeout_s=args.timeout)
            ok = r is not None and abs(float(r[0]) - value) <= 1e-6 * max(1.0, abs(value))
            out["params"] = {args.args[0]: r[0]} if r is not None else {}
        elif args.action == "dump":
            got = client.dump(args.timeout)
            ok = bool(got)
            lines = [f"{k} {val} {TYPE_NAMES.get(t, t)}" for k, (val, t) in sorted(got.items())]
            Path(args.args[0]).write_text("# quadlink params dump\n" + "\n".join(lines) + "\n")
            out["params"] = {k: val for k, (val, _) in got.items()}
            out["file"] = args.args[0]
        else:
            client.dump(args.timeout)
            done = {}
            for name, val in entries:
                r = client.set(name, val, timeout_s=args.timeout)
                done[name] = r[0] if r is not None else None
                ok = ok and r is not None and abs(float(r[0]) - val) <= 1e-6 * max(1.0, abs(val))
            out["params"] = done
        out["ok"] = ok
    finally:
        link.close()
    if args.json:
        print(json.dumps(out))
    else:
        for k, val in out.get("params", {}).items():
            print(f"{k:16s} {val}")
        if not ok:
            print("failed: no (matching) answer")
    return 0 if ok else 1
