"""Fast constructors for the frozen, slotted sample dataclasses built every tick (control chain, replay).

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__`` (~1 µs for three fields,
~3 µs for a Setpoint's seven); these build the same object (same class, same field values, equal and picklable
as usual) by ``__new__`` and the slots' own setters, in about a third of that: one generated function per
class, taking every field positionally. Only for plain slotted dataclasses without
``__post_init__`` or defaults to compute; anything else gets its ordinary constructor.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any


def fast_constructor(cls: type) -> Callable[..., Any]:
    """A positional constructor for ``cls`` taking every field in order (``cls`` itself if not eligible)."""
    if not dataclasses.is_dataclass(cls) or hasattr(cls, "__post_init__") or "__slots__" not in cls.__dict__:
        return cls
    fields = [f for f in dataclasses.fields(cls) if f.init]
    if len(fields) != len(dataclasses.fields(cls)) or not fields:
        return cls
    args = ", ".join(f"a{i}" for i in range(len(fields)))
    body = "".join(f"    s{i}(obj, a{i})\n" for i in range(len(fields)))
    ns: dict[str, Any] = {f"s{i}": getattr(cls, f.name).__set__ for i, f in enumerate(fields)}
    ns.update(new=object.__new__, cls=cls)
    exec(f"def make({args}):\n    obj = new(cls)\n{body}    return obj\n", ns)  # noqa: S102 - generated, no input
    return ns["make"]
