"""Terminal views of a :class:`quadlink.gcs.model.GcsModel`: full-screen curses, or quiet lines.

Both have ``poll() -> bool`` (draw if due, read keys; True once the user asked to stop) and
``close()``; the owner's loop calls ``poll`` as often as it likes (drawing is rate limited), so there is
no thread unless the owner wants one (:meth:`CursesView.run_in_thread` for loops without a callback).
Confirmed actions ("arm", "disarm") are handed to ``on_action(action)``.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from typing import TextIO

from quadlink.gcs.model import GcsModel

ActionHook = Callable[[str], None]


class LineView:
    """Non-terminal output: ``model.summary_line()`` every ``period_s`` (None = silent); no keys."""

    is_tui = False

    def __init__(self, model: GcsModel, period_s: float | None = 1.0, stream: TextIO | None = None) -> None:
        self.model, self.period_s = model, period_s
        self.stream = stream if stream is not None else sys.stdout
        self._next = time.monotonic() + (period_s or 0.0)

    def poll(self) -> bool:
        if self.period_s is not None and time.monotonic() >= self._next:
            self._next = time.monotonic() + self.period_s
            self.model.refresh()
            print(self.model.summary_line(), file=self.stream, flush=True)
        return False

    def close(self) -> None:
        pass


class CursesView:
    """Full-screen view drawn with curses (stdlib) at ``refresh_hz``; keys per :meth:`GcsModel.key`."""

    is_tui = True

    def __init__(self, model: GcsModel, on_action: ActionHook | None = None, refresh_hz: float = 10.0) -> None:
        import curses

        self._curses = curses
        self.model, self.on_action = model, on_action
        self.period_s = 1.0 / refresh_hz
        self._next = 0.0
        self._closed = False
        self.scr = curses.initscr()
        try:
            curses.noecho()
            curses.cbreak()
            self.scr.nodelay(True)
            self.scr.keypad(True)
            try:
                curses.curs_set(0)
            except curses.error:
                pass
        except Exception:
            self.close()
            raise

    def _draw(self) -> None:
        curses = self._curses
        self.model.refresh()
        try:
            lines = self.model.lines()
        except RuntimeError:  # a dict changed size under us (model fed from another thread): next frame
            return
        h, w = self.scr.getmaxyx()
        self.scr.erase()
        for i, line in enumerate(lines[: max(0, h - 1)]):
            try:
                self.scr.addnstr(i, 0, line, max(1, w - 1), curses.A_BOLD if i == 0 else 0)
            except curses.error:
                pass
        self.scr.refresh()

    def _keys(self) -> bool:
        while True:
            try:
                ch = self.scr.getch()
            except self._curses.error:
                return False
            if ch == -1:
                return False
            if not 0 <= ch < 256:
                continue
            action = self.model.key(chr(ch))
            if action == "quit":
                return True
            if action is not None and self.on_action is not None:
                try:
                    self.on_action(action)
                except Exception as exc:  # noqa: BLE001 - an action failing must not kill the run
                    self.model.note(f"{action} failed: {exc}")
            self._next = 0.0  # redraw now (confirmation prompt)

    def poll(self) -> bool:
        if self._closed:
            return self.model.quit
        quit_ = self._keys()
        if time.monotonic() >= self._next:
            self._next = time.monotonic() + self.period_s
            self._draw()
        return quit_ or self.model.quit

    def run_in_thread(self, stop: threading.Event) -> threading.Thread:
        """Poll from a daemon thread until ``stop`` is set; 'q' sets ``stop``."""

        def loop() -> None:
            while not stop.is_set():
                if self.poll():
                    stop.set()
                time.sleep(0.02)

        self._stop = stop
        th = self._thread = threading.Thread(target=loop, name="quadlink-tui", daemon=True)
        th.start()
        return th

    def close(self) -> None:
        if self._closed:
            return
        th = getattr(self, "_thread", None)
        if th is not None:
            self._stop.set()
            th.join(1.0)
        self._closed = True
        curses = self._curses
        try:
            self.scr.keypad(False)
            curses.nocbreak()
            curses.echo()
        except curses.error:
            pass
        finally:
            curses.endwin()
