"""Gain tuning by gradients through CVODES: the objective, its adjoint gradient, Ipopt
multi-start, held-out validation and the tuned scenario (docs/tune.md)."""

from .tune import TuneResult, gradient_check, tune

__all__ = ["TuneResult", "gradient_check", "tune"]
