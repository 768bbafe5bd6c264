"""Plant + observer + controller composed into one symbolic ODE and integrated by CVODES.

Closed-loop state X = (x, v, z, observer states, controller states): with the paper's ESO
(x, v, z, x̂, v̂, δ̂); without an observer the controller reads the true (x, v) and
X = (x, v, z). Quadratures ∫e² dt and ∫u² dt are integrated by CVODES alongside, so the RMS
of eq. (8) is a quadrature, not a sum over output samples. They ride along as two extra states
rather than CVODES quadratures: one right-hand-side call per Newton iteration instead of a
separate quadrature call per step, which cut the 20 s NPD integration by ~25 % (measured,
scripts/bench_simulate.py); in the error test they are only resolved more tightly.
"""

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..compensators.base import ControllerKind, ObserverKind
from ..compensators.registry import check_kind_class
from ..errors import ConfigError
from ..integrate import Horizon, Tolerances
from ..model.actuator import Actuator
from ..model.plant import Plant
from ..model.reference import Reference
from ..observers.eso import ESO
from ..observers.true_states import TrueStates
from .parametric import build, evaluate, kind_key, loop_model, observer_of, param_vector, structure_of
from .result import SimResult, tracking_metrics


@dataclass(frozen=True)
class Case:
    """One closed loop to simulate: a controller kind and, optionally, an observer kind feeding it
    (``compensators.base``). observer None (or the "none" kind, ``TrueStates``, which is stored
    as None): the controller reads the true states."""

    name: str
    controller: ControllerKind
    observer: ObserverKind | None = None

    def __post_init__(self):
        if isinstance(self.observer, TrueStates):
            object.__setattr__(self, "observer", None)   # one spelling of "no observer"
        check_kind_class(type(self.controller), "controller", f"case {self.name!r}: controller")
        if self.observer is not None:
            check_kind_class(type(self.observer), "observer", f"case {self.name!r}: observer")
        if self.rejection and self.observer is None:
            raise ConfigError(f"case {self.name!r}: controller.rejection = true needs an observer "
                              f"(observer = \"none\" means the controller reads the true states)")

    @property
    def observer_label(self) -> str:
        if self.observer is None:
            return "none"
        if isinstance(self.observer, ESO):
            return "linear" if self.observer.linear else "nonlinear"
        return self.observer.label

    @property
    def controller_label(self) -> str:
        return self.controller.label

    @property
    def rejection(self) -> bool:
        """The controller adds the observer's F̂ (a controller kind without the flag: False)."""
        return bool(getattr(self.controller, "rejection", False))


def closed_loop_model(plant: Plant, ref: Reference, case: Case, actuator: Actuator = Actuator()):
    """Symbolic closed loop with this case's numbers: (t, X, Ẋ, quadratures, outputs, scale).

    The parametric loop (``loop.parametric``) with p fixed; outputs = (x_r, ẋ_r, u, F, x̂, v̂, F̂)
    as expressions of (t, X).
    """
    m = loop_model(kind_key(observer_of(case)), kind_key(case.controller), ref, actuator.saturates,
                   actuator.rate_limited)
    p = ca.DM(param_vector(plant, case, actuator))
    fixed = [ca.substitute(m[k], m["p"], p) for k in ("xdot", "quad", "outputs")]
    scale = np.asarray(ca.evalf(ca.substitute(m["scale"], m["p"], p))).ravel()
    return (m["t"], m["X"], *fixed, scale)


def simulate(plant: Plant, ref: Reference, case: Case, *, horizon: Horizon = Horizon(),
             tol: Tolerances = Tolerances(), actuator: Actuator = Actuator(), x0=None,
             compiled: bool = True) -> SimResult:
    """Integrate one closed loop over ``horizon`` with CVODES; all states start at rest at 0
    unless ``x0`` (physical units: (x, v, z), then (x̂, v̂, δ̂) with an observer, then the applied
    torque with a rate limit) is given.

    Runs on ``loop.parametric.loop_function``: the loop of this case's structure is built once per
    process and every later call with other parameter values reuses it. compiled (default): CVODES
    on compiled C, cached on disk (``frictionlab.compiled``; CasADi's virtual machine when there is
    no C compiler); False: on the virtual machine. Same numbers either way. The result's
    ``sim_wall_s`` is the integration, ``build_wall_s`` building and compiling the loop (~0 when
    built earlier in this process).
    """
    structure = structure_of(case, ref, horizon, tol, actuator)
    build_wall = build(structure, compiled=compiled)
    out, wall, stats = evaluate(structure, param_vector(plant, case, actuator), x0, case=case.name, compiled=compiled)
    tgrid = structure.grid()
    Xg = out["X"]
    xr, vr, u, force, xh, vh, Fh = out["Y"]
    metrics = tracking_metrics(tgrid, xr - Xg[0], u, np.array([out["ise"], out["effort"]]), u_max=actuator.u_max)
    return SimResult(case=case.name, t=tgrid, x=Xg[0], v=Xg[1], z=Xg[2], xhat=xh, vhat=vh, Fhat=Fh,
                     u=u, F=force, xr=xr, vr=vr, metrics=metrics, stats=stats, sim_wall_s=wall,
                     build_wall_s=build_wall)
