"""Linear ADRC in Gao's bandwidth parametrisation (Gao, ACC 2003): observer and controller kinds.

Observer (the linear ESO with b0 = 1/m), states (x̂ [rad], v̂ [rad/s], δ̂ [rad/s²]):

    dx̂/dt = v̂ + l1·(y − x̂),  dv̂/dt = b0·u + δ̂ + l2·(y − x̂),  dδ̂/dt = l3·(y − x̂)
    l1 = 3·ω_o,  l2 = 3·ω_o²,  l3 = ω_o³

The error dynamics have the characteristic polynomial (s + ω_o)³; F̂ = −m·δ̂ (δ = −F/m).
Their forward-Euler step has the triple eigenvalue 1 − ω_o·Ts: stable iff ω_o·Ts < 2.

Controller, Gao's law with the reference's derivatives, kp = ω_c², kd = 2·ω_c [acceleration units]:

    u0 = [ẍ_r] + kp·(x_r − x̂) + kd·(ẋ_r − v̂),      u = (u0 − δ̂)/b0 = m·u0 + F̂

With exact estimates the tracking error obeys ë + 2ω_c·ė + ω_c²·e = 0 (both poles at −ω_c).
"""

from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np

from .._validate import check_fields, flag, positive
from .base import ControllerKind, ObserverKind

GAO = ("Z. Gao, \"Scaling and bandwidth-parameterization based controller tuning\", "
       "Proc. American Control Conference, pp. 4989-4996, 2003")


@dataclass(frozen=True)
class LADRC(ObserverKind):
    """wo: observer bandwidth ω_o [rad/s]; m: the inertia the observer assumes, b0 = 1/m [kg·m²]."""

    wo: float = 150.0
    m: float = 0.0025

    kind: ClassVar[str] = "ladrc"
    STATES: ClassVar[tuple] = ("xhat", "vhat", "dhat")
    UNITS: ClassVar[dict] = {"wo": "rad/s", "m": "kg·m²"}
    BOUNDS: ClassVar[dict] = {"wo": (1.0, 3000.0)}
    REFERENCE: ClassVar[str] = GAO

    def __post_init__(self):
        check_fields(self, {"wo": positive, "m": positive})

    def gains(self) -> tuple[float, float, float]:
        """(l1, l2, l3) = (3ω_o, 3ω_o², ω_o³)."""
        return 3 * self.wo, 3 * self.wo ** 2, self.wo ** 3

    def rhs(self, xhat, y, u, p, sig):
        wo, m = p[0], p[1]
        e = y - xhat[0]
        return ca.vertcat(xhat[1] + 3 * wo * e, u / m + xhat[2] + 3 * wo ** 2 * e, wo ** 3 * e)

    def estimates(self, xhat, y, p, sig):
        return xhat[0], xhat[1], -p[1] * xhat[2]

    def state_scale(self, plant) -> tuple:
        return (1.0, 1.0, plant.friction.Fs / plant.m)

    def stability(self, Ts: float = 0.0) -> str | None:
        """Continuous: poles (s + ω_o)³, always stable. Forward Euler: the triple eigenvalue
        1 − ω_o·Ts, inside the unit circle iff ω_o·Ts < 2 (exact: the numeric eigenvalues of a
        triple, defective root are off by ~1e-5 relative, so no eigen-solver is used)."""
        if Ts == 0 or self.wo * Ts < 2:
            return None
        return (f"at Ts = {Ts:g} s the LADRC observer's Euler step is unstable: ω_o·Ts = {self.wo * Ts:.4g} >= 2 "
                f"(needs Ts < {2 / self.wo:.4g} s)")


@dataclass(frozen=True)
class LADRCController(ControllerKind):
    """wc: controller bandwidth ω_c [rad/s]; m: inertia, b0 = 1/m [kg·m²]; feedforward: add m·ẍ_r
    (Gao's u0 with the reference's second derivative)."""

    wc: float = 30.0
    m: float = 0.0025
    feedforward: bool = True

    kind: ClassVar[str] = "ladrc"
    UNITS: ClassVar[dict] = {"wc": "rad/s", "m": "kg·m²", "feedforward": "flag"}
    BOUNDS: ClassVar[dict] = {"wc": (1.0, 500.0)}
    REFERENCE: ClassVar[str] = GAO

    def __post_init__(self):
        check_fields(self, {"wc": positive, "m": positive, "feedforward": flag})

    def gains(self) -> tuple[float, float]:
        """(kp, kd) = (ω_c², 2ω_c) [1/s², 1/s]."""
        return self.wc ** 2, 2 * self.wc

    def law(self, ref, est, p, xc):
        wc, m, ff = p[0], p[1], p[2]
        u0 = ff * ref[2] + wc ** 2 * (ref[0] - est[0]) + 2 * wc * (ref[1] - est[1])
        return m * u0 + est[2]

    def rhs(self, xc, ref, est, p):
        return ca.DM(0, 1)      # stateless; DM, unlike the default SX(0, 1), also joins an MX loop

    def stability(self, Ts: float = 0.0) -> str | None:
        """The nominal loop (rigid body m, exact states): see ``rigid_loop_stability``."""
        return rigid_loop_stability(self.m * self.wc ** 2, 0.0, 2 * self.m * self.wc, self.m, Ts)


def rigid_loop_stability(kp: float, ki: float, kd: float, m: float, Ts: float = 0.0) -> str | None:
    """Stability of u = kp·e + ki·∫e + kd·ė on the rigid body m·ẍ = u with exact states.

    Ts = 0: Routh-Hurwitz on m·s³ + kd·s² + kp·s + ki (ki = 0: m·s² + kd·s + kp), i.e. kp, kd > 0
    and kp·kd > m·ki. Ts > 0: the sampled loop, the body under zero-order hold (exact) and the
    integral by forward Euler, needs the spectral radius of its transition matrix below 1.
    kp [N·m/rad], ki [N·m/(rad·s)], kd [N·m·s/rad].
    """
    if Ts == 0:
        if kp > 0 and kd > 0 and ki >= 0 and kp * kd > m * ki:
            return None
        return f"the nominal loop is unstable: needs kp, kd > 0 and kp·kd > m·ki (kp = {kp:g}, ki = {ki:g}, kd = {kd:g}, m = {m:g})"
    # state (e, ė, ∫e) with a constant reference: u = −(kp·x + kd·v + ki·ξ) in error coordinates
    b = np.array([Ts ** 2 / (2 * m), Ts / m, 0.0])
    A = np.array([[1.0, Ts, 0.0], [0.0, 1.0, 0.0], [Ts, 0.0, 1.0]]) - np.outer(b, [kp, kd, ki])
    if ki == 0:
        A = A[:2, :2]
    radius = float(np.max(np.abs(np.linalg.eigvals(A))))
    if radius < 1:
        return None
    return f"at Ts = {Ts:g} s the nominal sampled loop is unstable: spectral radius {radius:.4g} >= 1"
