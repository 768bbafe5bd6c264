"""A user's observer kind, not shipped in frictionlab: a Luenberger observer of position,
velocity and a first-order (Gauss-Markov) disturbance, tuned by one bandwidth.

Disturbance model: the friction acceleration d = −F/m decays towards zero with time constant
tau between kicks, ḋ = −d/tau (Johnson's disturbance-accommodating observer; tau → ∞ is an ESO):

    dx̂/dt = v̂ + l1·(y − x̂)
    dv̂/dt = u/m + d̂ + l2·(y − x̂)
    dd̂/dt = −d̂/tau + l3·(y − x̂)

The error dynamics have the characteristic polynomial s³ + (l1 + 1/tau)s² + (l2 + l1/tau)s +
(l3 + l2/tau); l1 = 3w − 1/tau, l2 = 3w² − l1/tau, l3 = w³ − l2/tau put all three poles at −w.
The friction estimate is F̂ = −m·d̂.

Use it by import path (``kind = "observer:GaussMarkov"`` with this folder on PYTHONPATH) or pass
``GaussMarkov(...)`` to ``frictionlab.loop.Case`` directly.
"""

import math
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca

from frictionlab.compensators.base import ObserverKind
from frictionlab.errors import ConfigError


@dataclass(frozen=True)
class GaussMarkov(ObserverKind):
    """w: observer bandwidth [rad/s] (every error pole at −w); tau: the disturbance's time
    constant [s]; m: the inertia the observer assumes [kg·m²]."""

    w: float = 60.0
    tau: float = 0.5
    m: float = 0.0025

    kind: ClassVar[str] = "markov"
    STATES: ClassVar[tuple] = ("xhat", "vhat", "dhat")
    UNITS: ClassVar[dict] = {"w": "rad/s", "tau": "s", "m": "kg*m^2"}
    BOUNDS: ClassVar[dict] = {"w": (1.0, 1e4), "tau": (1e-3, 100.0)}
    REFERENCE: ClassVar[str] = ("Johnson, 'Accommodation of external disturbances in linear regulator and "
                                "servomechanism problems', IEEE TAC 16(6), 1971")

    def __post_init__(self):
        for name in ("w", "tau", "m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"GaussMarkov.{name} = {value!r} is invalid: must be a finite number > 0")

    @staticmethod
    def gains(w, tau):
        """(l1, l2, l3) placing the three error poles at −w (numbers or CasADi symbols)."""
        l1 = 3 * w - 1 / tau
        l2 = 3 * w**2 - l1 / tau
        return l1, l2, w**3 - l2 / tau

    def rhs(self, xhat, y, u, p, sig):
        w, tau, m = p[0], p[1], p[2]
        l1, l2, l3 = self.gains(w, tau)
        e = y - xhat[0]
        return ca.vertcat(xhat[1] + l1 * e, u / m + xhat[2] + l2 * e, -xhat[2] / tau + l3 * e)

    def estimates(self, xhat, y, p, sig):
        return xhat[0], xhat[1], -p[2] * xhat[2]

    def state_scale(self, plant) -> tuple:
        return (1.0, 1.0, plant.friction.Fs / plant.m)   # d̂ ~ F/m
