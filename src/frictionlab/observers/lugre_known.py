"""Known-parameter LuGre friction observer (Canudas de Wit, Olsson, Åström, Lischinsky 1995,
IEEE TAC 40(3), the model-based compensation of Section V).

A copy of the bristle dynamics driven by the measured velocity, with an injection of the
position tracking error e = x − x_r:

    dẑ/dt = v − σ0·|v|/(σ0 g(v))·ẑ − k·e,      F̂ = σ0 ẑ + σ1 dẑ/dt + σ2 v

With the true parameters and k = 0 it reproduces z exactly from matching initial conditions;
k > 0 is the paper's term that makes the observer-plus-PD loop passive. Inputs (v, e), output F̂.
"""

from dataclasses import dataclass, field

import casadi as ca

from .._validate import check_fields, nonnegative
from ..model.friction import LuGre, bristle_rate, friction_force


@dataclass(frozen=True)
class LuGreObserver:
    """friction: the (known) LuGre parameters; k: error-injection gain [1/s] (ẑ̇ in rad/s per rad)."""

    friction: LuGre = field(default_factory=LuGre)
    k: float = 1.0

    def __post_init__(self):
        check_fields(self, {"k": nonnegative})


def lugre_observer_rhs(obs: LuGreObserver, zhat, v, e):
    """(dẑ/dt [rad/s], F̂ [N·m]) for observer state ẑ [rad], velocity v [rad/s], error e = x − x_r [rad]."""
    fr = obs.friction
    zdot = bristle_rate(fr, zhat, v) - obs.k * e
    return zdot, friction_force(fr, zhat, zdot, v)


def lugre_observer_function(obs: LuGreObserver) -> ca.Function:
    """Named function ``lugre_observer(zhat, v, e) -> (zhat_dot, Fhat)``."""
    zh, v, e = ca.SX.sym("zhat"), ca.SX.sym("v"), ca.SX.sym("e")
    zdot, fh = lugre_observer_rhs(obs, zh, v, e)
    return ca.Function("lugre_observer", [zh, v, e], [zdot, fh], ["zhat", "v", "e"], ["zhat_dot", "Fhat"])
