"""Simulation of the Hammerstein ESC+motor model (seed 000 §1.3) on arbitrary, non-uniform time grids,
and the simulated thrust stand behind ``quadlink thrust-stand run --sim``.

The static curve is ``sitl.motors.MotorModel.static_thrust_n`` (one definition of the model for plant,
identification and controller). The first-order lag τ·Ḟ = K·ũ(u(t - d)) - F is integrated *exactly*
for a piecewise-constant command: between two events F → T + (F - T)·e^{-Δt/τ}, with τ = τ_down when
the target T is below F (spinning down, the ESC's slower unpowered deceleration) and τ_up otherwise, as
``MotorModel.alpha(dt, down)``. On a uniform grid with d = 0 this is exactly the seed's difference
equation F[k] = a1·F[k-1] + b0·ũ[k-1] (a0 = 1, b0 = 1 - a1, the ZOH form; see ``sitl.motors``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from sitl.motors import MotorModel


@njit(cache=True)
def _lag_kernel(ev_t, ev_target, sample_t, f0, target0, tau_up, tau_down, out):  # pragma: no cover - numba
    f = f0
    tgt = target0
    tcur = sample_t[0]
    if ev_t.size > 0 and ev_t[0] < tcur:
        tcur = ev_t[0]
    j = 0
    n_ev = ev_t.size
    last_dt = -1.0
    last_tau = -1.0
    last_fac = 0.0
    for i in range(sample_t.size):
        ti = sample_t[i]
        while j < n_ev and ev_t[j] <= ti:
            te = ev_t[j]
            if te > tcur:
                tau = tau_down if tgt < f else tau_up
                f = tgt + (f - tgt) * math.exp(-(te - tcur) / tau)
                tcur = te
            tgt = ev_target[j]
            j += 1
        if ti > tcur:
            dt = ti - tcur
            tau = tau_down if tgt < f else tau_up
            if dt != last_dt or tau != last_tau:
                last_fac = math.exp(-dt / tau)
                last_dt = dt
                last_tau = tau
            f = tgt + (f - tgt) * last_fac
            tcur = ti
        out[i] = f


def command_segments(time_s: np.ndarray, cmd_us: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant-command segments: (start_time_s, cmd_us, start_row_index) of each run of equal commands."""
    cmd_us = np.asarray(cmd_us, dtype=float)
    if cmd_us.size == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64)
    starts = np.concatenate([[0], np.nonzero(np.diff(cmd_us) != 0)[0] + 1])
    return np.asarray(time_s, dtype=float)[starts], cmd_us[starts], starts


def simulate_lag(change_t: np.ndarray, targets: np.ndarray, sample_t: np.ndarray, tau_up_s: float,
                 tau_down_s: float, dead_time_s: float = 0.0, f0: float | None = None,
                 dead_time_down_s: float | None = None) -> np.ndarray:
    """Exact first-order lag of a piecewise-constant target (segment k starts at change_t[k] + dead time).

    ``dead_time_down_s`` (an identification extension, not part of MotorModel) delays the commands that
    lower the target by another latency; a later command never takes effect before an earlier one.
    """
    sample_t = np.ascontiguousarray(sample_t, dtype=float)
    out = np.empty(sample_t.size)
    if sample_t.size == 0:
        return out
    targets = np.asarray(targets, dtype=float)
    ct = np.asarray(change_t, dtype=float)[1:]
    if dead_time_down_s is None or dead_time_down_s == dead_time_s:
        ev_t = ct + dead_time_s
    else:
        delay = np.where(targets[1:] >= targets[:-1], dead_time_s, dead_time_down_s)
        ev_t = np.maximum.accumulate(ct + delay)
    ev_t = np.ascontiguousarray(ev_t)
    ev_target = np.ascontiguousarray(targets[1:])
    _lag_kernel(ev_t, ev_target, sample_t, float(targets[0] if f0 is None else f0), float(targets[0]),
                float(tau_up_s), float(tau_down_s), out)
    return out


def simulate_model(model: MotorModel, change_t: np.ndarray, seg_cmd_us: np.ndarray, sample_t: np.ndarray,
                   f0: float | None = None) -> np.ndarray:
    """Thrust [N] of ``model`` at ``sample_t`` for commands ``seg_cmd_us`` starting at ``change_t``.

    The record is assumed settled at the first command before it starts (unless ``f0`` is given).
    """
    targets = model.static_thrust_n(np.asarray(seg_cmd_us, dtype=float))
    return simulate_lag(change_t, targets, sample_t, model.time_constant_s, model.time_constant_down_effective_s,
                        model.dead_time_s, f0)


@dataclass
class StandRun:
    """A simulated stand run: what the stand logs (samples with the command applied at each)."""

    time_s: np.ndarray
    cmd_us: np.ndarray
    thrust_n: np.ndarray
    torque_nm: np.ndarray
    true_thrust_n: np.ndarray
    model: MotorModel
    tare_n: float
    noise_n: float


def plan_command_at(plan_t: np.ndarray, plan_us: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold of a plan (time_s, pwm_us) at times t (before the plan: its first value)."""
    i = np.searchsorted(np.asarray(plan_t, dtype=float), np.asarray(t, dtype=float), side="right") - 1
    return np.asarray(plan_us, dtype=float)[np.clip(i, 0, len(plan_us) - 1)]


def simulate_stand(model: MotorModel, plan_t: np.ndarray, plan_us: np.ndarray, rate_hz: float = 200.0,
                   noise_n: float = 0.03, tare_n: float = 0.0, torque_noise_nm: float = 0.0005,
                   torque_tare_nm: float = 0.0, jitter: float = 0.0, clip_n: float | None = None,
                   seed: int = 0) -> StandRun:
    """Run a command plan against ``model`` on a simulated stand.

    The stand updates the ESC command at its sample instants (so the logged command is exactly the applied
    one), the motor responds through the model's dead time and lag, and the load cell reads
    F + tare + N(0, noise²) (clipped at ``clip_n`` when given, like a saturated cell). Torque reads
    γ·F + torque tare + noise. ``jitter`` is the sample-interval jitter as a fraction of 1/rate.
    """
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    t0, t1 = float(plan_t[0]), float(plan_t[-1])
    n = int(math.floor((t1 - t0) / dt)) + 1
    t = t0 + dt * np.arange(n)
    if jitter > 0:
        t = t + rng.uniform(-0.5, 0.5, n) * jitter * dt
        t[0] = t0
        t = np.maximum.accumulate(t)
    cmd = plan_command_at(plan_t, plan_us, t)
    ct, cu, _ = command_segments(t, cmd)
    f_true = simulate_model(model, ct, cu, t)
    y = f_true + tare_n + rng.normal(0.0, noise_n, n)
    if clip_n is not None:
        y = np.minimum(y, clip_n)
    q = model.gamma_m * f_true + torque_tare_nm + rng.normal(0.0, torque_noise_nm, n)
    return StandRun(t, cmd, y, q, f_true, model, tare_n, noise_n)
