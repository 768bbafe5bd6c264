"""PD (eq. 9) and nonlinear PD (eqs. 6-7) position controllers.

    u = [m·ẍ_r] + Kp·fal(x_r − x̂; a, ε) + Kd·(ẋ_r − v̂) [− m·δ̂]

with the feedforward m·ẍ_r (the paper's "m s²") and the rejection term −m·δ̂ = +F̂ optional
(the paper's "−δ/m" is a unit slip: δ̂ is an acceleration). a = 1 gives the linear PD.
"""

import math
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np

from .._validate import check_fields, flag, in_range, nonnegative, positive
from ..compensators.base import ControllerKind
from ..observers.fal import fal

PARAM_NAMES = ("kp", "kd", "a", "eps", "m", "feedforward", "rejection")


@dataclass(frozen=True)
class PD(ControllerKind):
    """kp: proportional gain [N·m/rad] (for a < 1: N·m/rad^a); kd: derivative gain [N·m·s/rad];
    a in (0, 1], eps [rad]: the fal exponent and linear zone on the position error (a = 1: PD);
    m: inertia for the feedforward [kg·m²]; feedforward: add m·ẍ_r; rejection: add the
    observer's friction estimate F̂ (= −m·δ̂ of an ESO; needs an observer). Controller kind "pd"."""

    UNITS: ClassVar[dict] = {"kp": "N*m/rad^a", "kd": "N*m*s/rad", "a": "1", "eps": "rad", "m": "kg*m^2",
                             "feedforward": "flag", "rejection": "flag"}
    #: The gains' absolute limits (any positive number; the tuner stays within 100x of the start),
    #: a and eps tuning/space.py's; m and the flags are not tuned.
    BOUNDS: ClassVar[dict] = {"kp": (0.0, math.inf), "kd": (0.0, math.inf), "a": (0.1, 1.0), "eps": (1e-5, 0.5)}
    REFERENCE: ClassVar[str] = "the paper's eq. (9) (PD) and eqs. (6)-(7) (NPD, Han's fal on the error)"

    kp: float = 2.0
    kd: float = 0.015
    a: float = 1.0
    eps: float = 0.01
    m: float = 0.0025
    feedforward: bool = True
    rejection: bool = False

    def __post_init__(self):
        check_fields(self, {"kp": positive, "kd": nonnegative, "eps": positive, "m": positive})
        in_range(type(self).__name__, "a", self.a, 0.0, 1.0)
        check_fields(self, {"feedforward": flag, "rejection": flag})

    @property
    def kind(self) -> str:
        return "pd" if self.a == 1.0 else "npd"

    def vector(self) -> np.ndarray:
        """Numeric parameter vector p, ordered as PARAM_NAMES (flags as 0/1)."""
        return np.array([float(getattr(self, n)) for n in PARAM_NAMES])


    def law(self, ref, est, p, xc):
        """u = ff·m·ẍ_r + kp·fal(x_r − x̂) + kd·(ẋ_r − v̂) + rej·F̂ for est = (x̂, v̂, F̂). With an
        ESO, F̂ = −m·δ̂: the same number as ``control_law``'s −rej·m·δ̂ (rej is 0 or 1)."""
        kp, kd, a, eps, m, ff, rej = (p[i] for i in range(len(PARAM_NAMES)))
        return ff * m * ref[2] + kp * fal(ref[0] - est[0], a, eps) + kd * (ref[1] - est[1]) + rej * est[2]


@dataclass(frozen=True)
class NPD(PD):
    """The paper's nonlinear PD: a PD with a = 1/3 unless given. Controller kind "npd"."""

    a: float = 1.0 / 3.0


def control_law(ref, est, p):
    """Torque for reference (x_r, ẋ_r, ẍ_r), estimates (x̂, v̂, δ̂) and parameters p."""
    kp, kd, a, eps, m, ff, rej = (p[i] for i in range(len(PARAM_NAMES)))
    xr, vr, ar = ref[0], ref[1], ref[2]
    xh, vh, dh = est[0], est[1], est[2]
    return ff * m * ar + kp * fal(xr - xh, a, eps) + kd * (vr - vh) - rej * m * dh


def control_function() -> ca.Function:
    """Named function ``control(ref, est, p) -> u``; ref = (x_r, ẋ_r, ẍ_r), est = (x̂, v̂, δ̂)."""
    ref, est = ca.SX.sym("ref", 3), ca.SX.sym("est", 3)
    p = ca.SX.sym("p", len(PARAM_NAMES))
    return ca.Function("control", [ref, est, p], [control_law(ref, est, p)], ["ref", "est", "p"], ["u"])
