"""Measured-torque noise as part of the model: the errors-in-variables fit and its two variance
components (docs/calibrate.md, "Torque measurement noise").

The logged torque of a drive is a current measurement: u_log = u_applied + w, w white with
std s_u. ``fit(..., torque_noise=s_u)`` makes the applied torque u_log − s_u·ε unknown, ε priced
as unit-variance residuals beside the position residuals r/σ_r. Two variances are then unknown,
σ_r² (quantisation and encoder noise) and s_u², and both are estimated by variance-component
estimation (Helmert / Förstner, the REML-like update of the linearised problem): each group's
weighted sum of squares over its redundancy,

    s_u² = Σŵ² / r_w,   σ_r² = Σr̂² / (n − p − r_w),   r_w = n_w − a_w·tr((N⁻¹)_ww),

N the (KKT) normal matrix with the group weights a, and r_w the number of torque errors the
positions determine (tr by Hutchinson's estimator, fixed probes). The weights and the
linearised estimate are iterated to a fixed point at the fit's linearisation (a Gauss-Newton step
per iteration); the fit is repeated, warm-started, while s_u moves by more than REFIT_TOL.
"""

import math
import time

import numpy as np

from .fit import EPS_BOUND, FitError, FitResult, fit
from .logs import Log
from .uncertainty import _sparse, gauss_newton_rhs, normal_matrix, solver

#: Refit when the variance components move s_u by more than this factor (log).
REFIT_TOL = math.log(1.2)
#: Most fits of the measured-torque model (the first and its warm-started refits).
MAX_FITS = 3
#: Largest weight of the torque errors (s_u at 1e-6 of the fit's): the applied-torque limit.
A_E_MAX = 1e12
#: Hutchinson probes for tr((N⁻¹)_ww): its std is √(2·Σ off-diagonal²/k), ~1 % of r_w at 32.
PROBES = 32


def torque_floor(logs: list[Log]) -> float:
    """The white part of the logged torque [N·m], the start of s_u: the robust std of the second
    difference over √6 (a white sequence's), the smallest over the logs (a closed loop's torque
    carries the encoder's rounding through its derivative; an open-loop log does not). It bounds
    measured and applied noise alike (both are white in the log); the variance components tell
    them apart by the motion."""
    floor = []
    for lg in logs:
        d2 = np.diff(np.asarray(lg.u, float), 2)
        if d2.size:
            floor.append(1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / math.sqrt(6))
    s = min(floor, default=0.0)
    if not s > 0:
        s = 1e-3 * max(float(np.max(np.abs(lg.u))) for lg in logs)
    return s


def variance_components(res: FitResult, *, iterations: int = 30, rtol: float = 1e-3, probes: int = PROBES) -> dict:
    """σ_r and s_u of an errors-in-variables fit (module docstring), at its linearisation.

    Returns s_u [N·m], s_r_rad [rad], the redundancy r_w of the torque errors, the weights a_r,
    a_e of the normal matrix (relative to the fit's σ_r = sig_r and s_u) and the iterations.
    """
    j = res.jac
    n_e = j["n_eps"]
    Jr = _sparse(j["Jr"])
    nw = Jr.shape[1]
    r0 = np.concatenate(res.residuals) / j["sig_r"]
    e0 = np.asarray(j["eps"], float)
    n, p = r0.size, j["nf"] + 3 * len(j["first"])
    ie = slice(nw - n_e, nw)
    Z = np.random.default_rng(0).choice([-1.0, 1.0], size=(n_e, probes))
    a_r, a_e = (n - p) / float(r0 @ r0), 1.0
    for it in range(1, iterations + 1):
        A = normal_matrix(res, a_r, a_e)
        solve = solver(A)
        # the linearised estimate under these weights: one Gauss-Newton step from the fit's point
        B = np.zeros((A.shape[0], probes + 1))
        B[:, 0] = gauss_newton_rhs(res, a_r, a_e)
        B[ie, 1:] = Z
        X = solve(B)
        d = X[:nw, 0]
        r1, e1 = r0 + Jr @ d, e0 + d[ie]
        r_w = min(max(n_e - a_e * float(np.sum(Z * X[ie, 1:])) / probes, 1.0), n - p - 1.0)
        # a_e at most A_E_MAX: an s_u the data put at 0 pins ε without overflowing the matrix
        a_e_new, a_r_new = min(r_w / max(float(e1 @ e1), 1e-300), A_E_MAX), (n - p - r_w) / float(r1 @ r1)
        done = abs(a_e_new / a_e - 1) < rtol and abs(a_r_new / a_r - 1) < rtol
        a_e, a_r = a_e_new, a_r_new
        if done:
            break
    return {"s_u": float(j["s_u"]) / math.sqrt(a_e), "s_r_rad": j["sig_r"] / math.sqrt(a_r), "redundancy": r_w,
            "a_r": a_r, "a_e": a_e, "iterations": it}


def fit_measured(logs: list[Log], p0: dict, *, s_u: float | None = None, **fit_kw) -> FitResult:
    """The errors-in-variables fit from s_u (default: ``torque_floor``), refitted warm while the
    variance components move s_u by more than REFIT_TOL; ``jac["vce"]`` holds the last ones and
    ``jac["torque_noise_fits"]`` each fit's s_u. Where the errors-in-variables fit does not
    converge, its one-step estimate at this s_u is returned (no variance components, no refit), or,
    where there is none, the applied-torque model's penalised fit with ``jac["torque_noise_failed"]``
    saying so. It starts from that penalised fit, or, where its stage ran out of iterations, from
    the stage's last iterate. ``iterations`` and ``wall_s`` are every fit's."""
    t_wall = time.perf_counter()
    s_u = torque_floor(logs) if s_u is None else float(s_u)
    history = []
    # The applied-torque model's penalised fit first, then the errors-in-variables one straight
    # to exact continuity from there: its own penalised stage, with a torque error per block
    # free as well, crawled (100 iterations without convergence on the logs).
    try:
        applied = fit(logs, p0, exact=False, **fit_kw)
        warm0, iters0 = applied.jac["w"], applied.iterations
    except FitError as exc:
        # That stage ran out of iterations (3 of the measured-noise seeds 0-8): the
        # errors-in-variables fit from its last iterate, whose one-step estimate is the fallback.
        if exc.w_last is None:
            raise
        applied, warm0, iters0 = None, exc.w_last, exc.iterations
    try:
        res = fit(logs, p0, torque_noise=s_u, warm=warm0, homotopy=(), **fit_kw)
    except FitError as exc:
        if applied is None:
            raise
        # Not hidden: the applied model's penalised estimate, labelled, with why (docs/calibrate.md).
        applied.jac["torque_noise_failed"] = str(exc).split("; what might help")[0]
        applied.wall_s = time.perf_counter() - t_wall
        return applied
    res.iterations += iters0
    res.wall_s = time.perf_counter() - t_wall
    if res.continuity != "exact":
        # No variance components at a one-step estimate's linearisation point: its continuity
        # defects would be read as torque noise (on the measured-noise logs, seed 0, s_u
        # grew from 1.9 to 6.8 mN·m over three refits, the truth 1.95, and the estimate worsened).
        res.jac["torque_noise_fits"] = [{"s_u_fit": s_u, "s_u_estimate": None, "iterations": res.iterations,
                                         "continuity": res.continuity}]
        return res
    while True:
        vc = variance_components(res)
        history.append({"s_u_fit": s_u, "s_u_estimate": vc["s_u"], "iterations": res.iterations,
                        "continuity": res.continuity})
        if abs(math.log(vc["s_u"] / s_u)) <= REFIT_TOL or len(history) >= MAX_FITS:
            break
        warm = res.jac["w"].copy()
        n_e = res.jac["n_eps"]
        # the same applied torques at the new s_u, inside the bounds
        warm[warm.size - n_e:] = np.clip(warm[warm.size - n_e:] * s_u / vc["s_u"], -0.9 * EPS_BOUND, 0.9 * EPS_BOUND)
        # on the logs the fit is on: without the chattering windows where it converged only so
        fit_logs = res.jac.get("logs", logs)
        try:
            refit = fit(fit_logs, p0, torque_noise=vc["s_u"], warm=warm, homotopy=(), cut_chatter=False,
                        one_step=False, **fit_kw)
        except FitError:    # with one_step=False a refit either is exact or raises
            break           # the last converged fit stands, with its variance components
        for key in ("logs", "excluded"):
            if key in res.jac:
                refit.jac[key] = res.jac[key]
        s_u = vc["s_u"]
        refit.iterations += res.iterations
        res = refit
    res.jac["vce"] = vc
    res.jac["torque_noise_fits"] = history
    res.wall_s = time.perf_counter() - t_wall            # every fit's, as the iterations
    return res
