"""C kernels of any observer and controller kind built from its CasADi interface
(``compensators.base``): the kind's own ``step`` and ``estimates``, ``law`` and state ``step``.

Kernels (CasADi's calling convention, private to the generated folder), for a folder prefix P:

- ``P_observer_kernel(xhat, y, u, sig, p) -> (xhat_next, est)``: x̂[k] = kind.step(x̂[k−1], y[k],
  u[k−1], p, Ts, sig[k]) and est = kind.estimates(x̂[k], y[k], p, sig[k]) = (x̂, v̂, F̂);
  p = the kind's parameters then Ts, sig = the kind's declared SIGNALS in SIGNAL_NAMES order;
- ``P_control_kernel(ref, est, xc, p, Ts) -> (u, xc_next)``: u = the law saturated to |u| <= u_max,
  xc_next = kind.step(xc, ref, est, p, Ts); p = the kind's parameters then u_max;
- ``P_init_kernel(y0, p) -> xhat0``: the observer's rest state at y = y0 (u = 0, signals 0) of its
  linearisation at x̂ = 0: x̂0 = −J⁻¹·B·y0, J = ∂rhs/∂x̂, B = ∂rhs/∂y; zero when J is singular at the
  defaults (a kind whose rest state does not follow y, e.g. the bristle copy of "lugre");
- ``P_check_kernel(p) -> margins``: the kind's ``stability_margins(p, Ts)`` if it declares them,
  else Jury's criterion for the eigenvalues of ∂step/∂x̂ at rest (the default
  ``ObserverKind.stability``; observers with 1 to 3 states): every margin > 0 iff stable.
"""

import dataclasses
import math
import re
from types import SimpleNamespace

import casadi as ca
import numpy as np

from ..compensators.base import SIGNAL_NAMES
from ..errors import ConfigError
from ..observers.true_states import TrueStates

#: C keywords and the API's own field names: a parameter or state named so cannot be a struct field.
_RESERVED = {"auto", "break", "case", "char", "const", "continue", "default", "do", "double", "else", "enum",
             "extern", "float", "for", "goto", "if", "inline", "int", "long", "register", "restrict", "return",
             "short", "signed", "sizeof", "static", "struct", "switch", "typedef", "union", "unsigned", "void",
             "volatile", "while", "_Bool", "_Complex", "_Imaginary"}


def law_owner(cls) -> type:
    """The class that defines ``cls.law`` (NPD's is PD's): kinds with one law share one C layout."""
    return next(c for c in cls.__mro__ if "law" in vars(c))


def c_field(name: str, where: str) -> str:
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name) or name in _RESERVED:
        raise ConfigError(f"codegen: {where} {name!r} cannot be a C struct field (needs a C identifier, "
                          f"not a keyword)")
    return name


@dataclasses.dataclass(frozen=True)
class KindLayout:
    """What the generated API of one (observer kind, controller kind) pair holds."""

    observer: object              # an ObserverKind instance, or None (the true states)
    controller: object
    obs_params: tuple             # the kind's parameter names, then "Ts"
    ctl_params: tuple             # the kind's parameter names, then "u_max"
    obs_states: tuple
    ctl_states: tuple
    signals: tuple                # declared signals, in SIGNAL_NAMES order

    @property
    def obs_label(self) -> str:
        return "none" if self.observer is None else self.observer.label

    @property
    def ctl_label(self) -> str:
        return self.controller.label


def layout(observer, controller) -> KindLayout:
    """The C layout of a case's kinds; ConfigError when a name cannot be a C field."""
    obs = observer if observer is not None else TrueStates()
    names = lambda kind: [c_field(n, f"{type(kind).__name__} parameter") for n in kind.param_names()]
    op, cp = names(obs), names(controller)
    for extra, ps, kind in (("Ts", op, obs), ("u_max", cp, controller)):
        if extra in ps:
            raise ConfigError(f"codegen: {type(kind).__name__} has a parameter named {extra!r}, which the C API "
                              f"adds itself; rename it")
    os_ = tuple(c_field(n, f"{type(obs).__name__} state") for n in obs.STATES)
    cs = tuple(c_field(n, f"{type(controller).__name__} state") for n in controller.STATES)
    sig = tuple(s for s in SIGNAL_NAMES if s in obs.SIGNALS)
    return KindLayout(observer, controller, (*op, "Ts"), (*cp, "u_max"), os_, cs, sig)


def _sig(lay: KindLayout, sig):
    """The namespace ``kind`` methods read: declared signals from ``sig``, the others 0."""
    return SimpleNamespace(**{s: (sig[lay.signals.index(s)] if s in lay.signals else ca.SX(0)) for s in SIGNAL_NAMES})


def _obs(lay):
    return lay.observer if lay.observer is not None else TrueStates()


def observer_kind_kernel(prefix: str, lay: KindLayout) -> ca.Function:
    """``<prefix>_observer_kernel(xhat, y, u, sig, p) -> (xhat_next, est)``: the kind's step and estimates."""
    obs = _obs(lay)
    xhat, y, u = ca.SX.sym("xhat", len(lay.obs_states)), ca.SX.sym("y"), ca.SX.sym("u")
    sig, p = ca.SX.sym("sig", len(lay.signals)), ca.SX.sym("p", len(lay.obs_params))
    ns = _sig(lay, sig)
    kp = p[:-1]
    nxt = ca.SX(obs.step(xhat, y, u, kp, p[-1], ns))
    est = ca.vertcat(*(ca.SX(e) for e in obs.estimates(nxt, y, kp, ns)))
    return ca.Function(f"{prefix}_observer_kernel", [xhat, y, u, sig, p], [nxt, est],
                       ["xhat", "y", "u", "sig", "p"], ["xhat_next", "est"])


def control_kind_kernel(prefix: str, lay: KindLayout) -> ca.Function:
    """``<prefix>_control_kernel(ref, est, xc, p, Ts) -> (u, xc_next)``: saturated law, p[-1] = u_max."""
    ctl = lay.controller
    ref, est = ca.SX.sym("ref", 3), ca.SX.sym("est", 3)
    xc, p, Ts = ca.SX.sym("xc", len(lay.ctl_states)), ca.SX.sym("p", len(lay.ctl_params)), ca.SX.sym("Ts")
    kp, u_max = p[:-1], p[-1]
    u = ca.SX(ctl.law(ref, est, kp, xc))
    nxt = ca.SX(ctl.step(xc, ref, est, kp, Ts))
    return ca.Function(f"{prefix}_control_kernel", [ref, est, xc, p, Ts], [ca.fmin(ca.fmax(u, -u_max), u_max), nxt],
                       ["ref", "est", "xc", "p", "Ts"], ["u", "xc_next"])


def _rest_jacobians(lay, p):
    obs = _obs(lay)
    n = len(lay.obs_states)
    xh, y = ca.SX.sym("xhat", n), ca.SX.sym("y")
    ns = _sig(lay, ca.SX.zeros(len(lay.signals)))
    f = ca.SX(obs.rhs(xh, y, ca.SX(0), p[:-1], ns))
    at = lambda e: ca.substitute(ca.substitute(e, xh, ca.SX.zeros(n)), y, ca.SX(0))
    return at(ca.jacobian(f, xh)), at(ca.jacobian(f, y))


def init_kernel(prefix: str, lay: KindLayout) -> tuple[ca.Function, bool]:
    """(``<prefix>_init_kernel(y0, p) -> xhat0``, whether x̂0 follows y0): the linearised rest state."""
    y0, p = ca.SX.sym("y0"), ca.SX.sym("p", len(lay.obs_params))
    n = len(lay.obs_states)
    x0, follows = ca.SX.zeros(n), False
    if n:
        J, B = _rest_jacobians(lay, p)
        pd = ca.DM(np.r_[_obs(lay).vector(), 1.0])
        Jd = np.array(ca.evalf(ca.substitute(J, p, pd)))
        if np.all(np.isfinite(Jd)) and np.linalg.cond(Jd) < 1e12:
            x0, follows = -ca.solve(J, B) * y0, True
    return ca.Function(f"{prefix}_init_kernel", [y0, p], [x0], ["y0", "p"], ["xhat0"]), follows


def jury_margins(A) -> list:
    """Margins (each > 0 iff every eigenvalue of the 1x1 to 3x3 matrix A is inside the unit circle:
    Jury's criterion on its characteristic polynomial)."""
    n = A.shape[0]
    if n == 1:
        return [1 - A[0, 0], 1 + A[0, 0]]
    tr, det = ca.trace(A), ca.det(A)
    if n == 2:      # z^2 - tr z + det
        return [1 - det, 1 + det, 1 - tr + det, 1 + tr + det]
    m2 = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0] + A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0] \
        + A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    a2, a1, a0 = -tr, m2, -det       # z^3 + a2 z^2 + a1 z + a0
    return [1 + a2 + a1 + a0, 1 - a2 + a1 - a0, 1 - a0, 1 + a0, 1 - a0 * a0 - ca.fabs(a0 * a2 - a1)]


def check_kernel(prefix: str, lay: KindLayout) -> ca.Function | None:
    """``<prefix>_check_kernel(p) -> margins``: the kind's ``stability_margins(p, Ts)`` when it
    declares them, else Jury on ∂step/∂x̂ at rest; None when neither applies: no margins and no
    state or more than 3 (``check_applies`` also drops a Jury check that fails where the kind's own
    ``stability(Ts)`` passes: the rest linearisation is then not its criterion)."""
    obs = _obs(lay)
    n = len(lay.obs_states)
    p = ca.SX.sym("p", len(lay.obs_params))
    declared = obs.stability_margins(p[:-1], p[-1]) if hasattr(obs, "stability_margins") else None
    if declared is not None:
        return ca.Function(f"{prefix}_check_kernel", [p], [ca.vertcat(*declared)], ["p"], ["margins"])
    if not 1 <= n <= 3:
        return None
    xh, y = ca.SX.sym("xhat", n), ca.SX.sym("y")
    ns = _sig(lay, ca.SX.zeros(len(lay.signals)))
    f = ca.SX(obs.step(xh, y, ca.SX(0), p[:-1], p[-1], ns))
    A = ca.substitute(ca.substitute(ca.jacobian(f, xh), xh, ca.SX.zeros(n)), y, ca.SX(0))
    m = ca.vertcat(*jury_margins(A))
    fn = ca.Function(f"{prefix}_check_kernel", [p], [m], ["p"], ["margins"])
    return fn


def check_applies(fn: ca.Function, lay: KindLayout, Ts: float) -> bool:
    """Whether the Jury kernel agrees with the kind's own check at its defaults and Ts."""
    margins = np.asarray(fn(np.r_[_obs(lay).vector(), Ts])).ravel()
    return bool(np.all(margins > 0))


def sign_rules(kind) -> dict:
    """{parameter: ">0" | ">=0" | "flag"} found by constructing the kind with the parameter at 0 and
    at −1 (the kinds check their rules in __post_init__; a rule the probe cannot see is not checked)."""
    rules = {}
    for f in dataclasses.fields(kind):
        if f.name not in kind.param_names():
            continue
        if isinstance(getattr(kind, f.name), bool):
            rules[f.name] = "flag"
            continue
        ok = {}
        for v in (0.0, -1.0):
            try:
                dataclasses.replace(kind, **{f.name: v})
                ok[v] = True
            except (ConfigError, ValueError, TypeError, ZeroDivisionError):
                ok[v] = False
        if not ok[-1.0]:
            rules[f.name] = ">=0" if ok[0.0] else ">0"
    return rules


def kernel_functions(prefix: str, lay: KindLayout, Ts: float) -> dict:
    """{role: Function} of the kernels of ``lay`` and whether init follows y0 / the check applies;
    ConfigError when a kind's methods are not CasADi (they fail on symbols)."""
    try:
        return _kernel_functions(prefix, lay, Ts)
    except ConfigError:
        raise
    except Exception as exc:     # a user's kind may fail in any way on symbols: say which pair
        raise ConfigError(f"codegen: observer kind {lay.obs_label!r} with controller kind {lay.ctl_label!r} is not "
                          f"CasADi-expressible (its methods fail on CasADi symbols): {type(exc).__name__}: "
                          f"{str(exc).splitlines()[0] if str(exc) else ''}") from None


def _same_on_numbers(lay: KindLayout, obs_k: ca.Function, ctl_k: ca.Function, Ts: float) -> None:
    """The kernels (built on symbols) against the kinds' methods on numbers at three seeded points
    near the defaults: a method that branches in Python on its input (``float(sym)`` is NaN, not an
    error, in CasADi) builds a wrong kernel silently; this makes it an error. y and the signals
    are positive at the first and third points and negative at the second: a sign branch whose
    symbolic side (NaN compares false, ``math.copysign(1, NaN)`` is 1) is the positive one agrees
    with the numbers at positive values only."""
    obs, ctl = _obs(lay), lay.controller
    rng = np.random.default_rng(0)
    po, pc = obs.vector(), ctl.vector()
    for sgn in (1.0, -1.0, 1.0):
        xh, xc = 0.01 * rng.standard_normal(len(lay.obs_states)), 0.01 * rng.standard_normal(len(lay.ctl_states))
        y, u = sgn * (0.05 + 0.1 * rng.random()), 0.1 * rng.standard_normal()
        sv = dict(zip(SIGNAL_NAMES, sgn * (0.05 + 0.1 * rng.random(len(SIGNAL_NAMES)))))
        ns = SimpleNamespace(**{n: ca.DM(v) for n, v in sv.items()})
        ref = ca.DM([sv["xr"], sv["vr"], sv["ar"]])
        nxt = ca.DM(obs.step(ca.DM(xh), ca.DM(y), ca.DM(u), ca.DM(po), Ts, ns))
        est = ca.vertcat(*(ca.DM(e) for e in obs.estimates(nxt, ca.DM(y), ca.DM(po), ns)))
        law = ca.DM(ctl.law(ref, est, ca.DM(pc), ca.DM(xc)))
        xcn = ca.DM(ctl.step(ca.DM(xc), ref, est, ca.DM(pc), Ts))
        got = [*obs_k(xh, y, u, [sv[n] for n in lay.signals], np.r_[po, Ts]),
               *ctl_k(ref, est, xc, np.r_[pc, math.inf], Ts)]
        for what, a, b in zip(("step", "estimates", "law", "controller step"), got, (nxt, est, law, xcn)):
            a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
            if a.shape != b.shape or not np.all(np.abs(a - b) <= 1e-9 * np.maximum(1.0, np.abs(b))):
                raise ConfigError(f"codegen: observer kind {lay.obs_label!r} with controller kind {lay.ctl_label!r} "
                                  f"is not CasADi-expressible: its {what} on CasADi symbols differs from its {what} "
                                  f"on numbers ({a} vs {b}); a Python branch or math.* call on an input?")


def _kernel_functions(prefix: str, lay: KindLayout, Ts: float) -> dict:
    obs_k, ctl_k = observer_kind_kernel(prefix, lay), control_kind_kernel(prefix, lay)
    _same_on_numbers(lay, obs_k, ctl_k, Ts)
    init, follows = init_kernel(prefix, lay)
    chk = check_kernel(prefix, lay)
    if chk is not None and not check_applies(chk, lay, Ts):
        chk = None
    declared = hasattr(_obs(lay), "stability_margins") and \
        _obs(lay).stability_margins(ca.SX.sym("p", len(lay.obs_params) - 1), ca.SX.sym("Ts")) is not None
    return {"observer": obs_k, "control": ctl_k, "init": init, "check": chk, "init_follows": follows, "margins_declared": declared}

