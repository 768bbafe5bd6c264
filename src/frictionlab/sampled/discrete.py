"""Discrete-time extended-state observers at sample time Ts.

Both discretisations update at sample k from the previous estimate x̂[k−1], the fresh sample
y[k] and the torque u[k−1] actually applied over [t[k−1], t[k]] (after saturation, after any
computation delay); the controller then reads x̂[k]. That is the order a drive's timer
interrupt runs: sample position → observer update with the torque actually applied → control
→ apply.

``"euler"``: forward Euler of the continuous observer (paper eq. 4), Han's discrete ESO:

    e = x̂1 − y[k];  x̂[k] = x̂[k−1] + Ts·(x̂2 − l1·fal(e),  u/m + x̂3 − l2·fal(e),  −l3·fal(e))

``"zoh"`` (a = 1 only): the "current observer" of the ADRC literature (Miklosovic, Radke & Gao
2006; Herbst 2013): the model (x, v, δ) with δ constant and u held is discretised exactly,

    x̄ = Φ x̂[k−1] + Γ u[k−1],  x̂[k] = x̄ + Lc·(y[k] − x̄1),
    Φ = [[1, Ts, Ts²/2], [0, 1, Ts], [0, 0, 1]],  Γ = [Ts²/(2m), Ts/m, 0],

with Lc placing the eigenvalues of (I − Lc H)Φ at z_i = exp(s_i·Ts), s_i the roots of
s³ + l1 s² + l2 s + l3: the continuous observer's poles mapped exactly.
"""

import math

import casadi as ca
import numpy as np

from ..errors import ConfigError
from ..observers.eso import ESO, eso_rhs
from ..observers.fal import linear_zone_gain

DISCRETISATIONS = ("euler", "zoh")
#: Parameters of the Euler step, in order (the ESO's own PARAM_NAMES plus Ts).
EULER_PARAM_NAMES = ("l1", "l2", "l3", "a", "eps", "m", "Ts")
#: Parameters of the ZOH current-observer step: discrete gains Lc [1, 1/s, 1/s²], m, Ts.
ZOH_PARAM_NAMES = ("lc1", "lc2", "lc3", "m", "Ts")


def euler_step(xhat, y, u, p):
    """x̂[k] from x̂[k−1], y[k], u[k−1] and p ordered as EULER_PARAM_NAMES (CasADi expressions)."""
    return xhat + p[6] * eso_rhs(xhat, y, u, p[:6])


def zoh_matrices(Ts: float, m: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation (Φ, Γ) of ẋ = v, v̇ = u/m + δ, δ̇ = 0 over Ts [s]."""
    phi = np.array([[1.0, Ts, Ts**2 / 2], [0.0, 1.0, Ts], [0.0, 0.0, 1.0]])
    gamma = np.array([Ts**2 / (2 * m), Ts / m, 0.0])
    return phi, gamma


def zoh_gains(eso: ESO, Ts: float) -> np.ndarray:
    """Current-observer gains Lc with eig((I − Lc H)Φ) = exp(Ts·roots(s³ + l1 s² + l2 s + l3)).

    Ackermann's formula for a current estimator (Franklin, Powell & Workman, Digital Control,
    §8.2): Lc = α(Φ)·[HΦ; HΦ²; HΦ³]⁻¹·[0, 0, 1]ᵀ with α the desired discrete characteristic
    polynomial.
    """
    _check_zoh(eso)
    check_ts(Ts)
    z = np.exp(Ts * eso.linear_poles())
    alpha = np.real(np.poly(z))                      # conjugate pairs: imaginary parts are round-off
    phi, _ = zoh_matrices(Ts, eso.m)
    H = np.array([[1.0, 0.0, 0.0]])
    obs = np.vstack([H @ np.linalg.matrix_power(phi, i) for i in (1, 2, 3)])
    a_phi = sum(c * np.linalg.matrix_power(phi, 3 - i) for i, c in enumerate(alpha))
    return a_phi @ np.linalg.solve(obs, np.array([0.0, 0.0, 1.0]))


def zoh_vector(eso: ESO, Ts: float) -> np.ndarray:
    """Numeric parameter vector of the ZOH step, ordered as ZOH_PARAM_NAMES."""
    return np.r_[zoh_gains(eso, Ts), eso.m, Ts]


def zoh_step(xhat, y, u, p):
    """x̂[k] of the current observer; p ordered as ZOH_PARAM_NAMES."""
    lc, m, Ts = p[0:3], p[3], p[4]
    xbar = ca.vertcat(xhat[0] + Ts * xhat[1] + Ts**2 / 2 * xhat[2] + Ts**2 / (2 * m) * u,
                      xhat[1] + Ts * xhat[2] + Ts / m * u,
                      xhat[2])
    return xbar + lc * (y - xbar[0])


def observer_vector(eso: ESO, Ts: float, discretisation: str) -> np.ndarray:
    """Parameter vector of the chosen discrete observer step."""
    if discretisation == "euler":
        return np.r_[eso.vector(), Ts]
    if discretisation == "zoh":
        return zoh_vector(eso, Ts)
    raise ConfigError(f"sampling.discretisation = {discretisation!r} is invalid: must be one of {list(DISCRETISATIONS)}")


def observer_step_function(discretisation: str = "euler") -> ca.Function:
    """Named function ``observer_step(xhat, y, u, p) -> xhat_next`` (one sample)."""
    xhat, y, u = ca.SX.sym("xhat", 3), ca.SX.sym("y"), ca.SX.sym("u")
    if discretisation == "euler":
        p = ca.SX.sym("p", len(EULER_PARAM_NAMES))
        nxt = euler_step(xhat, y, u, p)
    elif discretisation == "zoh":
        p = ca.SX.sym("p", len(ZOH_PARAM_NAMES))
        nxt = zoh_step(xhat, y, u, p)
    else:
        raise ConfigError(f"sampling.discretisation = {discretisation!r} is invalid: must be one of {list(DISCRETISATIONS)}")
    return ca.Function("observer_step", [xhat, y, u, p], [nxt], ["xhat", "y", "u", "p"], ["xhat_next"])


def check_ts(Ts) -> float:
    if isinstance(Ts, bool) or not isinstance(Ts, (int, float)) or not math.isfinite(Ts) or Ts <= 0:
        raise ConfigError(f"sampling.Ts = {Ts!r} is invalid: must be a finite number > 0 [s]")
    return float(Ts)


def _check_zoh(eso: ESO) -> None:
    if not eso.linear:
        raise ConfigError(f"sampling.discretisation = 'zoh' needs a linear observer (a = 1), got a = {eso.a!r}; "
                          f"use discretisation = 'euler' for the nonlinear observer")


def linearised_error_matrix(eso: ESO, Ts: float, discretisation: str) -> np.ndarray:
    """Error-dynamics matrix of the discrete observer linearised at e = 0.

    fal's slope is largest at e = 0 (ε^(a−1) for a < 1), so this is the worst case for the
    Euler step: every gain is multiplied by it.
    """
    if discretisation == "zoh":
        _check_zoh(eso)
        phi, _ = zoh_matrices(Ts, eso.m)
        lc = zoh_gains(eso, Ts)
        return (np.eye(3) - np.outer(lc, [1.0, 0.0, 0.0])) @ phi
    k = linear_zone_gain(eso.a, eso.eps)
    A = np.array([[-k * eso.l1, 1.0, 0.0], [-k * eso.l2, 0.0, 1.0], [-k * eso.l3, 0.0, 0.0]])
    return np.eye(3) + Ts * A


def euler_stable_ts(eso: ESO) -> float:
    """Largest Ts [s] for which the linearised Euler observer is stable: |1 + Ts·s_i| < 1 for
    every continuous pole s_i (with fal's slope at 0), i.e. Ts < min(−2·Re s_i / |s_i|²)."""
    s = eso.linear_poles(linear_zone_gain(eso.a, eso.eps))
    if np.any(s.real >= 0):
        return 0.0
    return float(np.min(-2 * s.real / np.abs(s) ** 2))


def check_discrete_stability(eso: ESO, Ts: float, discretisation: str) -> float:
    """Spectral radius of the linearised discrete observer; ConfigError if it is >= 1, naming a
    sample time that would be stable."""
    check_ts(Ts)
    if np.any(eso.linear_poles(linear_zone_gain(eso.a, eso.eps)).real >= 0):
        raise ConfigError(f"observer (l1={eso.l1}, l2={eso.l2}, l3={eso.l3}) is unstable in continuous time: "
                          f"s^3 + l1 s^2 + l2 s + l3 needs l1, l2, l3 > 0 and l1*l2 > l3; no Ts helps")
    rho = float(np.max(np.abs(np.linalg.eigvals(linearised_error_matrix(eso, Ts, discretisation)))))
    if rho >= 1.0:
        ts_max = euler_stable_ts(eso)
        raise ConfigError(
            f"sampling.Ts = {Ts!r} s makes the {discretisation} observer unstable (a = {eso.a:g}, eps = {eso.eps:g}): "
            f"linearised discrete eigenvalues have |z| = {rho:.4g} >= 1; the Euler step is stable for "
            f"Ts < {ts_max:.4g} s, e.g. Ts = {_round_down(0.5 * ts_max):g} s (or use discretisation = 'zoh' when a = 1)")
    return rho


def check_step_stability(observer, Ts: float, discretisation: str = "euler") -> None:
    """ConfigError if the observer kind's discrete step is unstable at Ts: the ESO's
    ``check_discrete_stability``, any other kind's own ``stability(Ts)`` (None: no observer)."""
    if observer is None:
        return
    if isinstance(observer, ESO):
        check_discrete_stability(observer, Ts, discretisation)
        return
    why = observer.stability(check_ts(Ts))
    if why is not None:
        raise ConfigError(f"sampling.Ts = {Ts!r} s: observer kind {observer.label!r} is unstable: {why}")


def _round_down(x: float) -> float:
    """A round number <= x (1, 2 or 5 times a power of ten)."""
    e = math.floor(math.log10(x))
    for f in (5, 2, 1):
        if f * 10**e <= x:
            return f * 10**e
    return 10**e
