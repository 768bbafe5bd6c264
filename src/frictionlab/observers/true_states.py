"""The "true states" observer kind: no observer, the controller reads the true (x, v) and no
friction estimate. Kind "none", today's cases without an observer (the paper's pd_true)."""

from dataclasses import dataclass
from typing import ClassVar

import casadi as ca

from ..compensators.base import ObserverKind


@dataclass(frozen=True)
class TrueStates(ObserverKind):
    """No states, no parameters: estimates (x, v, 0) from the plant's true position and velocity."""

    kind: ClassVar[str] = "none"
    SIGNALS: ClassVar[tuple] = ("x", "v")
    REFERENCE: ClassVar[str] = "full-state feedback (the ideal sensor), the paper's PD with true states"

    def rhs(self, xhat, y, u, p, sig):
        return ca.SX(0, 1)

    def step(self, xhat, y, u, p, Ts, sig):
        return ca.SX(0, 1)

    def estimates(self, xhat, y, p, sig):
        return sig.x, sig.v, ca.SX(0)
