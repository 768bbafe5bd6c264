"""Ipopt (limited-memory BFGS Hessian) over θ = log(gains), several seeded starts, best kept.

The objective enters the NLP as a ``casadi.Callback`` whose Jacobian is a second callback: both
hand θ to the ``Evaluator``, which integrates the draws (in worker processes for robust tuning)
and returns the mean J or (J, dJ/dθ) from CVODES adjoints. The stability constraints are plain
symbolic expressions of θ. J is divided by its value at the scenario's gains, so Ipopt sees an
objective of order one and every start is measured on the same scale.
"""

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..controllers.pd import PD
from ..errors import IntegrationError
from ..observers.eso import ESO
from . import constraints as cons
from . import space as sp

#: Feasibility accepted for a start's final point (the constraints are normalised to O(1)).
FEAS_TOL = 1e-6


class _Objective(ca.Callback):
    def __init__(self, evaluator, n: int, scale: float):
        ca.Callback.__init__(self)
        self.ev, self.n, self.scale = evaluator, n, scale
        self.construct("tune_J", {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.n, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg):
        return [self.ev.value(np.asarray(arg[0]).ravel()) / self.scale]

    def has_jacobian(self, *args):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _Gradient(name, self.ev, self.n, self.scale, opts)  # keep alive while Ipopt runs
        return self._jac


class _Gradient(ca.Callback):
    def __init__(self, name, evaluator, n, scale, opts):
        ca.Callback.__init__(self)
        self.ev, self.n, self.scale = evaluator, n, scale
        self.construct(name, {**opts, "enable_fd": False})

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.n, 1) if i == 0 else ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, self.n)

    def eval(self, arg):
        # arg[1] is J at θ, already evaluated: only the adjoint run is needed.
        G = self.ev.gradient(np.asarray(arg[0]).ravel())
        return [ca.DM(G / self.scale).T]


@dataclass
class Start:
    """One start of the multi-start: where it began and ended, Ipopt's status and counts."""

    index: int
    theta_start: np.ndarray
    theta: np.ndarray
    objective: float          # J at the end [rad²] (mean over draws)
    status: str
    iterations: int
    wall_s: float
    feasible: bool
    error: str = ""

    def summary(self, names) -> dict:
        return {"start": self.index, "status": self.status, "iterations": self.iterations,
                "rms_rad": float(np.sqrt(self.objective)) if np.isfinite(self.objective) else None,
                "objective": self.objective, "feasible": self.feasible, "wall_s": self.wall_s,
                "from": dict(zip(names, map(float, np.exp(self.theta_start)))),
                "to": dict(zip(names, map(float, np.exp(self.theta)))), **({"error": self.error} if self.error else {})}


@dataclass
class Options:
    """starts: number of Ipopt starts (the first from the scenario's gains); max_iter per start;
    seed for the other starts; spread: they begin within θ0 ± log(spread); Ts for the Euler
    constraint (None: no Euler constraint); tol: Ipopt's tolerance on the scaled problem;
    bound_push: Ipopt's bound_push and bound_frac (None: Ipopt's defaults)."""

    starts: int = 3
    max_iter: int = 15
    seed: int = 0
    spread: float = 3.0
    Ts: float | None = cons.VALIDATION_TS
    tol: float = 1e-4
    bound_push: float | None = None


def constraint_function(space: sp.Space, case, Ts) -> ca.Function:
    """g(θ) >= 0: the observer's stability margins and, with a sample time, the controller's."""
    th = ca.SX.sym("theta", len(space.names))
    po, pc = sp.loop_gains(space, case, th)
    # The smooth margins are written for the ESO and the PD; another kind gets none here (an
    # unstable trial point shows up as a large J or a failed run, which the evaluator handles).
    g = cons.observer_constraints(po, Ts) if isinstance(case.observer, ESO) else ca.SX(0, 1)
    if Ts is not None and isinstance(case.controller, PD):
        g = ca.vertcat(g, cons.controller_margin(pc, Ts))
    return ca.Function("g", [th], [g], ["theta"], ["g"])


def start_points(space: sp.Space, gfun: ca.Function, opts: Options, first=None) -> list[np.ndarray]:
    """``first`` (default: the scenario's gains; a θ, or a list of θ's that begin the starts), then
    seeded log-uniform perturbations around the first inside the bounds that satisfy the constraints."""
    rng = np.random.default_rng(opts.seed)
    lo, hi = np.array(space.lower), np.array(space.upper)
    firsts = [space.theta0] if first is None else [first] if np.ndim(first) == 1 else list(first)
    th0 = np.asarray(firsts[0], dtype=float)
    pts = [np.clip(np.asarray(f, dtype=float), lo, hi) for f in firsts[:max(1, opts.starts)]]
    tries = 0
    while len(pts) < opts.starts:
        th = np.clip(th0 + rng.uniform(-np.log(opts.spread), np.log(opts.spread), th0.size), lo, hi)
        tries += 1
        if gfun.numel_out(0) == 0 or np.all(np.asarray(gfun(th)).ravel() >= 0) or tries > 200:
            pts.append(th)
    return pts


def multistart(evaluator, space: sp.Space, case, opts: Options, *, scale: float, progress=None,
               first=None) -> list[Start]:
    """Run Ipopt from every start (``start_points``); returns every start (failed ones with
    status and error)."""
    n = len(space.names)
    gfun = constraint_function(space, case, opts.Ts)
    F = _Objective(evaluator, n, scale)
    th = ca.MX.sym("theta", n)
    nlp = {"x": th, "f": F(th), "g": gfun(th)}
    ipopt = {"ipopt.hessian_approximation": "limited-memory", "ipopt.max_iter": opts.max_iter,
             "ipopt.tol": opts.tol, "ipopt.acceptable_tol": 10 * opts.tol, "ipopt.acceptable_iter": 3,
             "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
             "ipopt.mu_strategy": "adaptive", "ipopt.nlp_scaling_method": "none",
             # Each trial point is a full integration; on a piecewise-smooth J long backtracking
             # buys little (the best point seen is kept anyway): accept after two cuts.
             "ipopt.max_soc": 0, "ipopt.accept_after_max_steps": 2}
    if opts.bound_push is not None:
        ipopt.update({"ipopt.bound_push": opts.bound_push, "ipopt.bound_frac": opts.bound_push})
    solver = ca.nlpsol("tune", "ipopt", nlp, ipopt)
    starts = []
    for i, th_start in enumerate(start_points(space, gfun, opts, first)):
        t0 = time.perf_counter()
        first = len(evaluator.history)
        try:
            sol = solver(x0=th_start, lbx=space.lower, ubx=space.upper, lbg=0, ubg=np.inf)
            st = solver.stats()
            evaluator.value(np.asarray(sol["x"]).ravel())
            theta, J, feasible = _best_seen(evaluator.history[first:], gfun, space)
            starts.append(Start(i, th_start, theta, J, st["return_status"], int(st["iter_count"]),
                                time.perf_counter() - t0, feasible))
        except (IntegrationError, RuntimeError) as exc:
            starts.append(Start(i, th_start, th_start, np.nan, "error", 0, time.perf_counter() - t0, False,
                                str(exc).splitlines()[-1]))
        if progress:
            s = starts[-1]
            progress(f"  start {i}: {s.status}, {s.iterations} it, rms {np.sqrt(s.objective):.5g} rad, {s.wall_s:.1f} s")
    return starts


def _best_seen(history, gfun, space: sp.Space):
    """The lowest J among a start's evaluated points that satisfy bounds and constraints.

    J is only piecewise smooth in the gains (stick-slip events appear and vanish, docs/tune.md),
    so Ipopt's last iterate is not always the best point its line searches visited."""
    lo, hi = np.array(space.lower) - 1e-12, np.array(space.upper) + 1e-12
    best_pt = None
    for th, J in history:
        g = np.asarray(gfun(th)).ravel()
        ok = np.isfinite(J) and np.all(th >= lo) and np.all(th <= hi) and np.all(g >= -FEAS_TOL)
        if ok and (best_pt is None or J < best_pt[1]):
            best_pt = (th, J)
    if best_pt is None:
        th, J = history[-1]
        return th, J, False
    return best_pt[0], best_pt[1], True


#: Ipopt's statuses of a solved problem; any other ends a start early (iteration cap, restoration
#: failure, a step too small), which ``outcome`` reports as the budget being used up.
CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def outcome(top: Start, objective_start: float) -> str:
    """``converged`` / ``budget_exhausted`` / ``not_improved``: the last when the best point is not
    below the objective at the scenario's own gains, whatever the optimiser says."""
    if not top.objective < objective_start:
        return "not_improved"
    return "converged" if top.status in CONVERGED else "budget_exhausted"


def best(starts: list[Start]) -> Start:
    ok = [s for s in starts if s.feasible and np.isfinite(s.objective)]
    if not ok:
        raise IntegrationError("tune: no start ended at a feasible point with a finite objective: "
                               + "; ".join(f"start {s.index}: {s.status} {s.error}" for s in starts))
    return min(ok, key=lambda s: s.objective)
