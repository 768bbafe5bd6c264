"""LuGre dynamic friction (paper eqs. 2-3) and its static (Stribeck) map.

Units are SI for the rotary axis (N·m, rad, rad/s); the translational literature uses the same
equations with N, m, m/s and the same numbers.
"""

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .._validate import check_fields, nonnegative, positive
from ..errors import ConfigError


@dataclass(frozen=True)
class LuGre:
    """LuGre friction parameters.

    sigma0: bristle stiffness [N·m/rad]; sigma1: bristle damping [N·m·s/rad];
    sigma2: viscous coefficient, the paper's f_v [N·m·s/rad]; Fc: Coulomb level [N·m];
    Fs: static (breakaway) level [N·m]; vs: Stribeck velocity [rad/s].
    """

    sigma0: float = 280.0
    sigma1: float = 1.0
    sigma2: float = 0.0
    Fc: float = 0.22
    Fs: float = 0.39
    vs: float = 0.1

    def __post_init__(self):
        check_fields(self, {"sigma0": positive, "sigma1": nonnegative, "sigma2": nonnegative,
                            "Fc": positive, "Fs": positive, "vs": positive})
        if self.Fc > self.Fs:
            raise ConfigError(f"LuGre.Fc = {self.Fc!r} is invalid: must be <= Fs = {self.Fs!r}")

    @property
    def z_max(self) -> float:
        """Bound on |z| for a bristle state that starts inside it [rad]: Fs/σ0."""
        return self.Fs / self.sigma0


#: The LuGre parameters in the order of every parameter vector that carries them (the loops',
#: the identification's): the dataclass's fields, so a new parameter is added in one place.
FRICTION_PARAMS = tuple(f.name for f in dataclasses.fields(LuGre))


def stribeck(fr: LuGre, v):
    """σ0·g(v) of eq. (3): the steady-sliding friction level at velocity v [N·m].

    Works on CasADi expressions and on numpy arrays alike.
    """
    lib = ca if isinstance(v, (ca.SX, ca.MX, ca.DM)) else np
    return fr.Fc + (fr.Fs - fr.Fc) * lib.exp(-(v / fr.vs) ** 2)


def static_friction(fr: LuGre, v):
    """Steady-state LuGre friction at constant velocity v: σ0·g(v)·sgn(v) + σ2·v [N·m]."""
    lib = ca if isinstance(v, (ca.SX, ca.MX, ca.DM)) else np
    return stribeck(fr, v) * lib.sign(v) + fr.sigma2 * v


def bristle_rate(fr: LuGre, z, v, absv=None):
    """ż = v − σ0·|v|/(σ0 g(v))·z of eq. (2) [rad/s]; ``absv`` replaces |v| where a caller needs a
    smooth stand-in (the OCP's sqrt(v² + ε_v²)). ``fr`` may hold numbers or CasADi symbols."""
    absv = ca.fabs(v) if absv is None else absv
    return v - fr.sigma0 * absv / stribeck(fr, v) * z


def friction_force(fr: LuGre, z, zdot, v):
    """F = σ0·z + σ1·ż + σ2·v of eq. (3) [N·m]."""
    return fr.sigma0 * z + fr.sigma1 * zdot + fr.sigma2 * v


def lugre(fr: LuGre, z, v, *, absv=None):
    """Bristle rate ż and friction torque F for bristle state z [rad] at velocity v [rad/s]: the one
    LuGre of the plant, the model-based observer, the OCP and the identification."""
    zdot = bristle_rate(fr, z, v, absv)
    return zdot, friction_force(fr, z, zdot, v)


def lugre_function(fr: LuGre) -> ca.Function:
    """Named CasADi function ``lugre(z, v) -> (zdot, F)``."""
    z, v = ca.SX.sym("z"), ca.SX.sym("v")
    zdot, force = lugre(fr, z, v)
    return ca.Function("lugre", [z, v], [zdot, force], ["z", "v"], ["zdot", "F"])
