"""Model-based LuGre compensation with known parameters (Canudas de Wit et al. 1995): the causal
rung of the ladder that knows the friction model but not the future.

    u = sat( ff·m·ẍ_r + kp (x_r − x) + kd (ẋ_r − v) + F̂ ),   F̂ from ``LuGreObserver``

The controller measures position and velocity. State X = (x, v, z, ẑ), integrated by CVODES
with the RMS of eq. (8) integrated alongside, by ``closed.integrate_loop``. Under a rate limit
(``Actuator.rate_max`` finite) the applied torque u_a is a fifth state, X = (x, v, z, ẑ, u_a),
with du_a/dt = ``actuator.rate_limited_rhs`` of the saturated command: the one actuator model of
the closed loops and the bound; the observer, like the plant, sees the applied torque's effect
only through the measured motion (it is driven by v and e).
"""

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .._validate import check_fields, nonnegative, positive
from ..errors import ConfigError
from ..integrate import Horizon, Tolerances
from ..model.actuator import Actuator, rate_limited_rhs
from ..model.plant import Plant, plant_rhs
from ..model.reference import Reference, derivatives
from ..observers.lugre_known import LuGreObserver, lugre_observer_rhs
from .closed import integrate_loop
from .result import SimResult, tracking_metrics


@dataclass(frozen=True)
class ModelBasedCase:
    """name; kp [N·m/rad], kd [N·m·s/rad]: PD gains; m: inertia of the feedforward [kg·m²];
    feedforward: add m·ẍ_r; observer: the known-parameter LuGre observer."""

    name: str
    observer: LuGreObserver
    kp: float = 2.0
    kd: float = 0.015
    m: float = 0.0025
    feedforward: bool = True

    def __post_init__(self):
        check_fields(self, {"kp": positive, "kd": nonnegative, "m": positive})
        if not isinstance(self.feedforward, bool):
            raise ConfigError(f"ModelBasedCase.feedforward = {self.feedforward!r} is invalid: must be true or false")


def model_based_model(plant: Plant, ref: Reference, case: ModelBasedCase, actuator: Actuator = Actuator()):
    """Symbolic loop: (t, X, Ẋ, quadratures (e², u²), outputs (x_r, ẋ_r, u, F, F̂), scale); u is
    the torque applied to the plant (the rate-limited state u_a under a rate limit)."""
    limited = actuator.rate_limited
    t, X = ca.SX.sym("t"), ca.SX.sym("X", 5 if limited else 4)
    xr, vr, ar = derivatives(ref, t)
    x, v, zh = X[0], X[1], X[3]
    zh_dot, fhat = lugre_observer_rhs(case.observer, zh, v, x - xr)
    ff = case.m * ar if case.feedforward else 0
    u_cmd = actuator.apply(ff + case.kp * (xr - x) + case.kd * (vr - v) + fhat)
    u = X[4] if limited else u_cmd
    xdot, force = plant_rhs(plant, X[:3], u)
    zmax = plant.friction.z_max
    rhs = ca.vertcat(xdot, zh_dot)
    scale = [*plant.state_scale(), zmax]
    if limited:
        rhs = ca.vertcat(rhs, rate_limited_rhs(u_cmd, X[4], actuator.rate_max))
        scale.append(plant.friction.Fs)
    return (t, X, rhs, ca.vertcat((xr - x) ** 2, u**2), ca.vertcat(xr, vr, u, force, fhat), np.array(scale))


def simulate_model_based(plant: Plant, ref: Reference, case: ModelBasedCase, *, horizon: Horizon = Horizon(),
                         tol: Tolerances = Tolerances(), actuator: Actuator = Actuator(), x0=None) -> SimResult:
    """Integrate the model-based loop with CVODES; x0 = (x, v, z, ẑ), plus u_a under a rate limit
    (zeros by default: the drive starts at rest, at zero torque)."""
    t, X, xdot, quad, outputs, scale = model_based_model(plant, ref, case, actuator)
    tgrid = horizon.grid()
    Xg, Y, integrals, wall, stats = integrate_loop(case.name, t, X, xdot, quad, outputs, scale, tgrid, tol, x0)
    xr, vr, u, force, fhat = Y
    metrics = tracking_metrics(tgrid, xr - Xg[0], u, integrals, u_max=actuator.u_max)
    return SimResult(case=case.name, t=tgrid, x=Xg[0], v=Xg[1], z=Xg[2], xhat=Xg[0], vhat=Xg[1], Fhat=fhat,
                     u=u, F=force, xr=xr, vr=vr, metrics=metrics, stats=stats, sim_wall_s=wall)
