"""Will a message stream fit on a serial line? 8N1 framing costs 10 bits per byte."""

from __future__ import annotations

BITS_PER_BYTE_8N1 = 10
MAVLINK2_OVERHEAD = 12  # header 10 + CRC 2 (signature +13 when signing)
HIL_SENSOR_FRAME_BYTES = 65 + MAVLINK2_OVERHEAD  # 77: full HIL_SENSOR payload (id 107)


class LineRateError(ValueError):
    """The requested stream exceeds what the serial line can carry."""


def max_rate_hz(baud: int, msg_len_bytes: int) -> float:
    """Frames per second a line of ``baud`` carries for frames of ``msg_len_bytes`` (8N1)."""
    return baud / (BITS_PER_BYTE_8N1 * msg_len_bytes)


def check_line_rate(baud: int, msg_len_bytes: int, rate_hz: float, *, raise_error: bool = True) -> str | None:
    """None if ``rate_hz`` frames/s of ``msg_len_bytes`` fit in ``baud``; else the reason (or raise).

    e.g. a 77-byte HIL_SENSOR frame: at most 1197/s at 921600 baud, 149/s at 115200.
    """
    if baud <= 0 or msg_len_bytes <= 0 or rate_hz < 0:
        raise ValueError(f"check_line_rate: baud ({baud}) and msg_len_bytes ({msg_len_bytes}) must be > 0, "
                         f"rate_hz ({rate_hz}) >= 0")
    cap = max_rate_hz(baud, msg_len_bytes)
    if rate_hz <= cap:
        return None
    reason = (f"{rate_hz:g} Hz of {msg_len_bytes}-byte frames needs "
              f"{rate_hz * msg_len_bytes * BITS_PER_BYTE_8N1:.0f} bit/s but {baud} baud carries at most "
              f"{int(cap)} frames/s ({100 * rate_hz / cap:.0f} % of the line)")
    if raise_error:
        raise LineRateError(reason)
    return reason
