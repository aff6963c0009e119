"""PX4 flight-mode encoding in HEARTBEAT.custom_mode (px4_custom_mode.h): a 32-bit union
{uint16 reserved; uint8 main_mode; uint8 sub_mode}, so main mode in bits 16-23, sub mode in 24-31."""

from __future__ import annotations

MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
              8: "RATTITUDE"}
MAIN_MANUAL = 1
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7


def custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return ((main_mode & 0xFF) << 16) | ((sub_mode & 0xFF) << 24)


def main_mode_of(custom: int) -> int:
    return (int(custom) >> 16) & 0xFF


def mode_name(custom: int) -> str:
    return MAIN_MODES.get(main_mode_of(custom), f"MODE_{main_mode_of(custom)}")


def is_offboard(custom: int) -> bool:
    return main_mode_of(custom) == MAIN_OFFBOARD
