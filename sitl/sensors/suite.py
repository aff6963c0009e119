"""SensorSuite: all simulated sensors of an airframe, each at its own rate, on one simulated clock.

Per-event path (closed loop): step the plant to ``suite.next_time_s``, then ``suite.poll(truth)``
returns the samples of every sensor due at ``truth.time_s`` (in the order of ``SENSOR_NAMES``).
Batch path (open loop, fast): ``suite.sample_batch(batch)`` returns one structured array per sensor;
``suite.samples_from_batch(name, arr)`` turns rows into sample objects. Both paths draw the same
random numbers in the same order, so for the same seed and truth they give the same samples, and
they may be mixed (the schedule, biases and drift states carry over).

Configuration comes from the airframe's ``[sensors.<name>]`` tables merged key by key with
``overrides`` ({"imu": {...}, ...}); unknown sensor names and unknown keys raise ConfigError naming
them. The GPS home (``[sensors.gps] home_lat_deg/home_lon_deg/home_alt_m``) is also the magnetometer's
location and the barometer's home altitude unless their tables set ``lat_deg``/``lon_deg``/``home_alt_m``.
Fault scenarios change keys at run time with ``suite.configure(name, **changes)``, e.g.
``suite.configure("rangefinder", dropout_prob=0.2, outlier_prob=0.05)`` or
``suite.configure("imu", spike_prob=0.01)``, or several at once with
``suite.set_faults(rangefinder={...}, imu={...})``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from sitl.airframe import Airframe
from sitl.config import ConfigError, from_table
from sitl.samples import BaroSample, GpsSample, ImuSample, MagSample, RangeSample, TruthBatch, TruthState
from sitl.sensors._common import EPS_S, Sensor
from sitl.sensors.baro import Baro
from sitl.sensors.gps import Gps, GpsConfig
from sitl.sensors.imu import Imu
from sitl.sensors.magnetometer import Magnetometer
from sitl.sensors.rangefinder import Rangefinder

SENSOR_CLASSES: dict[str, type[Sensor]] = {
    "imu": Imu,
    "rangefinder": Rangefinder,
    "baro": Baro,
    "magnetometer": Magnetometer,
    "gps": Gps,
}
SENSOR_NAMES = tuple(SENSOR_CLASSES)

Sample = ImuSample | RangeSample | BaroSample | MagSample | GpsSample


class SensorSuite:
    """The sensors of one run (see module docstring)."""

    def __init__(
        self,
        airframe: Airframe | None = None,
        seed: int = 0,
        overrides: dict[str, dict[str, Any]] | None = None,
        enabled: set[str] | None = None,
    ):
        tables = dict(airframe.sensors) if airframe is not None else {}
        overrides = dict(overrides or {})
        for where, names in (("sensors", tables), ("sensor overrides", overrides)):
            for n, t in names.items():
                if n not in SENSOR_CLASSES:
                    raise ConfigError(f"unknown sensor '{where}.{n}' (known: {', '.join(SENSOR_NAMES)})")
                if not isinstance(t, dict):
                    raise ConfigError(f"'{where}.{n}' must be a table of sensor settings")
        chosen = SENSOR_NAMES if enabled is None else tuple(n for n in SENSOR_NAMES if n in enabled)
        if enabled is not None and set(enabled) - set(SENSOR_NAMES):
            bad = sorted(set(enabled) - set(SENSOR_NAMES))[0]
            raise ConfigError(f"unknown sensor '{bad}' in enabled (known: {', '.join(SENSOR_NAMES)})")
        self.seed = int(seed)
        merged = {n: {**tables.get(n, {}), **overrides.get(n, {})} for n in SENSOR_NAMES}
        # one home: the GPS home (lat, lon, alt) is the magnetometer's location and the baro's home altitude
        # unless those tables set their own
        gps_defaults = GpsConfig()
        home = {k: merged["gps"].get(k, getattr(gps_defaults, k))
                for k in ("home_lat_deg", "home_lon_deg", "home_alt_m")}
        merged["magnetometer"].setdefault("lat_deg", home["home_lat_deg"])
        merged["magnetometer"].setdefault("lon_deg", home["home_lon_deg"])
        merged["baro"].setdefault("home_alt_m", home["home_alt_m"])
        self.sensors: dict[str, Sensor] = {}
        for n in SENSOR_NAMES:
            if n in chosen:
                self.sensors[n] = SENSOR_CLASSES[n].from_table(merged[n], seed=self.seed, name=n)
            else:  # still check the keys of a disabled sensor's table
                from_table(SENSOR_CLASSES[n].config_cls, merged[n], f"sensors.{n}")
        self._list = list(self.sensors.values())
        self._nt = [0.0] * len(self._list)  # next due time per sensor (== its next_time_s)
        self._next = math.inf
        for s in self._list:
            s._owner = self
        self._schedule_changed()

    def _schedule_changed(self) -> None:
        """Refresh the cached next due times (a sensor's schedule changed outside ``poll``)."""
        self._nt = [s.next_time_s for s in self._list]
        self._next = min(self._nt, default=math.inf)

    # ---------------------------------------------------------------------------------- access
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.sensors)

    def __getitem__(self, name: str) -> Sensor:
        try:
            return self.sensors[name]
        except KeyError:
            raise ConfigError(f"no sensor '{name}' in this suite (have: {', '.join(self.sensors)})") from None

    def __contains__(self, name: str) -> bool:
        return name in self.sensors

    @property
    def rates_hz(self) -> dict[str, float]:
        return {n: s.rate_hz for n, s in self.sensors.items()}

    def config_dict(self) -> dict[str, dict[str, Any]]:
        """The effective configuration of every sensor (plain values, tuples as lists: JSON-ready)."""
        return {
            n: {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(s.config).items()}
            for n, s in self.sensors.items()
        }

    # -------------------------------------------------------------------------------- run time
    def configure(self, name: str, **changes: Any) -> None:
        """Change config keys of sensor ``name`` at run time; unknown keys raise ConfigError naming them."""
        self[name].configure(**changes)

    def set_faults(self, **per_sensor: dict[str, Any]) -> None:
        """``set_faults(rangefinder={"dropout_prob": 0.2}, imu={"spike_prob": 0.01})``: configure several."""
        for name, changes in per_sensor.items():
            self.configure(name, **changes)

    # ------------------------------------------------------------------------------- per event
    @property
    def next_time_s(self) -> float:
        """Earliest time a sensor is due [s] (inf for an empty suite)."""
        return self._next

    def poll(self, truth: TruthState) -> list[Sample]:
        """Samples of every sensor due at ``truth.time_s`` (at most one per sensor).

        Same schedule arithmetic as ``Sensor.poll`` (inlined: this runs once per sensor event).
        """
        out = []
        t = truth.time_s
        v = t + EPS_S
        if v < self._next * (1.0 - 1e-12) - 1e-300:  # no sensor can be due (margin covers the rounding of k/f)
            return out
        nt = self._nt
        i = 0
        for s in self._list:
            r = s._rate
            g = v * r
            if g >= s._k_next:
                k = s._k_next = math.floor(g) + 1
                s._t_last = t
                nt[i] = k / r
                out.append(s.measure(truth))
            i += 1
        if out:
            self._next = min(nt)
        return out

    # ---------------------------------------------------------------------------------- batch
    def sample_batch(self, batch: TruthBatch) -> dict[str, np.ndarray]:
        """Per sensor name, a structured array of its samples at its rate from the rows of ``batch``."""
        return {n: s.sample_batch(batch) for n, s in self.sensors.items()}

    def samples_from_batch(self, name: str, arr: np.ndarray) -> list[Sample]:
        """Rows of sensor ``name``'s array from ``sample_batch`` as sample objects."""
        return self[name].to_samples(arr)
