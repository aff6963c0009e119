"""Model analysis of seed 000 §1.2-1.9: linearization, controllability, observability, decoupling, scaling."""

from quadlink.analysis.model import analyze_model

__all__ = ["analyze_model"]
