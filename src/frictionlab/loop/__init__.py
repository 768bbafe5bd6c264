"""Closed loops (continuous time, CVODES) and their results."""

from .closed import Case, closed_loop_model, simulate
from .result import SimResult, tracking_metrics

__all__ = ["Case", "closed_loop_model", "simulate", "SimResult", "tracking_metrics"]
