"""Super-twisting sliding-mode observer of velocity and disturbance.

The second-order sliding-mode observer for mechanical systems of Davila, Fridman & Levant (2005),
analysed with the quadratic Lyapunov functions of Moreno & Osorio (2008, 2012). With e = y − x̂:

    dx̂/dt = v̂ + k1·|e|^(1/2)·sgn(e)
    dv̂/dt = u/m + k2·sgn(e)

The errors (e, e_v = v − v̂) obey ė = e_v − k1|e|^(1/2)sgn(e), ė_v = δ − k2·sgn(e), δ = −F/m: the
super-twisting algorithm with perturbation δ. For |δ| <= L they reach e = e_v = 0 in finite time
with Levant's standard gains k1 = 1.5·√L, k2 = 1.1·L (Levant 1998); then k2·sgn(e) equals δ in
the equivalent-control sense, and F̂ = −m·k2·sgn(e) is the friction torque.

Both non-smooth terms are written as the project's branch-free fal (observers/fal.py):
|e|^(1/2)sgn(e) → fal(e; 1/2, ε), sgn(e) → fal(e; 0, ε) = e/max(|e|, ε). Outside the boundary layer
|e| <= ε they are the super-twisting terms exactly; inside it they are linear, which keeps
CVODES's Jacobian finite (NUMERICS.md: the |e|^(a−1) and if_else traps) and makes F̂ continuous:
for a constant δ with |δ| < k2 the errors settle at (e, e_v) = (ε, k1·√ε)·δ/k2 and F̂ = F exactly,
without the chattering of sgn. The price is that velocity bias k1·√ε·|δ|/k2; ε → 0 recovers the
discontinuous observer. The default ε = 2e-6 rad keeps the bias below 0.03 rad/s at |δ| = L = 200
and the Euler step stable down to 10 kHz (the layer's Jury bound below needs ε > (k2·Ts/k1)² =
0.54·L·Ts²), which is also the sampled super-twisting's own accuracy, |e_v| ~ L·Ts.

Stability: outside the layer, finite-time convergence for |δ| <= L (the reference, not a
linearisation). Inside it the error dynamics are linear, s² + (k1/√ε)·s + k2/ε: stable for any
positive parameters; their forward-Euler step is checked exactly by Jury's criterion.
"""

from dataclasses import dataclass
from typing import ClassVar

import casadi as ca

from .._validate import check_fields, positive
from ..observers.fal import fal
from .base import ObserverKind


@dataclass(frozen=True)
class SuperTwisting(ObserverKind):
    """L: bound on the disturbance acceleration |δ| = |F|/m [rad/s²] (gains 1.5√L, 1.1L);
    eps: boundary layer of sgn [rad]; m: the inertia the observer assumes [kg·m²]."""

    L: float = 200.0
    eps: float = 2e-6
    m: float = 0.0025

    kind: ClassVar[str] = "smo"
    STATES: ClassVar[tuple] = ("xhat", "vhat")
    UNITS: ClassVar[dict] = {"L": "rad/s²", "eps": "rad", "m": "kg·m²"}
    BOUNDS: ClassVar[dict] = {"L": (10.0, 1e5), "eps": (1e-7, 1e-2)}
    REFERENCE: ClassVar[str] = (
        "J. Davila, L. Fridman, A. Levant, \"Second-order sliding-mode observer for mechanical systems\", "
        "IEEE Trans. Automatic Control 50(11):1785-1789, 2005; J. A. Moreno, M. Osorio, \"Strict Lyapunov "
        "functions for the super-twisting algorithm\", IEEE Trans. Automatic Control 57(4):1035-1040, 2012")

    def __post_init__(self):
        check_fields(self, {"L": positive, "eps": positive, "m": positive})

    def gains(self) -> tuple[float, float]:
        """(k1, k2) = (1.5·√L, 1.1·L) [rad^(1/2)/s, rad/s²]."""
        return 1.5 * self.L ** 0.5, 1.1 * self.L

    def _injections(self, xhat, y, p):
        L, eps = p[0], p[1]
        e = y - xhat[0]
        return 1.5 * ca.sqrt(L) * fal(e, 0.5, eps), 1.1 * L * fal(e, 0.0, eps)

    def rhs(self, xhat, y, u, p, sig):
        i1, i2 = self._injections(xhat, y, p)
        return ca.vertcat(xhat[1] + i1, u / p[2] + i2)

    def estimates(self, xhat, y, p, sig):
        return xhat[0], xhat[1], -p[2] * self._injections(xhat, y, p)[1]

    def linear_zone(self) -> tuple[float, float]:
        """(a1, a2) of the boundary layer's error dynamics s² + a1·s + a2: (k1/√ε, k2/ε)."""
        k1, k2 = self.gains()
        return k1 / self.eps ** 0.5, k2 / self.eps

    def stability(self, Ts: float = 0.0) -> str | None:
        """Continuous: None (finite-time convergence for |δ| <= L, stable layer). Forward Euler
        inside the layer: z² − (2 − a1·Ts)·z + (1 − a1·Ts + a2·Ts²), Schur stable iff (Jury)
        a2·Ts < a1, a1·Ts − a2·Ts² < 2 and 4 − 2·a1·Ts + a2·Ts² > 0."""
        if Ts == 0:
            return None
        a1, a2 = self.linear_zone()
        c0 = 1 - a1 * Ts + a2 * Ts ** 2
        if abs(c0) < 1 and 4 - 2 * a1 * Ts + a2 * Ts ** 2 > 0:
            return None
        return (f"at Ts = {Ts:g} s the super-twisting observer's Euler step is unstable in its boundary layer "
                f"(eps = {self.eps:g} rad, L = {self.L:g} rad/s²): Jury's criterion fails; raise eps or lower Ts")
