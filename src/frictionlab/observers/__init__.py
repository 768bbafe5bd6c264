"""Extended-state observers: estimates of velocity and friction from position and torque."""

from .eso import ESO, PARAM_NAMES, STATE_NAMES, eso_function, eso_rhs, estimates
from .fal import fal, fal_two_branch, linear_zone_gain
from .open_loop import observe

__all__ = ["ESO", "PARAM_NAMES", "STATE_NAMES", "eso_function", "eso_rhs", "estimates", "fal",
           "fal_two_branch", "linear_zone_gain", "observe"]
