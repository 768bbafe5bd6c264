"""CVODES through CasADi: validated options, one place that builds and runs integrators.

States are integrated in scaled form ξ = x / S with S the typical magnitude of each state, so the
single scalar ``atol`` resolves every state (the bristle state z is ~1e-3 rad, δ̂ ~1e2 rad/s²).
"""

import math
import re
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ._validate import check_fields, positive
from .errors import ConfigError, IntegrationError


METHODS = ("cvodes", "fixed")


@dataclass(frozen=True)
class Tolerances:
    """CVODES tolerances on the scaled states: rtol, atol (dimensionless), max_num_steps per
    output interval, and max_step: the largest step CVODES may take [s] (inf: no limit).

    method: "cvodes" (the integrator of record: error-controlled BDF) or "fixed": classical RK4
    with a fixed step of at most ``fixed_step`` [s] (rounded down to divide dt_out), the whole
    horizon one compiled loop (``rk4_grid``), for studies that run a loop thousands of times.
    No error control: its error against a tight CVODES run is stated per case in the README
    (scripts/bench_simulate.py); rtol, atol, max_num_steps and max_step do not apply to it.
    Its step count on a horizon is limited (``fixed_steps``: MAX_FIXED_STEPS, MAX_FIXED_NODES).

    The step limit is an accuracy setting for loops that stick and slip: the BDF error estimate
    assumes a smooth right-hand side, and a long step across a breakaway (the kinks of |v| in
    LuGre and of fal) misplaces it without the estimate noticing. On the paper's npd_nl_rej,
    max_step = 1 ms cuts the RMS error 16x at rtol 1e-7 (scripts/bench_simulate.py)."""

    rtol: float = 1e-7
    atol: float = 1e-9
    max_num_steps: int = 100_000
    max_step: float = math.inf
    method: str = "cvodes"
    fixed_step: float = 2.5e-4

    def __post_init__(self):
        check_fields(self, {"rtol": positive, "atol": positive, "fixed_step": positive})
        if self.method not in METHODS:
            raise ConfigError(f"Tolerances.method = {self.method!r} is invalid: must be one of {list(METHODS)}")
        if not isinstance(self.max_num_steps, int) or isinstance(self.max_num_steps, bool) or self.max_num_steps < 1:
            raise ConfigError(f"Tolerances.max_num_steps = {self.max_num_steps!r} is invalid: must be an integer >= 1")
        v = self.max_step
        if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or v <= 0:
            raise ConfigError(f"Tolerances.max_step = {v!r} is invalid: must be > 0 [s] (inf for no limit)")


#: Most output points a horizon may have: every point costs one column per state and output
#: (~150 bytes), so 1e7 points is ~1.5 GB; more is a typo (t_end = 1e9 s?), not a study.
MAX_OUTPUT_POINTS = 10_000_000


@dataclass(frozen=True)
class Horizon:
    """t_end: simulated time [s]; dt_out: output grid spacing [s] (must divide into t_end); at
    most MAX_OUTPUT_POINTS output points, checked before anything is allocated."""

    t_end: float = 20.0
    dt_out: float = 1e-3

    def __post_init__(self):
        check_fields(self, {"t_end": positive, "dt_out": positive})
        if self.dt_out > self.t_end:
            raise ConfigError(f"Horizon.dt_out = {self.dt_out!r} is invalid: must be <= t_end = {self.t_end!r}")
        n = self.t_end / self.dt_out
        if not n <= MAX_OUTPUT_POINTS:   # also catches an infinite t_end
            raise ConfigError(f"Horizon.dt_out = {self.dt_out!r} is invalid with t_end = {self.t_end!r}: "
                              f"{n:.3g} output points, the limit is {MAX_OUTPUT_POINTS:.0e} "
                              f"(raise dt_out or shorten t_end)")

    def grid(self) -> np.ndarray:
        n = max(1, int(round(self.t_end / self.dt_out)))
        return np.linspace(0.0, self.t_end, n + 1)


def scaled_dae(t, x, ode, scale, quad=None) -> tuple[dict, ca.SX]:
    """Rewrite ẋ = f(t, x) as ξ̇ = f(t, S ξ)/S. Returns the dae dict and the scaled symbol ξ."""
    scale = np.asarray(scale, dtype=float)
    xi = ca.SX.sym("xi", x.numel())
    phys = ca.DM(scale) * xi
    ode_s = ca.substitute(ode, x, phys) / ca.DM(scale)
    dae = {"t": t, "x": xi, "ode": ode_s}
    if quad is not None:
        dae["quad"] = ca.substitute(quad, x, phys)
    return dae, xi


def cvodes(name: str, dae: dict | ca.Function, tgrid: np.ndarray, tol: Tolerances, **extra) -> ca.Function:
    """A CVODES integrator returning the state at every point of ``tgrid`` (t0 = tgrid[0]).

    dae: a dict of SX expressions, or a Function (t, x, z, p, u) -> (ode, alg, quad, zero), e.g.
    a compiled one (``frictionlab.compiled``)."""
    # SUNDIALS' own stderr messages (e.g. mxstep at a tuner's trial point) are off: every
    # failure raises IntegrationError with the case, the time and CVODES' flag instead.
    opts = {"abstol": tol.atol, "reltol": tol.rtol, "max_num_steps": tol.max_num_steps,
            "show_eval_warnings": False, "disable_internal_warnings": True, **extra}
    if math.isfinite(tol.max_step):
        opts["max_step_size"] = float(tol.max_step)
    return ca.integrator(name, "cvodes", dae, float(tgrid[0]), list(map(float, tgrid)), opts)


def rk4_step(f, x, h, stages=(None, None, None, None)):
    """One classical RK4 step of dx/dt = f(x, s): x + h/6·(k1 + 2k2 + 2k3 + k4), the one RK4 of
    the loops, the sampled plant and the identification. ``stages`` is what f needs of time at the
    four stages (the step's start, its midpoint twice, its end): times, or the reference's values
    there; None where f does not depend on time. Works on CasADi expressions and numbers."""
    s1, s2, s3, s4 = stages
    k1 = f(x, s1)
    k2 = f(x + h / 2 * k1, s2)
    k3 = f(x + h / 2 * k2, s3)
    k4 = f(x + h * k3, s4)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


#: Most RK4 steps of one fixed-step run: 1,250 times the paper preset's 80,000 (measured 0.4 µs
#: a step compiled, 2.2 µs on the virtual machine: ~40 s and ~4 min).
MAX_FIXED_STEPS = 100_000_000
#: Most steps per output interval plus output intervals: ``rk4_grid``'s two mapaccum loops hold a
#: call node per step of an interval and per interval while they are built, ~10 kB each
#: (measured: 1e5 of either, 0.97 GB), so ~1.5 GB at the limit, as MAX_OUTPUT_POINTS.
MAX_FIXED_NODES = 150_000


def fixed_steps(tgrid: np.ndarray, h: float) -> int:
    """RK4 steps per output interval of ``rk4_grid`` on ``tgrid`` at most ``h`` [s] long, checked
    against MAX_FIXED_STEPS and MAX_FIXED_NODES before anything is built."""
    intervals = tgrid.size - 1
    if intervals < 1:
        return 0
    t_end, dt = float(tgrid[-1] - tgrid[0]), float(tgrid[1] - tgrid[0])
    n = dt / h
    if not n * intervals <= MAX_FIXED_STEPS:
        raise ConfigError(f"Tolerances.fixed_step = {h!r} is invalid with t_end = {t_end:g}: {n * intervals:.3g} RK4 "
                          f"steps, the limit is {MAX_FIXED_STEPS:.0e} (raise fixed_step to at least "
                          f"{t_end / MAX_FIXED_STEPS:.3g} s or shorten t_end)")
    n = max(1, math.ceil(n - 1e-9))
    if n + intervals > MAX_FIXED_NODES:
        best = math.sqrt(t_end * h)
        raise ConfigError(f"Tolerances.fixed_step = {h!r} is invalid with dt_out = {dt:g}: {n:,} RK4 steps per "
                          f"output interval and {intervals:,} intervals, the limit is {MAX_FIXED_NODES:,} together "
                          f"(~10 kB each while the loop is built; raise fixed_step, or bring dt_out nearer "
                          f"sqrt(t_end * fixed_step) = {best:.3g} s)")
    return n


def rk4_grid(name: str, dae: ca.Function, tgrid: np.ndarray, h: float) -> ca.Function:
    """Classical RK4 on the uniform grid ``tgrid`` with n = ceil(Δt/h) equal steps per interval.

    dae: (t, x, z, p, u) -> (ode, ...) with empty z and u (an SX Function: its expressions are
    inlined into the step). Returns ``Function(x0, p) -> xf``, the state at every grid point
    (column 0 is x0), the steps folded into two nested ``mapaccum`` loops (steps within an
    interval, intervals over the grid), so the whole horizon is one call of one function that
    ``frictionlab.compiled`` turns into a C loop.
    """
    dt = float(tgrid[1] - tgrid[0]) if tgrid.size > 1 else 0.0
    n = max(1, fixed_steps(tgrid, h))
    hs = dt / n
    t, x, p = ca.SX.sym("t"), dae.sx_in(1), dae.sx_in(3)
    e = ca.SX(0, 1)

    def f(xx, tt):
        return dae(tt, xx, e, p, e)[0]

    mid = t + hs / 2
    x_next = rk4_step(f, x, hs, (t, mid, mid, t + hs))
    step = ca.Function(f"{name}_step", [ca.vertcat(t, x), p], [ca.vertcat(t + hs, x_next)])
    c, pm = ca.MX.sym("c", x.numel() + 1), ca.MX.sym("p", p.numel())
    interval = ca.Function(f"{name}_interval", [c, pm], [step.mapaccum(f"{name}_steps", n)(c, pm)[:, -1]])
    x0 = ca.MX.sym("x0", x.numel())
    grid = interval.mapaccum(f"{name}_grid", tgrid.size - 1)(ca.vertcat(float(tgrid[0]), x0), pm)
    return ca.Function(name, [x0, pm], [ca.horzcat(x0, grid[1:, :])], ["x0", "p"], ["xf"])


def fixed_stats(tgrid: np.ndarray, h: float) -> dict:
    """Step and right-hand-side counts of ``rk4_grid`` on this grid (4 evaluations a step)."""
    n = fixed_steps(tgrid, h) * (tgrid.size - 1)
    return {"nsteps": n, "nfevals": 4 * n}


def fixed_failure(xf: np.ndarray, tgrid: np.ndarray, case: str) -> IntegrationError:
    """The IntegrationError of a fixed-step run that left the finite numbers (it went unstable)."""
    bad = ~np.all(np.isfinite(xf), axis=0)
    t_fail = float(tgrid[int(np.argmax(bad))])
    return IntegrationError(f"case {case!r}: fixed-step RK4 diverged near t = {t_fail:.6g} s (non-finite state); "
                            f"reduce tolerances.fixed_step or use method = \"cvodes\"", case=case, time=t_fail)


def failure(integrator: ca.Function, exc: RuntimeError, case: str) -> IntegrationError:
    """The IntegrationError for a failed call of ``integrator``: the case, the time CVODES had
    reached and its return flag."""
    try:
        t_fail = float(integrator.stats().get("tcur", float("nan")))
    except RuntimeError:  # failed before CVODES ran (e.g. bad input shapes)
        return IntegrationError(f"case {case!r}: integrator call failed: {str(exc).splitlines()[-1]}", case=case)
    flag = re.search(r'CVode returned "(\w+)"', str(exc))
    reason = flag.group(1) if flag else str(exc).splitlines()[-1]
    return IntegrationError(
        f"case {case!r}: CVODES failed near t = {t_fail:.6g} s ({reason}); "
        f"try looser tolerances, a larger max_num_steps or check the parameters",
        case=case, time=t_fail)


def run(integrator: ca.Function, *, case: str, **inputs) -> tuple[dict, float, dict]:
    """Call the integrator; return (outputs as numpy, wall time of the call [s], CVODES stats).

    A failure raises IntegrationError naming the case and the time CVODES had reached.
    """
    t0 = time.perf_counter()
    try:
        out = integrator(**inputs)
    except RuntimeError as exc:
        raise failure(integrator, exc, case) from None
    wall = time.perf_counter() - t0
    return {k: np.asarray(v) for k, v in out.items()}, wall, cvodes_stats(integrator)


def cvodes_stats(integrator: ca.Function) -> dict:
    """The CVODES counters of the integrator's last call."""
    return {k: v for k, v in integrator.stats().items()
            if k in ("nsteps", "nfevals", "nlinsetups", "netfails", "nniters", "nncfails", "qlast")}
