"""Han's nonlinear gain fal (paper eq. 5) in a branch-free form.

    fal(e; a, ε) = |e|^a·sgn(e)   for |e| > ε
                 = e / ε^(1-a)     for |e| <= ε

is written as ``e * fmax(|e|, ε)^(a-1)``: the same function to round-off, no ``if_else`` (whose
unused branch has an infinite derivative at e = 0 and poisons the Jacobian, casadi#1805), no
``sign``, no fractional power of a negative number, and a finite derivative everywhere.
"""

import casadi as ca
import numpy as np


def fal(e, a, eps):
    """Branch-free fal for CasADi expressions (or numbers); a in (0, 1], eps > 0."""
    return e * ca.fmax(ca.fabs(e), eps) ** (a - 1)


def fal_two_branch(e, a: float, eps: float) -> np.ndarray:
    """The paper's two-branch definition in numpy: the independent reference for tests and Fig. 2."""
    e = np.asarray(e, dtype=float)
    return np.where(np.abs(e) > eps, np.abs(e) ** a * np.sign(e), e / eps ** (1 - a))


def linear_zone_gain(a: float, eps: float) -> float:
    """Slope of fal inside |e| <= ε: ε^(a-1). It multiplies every observer or controller gain."""
    return eps ** (a - 1)
