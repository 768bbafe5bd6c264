"""Actuator limits shared by the closed loops and the optimal-control bound."""

import math
from dataclasses import dataclass

import casadi as ca

from ..errors import ConfigError


@dataclass(frozen=True)
class Actuator:
    """u_max: torque limit |u| <= u_max [N·m]; rate_max: |du/dt| <= rate_max [N·m/s]
    (inf: no limit). The continuous closed loop applies u_max; rate_max binds only in the OCP."""

    u_max: float = math.inf
    rate_max: float = math.inf

    def __post_init__(self):
        for name in ("u_max", "rate_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or v <= 0:
                raise ConfigError(f"Actuator.{name} = {v!r} is invalid: must be > 0 (inf for no limit)")

    @property
    def saturates(self) -> bool:
        return math.isfinite(self.u_max)

    def apply(self, u):
        """Saturated torque (identity when u_max is infinite)."""
        return ca.fmin(ca.fmax(u, -self.u_max), self.u_max) if self.saturates else u
