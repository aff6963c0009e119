"""Connection strings as MAVProxy/pymavlink users write them, parsed into a :class:`ConnSpec`.

Accepted forms::

    udpin:0.0.0.0:14550      listen for UDP datagrams; replies go to the last peer heard
    udp:0.0.0.0:14550        same as udpin (pymavlink's meaning)
    udpout:HOST:PORT         send UDP datagrams to HOST:PORT (replies come back to our ephemeral port)
    tcp:HOST:PORT            TCP client
    tcpin:HOST:PORT          TCP server, one peer at a time
    /dev/ttyACM0             serial (baud from ``baud=``, default 57600)
    /dev/ttyUSB0,921600      serial with the baud in the string
    serial:/dev/ttyUSB0:921600
"""

from __future__ import annotations

from dataclasses import dataclass

#: Standard MAVLink ports.
PORT_GCS = 14550
PORT_OFFBOARD = 14540
PORT_PX4_SIM = 4560
PORT_ARDUPILOT_JSON = 9002

DEFAULT_SERIAL_BAUD = 57600
KIND_ALIASES = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpin": "tcpin"}
KINDS = ("udpin", "udpout", "tcp", "tcpin", "serial")


@dataclass(frozen=True)
class ConnSpec:
    """A parsed connection: ``kind`` in KINDS; host/port for sockets, device/baud for serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def is_datagram(self) -> bool:
        return self.kind in ("udpin", "udpout")

    def to_string(self) -> str:
        """The canonical connection string (parses back to an equal ConnSpec)."""
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.kind}:{host}:{self.port}"


def _port(text: str, conn: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise ValueError(f"connection '{conn}': port '{text}' is not a number") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"connection '{conn}': port {port} out of range 0..65535")
    return port


def _baud(text: str | int, conn: str) -> int:
    try:
        baud = int(text)
    except ValueError:
        raise ValueError(f"connection '{conn}': baud '{text}' is not a number") from None
    if baud <= 0:
        raise ValueError(f"connection '{conn}': baud must be > 0, got {baud}")
    return baud


def parse_connection(conn: str, baud: int | None = None) -> ConnSpec:
    """Parse a connection string; raises ValueError naming what is wrong."""
    if not isinstance(conn, str) or not conn.strip():
        raise ValueError("connection string is empty")
    conn = conn.strip()
    head, sep, rest = conn.partition(":")
    kind = head.lower()
    if sep and kind in KIND_ALIASES:
        kind = KIND_ALIASES[kind]
        if rest.startswith("["):  # [ipv6]:port
            host, close, tail = rest[1:].partition("]")
            if not close or not tail.startswith(":"):
                raise ValueError(f"connection '{conn}': expected [IPV6]:PORT after '{head}:'")
            port_text = tail[1:]
        else:
            host, sep2, port_text = rest.rpartition(":")
            if not sep2:
                raise ValueError(f"connection '{conn}': expected {head}:HOST:PORT")
        if not host:
            if kind in ("udpout", "tcp"):
                raise ValueError(f"connection '{conn}': {head} needs a host to connect to")
            host = "0.0.0.0"
        if kind in ("udpout", "tcp") and _port(port_text, conn) == 0:
            raise ValueError(f"connection '{conn}': cannot connect to port 0")
        return ConnSpec(kind=kind, host=host, port=_port(port_text, conn))
    if kind == "serial" and sep:
        device, sep2, b = rest.rpartition(":")
        if not sep2 or not device:
            device, b = rest, str(baud or DEFAULT_SERIAL_BAUD)
        return ConnSpec(kind="serial", device=device, baud=_baud(b, conn))
    if conn.startswith("/") or conn.upper().startswith("COM"):
        device, sep2, b = conn.partition(",")
        if sep2:
            return ConnSpec(kind="serial", device=device, baud=_baud(b, conn))
        return ConnSpec(kind="serial", device=device, baud=_baud(baud or DEFAULT_SERIAL_BAUD, conn))
    raise ValueError(
        f"connection '{conn}': unknown form; use udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT, "
        "tcp:HOST:PORT, tcpin:HOST:PORT, or a serial device such as /dev/ttyACM0[,BAUD]"
    )
