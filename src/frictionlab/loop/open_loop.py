"""Observers in open loop: the plant driven by a given torque law, several observers watching it.

All observers see the same position and the same applied torque, in one symbolic ODE, so their
estimates are compared on exactly the same motion (the paper's Fig. 4).
"""

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..integrate import Horizon, Tolerances, cvodes, run, scaled_dae
from ..model.plant import Plant, plant_rhs
from ..observers.eso import ESO, eso_rhs, estimates


@dataclass
class OpenLoopResult:
    """Plant motion under the open-loop torque and each observer's estimates (dict by name)."""

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    z: np.ndarray
    u: np.ndarray
    F: np.ndarray
    estimates: dict = field(default_factory=dict)  # name -> {"xhat", "vhat", "Fhat"}
    stats: dict = field(default_factory=dict)
    sim_wall_s: float = float("nan")


def simulate_open_loop(plant: Plant, torque: Callable, observers: dict[str, ESO], *,
                       horizon: Horizon = Horizon(t_end=8.0), tol: Tolerances = Tolerances(),
                       name: str = "open_loop") -> OpenLoopResult:
    """Drive the plant with ``u = torque(t, x)`` (CasADi expression builder) from rest and run
    every observer on its position and torque."""
    names = list(observers)
    t, X = ca.SX.sym("t"), ca.SX.sym("X", 3 + 3 * len(names))
    xp = X[:3]
    u = torque(t, xp)
    xdot, force = plant_rhs(plant, xp, u)
    rhs, scale, outs = [xdot], list(plant.state_scale()), [u, force]
    for i, key in enumerate(names):
        obs, xo = observers[key], X[3 + 3 * i: 6 + 3 * i]
        p = ca.DM(obs.vector())
        rhs.append(eso_rhs(xo, xp[0], u, p))
        scale += list(obs.state_scale(plant.friction.Fs / plant.m))
        outs += list(estimates(xo, p))
    scale = np.array(scale)
    tgrid = horizon.grid()
    dae, _ = scaled_dae(t, X, ca.vertcat(*rhs), scale)
    F = cvodes(name, dae, tgrid, tol)
    out, wall, stats = run(F, case=name, x0=np.zeros(X.numel()))
    Xg = out["xf"] * scale[:, None]
    Y = np.asarray(ca.Function("outs", [t, X], [ca.vertcat(*outs)]).map(tgrid.size)(tgrid[None, :], Xg))
    est = {key: {"xhat": Y[2 + 3 * i], "vhat": Y[3 + 3 * i], "Fhat": Y[4 + 3 * i]} for i, key in enumerate(names)}
    return OpenLoopResult(t=tgrid, x=Xg[0], v=Xg[1], z=Xg[2], u=Y[0], F=Y[1], estimates=est,
                          stats=stats, sim_wall_s=wall)
