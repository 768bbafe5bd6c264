"""Extended-state disturbance observer (paper eqs. 4-5), linear for a = 1.

State x̂ = (x̂ [rad], v̂ [rad/s], δ̂ [rad/s²]) where δ̂ estimates the total disturbance as an
acceleration, δ = −F/m. Physically consistent reading of eq. (4) (see docs/equations.md):

    dx̂/dt = v̂ − H1(x̂ − y)
    dv̂/dt = u/m + δ̂ − H2(x̂ − y)
    dδ̂/dt =      − H3(x̂ − y),          H_i(e) = l_i·fal(e; a, ε)

For a = 1 the error dynamics have the characteristic polynomial s³ + l1 s² + l2 s + l3.
The friction-torque estimate is F̂ = −m·δ̂.
"""

import math
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np

from .._validate import check_fields, in_range, positive
from ..compensators.base import ObserverKind
from .fal import fal

PARAM_NAMES = ("l1", "l2", "l3", "a", "eps", "m")
STATE_NAMES = ("xhat", "vhat", "dhat")


@dataclass(frozen=True)
class ESO(ObserverKind):
    """Observer gains l1 [1/s], l2 [1/s²], l3 [1/s³]; exponent a in (0, 1]; linear zone eps [rad];
    m: the inertia the observer assumes [kg·m²]. Observer kind "eso"."""

    kind: ClassVar[str] = "eso"
    STATES: ClassVar[tuple] = STATE_NAMES
    UNITS: ClassVar[dict] = {"l1": "1/s", "l2": "1/s^2", "l3": "1/s^3", "a": "1", "eps": "rad", "m": "kg*m^2"}
    #: The tunable parameters' absolute limits (the tuner also stays within 100x of the start):
    #: the gains any positive number, a and eps tuning/space.py's limits; m is the plant's.
    BOUNDS: ClassVar[dict] = {"l1": (0.0, math.inf), "l2": (0.0, math.inf), "l3": (0.0, math.inf),
                              "a": (0.1, 1.0), "eps": (1e-5, 0.5)}
    REFERENCE: ClassVar[str] = ("Han, 'From PID to active disturbance rejection control', IEEE TIE 56(3), 2009; "
                                "the paper's eqs. (4)-(5)")

    l1: float = 5.0
    l2: float = 500.0
    l3: float = 1000.0
    a: float = 1.0
    eps: float = 0.01
    m: float = 0.0025

    def __post_init__(self):
        check_fields(self, {"l1": positive, "l2": positive, "l3": positive, "eps": positive, "m": positive})
        in_range("ESO", "a", self.a, 0.0, 1.0)

    @property
    def linear(self) -> bool:
        return self.a == 1.0

    def vector(self) -> np.ndarray:
        """Numeric parameter vector p, ordered as PARAM_NAMES."""
        return np.array([getattr(self, n) for n in PARAM_NAMES], dtype=float)

    def state_scale(self, plant) -> tuple:
        """Typical magnitudes of (x̂, v̂, δ̂): δ̂ ~ F/m, so (1, 1, Fs/m) of ``plant`` (numbers or
        symbols); a number instead of a plant is taken as δ̂'s scale itself."""
        disturbance_scale = plant.friction.Fs / plant.m if hasattr(plant, "friction") else plant
        return (1.0, 1.0, disturbance_scale)

    def rhs(self, xhat, y, u, p, sig):
        return eso_rhs(xhat, y, u, p)

    def step(self, xhat, y, u, p, Ts, sig):
        """Forward Euler, grouped as ``euler_step_folded`` (bit for bit the loop with the numbers
        baked in). A subclass that overrides ``rhs`` must override this too."""
        return euler_step_folded(xhat, y, u, ca.vertcat(p, Ts))

    def estimates(self, xhat, y, p, sig):
        return estimates(xhat, p)

    def linear_poles(self, gain_multiplier: float = 1.0) -> np.ndarray:
        """Poles of the error dynamics with every gain multiplied by ``gain_multiplier``
        (1 for a = 1; ε^(a-1) inside the linear zone of fal)."""
        k = gain_multiplier
        return np.roots([1.0, k * self.l1, k * self.l2, k * self.l3])


def eso_rhs(xhat, y, u, p):
    """Observer right-hand side for state xhat, measured position y, applied torque u, params p."""
    l1, l2, l3, a, eps, m = (p[i] for i in range(len(PARAM_NAMES)))
    e = xhat[0] - y
    g = fal(e, a, eps)
    return ca.vertcat(xhat[1] - l1 * g, u / m + xhat[2] - l2 * g, -l3 * g)


def euler_step_folded(xhat, y, u, p):
    """x̂ + Ts·eso_rhs with δ̂'s increment grouped as (Ts·l3)·fal(e): the grouping CasADi's
    constant folding gives when the parameters are numbers, so the step rounds the same whether
    p holds numbers or symbols, and the parametric sampled loop reproduces the loop with its
    numbers baked in bit for bit (with an encoder, that loop amplifies a last-bit difference to
    percent of the RMS). p ordered as PARAM_NAMES + ("Ts",) (``sampled.EULER_PARAM_NAMES``)."""
    d = p[6] * eso_rhs(xhat, y, u, p[:6])
    return ca.vertcat(xhat[0] + d[0], xhat[1] + d[1], xhat[2] - (p[6] * p[2]) * fal(xhat[0] - y, p[3], p[4]))


def estimates(xhat, p):
    """(x̂, v̂, F̂) with the friction-torque estimate F̂ = −m·δ̂ [N·m]."""
    m = p[PARAM_NAMES.index("m")]
    return xhat[0], xhat[1], -m * xhat[2]


def eso_function() -> ca.Function:
    """Named function ``eso(xhat, y, u, p) -> xhat_dot``, p ordered as PARAM_NAMES."""
    xhat, y, u = ca.SX.sym("xhat", 3), ca.SX.sym("y"), ca.SX.sym("u")
    p = ca.SX.sym("p", len(PARAM_NAMES))
    return ca.Function("eso", [xhat, y, u, p], [eso_rhs(xhat, y, u, p)],
                       ["xhat", "y", "u", "p"], ["xhat_dot"])
