"""The optional noise-sensitivity term of the objective: W × J_s(θ), J_s the mean square
tracking error of the *sampled* loop run with the scenario's own ``[sampling]`` (sample time,
discretisation, delay, encoder, seeded position noise), i.e. exactly the run
``frictionlab simulate`` makes for a scenario with ``[sampling]``.

The continuous objective J sees no measurement noise; high observer gains that J rewards
amplify noise in the sampled loop, which J_s measures. With a fixed seed the noise sequence is
the same at every θ, so J_s is a deterministic function of the gains.

Gradient: central differences in θ = log(gain) with step ``FD_STEP`` = 1e-2 (a 1 % relative
gain change), 2·n sampled runs per gradient (n gains, compiled C, main process). This is a
secant slope over 1 %, on purpose: J_s is rugged at finer scales (stick-slip events in the
sampled loop move with the gains, and the seeded noise makes the axis chatter near zero
velocity). Measured on the paper loop over 2.5 s at 1 kHz with 0.2 mrad noise: the l1 component
is 3.5e-6, -3.0e-4, -1.8e-4, -3.3e-4 with steps 1e-2, 1e-3, 3e-4, 1e-4 (and 9.1e-5 at 3e-3),
so no step below 1e-2 gives a derivative; the adjoint of the continuous J there is 7.9e-7. With
``--robust`` the term is evaluated on the nominal plant only.
"""

import math

import numpy as np

from ..errors import ConfigError, IntegrationError
from ..sampled.loop import simulate_scenario_case
from . import space as sp

FD_STEP = 1e-2


def check(sc, weight: float) -> float:
    """The noise weight as a float; ConfigError if it is negative or not finite, or if it is
    positive and the scenario has no [sampling]."""
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not math.isfinite(weight) or weight < 0:
        raise ConfigError(f"--noise-weight = {weight!r} is invalid: must be a finite number >= 0")
    if weight > 0 and sc.sampling is None:
        raise ConfigError(f"--noise-weight = {weight!r} needs a [sampling] section in scenario {sc.name!r} "
                          f"(the sampled loop with its noise and encoder); it has none")
    return float(weight)


def sampled_mse(sc, case, space: sp.Space, theta) -> float:
    """J_s(θ) [rad²]: the sampled loop's mean square error with the gains of θ; NaN if it fails
    or diverges (Ipopt then cuts its step, as for a failed CVODES run)."""
    try:
        rms = simulate_scenario_case(sc, sp.apply(case, space, theta)).metrics["rms_rad"]
    except IntegrationError:
        return math.nan
    return rms**2 if math.isfinite(rms) else math.nan


def sampled_mse_gradient(sc, case, space: sp.Space, theta, h: float = FD_STEP) -> np.ndarray:
    """dJ_s/dθ by central differences in θ with step h: 2·len(θ) sampled runs."""
    theta = np.asarray(theta, dtype=float)
    g = np.empty(theta.size)
    for i in range(theta.size):
        e = np.zeros(theta.size)
        e[i] = h
        g[i] = (sampled_mse(sc, case, space, theta + e) - sampled_mse(sc, case, space, theta - e)) / (2 * h)
    return g
