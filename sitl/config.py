"""Strict construction of config dataclasses from TOML tables: unknown keys are errors that name the key."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or key that cannot be used; the message names the key."""


def from_table(cls: type[T], table: dict[str, Any] | None, where: str) -> T:
    """Build dataclass ``cls`` from ``table``; unknown keys raise ConfigError naming ``where.key``.

    Lists are converted to tuples where the field default is a tuple.
    """
    table = dict(table or {})
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(table) - set(fields))
    if unknown:
        known = ", ".join(sorted(fields))
        raise ConfigError(f"unknown key '{where}.{unknown[0]}' (known keys: {known})")
    kwargs = {}
    for name, value in table.items():
        f = fields[name]
        default = f.default if f.default is not dataclasses.MISSING else None
        if isinstance(default, tuple) and isinstance(value, list):
            value = tuple(value)
        elif isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:  # missing required keys
        raise ConfigError(f"{where}: {exc}") from None
