"""Shared machinery of the simulated sensors: seeded random streams, the multi-rate schedule, config checks.

Randomness. Each sensor derives its generators (SFC64, the fastest numpy bit generator for normals)
from the run seed and its own name, ``SeedSequence([seed, crc32(name)])``, so adding or removing a
sensor never changes another sensor's stream. Within a sensor, independent streams (initial draws,
white noise, random walk, fault events) are children of that sequence, so turning a fault on does not
shift the noise.
A stream serves rows one at a time from a pre-drawn block (per-event path) or many at once (batch
path); numpy's Generator draws sequentially regardless of the requested shape, so both paths see the
same numbers and give the same samples for the same seed.

Schedule. A sensor at rate f samples on the grid t_k = k/f. Given truth at time t it emits a sample
when the grid index g = floor((t + EPS)·f) has reached its next index k_next, then sets
k_next = g + 1. The sample carries the truth's own time (no interpolation). The batch path applies
the same rule to the rows of a TruthBatch, so it picks the first row at or after each grid time (plain
decimation when the record rate is a multiple of the sensor rate).
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from typing import Any, ClassVar, Generic, TypeVar

import numpy as np

from sitl.config import ConfigError, from_table
from sitl.samples import TruthBatch, TruthState

EPS_S = 1e-9  # schedule tolerance [s]: truth within EPS_S before a grid time counts as at it
BLOCK_ROWS = 4096  # rows pre-drawn per refill of a per-event stream

C = TypeVar("C")


def sensor_seed_sequence(seed: int, name: str) -> np.random.SeedSequence:
    """The seed sequence of sensor ``name`` in a run seeded with ``seed`` (stable per name)."""
    return np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFFFFFF, zlib.crc32(name.encode())])


class Stream:
    """Rows of ``width`` standard normal (``kind="normal"``) or uniform [0, 1) draws from one generator."""

    __slots__ = ("_rng", "_width", "_normal", "_buf", "_rows", "_pos", "_block")

    def __init__(self, rng: np.random.Generator, width: int, kind: str = "normal", block: int = BLOCK_ROWS):
        self._rng, self._width, self._normal, self._block = rng, width, kind == "normal", block
        self._buf = np.empty((0, width))
        self._rows: list[list[float]] = []
        self._pos = 0

    def _draw(self, n: int) -> np.ndarray:
        shape = (n, self._width)
        return self._rng.standard_normal(shape) if self._normal else self._rng.random(shape)

    def one(self) -> list[float]:
        """The next row as a list of floats (served from a pre-drawn block: cheap in a Python loop)."""
        if self._pos >= self._buf.shape[0]:
            self._buf = self._draw(self._block)
            self._rows = self._buf.tolist()
            self._pos = 0
        row = self._rows[self._pos]
        self._pos += 1
        return row

    def take(self, n: int, lead: int = 0) -> np.ndarray:
        """The next ``n`` rows (the rest of the block first, then fresh draws) as an (lead + n, width) array.

        The first ``lead`` rows are left uninitialized for the caller (e.g. a random walk's initial value).
        """
        out = np.empty((lead + n, self._width))
        rest = self._buf[self._pos : self._pos + n]
        k = rest.shape[0]
        self._pos += k
        out[lead : lead + k] = rest
        if k < n:
            if self._normal:
                self._rng.standard_normal(out=out[lead + k :])
            else:
                self._rng.random(out=out[lead + k :])
        return out


class SharedStream(Stream):
    """A Stream whose current block is the caller's array ``buf`` (block rows, width), drawn into in place,
    and whose read position is ``cursor[index]`` (int64): a compiled function can read rows and advance the
    position itself. The numbers served are the same as a plain Stream's with the same generator and block."""

    __slots__ = ("_cur", "_ci")

    def __init__(self, rng: np.random.Generator, buf: np.ndarray, cursor: np.ndarray, index: int,
                 kind: str = "normal"):
        super().__init__(rng, buf.shape[1], kind, block=buf.shape[0])
        self._buf, self._cur, self._ci = buf, cursor, index
        self._rows = None
        cursor[index] = buf.shape[0]  # empty: the first read draws a block

    def refill(self) -> None:
        """Draw the next block into ``buf`` and rewind."""
        if self._normal:
            self._rng.standard_normal(out=self._buf)
        else:
            self._rng.random(out=self._buf)
        self._rows = None
        self._cur[self._ci] = 0

    def one(self) -> list[float]:
        i = int(self._cur[self._ci])
        if i >= self._block:
            self.refill()
            i = 0
        if self._rows is None:
            self._rows = self._buf.tolist()
        self._cur[self._ci] = i + 1
        return self._rows[i]

    def row(self) -> list[float]:
        """The next row as a list of floats, like ``one`` but without listing the whole block (for a sensor's
        plain-Python fallback next to its compiled path: no block of small lists for the garbage collector)."""
        i = int(self._cur[self._ci])
        if i >= self._block:
            self.refill()
            i = 0
        self._cur[self._ci] = i + 1
        return self._buf[i].tolist()

    def take(self, n: int, lead: int = 0) -> np.ndarray:
        out = np.empty((lead + n, self._width))
        i = int(self._cur[self._ci])
        rest = self._buf[i : i + n]
        k = rest.shape[0]
        self._cur[self._ci] = i + k
        out[lead : lead + k] = rest
        if k < n:
            if self._normal:
                self._rng.standard_normal(out=out[lead + k :])
            else:
                self._rng.random(out=out[lead + k :])
        return out


def slot_setters(cls: type) -> tuple | None:
    """The slot setters of a frozen slots dataclass, in field order, or None when it is not one (or has a
    ``__post_init__``). ``object.__new__(cls)`` and these setters build the same object as its ``__init__`` (which
    sets each field with ``object.__setattr__``) at a fraction of the cost: the per-event paths build one per sample."""
    names = tuple(f.name for f in dataclasses.fields(cls))
    if getattr(cls, "__slots__", None) != names or hasattr(cls, "__post_init__"):
        return None
    return tuple(getattr(cls, n).__set__ for n in names)


def check_finite(cfg: Any, where: str, names: tuple[str, ...]) -> None:
    for n in names:
        v = getattr(cfg, n)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"'{where}.{n}' must be a finite number, got {v!r}")


def check_nonnegative(cfg: Any, where: str, names: tuple[str, ...]) -> None:
    for n in names:
        v = getattr(cfg, n)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ConfigError(f"'{where}.{n}' must be a finite number >= 0, got {v!r}")


def check_positive(cfg: Any, where: str, names: tuple[str, ...]) -> None:
    check_nonnegative(cfg, where, names)
    for n in names:
        if getattr(cfg, n) <= 0:
            raise ConfigError(f"'{where}.{n}' must be > 0, got {getattr(cfg, n)!r}")


def check_probability(cfg: Any, where: str, names: tuple[str, ...]) -> None:
    check_nonnegative(cfg, where, names)
    for n in names:
        if getattr(cfg, n) > 1:
            raise ConfigError(f"'{where}.{n}' must lie in [0, 1], got {getattr(cfg, n)!r}")


def vec3(cfg: Any, where: str, name: str, nonnegative: bool = False) -> np.ndarray | None:
    """Config field ``name`` as a float 3-vector (None stays None); ConfigError naming the key if malformed."""
    v = getattr(cfg, name)
    if v is None:
        return None
    try:
        a = np.array(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        a = np.empty(0)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or (nonnegative and np.any(a < 0)):
        sign = "non-negative " if nonnegative else ""
        raise ConfigError(f"'{where}.{name}' must be three finite {sign}numbers, got {v!r}")
    return a


def rows_of(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``a[idx]``, as a cheap slice when ``idx`` is evenly spaced (plain decimation, the common case)."""
    if idx.size > 2:
        step = int(idx[1] - idx[0])
        if step > 0 and int(idx[-1]) == int(idx[0]) + step * (idx.size - 1) and np.all(np.diff(idx) == step):
            return a[int(idx[0]) : int(idx[-1]) + 1 : step]
    return a[idx]


def field_block(arr: np.ndarray, first: str, width: int) -> np.ndarray:
    """An (n, width) float64 view of ``width`` consecutive float64 values starting at field ``first`` of each record."""
    offset = arr.dtype.fields[first][1]
    assert offset + 8 * width <= arr.dtype.itemsize
    return np.ndarray((arr.shape[0], width), dtype=np.float64, buffer=arr, offset=offset,
                      strides=(arr.dtype.itemsize, 8))


def dcm_batch(quat_wxyz: np.ndarray) -> np.ndarray:
    """R_b^i (body FRD -> NED) for each row of an (n, 4) quaternion array, normalized (as sitl.rotations)."""
    with np.errstate(invalid="ignore", divide="ignore"):  # a zero quaternion gives NaN rows
        q = quat_wxyz / np.linalg.norm(quat_wxyz, axis=1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


class Sensor(Generic[C]):
    """Base of the simulated sensors: config, seeded streams, schedule, per-event and batch sampling.

    Subclasses set ``config_cls``, ``default_name``, ``dtype`` and implement ``_validate``,
    ``_init_state`` (initial random draws, once), ``_derive`` (cached constants from the config),
    ``measure`` (one sample from one TruthState) and ``_measure_rows`` (a structured array from rows
    of a TruthBatch), plus ``to_samples``.
    """

    config_cls: ClassVar[type]
    default_name: ClassVar[str]
    dtype: ClassVar[np.dtype]
    n_streams: ClassVar[int] = 4  # init, noise, walk, events

    def __init__(self, config: C | None = None, seed: int = 0, name: str | None = None):
        self.name = name or self.default_name
        self.config: C = config if config is not None else self.config_cls()
        self._validate(self.config)
        self._rngs = [np.random.Generator(np.random.SFC64(s))
                      for s in sensor_seed_sequence(seed, self.name).spawn(self.n_streams)]
        self._k_next = 0
        self._t_last: float | None = None
        self._owner: Any = None  # a SensorSuite caching this sensor's next due time (told of schedule changes)
        self._rate = float(self.config.rate_hz)  # type: ignore[attr-defined]
        self._derive()
        self._init_state()

    @classmethod
    def from_table(cls, table: dict[str, Any] | None, seed: int = 0, name: str | None = None) -> Sensor[C]:
        """Build from a TOML table (``[sensors.<name>]``); unknown keys raise ConfigError naming the key."""
        name = name or cls.default_name
        return cls(from_table(cls.config_cls, table, f"sensors.{name}"), seed=seed, name=name)

    # ----------------------------------------------------------------------------------- config
    @property
    def where(self) -> str:
        return f"sensors.{self.name}"

    def configure(self, **changes: Any) -> None:
        """Change config keys at run time (e.g. fault probabilities); unknown keys raise ConfigError.

        Noise streams, drawn biases and drift states carry on; an explicitly given bias replaces the
        current one. A rate change keeps the schedule continuous from the last sample.
        """
        current = {f.name: getattr(self.config, f.name) for f in dataclasses.fields(self.config) if f.init}
        new = from_table(self.config_cls, {**current, **changes}, self.where)
        self._validate(new)
        old, self.config = self.config, new
        self._rate = float(new.rate_hz)  # type: ignore[attr-defined]
        if self._t_last is not None and new.rate_hz != old.rate_hz:  # type: ignore[attr-defined]
            self._k_next = math.floor((self._t_last + EPS_S) * self._rate) + 1
        self._derive()
        self._on_configure(old, changes)
        if self._owner is not None:
            self._owner._schedule_changed()

    def _on_configure(self, old: C, changes: dict[str, Any]) -> None:
        """Hook: react to explicitly changed keys (default: nothing)."""

    def _validate(self, cfg: C) -> None:
        check_positive(cfg, self.where, ("rate_hz",))

    def _derive(self) -> None:
        raise NotImplementedError

    def _init_state(self) -> None:
        raise NotImplementedError

    # ---------------------------------------------------------------------------------- schedule
    @property
    def rate_hz(self) -> float:
        return self._rate

    @property
    def next_time_s(self) -> float:
        """Time of the next due sample [s]."""
        return self._k_next / self._rate

    def poll(self, truth: TruthState):
        """The sample due at ``truth.time_s`` (at most one), or None if none is due."""
        v = (truth.time_s + EPS_S) * self._rate
        if v < self._k_next:  # same test as floor(v) >= k_next in due_rows, without the floor
            return None
        self._k_next = math.floor(v) + 1
        self._t_last = truth.time_s
        if self._owner is not None:
            self._owner._schedule_changed()
        return self.measure(truth)

    def measure(self, truth: TruthState):
        """One sample from ``truth`` now, ignoring the schedule (advances the noise streams)."""
        raise NotImplementedError

    def due_rows(self, time_s: np.ndarray) -> np.ndarray:
        """Indices of the rows of ``time_s`` at which this sensor samples; advances the schedule."""
        g = np.floor((np.asarray(time_s, dtype=float) + EPS_S) * self._rate).astype(np.int64)
        mask = g >= self._k_next
        mask[1:] &= g[1:] > g[:-1]
        idx = np.flatnonzero(mask)
        if idx.size:
            self._k_next = int(g[idx[-1]]) + 1
            self._t_last = float(time_s[idx[-1]])
            if self._owner is not None:
                self._owner._schedule_changed()
        return idx

    def sample_batch(self, batch: TruthBatch) -> np.ndarray:
        """Samples at this sensor's rate from the rows of ``batch``, as a structured array (``dtype``)."""
        return self._measure_rows(batch, self.due_rows(batch.time_s))

    def _measure_rows(self, batch: TruthBatch, idx: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def to_samples(self, arr: np.ndarray) -> list:
        """Rows of a structured array from ``sample_batch`` as sample objects."""
        raise NotImplementedError
