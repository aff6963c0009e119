"""The whole control chain in one compiled call: controller update + mixer + motor-model inverse.

``ControlChain(controller, mixer, inverse).step(est, sp)`` does what

    w = controller.update(est, sp); thrusts = mixer.allocate(w); cmd = inverse.command(thrusts)

does — the same floating-point operations in the same order (``_kernels.chain_step`` calls the three
kernels those methods call), so the numbers are bit-identical — but returns one flat float64 row
instead of three sample objects, ~2.7x faster. The stages' state is shared, not copied: the controller's
integrators, feed-forward memory and held output, the inverse's held command, and the counters
(``controller.bad_inputs``, ``controller.saturated``, ``mixer.saturation_count``, ``mixer.last_report``,
``inverse.bad_inputs``) are updated as the three calls update them, so chain steps and per-object calls
may be mixed.

Row layout (length ``ROW_MOTOR + 2·n_rotors``; module constants):

=========================  ==========================================================================
``ROW_THRUST``             Wrench.thrust_n [N]
``ROW_TORQUE`` (3)         Wrench.torque_frd_nm [N·m]
``ROW_SATURATED``          MotorThrusts.saturated (0/1)
``ROW_CTRL_SATURATED``     controller.saturated after the step (0/1)
``ROW_RP_SCALE``, ...      mixer.last_report: rp_scale, yaw_scale (``ROW_YAW_SCALE``), thrust_shift_n
                           (``ROW_SHIFT``)
``ROW_STATUS``             status bits ``S_*``: controller held its output (bad input), controller
                           saturated, mixer desaturated / saturated / got a non-finite wrench, inverse
                           held its command
``ROW_MOTOR`` (n)          MotorThrusts.thrust_n [N] (``chain.motor_slice``)
``ROW_MOTOR + n`` (n)      EscCommand.cmd_us [µs] (``chain.cmd_slice``)
=========================  ==========================================================================

``samples(row, t_s)`` builds the three sample objects (pass the estimate's ``time_s``: the three calls
stamp every sample with it); their arrays are views of one private copy of the row. ``reset()`` is
``controller.reset()``. An inverse with lag compensation, and estimates or setpoints the compiled entry
cannot take (plain sequences and ints are fine; malformed ones are bad inputs), go through the three
ordinary calls (``slow_ticks`` counts them) — same results, ordinary speed; so do stages whose class
overrides ``update``/``allocate``/``command``. The per-rotor parameters (limits, hover thrusts, thrust
scale) and the mixer's ``max_thrust_boost`` are taken from the stages at construction.

Cost (``scripts/bench_control_chain.py``): ~3.5-4 µs per tick against ~10.5 µs for the three calls;
``samples`` adds ~3 µs (only for callers that log or want objects).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from quadlink.control._construct import fast_constructor
from quadlink.control._kernels import (
    ROW_CTRL_SATURATED,
    ROW_MOTOR,
    ROW_RP_SCALE,
    ROW_SATURATED,
    ROW_SHIFT,
    ROW_STATUS,
    ROW_THRUST,
    ROW_TORQUE,
    ROW_YAW_SCALE,
    S_CTRL_HELD,
    S_CTRL_SAT,
    S_ESC_HELD,
    S_MIX_BAD,
    S_MIX_DESAT,
    S_MIX_SAT,
)
from quadlink.control._kernels import entry as kernel_entry
from quadlink.control.base import Controller
from quadlink.control.config import ControllerConfig
from quadlink.control.mixer import Mixer
from quadlink.control.motor_inverse import MotorInverse
from quadlink.samples import EscCommand, MotorThrusts, Setpoint, StateEstimate, Wrench
from sitl.airframe import Airframe

_new_wrench = fast_constructor(Wrench)
_new_thrusts = fast_constructor(MotorThrusts)
_new_command = fast_constructor(EscCommand)
_BAD_ENTRY = (TypeError, ValueError, IndexError, AttributeError)
_BLOCK_ROWS = 256
_NDARRAY = np.ndarray

__all__ = [
    "ROW_CTRL_SATURATED", "ROW_MOTOR", "ROW_RP_SCALE", "ROW_SATURATED", "ROW_SHIFT", "ROW_STATUS", "ROW_THRUST",
    "ROW_TORQUE", "ROW_YAW_SCALE", "S_CTRL_HELD", "S_CTRL_SAT", "S_ESC_HELD", "S_MIX_BAD", "S_MIX_DESAT",
    "S_MIX_SAT", "ControlChain", "make_control_chain",
]


class ControlChain:
    """``ControlChain(controller, mixer, inverse)``: ``step(est, sp) -> row``, ``samples(row, t_s)``, ``reset()``."""

    def __init__(self, controller: Controller, mixer: Mixer, inverse: MotorInverse) -> None:
        n = len(mixer._cols)
        if len(inverse._scale) != n:
            raise ValueError(f"mixer has {n} rotors, motor inverse {len(inverse._scale)}")
        self.controller, self.mixer, self.inverse = controller, mixer, inverse
        self.n_rotors = n
        self.row_size = ROW_MOTOR + 2 * n
        self.motor_slice = slice(ROW_MOTOR, ROW_MOTOR + n)
        self.cmd_slice = slice(ROW_MOTOR + n, ROW_MOTOR + 2 * n)
        self._kernel = kernel_entry("chain_step")
        # the stages' state is shared (controller workspace, inverse's held command); their constant parameters
        # too, except the per-rotor rows, packed once into one array (F_min, F_max, hover thrust, thrust scale)
        rot = np.ascontiguousarray(np.vstack([mixer._lim, mixer._hover, inverse._scale_arr]), dtype=float)
        if rot.shape != (4, n):
            raise ValueError(f"per-rotor parameters have shape {rot.shape}, expected (4, {n})")
        self._args = (controller._k_dense, controller._ws, mixer.max_thrust_boost, mixer._cols, rot, inverse._tab,
                      inverse._pwm_min, inverse._hold_us)
        # the compiled path is the three base-class methods' arithmetic: not for lag compensation (Python-side
        # state) or for stages whose class overrides one of them
        self._compiled = (not inverse.lag_compensation and type(controller).update is Controller.update
                          and type(mixer).allocate is Mixer.allocate and type(inverse).command is MotorInverse.command)
        self._block = np.empty((_BLOCK_ROWS, self.row_size))  # rows are handed out from blocks (cheaper than
        self._next = 0  # np.empty per row)
        self._unsat = mixer._unsat
        #: ticks that went through the three ordinary calls (lag compensation, inputs the entry cannot take)
        self.slow_ticks = 0

    def row_layout(self) -> dict[str, Any]:
        """Where a row holds the wrench, motor thrusts, saturation flag and commands (for readers of the rows
        that must not import the controller, e.g. the log writer process): slices and a column."""
        return {"wrench_slice": slice(ROW_THRUST, ROW_TORQUE + 3), "motor_slice": self.motor_slice,
                "saturated_col": ROW_SATURATED, "cmd_slice": self.cmd_slice}

    def reset(self) -> None:
        """``controller.reset()`` (integrators, feed-forward memory, held output, its counters; call on arming).
        The mixer and the inverse keep their state, as they do when only the controller is reset."""
        self.controller.reset()

    def step(self, est: StateEstimate, sp: Setpoint) -> np.ndarray:
        """One control tick: the row (layout ``ROW_*``) of controller.update + mixer.allocate + inverse.command.

        A new row every call (a view into a block of ``_BLOCK_ROWS`` rows, which a kept row keeps alive).
        """
        row = self._new_row()
        if not self._compiled:
            return self._three_calls(est, sp, row)
        try:
            eu, om, v = est.euler_rad, est.rates_frd_rad_s, sp.vel_ned_m_s
            phi, theta, psi = eu.tolist() if type(eu) is _NDARRAY else [float(x) for x in eu]
            p, q, r = om.tolist() if type(om) is _NDARRAY else [float(x) for x in om]
            vd_ref = v.item(2) if type(v) is _NDARRAY and v.ndim == 1 else float(v[2])
            code = self._kernel(phi, theta, psi, p, q, r, est.pd_m, est.vd_m_s, sp.pd_m, sp.roll_rad, sp.pitch_rad,
                                sp.yaw_rad, vd_ref, est.healthy, *self._args, row)
        except _BAD_ENTRY:
            return self._three_calls(est, sp, row)
        return self._finish(code, row)

    def step_values(self, phi: float, theta: float, psi: float, p: float, q: float, r: float, pd_m: float,
                    vd_m_s: float, healthy: bool, sp: Setpoint) -> np.ndarray:
        """``step`` for an estimate given as its values (Euler angles [rad], bias-corrected body rates [rad/s]
        FRD, p_d [m], v_d [m/s], healthy) — e.g. read from an ``Ekf.estimate_row`` row without building a
        StateEstimate. Same kernel, same arguments: the same row as ``step`` on the equal StateEstimate."""
        if not self._compiled:
            return self.step(_estimate(phi, theta, psi, p, q, r, pd_m, vd_m_s, healthy), sp)
        row = self._new_row()
        try:
            v = sp.vel_ned_m_s
            vd_ref = v.item(2) if type(v) is _NDARRAY and v.ndim == 1 else float(v[2])
            code = self._kernel(phi, theta, psi, p, q, r, pd_m, vd_m_s, sp.pd_m, sp.roll_rad, sp.pitch_rad,
                                sp.yaw_rad, vd_ref, healthy, *self._args, row)
        except _BAD_ENTRY:
            return self._three_calls(_estimate(phi, theta, psi, p, q, r, pd_m, vd_m_s, healthy), sp, row)
        return self._finish(code, row)

    def _new_row(self) -> np.ndarray:
        i = self._next
        if i == _BLOCK_ROWS:
            self._block, i = np.empty((_BLOCK_ROWS, self.row_size)), 0
        self._next = i + 1
        return self._block[i]

    def _finish(self, code: int, row: np.ndarray) -> np.ndarray:
        if code == 0:
            self.controller.saturated = False
            self.mixer.last_report = self._unsat
        elif code == S_CTRL_SAT:
            self.controller.saturated = True
            self.mixer.last_report = self._unsat
        else:
            self._book(code, row)
        return row

    def _book(self, code: int, row: np.ndarray) -> None:
        """The counters and reports of the rarer outcomes (held, desaturated, non-finite)."""
        ctrl, mixer = self.controller, self.mixer
        if code & S_CTRL_HELD:
            ctrl.bad_inputs += 1
            row[ROW_CTRL_SATURATED] = 1.0 if ctrl.saturated else 0.0
        else:
            ctrl.saturated = bool(code & S_CTRL_SAT)
        if code & (S_MIX_BAD | S_MIX_SAT):
            mixer.saturation_count += 1
        if code & (S_MIX_BAD | S_MIX_DESAT):
            mixer.last_report = {"rp_scale": row.item(ROW_RP_SCALE), "yaw_scale": row.item(ROW_YAW_SCALE),
                                 "thrust_shift_n": row.item(ROW_SHIFT)}
        else:
            mixer.last_report = self._unsat
        if code & S_ESC_HELD:
            self.inverse.bad_inputs += 1

    def _three_calls(self, est: Any, sp: Any, row: np.ndarray) -> np.ndarray:
        """The ordinary per-object path, written into ``row`` (lag compensation, malformed inputs)."""
        self.slow_ticks += 1
        ctrl, mixer, inverse = self.controller, self.mixer, self.inverse
        bad0, sat0, esc0 = ctrl.bad_inputs, mixer.saturation_count, inverse.bad_inputs
        w = ctrl.update(est, sp)
        thrusts = mixer.allocate(w)
        cmd = inverse.command(thrusts)
        rep = mixer.last_report
        code = (S_CTRL_HELD if ctrl.bad_inputs != bad0 else (S_CTRL_SAT if ctrl.saturated else 0))
        if rep is not mixer._unsat:
            code |= S_MIX_BAD if rep["rp_scale"] == 0.0 and rep["thrust_shift_n"] != rep["thrust_shift_n"] else \
                S_MIX_DESAT
        if mixer.saturation_count != sat0 and not code & S_MIX_BAD:
            code |= S_MIX_SAT
        if inverse.bad_inputs != esc0:
            code |= S_ESC_HELD
        row[ROW_THRUST] = w.thrust_n
        row[ROW_TORQUE : ROW_TORQUE + 3] = w.torque_frd_nm
        row[ROW_SATURATED] = 1.0 if thrusts.saturated else 0.0
        row[ROW_CTRL_SATURATED] = 1.0 if ctrl.saturated else 0.0
        row[ROW_RP_SCALE], row[ROW_YAW_SCALE], row[ROW_SHIFT] = rep["rp_scale"], rep["yaw_scale"], rep["thrust_shift_n"]
        row[ROW_STATUS] = code
        row[self.motor_slice] = thrusts.thrust_n
        row[self.cmd_slice] = cmd.cmd_us
        return row

    def samples(self, row: np.ndarray, t_s: float) -> tuple[Wrench, MotorThrusts, EscCommand]:
        """The (Wrench, MotorThrusts, EscCommand) the three calls return for ``row``, stamped ``t_s``
        (the estimate's ``time_s``, as the three calls stamp them)."""
        own = row.copy()  # one copy; the samples' arrays are disjoint views of it (never of ``row``)
        return (_new_wrench(t_s, own.item(ROW_THRUST), own[ROW_TORQUE : ROW_TORQUE + 3]),
                _new_thrusts(t_s, own[self.motor_slice], own.item(ROW_SATURATED) != 0.0),
                _new_command(t_s, own[self.cmd_slice]))


def make_control_chain(
    name: str,
    airframe: Airframe,
    config: ControllerConfig | dict[str, Any] | None = None,
    rate_hz: float = 250.0,
    *,
    max_thrust_boost: float = 0.1,
    lag_compensation: bool = False,
) -> ControlChain:
    """``make_controller(name, airframe, config, rate_hz)`` + ``Mixer(airframe)`` + ``MotorInverse(airframe)``."""
    from quadlink.control import make_controller

    return ControlChain(make_controller(name, airframe, config=config, rate_hz=rate_hz),
                        Mixer(airframe, max_thrust_boost=max_thrust_boost),
                        MotorInverse(airframe, lag_compensation=lag_compensation))


def _estimate(phi: float, theta: float, psi: float, p: float, q: float, r: float, pd_m: float, vd_m_s: float,
              healthy: bool) -> StateEstimate:
    """The StateEstimate that ``step_values``' arguments stand for (its slow paths take objects)."""
    return StateEstimate(0.0, np.array([phi, theta, psi]), np.array([p, q, r]), pd_m, vd_m_s, healthy=healthy)
