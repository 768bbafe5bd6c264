"""The tuning space: which gains move, by dotted path, in log-parameter space, within bounds.

A gain is named by its scenario path, ``observers.<key>.<field>`` or ``controllers.<key>.<field>``
(``observers.nonlinear.l1``, ``controllers.npd.kp``, ``controllers.npd.eps``). The tunable fields
of a kind are the keys of its ``BOUNDS`` (``compensators.base``), which are also the absolute
limits; the start ±100x is the other. The optimiser's variable is θ = log(gain): every gain here
is positive, spans decades, and a step in θ is a relative change, so one trust scale fits
l3 ~ 1e3 and kd ~ 1e-2 alike.

``--bandwidth`` tunes Gao's two knobs instead (Gao, "Scaling and bandwidth-parameterization
based controller tuning", ACC 2003), one per loop:

* observer: l1 = 3·ω_o, l2 = 3·ω_o², l3 = ω_o³ (all three poles of s³ + l1 s² + l2 s + l3 at −ω_o);
* controller: the PD or NPD in its linear zone, with b0 = 1/m, has the error dynamics
  m·ë + kd·ė + kp·ε^(a−1)·e = 0 (fal's slope inside |e| <= ε is ε^(a−1)); placing both poles at
  −ω_c gives kd = 2·m·ω_c and kp = m·ω_c²·ε^(1−a) (for the linear PD, a = 1: kp = m·ω_c²).
"""

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..controllers.pd import PD
from ..errors import ConfigError
from ..loop.parametric import observer_of
from ..observers.eso import ESO

OBSERVER_FIELDS = ("l1", "l2", "l3", "a", "eps")
CONTROLLER_FIELDS = ("kp", "kd", "a", "eps")
#: Fields that exist but are not gains: the inertia is the plant's, the flags are structure.
NOT_TUNABLE = {"m": "the inertia the law assumes is a plant property, not a gain",
               "feedforward": "a structural switch (true/false), not a gain",
               "rejection": "a structural switch of the case, not a gain"}
BANDWIDTH = ("bandwidth.w_o", "bandwidth.w_c")
#: Bounds as factors of the start value (θ0 ± log(FACTOR)), and absolute limits per field.
BOUND_FACTOR = 100.0
ABSOLUTE = {"a": (0.1, 1.0), "eps": (1e-5, 0.5)}
#: Observer/controller parameter order of the loop's p (observers.eso / controllers.pd PARAM_NAMES).
OBS_ORDER = ("l1", "l2", "l3", "a", "eps", "m")
CTRL_ORDER = ("kp", "kd", "a", "eps", "m", "feedforward", "rejection")


def tunable(kind) -> tuple:
    """The tunable fields of a kind (instance or None): its BOUNDS' keys, in parameter order."""
    return () if kind is None else tuple(n for n in kind.param_names() if n in kind.BOUNDS)


def _kind_of(case, table: str):
    return case.observer if table == "observers" else case.controller


@dataclass(frozen=True)
class Space:
    """The tuned parameters of one case: names (dotted paths, or BANDWIDTH), start values,
    log bounds, and the case's observer and controller table keys (None: no observer)."""

    names: tuple
    start: tuple          # physical values at the start (the scenario's gains)
    lower: tuple          # bounds on θ = log(value)
    upper: tuple
    observer_key: str | None
    controller_key: str
    bandwidth: bool = False

    @property
    def theta0(self) -> np.ndarray:
        return np.log(np.asarray(self.start, dtype=float))


def case_keys(raw: dict, case_name: str) -> tuple[str | None, str]:
    """(observer key or None, controller key) of a case in the raw scenario TOML dict."""
    for c in raw.get("cases", []):
        if c.get("name") == case_name:
            obs = c.get("observer", "none")
            return (None if obs == "none" else obs), c["controller"]
    names = [c.get("name") for c in raw.get("cases", [])]
    raise ConfigError(f"--case = {case_name!r} is not in the scenario; available: {', '.join(map(str, names))}")


def _default_fields(case) -> tuple[tuple, tuple]:
    """(observer fields, controller fields) tuned by default: the ESO's l1, l2, l3 and the PD's
    kp, kd; another kind's tunable fields."""
    o, c = case.observer, case.controller
    obs = ("l1", "l2", "l3") if isinstance(o, ESO) else tunable(o)
    return obs, (("kp", "kd") if isinstance(c, PD) else tunable(c))


def default_paths(case) -> list[str]:
    """Observer l1, l2, l3 (if the case has one) and controller kp, kd (another kind: its tunable fields)."""
    obs, ctrl = _default_fields(case)
    return [*obs, *ctrl]


def parse_paths(text: str | None, raw: dict, case, case_name: str) -> list[str]:
    """Validate ``--params`` (comma-separated dotted paths) against the case; returns the paths.

    ConfigError names the path and what is allowed: an unknown table or field, a field that is
    not a gain, or a table the case does not use.
    """
    okey, ckey = case_keys(raw, case_name)
    allowed = ([f"observers.{okey}.{f}" for f in tunable(case.observer)] if okey else []) + \
              [f"controllers.{ckey}.{f}" for f in tunable(case.controller)]
    if text is None:
        obs, ctrl = _default_fields(case)
        return [f"observers.{okey}.{f}" for f in obs] + [f"controllers.{ckey}.{f}" for f in ctrl]
    paths = [p.strip() for p in text.split(",") if p.strip()]
    if not paths:
        raise ConfigError(f"--params = {text!r} is invalid: give comma-separated dotted paths, allowed: {allowed}")
    for path in paths:
        parts = path.split(".")
        if len(parts) != 3:
            raise ConfigError(f"--params: {path!r} is not a parameter path (table.key.field); allowed: {allowed}")
        table, key, fld = parts
        if fld in NOT_TUNABLE and table in ("observers", "controllers"):
            raise ConfigError(f"--params: {path!r} cannot be tuned ({NOT_TUNABLE[fld]}); allowed: {allowed}")
        if table in ("plant", "friction", "reference", "actuator", "horizon", "tolerances", "sampling"):
            raise ConfigError(f"--params: {path!r} cannot be tuned (a property of the {table}, not a gain); "
                              f"allowed: {allowed}")
        if table not in ("observers", "controllers") or key not in raw.get(table, {}):
            raise ConfigError(f"--params: unknown parameter path {path!r}; allowed: {allowed}")
        if (table == "observers" and key != okey) or (table == "controllers" and key != ckey):
            raise ConfigError(f"--params: {path!r} is not used by case {case_name!r}; allowed: {allowed}")
        if fld not in tunable(_kind_of(case, table)):
            raise ConfigError(f"--params: unknown parameter path {path!r}; allowed: {allowed}")
    if len(set(paths)) != len(paths):
        raise ConfigError(f"--params = {text!r} names a parameter twice")
    return paths


def current_value(case, path: str) -> float:
    table, _, fld = path.split(".")
    return float(getattr(_kind_of(case, table), fld))


def bandwidth_start(case) -> list[float]:
    """(ω_o, ω_c) matching the case's gains: the geometric mean of the single-coefficient matches
    (ω from l1/3, sqrt(l2/3), l3^(1/3); from sqrt(kp·ε^(a−1)/m) and kd/(2m))."""
    c = case.controller
    wc = np.sqrt(np.sqrt(c.kp * c.eps ** (c.a - 1) / c.m) * c.kd / (2 * c.m))
    if case.observer is None:
        return [float(wc)]
    o = case.observer
    wo = (o.l1 / 3 * np.sqrt(o.l2 / 3) * o.l3 ** (1 / 3)) ** (1 / 3)
    return [float(wo), float(wc)]


def bandwidth_candidates(case) -> list[list[float]]:
    """Every (ω_o, ω_c) the bandwidth rule offers for the case's gains: each single-coefficient
    match (ω_o from l1/3, sqrt(l2/3), l3^(1/3); ω_c from sqrt(kp·ε^(a−1)/m), kd/(2m)) and their
    geometric means (``bandwidth_start``), every observer match with every controller match.
    They differ by up to 8x for the paper's gains, and J differs by orders of magnitude."""
    c = case.controller
    wcs = [float(np.sqrt(c.kp * c.eps ** (c.a - 1) / c.m)), float(c.kd / (2 * c.m))]
    wcs = [w for w in wcs if w > 0] + [bandwidth_start(case)[-1]]
    if case.observer is None:
        return [[w] for w in wcs]
    o = case.observer
    wos = [o.l1 / 3, float(np.sqrt(o.l2 / 3)), o.l3 ** (1 / 3), bandwidth_start(case)[0]]
    return [[float(wo), wc] for wo in wos for wc in wcs]


def bandwidth_applies(case) -> bool:
    """Gao's bandwidths parametrise this case's kinds: an ESO (or no observer) and a PD/NPD."""
    return (case.observer is None or isinstance(case.observer, ESO)) and isinstance(case.controller, PD)


def make_space(raw: dict, case, case_name: str, params: str | None, *, bandwidth: bool) -> Space:
    okey, ckey = case_keys(raw, case_name)
    if bandwidth:
        if params is not None:
            raise ConfigError("--bandwidth tunes (w_o, w_c) and cannot be combined with --params")
        if not bandwidth_applies(case):
            raise ConfigError(f"--bandwidth: case {case_name!r}: Gao's bandwidths apply to the eso observer and the "
                              f"pd/npd controller kinds only; tune this case's gains with --params")
        names = BANDWIDTH if okey else BANDWIDTH[1:]
        start = bandwidth_start(case)
        lo = [np.log(s / BOUND_FACTOR) for s in start]
        hi = [np.log(s * BOUND_FACTOR) for s in start]
        return Space(tuple(names), tuple(start), tuple(lo), tuple(hi), okey, ckey, bandwidth=True)
    paths = parse_paths(params, raw, case, case_name)
    start, lo, hi = [], [], []
    for p in paths:
        v = current_value(case, p)
        table, _, fld = p.split(".")
        if not v > 0:
            raise ConfigError(f"--params: {p!r} = {v!r} cannot be tuned: the tuner works on log(value), "
                              f"so the scenario's value must be > 0")
        lmin, lmax = _kind_of(case, table).BOUNDS[fld]
        start.append(v)
        lo.append(np.log(max(v / BOUND_FACTOR, lmin)))
        hi.append(np.log(min(v * BOUND_FACTOR, lmax)))
    return Space(tuple(paths), tuple(start), tuple(lo), tuple(hi), okey, ckey)


def loop_gains(space: Space, case, theta):
    """Observer and controller parameter vectors (ordered as the kinds' ``param_names``: for the
    ESO and PD, OBS_ORDER and CTRL_ORDER) as functions of θ.

    θ may be a CasADi symbol (the tuner differentiates through this) or numbers. Without an
    observer the observer vector is empty.
    """
    c, o = case.controller, observer_of(case)
    obs = {k: getattr(o, k) for k in o.param_names()}
    ctrl = {k: float(getattr(c, k)) for k in c.param_names()}
    val = [ca.exp(theta[i]) for i in range(len(space.names))]
    if space.bandwidth:
        named = dict(zip(space.names, val))
        if "bandwidth.w_o" in named:
            w = named["bandwidth.w_o"]
            obs.update(l1=3 * w, l2=3 * w**2, l3=w**3)
        w = named["bandwidth.w_c"]
        ctrl.update(kp=c.m * w**2 * c.eps ** (1 - c.a), kd=2 * c.m * w)
    else:
        for name, v in zip(space.names, val):
            table, _, fld = name.split(".")
            (obs if table == "observers" else ctrl)[fld] = v
    return ca.vertcat(*obs.values()), ca.vertcat(*ctrl.values())


def _replaced(kind, values):
    """``kind`` with its tunable fields from ``values`` (ordered as its param_names)."""
    names = kind.param_names()
    return dataclasses.replace(kind, **{k: float(values[names.index(k)]) for k in tunable(kind)})


def apply(case, space: Space, theta):
    """The case with the gains of θ (numbers)."""
    po, pc = (np.asarray(ca.DM(v)).ravel() for v in loop_gains(space, case, ca.DM(np.asarray(theta, float))))
    obs = None if case.observer is None else _replaced(case.observer, po)
    return dataclasses.replace(case, observer=obs, controller=_replaced(case.controller, pc))


def changed_entries(case, space: Space, theta) -> dict:
    """{dotted path: value} of every observer/controller entry θ sets (bandwidth: the derived gains)."""
    new = apply(case, space, theta)
    out = {}
    if space.observer_key is not None:
        for f in tunable(case.observer):
            if getattr(new.observer, f) != getattr(case.observer, f) or f"observers.{space.observer_key}.{f}" in space.names:
                out[f"observers.{space.observer_key}.{f}"] = float(getattr(new.observer, f))
    for f in tunable(case.controller):
        if getattr(new.controller, f) != getattr(case.controller, f) or f"controllers.{space.controller_key}.{f}" in space.names:
            out[f"controllers.{space.controller_key}.{f}"] = float(getattr(new.controller, f))
    return out
