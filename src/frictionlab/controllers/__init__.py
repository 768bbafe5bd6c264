"""Position controllers: PD and nonlinear PD, with optional feedforward and disturbance rejection."""

from .pd import NPD, PARAM_NAMES, PD, control_function, control_law

__all__ = ["NPD", "PARAM_NAMES", "PD", "control_function", "control_law"]
