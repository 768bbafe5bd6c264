"""Model-based LuGre compensation with known parameters (Canudas de Wit et al. 1995): the causal
rung of the ladder that knows the friction model but not the future.

    u = sat( ff·m·ẍ_r + kp (x_r − x) + kd (ẋ_r − v) + F̂ ),   F̂ from ``LuGreObserver``

It is an ordinary case: the observer kind "lugre" (``observers.lugre_known.LuGreKnown``, which
reads the measured velocity) feeding a linear PD with rejection (+F̂), run by ``loop.closed``.
This module keeps the ``ModelBasedCase`` spelling of that case. State X = (x, v, z, ẑ); under a
rate limit the applied torque u_a is a fifth state, X = (x, v, z, ẑ, u_a); the observer, like
the plant, sees the applied torque's effect only through the measured motion (v and e).
"""

from dataclasses import dataclass

import casadi as ca

from .._validate import check_fields, nonnegative, positive
from ..controllers.pd import PD
from ..errors import ConfigError
from ..integrate import Horizon, Tolerances
from ..model.actuator import Actuator
from ..model.plant import Plant
from ..model.reference import Reference
from ..observers.lugre_known import LuGreKnown, LuGreObserver
from .closed import Case, closed_loop_model, simulate
from .result import SimResult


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

    def case(self) -> Case:
        """The ordinary case: observer kind "lugre" + linear PD with rejection."""
        return Case(self.name, PD(kp=self.kp, kd=self.kd, a=1.0, m=self.m, feedforward=self.feedforward,
                                  rejection=True), LuGreKnown.of(self.observer))


def model_based_model(plant: Plant, ref: Reference, case: ModelBasedCase, actuator: Actuator = Actuator()):
    """Symbolic loop: (t, X, Ẋ, quadratures (e², u²), outputs (x_r, ẋ_r, u, F, F̂), scale); u is
    the torque applied to the plant (the rate-limited state u_a under a rate limit)."""
    t, X, xdot, quad, outputs, scale = closed_loop_model(plant, ref, case.case(), actuator)
    return t, X, xdot, quad, ca.vertcat(outputs[:4], outputs[6]), scale


def simulate_model_based(plant: Plant, ref: Reference, case: ModelBasedCase, *, horizon: Horizon = Horizon(),
                         tol: Tolerances = Tolerances(), actuator: Actuator = Actuator(), x0=None) -> SimResult:
    """Integrate the model-based loop with CVODES; x0 = (x, v, z, ẑ), plus u_a under a rate limit
    (zeros by default: the drive starts at rest, at zero torque)."""
    return simulate(plant, ref, case.case(), horizon=horizon, tol=tol, actuator=actuator, x0=x0)
