"""Static friction feedforward (the Stribeck map) and the PID it is used with in practice.

Observer kind "feedforward", no state:

    F̂ = (Fc + (Fs − Fc)·exp(−(ẋ_r/vs)²))·sgn(ẋ_r) + σ2·ẋ_r

the steady-state LuGre friction (model/friction.py's ``static_friction``) at the *reference*
velocity: the feedforward of practice (Armstrong-Hélouvry, Dupont & Canudas de Wit 1994)
uses ẋ_r because it is noise-free and known ahead, and a map of the measured velocity inside the
loop chatters about v = 0. sgn(ẋ_r) = 0 at ẋ_r = 0, and F̂ jumps where the reference reverses: a
jump in time, which CVODES steps across. x̂ = y and v̂ = the measured velocity (SIGNALS "v"), so
the PID's derivative acts on the tachometer. The kind has no dynamics: nothing to be unstable.

Controller kind "pid":

    u = [m·ẍ_r] + kp·(x_r − x̂) + ki·ξ + kd·(ẋ_r − v̂) [+ F̂],      dξ/dt = x_r − x̂
"""

from dataclasses import dataclass
from types import SimpleNamespace
from typing import ClassVar

import casadi as ca

from .._validate import check_fields, flag, nonnegative, positive
from ..errors import ConfigError
from ..model.friction import LuGre, static_friction
from .base import ControllerKind, ObserverKind
from .ladrc import rigid_loop_stability


@dataclass(frozen=True)
class StribeckFeedforward(ObserverKind):
    """Fc: Coulomb level [N·m]; Fs: static level [N·m]; vs: Stribeck velocity [rad/s];
    sigma2: viscous coefficient [N·m·s/rad]. Defaults: the paper's friction (LuGre's defaults)."""

    Fc: float = LuGre.Fc
    Fs: float = LuGre.Fs
    vs: float = LuGre.vs
    sigma2: float = LuGre.sigma2

    kind: ClassVar[str] = "feedforward"
    SIGNALS: ClassVar[tuple] = ("v", "vr")
    UNITS: ClassVar[dict] = {"Fc": "N·m", "Fs": "N·m", "vs": "rad/s", "sigma2": "N·m·s/rad"}
    BOUNDS: ClassVar[dict] = {"Fc": (0.01, 2.0), "Fs": (0.01, 2.0), "vs": (0.001, 1.0), "sigma2": (0.0, 0.1)}
    REFERENCE: ClassVar[str] = (
        "B. Armstrong-Hélouvry, P. Dupont, C. Canudas de Wit, \"A survey of models, analysis tools and "
        "compensation methods for the control of machines with friction\", Automatica 30(7):1083-1138, 1994")

    def __post_init__(self):
        check_fields(self, {"Fc": positive, "Fs": positive, "vs": positive, "sigma2": nonnegative})
        if self.Fc > self.Fs:
            raise ConfigError(f"{type(self).__name__}.Fc = {self.Fc!r} is invalid: must be <= Fs = {self.Fs!r}")

    @classmethod
    def from_friction(cls, fr: LuGre) -> "StribeckFeedforward":
        """The map of a scenario's or an identified LuGre model."""
        return cls(Fc=fr.Fc, Fs=fr.Fs, vs=fr.vs, sigma2=fr.sigma2)

    def rhs(self, xhat, y, u, p, sig):
        return ca.DM(0, 1)      # DM: concatenates with an SX or an MX loop alike

    def estimates(self, xhat, y, p, sig):
        vr = sig.vr if isinstance(sig.vr, (ca.SX, ca.MX, ca.DM)) else ca.DM(sig.vr)
        fr = SimpleNamespace(Fc=p[0], Fs=p[1], vs=p[2], sigma2=p[3])
        return y, sig.v, static_friction(fr, vr)


@dataclass(frozen=True)
class PID(ControllerKind):
    """kp [N·m/rad], ki [N·m/(rad·s)], kd [N·m·s/rad]; m: inertia for the feedforward [kg·m²];
    feedforward: add m·ẍ_r; rejection: add the observer's F̂ (the friction feedforward)."""

    kp: float = 2.0
    ki: float = 5.0
    kd: float = 0.015
    m: float = 0.0025
    feedforward: bool = True
    rejection: bool = True

    kind: ClassVar[str] = "pid"
    STATES: ClassVar[tuple] = ("xi",)
    UNITS: ClassVar[dict] = {"kp": "N·m/rad", "ki": "N·m/(rad·s)", "kd": "N·m·s/rad", "m": "kg·m²",
                             "feedforward": "flag", "rejection": "flag"}
    BOUNDS: ClassVar[dict] = {"kp": (0.01, 100.0), "ki": (0.0, 1000.0), "kd": (1e-4, 1.0)}
    REFERENCE: ClassVar[str] = ("K. J. Åström, T. Hägglund, \"Advanced PID Control\", ISA, 2006 "
                                "(with the friction feedforward of Armstrong-Hélouvry et al. 1994)")

    def __post_init__(self):
        check_fields(self, {"kp": positive, "ki": nonnegative, "kd": nonnegative, "m": positive,
                            "feedforward": flag, "rejection": flag})

    def law(self, ref, est, p, xc):
        kp, ki, kd, m, ff, rej = (p[i] for i in range(6))
        return ff * m * ref[2] + kp * (ref[0] - est[0]) + ki * xc[0] + kd * (ref[1] - est[1]) + rej * est[2]

    def rhs(self, xc, ref, est, p):
        return ca.vertcat(ref[0] - est[0])

    def stability(self, Ts: float = 0.0) -> str | None:
        """The nominal loop (rigid body m, exact states): see ``ladrc.rigid_loop_stability``."""
        return rigid_loop_stability(self.kp, self.ki, self.kd, self.m, Ts)
