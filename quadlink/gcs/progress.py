"""A tiny progress bar on stderr for long jobs (identify, replay, convert, long sims, batch runs).

Drawn only when stderr is a terminal and ``CI`` is unset (``enabled=`` forces it either way); silent
otherwise, so logs and pipes stay clean. Redraws at most ``max_hz`` times a second::

    with Progress(total=n, label="replay") as bar:
        for item in items:
            ...
            bar.update()          # or bar.update(k), bar.set(done)
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator
from typing import Any, TextIO, TypeVar

T = TypeVar("T")


def progress_enabled(stream: Any = None) -> bool:
    """True when ``stream`` (default stderr) is a terminal and not in CI."""
    stream = stream if stream is not None else sys.stderr
    if os.environ.get("CI"):
        return False
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class Progress:
    """``[#####.....]  42/100  42%  3.1 s  ETA 4.2 s  label`` on one line of ``stream``."""

    def __init__(self, total: float | None, label: str = "", *, stream: TextIO | None = None,
                 enabled: bool | None = None, width: int = 30, max_hz: float = 10.0, unit: str = "") -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = progress_enabled(self.stream) if enabled is None else bool(enabled)
        self.total = float(total) if total else None
        self.label, self.width, self.unit = label, width, unit
        self.done = 0.0
        self._t0 = time.monotonic()
        self._min_dt = 1.0 / max_hz
        self._last = -1e9
        self._drawn = False

    def render(self) -> str:
        """The bar's text for the current state (what is drawn)."""
        el = time.monotonic() - self._t0
        if self.total:
            frac = min(1.0, max(0.0, self.done / self.total))
            n = int(round(frac * self.width))
            eta = f"  ETA {el * (1 - frac) / frac:.1f} s" if 0 < frac < 1 else ""
            done = f"{self.done:g}/{self.total:g}{self.unit}"
            return f"[{'#' * n}{'.' * (self.width - n)}] {done} {frac * 100:3.0f}%  {el:.1f} s{eta}  {self.label}"
        return f"{self.done:g}{self.unit}  {el:.1f} s  {self.label}"

    def _draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < self._min_dt:
            return
        self._last = now
        self.stream.write("\r" + self.render() + "\x1b[K")
        self.stream.flush()
        self._drawn = True

    def update(self, n: float = 1.0) -> None:
        self.done += n
        self._draw()

    def set(self, done: float) -> None:
        self.done = float(done)
        self._draw()

    def close(self) -> None:
        if self.enabled and self._drawn:
            self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()
        self.enabled = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def track(items: Iterable[T], total: int | None = None, label: str = "", **kw: Any) -> Iterator[T]:
    """Iterate ``items`` with a bar (``total`` defaults to ``len(items)`` when it has one)."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    with Progress(total, label, **kw) as bar:
        for x in items:
            yield x
            bar.update()


class Busy:
    """An indeterminate bar (spinner + elapsed time) drawn from a daemon thread, for jobs without a
    progress hook (``replay``, ``convert``). Same enabling rule as :class:`Progress`."""

    FRAMES = "|/-\\"

    def __init__(self, label: str, *, stream: TextIO | None = None, enabled: bool | None = None,
                 period_s: float = 0.2) -> None:
        import threading

        self.stream = stream if stream is not None else sys.stderr
        self.enabled = progress_enabled(self.stream) if enabled is None else bool(enabled)
        self.label, self.period_s = label, period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="quadlink-busy", daemon=True)
        self._t0 = time.monotonic()
        self.frames = 0

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            f = self.FRAMES[self.frames % len(self.FRAMES)]
            self.frames += 1
            self.stream.write(f"\r{f} {self.label}  {time.monotonic() - self._t0:.1f} s\x1b[K")
            self.stream.flush()

    def __enter__(self) -> Busy:
        if self.enabled:
            self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.enabled:
            self._stop.set()
            self._thread.join(1.0)
            if self.frames:
                self.stream.write("\r\x1b[K")
                self.stream.flush()
