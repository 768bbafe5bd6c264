"""One output-error fit of the LuGre axis over all experiments, on the encoder position.

Multiple shooting: each log is cut into intervals of ``interval`` samples; the state
(x, v, z) at every interval start is a decision variable, continuity at the interval ends is an
equality constraint, and the first node of each log is its own free initial state. Ipopt
solves it in two stages: continuity as a penalty first (from node states guessed from the data,
far from continuous), then, warm-started there, as the exact constraint. When the exact stage
does not converge in any of its ``EXACT_ATTEMPTS`` (or the penalised stage itself does not), the
exact problem's Gauss-Newton step from the penalised result is taken once (the one-step estimate: its
parameter part removes most of the penalty's bias, docs/calibrate.md); from those parameters a
last attempt leaves out the windows where the model's velocity chatters across zero with the
bristle loaded (``chatter_runs``: there the linearisation of continuity fails), and names them:
a penalised stage on the rest, then the exact one. Where the model already chatters at the
exact stage's start, the first exact attempt gets CHATTER_FIRST_CAP iterations and that cut fit
comes next, before the other attempts on the whole logs (on the issue's applied-noise logs they
failed and took 60 % of the fit's time). If that fails too, the estimate is the one-step one,
``continuity = "one-step"``, or the
penalised one, ``"penalised"``, where the step moves a parameter by more than
ONE_STEP_MAX_FACTOR; never silently, and identify claims no interval for either. Inside an
interval the model is the exact LuGre of ``model.plant`` (|v| not smoothed; CasADi's derivative
of |v| at 0 is 0), advanced per sample with the logged torque held, by ``substeps`` RK4 steps.
The residual is the predicted minus the logged encoder position at every sample, never a
differentiated velocity.

Parameters enter as θ = log(p/p0) with bounds (so σ0, σ1, σ2, Fc, Fs, vs, m stay positive) and
Fs >= Fc as a linear constraint in θ. Ipopt gets a Gauss-Newton Hessian JᵀJ of the residuals
(``hess_lag``): the curvature of the continuity constraints is dropped, which is what makes
output-error least squares converge in few iterations when the residuals are small.

Measured torque (``torque_noise = s_u``): the logged torque is the applied one plus white noise
of std s_u, an errors-in-variables model. The applied torque u_log − s_u·ε/√n is then unknown
(one ε per block of n = TORQUE_BLOCK samples); each ε is a decision variable priced as a residual
of unit variance (c·ε beside c·r), so the continuity stays exact and the noise the log does not
show is estimated, not replayed as a disturbance. s_u itself comes from ``torque_noise.py`` (variance components).
"""

import math
import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import casadi as ca
import numpy as np

from ..errors import OptimisationError
from ..integrate import rk4_step
from ..model.friction import stribeck
from ..model.plant import plant_rhs
from .logs import MIN_ROWS, Log
from .params import PARAM_NAMES

#: Default RK4 substep of the fit model [s] (4 substeps at 1 kHz). The data are made with 50 µs
#: substeps; tests/test_ident.py bounds the bias this coarser step leaves on noise-free data.
H_FIT = 250e-6
#: Samples per shooting interval.
INTERVAL = 20
IPOPT_EXTRA = {}
#: Levenberg-Marquardt factor on diag(JᵀJ) in the Gauss-Newton Hessian.
DAMPING = 1e-3
FINAL_DAMPING = 1e-3
#: Stop when the sum of squares changes by less than this (relative) over 3 iterations: |v| in
#: LuGre has a kink at 0, so the gradient never vanishes to round-off in stick phases.
OBJ_CHANGE_TOL = 1e-6
#: Continuity penalty weights of the homotopy before the exact multiple-shooting solve.
HOMOTOPY = (1.0,)
#: The exact-continuity stage's attempts, each from the penalised solution: (iteration cap,
#: extra Ipopt options). Converged, it took 8-17 iterations; where it does not, more iterations
#: did not help (100 tried). The second attempt without Ipopt's gradient-based scaling (which
#: shrinks continuity rows whose derivatives reach 1e5, and so its view of their violation)
#: converged on 4 of the 8 paper-axis Monte Carlo data sets where the first failed.
EXACT_ATTEMPTS = ((40, {}), (25, {"nlp_scaling_method": "none"}))
#: Chatter, where the Gauss-Newton linearisation of exact continuity fails (docs/calibrate.md,
#: "Why the exact stage does not converge"): an interval whose model velocity changes sign at
#: CHATTER_CROSSINGS or more samples with the bristle loaded (|z|·σ0/g(v) > CHATTER_LOAD: there
#: ∂ż/∂v jumps by 2σ0|z|/g across v = 0, up to 2). A run of CHATTER_RUN or more such intervals
#: (gaps under CHATTER_GAP intervals joined) is left out of a last exact attempt; a clean
#: reversal crosses once and stays in.
CHATTER_CROSSINGS = 2
#: The first exact attempt's iteration cap where the model chatters at its start (before the
#: chatter-cut fit): converged, that attempt took 8-17 iterations.
CHATTER_FIRST_CAP = 20
CHATTER_LOAD = 0.5
CHATTER_GAP = 5
CHATTER_RUN = 3
#: The one-step estimate (the exact problem's Gauss-Newton step, taken once) is trusted while it moves every free parameter by at most
#: this factor from the penalised solution: the largest move where it was checked against the
#: truth was 1.4x (σ1, measured-noise logs fitted as applied; docs/calibrate.md), against 15x and
#: 100x from Olsson's unconverged penalised iterates (σ0 at 11x the truth in a trial without the rule).
ONE_STEP_MAX_FACTOR = 1.5
#: Samples per torque error of the errors-in-variables fit: the positions see a torque error
#: through its double integral, so its variation within 5 ms moves them by ~0.1 of the encoder's
#: rounding noise (Ts²/m·s_u·√(5³/12) at 1 kHz, 1 % of Fs, the paper's axis), and a block of 5
#: makes a fifth of the variables and of the Jacobian's colours that one per sample would.
TORQUE_BLOCK = 5
#: Bound on each torque error ε = w/s_u of the errors-in-variables fit.
EPS_BOUND = 10.0
#: Bounds on log(p/p0): how far the fit may move a parameter from its start.
LOG_BOUND = {"m": math.log(10), "sigma0": math.log(100), "sigma1": math.log(1e4), "sigma2": math.log(1e4),
             "Fc": math.log(10), "Fs": math.log(10), "vs": math.log(100)}


#: RK4's stability limit of h·|λ| on the negative real axis (2.83 on the imaginary one).
RK4_STABLE = 2.78
STABILITY_MARGIN = 1.5
#: Most RK4 substeps per sample (the interval function's size, and its build time, grow with it).
MAX_SUBSTEPS = 32


FIT_HELP = ("what might help: --fix a parameter you know (m from the motor's data sheet), a presliding log "
            "whose torque drives the resonance (a chirp, frictionlab experiment --kind presliding), more "
            "constant-velocity levels, or fit options interval=10 / a larger max_iter (ident.fit.fit; neither "
            "was enough on Olsson's axis with a multi-sine log: docs/calibrate.md, 'Logs of another design')")


def _fmt_params(p: dict) -> str:
    return "{" + ", ".join(f"{k}={p[k]:.4g}" for k in PARAM_NAMES) + "}"


def fastest_rate(p: dict, vmax: float) -> float:
    """Largest eigenvalue magnitude of the LuGre axis at parameters ``p`` up to speed ``vmax``
    [1/s]: the bristle's relaxation σ0|v|/g(v) (g >= Fc), the damping of v through σ1 and σ2
    ((2σ1 + σ2)/m: ∂ż/∂v reaches 2 at a reversal), and the presliding resonance √(σ0/m)."""
    # magnitudes: a non-physical trial point (m <= 0, say) gets the cap of substeps and then fails
    # as a diverged simulation, not as a math domain error
    m, fmin = max(abs(p["m"]), 1e-300), max(min(abs(p["Fc"]), abs(p["Fs"])), 1e-300)
    return max(abs(p["sigma0"]) * max(vmax, 1e-12) / fmin, abs(2 * p["sigma1"] + p["sigma2"]) / m,
               math.sqrt(abs(p["sigma0"]) / m))


def substeps(Ts: float, h_max: float, p: dict, vmax: float) -> int:
    """RK4 substeps per sample: h <= h_max, and h·|λ| within RK4's stability limit by
    STABILITY_MARGIN at the fastest eigenvalue of ``p`` up to speed ``vmax`` (capped at MAX_SUBSTEPS)."""
    n_stable = math.ceil(STABILITY_MARGIN * Ts * fastest_rate(p, vmax) / RK4_STABLE)
    return max(1, math.ceil(Ts / h_max - 1e-9), min(n_stable, MAX_SUBSTEPS))


class FitError(OptimisationError):
    """The identification's Ipopt fit did not converge (status, iterations). ``w_last``: the last
    finite iterate of a first penalised stage that ran out of iterations (None if there is none),
    from which the errors-in-variables fit can still start."""

    def __init__(self, message: str, *, status: str, iterations: int, w_last: np.ndarray | None = None):
        super().__init__(message, status=status, iterations=iterations)
        self.w_last = w_last


@dataclass
class FitResult:
    params: dict                     # name -> estimate (fixed ones included)
    free: tuple                      # names estimated
    status: str
    continuity: str                  # "exact" or "penalised" (the exact stage did not converge)
    iterations: int
    success: bool
    wall_s: float
    residuals: list                  # per log: predicted − logged position [rad], one per sample
    x0: list                         # per log: fitted initial state (x, v, z)
    jac: dict = field(repr=False, default_factory=dict)   # Jacobians at the solution, for uncertainty


def _symbolic_plant(p):
    """A plant-like namespace with CasADi parameters, read by ``plant_rhs`` and ``lugre``."""
    d = dict(zip(PARAM_NAMES, (p[i] for i in range(len(PARAM_NAMES)))))
    fr = SimpleNamespace(**{k: d[k] for k in PARAM_NAMES[1:]})
    return SimpleNamespace(m=d["m"], friction=fr)


def interval_function(M: int, n: int, states: bool = False) -> ca.Function:
    """``interval(x0, p, u, Ts) -> (x_end, y)``: M samples from x0 with torques u (1×M) held per
    sample, n RK4 substeps each; y[j] is the position at sample j; p ordered as PARAM_NAMES.
    ``states``: a third output ``xs`` (3×M), the state at every sample."""
    x0, p, U, Ts = ca.SX.sym("x0", 3), ca.SX.sym("p", len(PARAM_NAMES)), ca.SX.sym("u", 1, M), ca.SX.sym("Ts")
    xs, us = ca.SX.sym("xs", 3), ca.SX.sym("us")
    f = ca.Function("rhs", [xs, us, p], [plant_rhs(_symbolic_plant(p), xs, us)[0]])
    h = Ts / n
    xk, ys = x0, []
    for j in range(M):
        ys.append(xk)
        for _ in range(n):
            xk = rk4_step(lambda xs_, _t: f(xs_, U[j], p), xk, h)
    X = ca.horzcat(*ys)
    outs, names = ([xk, X[0, :], X], ["x_end", "y", "xs"]) if states else ([xk, X[0, :]], ["x_end", "y"])
    return ca.Function("interval", [x0, p, U, Ts], outs, ["x0", "p", "u", "Ts"], names, {"cse": True})


def chatter_runs(xs: np.ndarray, p: dict, M: int) -> list[tuple[int, int, int]]:
    """Runs of chattering intervals of one log (the CHATTER_* rules): (first interval, end
    interval, loaded zero crossings), from the model states xs (3×N, one per sample) at ``p``."""
    v, z = xs[1], xs[2]
    load = np.abs(z) * p["sigma0"] / stribeck(SimpleNamespace(**{k: p[k] for k in PARAM_NAMES[1:]}), v)
    cross = np.flatnonzero((np.sign(v[1:]) != np.sign(v[:-1])) & (load[1:] > CHATTER_LOAD)) + 1
    count = np.bincount(cross // M, minlength=-(-v.size // M))
    runs = []
    for k in np.flatnonzero(count >= CHATTER_CROSSINGS):
        if runs and k - runs[-1][1] < CHATTER_GAP:
            runs[-1][1:] = [k + 1, runs[-1][2] + 1, runs[-1][3] + int(count[k])]
        else:
            runs.append([int(k), int(k) + 1, 1, int(count[k])])
    return [(a, b, c) for a, b, n_k, c in runs if n_k >= CHATTER_RUN]


def state_guess(log: Log, p: dict) -> np.ndarray:
    """(x, v, z) at every sample from the data: y, its Savitzky-Golay derivative (quadratic over
    MIN_ROWS = 11 samples), and the bristle state integrated along that velocity (implicit Euler, which is
    stable however stiff the bristle is)."""
    import scipy.signal as ss

    v = ss.savgol_filter(log.y, MIN_ROWS, 2, deriv=1, delta=log.Ts, mode="interp")
    fr = SimpleNamespace(**{k: p[k] for k in PARAM_NAMES[1:]})
    rate = p["sigma0"] * np.abs(v) / stribeck(fr, v)
    z = np.zeros_like(v)
    for k in range(1, len(v)):
        z[k] = (z[k - 1] + log.Ts * v[k - 1]) / (1 + log.Ts * rate[k - 1])
    return np.vstack([log.y, v, z])


def fit(logs: list[Log], p0: dict, *, fixed: dict | None = None, interval: int = INTERVAL, h_max: float = H_FIT,
        max_iter: int = 100, tol: float = 1e-9, threads: int = 1, progress: bool = False,
        states: list | None = None, damping: float = DAMPING, exact: bool = True,
        homotopy: tuple = HOMOTOPY, optimise: bool = True, torque_noise: float | None = None,
        warm: np.ndarray | None = None, cut_chatter: bool = True, exact_attempts: tuple | None = None,
        one_step: bool = True) -> FitResult:
    """Output-error fit of the free parameters (PARAM_NAMES minus ``fixed``) from start ``p0``.

    ``states``: per log, a 3×N array of node guesses (x, v, z) replacing ``state_guess``.
    ``optimise=False``: no Ipopt; the result is evaluated at the start, as if continuity were exact
    there (an identifiability study at a known truth: its intervals are the information's at the
    truth, status "evaluated").
    ``torque_noise``: std s_u [N·m] of white noise between the logged and the applied torque (the
    errors-in-variables model, module docstring); None: the log is the applied torque.
    ``warm``: the decision vector of an earlier fit with the same logs, ``p0`` and ``interval``
    (``jac["w"]``; its torque errors in that fit's units of s_u, rescaled by the caller; an
    applied-torque fit's starts them at 0). With ``homotopy=()`` the exact stage starts there.
    ``cut_chatter``: where every exact attempt fails, one more fit from the one-step
    parameters (a penalised stage, then the exact attempts) on the logs with their chattering runs
    (``chatter_runs``) left out; converged, that is the estimate, ``jac["excluded"]`` naming what
    was left out and ``jac["logs"]`` the logs it is on (the segments). ``exact_attempts``: replaces
    EXACT_ATTEMPTS. ``one_step``: where no exact attempt converges, the one-step estimate from
    the penalised result, or from ``warm`` without a homotopy (module docstring); False: the
    penalised estimate, or the error where there is none.
    """
    t_wall = time.perf_counter()
    fixed = dict(fixed or {})
    p0 = {k: float(fixed.get(k, p0[k])) for k in PARAM_NAMES}
    # Positive starts for the log form: a zero damping or viscous start becomes a small one.
    p0["sigma1"] = max(p0["sigma1"], 1e-3 * math.sqrt(p0["sigma0"] * p0["m"]))
    p0["sigma2"] = max(p0["sigma2"], 1e-4 * p0["Fc"])
    free = tuple(k for k in PARAM_NAMES if k not in fixed)
    nf = len(free)
    M = int(interval)
    Ts_max = max(lg.Ts for lg in logs)

    # Layout: per log, K intervals; nodes of all logs side by side.
    Ks = [-(-len(lg.t) // M) for lg in logs]
    K = sum(Ks)
    U, Ymeas, mask, Tsrow, first = (np.zeros((1, M * K)), np.zeros((1, M * K)), np.zeros((1, M * K)),
                                    np.zeros((1, K)), [])
    X0 = np.zeros((3, K))
    qs = [lg.quantum for lg in logs]
    sig_r = max(min([q for q in qs if q > 0], default=1e-5) / math.sqrt(12), 1e-9)
    zs = p0["Fs"] / p0["sigma0"]
    scale = np.array([1.0, 1.0, zs])
    k0 = 0
    for i, (lg, Kl) in enumerate(zip(logs, Ks)):
        N = len(lg.t)
        sl = slice(k0 * M, k0 * M + N)
        U[0, sl], Ymeas[0, sl], mask[0, sl] = lg.u, lg.y, 1.0
        Tsrow[0, k0:k0 + Kl] = lg.Ts
        guess = state_guess(lg, p0) if states is None else np.asarray(states[i], float)
        X0[:, k0:k0 + Kl] = guess[:, ::M] / scale[:, None]
        first.append(k0)
        k0 += Kl
    # Substeps: h <= h_max, and more where the start's fastest eigenvalue needs them (RK4 is stable for
    # h·|λ| <= 2.78; the margin covers the fit moving the parameters).
    n = substeps(Ts_max, h_max, p0, float(np.max(np.abs(X0[1]))) if X0.size else 0.0)
    F = interval_function(M, n)
    last = [f + Kl - 1 for f, Kl in zip(first, Ks)]
    links = [k for k in range(K) if k not in last]      # interval k's end joins node k+1

    th = ca.MX.sym("theta", nf)
    Xs = ca.MX.sym("X", 3, K)
    n_res = int(mask.sum())
    keep = np.flatnonzero(mask[0])
    # Torque errors per block of TORQUE_BLOCK logged samples of one interval: block j's mean
    # error is s_u·ε_j/√n_j (n_j its samples), ε_j ~ N(0, 1).
    blk = keep // M * M + keep % M // TORQUE_BLOCK * TORQUE_BLOCK if torque_noise else keep[:0]
    block_of = np.unique(blk, return_inverse=True)[1] if blk.size else blk
    n_eps = int(block_of.max()) + 1 if block_of.size else 0
    E = ca.MX.sym("eps", n_eps)
    w = ca.vertcat(th, ca.vec(Xs), E)
    pvec = []
    for name in PARAM_NAMES:
        pvec.append(fixed[name] if name in fixed else p0[name] * ca.exp(th[free.index(name)]))
    P = ca.vertcat(*pvec)
    Xphys = Xs * ca.DM(scale) @ ca.DM.ones(1, K) if False else ca.diag(ca.DM(scale)) @ Xs
    Fm = F.map(K, "thread", threads) if threads > 1 else F.map(K)
    if n_eps:
        # the applied torque: logged minus its block's error at every logged sample (padding stays 0)
        n_j = np.bincount(block_of, minlength=n_eps)
        S = ca.DM.triplet(keep.tolist(), block_of.tolist(), ca.DM(1.0 / np.sqrt(n_j[block_of])), M * K, n_eps)
        U_in = ca.DM(U) - float(torque_noise) * ca.mtimes(S, E).T
    else:
        U_in = ca.DM(U)
    Xend, Y = Fm(Xphys, ca.repmat(P, 1, K), U_in, ca.DM(Tsrow))
    r = (Y[0, keep.tolist()].T - ca.DM(Ymeas[0, keep])) / sig_r
    c = 1.0 / math.sqrt(n_res)
    # Each defect priced as the position error it causes over one interval: δx itself, δv·M·Ts,
    # and δz (in stick the axis moves with the bristle), all in units of the quantisation noise.
    gscale = ca.DM([1 / sig_r, M * min(logs, key=lambda x: x.Ts).Ts / sig_r, 1 / sig_r])
    if links:
        gc = ca.diag(gscale) @ (Xend[:, links] - Xphys[:, [k + 1 for k in links]])
        g_cont = ca.vec(gc)
    else:
        g_cont = ca.MX(0, 1)
    rs = c * ca.vertcat(r, E)
    if "Fc" in free or "Fs" in free:       # Fs >= Fc, linear in θ
        g_ineq, lbi, ubi = ca.log(P[5]) - ca.log(P[4]), [0.0], [np.inf]
    else:
        g_ineq, lbi, ubi = ca.MX(0, 1), [], []
    # Node bounds, physical and generous: |z| <= 2 Fs/σ0 (LuGre keeps |z| <= Fs/σ0), |v| within
    # twice the data's largest speed, x within 0.1 rad of the encoder. They act as a trust region
    # on the weakly observed nodes (a sliding z relaxes in milliseconds) during the homotopy.
    vmax = 2.0 * max(np.max(np.abs(X0[1])), 0.1)
    node_lb = np.vstack([X0[0] - 0.1, np.full(K, -vmax), np.full(K, -2.0)])
    node_ub = np.vstack([X0[0] + 0.1, np.full(K, vmax), np.full(K, 2.0)])
    # |ε| <= EPS_BOUND: a trust region on the torque errors (a 10σ sample of 24,000 has p ~ 1e-19)
    lbx = np.r_[[-LOG_BOUND[k] for k in free], node_lb.T.ravel(), np.full(n_eps, -EPS_BOUND)]
    ubx = np.r_[[LOG_BOUND[k] for k in free], node_ub.T.ravel(), np.full(n_eps, EPS_BOUND)]
    wk = np.r_[np.zeros(nf), X0.T.ravel(), np.zeros(n_eps)] if warm is None else np.asarray(warm, float).copy()
    if warm is not None and wk.size == nf + 3 * K:        # an applied-torque fit's: no torque errors yet
        wk = np.r_[wk, np.zeros(n_eps)]
    if wk.shape != lbx.shape:
        raise ValueError(f"warm start of {wk.size} values for {lbx.size} decision variables")
    W = ca.MX.sym("W")
    history = []

    def solve(penalised: bool, weight: float, wk, max_it: int, damp: float, extra: dict | None = None):
        if penalised:
            # Continuity as a penalty: a homotopy start whose defects shrink as W grows.
            res, g, lbg, ubg, par = ca.vertcat(rs, ca.sqrt(W) * c * g_cont), g_ineq, lbi, ubi, W
        else:
            res, g = rs, ca.vertcat(g_cont, g_ineq)
            lbg, ubg, par = np.r_[np.zeros(g_cont.shape[0]), lbi], np.r_[np.zeros(g_cont.shape[0]), ubi], ca.MX(0, 1)
        J = ca.jacobian(res, w)
        JtJ = ca.mtimes(J.T, J)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0])
        # Levenberg-Marquardt damping (Marquardt's diagonal scaling) keeps early steps where the
        # linearised stick/slip transitions still predict the residuals.
        H = ca.triu(lam_f * (JtJ + damp * ca.diag(ca.diag(JtJ))))
        hess = ca.Function("nlp_hess_l", [w, par, lam_f, lam_g], [H], ["x", "p", "lam_f", "lam_g"],
                           ["triu_hess_gamma_x_x"])
        # A non-finite trial point is a rejected step (Ipopt backtracks), not news: CasADi's
        # warning line for each (dozens a fit, on stderr) is off.
        opts = {"hess_lag": hess, "print_time": False, "show_eval_warnings": False,
                "ipopt": {"max_iter": int(max_it), "tol": tol, "acceptable_tol": 1e3, "acceptable_iter": 3,
                          "acceptable_obj_change_tol": OBJ_CHANGE_TOL,
                          "print_level": 5 if progress else 0, "sb": "yes", "mu_strategy": "adaptive",
                          "linear_solver": "mumps", **IPOPT_EXTRA, **(extra or {})}}
        solver = ca.nlpsol("ident_fit", "ipopt", {"x": w, "p": par, "f": 0.5 * ca.sumsqr(res), "g": g}, opts)
        sol = solver(x0=wk, p=weight if penalised else [], lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        st = solver.stats()
        history.append({"W": weight if penalised else None, "status": st["return_status"],
                        "iterations": int(st["iter_count"])})
        return np.asarray(sol["x"]).ravel(), st

    # Ipopt (through CasADi's NaN check on nlp_f and nlp_g) rejects a trial step whose residuals
    # are not finite and backtracks, but a non-finite start ends it at iteration 0
    # (Invalid_Number_Detected): the start is checked here and named.
    start_eval = ca.Function("ident_start", [w], [ca.vertcat(rs, g_cont)])
    bad = ~np.isfinite(np.asarray(start_eval(wk)).ravel())
    if optimise and bad.any():
        raise FitError(f"output-error fit cannot start: the model diverges at the start ({int(bad.sum())} non-finite "
                       f"residuals or defects with {n} RK4 substeps per sample; start "
                       f"{_fmt_params(p0)}); {FIT_HELP}", status="start", iterations=0)

    def result_at(wv, theta, W, continuity):
        """The FitResult at decision vector ``wv`` (its residuals, initial states and Jacobians),
        the parameters from ``theta``; status and counts set by the caller. Called once per fit."""
        jf = ca.Function("ident_jac", [w], [ca.jacobian(r, w), ca.jacobian(g_cont, w), r, g_cont])
        Jr, Jg, rv, gv = jf(wv)
        rv = np.asarray(rv).ravel() * sig_r
        Xo = wv[nf:nf + 3 * K].reshape(K, 3).T * scale[:, None]
        residuals, starts, pos = [], [], 0
        for lg, f0 in zip(logs, first):
            N = len(lg.t)
            residuals.append(rv[pos:pos + N])
            starts.append(Xo[:, f0].copy())
            pos += N
        popt = {**p0, **{name: p0[name] * math.exp(theta[i]) for i, name in enumerate(free)}, **fixed}
        # Derivatives with respect to θ = log(p/p0) and to the physical node states.
        jac = {"Jr": Jr.sparse() if hasattr(Jr, "sparse") else Jr, "Jg": Jg, "nf": nf, "K": K, "first": first,
               "sig_r": sig_r, "node_scale": scale, "gscale": np.asarray(gscale).ravel(),
               "n_eps": n_eps, "s_u": torque_noise, "eps": np.asarray(wv[nf + 3 * K:], float), "w": np.asarray(wv),
               "g": np.asarray(gv).ravel(), "stages": history, "W": W}
        return FitResult(params=popt, free=free, status=status, continuity=continuity, iterations=0, success=True,
                         wall_s=0.0, residuals=residuals, x0=starts, jac=jac)

    ok = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    # The homotopy raises the continuity weight while Ipopt still converges; the estimate is the
    # last converged stage (its weight is reported), then, if ``exact``, the constrained solve.
    status, final_W = (None, None) if optimise else ("evaluated", math.inf)
    w_last = None           # the last iterate of a first penalised stage that ran but did not converge
    for weight in homotopy if optimise else ():
        wtry, st = solve(True, weight, wk, max_iter, damping)
        if st["return_status"] not in ok:
            if status is None:
                status = st["return_status"]
            if final_W is None and st["iter_count"] > 0 and np.all(np.isfinite(wtry)):
                w_last = wtry
            break
        wk, status, final_W = wtry, st["return_status"], weight
    # A warm start without a homotopy goes straight to the exact stage.
    warm_exact = optimise and warm is not None and not homotopy
    attempts = EXACT_ATTEMPTS if exact_attempts is None else exact_attempts
    ctx = dict(M=M, K=K, n=n, nf=nf, Xphys=Xphys, P=P, w=w, U=U, Tsrow=Tsrow, p0=p0, free=free, first=first,
               torque_noise=torque_noise,
               fixed=fixed, h_max=h_max, max_iter=max_iter, tol=tol, threads=threads, progress=progress)

    def exact_stage(tries):
        nonlocal wk, status, final_W
        for cap, extra in tries if final_W != math.inf else ():     # none once one converged
            wtry, st = solve(False, 0.0, wk, min(max_iter, cap), FINAL_DAMPING, extra)
            if st["return_status"] in ok:
                wk, status, final_W = wtry, st["return_status"], math.inf
                return
            status = status or st["return_status"]

    can_exact = exact and optimise and (final_W is not None or warm_exact)
    # Where the model already chatters at the exact stage's start, the first attempt on the whole
    # logs gets CHATTER_FIRST_CAP iterations, then the chatter-cut fit goes before the other
    # attempts, which run only if it fails: on the applied-noise logs the attempts on the
    # whole logs failed (61 of the 106 s of seed 0); on `frictionlab experiment`'s logs, which
    # chatter too, the first one converges in 8-17 iterations (docs/calibrate.md, "Fit time").
    cut_first = can_exact and cut_chatter and one_step and bool(_chatter_windows(logs, wk, ctx)[0])
    if can_exact:
        exact_stage([(min(cap, CHATTER_FIRST_CAP), x) for cap, x in attempts[:1]] if cut_first else attempts)
    # the point to linearise at where no exact attempt converged: the penalised result, or the warm start
    w_lin = (wk if final_W is not None and not math.isinf(final_W) else None if final_W is not None
             else wk if warm_exact else w_last)
    stepped = at_lin = None
    if one_step and exact and optimise and w_lin is not None:
        # The exact problem's Gauss-Newton step from w_lin, whole (parameters and nodes), in the
        # bounds: the uncertainty's KKT normal matrix (with its ridge) and the gradient there, at
        # the point whose Jacobians are also the result's. Undamped: with the stages'
        # Levenberg-Marquardt factor (DAMPING) the errors-in-variables step's σ0 was −9.8 % off
        # instead of −0.9 % (measured seed 0); on the applied model the two agree to 0.03 %.
        from .uncertainty import gauss_newton_rhs, normal_matrix, solver      # uncertainty imports this module

        at_lin = result_at(w_lin, w_lin, math.inf, "one-step")
        d = solver(normal_matrix(at_lin))(gauss_newton_rhs(at_lin)[:, None])[:w.shape[0], 0]
        stepped = np.clip(w_lin + d, lbx, ubx)
        move = float(np.max(np.abs(stepped[:nf] - w_lin[:nf]), initial=0.0))
        # the step ignores the inequality Fs >= Fc: a step across it is not physical
        fc, fs = (p0[k] * math.exp(stepped[free.index(k)]) if k in free else p0[k] for k in ("Fc", "Fs"))
        trusted = move <= math.log(ONE_STEP_MAX_FACTOR) and fs >= fc
        history.append({"W": None, "status": "one-step" if trusted else "one-step rejected", "iterations": 0,
                        "max_factor": math.exp(move)} | ({} if fs >= fc else {"Fs_below_Fc": True}))
        stepped = stepped if trusted else None
    if cut_chatter and stepped is not None:
        # the one-step parameters with the penalised nodes: the chatter is read at those parameters
        # (at the penalised ones the windows differ, and the attempt failed on applied seed 1)
        cut = _exact_without_chatter(logs, p0, np.r_[stepped[:nf], w_lin[nf:]], ctx)
        if isinstance(cut, dict):           # tried and failed: a stage of the record, as the others
            history.append(cut)
        elif cut is not None:
            cut.jac["stages"] = history + cut.jac["stages"]
            cut.iterations = sum(h["iterations"] for h in cut.jac["stages"])
            cut.wall_s = time.perf_counter() - t_wall
            return cut
    if cut_first:
        exact_stage(attempts[1:])
        if final_W == math.inf:             # the whole logs' exact fit after all: not the one-step
            stepped = at_lin = None
    sol_w = wk
    iters = sum(h["iterations"] for h in history)
    if final_W is None and stepped is None:
        raise FitError(f"output-error fit did not converge: Ipopt status {status} after {iters} iterations "
                       f"({len(logs)} log(s), {n_res} samples, free {list(free)}; stages {history}); "
                       + ("failed in the exact-continuity stage from the warm start " if warm_exact else
                          f"failed in the penalised-continuity stage (weight "
                          f"{next((h['W'] for h in reversed(history) if h['W'] is not None), None)}) ")
                       + f"from the start {_fmt_params(p0)}; {FIT_HELP}",
                       status=status, iterations=iters, w_last=w_last)
    if stepped is not None:
        res = at_lin
        res.params = {**p0, **{name: p0[name] * math.exp(stepped[i]) for i, name in enumerate(free)}, **fixed}
    elif at_lin is not None:        # the step was rejected: the penalised result, where it was linearised
        res = at_lin
        res.continuity, res.jac["W"] = "penalised", final_W
    else:
        res = result_at(sol_w, sol_w, final_W, "exact" if math.isinf(final_W) else "penalised")
    res.status, res.iterations, res.wall_s = status, iters, time.perf_counter() - t_wall
    return res


def _chatter_windows(logs, wk, ctx: dict) -> tuple[list[dict], list[list]]:
    """The chattering runs (``chatter_runs``) of the model at decision vector ``wk`` (its parameters
    and nodes, the logged torques): the windows, named, and per log its runs of intervals. The
    states function is built once per fit (``ctx``)."""
    M, K, Xphys, P = ctx["M"], ctx["K"], ctx["Xphys"], ctx["P"]
    if "states_fn" not in ctx:
        Fx = interval_function(M, ctx["n"], states=True).map(K)
        ctx["states_fn"] = ca.Function("ident_states", [ctx["w"]], [Fx(Xphys, ca.repmat(P, 1, K), ca.DM(ctx["U"]),
                                                                       ca.DM(ctx["Tsrow"]))[2]])
    xs = np.asarray(ctx["states_fn"](wk))
    p_w = {k: ctx["p0"][k] * math.exp(wk[ctx["free"].index(k)]) if k in ctx["free"] else ctx["p0"][k]
           for k in PARAM_NAMES}
    excluded, runs_of = [], []
    for lg, f0 in zip(logs, ctx["first"]):
        N = len(lg.t)
        runs = chatter_runs(xs[:, f0 * M:f0 * M + N], p_w, M)
        excluded += [{"log": lg.name, "t0": float(lg.t[a * M]), "t1": float(lg.t[min(N, b * M) - 1]),
                      "crossings": c} for a, b, c in runs]
        runs_of.append(runs)
    return excluded, runs_of


def _exact_without_chatter(logs, p0, wk, ctx: dict) -> FitResult | dict | None:
    """The fit from ``wk`` (the one-step parameters, the penalised nodes) on ``logs`` with their
    chattering runs at ``wk`` left out (each log cut at interval boundaries into segments, each
    segment its own log with its own initial state, its nodes from ``wk``): the penalised stage,
    then the exact attempts. None if nothing chatters; where it does not converge, its stage
    record (status, iterations)."""
    M, K, nf = ctx["M"], ctx["K"], ctx["nf"]
    excluded, runs_of = _chatter_windows(logs, wk, ctx)
    nodes = wk[nf:nf + 3 * K].reshape(K, 3)
    segs, keep = [], []
    for lg, f0, runs in zip(logs, ctx["first"], runs_of):
        N = len(lg.t)
        Kl = -(-N // M)
        bounds = [0, *[k for a, b, _ in runs for k in (a, b)], Kl]
        for a, b in zip(bounds[::2], bounds[1::2]):
            if b > a and min(N, b * M) - a * M >= MIN_ROWS:
                sl = slice(a * M, min(N, b * M))
                segs.append(Log(t=lg.t[sl], y=lg.y[sl], u=lg.u[sl], kind=lg.kind, meta=lg.meta,
                                name=f"{lg.name} [{lg.t[sl][0]:.3f}, {lg.t[sl][-1]:.3f}] s" if runs else lg.name))
                keep.extend(range(f0 + a, f0 + b))
    if not excluded:
        return None
    warm = np.r_[wk[:nf], nodes[keep].ravel()]
    # The penalised stage first: the penalised nodes do not fit the one-step parameters. With the
    # exact stage straight from them, 6 of the 30 applied-noise data sets ended exact;
    # with the penalised stage first (~20 iterations), 30 (docs/calibrate.md, "The chatter-cut fit").
    try:
        res = fit(segs, p0, fixed=ctx["fixed"], interval=M, h_max=ctx["h_max"], max_iter=ctx["max_iter"],
                  tol=ctx["tol"], threads=ctx["threads"], progress=ctx["progress"], homotopy=HOMOTOPY, warm=warm,
                  cut_chatter=False, one_step=False, torque_noise=ctx["torque_noise"])
    except FitError as exc:
        return {"W": None, "status": exc.status, "iterations": exc.iterations, "excluded": len(excluded)}
    if res.continuity != "exact":           # its penalised stage converged, no exact attempt did
        return {"W": None, "status": res.jac["stages"][-1]["status"], "iterations": res.iterations,
                "excluded": len(excluded)}
    res.jac["excluded"], res.jac["logs"] = excluded, segs
    return res


def simulate_log(log: Log, params: dict, *, interval: int = INTERVAL, h_max: float = H_FIT) -> np.ndarray:
    """Free-run simulation of ``log``'s torque through the model with ``params`` from the state
    the data give at the first sample (y, its Savitzky-Golay velocity, the bristle state along it);
    returns the predicted position at every sample [rad]. Nothing is fitted: a validation."""
    M = int(interval)
    x0 = state_guess(log, params)[:, 0]
    n = substeps(log.Ts, h_max, params, float(np.max(np.abs(np.diff(log.y)))) / log.Ts)
    K = -(-len(log.t) // M)
    U = np.zeros((1, M * K))
    U[0, :len(log.t)] = log.u
    F = interval_function(M, n).mapaccum("ident_sim", K)
    P = np.array([params[k] for k in PARAM_NAMES])
    _, Y = F(x0, np.tile(P, (K, 1)).T, U, np.full((1, K), log.Ts))
    y = np.asarray(Y).ravel()[:len(log.t)]
    if not np.all(np.isfinite(y)):
        k = int(np.argmax(~np.isfinite(y)))
        raise FitError(f"{log.name}: the identified model diverged near t = {log.t[k]:.6g} s in the validation "
                       f"simulation", status="simulation", iterations=0)
    return y
