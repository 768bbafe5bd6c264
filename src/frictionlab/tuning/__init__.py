"""Gain tuning by gradients through CVODES: the objective, its adjoint gradient, Ipopt
multi-start, held-out validation and the tuned scenario (docs/tune.md)."""

from .report import report_section, tuned_gains_section
from .tune import TuneResult, gradient_check, tune

__all__ = ["TuneResult", "gradient_check", "report_section", "tune", "tuned_gains_section"]
