"""Fast constructors for the frozen, slotted sample dataclasses the control chain emits every tick.

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__`` (~1 µs for three fields);
these build the same object (same class, same field values, equal and picklable as usual) by
``__new__`` and the slots' own setters, in about half that. Only for plain slotted dataclasses without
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
    if len(fields) != len(dataclasses.fields(cls)) or len(fields) not in (2, 3):
        return cls
    setters = [getattr(cls, f.name).__set__ for f in fields]
    new = object.__new__
    if len(fields) == 2:
        s0, s1 = setters

        def make2(a: Any, b: Any) -> Any:
            obj = new(cls)
            s0(obj, a)
            s1(obj, b)
            return obj

        return make2
    s0, s1, s2 = setters

    def make3(a: Any, b: Any, c: Any) -> Any:
        obj = new(cls)
        s0(obj, a)
        s1(obj, b)
        s2(obj, c)
        return obj

    return make3
