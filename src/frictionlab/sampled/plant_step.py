"""The continuous plant over one sample with the torque held (zero-order hold).

Classical RK4 (order 4) in ``n`` equal substeps of h = Ts/n ≤ h_max. The plant is stiff: the
presliding mode √(σ0/m) ≈ 335 rad/s and the bristle relaxation σ0|v|/g(v) ≈ 2,500 1/s at
2 rad/s. RK4's stability interval on the negative real axis is |hλ| < 2.785; the default
h_max = 50 µs keeps |hλ| ≤ 0.13 there, twenty times inside it, where the local error
(hλ)^5/120 is below 4e-7 per substep. The order and the agreement with CVODES are tested in
tests/test_sampled_plant_step.py.

Alongside the state, the step integrates the quadratures ∫(x_r − x)² dt and ∫u² dt with the
same stages, so the RMS of eq. (8) is a quadrature, as in the continuous loop.
"""

import math

import casadi as ca

from ..errors import ConfigError
from ..integrate import rk4_step as _rk4
from ..model.plant import Plant, plant_rhs
from ..model.reference import Reference

#: Declared convergence order of the fixed-step scheme.
ORDER = 4
H_MAX = 50e-6
#: Most RK4 substeps per sample: the step is one unrolled expression, compiled as a whole
#: (measured: 200 substeps, Ts = 10 ms, build and compile in ~20 s; 10,000 took 97 s and 0.7 GB
#: without compiling). At the default h_max this admits Ts <= 10 ms, the bound that
#: identification experiments already set.
MAX_SUBSTEPS = 200


def substeps(Ts: float, h_max: float = H_MAX) -> int:
    """Number of RK4 substeps per sample so that h = Ts/n <= h_max, at most MAX_SUBSTEPS."""
    if isinstance(h_max, bool) or not isinstance(h_max, (int, float)) or not math.isfinite(h_max) or h_max <= 0:
        raise ConfigError(f"h_max = {h_max!r} is invalid: must be a finite number > 0 [s]")
    n = Ts / h_max
    if not n <= MAX_SUBSTEPS + 1e-9:
        raise ConfigError(f"sampling.Ts = {Ts!r} is invalid with h_max = {h_max:g} s: {math.ceil(n - 1e-9):,} RK4 "
                          f"substeps per sample, the limit is {MAX_SUBSTEPS} (lower Ts to at most "
                          f"{MAX_SUBSTEPS * h_max:g} s, or raise h_max)")
    return max(1, math.ceil(n - 1e-9))


def plant_step_function(plant: Plant, ref: Reference, Ts: float, n: int) -> ca.Function:
    """Named function ``plant_step(t, x, q, u) -> (x_next, q_next)``: the plant state x = (x, v, z)
    and quadratures q = (∫e² dt, ∫u² dt) advanced from t to t + Ts with u held, n RK4 substeps."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ConfigError(f"substeps = {n!r} is invalid: must be an integer >= 1")
    t, x, q, u = ca.SX.sym("t"), ca.SX.sym("x", 3), ca.SX.sym("q", 2), ca.SX.sym("u")
    h = Ts / n
    # The reference at the substep ends and midpoints, each evaluated once: k2 and k3 share the
    # midpoint, and a substep's end is the next one's start.
    nodes = [ref.expr(t + (j // 2) * h) if j % 2 == 0 else ref.expr(t + (j // 2 + 0.5) * h) for j in range(2 * n + 1)]
    xk, qk = rk4_step(plant, x, q, u, nodes, h, n)
    return ca.Function("plant_step", [t, x, q, u], [xk, qk], ["t", "x", "q", "u"], ["x_next", "q_next"],
                       {"cse": True})


def rk4_step(plant, x, q, u, nodes, h: float, n: int):
    """(x_next, q_next) after n RK4 substeps of h with u held; nodes: x_r at the 2n + 1 points
    t + j·h/2 (substep ends at even j, midpoints at odd j). ``plant`` has attributes m and
    friction (numbers or CasADi symbols)."""
    def stage(xq, xr):  # ẋ and the quadrature integrands (e², u²); the quadratures feed nothing back
        xdot, _ = plant_rhs(plant, xq[:3], u)
        return ca.vertcat(xdot, (xr - xq[0]) ** 2, u**2)

    xq = ca.vertcat(x, q)
    for i in range(n):
        mid = nodes[2 * i + 1]
        xq = _rk4(stage, xq, h, (nodes[2 * i], mid, mid, nodes[2 * i + 2]))
    return xq[:3], xq[3:]
