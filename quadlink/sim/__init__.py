"""The in-process closed loop: plant -> sensors -> estimator -> controller -> mixer -> inverse -> plant.

Names load lazily so that ``quadlink --help`` does not import the whole control stack.
"""

from __future__ import annotations

import importlib
from typing import Any

_NAMES = {
    "ClosedLoop": "quadlink.sim.runner",
    "SimResult": "quadlink.sim.runner",
    "SCENARIOS": "quadlink.sim.scenarios",
    "Scenario": "quadlink.sim.scenarios",
    "make_scenario": "quadlink.sim.scenarios",
}

__all__ = list(_NAMES)


def __getattr__(name: str) -> Any:
    if name in _NAMES:
        return getattr(importlib.import_module(_NAMES[name]), name)
    raise AttributeError(f"module 'quadlink.sim' has no attribute {name!r}")
