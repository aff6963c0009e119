"""Bad-input generator for robustness tests of anything listening on a MAVLink link.

``fuzz_datagrams(mav, n, valid, seed)`` mixes valid frames (from ``valid(i) -> message``), frames with a
flipped bit, truncated frames, random bytes, frames of unknown message ids, and several frames in one
datagram. ``reference_count`` parses datagrams one by one with a fresh pymavlink parser: the number of
known, CRC-valid messages a correct receiver must deliver.
"""

from __future__ import annotations

import random
import struct
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

KINDS = ("valid", "bitflip", "truncated", "random", "unknown_id", "multi")
WEIGHTS = (45, 15, 10, 15, 5, 10)


def _pack(mav, msg) -> bytes:
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return bytes(buf)


def unknown_id_frame(mav, msgid: int = 0x7FFF00) -> bytes:
    """A well-formed MAVLink 2 frame of a message id no dialect defines."""
    buf = bytearray(_pack(mav, mav.heartbeat_encode(6, 8, 0, 0, 4)))
    buf[7:10] = struct.pack("<I", msgid)[:3]
    return bytes(buf)


def fuzz_datagrams(mav, n: int, valid: Callable[[int], object], seed: int = 0) -> list[tuple[str, bytes]]:
    """``n`` datagrams as (kind, bytes); valid ones come from ``valid(i)``."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        kind = rng.choices(KINDS, WEIGHTS)[0]
        if kind == "valid":
            data = _pack(mav, valid(i))
        elif kind == "bitflip":
            b = bytearray(_pack(mav, valid(i)))
            bit = rng.randrange(len(b) * 8)
            b[bit // 8] ^= 1 << (bit % 8)
            data = bytes(b)
        elif kind == "truncated":
            b = _pack(mav, valid(i))
            data = b[: rng.randrange(1, len(b))]
        elif kind == "random":
            data = rng.randbytes(rng.randrange(1, 300))
        elif kind == "unknown_id":
            data = unknown_id_frame(mav)
        else:
            data = b"".join(_pack(mav, valid(i)) for _ in range(3))
        out.append((kind, data))
    return out


def reference_count(datagrams: list[bytes]) -> dict[str, int]:
    """Known valid messages per type when each datagram is parsed on its own (robust pymavlink parser).
    Tests may pass only the damaged datagrams and count the intact ones themselves."""
    counts: dict[str, int] = {}
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    for d in datagrams:
        p.buf, p.buf_index, p.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2
        for m in p.parse_buffer(d) or []:
            t = m.get_type()
            if t != "BAD_DATA" and not t.startswith("UNKNOWN_"):
                counts[t] = counts.get(t, 0) + 1
    return counts
