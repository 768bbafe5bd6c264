"""The closed loop with its parameters symbolic: one CVODES function of (x0, p) for all gains.

A minimal parametric version of ``loop.closed.closed_loop_model`` (same plant, observer and
controller expressions, same state scaling, the same ∫e² and ∫u² carried as extra states), with
p ordered as PARAM_NAMES so that CasADi differentiates the integrator call with respect to p by
CVODES sensitivities (forward or adjoint). Metrics only: integrated straight to t_end.
"""

import functools
import math
from dataclasses import dataclass
from types import SimpleNamespace

import casadi as ca
import numpy as np

from ..controllers.pd import control_law
from ..errors import ConfigError
from ..integrate import Tolerances, cvodes, scaled_dae
from ..model.actuator import saturate
from ..model.friction import lugre
from ..model.reference import Reference, derivatives
from ..observers.eso import eso_rhs, estimates

PARAM_NAMES = ("plant.m", "friction.sigma0", "friction.sigma1", "friction.sigma2", "friction.Fc", "friction.Fs",
               "friction.vs", "observer.l1", "observer.l2", "observer.l3", "observer.a", "observer.eps", "observer.m",
               "controller.kp", "controller.kd", "controller.a", "controller.eps", "controller.m",
               "controller.feedforward", "controller.rejection", "actuator.u_max", "actuator.rate_max")
_IDX = {n: i for i, n in enumerate(PARAM_NAMES)}


@dataclass(frozen=True)
class LoopStructure:
    """Everything that fixes the symbolic graph (the cache key of ``loop_function``)."""

    observer: bool
    reference: Reference
    saturates: bool
    t_end: float
    tol: Tolerances
    z_scale: float        # bristle-state scale Fs/σ0 of the nominal friction [rad]
    d_scale: float        # disturbance-estimate scale Fs/m [rad/s²]


def structure_of(plant, case, reference, t_end, tol, actuator) -> LoopStructure:
    if actuator.rate_limited:
        raise ConfigError("actuator.rate_max: the tuner's closed loop has no rate limiter; "
                          "remove rate_max from [actuator] to tune")
    return LoopStructure(observer=case.observer is not None, reference=reference, saturates=actuator.saturates,
                         t_end=float(t_end), tol=tol, z_scale=plant.friction.z_max,
                         d_scale=plant.friction.Fs / plant.m)


def param_vector(plant, case, actuator) -> np.ndarray:
    """Numeric p ordered as PARAM_NAMES (observer entries are placeholders without an observer)."""
    fr, c, o = plant.friction, case.controller, case.observer
    obs = (o.l1, o.l2, o.l3, o.a, o.eps, o.m) if o is not None else (1.0, 1.0, 1.0, 1.0, 1.0, plant.m)
    u_max = actuator.u_max if actuator.saturates else 1e30
    rate = actuator.rate_max if math.isfinite(actuator.rate_max) else 1e30
    return np.array([plant.m, fr.sigma0, fr.sigma1, fr.sigma2, fr.Fc, fr.Fs, fr.vs, *obs, c.kp, c.kd, c.a, c.eps, c.m,
                     float(c.feedforward), float(c.rejection), u_max, rate], dtype=float)


def loop_model(s: LoopStructure) -> dict:
    """SX closed loop: t, X, p, xdot, quad (e², u²), scale."""
    nx = 6 if s.observer else 3
    t, X, p = ca.SX.sym("t"), ca.SX.sym("X", nx), ca.SX.sym("p", len(PARAM_NAMES))
    P = {n: p[i] for i, n in enumerate(PARAM_NAMES)}
    fr = SimpleNamespace(**{k: P[f"friction.{k}"] for k in ("sigma0", "sigma1", "sigma2", "Fc", "Fs", "vs")})
    xr, vr, ar = derivatives(s.reference, t)
    if s.observer:
        po = ca.vertcat(*(P[f"observer.{k}"] for k in ("l1", "l2", "l3", "a", "eps", "m")))
        est = X[3:6]
    else:
        est = ca.vertcat(X[0], X[1], 0)
    pc = ca.vertcat(*(P[f"controller.{k}"] for k in ("kp", "kd", "a", "eps", "m", "feedforward", "rejection")))
    u = control_law(ca.vertcat(xr, vr, ar), est, pc)
    if s.saturates:
        u = saturate(u, P["actuator.u_max"])
    zdot, force = lugre(fr, X[2], X[1])
    xdot = ca.vertcat(X[1], (u - force) / P["plant.m"], zdot)
    scale = [1.0, 1.0, s.z_scale]
    if s.observer:
        xdot = ca.vertcat(xdot, eso_rhs(X[3:6], X[0], u, po))
        scale += [1.0, 1.0, s.d_scale]
    return {"t": t, "X": X, "p": p, "xdot": xdot, "quad": ca.vertcat((xr - X[0]) ** 2, u**2), "scale": np.array(scale)}


@functools.lru_cache(maxsize=16)
def loop_function(s: LoopStructure) -> ca.Function:
    """MX function ``loop(x0, p) -> (ise, effort, xf)`` over one CVODES call with p its parameter,
    so ca.gradient / ca.jacobian of ise with respect to p use CVODES adjoint / forward sensitivities."""
    m = loop_model(s)
    nx = m["X"].numel()
    Xa = ca.SX.sym("Xa", nx + 2)
    rhs = ca.substitute(ca.vertcat(m["xdot"], m["quad"]), m["X"], Xa[:nx])
    dae, xi = scaled_dae(m["t"], Xa, rhs, np.r_[m["scale"], 1.0, 1.0])
    dae["p"] = m["p"]
    F = cvodes("tune_loop", dae, np.array([0.0, s.t_end]), s.tol, disable_internal_warnings=True)
    x0, p = ca.MX.sym("x0", nx), ca.MX.sym("p", len(PARAM_NAMES))
    xf = F(x0=ca.vertcat(x0 / ca.DM(m["scale"]), 0, 0), p=p)["xf"][:, -1]   # column 0 is t = 0
    return ca.Function("loop", [x0, p], [xf[nx], xf[nx + 1], xf[:nx] * ca.DM(m["scale"])],
                       ["x0", "p"], ["ise", "effort", "xf"])
