"""The compensator interface: what an observer kind and a controller kind declare.

A *kind* is a frozen dataclass whose numeric fields are its parameters (in field order: the
order of its parameter vector p) and whose class attributes and methods declare the rest. The
loops (continuous, sampled), sweeps, tuning, the OCP ladder and codegen read only this
interface, so a user's own kind runs everywhere a built-in one does.

Observer kinds::

    STATES    names of the observer's states (may be empty: "none" reads the true states)
    UNITS     {parameter: unit}; BOUNDS {parameter: (low, high)}: the tuning box
    SIGNALS   measured signals the observer reads besides y and u: a subset of SIGNAL_NAMES
    rhs(xhat, y, u, p, sig)          dx̂/dt (CasADi), continuous loop
    step(xhat, y, u, p, Ts, sig)     x̂[k] from x̂[k-1] for the sampled loop (default: forward Euler)
    estimates(xhat, y, p, sig)       (x̂, v̂, F̂): position, velocity, friction torque [N·m]
    stability(Ts)                    None if the observer's linearised error dynamics are stable
                                     at sample time Ts (0: continuous), else why not
    stability_margins(p, Ts)         optional: CasADi expressions, each > 0 iff ``stability(Ts)``
                                     passes, for the generated C's check_params (None: codegen
                                     checks Jury's criterion on the linearised Euler step at rest)

Controller kinds::

    STATES, UNITS, BOUNDS as above (STATES: e.g. a PID's integral)
    law(ref, est, p, xc)             u [N·m] from ref = (x_r, ẋ_r, ẍ_r), est = (x̂, v̂, F̂)
    rhs(xc, ref, est, p)             dxc/dt of the controller's states (stateless: empty)

``sig`` is a namespace with the declared signals: ``v`` the measured velocity [rad/s] (a
tachometer: the model-based observer's input), ``x`` the true position [rad] (an ideal sensor:
the "none" kind's; in the continuous loop the same as y), ``xr, vr, ar`` the reference. In the
sampled loop y is the sample (quantised, noisy), x and v the plant's at the sample instant and
xr, vr, ar the reference's. ``p`` is a CasADi
vector ordered as ``param_names()``; its entries may be numbers or symbols, so every method must
be written in CasADi operations (``ca.fabs``, ``ca.if_else``...), never Python branches on p.
"""

import dataclasses
import math
from types import SimpleNamespace
from typing import ClassVar

import casadi as ca
import numpy as np

from ..errors import ConfigError

#: Signals a kind may read besides y (measured position) and u (applied torque).
SIGNAL_NAMES = ("v", "xr", "vr", "ar", "x")


class _Kind:
    """Shared by observer and controller kinds: parameters from the dataclass's numeric fields."""

    kind: ClassVar[str] = ""
    STATES: ClassVar[tuple] = ()
    UNITS: ClassVar[dict] = {}
    BOUNDS: ClassVar[dict] = {}
    #: Citation of the method (shown in reports and docs).
    REFERENCE: ClassVar[str] = ""

    @classmethod
    def param_names(cls) -> tuple:
        return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get("param", True))

    @classmethod
    def nx(cls) -> int:
        return len(cls.STATES)

    def vector(self) -> np.ndarray:
        """Numeric parameter vector p, ordered as ``param_names()`` (booleans as 0/1)."""
        return np.array([float(getattr(self, n)) for n in self.param_names()], dtype=float)

    @property
    def label(self) -> str:
        """The kind's name in tables and JSON: ``kind``, else its registry name or import path."""
        if self.kind:
            return self.kind
        from .registry import kind_name   # the registry imports this module

        return kind_name(self)

    def check(self) -> None:
        """Every parameter a finite real number; kinds add their own rules in __post_init__."""
        for n in self.param_names():
            v = getattr(self, n)
            if isinstance(v, bool):
                continue
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{type(self).__name__}.{n} = {v!r} is invalid: must be a finite real number")


class ObserverKind(_Kind):
    SIGNALS: ClassVar[tuple] = ()

    def rhs(self, xhat, y, u, p, sig):
        raise NotImplementedError

    def step(self, xhat, y, u, p, Ts, sig):
        """Forward Euler of ``rhs``: the stated default discretisation."""
        return xhat + Ts * self.rhs(xhat, y, u, p, sig)

    def estimates(self, xhat, y, p, sig):
        raise NotImplementedError

    def state_scale(self, plant) -> tuple:
        """Typical magnitude of each state (for the integrator's scaling); 1 by default."""
        return (1.0,) * self.nx()

    def stability(self, Ts: float = 0.0) -> str | None:
        """Linearise the error dynamics at x̂ = 0, y = u = 0 with these parameters: continuous
        (Ts = 0) needs every eigenvalue of ∂rhs/∂x̂ in the open left half plane, sampled every
        eigenvalue of ∂step/∂x̂ inside the unit circle. Kinds with a sharper check override it."""
        n = self.nx()
        if n == 0:
            return None
        xh, y, u = ca.SX.sym("xhat", n), ca.SX(0), ca.SX(0)
        p = ca.DM(self.vector())
        sig = SimpleNamespace(**{k: ca.SX(0) for k in SIGNAL_NAMES})
        f = self.rhs(xh, y, u, p, sig) if Ts == 0 else self.step(xh, y, u, p, Ts, sig)
        J = np.array(ca.evalf(ca.substitute(ca.jacobian(f, xh), xh, ca.DM.zeros(n))))
        ev = np.linalg.eigvals(J)
        if Ts == 0:
            worst = float(np.max(ev.real))
            return None if worst < 0 else f"an error-dynamics eigenvalue has real part {worst:.3g} >= 0"
        worst = float(np.max(np.abs(ev)))
        return None if worst < 1 else f"at Ts = {Ts:g} s an eigenvalue of the discrete step has |z| = {worst:.4g} >= 1"

    def stability_margins(self, p, Ts):
        """The sampled check of ``stability(Ts)`` as CasADi expressions of p (symbols) and Ts, each
        > 0 iff stable, for C; None: the default (codegen's Jury criterion at rest)."""
        return None


class ControllerKind(_Kind):
    def law(self, ref, est, p, xc):
        raise NotImplementedError

    def rhs(self, xc, ref, est, p):
        return ca.SX(0, 1)

    def step(self, xc, ref, est, p, Ts):
        return xc + Ts * self.rhs(xc, ref, est, p)


#: Members a user's observer / controller class must have, checked when it is resolved (a
#: subclass of ObserverKind / ControllerKind inherits all but rhs, estimates and law).
OBSERVER_MEMBERS = ("STATES", "SIGNALS", "rhs", "step", "estimates", "stability", "state_scale", "param_names",
                    "vector", "nx")
CONTROLLER_MEMBERS = ("STATES", "law", "rhs", "param_names", "vector", "nx")
