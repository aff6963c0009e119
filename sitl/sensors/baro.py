"""Simulated barometer: ISA static pressure and temperature at the vehicle's altitude, noise, slow drift.

Altitude AMSL h = home_alt_m - pd. Pressure and temperature are the ISA's, ``sitl.environment.isa``
(troposphere T = T0 - L·h, p = p0·(1 - L·h/T0)^(g·M/(R·L)), isothermal above 11 km).

p_meas = p + offset + d_k + σ_p·n_k, where d is a first-order Gauss-Markov drift
d_k = a·d_{k-1} + σ_d·√(1-a²)·w_k, a = exp(-Δt/τ), started from its stationary distribution.
``pressure_altitude_m`` is the altitude AMSL that the measured pressure implies in the ISA
(``sitl.environment.isa_altitude_m``, what an autopilot computes from the reading), so drift and
noise show up in it as altitude error.

Defaults: a TE MS5611 class part (the Pixhawk barometer); σ_p = 1.2 Pa per sample is its RMS
resolution at OSR 4096 (0.012 mbar, as I know the datasheet), which is ~0.1 m of altitude. The drift
(σ 5 Pa ≈ 0.4 m, τ 100 s) is a typical figure for thermal/airflow drift, not a datasheet number.
Home altitude 488 m AMSL is PX4 SITL's default home (Zurich); the suite takes it from the GPS home
unless ``home_alt_m`` is set here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.environment import (
    GRAVITY_M_S2,
    ISA_LAPSE_K_M,
    ISA_P0_PA,
    ISA_R_J_KG_K,
    ISA_T0_K,
    ISA_TROPOPAUSE_M,
    isa,
    isa_altitude_m,
)
from sitl.samples import PD, BaroSample, TruthBatch, TruthState
from sitl.sensors import _kernels as K
from sitl.sensors._common import (
    BLOCK_ROWS,
    Sensor,
    SharedStream,
    check_finite,
    check_nonnegative,
    check_positive,
    slot_setters,
)

_EXP = GRAVITY_M_S2 / (ISA_R_J_KG_K * ISA_LAPSE_K_M)  # as in sitl.environment.isa
_INV_EXP = ISA_R_J_KG_K * ISA_LAPSE_K_M / GRAVITY_M_S2  # as in sitl.environment.isa_altitude_m


def _isa_scalar(altitude_m: float) -> tuple[float, float]:
    """(p [Pa], T [K]) of ``sitl.environment.isa`` for one altitude, in plain floats (the per-event path;
    numpy's scalar overhead would cost 10× the arithmetic). Defers to ``isa`` above the troposphere."""
    if not altitude_m <= ISA_TROPOPAUSE_M:
        p, t, _ = isa(altitude_m)
        return p, t
    t = ISA_T0_K - ISA_LAPSE_K_M * altitude_m
    return ISA_P0_PA * (t / ISA_T0_K) ** _EXP, t


def _pressure_altitude_scalar(pressure_pa: float) -> float:
    """``sitl.environment.isa_altitude_m`` for one pressure, in plain floats (NaN for p <= 0)."""
    if not pressure_pa > 0:
        return math.nan
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (pressure_pa / ISA_P0_PA) ** _INV_EXP)


_BARO_SET = slot_setters(BaroSample)


@dataclass(frozen=True)
class BaroConfig:
    """``[sensors.baro]``: rate, home altitude AMSL, noise, offset, Gauss-Markov drift."""

    rate_hz: float = 50.0
    home_alt_m: float = 488.0
    pressure_noise_pa: float = 1.2
    temperature_noise_k: float = 0.01
    pressure_offset_pa: float = 0.0
    temperature_offset_k: float = 0.0
    drift_sigma_pa: float = 5.0
    drift_tau_s: float = 100.0


BARO_DTYPE = np.dtype(
    [
        ("time_s", "f8"),
        ("pressure_hpa", "f8"),
        ("temperature_c", "f8"),
        ("pressure_altitude_m", "f8"),
        ("truth_pressure_hpa", "f8"),
        ("truth_alt_m", "f8"),
    ]
)


class Baro(Sensor[BaroConfig]):
    """Barometer; ``poll``/``measure`` give BaroSample, ``sample_batch`` a BARO_DTYPE array."""

    config_cls = BaroConfig
    default_name = "baro"
    dtype = BARO_DTYPE

    def _validate(self, cfg: BaroConfig) -> None:
        w = self.where
        check_positive(cfg, w, ("rate_hz", "drift_tau_s"))
        check_nonnegative(cfg, w, ("pressure_noise_pa", "temperature_noise_k", "drift_sigma_pa"))
        check_finite(cfg, w, ("home_alt_m", "pressure_offset_pa", "temperature_offset_k"))

    def _derive(self) -> None:
        c = self.config
        self._a = math.exp(-1.0 / (c.rate_hz * c.drift_tau_s))
        self._q = c.drift_sigma_pa * math.sqrt(1.0 - self._a * self._a)
        if not hasattr(self, "_pk"):  # packed parameters, drift state and noise block of the compiled per-event path
            self._pk = np.zeros(K.BARO_SIZE)
            self._cur = np.zeros(1, dtype=np.int64)
            self._out = np.empty(4)
        pk = self._pk
        pk[K.BARO_A], pk[K.BARO_Q], pk[K.BARO_HOME] = self._a, self._q, c.home_alt_m
        pk[K.BARO_POFF], pk[K.BARO_PSIG] = c.pressure_offset_pa, c.pressure_noise_pa
        pk[K.BARO_TOFF], pk[K.BARO_TSIG] = c.temperature_offset_k, c.temperature_noise_k
        pk[K.BARO_T0], pk[K.BARO_L], pk[K.BARO_P0] = ISA_T0_K, ISA_LAPSE_K_M, ISA_P0_PA
        pk[K.BARO_EXP], pk[K.BARO_INV_EXP], pk[K.BARO_TROP] = _EXP, _INV_EXP, ISA_TROPOPAUSE_M

    def _init_state(self) -> None:
        self._drift = float(self.config.drift_sigma_pa * self._rngs[0].standard_normal())
        # pressure noise, temperature noise, drift innovation
        self._noise = SharedStream(self._rngs[1], self._pk[K.BARO_NOISE:].reshape(BLOCK_ROWS, 3), self._cur, 0)

    @property
    def _drift(self) -> float:
        """The drift state [Pa], kept in the packed buffer of the compiled path."""
        return float(self._pk[K.BARO_DRIFT])

    @_drift.setter
    def _drift(self, value: float) -> None:
        self._pk[K.BARO_DRIFT] = value

    @property
    def drift_pa(self) -> float:
        """Current drift state [Pa] (truth, for tests)."""
        return self._drift

    def _finish(self, alt: np.ndarray, drift: np.ndarray, z: np.ndarray):
        c = self.config
        p, t, _ = isa(alt)
        pm = p + c.pressure_offset_pa + drift + c.pressure_noise_pa * z[:, 0]
        tm = t + c.temperature_offset_k + c.temperature_noise_k * z[:, 1] - 273.15
        return p, pm, tm

    def measure(self, truth: TruthState) -> BaroSample:
        """One BaroSample: one compiled call (``_kernels.baro_measure``, the scalar formulas of ``_measure_py``);
        altitudes outside the troposphere (or NaN) take ``_measure_py``."""
        out = self._out
        pd = truth.state.item(PD)
        code = K.baro_measure(pd, self._pk, self._cur, out)
        if code == -1:  # noise block used up: draw the next
            self._noise.refill()
            code = K.baro_measure(pd, self._pk, self._cur, out)
        if code != 0:
            return self._measure_py(truth)
        pm_hpa, tm, alt_m, p_hpa = out.tolist()
        if _BARO_SET is None:
            return BaroSample(truth.time_s, pm_hpa, tm, alt_m, p_hpa)
        s_t, s_p, s_temp, s_alt, s_tp = _BARO_SET
        smp = object.__new__(BaroSample)
        s_t(smp, truth.time_s)
        s_p(smp, pm_hpa)
        s_temp(smp, tm)
        s_alt(smp, alt_m)
        s_tp(smp, p_hpa)
        return smp

    def _measure_py(self, truth: TruthState) -> BaroSample:
        """One BaroSample in plain Python floats (the reference form of the compiled path; same formulas as the
        batch path)."""
        c = self.config
        z = self._noise.row()
        self._drift = self._a * self._drift + self._q * z[2]
        p, t = _isa_scalar(c.home_alt_m - float(truth.state[PD]))
        pm = p + c.pressure_offset_pa + self._drift + c.pressure_noise_pa * z[0]
        tm = t + c.temperature_offset_k + c.temperature_noise_k * z[1] - 273.15
        alt_m = _pressure_altitude_scalar(pm)
        return BaroSample(
            time_s=truth.time_s, pressure_hpa=pm / 100.0, temperature_c=tm, pressure_altitude_m=alt_m,
            truth_pressure_hpa=p / 100.0,
        )

    def _measure_rows(self, batch: TruthBatch, idx: np.ndarray) -> np.ndarray:
        n = idx.size
        out = np.empty(n, dtype=BARO_DTYPE)
        if n == 0:
            return out
        z = self._noise.take(n)
        from scipy.signal import lfilter  # the batch path only: scipy.signal takes ~1 s to import

        drift = lfilter([self._q], [1.0, -self._a], z[:, 2], zi=[self._a * self._drift])[0]
        self._drift = float(drift[-1])
        alt = self.config.home_alt_m - batch.state[idx, PD]
        p, pm, tm = self._finish(alt, drift, z)
        out["time_s"] = batch.time_s[idx]
        out["pressure_hpa"] = pm / 100.0
        out["temperature_c"] = tm
        out["pressure_altitude_m"] = isa_altitude_m(np.where(pm > 0, pm, np.nan))
        out["truth_pressure_hpa"] = p / 100.0
        out["truth_alt_m"] = alt
        return out

    def to_samples(self, arr: np.ndarray) -> list[BaroSample]:
        return [
            BaroSample(
                time_s=float(r["time_s"]), pressure_hpa=float(r["pressure_hpa"]),
                temperature_c=float(r["temperature_c"]),
                pressure_altitude_m=float(r["pressure_altitude_m"]), truth_pressure_hpa=float(r["truth_pressure_hpa"]),
            )
            for r in arr
        ]
