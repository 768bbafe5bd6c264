"""One-mass servo axis with LuGre friction (paper eq. 1).

State x = (position [rad], velocity [rad/s], bristle state z [rad]); input u: motor torque [N·m].
The input is any CasADi expression of time and state, so one model serves torque ramps, springs,
open-loop observer tests and closed loops alike.
"""

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca

from .._validate import check_fields, positive
from .friction import LuGre, lugre

STATE_NAMES = ("x", "v", "z")


@dataclass(frozen=True)
class Plant:
    """m: inertia [kg·m²]; friction: LuGre parameters."""

    m: float = 0.0025
    friction: LuGre = field(default_factory=LuGre)

    def __post_init__(self):
        check_fields(self, {"m": positive})

    def state_scale(self) -> tuple[float, float, float]:
        """Typical magnitudes of (x, v, z), so an absolute tolerance resolves each state."""
        return (1.0, 1.0, self.friction.z_max)


def plant_rhs(plant: Plant, x, u):
    """ẋ and friction torque F for state x (3-vector expression) and torque u."""
    vel, z = x[1], x[2]
    zdot, force = lugre(plant.friction, z, vel)
    return ca.vertcat(vel, (u - force) / plant.m, zdot), force


def plant_function(plant: Plant) -> ca.Function:
    """Named CasADi function ``plant(t, x, u) -> (xdot, F)``; t is unused (autonomous plant)."""
    t, x, u = ca.SX.sym("t"), ca.SX.sym("x", 3), ca.SX.sym("u")
    xdot, force = plant_rhs(plant, x, u)
    return ca.Function("plant", [t, x, u], [xdot, force], ["t", "x", "u"], ["xdot", "F"])


def plant_ode(plant: Plant, input_law: Callable) -> dict:
    """ODE dict for ``ca.integrator`` with the torque ``u = input_law(t, x)``.

    ``input_law`` receives CasADi symbols t (scalar) and x (3-vector) and returns the torque
    expression. The returned dict also carries "u_expr" and "F_expr" for outputs.
    """
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 3)
    u = input_law(t, x)
    xdot, force = plant_rhs(plant, x, u)
    return {"t": t, "x": x, "ode": xdot, "u_expr": u, "F_expr": force}
