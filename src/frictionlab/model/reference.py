"""Reference trajectories x_r(t) with exact derivatives by automatic differentiation.

Each reference is a frozen dataclass with ``expr(t)`` returning a CasADi expression of the scalar
symbol t; ``derivatives`` differentiates it twice with CasADi's AD (no finite differences).
"""

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .._validate import check_fields, finite, nonnegative, positive
from ..errors import ConfigError
from . import expression


@dataclass(frozen=True)
class PaperReference:
    """Eq. (10): x_r = atan(A·sin(ω t))·(1 − exp(−c t³)) [rad]; A=4, ω=0.5 rad/s, c=0.01 1/s³."""

    amplitude: float = 4.0
    omega: float = 0.5
    c: float = 0.01

    def __post_init__(self):
        check_fields(self, {"amplitude": finite, "omega": positive, "c": positive})

    def expr(self, t):
        return ca.atan(self.amplitude * ca.sin(self.omega * t)) * (1 - ca.exp(-self.c * t**3))


@dataclass(frozen=True)
class Step:
    """Smoothed step of ``amplitude`` [rad] starting at ``t0`` [s], rising over ``rise`` [s].

    Uses the quintic smoothstep (C² at both ends), so the feedforward m·ẍ_r stays bounded.
    """

    amplitude: float = 0.1
    t0: float = 0.5
    rise: float = 0.2

    def __post_init__(self):
        check_fields(self, {"amplitude": finite, "t0": nonnegative, "rise": positive})

    def expr(self, t):
        s = ca.fmin(ca.fmax((t - self.t0) / self.rise, 0), 1)
        return self.amplitude * s**3 * (10 - 15 * s + 6 * s**2)


@dataclass(frozen=True)
class Sine:
    """x_r = amplitude·sin(2π·frequency·t) [rad]."""

    amplitude: float = 0.5
    frequency: float = 0.2

    def __post_init__(self):
        check_fields(self, {"amplitude": finite, "frequency": positive})

    def expr(self, t):
        return self.amplitude * ca.sin(2 * np.pi * self.frequency * t)


@dataclass(frozen=True)
class Expression:
    """A user expression of t, e.g. ``"0.3*sin(2*t)*(1-exp(-t**2))"`` [rad].

    Allowed: numbers, t, pi, + - * / **, and the functions sin cos tan atan exp log sqrt tanh
    abs fmin fmax. Parsed with ``ast`` and evaluated by ``model.expression``'s bounded evaluator
    (never ``eval``): its length, size, depth and constant exponents are capped, and a constant
    part that fails (1/0, an overflow) is a ConfigError at construction.
    """

    text: str = "0.1*sin(t)"

    def __post_init__(self):
        self.expr(ca.SX.sym("t"))

    def expr(self, t):
        value = expression.evaluate(self.text, expression.parse(self.text), t)
        return value + 0 * t  # a constant expression still depends (trivially) on t


Reference = PaperReference | Step | Sine | Expression


def derivatives(ref: Reference, t):
    """(x_r, ẋ_r, ẍ_r) as CasADi expressions of the scalar SX symbol t, by AD."""
    xr = ref.expr(t)
    vr = ca.jacobian(xr, t)
    ar = ca.jacobian(vr, t)
    return xr, vr, ar


def reference_function(ref: Reference) -> ca.Function:
    """Named function ``reference(t) -> (xr, vr, ar)``."""
    t = ca.SX.sym("t")
    return ca.Function("reference", [t], list(derivatives(ref, t)), ["t"], ["xr", "vr", "ar"])


#: Points of [0, t_end] at which ``check_finite`` evaluates a reference.
CHECK_POINTS = 10_001


def check_finite(ref: Reference, t_end: float) -> None:
    """ConfigError unless x_r, ẋ_r and ẍ_r are finite at CHECK_POINTS points spread evenly over
    [0, t_end] [s] (e.g. ``1/t`` at t = 0, ``sqrt(t)``'s slope at 0, ``exp(t**2)`` at 20 s)."""
    t = np.linspace(0.0, float(t_end), CHECK_POINTS)
    values = reference_function(ref).map(CHECK_POINTS)(t[None, :])
    for name, row in zip(("x_r", "its first derivative", "its second derivative"), values):
        bad = ~np.isfinite(np.asarray(row).ravel())
        if bad.any():
            what = f"reference.expression = {expression.quote(ref.text)}" if isinstance(ref, Expression) else f"reference {ref!r}"
            raise ConfigError(f"{what}: {name} is not finite at t = {t[int(np.argmax(bad))]:.6g} s "
                              f"(checked at {CHECK_POINTS:,} points of the horizon [0, {t_end:g}] s)")
