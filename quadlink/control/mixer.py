"""Control allocation: wrench [T, τx, τy, τz] -> rotor thrusts, with PX4-like saturation priorities.

The unsaturated map is the inverse (pseudo-inverse for n ≠ 4) of ``airframe.allocation_matrix()``;
for n > 4 that is the minimum-norm solution, and desaturation works along its columns only (the null
space of the allocation is not searched for a feasible solution — that would need a QP).
For a "+" quad in seed 000 order this is seed 000's Ê⁻¹ = ¼[[1,0,-2,1],[1,2,0,-1],[1,0,2,1],[1,-2,0,-1]]
after the scaling diag(1, l, l, γ) and the frame mapping (seed 000's y left / z up flips the signs of
its pitch and yaw rows): ``M = Ê⁻¹·diag(1, 1/l, -1/l, -1/γ)``.

Saturation (as PX4's multirotor mixer): each rotor stays in [F_min, F_max] (``limits``). Priorities:
roll/pitch first, then collective thrust, then yaw —

1. roll/pitch with the commanded thrust; if some rotor leaves its range, the collective is shifted
   (only as far as needed) to make room — down freely (PX4 reduces thrust to unsaturate), up by at
   most ``max_thrust_boost``·T (PX4 without airmode: 0; airmode: unlimited) — and if no such shift
   fits, roll/pitch are scaled down together (attitude over thrust when both cannot hold);
2. yaw is added in the room that is left, scaled down if needed (yaw is sacrificed first: it never
   takes thrust or roll/pitch authority away).

``MotorThrusts.saturated`` reports any limiting; ``last_report`` says how much (scales, shift).
"""

from __future__ import annotations

import math

import numpy as np

from quadlink.control.limits import mixing_matrix, rotor_thrust_limits
from quadlink.samples import MotorThrusts, Wrench
from sitl.airframe import Airframe

_EPS = 1e-9


class Mixer:
    """``Mixer(airframe, max_thrust_boost=0.1)``; ``allocate(w: Wrench) -> MotorThrusts`` (airframe rotor order)."""

    def __init__(self, airframe: Airframe, max_thrust_boost: float = 0.1) -> None:
        if not 0.0 <= max_thrust_boost <= 1.0:
            raise ValueError(f"max_thrust_boost must lie in [0, 1], got {max_thrust_boost!r}")
        self.airframe = airframe
        self.max_thrust_boost = float(max_thrust_boost)
        self.allocation = airframe.allocation_matrix()
        self.matrix = mixing_matrix(airframe)
        self.f_min, self.f_max = rotor_thrust_limits(airframe)
        m = self.matrix
        self._c_t = m[:, 0].copy()
        self._cols = [tuple(float(v) for v in row) for row in m]
        self._lo, self._hi = self.f_min.tolist(), self.f_max.tolist()
        self._hover = np.clip(self._c_t * airframe.mass_kg * airframe.gravity_m_s2, self.f_min, self.f_max)
        if np.any(self._c_t <= _EPS):
            raise ValueError(f"airframe {airframe.name}: a rotor does not contribute to collective thrust")
        self._unsat: dict[str, float] = {"rp_scale": 1.0, "yaw_scale": 1.0, "thrust_shift_n": 0.0}
        self.last_report: dict[str, float] = self._unsat
        self.saturation_count = 0

    def allocate(self, w: Wrench) -> MotorThrusts:
        """Rotor thrusts for ``w``; within [F_min, F_max] always; ``saturated`` when anything was limited.

        Plain floats (n is small): a few µs unsaturated, ~10-20 µs when desaturating.
        """
        thrust = float(w.thrust_n)
        tq = w.torque_frd_nm
        tx, ty, tz = tq.tolist() if isinstance(tq, np.ndarray) else (float(v) for v in tq)
        if not math.isfinite(thrust + tx + ty + tz):
            self.saturation_count += 1
            self.last_report = {"rp_scale": 0.0, "yaw_scale": 0.0, "thrust_shift_n": float("nan")}
            return MotorThrusts(w.time_s, self._hover.copy(), True)
        lo, hi = self._lo, self._hi
        f = [ct * thrust + cx * tx + cy * ty + cz * tz for ct, cx, cy, cz in self._cols]
        ok = True
        for i, fi in enumerate(f):
            if fi < lo[i] or fi > hi[i]:
                ok = False
                break
        if ok:
            self.last_report = self._unsat
            return MotorThrusts(w.time_s, np.array(f), False)
        f, rp_scale, yaw_scale, shift = self._desaturate(thrust, tx, ty, tz)
        saturated = rp_scale < 1.0 - 1e-9 or yaw_scale < 1.0 - 1e-9 or abs(shift) > 1e-9
        self.last_report = {"rp_scale": rp_scale, "yaw_scale": yaw_scale, "thrust_shift_n": shift}
        if saturated:
            self.saturation_count += 1
        return MotorThrusts(w.time_s, np.array(f), bool(saturated))

    def _desaturate(self, thrust: float, tx: float, ty: float, tz: float) -> tuple[list[float], float, float, float]:
        lo, hi, n = self._lo, self._hi, len(self._cols)
        c = [col[0] for col in self._cols]
        f0 = [ci * thrust for ci in c]
        f_rp = [cx * tx + cy * ty for _ct, cx, cy, _cz in self._cols]
        # 1. Largest roll/pitch scale s in [0, 1] for which a collective shift δ (along the thrust column c,
        #    which changes T by δ and no torque) fits every rotor:
        #    a_i - s·r_i <= δ <= b_j - s·r_j for all i, j, with a = (lo - f0)/c, b = (hi - f0)/c, r = f_rp/c,
        #    and δ <= δ_up (the boost limit).
        a = [(lo[i] - f0[i]) / c[i] for i in range(n)]
        b = [(hi[i] - f0[i]) / c[i] for i in range(n)]
        r = [f_rp[i] / c[i] for i in range(n)]
        d_up = self.max_thrust_boost * max(thrust, 0.0)
        s = 1.0
        for i in range(n):
            ai, ri = a[i], r[i]
            if -ri > _EPS and (d_up - ai) / -ri < s:
                s = (d_up - ai) / -ri
            for j in range(n):
                coef = r[j] - ri
                if coef > _EPS and (b[j] - ai) / coef < s:
                    s = (b[j] - ai) / coef
        s = min(max(s, 0.0), 1.0)
        d_lo = max(a[i] - s * r[i] for i in range(n))
        d_hi = min(b[i] - s * r[i] for i in range(n))
        if d_lo > d_hi:  # numerical corner: split the difference (the final clip keeps every rotor in range)
            shift = 0.5 * (d_lo + d_hi)
        else:  # as little thrust change as possible; past the boost only where a rotor limit forces it
            shift = min(max(0.0, d_lo), d_hi)
        f1 = [f0[i] + shift * c[i] + s * f_rp[i] for i in range(n)]
        # 2. Yaw in the room left, without moving thrust or roll/pitch.
        k = 1.0
        for i, (_ct, _cx, _cy, cz) in enumerate(self._cols):
            fy = cz * tz
            if fy > _EPS:
                k = min(k, (hi[i] - f1[i]) / fy)
            elif fy < -_EPS:
                k = min(k, (lo[i] - f1[i]) / fy)
        k = min(max(k, 0.0), 1.0)
        f = [min(max(f1[i] + k * self._cols[i][3] * tz, lo[i]), hi[i]) for i in range(n)]
        return f, s, k, shift
