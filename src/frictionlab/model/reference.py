"""Reference trajectories x_r(t) with exact derivatives by automatic differentiation.

Each reference is a frozen dataclass with ``expr(t)`` returning a CasADi expression of the scalar
symbol t; ``derivatives`` differentiates it twice with CasADi's AD (no finite differences).
"""

import ast
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .._validate import check_fields, finite, nonnegative, positive
from ..errors import ConfigError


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


_ALLOWED_FUNCS = {
    "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "atan": ca.atan, "exp": ca.exp,
    "log": ca.log, "sqrt": ca.sqrt, "tanh": ca.tanh, "fabs": ca.fabs, "abs": ca.fabs,
    "fmin": ca.fmin, "fmax": ca.fmax,
}
_ALLOWED_NODES = (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Call, ast.Name, ast.Load,
                  ast.Constant, ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow, ast.USub, ast.UAdd)


@dataclass(frozen=True)
class Expression:
    """A user expression of t, e.g. ``"0.3*sin(2*t)*(1-exp(-t**2))"`` [rad].

    Allowed: numbers, t, pi, + - * / **, and the functions sin cos tan atan exp log sqrt tanh
    abs fmin fmax. Parsed with ``ast``, never ``eval`` on arbitrary code.
    """

    text: str = "0.1*sin(t)"

    def __post_init__(self):
        self._parse()

    def _parse(self) -> ast.Expression:
        try:
            tree = ast.parse(self.text, mode="eval")
        except SyntaxError as exc:
            raise ConfigError(f"reference.expression = {self.text!r} is not a valid expression: {exc.msg}") from None
        for node in ast.walk(tree):
            if not isinstance(node, _ALLOWED_NODES):
                raise ConfigError(f"reference.expression = {self.text!r}: {type(node).__name__} is not allowed; "
                                  f"use numbers, t, pi, + - * / ** and {sorted(_ALLOWED_FUNCS)}")
            if isinstance(node, ast.Name) and node.id not in {"t", "pi", *_ALLOWED_FUNCS}:
                raise ConfigError(f"reference.expression = {self.text!r}: unknown name {node.id!r}; "
                                  f"allowed: t, pi, {', '.join(sorted(_ALLOWED_FUNCS))}")
            if isinstance(node, ast.Call) and not (isinstance(node.func, ast.Name) and node.func.id in _ALLOWED_FUNCS):
                raise ConfigError(f"reference.expression = {self.text!r}: only calls to {sorted(_ALLOWED_FUNCS)} are allowed")
            if isinstance(node, ast.Constant) and not isinstance(node.value, (int, float)):
                raise ConfigError(f"reference.expression = {self.text!r}: constant {node.value!r} is not a number")
        return tree

    def expr(self, t):
        code = compile(self._parse(), "<reference>", "eval")
        value = eval(code, {"__builtins__": {}}, {"t": t, "pi": np.pi, **_ALLOWED_FUNCS})  # noqa: S307 (AST-whitelisted)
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
