"""The world around the vehicle: gravity, ISA atmosphere, the earth's magnetic field, wind.

* ``isa(altitude_m)``: International Standard Atmosphere (ISO 2533) troposphere and lower stratosphere.
* ``earth_field_ned_gauss(lat_deg, lon_deg)``: a tilted-dipole model of the geomagnetic field (IGRF-13
  first-degree coefficients, epoch 2020) anchored to known elements at a reference location (default
  Zurich); ``field_from_elements`` builds a field from given intensity/inclination/declination.
* ``Wind``: constant NED wind + scheduled 1−cos gusts + optional Dryden turbulence (MIL-F-8785C shaping
  filters driven by a seeded generator inside the plant kernel, discretized exactly at the physics rate).

Ground (flat, at pd = 0) is handled by the plant (`sitl.plant`), with the constants of ``GroundConfig``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import cholesky, expm, solve_continuous_lyapunov

from sitl.config import ConfigError, from_table

GRAVITY_M_S2 = 9.80665

# ------------------------------------------------------------------------------------------ atmosphere
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_R_J_KG_K = 287.05287  # specific gas constant of dry air
ISA_TROPOPAUSE_M = 11000.0


def isa(altitude_m: float | np.ndarray) -> tuple:
    """(pressure [Pa], temperature [K], density [kg/m^3]) at geopotential altitude ``altitude_m`` (ISA).

    Troposphere T = T0 − L·h, p = p0·(T/T0)^(g/(R·L)); isothermal above 11 km (valid to 20 km).
    Scalars in, floats out; arrays in, arrays out.
    """
    h = np.asarray(altitude_m, dtype=float)
    expo = GRAVITY_M_S2 / (ISA_R_J_KG_K * ISA_LAPSE_K_M)
    h_trop = np.minimum(h, ISA_TROPOPAUSE_M)
    t = ISA_T0_K - ISA_LAPSE_K_M * h_trop
    p = ISA_P0_PA * (t / ISA_T0_K) ** expo
    above = h > ISA_TROPOPAUSE_M
    if np.any(above):
        p = np.where(above, p * np.exp(-GRAVITY_M_S2 * (h - ISA_TROPOPAUSE_M) / (ISA_R_J_KG_K * t)), p)
    rho = p / (ISA_R_J_KG_K * t)
    if np.ndim(altitude_m) == 0:
        return float(p), float(t), float(rho)
    return p, t, rho


def isa_altitude_m(pressure_pa: float | np.ndarray) -> float | np.ndarray:
    """Pressure altitude [m] for a static pressure [Pa] (inverse of ``isa`` in the troposphere)."""
    expo = ISA_R_J_KG_K * ISA_LAPSE_K_M / GRAVITY_M_S2
    h = ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (np.asarray(pressure_pa, dtype=float) / ISA_P0_PA) ** expo)
    return float(h) if np.ndim(pressure_pa) == 0 else h


# ------------------------------------------------------------------------------------ magnetic field
DEFAULT_LAT_DEG = 47.4  # Zurich
DEFAULT_LON_DEG = 8.5
# IGRF-13 (2020) degree-1 Gauss coefficients [nT]
_G10, _G11, _H11 = -29404.8, -1450.9, 4652.5


@dataclass(frozen=True)
class FieldReference:
    """Known field elements at one place (e.g. from the full IGRF/WMM) that anchor the dipole model."""

    lat_deg: float = DEFAULT_LAT_DEG
    lon_deg: float = DEFAULT_LON_DEG
    intensity_gauss: float = 0.48
    inclination_deg: float = 63.5
    declination_deg: float = 3.0


ZURICH = FieldReference()


def dipole_field_ned_gauss(lat_deg: float, lon_deg: float) -> np.ndarray:
    """Geomagnetic field (N, E, D) [gauss]: tilted dipole, IGRF-13 2020 degree-1 coefficients, at the surface.

    Alone it is off by up to ~15° in declination in Europe (Zurich: 0.49 G, 65.8°, −14°), which is why
    ``earth_field_ned_gauss`` anchors it to a reference.
    """
    th = math.radians(90.0 - lat_deg)  # colatitude
    ph = math.radians(lon_deg)
    c, s = math.cos(th), math.sin(th)
    gterm = _G11 * math.cos(ph) + _H11 * math.sin(ph)
    # B = -grad V with V = a·(a/r)²·[g10 cos θ + (g11 cos φ + h11 sin φ) sin θ], evaluated at r = a
    b_r = 2.0 * (_G10 * c + gterm * s)
    b_th = _G10 * s - gterm * c
    b_ph = _G11 * math.sin(ph) - _H11 * math.cos(ph)
    return np.array([-b_th, b_ph, -b_r]) * 1e-5  # north = -B_θ, east = B_φ, down = -B_r; nT -> gauss


def earth_field_ned_gauss(lat_deg: float = DEFAULT_LAT_DEG, lon_deg: float = DEFAULT_LON_DEG,
                          reference: FieldReference | None = ZURICH) -> np.ndarray:
    """Earth's magnetic field (N, E, D) [gauss] at a location.

    The tilted dipole (``dipole_field_ned_gauss``) with its elements corrected by their error at
    ``reference`` (intensity scaled, inclination and declination shifted): exact at the reference (default
    Zurich 47.4 N 8.5 E: 0.48 G, inclination 63.5°, declination 3°), a smooth approximation around it.
    ``reference=None`` gives the plain dipole.
    """
    dip = dipole_field_ned_gauss(lat_deg, lon_deg)
    if reference is None:
        return dip
    i_d, inc_d, dec_d = field_elements(dip)
    i_r, inc_r, dec_r = field_elements(dipole_field_ned_gauss(reference.lat_deg, reference.lon_deg))
    intensity = i_d * reference.intensity_gauss / i_r
    inc = float(np.clip(inc_d + reference.inclination_deg - inc_r, -90.0, 90.0))
    dec = dec_d + reference.declination_deg - dec_r
    return field_from_elements(intensity, inc, dec)


def field_from_elements(intensity_gauss: float, inclination_deg: float, declination_deg: float) -> np.ndarray:
    """Field (N, E, D) [gauss] from total intensity, inclination (down positive) and declination (east positive)."""
    inc, dec = math.radians(inclination_deg), math.radians(declination_deg)
    h = intensity_gauss * math.cos(inc)
    return np.array([h * math.cos(dec), h * math.sin(dec), intensity_gauss * math.sin(inc)])


def field_elements(field_ned_gauss: np.ndarray) -> tuple[float, float, float]:
    """(intensity [G], inclination [deg], declination [deg]) of a NED field vector."""
    n, e, d = (float(v) for v in field_ned_gauss)
    return math.sqrt(n * n + e * e + d * d), math.degrees(math.atan2(d, math.hypot(n, e))), math.degrees(
        math.atan2(e, n))


# ------------------------------------------------------------------------------------------------ wind
@dataclass(frozen=True)
class Gust:
    """A discrete 1−cos gust: wind += A·½(1 − cos(2π(t − start)/duration)) for start ≤ t ≤ start + duration."""

    start_s: float
    duration_s: float
    amplitude_ned_m_s: tuple[float, float, float]

    def __post_init__(self) -> None:
        if not self.duration_s > 0:
            raise ValueError(f"gust duration_s must be > 0, got {self.duration_s}")
        if len(self.amplitude_ned_m_s) != 3:
            raise ValueError("gust amplitude_ned_m_s must have 3 components (N, E, D)")
        object.__setattr__(self, "amplitude_ned_m_s", tuple(float(a) for a in self.amplitude_ned_m_s))


@dataclass(frozen=True)
class Turbulence:
    """Dryden turbulence (MIL-F-8785C form) on the NED axes: N longitudinal, E lateral, D vertical.

    H_u(s) = σ_h·√(2L_h/(πV))/(1 + (L_h/V)s);  H_v, H_w(s) = σ·√(L/(πV))·(1 + √3(L/V)s)/(1 + (L/V)s)²,
    with V the mean airspeed the frozen turbulence field is swept past at. The filters are normalized so the
    stationary standard deviations are exactly σ_h, σ_h, σ_v.
    """

    sigma_h_m_s: float = 1.0
    sigma_v_m_s: float = 0.5
    length_h_m: float = 50.0
    length_v_m: float = 10.0
    airspeed_m_s: float = 5.0

    def __post_init__(self) -> None:
        for k in ("sigma_h_m_s", "sigma_v_m_s"):
            if getattr(self, k) < 0:
                raise ValueError(f"turbulence {k} must be >= 0")
        for k in ("length_h_m", "length_v_m", "airspeed_m_s"):
            if not getattr(self, k) > 0:
                raise ValueError(f"turbulence {k} must be > 0")

    def discretize(self, dt_s: float) -> np.ndarray:
        """Exact discretization at ``dt_s`` as a (3, 10) table, one row per NED axis.

        Row ``[a11, a12, a21, a22, l11, l21, l22, c1, c2, order]``: x⁺ = A·x + L·n with n ~ N(0, I₂) (Van Loan),
        output c1·x1 + c2·x2 (a first-order axis uses x1 only).
        """
        tab = np.zeros((3, 10))
        axes = ((self.sigma_h_m_s, self.length_h_m, 1), (self.sigma_h_m_s, self.length_h_m, 2),
                (self.sigma_v_m_s, self.length_v_m, 2))
        v = self.airspeed_m_s
        for k, (sigma, length, order) in enumerate(axes):
            tau = length / v
            if order == 1:
                A = np.array([[-1.0 / tau, 0.0], [0.0, -1.0]])
                B = np.array([[1.0], [0.0]])
                C = np.array([1.0, 0.0])
            else:
                # (1 + √3 τ s)/(1 + τ s)^2 in controllable canonical form
                a1, a0 = 2.0 / tau, 1.0 / tau**2
                A = np.array([[0.0, 1.0], [-a0, -a1]])
                B = np.array([[0.0], [1.0]])
                C = np.array([a0, math.sqrt(3.0) * tau * a0])
            P = solve_continuous_lyapunov(A, -B @ B.T)
            var = float(C @ P @ C)
            C = C * (sigma / math.sqrt(var)) if sigma > 0 else C * 0.0
            # Van Loan: discrete process noise covariance of the unit-intensity white noise input
            n = 2
            M = np.zeros((2 * n, 2 * n))
            M[:n, :n] = -A
            M[:n, n:] = B @ B.T
            M[n:, n:] = A.T
            E = expm(M * dt_s)
            Ad = E[n:, n:].T
            Qd = Ad @ E[:n, n:]
            Qd = 0.5 * (Qd + Qd.T)
            if order == 1:
                Qd[1, 1] = 1.0  # unused state; keeps the factorization defined
                Qd[0, 1] = Qd[1, 0] = 0.0
            L = cholesky(Qd + 1e-30 * np.eye(2), lower=True)
            if order == 1:
                L[1, :] = 0.0
            tab[k] = [Ad[0, 0], Ad[0, 1], Ad[1, 0], Ad[1, 1], L[0, 0], L[1, 0], L[1, 1], C[0], C[1],
                      float(order)]
        return tab

    def stationary_cov(self) -> list[np.ndarray]:
        """Stationary state covariance of each axis filter (before output scaling), for the initial draw."""
        out = []
        v = self.airspeed_m_s
        for length, order in ((self.length_h_m, 1), (self.length_h_m, 2), (self.length_v_m, 2)):
            tau = length / v
            if order == 1:
                out.append(np.diag([tau / 2.0, 0.0]))
            else:
                a1, a0 = 2.0 / tau, 1.0 / tau**2
                A = np.array([[0.0, 1.0], [-a0, -a1]])
                B = np.array([[0.0], [1.0]])
                out.append(solve_continuous_lyapunov(A, -B @ B.T))
        return out


@dataclass(frozen=True)
class Wind:
    """Wind in NED [m/s]: constant + scheduled gusts + optional Dryden turbulence.

    ``mean_ned(t)`` gives the deterministic part; the plant adds the turbulence it integrates (seeded).
    """

    constant_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gusts: tuple[Gust, ...] = field(default_factory=tuple)
    turbulence: Turbulence | None = None

    def __post_init__(self) -> None:
        c = np.asarray(self.constant_ned_m_s, dtype=float)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError("wind constant_ned_m_s must be 3 finite numbers (N, E, D)")
        object.__setattr__(self, "gusts", tuple(self.gusts))

    @classmethod
    def from_dict(cls, table: dict | None, where: str = "wind") -> Wind:
        """Strict construction from a TOML-like table::

            constant_ned_m_s = [3.0, 0.0, 0.0]
            gusts = [{start_s = 2.0, duration_s = 1.0, amplitude_ned_m_s = [0.0, 4.0, 0.0]}]
            turbulence = {sigma_h_m_s = 1.0, sigma_v_m_s = 0.5}

        Unknown keys raise ``sitl.config.ConfigError`` naming them.
        """
        t = dict(table or {})
        unknown = sorted(set(t) - {"constant_ned_m_s", "gusts", "turbulence"})
        if unknown:
            raise ConfigError(f"unknown key '{where}.{unknown[0]}' (known keys: constant_ned_m_s, gusts, turbulence)")
        gusts = []
        for i, g in enumerate(t.get("gusts", [])):
            try:
                gusts.append(from_table(Gust, g, f"{where}.gusts[{i}]"))
            except ValueError as exc:
                raise ConfigError(f"{where}.gusts[{i}]: {exc}") from None
        turb = None
        if t.get("turbulence") is not None:
            try:
                turb = from_table(Turbulence, t["turbulence"], f"{where}.turbulence")
            except ConfigError:
                raise
            except ValueError as exc:
                raise ConfigError(f"{where}.turbulence: {exc}") from None
        try:
            return cls(constant_ned_m_s=tuple(t.get("constant_ned_m_s", (0.0, 0.0, 0.0))), gusts=tuple(gusts),
                       turbulence=turb)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}.constant_ned_m_s: {exc}") from None

    def gust_table(self) -> np.ndarray:
        """(k, 5) table [start, duration, A_n, A_e, A_d] for the kernel (one dummy row when there are none)."""
        if not self.gusts:
            return np.array([[0.0, 1.0, 0.0, 0.0, 0.0]])
        return np.array([[g.start_s, g.duration_s, *g.amplitude_ned_m_s] for g in self.gusts], dtype=float)

    def mean_ned(self, t_s: float | np.ndarray) -> np.ndarray:
        """Constant + gusts at time(s) ``t_s``: (3,) for a scalar, (N, 3) for an array."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        out = np.tile(np.asarray(self.constant_ned_m_s, dtype=float), (t.size, 1))
        for g in self.gusts:
            x = (t - g.start_s) / g.duration_s
            shape = np.where((x >= 0) & (x <= 1), 0.5 * (1.0 - np.cos(2 * np.pi * x)), 0.0)
            out += shape[:, None] * np.asarray(g.amplitude_ned_m_s, dtype=float)
        return out[0] if np.ndim(t_s) == 0 else out
