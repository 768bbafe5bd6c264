"""Known-parameter LuGre friction observer (Canudas de Wit, Olsson, Åström, Lischinsky 1995,
IEEE TAC 40(3), the model-based compensation of Section V).

A copy of the bristle dynamics driven by the measured velocity, with an injection of the
position tracking error e = x − x_r:

    dẑ/dt = v − σ0·|v|/(σ0 g(v))·ẑ − k·e,      F̂ = σ0 ẑ + σ1 dẑ/dt + σ2 v

With the true parameters and k = 0 it reproduces z exactly from matching initial conditions;
k > 0 is the paper's term that makes the observer-plus-PD loop passive. Inputs (v, e), output F̂.
"""

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import ClassVar

import casadi as ca

from .._validate import check_fields, nonnegative
from ..compensators.base import ObserverKind
from ..model.friction import FRICTION_PARAMS, LuGre, bristle_rate, friction_force, stribeck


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


@dataclass(frozen=True)
class LuGreKnown(ObserverKind):
    """Observer kind "lugre": ``LuGreObserver`` as a kind. k: error-injection gain [1/s]; the
    LuGre fields (sigma0 ... vs, as ``model.friction.LuGre``) are the friction model it knows,
    defaulting in a scenario to its [friction]. State ẑ [rad]; it reads the measured velocity v
    and the reference x_r (e = y − x_r); estimates (y, v, F̂)."""

    k: float = 1.0
    sigma0: float = LuGre.sigma0
    sigma1: float = LuGre.sigma1
    sigma2: float = LuGre.sigma2
    Fc: float = LuGre.Fc
    Fs: float = LuGre.Fs
    vs: float = LuGre.vs

    kind: ClassVar[str] = "lugre"
    STATES: ClassVar[tuple] = ("zhat",)
    SIGNALS: ClassVar[tuple] = ("v", "xr")
    UNITS: ClassVar[dict] = {"k": "1/s", "sigma0": "N*m/rad", "sigma1": "N*m*s/rad", "sigma2": "N*m*s/rad",
                             "Fc": "N*m", "Fs": "N*m", "vs": "rad/s"}
    #: Only the injection gain is a tuning knob; the friction fields are the model it knows.
    BOUNDS: ClassVar[dict] = {"k": (0.0, 1e4)}
    REFERENCE: ClassVar[str] = ("Canudas de Wit, Olsson, Åström, Lischinsky, 'A new model for control of systems "
                                "with friction', IEEE TAC 40(3), 1995, Section V")

    def __post_init__(self):
        check_fields(self, {"k": nonnegative})
        LuGre(**{n: getattr(self, n) for n in FRICTION_PARAMS})   # the friction fields' own rules

    @property
    def friction(self) -> LuGre:
        return LuGre(**{n: getattr(self, n) for n in FRICTION_PARAMS})

    @classmethod
    def known(cls, friction: LuGre, k: float = 1.0) -> "LuGreKnown":
        """The kind knowing ``friction``, with injection gain k."""
        return cls(k=k, **{n: getattr(friction, n) for n in FRICTION_PARAMS})

    @classmethod
    def of(cls, obs: LuGreObserver) -> "LuGreKnown":
        return cls.known(obs.friction, obs.k)

    @staticmethod
    def _split(p):
        return p[0], SimpleNamespace(**{n: p[1 + i] for i, n in enumerate(FRICTION_PARAMS)})

    def rhs(self, xhat, y, u, p, sig):
        k, fr = self._split(p)
        return bristle_rate(fr, xhat[0], sig.v) - k * (y - sig.xr)

    def estimates(self, xhat, y, p, sig):
        _, fr = self._split(p)
        return y, sig.v, friction_force(fr, xhat[0], self.rhs(xhat, y, 0, p, sig), sig.v)

    def state_scale(self, plant) -> tuple:
        return (plant.friction.Fs / plant.friction.sigma0,)

    def step(self, xhat, y, u, p, Ts, sig):
        """The sampled copy: the bristle ODE dẑ/dt = w − α·ẑ, α = σ0|v|/F_ss(v), w = v − k·e, is
        linear in ẑ with v and e held over the sample, so it is stepped exactly,
        ẑ⁺ = e^(−αTs)·ẑ + Ts·φ(αTs)·w with φ(x) = (1 − e^(−x))/x. Forward Euler multiplies the
        error by 1 − αTs and is unstable once αTs > 2: at 1 kHz on the paper's friction already
        at |v| = 1.6 rad/s (α = σ0|v|/Fc up to 1270 |v| 1/s), inside the paper's reference. The
        exact step is stable at every Ts and velocity and first order in Ts like the loop."""
        k, fr = self._split(p)
        x = Ts * fr.sigma0 * ca.fabs(sig.v) / stribeck(fr, sig.v)
        # φ by its series where 1 − e^(−x) cancels (x < 1e-4: truncation x³/24 < 5e-14 relative)
        phi = ca.if_else(x < 1e-4, 1 - x / 2 + x * x / 6, -ca.expm1(-x) / ca.fmax(x, 1e-4))
        return ca.exp(-x) * xhat[0] + Ts * phi * (sig.v - k * (y - sig.xr))

    def stability(self, Ts: float = 0.0) -> str | None:
        """The error ẑ − z obeys d/dt(ẑ − z) = −σ0|v|/g(v)·(ẑ − z) − k·e: dissipative at every
        velocity with k >= 0 (the passivity argument of Canudas de Wit et al.), marginal at rest.
        Sampled, ``step`` multiplies the error by e^(−αTs) ∈ (0, 1]: stable at every Ts."""
        return None

    def stability_margins(self, p, Ts):
        """No sampled bound to check in C: the exact step is stable at every Ts (``stability``)."""
        return []
