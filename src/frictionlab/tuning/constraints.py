"""Stability constraints on the observer gains, as smooth inequalities g(θ) >= 0 for Ipopt.

The ESO's error dynamics linearised in fal's linear zone have every gain multiplied by fal's
slope there, k = ε^(a−1) (``ESO.linear_poles(k)``): p(s) = s³ + k·l1·s² + k·l2·s + k·l3.

* continuous margin: every root of p has Re s <= −σ, at k = ε^(a−1) and at k = 1. Shift s = w − σ and ask the shifted cubic
  w³ + c2 w² + c1 w + c0 to be Hurwitz: c2, c1, c0 > 0 and c2·c1 > c0 (Routh);
* the controller's own loop in fal's linear zone under the same Euler step (``controller_margin``);
* Euler step at Ts (the scenario's ``[sampling]`` Ts, else the 10 kHz validation loop), with a
  factor TS_MARGIN on the step: the roots z = 1 + h·s of the discrete error dynamics at
  h = TS_MARGIN·Ts lie inside the unit circle, so the observer would stay stable at twice the
  sample time. (A radius margin |z| <= ρ < 1 would be wrong here: a slow pole sits near z = 1 at
  any Ts.) Jury's test on the monic cubic z³ + b2 z² + b1 z + b0: P(1) > 0, −P(−1) > 0,
  1 − b0² > |b0·b2 − b1| (which implies |b0| < 1).

Each inequality is divided by a positive normaliser so that g is O(1) and Ipopt's constraint
scale does not depend on how fast the observer is.
"""

import casadi as ca
import numpy as np

#: Every linearised observer error mode decays at least like exp(−σ t) [1/s].
DECAY_MARGIN = 1.0
#: The Euler observer must stay stable at TS_MARGIN times the sample time.
TS_MARGIN = 2.0
#: The sample time the Euler constraint uses when the scenario has no [sampling]: the 10 kHz
#: held-out validation loop.
VALIDATION_TS = 1e-4


def characteristic(po, slope=None):
    """(k·l1, k·l2, k·l3) of the linearised error dynamics for observer vector po (l1, l2, l3, a,
    eps, m), with fal's slope k (default: its linear-zone slope ε^(a−1))."""
    k = po[4] ** (po[3] - 1) if slope is None else slope
    return k * po[0], k * po[1], k * po[2]


def continuous_margin(po, sigma: float = DECAY_MARGIN, slope=None):
    """Four inequalities (>= 0) for Re s <= −σ on every linearised observer pole."""
    b2, b1, b0 = characteristic(po, slope)
    c2 = b2 - 3 * sigma
    c1 = b1 - 2 * b2 * sigma + 3 * sigma**2
    c0 = b0 - b1 * sigma + b2 * sigma**2 - sigma**3
    return ca.vertcat(c2 / b2, c1 / b1, c0 / b0, (c2 * c1 - c0) / (b2 * b1))


def euler_margin(po, Ts: float, factor: float = TS_MARGIN):
    """Four inequalities (>= 0) for |1 + h·s_i| < 1, h = factor·Ts, on every linearised pole."""
    a2, a1, a0 = characteristic(po)
    h = factor * Ts
    # z³ + b2 z² + b1 z + b0 = h³·p((z − 1)/h)
    b2 = h * a2 - 3
    b1 = 3 - 2 * h * a2 + h**2 * a1
    b0 = -1 + h * a2 - h**2 * a1 + h**3 * a0
    jury = b0 * b2 - b1
    return ca.vertcat(1 + b2 + b1 + b0, 1 - b2 + b1 - b0, 1 - b0**2 - jury, 1 - b0**2 + jury)


def observer_constraints(po, Ts: float | None):
    """All observer inequalities g >= 0: the continuous margin at fal's linear-zone slope and at
    slope 1, and the Euler step at Ts if given.

    fal's slope falls from ε^(a−1) at e = 0 to |e|^(a−1) outside the zone, and the Routh
    condition k·l1·l2 > l3 weakens as k falls; the margin at k = 1 (|e| = 1 rad) keeps the
    quasi-linear observer stable for every error up to 1 rad. Measured: without it the nominal
    tune of npd_nl_rej reached l1·l2 < l3 (stable only for errors inside the zone) and diverged
    on two held-out friction draws and on the sampled loop."""
    g = ca.vertcat(continuous_margin(po), continuous_margin(po, slope=1.0))
    return g if Ts is None else ca.vertcat(g, euler_margin(po, Ts))


def controller_margin(pc, Ts: float, factor: float = TS_MARGIN):
    """Three inequalities (>= 0): the PD/NPD loop m·ë + kd·ė + kp·ε^(a−1)·e = 0 (fal's linear zone,
    pc ordered as CTRL_ORDER) stays stable under an Euler step h = factor·Ts.

    z = 1 + h·s turns s² + c1 s + c0 into z² + b1 z + b0, b1 = h·c1 − 2, b0 = 1 − h·c1 + h²·c0;
    Jury: 1 − b0 > 0 (i.e. c1 > h·c0: damping enough for the frequency; divided by h·c1), 1 + b0 > 0,
    1 − b1 + b0 > 0 (1 + b1 + b0 = h²·c0 > 0 always). Measured: the nominal tune without it
    reached kp = 181, kd = 0.002 (linear-zone poles −0.4 ± 1246j), 0.1 mrad in the continuous
    loop, and the sampled loop at 10 kHz diverged within 35 ms."""
    kp, kd, a, eps, m = pc[0], pc[1], pc[2], pc[3], pc[4]
    c1, c0 = kd / m, kp * eps ** (a - 1) / m
    h = factor * Ts
    b1, b0 = h * c1 - 2, 1 - h * c1 + h**2 * c0
    return ca.vertcat((1 - b0) / (h * c1), 1 + b0, (1 - b1 + b0) / 4)   # (1 − b0)/(h·c1) = 1 − h·c0/c1


def poles(po) -> np.ndarray:
    """Linearised error-dynamics poles (numbers), for reports and tests."""
    b2, b1, b0 = (float(v) for v in characteristic(np.asarray(po, dtype=float)))
    return np.roots([1.0, b2, b1, b0])
