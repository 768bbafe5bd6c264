"""Plant + observer + controller composed into one symbolic ODE and integrated by CVODES.

Closed-loop state X = (x, v, z, x̂, v̂, δ̂); without an observer the controller reads the true
(x, v) and X = (x, v, z). Quadratures ∫e² dt and ∫u² dt are integrated by CVODES alongside, so
the RMS of eq. (8) is a quadrature, not a sum over output samples. They ride along as two extra
states rather than CVODES quadratures: one right-hand-side call per Newton iteration instead of a
separate quadrature call per step, which cut the 20 s NPD integration by ~25 % (measured,
scripts/bench_simulate.py); in the error test they are only resolved more tightly.
"""

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..controllers.pd import PD, control_law
from ..errors import ConfigError
from ..integrate import Horizon, Tolerances, cvodes, run, scaled_dae
from ..model.actuator import Actuator
from ..model.plant import Plant, plant_rhs
from ..model.reference import Reference, derivatives
from ..observers.eso import ESO, eso_rhs, estimates
from .result import SimResult, tracking_metrics


@dataclass(frozen=True)
class Case:
    """One closed loop to simulate: a controller and, optionally, an observer feeding it."""

    name: str
    controller: PD
    observer: ESO | None = None

    def __post_init__(self):
        if self.controller.rejection and self.observer is None:
            raise ConfigError(f"case {self.name!r}: controller.rejection = true needs an observer "
                              f"(observer = \"none\" means the controller reads the true states)")

    @property
    def observer_label(self) -> str:
        if self.observer is None:
            return "none"
        return "linear" if self.observer.linear else "nonlinear"


def closed_loop_model(plant: Plant, ref: Reference, case: Case, actuator: Actuator = Actuator()):
    """Symbolic closed loop: (t, X, Ẋ, quadratures, outputs, scale).

    outputs = (x_r, ẋ_r, u, F, x̂, v̂, F̂) as expressions of (t, X).
    """
    nx = 6 if case.observer is not None else 3
    t, X = ca.SX.sym("t"), ca.SX.sym("X", nx)
    xr, vr, ar = derivatives(ref, t)
    xp = X[:3]
    if case.observer is not None:
        po = ca.DM(case.observer.vector())
        xo = X[3:]
        est = ca.vertcat(xo[0], xo[1], xo[2])
        xh, vh, Fh = estimates(xo, po)
    else:
        est = ca.vertcat(xp[0], xp[1], 0)
        xh, vh, Fh = xp[0], xp[1], ca.SX(0)
    # Plant and observer both receive the torque actually applied (after saturation).
    u = actuator.apply(control_law(ca.vertcat(xr, vr, ar), est, ca.DM(case.controller.vector())))
    xdot, force = plant_rhs(plant, xp, u)
    scale = list(plant.state_scale())
    if case.observer is not None:
        xdot = ca.vertcat(xdot, eso_rhs(xo, xp[0], u, po))
        scale += list(case.observer.state_scale(plant.friction.Fs / plant.m))
    quad = ca.vertcat((xr - xp[0]) ** 2, u**2)
    outputs = ca.vertcat(xr, vr, u, force, xh, vh, Fh)
    return t, X, xdot, quad, outputs, np.array(scale)


def integrate_loop(name: str, t, X, xdot, quad, outputs, scale, tgrid: np.ndarray, tol: Tolerances, x0=None):
    """Integrate a symbolic loop (t, X, Ẋ) on ``tgrid`` with its integrals ∫quad dt carried as
    extra states. Returns (X on the grid, outputs on the grid, final integrals, wall s, stats);
    x0 in physical units, zeros by default."""
    nx, nq = X.numel(), quad.numel()
    Xa = ca.SX.sym("Xa", nx + nq)
    dae, _ = scaled_dae(t, Xa, ca.substitute(ca.vertcat(xdot, quad), X, Xa[:nx]), np.r_[scale, np.ones(nq)])
    F = cvodes(name, dae, tgrid, tol)
    x0 = np.zeros(nx) if x0 is None else np.asarray(x0, dtype=float)
    if x0.shape != (nx,):
        raise ConfigError(f"case {name!r}: x0 must have {nx} entries, got {x0.shape}")
    out, wall, stats = run(F, case=name, x0=np.r_[x0 / scale, np.zeros(nq)])
    Xg = out["xf"][:nx] * scale[:, None]
    Y = np.asarray(ca.Function("outputs", [t, X], [outputs]).map(tgrid.size)(tgrid[None, :], Xg))
    return Xg, Y, out["xf"][nx:, -1], wall, stats


def simulate(plant: Plant, ref: Reference, case: Case, *, horizon: Horizon = Horizon(),
             tol: Tolerances = Tolerances(), actuator: Actuator = Actuator(), x0=None) -> SimResult:
    """Integrate one closed loop over ``horizon`` with CVODES; all states start at rest at 0
    unless ``x0`` (physical units, length 3 or 6) is given."""
    t, X, xdot, quad, outputs, scale = closed_loop_model(plant, ref, case, actuator)
    tgrid = horizon.grid()
    Xg, Y, integrals, wall, stats = integrate_loop(case.name, t, X, xdot, quad, outputs, scale, tgrid, tol, x0)
    xr, vr, u, force, xh, vh, Fh = Y
    metrics = tracking_metrics(tgrid, xr - Xg[0], u, integrals)
    return SimResult(case=case.name, t=tgrid, x=Xg[0], v=Xg[1], z=Xg[2], xhat=xh, vhat=vh, Fhat=Fh,
                     u=u, F=force, xr=xr, vr=vr, metrics=metrics, stats=stats, sim_wall_s=wall)
