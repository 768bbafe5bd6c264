"""Benchmark of `frictionlab tune`: the cost of one gradient relative to one forward run (adjoint
and forward sensitivities, 5 and 7 gains), how smooth J is along one gain, and the wall time
and iterations of a nominal and a robust tune. Everything is measured side by side in one run.

    python scripts/bench_tune.py                      # paper preset, npd_nl_rej, 20 s
    python scripts/bench_tune.py --robust 16 --fig docs/img
    python scripts/bench_tune.py --peers                          # tune vs DE, Nelder-Mead, a bandwidth grid
    python scripts/bench_tune.py --peers --scenario paper_drive --workers 2   # the same on the drive case
"""

import argparse
import json
import math
import time

import casadi as ca
import numpy as np

from frictionlab import scenario
from frictionlab.tuning import report_section, tune
from frictionlab.tuning.objective import Problem, built

FIVE = "observers.nonlinear.l1,observers.nonlinear.l2,observers.nonlinear.l3,controllers.npd.kp,controllers.npd.kd"
SEVEN = FIVE + ",observers.nonlinear.eps,controllers.npd.eps"


def _best_of(f, repeat):
    """Best-of-`repeat` CPU time [s] of f() (process time: the machine is shared, wall time is not
    the cost) and its result."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.process_time()
        out = f()
        best = min(best, time.process_time() - t0)
    return best, out


def _through_loop_function(text, case, params):
    """The tuner's first objective, J through ``loop_function``'s composed Function (the
    before of the gradient-cost comparison): (J, dJ/dθ) of draw 0."""
    from dataclasses import replace

    from frictionlab.integrate import Horizon
    from frictionlab.loop.parametric import loop_function, param_vector, structure_of
    from frictionlab.tuning import space as sp
    from frictionlab.tuning.objective import MAX_STEPS, _slots

    sc, cs, space, _, _ = built(Problem(text, case, params))
    T = sc.horizon.t_end
    tol = replace(sc.tolerances, max_num_steps=max(sc.tolerances.max_num_steps, MAX_STEPS))
    structure = structure_of(cs, sc.reference, Horizon(t_end=T, dt_out=T), tol, sc.actuator, outputs=False)
    loop = loop_function(structure)
    theta = ca.MX.sym("theta", len(space.names))
    po, pc = sp.loop_gains(space, cs, theta)
    entries = [ca.MX(v) for v in param_vector(sc.plant, cs, sc.actuator)]
    slots_o, slots_c = _slots(structure)   # where the observer's and controller's gains sit in p
    for i, j in enumerate(slots_o):
        entries[j] = po[i]
    for i, j in enumerate(slots_c):
        entries[j] = pc[i]
    J = loop(x0=ca.DM.zeros(structure.nx), p=ca.vertcat(*entries))["ise"] / T
    return ca.Function("JG_old", [theta], [J, ca.gradient(J, theta)])


def costs(text, case, params, repeat):
    """Best-of-`repeat` CPU times [s] of J, of J + adjoint gradient before (through
    loop_function) and now, of the gradient alone (what the optimiser pays: it has J), and of
    J + the forward-sensitivity Jacobian; all side by side in one run."""
    b = built(Problem(text, case, params))
    _, _, space, fs, fgs = b
    th0 = space.theta0
    old = _through_loop_function(text, case, params)
    # Forward sensitivities, all directions in one CVODES run (the function's forward mode; a
    # ca.jacobian would let CasADi pick the adjoint for a scalar output).
    fwd = fs[0].forward(th0.size)
    t_f, J0 = _best_of(lambda: fs[0](th0), repeat)
    t_o, (_, go) = _best_of(lambda: old(th0), repeat)
    t_a, (_, ga) = _best_of(lambda: fgs[0](th0), repeat)
    t_g, gg = _best_of(lambda: b.gs[0](th0), repeat)
    t_s, (_, gs) = _best_of(lambda: (fs[0](th0), fwd(th0, J0, ca.DM.eye(th0.size))), repeat)
    ga = np.asarray(ga).ravel()
    scale = np.max(np.abs(ga))
    diff = float(np.max(np.abs(ga - np.asarray(gs).ravel())) / scale)
    same = float(max(np.max(np.abs(ga - np.asarray(go).ravel())), np.max(np.abs(ga - np.asarray(gg).ravel()))) / scale)
    return {"gains": th0.size, "forward_s": t_f, "adjoint_before_s": t_o, "adjoint_s": t_a, "gradient_only_s": t_g,
            "fsens_s": t_s, "adjoint_before_ratio": t_o / t_f, "adjoint_ratio": t_a / t_f,
            "gradient_only_ratio": t_g / t_f, "fsens_ratio": t_s / t_f, "fsens_vs_adjoint_rel": diff,
            "before_vs_now_rel": same}


def robust_cost(text, case, n_draws, workers=2):
    """One n-draw gradient (and value) serially and on `workers` processes, side by side: CPU of
    the serial run per draw-gradient, the wall times and the parallel efficiency
    wall_serial / (workers · wall_parallel). Each evaluator is warmed up once (the workers build
    their CasADi functions on the first call)."""
    from frictionlab.tuning.draws import plant_draws
    from frictionlab.tuning.objective import Evaluator

    sc = scenario.parse(text)
    problem = Problem(text, case, None, False, tuple(plant_draws(sc.plant, n_draws, 0)))
    th0 = built(problem)[2].theta0
    out = {"draws": n_draws, "workers": workers}
    for label, w in (("serial", 1), ("parallel", workers)):
        with Evaluator(problem, workers=w) as ev:
            ev.gradient(th0 + 1e-3)                      # warm-up (builds the functions)
            c0, t0 = time.process_time(), time.perf_counter()
            ev.value(th0)
            c1, t1 = time.process_time(), time.perf_counter()
            ev.gradient(th0)
            c2, t2 = time.process_time(), time.perf_counter()
        out[f"{label}_value_wall_s"], out[f"{label}_gradient_wall_s"] = t1 - t0, t2 - t1
        if w == 1:
            out["cpu_per_draw_value_s"], out["cpu_per_draw_gradient_s"] = (c1 - c0) / n_draws, (c2 - c1) / n_draws
    out["parallel_efficiency_gradient"] = out["serial_gradient_wall_s"] / (workers * out["parallel_gradient_wall_s"])
    out["parallel_efficiency_value"] = out["serial_value_wall_s"] / (workers * out["parallel_value_wall_s"])
    return out


def scan(text, case, *, path="observers.nonlinear.l1", half_width=0.01, points=41):
    """J and the adjoint dJ/dθ along θ = log(gain) ± half_width; compares each interval's
    secant slope with the mean of the adjoint slopes at its ends."""
    _, _, space, _, fgs = built(Problem(text, case, path))
    d = np.linspace(-half_width, half_width, points)
    J, G = zip(*[(float(a), float(b)) for a, b in (fgs[0](space.theta0 + di) for di in d)])
    J, G = np.array(J), np.array(G)
    secant = np.diff(J) / np.diff(d)
    mid = 0.5 * (G[1:] + G[:-1])
    rel = np.abs(secant - mid) / np.maximum(np.abs(mid), 1e-3 * np.max(np.abs(G)))
    return {"path": path, "delta": d.tolist(), "J": J.tolist(), "grad": G.tolist(), "secant": secant.tolist(),
            "smooth_fraction": float(np.mean(rel < 0.1)), "max_jump_rel": float(np.max(np.abs(np.diff(J))) / np.mean(J)),
            "J_spread_rel": float((J.max() - J.min()) / np.mean(J))}


def plot_scan(s, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = 100 * np.array(s["delta"])
    fig, axes = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True, constrained_layout=True)
    axes[0].plot(d, 1e3 * np.sqrt(s["J"]), "o-", ms=3)
    axes[0].set_ylabel("RMS [mrad]")
    axes[0].set_title(f"J along {s['path']} (log step {100 * (s['delta'][1] - s['delta'][0]):.3g} %)")
    axes[1].plot(d, s["grad"], "o", ms=3, label="adjoint dJ/dθ")
    axes[1].plot(0.5 * (d[1:] + d[:-1]), s["secant"], "x", ms=4, label="secant of neighbours")
    axes[1].set_yscale("symlog", linthresh=1e-5)
    axes[1].set_xlabel(f"change of {s['path'].rsplit('.', 1)[1]} [%]")
    axes[1].set_ylabel("dJ/dθ [rad²]")
    axes[1].legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--case", default="npd_nl_rej")
    ap.add_argument("--t-end", type=float, help="shorten the horizon [s] (default: the scenario's)")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many calls per timing")
    ap.add_argument("--scan-points", type=int, default=41)
    ap.add_argument("--starts", type=int, help="Ipopt starts (default: tune's for the method)")
    ap.add_argument("--max-iter", type=int, default=15)
    ap.add_argument("--robust", type=int, default=0, help="also run a robust tune over this many draws")
    ap.add_argument("--parts", default=None,
                    help="comma-separated subset of costs,robustcost,scan,tune,compare (robustcost: one "
                         "--robust-draws gradient serially and on 2 processes; compare: the paper's gains, the "
                         "tuned scenarios of --out and the best bandwidth, nominal and over 16 held-out draws; "
                         "peers: see --peers); default costs,scan,tune, or peers with --peers")
    ap.add_argument("--peers", action="store_true",
                    help="tune (auto) against scipy's differential evolution, Nelder-Mead with restarts and a grid "
                         "over Gao's bandwidths, at equal wall budget on the tuner's objective and constraints")
    ap.add_argument("--budget", type=float, help="--peers: each peer's wall budget [s] (default: tune's optimiser wall)")
    ap.add_argument("--workers", type=int, default=1, help="--peers: worker processes (tune's and the peers' batches)")
    ap.add_argument("--max-evals", type=int, help="--peers: tune's derivative-free budget (default: tune's)")
    ap.add_argument("--seed", type=int, default=0, help="--peers: the optimisers' seed")
    ap.add_argument("--robust-draws", type=int, default=16, help="draws of the robustcost part (default 16)")
    ap.add_argument("--fig", help="folder for the scan figure (tune_scan.png)")
    ap.add_argument("--json", help="write all numbers to this JSON file")
    ap.add_argument("--out", help="folder for the tuned scenarios (tuned_nominal.toml, tuned_robust.toml)")
    a = ap.parse_args(argv)
    sc = scenario.load(a.scenario)
    text = sc.source if a.t_end is None else sc.source.replace(f"t_end = {sc.horizon.t_end}", f"t_end = {a.t_end}")
    sc = scenario.parse(text)
    out = {"t_end_s": sc.horizon.t_end}
    parts = set((a.parts or ("peers" if a.peers else "costs,scan,tune")).split(",")) | ({"peers"} if a.peers else set())
    if not parts <= {"costs", "robustcost", "scan", "tune", "compare", "peers"}:
        ap.error(f"--parts {a.parts!r}: allowed costs, robustcost, scan, tune, compare, peers")
    print(f"{a.case}, {sc.horizon.t_end:g} s horizon")
    if "costs" in parts:
        _costs(a, text, out)
    if "robustcost" in parts:
        r = out["robust_cost"] = robust_cost(text, a.case, a.robust_draws)
        print(f"{r['draws']} draws: CPU per draw {r['cpu_per_draw_value_s']:.3f} s (value), "
              f"{r['cpu_per_draw_gradient_s']:.3f} s (gradient); wall serial / {r['workers']} processes: value "
              f"{r['serial_value_wall_s']:.2f} / {r['parallel_value_wall_s']:.2f} s, gradient "
              f"{r['serial_gradient_wall_s']:.2f} / {r['parallel_gradient_wall_s']:.2f} s; parallel efficiency "
              f"{r['parallel_efficiency_value']:.2f} (value), {r['parallel_efficiency_gradient']:.2f} (gradient)")
    if "scan" in parts:
        _scan(a, text, out)
    if "tune" in parts:
        _tunes(a, sc, out)
    if "compare" in parts:
        _compare(a, sc, out)
    if "peers" in parts:
        peers(a, sc, out)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1, default=str)
    return 0


def _costs(a, text, out):
    print("CPU seconds, best of --repeat; ratios to one forward run. before: J + adjoint gradient through "
          "loop_function; now: J + gradient on the integrator; grad: the gradient alone (the optimiser's cost)")
    print(f"{'gains':>6}{'forward':>9}{'before':>8}{'ratio':>7}{'now':>8}{'ratio':>7}{'grad':>8}{'ratio':>7}"
          f"{'fsens':>8}{'ratio':>7}{'fsens vs adj':>13}{'before vs now':>14}")
    out["costs"] = []
    for params in (FIVE, SEVEN):
        c = costs(text, a.case, params, a.repeat)
        out["costs"].append(c)
        print(f"{c['gains']:>6}{c['forward_s']:>9.3f}{c['adjoint_before_s']:>8.3f}{c['adjoint_before_ratio']:>7.2f}"
              f"{c['adjoint_s']:>8.3f}{c['adjoint_ratio']:>7.2f}{c['gradient_only_s']:>8.3f}{c['gradient_only_ratio']:>7.2f}"
              f"{c['fsens_s']:>8.3f}{c['fsens_ratio']:>7.2f}{c['fsens_vs_adjoint_rel']:>13.2e}{c['before_vs_now_rel']:>14.1e}")


def _scan(a, text, out):
    s = scan(text, a.case, points=a.scan_points)
    out["scan"] = s
    print(f"scan of {s['path']} over ±1 % ({a.scan_points} points): J spread {100 * s['J_spread_rel']:.3g} %, "
          f"largest step {100 * s['max_jump_rel']:.3g} %, intervals where secant and adjoint agree to 10 %: "
          f"{100 * s['smooth_fraction']:.0f} %")
    if a.fig:
        plot_scan(s, f"{a.fig}/tune_scan.png")


def _tunes(a, sc, out):
    runs = [("nominal", None)] + ([("robust", a.robust)] if a.robust else [])
    print(f"{'tune':>8}{'draws':>7}{'wall s':>9}{'iterations':>12}{'rms before':>12}{'rms after':>12}{'obj after':>12}")
    for label, n in runs:
        r = tune(sc, a.case, robust=n, starts=a.starts, max_iter=a.max_iter)
        s = r.summary()
        if a.out:
            with open(f"{a.out}/tuned_{label}.toml", "w") as fh:
                fh.write(r.toml)
        out[label] = {k: s[k] for k in ("wall_s", "iterations", "rms_before_rad", "rms_after_rad",
                                        "objective_rms_before_rad", "objective_rms_after_rad", "costs", "starts",
                                        "validation", "params", "gradient_check")}
        print(f"{label:>8}{n or 1:>7}{s['wall_s']:>9.1f}{s['iterations']:>12}{s['rms_before_rad']:>12.4g}"
              f"{s['rms_after_rad']:>12.4g}{s['objective_rms_after_rad']:>12.4g}")


def _compare(a, sc, out):
    import os

    tuned = {}
    for label in ("nominal", "robust"):
        path = f"{a.out}/tuned_{label}.toml" if a.out else None
        if path and os.path.exists(path):
            tuned[f"{label}-tuned"] = scenario.load(path).case(a.case)
    md, (fig, _), rows = report_section(sc, a.case, tuned)
    print(md)
    out["compare"] = [{k: v for k, v in r.items() if k != "case"} for r in rows]
    if a.fig:
        fig.savefig(f"{a.fig}/tune_compare.png", dpi=120)


# --peers: tune (auto) against derivative-free peers on the tuner's own objective ------------------


class Spent(Exception):
    """The wall budget of a peer is used up (raised before a batch would start)."""


def _timed_population(base):
    """A ``search.Population`` subclass whose points carry the time they were scored (from
    ``clock0``) and which refuses a batch once ``deadline`` has passed: the peers' budget."""

    class Timed(base):
        clock0 = None
        deadline = None
        instances = []

        def __init__(self, *args, **kw):
            super().__init__(*args, **kw)
            type(self).instances.append(self)

        def __call__(self, X):
            now = time.perf_counter()
            if self.clock0 is None:
                type(self).clock0 = now
            if self.deadline is not None and now - self.clock0 >= self.deadline:
                raise Spent
            F = super().__call__(X)
            t = time.perf_counter() - self.clock0
            for p in self.points[len(self.points) - len(F):]:
                p.t = t
            return F

    return Timed


class _Objective:
    """The tuner's objective for one scenario and case, as the tuner builds it: the sampled
    objective (``noisy``, K seeds, the torque-rate limit at 2x the start's) with [sampling], the
    continuous one (CVODES J) without; the stability constraints of ``optimise.constraint_function``
    at the tuner's Ts; scored by ``search.Population`` (penalties, best feasible point). ``bandwidth``:
    the same objective over Gao's (ω_o, ω_c)."""

    def __init__(self, sc, case_name, *, workers, noise_seeds=None):
        from frictionlab.tuning import constraints as cons, noisy, search
        from frictionlab.tuning.optimise import constraint_function

        self.sc, self.case_name, self.sampled = sc, case_name, sc.sampling is not None
        self.Ts = sc.sampling.Ts if self.sampled else cons.VALIDATION_TS
        self.K = noise_seeds or noisy.DEFAULT_NOISE_SEEDS
        self.workers = workers
        self.problems, self.spaces, self.g = {}, {}, {}
        for bw in (False, True):
            if self.sampled:
                p = noisy.SampledProblem(sc.source, case_name, None, bw, (), noisy.tuning_seeds(sc, self.K))
                prep = noisy.prepared(p)
                case, space = prep.case, prep.space
            else:
                p = Problem(sc.source, case_name, None, bw)
                _, case, space, _, _ = built(p)
            self.problems[bw], self.spaces[bw], self.case = p, space, case
            self.g[bw] = constraint_function(space, case, self.Ts)
        p0 = self.problems[False]
        own = (noisy.evaluate_case(p0, self.case) if self.sampled
               else search.continuous_batch((p0, [self.spaces[False].theta0]))[0])
        self.J_start = own["J"]
        self.rate_limit = 2.0 * own["rate_rms_Nm_per_s"] if self.sampled else None
        self.executors = {bw: search.executor(self.problems[bw], workers, None) for bw in (False, True)}
        for bw in (False, True):   # warm the workers (each builds its CasADi functions once)
            list(self.executors[bw].run([(self.problems[bw], [self.spaces[bw].theta0])] * max(1, workers)))

    def population(self, bandwidth=False, deadline=None):
        from frictionlab.tuning import search

        Timed = _timed_population(search.Population)
        Timed.deadline = deadline
        return Timed(self.problems[bandwidth], self.g[bandwidth], self.J_start, self.rate_limit,
                     self.executors[bandwidth], max(1, self.workers))

    def start(self, pop, bandwidth=False):
        """The tuner's own start (``search.feasible_start``: nearest point inside the constraints)."""
        from frictionlab.tuning.search import feasible_start

        s = self.spaces[bandwidth]
        lo, hi = np.array(s.lower), np.array(s.upper)
        return feasible_start(self.g[bandwidth], np.clip(s.theta0, lo, hi), lo, hi), lo, hi

    def close(self):
        for ex in self.executors.values():
            ex.close()


def peer_de(obj, budget, seed):
    """scipy's differential evolution as a user would call it: popsize 4, Latin hypercube over the
    tuner's box, deferred updating (a generation per batch), no polishing, until the budget."""
    from scipy.optimize import differential_evolution

    pop = obj.population(deadline=budget)
    _, lo, hi = obj.start(pop)
    try:
        differential_evolution(lambda X: np.array(pop(np.atleast_2d(X.T))), list(zip(lo, hi)), popsize=4,
                               maxiter=100000, polish=False, updating="deferred", vectorized=True, seed=seed,
                               tol=0.0)
    except Spent:
        pass
    return pop


def peer_nelder_mead(obj, budget, seed):
    """Nelder-Mead (scipy, bounded) from the tuner's start; on convergence it restarts from the best
    point with a fresh simplex (steps ±SIGMA0/2 in θ, random signs), until the budget
    (``search.nelder_mead`` with no evaluation cap)."""
    from frictionlab.tuning.search import nelder_mead

    pop = obj.population(deadline=budget)
    x, lo, hi = obj.start(pop)
    try:
        nelder_mead(pop, x, lo, hi, budget=10**9, seed=seed)
    except Spent:
        pass
    return pop


def peer_grid(obj, budget, seed):
    """A 2-D grid over Gao's (ω_o, ω_c) in the bandwidth box (``--bandwidth``'s space: the start
    ω's ×/÷ 100), refined anytime: 3x3, 5x5, 9x9, ... nested grids in log ω, each adding only its
    new points, until the budget; the rule's own candidates (``space.bandwidth_candidates``) first."""
    from frictionlab.tuning.grid import nested_grid
    from frictionlab.tuning.space import bandwidth_candidates

    pop = obj.population(bandwidth=True, deadline=budget)
    s = obj.spaces[True]
    lo, hi = np.array(s.lower), np.array(s.upper)
    step = 4 * max(1, obj.workers)      # small batches: stop near the budget
    try:
        pop([np.clip(np.log(w), lo, hi) for w in bandwidth_candidates(obj.case)])
        for level in nested_grid(lo, hi):
            for k in range(0, len(level), step):
                pop(level[k:k + step])
    except Spent:
        pass
    return pop


def _tune_traced(sc, case, *, workers, starts, max_iter, max_evals, seed):
    """``tune`` (method auto) with every objective evaluation time-stamped from the call: the
    gradient path's ``Evaluator`` values (feasibility judged afterwards) or the derivative-free
    path's population points."""
    import importlib

    from frictionlab.tuning import search
    from frictionlab.tuning.objective import Evaluator

    tune_mod = importlib.import_module("frictionlab.tuning.tune")   # the package's `tune` is the function

    trace, t0 = [], [None]

    class TracedEvaluator(Evaluator):
        def value(self, theta):
            n = len(self.history)
            J = super().value(theta)
            if len(self.history) > n:
                trace.append((time.perf_counter() - t0[0], np.array(theta, float), J, None))
            return J

    Timed = _timed_population(search.Population)
    saved = tune_mod.Evaluator, search.Population
    tune_mod.Evaluator, search.Population = TracedEvaluator, Timed
    try:
        t0[0] = time.perf_counter()
        Timed.clock0 = t0[0]
        r = tune(sc, case, workers=workers, starts=starts, max_iter=max_iter,
                 max_evals=max_evals if sc.sampling is not None else None, seed=seed)
    finally:
        tune_mod.Evaluator, search.Population = saved
    return r, trace, Timed


def _best_so_far(events):
    """[(t, best feasible J so far)] of (t, J, feasible) events in time order."""
    best, out = np.inf, []
    for t, J, ok in events:
        if ok and J < best:
            best = J
            out.append((t, best))
    return out


def _history(points):
    """[(t, best feasible J so far)] of a population's points."""
    return _best_so_far((p.t, p.result["J"], p.feasible) for p in points)


def _first_below(hist, J):
    return next((t for t, b in hist if b <= J), math.nan)


def peers(a, sc, out):
    """tune (auto) and three peers at equal wall budget on the tuner's objective: best objective,
    wall, evaluations, the RMS torque rate of the result (the run `frictionlab simulate` makes),
    the time each reached the paper-gains/10 point (RMS/10, i.e. J/100) and each one's best at
    tune's own wall."""
    from frictionlab.tuning import space as sp
    from frictionlab.tuning.tune import cli_result

    obj = _Objective(sc, a.case, workers=a.workers)
    rows = []
    try:
        # tune first, so its build of the CasADi functions is its own cost (the peers' are warmed).
        r, trace, Timed = _tune_traced(sc, a.case, workers=a.workers, starts=a.starts,
                                       max_iter=a.max_iter, max_evals=a.max_evals, seed=a.seed)
        # Every point tune scored, time-stamped from the call: its populations' (the derivative-free
        # path, grid+gradient's global phase) and its Evaluator's (Ipopt), feasibility judged here.
        events = [(p.t, p.result["J"], p.feasible) for pop in Timed.instances for p in pop.points]
        g = obj.g[False]
        s = obj.spaces[False]
        lo, hi = np.array(s.lower) - 1e-12, np.array(s.upper) + 1e-12
        events += [(t, J, bool(np.isfinite(J) and np.all(th >= lo) and np.all(th <= hi)
                               and np.all(np.asarray(g(th)).ravel() >= -1e-6))) for t, th, J, _ in trace]
        hist = _best_so_far(sorted(events, key=lambda e: e[0]))
        budget = a.budget or r.costs.get("optimiser_wall_s", r.wall_s)
        rows.append({"method": f"tune ({r.method})", "objective_rms_rad": math.sqrt(r.objective_after),
                     "wall_s": r.costs.get("optimiser_wall_s", r.wall_s), "tune_wall_s": r.wall_s, "evaluations": r.evaluations,
                     "torque_rate_Nm_per_s": r.torque_rate_after, "history": hist})
        for name, fn in (("differential evolution", peer_de), ("Nelder-Mead, restarts", peer_nelder_mead),
                         ("bandwidth grid (w_o, w_c)", peer_grid)):
            t0 = time.perf_counter()
            pop = fn(obj, budget, a.seed)
            wall = time.perf_counter() - t0
            top = pop.best()
            space = obj.spaces[fn is peer_grid]
            rate = (cli_result(sc, sp.apply(obj.case, space, top.theta)).metrics["rms_torque_rate_Nm_per_s"]
                    if top is not None else math.nan)
            rows.append({"method": name, "objective_rms_rad": math.sqrt(top.result["J"]) if top else math.nan,
                         "wall_s": wall, "evaluations": len(pop.points), "torque_rate_Nm_per_s": rate,
                         "history": _history(pop.points),
                         "params": dict(zip(space.names, map(float, np.exp(top.theta)))) if top else {}})
    finally:
        obj.close()
    target = obj.J_start / 100.0    # RMS at the paper's gains / 10
    for row in rows:
        row["time_to_rms_over_10_s"] = _first_below(row["history"], target)
    tune_wall = rows[0]["wall_s"]
    out["peers"] = {"case": a.case, "objective": "sampled" if obj.sampled else "continuous",
                    "start_objective_rms_rad": math.sqrt(obj.J_start), "budget_s": budget,
                    "workers": a.workers, "rate_limit_Nm_per_s": obj.rate_limit,
                    "rows": [{k: v for k, v in row.items() if k != "history"} | {"history": [list(h) for h in row["history"]]}
                             for row in rows]}
    print(f"peers on the {'sampled' if obj.sampled else 'continuous'} objective of {a.case}: start rms "
          f"{1e3 * math.sqrt(obj.J_start):.4g} mrad, peers' budget {budget:.1f} s each, {a.workers} worker(s)"
          + (f", torque-rate limit {obj.rate_limit:.4g} N·m/s" if obj.rate_limit else "")
          + f"; tune's whole run (setup, gradient check, validation) {rows[0]['tune_wall_s']:.1f} s; wall: the "
          f"optimiser's; t(rms/10): first feasible point at 1/10 of the start's RMS, from the method's start")
    print(f"{'method':<28}{'best rms [mrad]':>16}{'wall [s]':>10}{'wall/tune':>10}"
          f"{'evals':>7}{'rate [N·m/s]':>14}{'t(rms/10) [s]':>15}")
    for row in rows:
        print(f"{row['method']:<28}{1e3 * row['objective_rms_rad']:>16.4g}"
              f"{row['wall_s']:>10.1f}{row['wall_s'] / tune_wall:>10.2f}{row['evaluations']:>7}"
              f"{row['torque_rate_Nm_per_s']:>14.4g}{row['time_to_rms_over_10_s']:>15.4g}")


if __name__ == "__main__":
    raise SystemExit(main())
