"""Classical disturbance observer of motion control (Ohnishi, Shibata & Murakami 1996).

The DOB inverts the nominal model m_n·s² and low-passes the result with a first-order Q filter
Q(s) = g/(s + g): F̂ = Q(s)·(u − m_n·s·v). Only the position is measured, and Q·m_n·s² is improper
with a first-order Q, so the velocity comes from a first-order pseudo-derivative of cutoff g_v,
v̂ = g_v·s/(s + g_v)·y, and the DOB runs on v̂ in its standard velocity form (Ohnishi's
realisation, which never differentiates v̂). States (q [rad], w [N·m]):

    dq/dt = g_v·(y − q)                    v̂ = g_v·(y − q)
    dw/dt = g·(u + g·m_n·v̂ − w)            F̂ = w − g·m_n·v̂

so that F̂ = g/(s+g)·u − m_n·g·g_v·s²/((s+g)(s+g_v))·y. With m_n = m the plant's
m·ẍ = u − F gives F̂ = g·g_v/((s+g)(s+g_v))·F: F̂ is the friction torque (positive where it opposes
motion, as the LuGre F) behind two first-order lags. x̂ is the measurement y itself.

The error dynamics are triangular with eigenvalues −g_v and −g: stable for any positive cutoffs;
the forward-Euler step is stable iff g·Ts < 2 and g_v·Ts < 2.
"""

from dataclasses import dataclass
from typing import ClassVar

import casadi as ca

from .._validate import check_fields, positive
from .base import ObserverKind


@dataclass(frozen=True)
class DOB(ObserverKind):
    """g: Q-filter cutoff [rad/s]; gv: pseudo-derivative cutoff [rad/s];
    m: nominal inertia m_n [kg·m²]."""

    g: float = 100.0
    gv: float = 500.0
    m: float = 0.0025

    kind: ClassVar[str] = "dob"
    STATES: ClassVar[tuple] = ("q", "w")
    UNITS: ClassVar[dict] = {"g": "rad/s", "gv": "rad/s", "m": "kg·m²"}
    BOUNDS: ClassVar[dict] = {"g": (1.0, 2000.0), "gv": (1.0, 5000.0)}
    REFERENCE: ClassVar[str] = ("K. Ohnishi, M. Shibata, T. Murakami, \"Motion control for advanced "
                                "mechatronics\", IEEE/ASME Trans. Mechatronics 1(1):56-67, 1996")

    def __post_init__(self):
        check_fields(self, {"g": positive, "gv": positive, "m": positive})

    def rhs(self, xhat, y, u, p, sig):
        g, gv, m = (p[i] for i in range(3))
        vhat = gv * (y - xhat[0])
        return ca.vertcat(vhat, g * (u + g * m * vhat - xhat[1]))

    def estimates(self, xhat, y, p, sig):
        g, gv, m = (p[i] for i in range(3))
        vhat = gv * (y - xhat[0])
        return y, vhat, xhat[1] - g * m * vhat

    def stability(self, Ts: float = 0.0) -> str | None:
        """Continuous: always stable (eigenvalues −g, −g_v). Forward Euler: eigenvalues 1 − g·Ts and
        1 − g_v·Ts, inside the unit circle iff max(g, g_v)·Ts < 2."""
        fastest = max(self.g, self.gv)
        if Ts == 0 or fastest * Ts < 2:
            return None
        return (f"at Ts = {Ts:g} s the DOB's Euler step is unstable: max(g, gv)·Ts = {fastest * Ts:.4g} >= 2 "
                f"(needs Ts < {2 / fastest:.4g} s)")
