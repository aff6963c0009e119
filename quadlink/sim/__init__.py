"""The in-process closed loop: plant -> sensors -> estimator -> controller -> mixer -> inverse -> plant."""

from quadlink.sim.runner import ClosedLoop, SimResult
from quadlink.sim.scenarios import SCENARIOS, Scenario, make_scenario

__all__ = ["ClosedLoop", "SimResult", "SCENARIOS", "Scenario", "make_scenario"]
