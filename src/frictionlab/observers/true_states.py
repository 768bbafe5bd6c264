"""The "true states" observer kind: no observer, the controller reads the true (x, v) and no
friction estimate. Kind "none", the cases without an observer (the paper's pd_true).

x and v are the true position and velocity (signals "x" and "v"): in the continuous loop x is
the measured y (its sensor is ideal), in the sampled loop the sampled plant position before the
encoder and the noise: the idealised baseline."""

from dataclasses import dataclass
from typing import ClassVar

import casadi as ca

from ..compensators.base import ObserverKind


@dataclass(frozen=True)
class TrueStates(ObserverKind):
    """No states, no parameters: estimates (x, v, 0) from the plant's position and velocity."""

    kind: ClassVar[str] = "none"
    SIGNALS: ClassVar[tuple] = ("x", "v")
    REFERENCE: ClassVar[str] = "full-state feedback (the ideal sensor), the paper's PD with true states"

    # DM: an empty state and a zero estimate that join an SX or an MX loop alike
    def rhs(self, xhat, y, u, p, sig):
        return ca.DM(0, 1)

    def step(self, xhat, y, u, p, Ts, sig):
        return ca.DM(0, 1)

    def estimates(self, xhat, y, p, sig):
        return sig.x, sig.v, ca.DM(0)
