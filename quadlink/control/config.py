"""Controller configuration: dataclasses filled from ``quadlink/config/controller.toml`` (strict keys).

The shipped file holds the defaults; a user table (``make_controller(..., config={...})`` or a TOML
file) overrides any subset, section by section. Unknown sections or keys raise
``sitl.config.ConfigError`` naming the key (``sitl.config.from_table``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from sitl.config import ConfigError, from_table

SECTIONS = ("common", "lqr", "pd", "pid")


@dataclass(frozen=True)
class CommonConfig:
    """Settings every controller shares (setpoint clamps, tilt compensation, integrator anti-windup)."""

    max_tilt_deg: float = 35.0
    max_height_error_m: float = 0.4
    max_climb_rate_m_s: float = 2.0
    integrate_above_m: float = 0.03
    integrate_below_vz_m_s: float = 0.1
    integrate_below_rate_deg_s: float = 5.0
    integral_limit_fraction: float = 0.5


@dataclass(frozen=True)
class LqrConfig:
    """Bryson's-rule weights of the LQR (maximum acceptable deviations and input fractions)."""

    discrete: bool = True
    max_height_m: float = 0.3
    max_angle_deg: float = 7.0
    max_yaw_deg: float = 15.0
    max_vz_m_s: float = 0.6
    max_rate_deg_s: float = 120.0
    max_yaw_rate_deg_s: float = 60.0
    max_int_height_m_s: float = 0.15
    max_int_yaw_rad_s: float = 0.2
    thrust_fraction: float = 0.5
    torque_fraction: float = 0.5
    actuator_lag: bool = True
    actuator_time_constant_s: float = 0.0


@dataclass(frozen=True)
class PdConfig:
    """Seed 000 PD: the double real pole per channel [rad/s]."""

    pole_height_rad_s: float = 4.0
    pole_attitude_rad_s: float = 25.0
    pole_yaw_rad_s: float = 5.0


@dataclass(frozen=True)
class PidConfig:
    """Beard §7.2-7.3 successive loop closure."""

    step_height_m: float = 1.0
    step_attitude_deg: float = 20.0
    step_yaw_deg: float = 30.0
    damping_ratio: float = 0.9
    integral_zero_ratio: float = 10.0
    saturation_fraction: float = 1.0


@dataclass(frozen=True)
class ControllerConfig:
    """All sections of ``controller.toml``."""

    common: CommonConfig
    lqr: LqrConfig
    pd: PdConfig
    pid: PidConfig


_CLASSES = {"common": CommonConfig, "lqr": LqrConfig, "pd": PdConfig, "pid": PidConfig}


def default_table() -> dict[str, dict[str, Any]]:
    """The shipped ``quadlink/config/controller.toml`` as a dict of sections."""
    text = (resources.files("quadlink") / "config" / "controller.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def load_table(path: str | Path) -> dict[str, dict[str, Any]]:
    """A user controller TOML file (any subset of the sections); ConfigError if it is not valid TOML."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"controller config {path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"controller config {path}: {exc.strerror}") from None


def _check_values(obj: Any, where: str) -> None:
    """Booleans where the default is a boolean, finite positive numbers elsewhere (ConfigError naming the key)."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if isinstance(f.default, bool):
            if not isinstance(value, bool):
                raise ConfigError(f"{where}.{f.name}: must be true or false, got {value!r}")
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where}.{f.name}: must be a finite number, got {value!r}")
        if value < 0 or (value == 0 and f.name not in ("integrate_above_m", "actuator_time_constant_s")):
            raise ConfigError(f"{where}.{f.name}: must be > 0, got {value!r}")


def load_config(overrides: dict[str, Any] | str | Path | None = None) -> ControllerConfig:
    """Defaults from ``controller.toml`` with ``overrides`` applied key by key.

    ``overrides``: a dict of sections (``{"lqr": {"max_height_m": 0.2}}``, e.g. a log's metadata), the
    path of a controller TOML file, or None.
    """
    table = default_table()
    if isinstance(overrides, (str, Path)):
        overrides = load_table(overrides)
    overrides = overrides or {}
    if not isinstance(overrides, dict):
        raise ConfigError("controller config: must be a table of sections")
    for sec, sub in overrides.items():
        if sec not in _CLASSES:
            raise ConfigError(f"unknown key 'controller.{sec}' (known sections: {', '.join(SECTIONS)})")
        if not isinstance(sub, dict):
            raise ConfigError(f"controller.{sec}: must be a table")
        table.setdefault(sec, {}).update(sub)
    out = {}
    for sec, cls in _CLASSES.items():
        obj = from_table(cls, table.get(sec), f"controller.{sec}")
        _check_values(obj, f"controller.{sec}")
        out[sec] = obj
    return ControllerConfig(**out)
