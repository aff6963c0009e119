"""``attach_live_view(args, model)``: the live view of a running command, TUI on a terminal, lines otherwise.

The CLI modules add ``--tui/--no-tui`` with :func:`add_live_args` and call ``attach_live_view``; the
TUI is chosen with ``--tui``, or by default when stdout is a terminal, ``--json`` is off and the
``CI`` environment variable is not set. ``--no-tui`` (and non-terminals) give quiet line output.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from typing import Any

from quadlink.gcs.model import GcsModel
from quadlink.gcs.tui import ActionHook, CursesView, LineView


def add_live_args(p: argparse.ArgumentParser) -> None:
    """``--tui/--no-tui`` (default: TUI when stdout is a terminal and not in CI)."""
    p.add_argument("--tui", action=argparse.BooleanOptionalAction, default=None,
                   help="full-screen live view (default: on when stdout is a terminal, off in CI/pipes)")


def want_tui(args: Any) -> bool:
    """The view choice for parsed ``args`` (see module doc)."""
    choice = getattr(args, "tui", None)
    if getattr(args, "no_tui", False):
        return False
    if choice is not None:
        return bool(choice)
    if getattr(args, "json", False) or os.environ.get("CI"):
        return False
    try:
        return sys.stdout.isatty() and sys.stdin.isatty()
    except (AttributeError, ValueError):
        return False


def attach_live_view(args: Any, model: GcsModel, *, on_action: ActionHook | None = None,
                     line_period_s: float | None = None, stream: Any = None) -> CursesView | LineView:
    """The view for ``model``: a :class:`CursesView` when :func:`want_tui`, else a :class:`LineView`
    printing ``model.summary_line()`` every ``line_period_s`` (None: silent, the command prints its own
    lines). ``on_action`` receives confirmed "arm"/"disarm" (and makes the keys available)."""
    if on_action is not None:
        model.can_arm = True
    if want_tui(args):
        try:
            return CursesView(model, on_action=on_action)
        except Exception as exc:  # noqa: BLE001 - e.g. TERM unknown: fall back to lines
            print(f"quadlink: no terminal view ({exc}); line output", file=sys.stderr)
    return LineView(model, period_s=line_period_s, stream=stream)


def event_printer(view: CursesView | LineView, model: GcsModel, stream: Any) -> Callable[[float, str, str], None]:
    """An ``on_event(t, name, detail)`` hook: into the model's message list under the TUI, else a line
    ``[t] name detail`` on ``stream`` (what the commands printed before)."""

    def on_event(t: float, name: str, detail: str = "") -> None:
        if view.is_tui:
            model.on_event(t, name, detail)
        else:
            print(f"[{t:10.3f}] {name} {detail}", file=stream, flush=True)

    return on_event


class LiveSession:
    """The live view of one running command (``vehicle``, ``offboard``, ``hil``), built in three steps so
    the command's code changes by a few lines: construct (before the command's objects, so its
    ``on_event`` can be :meth:`on_event`), ``watch_*`` the object it runs, :meth:`start` right before the
    loop, whose ``should_stop`` is :meth:`poll` (or :meth:`start` with ``stop`` for a loop without a
    callback: the view then runs in a thread and 'q' sets ``stop``), and :meth:`close` in ``finally``.
    Without the TUI nothing is hooked: events print as lines as before and :meth:`poll` is False."""

    def __init__(self, args: Any, title: str, links: list[Any] = (), stream: Any = None) -> None:
        self.args, self.stream = args, stream if stream is not None else sys.stdout
        self.tui = want_tui(args)
        self.model = GcsModel(title=title)
        self.view: CursesView | LineView | None = None
        self._on_action: ActionHook | None = None
        if self.tui:
            for ln in links:
                self.model.add_link(ln)

    def on_event(self, t: float, name: str, detail: str = "") -> None:
        if self.view is not None and self.view.is_tui:
            self.model.on_event(t, name, detail)
        else:
            print(f"[{t:10.3f}] {name} {detail}", file=self.stream, flush=True)

    def watch_vehicle(self, v: Any) -> None:
        """The built-in vehicle: its motors and failsafe; 'a'/'d' arm and disarm it (as a GCS command would)."""

        def src(m: GcsModel, now: float) -> None:
            m.on_motors(v.motors, "norm", source="vehicle outputs")
            vv = m.vehicle(v.sysid)
            if vv is not None:
                vv.failsafe = "offboard lost: motors idle" if v.failsafe else ""
            c = v.counters
            m.extra["vehicle"] = (f"hil_sensor {c['hil_sensor']} targets ok/rejected {c['targets_accepted']}/"
                                  f"{c['targets_rejected']} failsafes {c['failsafes']} commands {c['commands']}")

        self.model.sources.append(src)
        self._on_action = lambda action: v._arm_disarm(action == "arm", False, v.clock())

    def watch_offboard(self, runner: Any) -> None:
        """The offboard runner: quadlink's estimate and motor outputs; 'a'/'d' send arm/disarm."""
        from quadlink.gcs.model import send_arm

        def src(m: GcsModel, now: float) -> None:
            if runner.last_estimate is not None:
                m.on_estimate(runner.last_estimate, source=f"quadlink {type(runner.estimator).__name__}")
            m.on_motors(runner.last_motors, "norm", source="quadlink offboard")
            m.extra["offboard"] = f"state {runner.state} control steps {runner.stats.control_steps} " \
                                  f"targets sent {runner.stats.targets_sent}"

        def action(a: str) -> None:
            if runner.target_system is None:
                self.model.note(f"{a}: no vehicle yet")
                return
            send_arm(runner.link, runner.target_system, a == "arm", runner.target_component or 1)

        self.model.sources.append(src)
        self._on_action = action

    def watch_hil(self, backend: Any) -> None:
        """A HIL backend: the plant's true attitude/height and ESC commands, the bridge counters."""
        import numpy as np

        def src(m: GcsModel, now: float) -> None:
            sv = backend.vehicle
            tr = sv.plant.truth()
            m.on_truth(tr.time_s, tr.state[6:9], -float(tr.state[2]), source="plant truth")
            m.on_motors(np.asarray(sv.cmd_us), "us", source="plant ESC command")
            st = backend.stats
            m.extra["bridge"] = (f"{st.backend} steps {st.steps} frames in/out {st.frames_in}/{st.frames_out} "
                                 f"bad {st.bad_frames} late {st.late_steps}")

        self.model.sources.append(src)

    def start(self, stop: Any = None) -> None:
        """Open the view (the TUI takes the screen from here); with ``stop`` (a threading.Event) poll it
        from a thread."""
        if not self.tui:
            self.view = LineView(self.model, period_s=None, stream=self.stream)
            return
        self.view = attach_live_view(self.args, self.model, on_action=self._on_action, stream=self.stream)
        if stop is not None and isinstance(self.view, CursesView):
            self.view.run_in_thread(stop)

    def poll(self) -> bool:
        return self.view.poll() if self.view is not None else False

    def close(self) -> None:
        if self.view is not None:
            self.view.close()
