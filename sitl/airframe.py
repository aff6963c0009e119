"""Airframe definition: mass, inertia, rotor geometry, motor model, aerodynamics; TOML loading and validation.

One definition serves the plant (`sitl.plant`), the identification (`calibration`) and the controller
(`quadlink.control`). The rigid-body model is seed 000 Eq. 1 with the full inertia matrix (Θ13 ≠ 0
allowed) and Beard eqs. 16-19; the rotor moments generalize seed 000's ΣM and Beard §3's mixing
matrix 𝓜 to any rotor positions:

    F_i along -z_b at r_i:   τ_i = r_i × (0, 0, -F_i) + s_i·γ·F_i·ẑ_b

with s_i = +1 for a rotor spinning counter-clockwise seen from above (its reaction torque yaws the
body nose-right, +z in FRD) and -1 for clockwise.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from sitl.motors import MotorModel, MotorModelError

GRAVITY_M_S2 = 9.80665

_TOP_KEYS = {"name", "description", "body", "aero", "geometry", "rotor", "motor", "ground", "sensors"}
_BODY_KEYS = {"mass_kg", "inertia_kg_m2"}
_AERO_KEYS = {"rotor_drag_n_s_m", "frame_drag_n_s2_m2"}
_GEOM_KEYS = {"layout", "arm_length_m", "rotor_z_m"}
_ROTOR_KEYS = {"position_frd_m", "spin", "thrust_scale"}
_GROUND_KEYS = {"hard_landing_speed_m_s", "contact_stiffness_n_m", "contact_damping_n_s_m", "friction"}
_MOTOR_KEYS = {
    "poly", "a0", "a1", "b0", "sample_time_s", "time_constant_s", "static_gain", "pwm_min_us",
    "pwm_max_us", "spin_threshold_us", "gamma_m", "time_constant_down_s", "dead_time_s",
}


class AirframeError(ValueError):
    """An airframe file that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class GroundConfig:
    """Flat ground at pd = 0 (penalty contact, Coulomb-like friction)."""

    hard_landing_speed_m_s: float = 1.5
    contact_stiffness_n_m: float = 2000.0
    contact_damping_n_s_m: float = 120.0
    friction: float = 0.6


@dataclass(frozen=True)
class Airframe:
    """A multirotor: rigid body, rotors (any count), motor model, drag, ground, sensor overrides."""

    name: str
    mass_kg: float
    inertia_kg_m2: np.ndarray
    rotor_positions_frd_m: np.ndarray
    rotor_spin: np.ndarray
    motor: MotorModel
    thrust_scale: np.ndarray
    rotor_drag_n_s_m: float = 0.0
    frame_drag_n_s2_m2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ground: GroundConfig = field(default_factory=GroundConfig)
    sensors: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    source: str = "<memory>"
    gravity_m_s2: float = GRAVITY_M_S2

    @property
    def n_rotors(self) -> int:
        return int(self.rotor_positions_frd_m.shape[0])

    @property
    def hover_thrust_per_rotor_n(self) -> float:
        """F_i = m·g / n at hover (seed 000 Model Analysis, F_0 = m·g/4 for a quad)."""
        return self.mass_kg * self.gravity_m_s2 / self.n_rotors

    @property
    def max_total_thrust_n(self) -> float:
        return float(self.motor.max_thrust_n * np.sum(self.thrust_scale))

    @property
    def arm_length_m(self) -> float:
        """Mean horizontal distance of the rotors from the centre of mass."""
        return float(np.mean(np.hypot(self.rotor_positions_frd_m[:, 0], self.rotor_positions_frd_m[:, 1])))

    def allocation_matrix(self) -> np.ndarray:
        """The 4×n matrix mapping rotor thrusts F [N] to [T, τx, τy, τz] (T = ΣF along -z_b, τ in FRD).

        For a "+" quad in seed 000 order (1 front, 2 left, 3 back, 4 right) this is seed 000's
        (ΣF, l(F2-F4), -l(F3-F1), -(M1-M2+M3-M4)/F·F): seed 000 writes its moments in a body frame with
        y left and z up, so in FRD its pitch and yaw moments change sign; Beard §3's 𝓜 (order f, r, b, l)
        is the same matrix with k1 = 1, k2 = γ.
        """
        x, y = self.rotor_positions_frd_m[:, 0], self.rotor_positions_frd_m[:, 1]
        return np.vstack(
            [np.ones(self.n_rotors), -y, x, self.rotor_spin * self.motor.gamma_m]
        )

    def with_mass(self, mass_kg: float) -> Airframe:
        """A copy with another mass (e.g. the mass-mismatch scenario)."""
        return replace(self, mass_kg=float(mass_kg))


# --------------------------------------------------------------------------------------------- loading
def builtin_airframes() -> list[str]:
    """Names of the airframes shipped in ``sitl/airframes``."""
    return sorted(p.name[:-5] for p in resources.files("sitl.airframes").iterdir() if p.name.endswith(".toml"))


def resolve_airframe_path(name_or_path: str | Path) -> Path:
    """A path to an airframe TOML: an existing file, or the name of a built-in airframe."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    cand = resources.files("sitl.airframes") / f"{name_or_path}.toml"
    if cand.is_file():
        return Path(str(cand))
    raise AirframeError(
        f"airframe '{name_or_path}': no such file and no built-in airframe of that name "
        f"(built-in: {', '.join(builtin_airframes())})"
    )


DEFAULT_AIRFRAME = "quad_x_450"


def load_airframe(name_or_path: str | Path = DEFAULT_AIRFRAME) -> Airframe:
    """Load and validate an airframe TOML (a path or a built-in name); raises AirframeError naming the key."""
    path = resolve_airframe_path(name_or_path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise AirframeError(f"airframe {path}: not valid TOML: {exc}") from None
    return airframe_from_dict(data, source=str(path))


def _err(source: str, key: str, msg: str) -> AirframeError:
    return AirframeError(f"airframe {source}: key '{key}': {msg}")


def _check_keys(source: str, where: str, table: dict, allowed: set[str], required: set[str] = frozenset()):
    if not isinstance(table, dict):
        raise _err(source, where, "must be a table")
    for k in table:
        if k not in allowed:
            raise _err(source, f"{where}.{k}" if where else k, f"unknown key (allowed: {', '.join(sorted(allowed))})")
    for k in sorted(required):
        if k not in table:
            raise _err(source, f"{where}.{k}" if where else k, "missing")


def _number(source: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _err(source, key, f"must be a finite number, got {value!r}")
    return float(value)


def _layout_rotors(source: str, geom: dict) -> tuple[np.ndarray, np.ndarray]:
    """Rotor positions and spins for a named layout.

    "x": PX4 quad X order — 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.
    "+": seed 000 order — 1 front, 2 left, 3 back, 4 right; front/back CW, left/right CCW (Beard §3).
    """
    layout = geom.get("layout", "x")
    arm = _number(source, "geometry.arm_length_m", geom.get("arm_length_m", 0.225))
    if arm <= 0:
        raise _err(source, "geometry.arm_length_m", "must be > 0")
    z = _number(source, "geometry.rotor_z_m", geom.get("rotor_z_m", 0.0))
    if layout == "x":
        d = arm / math.sqrt(2.0)
        pos = [[d, d, z], [-d, -d, z], [d, -d, z], [-d, d, z]]
        spin = [1, 1, -1, -1]
    elif layout == "+":
        pos = [[arm, 0, z], [0, -arm, z], [-arm, 0, z], [0, arm, z]]
        spin = [-1, 1, -1, 1]
    else:
        raise _err(source, "geometry.layout", f"unknown layout {layout!r} (use 'x', '+', or [[rotor]] tables)")
    return np.array(pos, dtype=float), np.array(spin, dtype=float)


def airframe_from_dict(data: dict[str, Any], source: str = "<memory>") -> Airframe:
    """Validate a parsed airframe table and build the Airframe (see ``load_airframe``)."""
    _check_keys(source, "", data, _TOP_KEYS, {"name", "body", "motor"})
    body = data["body"]
    _check_keys(source, "body", body, _BODY_KEYS, _BODY_KEYS)
    mass = _number(source, "body.mass_kg", body["mass_kg"])
    if mass <= 0:
        raise _err(source, "body.mass_kg", f"must be > 0, got {mass}")
    try:
        J = np.array(body["inertia_kg_m2"], dtype=float)
    except (TypeError, ValueError):
        raise _err(source, "body.inertia_kg_m2", "must be a 3×3 array of numbers") from None
    if J.shape == (3,):
        J = np.diag(J)
    if J.shape != (3, 3) or not np.all(np.isfinite(J)):
        raise _err(source, "body.inertia_kg_m2", "must be a 3×3 matrix (or 3 principal moments)")
    if not np.allclose(J, J.T, rtol=1e-9, atol=1e-12):
        raise _err(source, "body.inertia_kg_m2", "must be symmetric")
    eig = np.linalg.eigvalsh(J)
    if eig[0] <= 0:
        raise _err(source, "body.inertia_kg_m2", f"must be positive definite (eigenvalues {eig})")
    if eig[2] > eig[0] + eig[1] + 1e-12:
        raise _err(source, "body.inertia_kg_m2", "principal moments violate the triangle inequality")

    motor_tab = data["motor"]
    _check_keys(source, "motor", motor_tab, _MOTOR_KEYS, {"poly"})
    poly = motor_tab["poly"]
    if not (isinstance(poly, list) and len(poly) == 4):
        raise _err(source, "motor.poly", "must be [p3, p2, p1, p0]")
    for k, v in motor_tab.items():
        if k != "poly" and v is not None:
            _number(source, f"motor.{k}", v)
    try:
        motor = MotorModel.from_dict(motor_tab)
    except (MotorModelError, TypeError) as exc:
        raise _err(source, "motor", str(exc)) from None
    problems = motor.check()
    if problems:
        key = problems[0].split()[0].rstrip(":")
        raise _err(source, f"motor.{key}", problems[0])

    if "rotor" in data:
        rotors = data["rotor"]
        if not isinstance(rotors, list) or len(rotors) < 3:
            raise _err(source, "rotor", "needs at least 3 [[rotor]] tables")
        pos, spin, scale = [], [], []
        for i, r in enumerate(rotors):
            _check_keys(source, f"rotor[{i}]", r, _ROTOR_KEYS, {"position_frd_m", "spin"})
            p = np.array(r["position_frd_m"], dtype=float)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise _err(source, f"rotor[{i}].position_frd_m", "must be [x, y, z] in metres")
            if r["spin"] not in ("cw", "ccw"):
                raise _err(source, f"rotor[{i}].spin", "must be 'cw' or 'ccw' (seen from above)")
            s = _number(source, f"rotor[{i}].thrust_scale", r.get("thrust_scale", 1.0))
            if not 0.5 <= s <= 1.5:
                raise _err(source, f"rotor[{i}].thrust_scale", "must lie in [0.5, 1.5]")
            pos.append(p)
            spin.append(1.0 if r["spin"] == "ccw" else -1.0)
            scale.append(s)
        positions, spins, scales = np.array(pos), np.array(spin), np.array(scale)
    else:
        geom = data.get("geometry", {})
        _check_keys(source, "geometry", geom, _GEOM_KEYS)
        positions, spins = _layout_rotors(source, geom)
        scales = np.ones(len(spins))

    aero = data.get("aero", {})
    _check_keys(source, "aero", aero, _AERO_KEYS)
    rotor_drag = _number(source, "aero.rotor_drag_n_s_m", aero.get("rotor_drag_n_s_m", 0.0))
    if rotor_drag < 0:
        raise _err(source, "aero.rotor_drag_n_s_m", "must be >= 0")
    frame_drag = np.array(aero.get("frame_drag_n_s2_m2", [0.0, 0.0, 0.0]), dtype=float)
    if frame_drag.shape != (3,) or np.any(frame_drag < 0):
        raise _err(source, "aero.frame_drag_n_s2_m2", "must be three non-negative numbers")

    ground_tab = data.get("ground", {})
    _check_keys(source, "ground", ground_tab, _GROUND_KEYS)
    for k, v in ground_tab.items():
        if _number(source, f"ground.{k}", v) < 0:
            raise _err(source, f"ground.{k}", "must be >= 0")
    ground = GroundConfig(**{k: float(v) for k, v in ground_tab.items()})

    sensors = data.get("sensors", {})
    if not isinstance(sensors, dict):
        raise _err(source, "sensors", "must be a table of sensor tables")

    af = Airframe(
        name=str(data["name"]),
        description=str(data.get("description", "")),
        mass_kg=mass,
        inertia_kg_m2=J,
        rotor_positions_frd_m=positions,
        rotor_spin=spins,
        motor=motor,
        thrust_scale=scales,
        rotor_drag_n_s_m=rotor_drag,
        frame_drag_n_s2_m2=frame_drag,
        ground=ground,
        sensors=sensors,
        source=source,
    )
    weight = mass * af.gravity_m_s2
    if af.max_total_thrust_n <= weight:
        raise _err(
            source,
            "body.mass_kg",
            f"hover needs {weight:.2f} N but the motors give at most {af.max_total_thrust_n:.2f} N",
        )
    return af
