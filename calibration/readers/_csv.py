"""Shared CSV helpers: comment/blank-line splitting and numeric columns with empty cells as NaN."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


def read_lines(path: str | Path) -> list[str]:
    """The file's lines (UTF-8, byte-order mark removed)."""
    from calibration.readers import RecordError

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise RecordError(f"{p}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        text = p.read_text(encoding="latin-1")
    if not text.strip():
        raise RecordError(f"{p.name}: empty file")
    return text.splitlines()


def numeric_column(rows: list[list[str]], idx: int, column: str, source: str, first_row: int) -> np.ndarray:
    """Column ``idx`` as floats; empty/missing cells -> NaN; other text -> RecordError naming column and row."""
    from calibration.readers import RecordError

    out = np.full(len(rows), np.nan)
    for i, r in enumerate(rows):
        if idx >= len(r):
            continue
        s = r[idx].strip()
        if not s:
            continue
        try:
            out[i] = float(s)
        except ValueError:
            raise RecordError(
                f"{Path(source).name}: column '{column}', line {first_row + i}: not a number: {s[:30]!r}"
            ) from None
    return out


def parse_rows(lines: list[str]) -> list[list[str]]:
    return list(csv.reader(lines))
