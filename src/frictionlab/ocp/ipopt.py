"""Ipopt (MUMPS, exact Hessian) on a Transcription: cold and warm solves, status checks, and the
rule that stops a start which cannot win."""

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import OptimisationError
from .collocation import Transcription

SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

ADVICE = {
    "Maximum_Iterations_Exceeded": "raise max_iter, start from a better guess (warm start from a neighbouring "
                                   "u_max or a coarser mesh) or use fewer intervals N",
    "Infeasible_Problem_Detected": "the limits cannot be met: raise u_max or rate_max, or lengthen the hold period",
    "Restoration_Failed": "the problem is badly conditioned near this point: raise eps_v (smoother |v|), "
                          "raise u_max above the Coulomb level Fc so the axis can slide, or change N",
    "Error_In_Step_Computation": "the Newton step failed: raise eps_v or change N",
    "Maximum_CpuTime_Exceeded": "raise the time limit or use fewer intervals N",
    "Invalid_Number_Detected": "a NaN/Inf appeared in the model: check the scenario parameters",
    "User_Requested_Stop": "the start was stopped by the losing-start rule (BoundOptions.stop_after = 0 disables it)",
}


class SolveError(OptimisationError):
    """The optimal-control bound's Ipopt solve did not converge (status, iterations)."""


@dataclass
class StopRule:
    """Stop a solve once it cannot win: after ``after`` iterations, its objective f (the mean square
    error) is above (1 + margin)² times ``best.value``, the best objective a finished start reached
    (an object with a ``value``: a float holder, or a multiprocessing Value shared by the workers).
    The iterate need not be feasible: a start that is still that far above after ``after``
    iterations has, on the paper's problems, never come back below the winner (docs/ocp.md)."""

    best: object
    after: int
    margin: float
    stopped_at: tuple | None = None  # (iteration, rms of the iterate, best rms) once triggered


class _Monitor(ca.Callback):
    """Ipopt's intermediate callback: applies the current solve's StopRule (None: never stops)."""

    def __init__(self, nx: int, ng: int):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.rule, self.iteration = nx, ng, None, 0
        self.construct("bound_monitor", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = {"x": self.nx, "lam_x": self.nx, "f": 1, "g": self.ng, "lam_g": self.ng}.get(ca.nlpsol_out(i), 0)
        return ca.Sparsity.dense(n, 1)

    def eval(self, arg):
        self.iteration += 1
        r = self.rule
        if r is None or self.iteration < r.after:
            return [0]
        best, f = float(r.best.value), float(arg[ca.nlpsol_out().index("f")])
        if math.isfinite(best) and f > (1 + r.margin) ** 2 * best:
            r.stopped_at = (self.iteration, math.sqrt(max(f, 0) * 1e-6), math.sqrt(max(best, 0) * 1e-6))
            return [1]
        return [0]


def _options(tr: Transcription, *, tol, max_iter, progress, print_every, warm) -> dict:
    ip = {"tol": tol, "acceptable_tol": 100 * tol, "max_iter": max_iter, "linear_solver": "mumps",
          "hessian_approximation": "exact", "print_level": 5 if progress else 0,
          "print_frequency_iter": print_every, "sb": "yes", "mu_strategy": "adaptive"}
    if warm:
        # A warm start is close to a solution: keep its multipliers and do not push it off its bounds.
        ip.update({"warm_start_init_point": "yes", "warm_start_bound_push": 1e-9,
                   "warm_start_slack_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9, "mu_init": 1e-7})
    return {"ipopt": ip, "print_time": False, "expand": True}


def solver(tr: Transcription, *, tol=1e-8, max_iter=3000, progress=False, print_every=25, warm=False):
    """(nlpsol, monitor) for these settings, built once per transcription."""
    key = (tol, max_iter, progress, print_every, warm)
    cache = tr.__dict__.setdefault("_solvers", {})
    if key not in cache:
        mon = _Monitor(tr.nw, tr.nlp["g"].numel())
        opts = _options(tr, tol=tol, max_iter=max_iter, progress=progress, print_every=print_every, warm=warm)
        opts["iteration_callback"] = mon
        cache[key] = (ca.nlpsol("bound_warm" if warm else "bound", "ipopt", tr.nlp, opts), mon)
    return cache[key]


def solve(tr: Transcription, w0: np.ndarray, *, u_max: float, rate_max: float, eps_v: float, tol=1e-8,
          max_iter=3000, progress=False, print_every=25, lam_x0=None, lam_g0=None, label="bound",
          raise_on_failure=True, stop: StopRule | None = None) -> dict:
    """One Ipopt solve. Returns {"w", "lam_x", "lam_g", "f", "status", "iterations", "wall_s",
    "build_wall_s", "success", "stopped"}.

    Warm-started (multipliers kept) when ``lam_x0``/``lam_g0`` are given; ``stop`` stops a losing
    start (status "User_Requested_Stop", ``stopped`` the rule's record). A failed solve raises
    SolveError naming Ipopt's status, the iteration reached and what to change.
    """
    warm = lam_x0 is not None
    t0 = time.perf_counter()
    S, mon = solver(tr, tol=tol, max_iter=max_iter, progress=progress, print_every=print_every, warm=warm)
    build = time.perf_counter() - t0
    args = {"x0": w0, "p": tr.params(eps_v), **tr.bounds(u_max, rate_max)}
    if warm:
        args.update(lam_x0=lam_x0, lam_g0=lam_g0)
    mon.rule, mon.iteration = stop, 0
    t0 = time.perf_counter()
    try:
        sol = S(**args)
    finally:
        mon.rule = None
    wall = time.perf_counter() - t0
    st = S.stats()
    status, iters = st["return_status"], int(st["iter_count"])
    out = {"w": np.asarray(sol["x"]).ravel(), "lam_x": np.asarray(sol["lam_x"]).ravel(),
           "lam_g": np.asarray(sol["lam_g"]).ravel(), "f": float(sol["f"]), "status": status,
           "iterations": iters, "wall_s": wall, "build_wall_s": build, "success": status in SUCCESS,
           "stopped": stop.stopped_at if stop is not None else None}
    if not out["success"] and raise_on_failure:
        advice = ADVICE.get(status, "check the limits (u_max, rate_max), eps_v and N")
        raise SolveError(f"{label}: Ipopt returned {status!r} after {iters} iterations "
                         f"(N = {tr.mesh.N}, u_max = {u_max:g} N·m, eps_v = {eps_v:g} rad/s); {advice}",
                         status=status, iterations=iters)
    return out
