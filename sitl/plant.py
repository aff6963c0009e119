"""The simulated quadrotor: motors + rigid body + wind + ground, stepped at a fixed physics rate.

Physics (see ``sitl.rigid_body`` for forces and moments, ``sitl._kernels`` for the compiled loop):

* rigid body: Beard eqs. 16-19 with the full inertia matrix of seed 000 Eq. 1, attitude as a renormalized
  quaternion, classical RK4 at ``physics_hz`` (default 1 kHz); the 12-state Euler vector is reported;
* motors: the Hammerstein model of seed 000 §1.3 (``sitl.motors.MotorModel``) — command clamped to
  [pwm_min, pwm_max], ũ = poly(u), F_ss = K·ũ·thrust_scale_i ≥ 0 (zero below the spin threshold), a dead
  time (ring buffer) and the first-order lag solved exactly per step, F += (1 − e^{−dt/τ})(F_ss − F), with
  τ_down when F decreases; the rigid body integrates the exact mean thrust over each step;
* wind: ``sitl.environment.Wind`` (constant + 1−cos gusts + seeded Dryden turbulence);
* ground: flat at pd = 0 (the resting height of the centre of mass). In contact the vehicle cannot sink:
  the normal force cancels the downward net force, Coulomb friction (``ground.friction``) holds or brakes it
  horizontally and in yaw, roll/pitch settle level on the gear (τ = 50 ms). It lifts off when the net
  non-gravity force points up. Touchdown is an inelastic impact: events ``touchdown``, ``hard_landing``
  (vertical speed > ``ground.hard_landing_speed_m_s``) and ``tip_over`` (touchdown with body z more than
  90° from down; the vehicle then lies still) are recorded; ``crashed`` is true after a hard landing or a
  tip-over.

Two ways to run it: per event (``set_command``, ``step``, ``advance_to``, ``truth``) and batch
(``simulate`` -> ``TruthBatch``). Deterministic for a given seed (the only randomness is turbulence).
"""

from __future__ import annotations

import math

import numpy as np

from sitl import _kernels as K
from sitl.airframe import Airframe
from sitl.environment import Wind
from sitl.rigid_body import N_Y, body_params, rotor_table, state12_to_y13, work_size, y13_to_state12
from sitl.samples import TruthBatch, TruthState

LEVEL_TIME_CONSTANT_S = 0.05  # roll/pitch settling on the landing gear
TIP_OVER_TILT_RAD = math.pi / 2  # touchdown tilt beyond which the vehicle tips over
EVENT_CAPACITY = 4096  # events buffered per compiled call
_F8 = np.dtype(np.float64)


def _slot_setters(cls: type) -> tuple | None:
    """The slot descriptors' setters of a frozen slots dataclass in field order, or None if it has no slots."""
    names = getattr(cls, "__slots__", None)
    if not names or getattr(cls, "__post_init__", None) is not None:
        return None
    return tuple(getattr(cls, n).__set__ for n in names)


_TS_SET = _slot_setters(TruthState)
if _TS_SET is not None and TruthState.__slots__ != ("time_s", "state", "quat_wxyz", "vel_ned_m_s", "accel_ned_m_s2",
                                                    "specific_force_frd_m_s2", "motor_thrust_n", "wind_ned_m_s",
                                                    "on_ground"):
    _TS_SET = None


def _truth_state(t: float, o: np.ndarray, on_ground: bool) -> TruthState:
    """TruthState from a record row ``o`` (its fields are views of it), built like its ``__init__`` does.

    The frozen dataclass' ``__init__`` sets each field with ``object.__setattr__``; setting the slots
    directly gives the same object at half the cost (the per-event path builds one per sensor event).
    """
    if _TS_SET is None:
        return TruthState(t, o[K.R_X:K.R_Q], o[K.R_Q:K.R_VN], o[K.R_VN:K.R_ACC], o[K.R_ACC:K.R_SF],
                          o[K.R_SF:K.R_WIND], o[K.R_F:], o[K.R_WIND:K.R_GND], on_ground)
    s_t, s_x, s_q, s_vn, s_acc, s_sf, s_f, s_w, s_g = _TS_SET
    ts = object.__new__(TruthState)
    s_t(ts, t)
    s_x(ts, o[1:13])  # K.R_X:K.R_Q (literal slices: cheaper than attribute lookups)
    s_q(ts, o[13:17])  # K.R_Q:K.R_VN
    s_vn(ts, o[17:20])  # K.R_VN:K.R_ACC
    s_acc(ts, o[20:23])  # K.R_ACC:K.R_SF
    s_sf(ts, o[23:26])  # K.R_SF:K.R_WIND
    s_f(ts, o[30:])  # K.R_F:
    s_w(ts, o[26:29])  # K.R_WIND:K.R_GND
    s_g(ts, on_ground)
    return ts


assert (K.R_X, K.R_Q, K.R_VN, K.R_ACC, K.R_SF, K.R_WIND, K.R_GND, K.R_F) == (1, 13, 17, 20, 23, 26, 29, 30)


class Plant:
    """Simulated multirotor (module docstring); state ``[pn, pe, pd, u, v, w, phi, theta, psi, p, q, r]``."""

    def __init__(self, airframe: Airframe, physics_hz: float = 1000.0, seed: int = 0, wind: Wind | None = None,
                 initial_state: np.ndarray | None = None) -> None:
        if not (physics_hz > 0 and math.isfinite(physics_hz)):
            raise ValueError(f"physics_hz must be a positive number, got {physics_hz}")
        self.airframe = airframe
        self.physics_hz = float(physics_hz)
        self.dt_s = 1.0 / self.physics_hz
        self.seed = int(seed)
        self.n_rotors = airframe.n_rotors
        self._bp = body_params(airframe)
        self._rot = rotor_table(airframe)
        self._mp = self._motor_params()
        dead = int(round(airframe.motor.dead_time_s * self.physics_hz))
        self._cmdbuf = np.zeros((dead + 1, self.n_rotors))
        self._st = np.zeros(K.st_size(self.n_rotors))
        self._ev = np.zeros((EVENT_CAPACITY, 3))
        self._wk = np.zeros(work_size(self.n_rotors))
        self._R = np.zeros((3, 3))
        self._rng = np.zeros(1, dtype=np.uint64)
        self._row2 = np.zeros((1, K.R_F + self.n_rotors))  # truth row written by the per-event kernel
        self._row = self._row2[0]
        self._state_view = self._row[K.R_X:K.R_Q]  # the 12-state part of the row (``state_row``)
        self._row_ok = False  # _row holds the truth at the current time
        self._row_gnd = False
        self._cmd_shape = (self.n_rotors,)
        self._nstep = 0  # physics steps since reset (== _st[ST_STEP]); time = _nstep * dt_s
        self._t = 0.0
        self._events: list[dict] = []
        self._dropped_events = 0
        self.wind = wind if wind is not None else Wind()
        self._pack_wind()
        self._initial_state = None if initial_state is None else np.asarray(initial_state, dtype=float).copy()
        self.reset(self._initial_state)

    # ------------------------------------------------------------------ setup
    def _motor_params(self) -> np.ndarray:
        m = self.airframe.motor
        dt = self.dt_s
        mp = np.zeros(K.MP_SIZE)
        mp[K.MP_DT] = dt
        mp[K.MP_PWMMIN] = m.pwm_min_us
        mp[K.MP_PWMMAX] = m.pwm_max_us
        mp[K.MP_THR] = m.spin_threshold_us
        mp[K.MP_POLY:K.MP_POLY + 4] = m.poly
        mp[K.MP_K] = m.static_gain
        for tau, e_i, a_i in ((m.time_constant_s, K.MP_EUP, K.MP_AVGUP),
                              (m.time_constant_down_effective_s, K.MP_EDOWN, K.MP_AVGDOWN)):
            e = math.exp(-dt / tau)
            mp[e_i] = e
            mp[a_i] = tau / dt * (1.0 - e)
        g = self.airframe.ground
        mp[K.MP_HARD] = g.hard_landing_speed_m_s
        mp[K.MP_MU] = g.friction
        mp[K.MP_LVL] = math.exp(-dt / LEVEL_TIME_CONSTANT_S)
        mp[K.MP_ARM] = self.airframe.arm_length_m
        mp[K.MP_TIPCOS] = math.cos(TIP_OVER_TILT_RAD)
        return mp

    _PACKED = ("_st", "_bp", "_mp", "_rot", "_cmdbuf", "_wconst", "_gusts", "_ttab", "_ev", "_wk", "_R")

    def _pack(self) -> None:
        """Gather the kernel arrays into one buffer (the attributes become views of it, values kept)."""
        arrays = [getattr(self, a) for a in self._PACKED]
        ends = np.cumsum([0] + [a.size for a in arrays])
        self._buf = np.concatenate([a.ravel() for a in arrays])
        for name, a, start in zip(self._PACKED, arrays, ends[:-1], strict=True):
            setattr(self, name, self._buf[start:start + a.size].reshape(a.shape))
        self._lay = np.array([*ends, self.n_rotors, self._cmdbuf.shape[0], self._gusts.shape[0],
                              self._ev.shape[0]], dtype=np.int64)
        self._row_ok = False

    def _pack_wind(self) -> None:
        w = self.wind
        self._row_ok = False
        self._wconst = np.asarray(w.constant_ned_m_s, dtype=float).copy()
        self._gusts = w.gust_table()
        if w.turbulence is not None:
            self._ttab = w.turbulence.discretize(self.dt_s)
            self._mp[K.MP_TURB] = 1.0
        else:
            self._ttab = np.zeros((3, 10))
            self._mp[K.MP_TURB] = 0.0
        self._pack()

    def _init_turbulence(self) -> None:
        self._st[K.ST_TURB:K.ST_TURB + 6] = 0.0
        if self.wind.turbulence is None:
            return
        gen = np.random.default_rng([self.seed, 1])
        for k, P in enumerate(self.wind.turbulence.stationary_cov()):
            L = np.linalg.cholesky(P + 1e-15 * np.eye(2))
            self._st[K.ST_TURB + 2 * k:K.ST_TURB + 2 * k + 2] = L @ gen.standard_normal(2)

    def set_wind(self, wind: Wind) -> None:
        """Replace the wind model from now on (turbulence state drawn afresh from the seed)."""
        self.wind = wind
        self._pack_wind()
        self._init_turbulence()

    def reset(self, state: np.ndarray | None = None, cmd_us: np.ndarray | None = None) -> None:
        """Back to t = 0 at ``state`` (12,); by default the constructor's ``initial_state``, else resting on the
        ground at the origin with motors off.

        ``cmd_us`` (optional) starts the motors already settled at that command (e.g. hover in the air),
        otherwise they start stopped at ``pwm_min_us``.
        """
        st = self._st
        st[:] = 0.0
        if state is None:
            state = self._initial_state
        if state is None:
            x = np.zeros(12)
        else:
            x = np.asarray(state, dtype=float)
            if x.shape != (12,) or not np.all(np.isfinite(x)):
                raise ValueError("state must be 12 finite numbers [pn, pe, pd, u, v, w, phi, theta, psi, p, q, r]")
        y = state12_to_y13(x)
        if y[2] >= 0.0:  # on (or below) the ground: rest on it
            y[2] = 0.0
            st[K.ST_MODE] = 1.0
        st[K.ST_Y:K.ST_Y + N_Y] = y
        n = self.n_rotors
        cmd = np.full(n, self.airframe.motor.pwm_min_us) if cmd_us is None else self._check_cmd(cmd_us)
        st[K.ST_F + n:K.ST_F + 2 * n] = cmd
        self._cmdbuf[:] = cmd
        if cmd_us is not None:
            st[K.ST_F:K.ST_F + n] = self.airframe.thrust_scale * self.airframe.motor.static_thrust_n(cmd)
        self._rng[0] = np.uint64((self.seed * 0x9E3779B1 + 0x7F4A7C15) % (1 << 64))
        self._init_turbulence()
        self._events = []
        self._dropped_events = 0
        self._nstep = 0
        self._t = 0.0
        self._row_ok = False

    def _check_cmd(self, cmd_us: np.ndarray) -> np.ndarray:
        c = np.asarray(cmd_us, dtype=float)
        if c.shape != (self.n_rotors,):
            raise ValueError(f"cmd_us must have shape ({self.n_rotors},), got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("cmd_us must be finite")
        return c

    # ------------------------------------------------------------------ per-event path
    def set_command(self, cmd_us: np.ndarray) -> None:
        """ESC command per rotor [µs] from now on (clamped to the motor's range by the model)."""
        if type(cmd_us) is np.ndarray and cmd_us.dtype is _F8 and cmd_us.shape == self._cmd_shape:
            if K.set_command_packed(self._buf, self._lay, cmd_us):  # fast path: checked and written compiled
                return
            raise ValueError("cmd_us must be finite")
        n = self.n_rotors
        self._st[K.ST_F + n:K.ST_F + 2 * n] = self._check_cmd(cmd_us)

    def step(self, n: int = 1) -> None:
        """Run ``n`` physics steps in one compiled call (which also leaves the truth row for ``truth()``)."""
        if n <= 0:
            return
        n = int(n)
        code = K.advance_packed(n, self._buf, self._lay, self._rng, self._row2)
        self._nstep += n
        self._t = self._nstep * self.dt_s
        self._row_ok = True
        self._row_gnd = code & 1 == 1
        if code > 1:
            self._drain_events()

    def advance_to(self, t_s: float) -> None:
        """Step until the plant time reaches ``t_s`` (to the nearest physics step; never backwards)."""
        n = math.floor((t_s - self._t) * self.physics_hz + 1e-6)
        if n > 0:  # the body of step(), inlined: this is the per-event path
            code = K.advance_packed(n, self._buf, self._lay, self._rng, self._row2)
            self._nstep += n
            self._t = self._nstep * self.dt_s
            self._row_ok = True
            self._row_gnd = code & 1 == 1
            if code > 1:
                self._drain_events()

    def _drain_events(self) -> None:
        k = int(self._st[K.ST_NEV])
        for t, code, speed in self._ev[:k]:
            self._events.append({"time_s": float(t), "type": K.EVENT_NAMES[int(code)], "speed_m_s": float(speed)})
        self._st[K.ST_NEV] = 0
        self._dropped_events += int(self._st[K.ST_NDROP])
        self._st[K.ST_NDROP] = 0

    def truth(self) -> TruthState:
        """Ground truth now (TruthState; its arrays are views of one fresh row, never overwritten later).

        The row was written by the compiled call that made the last steps; it is computed here only when
        something else changed the plant since (reset, wind, batch run).
        """
        self._ensure_row()
        o = self._row.copy()
        if _TS_SET is None:
            return _truth_state(self._t, o, self._row_gnd)
        s_t, s_x, s_q, s_vn, s_acc, s_sf, s_f, s_w, s_g = _TS_SET  # _truth_state, inlined (per-event path)
        ts = object.__new__(TruthState)
        s_t(ts, self._t)
        s_x(ts, o[1:13])
        s_q(ts, o[13:17])
        s_vn(ts, o[17:20])
        s_acc(ts, o[20:23])
        s_sf(ts, o[23:26])
        s_f(ts, o[30:])
        s_w(ts, o[26:29])
        s_g(ts, self._row_gnd)
        return ts

    def _ensure_row(self) -> None:
        """Compute the truth row if something other than stepping changed the plant since it was written."""
        if not self._row_ok:
            K.truth_row_packed(self._buf, self._lay, self._row2)
            self._row_ok = True
            self._row_gnd = bool(self._row[K.R_GND])

    def truth_row(self) -> np.ndarray:
        """Ground truth now as the kernel's flat row (``sitl._kernels.R_*`` layout; ``truth()`` without building
        a TruthState): a VIEW, overwritten by the next step — copy it to keep it."""
        self._ensure_row()
        return self._row

    def state_row(self) -> np.ndarray:
        """The 12-state truth now (``truth().state``): a view of ``truth_row()`` (the same view object each time)."""
        if not self._row_ok:
            self._ensure_row()
        return self._state_view

    # ------------------------------------------------------------------ batch path
    def simulate(self, duration_s: float, cmd_us: np.ndarray, record_hz: float = 1000.0) -> TruthBatch:
        """Run ``duration_s`` and record truth at ``record_hz`` (a divisor of the physics rate).

        Row i is the truth at t0 + i/record_hz; ``cmd_us`` is one (n_rotors,) command or an (N_cmd, n_rotors)
        array whose row i is applied from record time i on (the last row is held). Ends at t0 + N/record_hz.
        """
        ratio = self.physics_hz / float(record_hz)
        steps = int(round(ratio))
        if steps < 1 or abs(ratio - steps) > 1e-9 * ratio:
            raise ValueError(f"record_hz {record_hz} must divide physics_hz {self.physics_hz}")
        n_rec = int(round(duration_s * record_hz))
        if n_rec < 1:
            raise ValueError("duration_s must cover at least one record period")
        cmds = np.asarray(cmd_us, dtype=float)
        if cmds.ndim == 1:
            cmds = cmds[None, :]
        if cmds.ndim != 2 or cmds.shape[1] != self.n_rotors or cmds.shape[0] < 1:
            raise ValueError(f"cmd_us must be ({self.n_rotors},) or (N_cmd, {self.n_rotors}), got {cmds.shape}")
        if not np.all(np.isfinite(cmds)):
            raise ValueError("cmd_us must be finite")
        out = np.empty((n_rec, K.R_F + self.n_rotors))
        K.simulate(n_rec, steps, np.ascontiguousarray(cmds), self._st, self._bp, self._mp, self._rot, self._cmdbuf,
                   self._wconst, self._gusts, self._ttab, self._rng, self._ev, self._wk, self._R, out)
        self._nstep = int(self._st[K.ST_STEP])
        self._t = self._nstep * self.dt_s
        self._row_ok = False
        if self._st[K.ST_NEV]:
            self._drain_events()

        def col(a: int, b: int) -> np.ndarray:
            return np.ascontiguousarray(out[:, a:b])

        return TruthBatch(
            time_s=col(K.R_T, K.R_T + 1)[:, 0].copy(), state=col(K.R_X, K.R_Q), quat_wxyz=col(K.R_Q, K.R_VN),
            vel_ned_m_s=col(K.R_VN, K.R_ACC), accel_ned_m_s2=col(K.R_ACC, K.R_SF),
            specific_force_frd_m_s2=col(K.R_SF, K.R_WIND), motor_thrust_n=col(K.R_F, out.shape[1]),
            wind_ned_m_s=col(K.R_WIND, K.R_GND), on_ground=out[:, K.R_GND] != 0.0,
        )

    # ------------------------------------------------------------------ properties
    @property
    def time_s(self) -> float:
        """Plant time [s] = physics steps since reset × dt_s (the kernel's own clock, kept as a float here)."""
        return self._t

    @property
    def state(self) -> np.ndarray:
        """The 12-state ``[pn, pe, pd, u, v, w, phi, theta, psi, p, q, r]`` (a copy)."""
        return y13_to_state12(self._st[K.ST_Y:K.ST_Y + N_Y])

    @property
    def quat_wxyz(self) -> np.ndarray:
        return self._st[K.ST_Y + 6:K.ST_Y + 10].copy()

    @property
    def motor_thrust_n(self) -> np.ndarray:
        return self._st[K.ST_F:K.ST_F + self.n_rotors].copy()

    @property
    def command_us(self) -> np.ndarray:
        n = self.n_rotors
        return self._st[K.ST_F + n:K.ST_F + 2 * n].copy()

    @property
    def on_ground(self) -> bool:
        return bool(self._st[K.ST_MODE])

    @property
    def events(self) -> list[dict]:
        """Events so far: dicts ``{"time_s", "type", "speed_m_s"}``, type touchdown/liftoff/hard_landing/tip_over."""
        return list(self._events)

    @property
    def dropped_events(self) -> int:
        """Events lost because more than EVENT_CAPACITY happened within one compiled call."""
        return self._dropped_events

    @property
    def crashed(self) -> bool:
        """True after a hard landing or a tip-over (touchdown beyond 90° tilt)."""
        return bool(int(self._st[K.ST_CRASH]))

    @property
    def crash_reason(self) -> str | None:
        c = int(self._st[K.ST_CRASH])
        if c & 2:
            return "tip_over"
        if c & 1:
            return "hard_landing"
        return None
