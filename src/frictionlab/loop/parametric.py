"""The closed loop built once per structure, with every physical parameter a symbol.

A case's *structure* (its observer and controller kinds, which reference, which actuator limits
are active, the horizon, output grid and tolerances) fixes the symbolic graph and the CVODES
integrator; its *parameters* (plant, friction, observer, controller, actuator) are one numeric
vector p, ordered as ``param_names(structure)``: plant.m, friction.*, observer.<the kind's
parameters>, controller.<the kind's parameters>, actuator.u_max, actuator.rate_max. For the
paper's ESO + PD that is ``PARAM_NAMES``. ``loop_function(structure)`` builds the integrator once
per process and returns ``Function(x0, p) -> metrics``: a sweep, a tuner or an identifier calls
it thousands of times with new p and never rebuilds. Since p is the integrator's parameter,
``ca.jacobian`` or ``ca.gradient`` of its outputs with respect to p are CVODES forward or adjoint
sensitivities.

The loop reads only the kinds' interface (``compensators.base``): closed-loop state
X = (x, v, z, observer states, controller states[, u_a]), the applied torque u_a a state when the
actuator is rate limited (``model.actuator``). The quadratures ∫e² dt and ∫u² dt ride along as
two more states (see ``loop.closed``).
"""

import dataclasses
import functools
import math
import time
from dataclasses import dataclass
from types import SimpleNamespace

import casadi as ca
import numpy as np

from ..controllers.pd import PD
from ..compiled import compiled as compile_function
from ..errors import ConfigError
from ..integrate import Horizon, Tolerances, cvodes, cvodes_stats, failure, fixed_failure, fixed_stats, rk4_grid
from ..model.actuator import Actuator, rate_limited_rhs, saturate
from ..model.friction import FRICTION_PARAMS
from ..model.plant import plant_rhs
from ..model.reference import Reference, derivatives, reference_function
from ..observers.eso import ESO
from ..observers.true_states import TrueStates

OUTPUT_NAMES = ("xr", "vr", "u", "F", "xhat", "vhat", "Fhat")


def kind_key(kind) -> tuple:
    """What of a kind instance fixes the graph: its class and its non-parameter fields."""
    params = kind.param_names()
    return (type(kind), tuple((f.name, getattr(kind, f.name)) for f in dataclasses.fields(kind)
                              if f.name not in params))


def _template(key: tuple):
    """A kind instance to call the interface's methods on (they read parameters from p only)."""
    cls, fixed = key
    return cls(**dict(fixed))


@dataclass(frozen=True)
class LoopStructure:
    """Everything that fixes the symbolic loop and its integrator: the cache key.

    observer, controller: ``kind_key`` of the case's observer and controller kinds; reference:
    x_r(t); saturates / rate_limited: a finite u_max / rate_max (the rate limit adds the applied
    torque as a state); t_end, dt_out [s]: horizon and output grid; tol: CVODES tolerances;
    outputs: return the state and output series on the grid (False: metrics only, reduced inside
    CasADi, so no series crosses into numpy).
    """

    observer: tuple
    controller: tuple
    reference: Reference
    saturates: bool
    rate_limited: bool
    t_end: float
    dt_out: float
    tol: Tolerances
    outputs: bool = True

    @property
    def nx(self) -> int:
        return 3 + self.observer[0].nx() + self.controller[0].nx() + self.rate_limited

    def grid(self) -> np.ndarray:
        return Horizon(t_end=self.t_end, dt_out=self.dt_out).grid()


def names_for(observer_cls, controller_cls) -> tuple:
    """p's entry names for an observer and a controller kind class."""
    return (("plant.m",) + tuple(f"friction.{n}" for n in FRICTION_PARAMS)
            + tuple(f"observer.{n}" for n in observer_cls.param_names())
            + tuple(f"controller.{n}" for n in controller_cls.param_names())
            + ("actuator.u_max", "actuator.rate_max"))


def param_names(structure: LoopStructure) -> tuple:
    """The names of p's entries for ``structure``, in order."""
    return names_for(structure.observer[0], structure.controller[0])


#: p's names for the paper's ESO + PD (NPD) loops: what sweeps and tuning of those cases index.
PARAM_NAMES = names_for(ESO, PD)


def observer_of(case):
    """The case's observer kind instance (a case without one reads the true states)."""
    return case.observer if case.observer is not None else TrueStates()


def structure_of(case, reference: Reference, horizon: Horizon, tol: Tolerances, actuator: Actuator = Actuator(),
                 *, outputs: bool = True) -> LoopStructure:
    """The structure of ``case`` (a ``loop.closed.Case``) run on this reference, horizon and actuator."""
    return LoopStructure(observer=kind_key(observer_of(case)), controller=kind_key(case.controller),
                         reference=reference, saturates=actuator.saturates, rate_limited=actuator.rate_limited,
                         t_end=float(horizon.t_end), dt_out=float(horizon.dt_out), tol=tol, outputs=outputs)


def param_vector(plant, case, actuator: Actuator = Actuator()) -> np.ndarray:
    """The numeric parameter vector p of ``case`` on ``plant`` with ``actuator``, ordered as
    ``param_names`` of the case's structure."""
    fr = plant.friction
    return np.array([plant.m, *(getattr(fr, n) for n in FRICTION_PARAMS), *observer_of(case).vector(),
                     *case.controller.vector(), actuator.u_max, actuator.rate_max], dtype=float)


@functools.lru_cache(maxsize=None)
def loop_model(observer: tuple, controller: tuple, reference: Reference, saturates: bool, rate_limited: bool) -> dict:
    """Symbolic loop of an observer and a controller kind (``kind_key``s): dict of SX t, X, p, xdot,
    quad (e², u²), outputs (OUTPUT_NAMES), scale (the typical magnitude of each state as an
    expression of p) and names (of p's entries)."""
    obs, ctrl = _template(observer), _template(controller)
    names = names_for(observer[0], controller[0])
    t, p = ca.SX.sym("t"), ca.SX.sym("p", len(names))
    P = dict(zip(names, ca.vertsplit(p)))
    # The physics functions read attributes: give them namespaces of symbols in the dataclasses' shape.
    friction = SimpleNamespace(**{n: P[f"friction.{n}"] for n in FRICTION_PARAMS})
    plant = SimpleNamespace(m=P["plant.m"], friction=friction)
    po = ca.vertcat(*(P[f"observer.{n}"] for n in obs.param_names()))
    pc = ca.vertcat(*(P[f"controller.{n}"] for n in ctrl.param_names()))

    no, nc = obs.nx(), ctrl.nx()
    nx = 3 + no + nc + rate_limited
    X = ca.SX.sym("X", nx)
    xr, vr, ar = derivatives(reference, t)
    ref = ca.vertcat(xr, vr, ar)
    xp, xo, xc = X[:3], X[3:3 + no], X[3 + no:3 + no + nc]
    y = xp[0]   # the measured position: the continuous loop's sensor is ideal
    sig = SimpleNamespace(v=xp[1], xr=xr, vr=vr, ar=ar, x=xp[0])   # compensators.base.SIGNAL_NAMES
    xh, vh, Fh = obs.estimates(xo, y, po, sig)
    est = ca.vertcat(xh, vh, Fh)
    u_cmd = ctrl.law(ref, est, pc, xc)
    if saturates:
        u_cmd = saturate(u_cmd, P["actuator.u_max"])
    # Plant and observer both receive the torque actually applied (after saturation and slew).
    u = X[nx - 1] if rate_limited else u_cmd
    xdot, force = plant_rhs(plant, xp, u)
    scale = [1.0, 1.0, friction.Fs / friction.sigma0]
    if no:
        xdot = ca.vertcat(xdot, obs.rhs(xo, y, u, po, sig))
        scale += list(obs.state_scale(plant))
    if nc:
        xdot = ca.vertcat(xdot, ctrl.rhs(xc, ref, est, pc))
        scale += [1.0] * nc
    if rate_limited:
        xdot = ca.vertcat(xdot, rate_limited_rhs(u_cmd, u, P["actuator.rate_max"]))
        scale += [friction.Fs]
    return {"t": t, "X": X, "p": p, "xdot": xdot, "quad": ca.vertcat((xr - xp[0]) ** 2, u**2),
            "outputs": ca.vertcat(xr, vr, u, force, xh, vh, Fh), "scale": ca.vertcat(*scale), "names": names}


@dataclass(frozen=True)
class _Built:
    """One structure's functions: ``scale(p)`` of the integrated states, the CVODES
    ``integrator``, ``post(xf, p)`` reducing its output to the loop's outputs, and ``function``,
    the composition ``(x0, p) -> post(integrator(x0 / scale(p), p), p)``."""

    scale: ca.Function
    integrator: ca.Function
    post: ca.Function
    function: ca.Function


def _dae_function(t, xi, p, ode) -> ca.Function:
    """The scaled loop as the Function an integrator takes: (t, x, z, p, u) -> (ode, alg, quad, zero)."""
    e = ca.SX(0, 1)
    return ca.Function("frictionlab_loop", [t, xi, e, p, e], [ode, e, e, e], ["t", "x", "z", "p", "u"],
                       ["ode", "alg", "quad", "zero"])


@functools.lru_cache(maxsize=None)
def _built(structure: LoopStructure, compiled: bool = False) -> _Built:
    """Build the functions of one structure, once per structure, path and process.

    compiled: the right-hand side, its Jacobian and the output map as compiled C
    (``frictionlab.compiled``, cached on disk), else CasADi's virtual machine. Both take the same
    steps and return the same numbers, bit for bit. With ``tol.method == "fixed"`` the
    integrator is the RK4 loop of ``rk4_grid``, compiled as a whole.
    """
    s = structure
    m = loop_model(s.observer, s.controller, s.reference, s.saturates, s.rate_limited)
    t, X, p, nx, nq = m["t"], m["X"], m["p"], s.nx, 2
    # Integrate ξ = X/S(p) with the two quadratures appended (scale 1), so one scalar atol
    # resolves every state (see integrate.py).
    S = ca.vertcat(m["scale"], ca.DM.ones(nq))
    xi = ca.SX.sym("xi", nx + nq)
    ode = ca.substitute(ca.vertcat(m["xdot"], m["quad"]), X, (S * xi)[:nx]) / S
    tgrid = s.grid()
    ng = tgrid.size
    outputs = ca.Function("outputs", [t, X, p], [m["outputs"]])
    if compiled and s.outputs:
        outputs = compile_function(outputs, derivatives=())
    if s.tol.method == "fixed":   # RK4, the whole horizon one loop: compiled as a whole
        integrator = rk4_grid("loop_rk4", _dae_function(t, xi, p, ode), tgrid, s.tol.fixed_step)
        if compiled:
            integrator = compile_function(integrator, derivatives=())
    else:
        dae = compile_function(_dae_function(t, xi, p, ode)) if compiled else {"t": t, "x": xi, "p": p, "ode": ode}
        integrator = cvodes("loop", dae, tgrid, s.tol)
    scale = ca.Function("scale", [p], [S], ["p"], ["scale"])

    xf, pm = ca.MX.sym("xf", nx + nq, ng), ca.MX.sym("p", p.numel())
    Xg = xf[:nx, :] * ca.repmat(scale(pm)[:nx], 1, ng)
    xr_grid = ca.DM(np.asarray(reference_function(s.reference).map(ng)(tgrid[None, :])[0]).reshape(1, -1))
    outs = {"ise": xf[nx, -1], "effort": xf[nx + 1, -1], "max_abs_e": ca.mmax(ca.fabs(xr_grid - Xg[0, :])),
            "xf": Xg[:, -1]}
    if s.outputs:
        outs["X"] = Xg
        outs["Y"] = outputs.map(ng)(ca.DM(tgrid).T, Xg, ca.repmat(pm, 1, ng))
    post = ca.Function("post", [xf, pm], list(outs.values()), ["xi_f", "p"], list(outs))

    x0, pm = ca.MX.sym("x0", nx), ca.MX.sym("p", p.numel())
    xi_f = integrator(x0=ca.vertcat(x0 / scale(pm)[:nx], ca.DM.zeros(nq)), p=pm)["xf"]
    function = ca.Function("loop_function", [x0, pm], post.call([xi_f, pm]), ["x0", "p"], list(outs))
    return _Built(scale, integrator, post, function)


def build(structure: LoopStructure, *, compiled: bool = True) -> float:
    """Build (and with ``compiled``, compile or load from the disk cache) the loop of
    ``structure`` now; returns the time it took [s], ~0 when it is already built in this process."""
    t0 = time.perf_counter()
    _built(structure, compiled)
    return time.perf_counter() - t0


def loop_function(structure: LoopStructure, *, compiled: bool = False) -> ca.Function:
    """``Function(x0, p) -> (ise, effort, max_abs_e, xf[, X, Y])`` of one loop structure, built
    once per process.

    x0: initial state [nx] in physical units; p: parameters ordered as ``param_names(structure)``. ise = ∫e² dt
    and effort = ∫u² dt over [0, t_end] (CVODES-integrated, so the RMS of eq. (8) is
    sqrt(ise / t_end)); max_abs_e: max |x_r − x| on the output grid; xf: state at t_end; with
    ``structure.outputs``: X (nx × grid) and Y (OUTPUT_NAMES × grid).

    compiled: False (default) is the loop on CasADi's virtual machine, whose ``ca.jacobian`` /
    ``ca.gradient`` w.r.t. p are CVODES sensitivities on the symbolic model; True runs CVODES on
    compiled C (``frictionlab.compiled``): the same outputs bit for bit, and sensitivities through
    the compiled Jacobian only (measured on npd_nl_rej over 2 s: adjoint gradients within 0.6 % of
    the VM's, the backward problem taking its own steps), so gradients should use the default.
    With ``structure.outputs`` the compiled output map carries no derivatives: differentiate the
    compiled loop only with ``outputs=False``.
    With ``tol.method == "fixed"`` the loop is RK4 (see ``integrate.rk4_grid``).
    """
    return _built(structure, compiled).function


def loop_integrator(structure: LoopStructure) -> ca.Function:
    """The VM CVODES integrator of ``structure`` (``loop_function``'s core), built once per process.

    Its state is ξ = (X / scale(p), ∫e² dt, ∫u² dt) on the structure's grid (x0 = 0 needs no
    scaling). A caller that needs only the quadratures and their gradient should differentiate
    this, not ``loop_function``: the reverse derivative of the composed function re-runs the
    forward integration inside it (measured: J + adjoint gradient 5.1 → 4.1 forward runs,
    the gradient alone 3.1, scripts/bench_tune.py)."""
    return _built(structure, False).integrator


def evaluate(structure: LoopStructure, p, x0=None, *, case: str = "", compiled: bool = True) -> tuple[dict, float, dict]:
    """Run the loop with parameters p: (outputs as numpy, wall time of the integration [s], CVODES stats).

    compiled: CVODES on compiled C (default; falls back to the virtual machine without a C
    compiler), else on CasADi's virtual machine; the results are the same bit for bit.

    Raises IntegrationError naming ``case`` and the time CVODES reached, never a partial result.
    """
    b = _built(structure, compiled)
    p = np.asarray(p, dtype=float)
    n = len(param_names(structure))
    if p.shape != (n,):
        raise ConfigError(f"case {case!r}: p must have {n} entries (param_names of its structure), got shape {p.shape}")
    x0 = np.zeros(structure.nx) if x0 is None else np.asarray(x0, dtype=float)
    if x0.shape != (structure.nx,):
        raise ConfigError(f"case {case!r}: x0 must have {structure.nx} entries, got {x0.shape}")
    # The integrator is called directly (not through ``function``) so that its statistics and
    # failure time are those of this call; DM stays DM between the two calls.
    fixed = structure.tol.method == "fixed"
    t0 = time.perf_counter()
    try:
        xi_f = b.integrator(x0=ca.vertcat(ca.DM(x0) / b.scale(p)[:structure.nx], ca.DM.zeros(2)), p=p)["xf"]
    except RuntimeError as exc:
        raise failure(b.integrator, exc, case) from None
    wall = time.perf_counter() - t0  # the integration itself, as before the outputs are formed
    if fixed and not np.all(np.isfinite(np.asarray(xi_f[:, -1]))):
        raise fixed_failure(np.asarray(xi_f), structure.grid(), case)
    out = b.post(xi_f=xi_f, p=p)
    result = {k: np.asarray(v) for k, v in out.items()}
    for k in ("ise", "effort", "max_abs_e"):
        result[k] = float(result[k].squeeze())
    result["xf"] = result["xf"].ravel()
    if not all(math.isfinite(result[k]) for k in ("ise", "effort")):
        raise failure(b.integrator, RuntimeError("non-finite quadrature"), case)
    stats = fixed_stats(structure.grid(), structure.tol.fixed_step) if fixed else cvodes_stats(b.integrator)
    return result, wall, stats
