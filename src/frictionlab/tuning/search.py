"""Derivative-free tuning: CMA-ES (the ``cma`` package) or scipy's differential evolution over
θ = log(gains) inside ``space``'s box, a population at a time on the sweep engine's executors.

The objective a population sees is f(θ) = J(θ)/J_start, with the constraints as penalties:

* the stability margins of ``optimise.constraint_function`` (observer and controller, Euler at
  TS_MARGIN·Ts) are checked first, in this process; a point that violates them is not simulated
  and scores FAIL + its total violation, so such points rank below every working one and among
  themselves by how far out they are;
* a run that diverges or fails scores FAIL;
* the RMS torque-rate limit R enters as an exact (L1) penalty RATE_WEIGHT·max(0, rate/R − 1):
  the optimum on the limit is a minimum of the penalised f as long as RATE_WEIGHT exceeds the
  limit's multiplier (J falls by far less than 10 % of J_start per 1 % of extra rate).

Both optimisers rank or compare values only, so the scaling of f does not steer them. The result
is the best *feasible* point evaluated (every constraint met, finite J), not the optimiser's mean.
"""

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError, IntegrationError
from ..studies.sweep import executors
from . import noisy
from .objective import Problem, built, evaluate_draw

METHODS = ("auto", "gradient", "cmaes", "de")
DERIVATIVE_FREE = ("cmaes", "de")
#: ``auto`` on the continuous objective: the bandwidth grid (``tuning.grid``), then Ipopt from its best points.
HYBRID = "grid+gradient"
#: Penalised value of a point that cannot be scored (J/J_start of a working loop is O(1)).
FAIL = 1e3
RATE_WEIGHT = 10.0
#: Initial step in θ (CMA-ES's σ0; DE's initial population spread): e^0.7 ≈ a factor 2 per gain.
SIGMA0 = 0.7
#: --max-evals' default: the derivative-free budget in objective evaluations (docs/tune.md).
DEFAULT_EVALS = 240
#: DE's population: this many members per tuned gain (scipy's popsize).
DE_POPSIZE = 4
#: How far inside the (normalised) stability constraints ``feasible_start`` places the start.
INSIDE_MARGIN = 1e-2
#: ``failed`` of a point outside the stability constraints (scored, not simulated).
UNSTABLE = "violates the stability constraints"
#: Relative change of a violated constraint that counts as met (normalised g, as optimise.FEAS_TOL).
FEAS_TOL = 1e-6


def choose(method: str, *, sampled: bool, noise_weight: float, grid: bool = False) -> str:
    """The method that runs: ``auto`` is CMA-ES on the sampled, quantised, noisy objective and the
    adjoint gradient on the smooth continuous one (no [sampling], or the continuous objective with
    a --noise-weight term), after a global phase over Gao's bandwidths (``grid+gradient``,
    ``tuning.grid``) when ``grid``: the case's kinds admit the bandwidth rule and the gains, not
    the bandwidths themselves, are tuned (``tune.tune`` decides)."""
    if method not in METHODS:
        raise ConfigError(f"--method = {method!r} is invalid: must be one of {', '.join(METHODS)}")
    if method != "auto":
        return method
    if sampled and not noise_weight:
        return "cmaes"
    return HYBRID if grid and not noise_weight else "gradient"


def check_budget(n) -> int:
    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise ConfigError(f"--max-evals = {n!r} is invalid: must be an integer >= 2 (objective evaluations)")
    return n


def check_rate(r) -> float:
    if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r <= 0:
        raise ConfigError(f"--max-torque-rate = {r!r} is invalid: must be a finite number > 0 [N·m/s] "
                          f"(the tuned loop's RMS torque rate limit)")
    return float(r)


def continuous_batch(job) -> list[dict]:
    """Executor job: (tuning.objective.Problem, [θ, ...]) -> {"J", "failed"} per θ, the mean of
    the continuous J over the problem's draws (CVODES, no gradient)."""
    problem, thetas = job
    sc = built(problem)[0]
    out = []
    for th in thetas:
        try:
            J = float(np.mean([evaluate_draw(problem, k, th, False)[0] for k in range(len(problem.draws(sc)))]))
            out.append({"J": J, "failed": ""})
        except IntegrationError as exc:
            out.append({"J": math.nan, "failed": str(exc)})
    return out


def executor(problem, workers: int, scheduler: str | None):
    """Serial, a kept process pool, or a Dask cluster (as ``frictionlab sweep``) running
    ``noisy.evaluate_batch`` or ``continuous_batch`` for this problem."""
    fn = noisy.evaluate_batch if isinstance(problem, noisy.SampledProblem) else continuous_batch
    if scheduler:
        from ..extras import require

        require("dask", "--scheduler (a Dask cluster)")
        return executors.Dask(scheduler, fn=fn)
    return executors.Pool(workers, fn=fn, keep=True) if workers > 1 else executors.Serial(fn=fn)


@dataclass
class Point:
    theta: np.ndarray
    f: float                 # penalised, normalised value the optimiser saw
    result: dict             # the objective's parts (noisy.evaluate_case / continuous_batch)
    feasible: bool


@dataclass
class Population:
    """Scores populations on an executor and keeps every point. ``g``: the stability constraint
    function of θ; ``J_start`` normalises; ``rate_limit`` [N·m/s] or None."""

    problem: object
    g: object
    J_start: float
    rate_limit: float | None
    ex: object
    n_jobs: int
    points: list = field(default_factory=list)
    wall_s: float = 0.0

    def __call__(self, X) -> list[float]:
        t0 = time.perf_counter()
        X = [np.asarray(x, dtype=float) for x in X]
        viol = [float(np.sum(np.maximum(0.0, -np.asarray(self.g(x)).ravel()))) if self.g.numel_out(0) else 0.0
                for x in X]
        run = [i for i, v in enumerate(viol) if v <= FEAS_TOL]
        res = {}
        if run:
            k = min(self.n_jobs, len(run))
            parts = [run[j::k] for j in range(k)]
            for j, rows in self.ex.run([(self.problem, [X[i] for i in part]) for part in parts]):
                res.update(zip(parts[j], rows))
        F = []
        for i, x in enumerate(X):
            if i not in res:
                r, f, ok = {"J": math.nan, "failed": UNSTABLE}, FAIL + viol[i], False
            else:
                r = res[i]
                ok = not r["failed"] and math.isfinite(r["J"])
                f = r["J"] / self.J_start if ok else FAIL
                if ok and self.rate_limit is not None:
                    excess = max(0.0, r["rate_rms_Nm_per_s"] / self.rate_limit - 1.0)
                    f += RATE_WEIGHT * excess
                    ok = excess <= FEAS_TOL
            self.points.append(Point(x, f, r, ok))
            F.append(f)
        self.wall_s += time.perf_counter() - t0
        return F

    def best(self) -> Point | None:
        ok = [p for p in self.points if p.feasible]
        return min(ok, key=lambda p: p.result["J"]) if ok else None


@dataclass
class Outcome:
    method: str
    status: str              # "converged" | "budget_exhausted" (judged against the start later)
    optimiser_status: str    # the optimiser's own words
    generations: int


def feasible_start(g, x0, lo, hi):
    """The point nearest x0 (in θ) that meets the stability constraints with a margin, or x0 if
    it meets them already (or no such point is found). A symbolic NLP, no simulation: the
    scenario's own gains may violate the Euler margins (the paper's NPD at 1 kHz: its linear zone
    is underdamped at 2·Ts), and a population started there spends its budget getting out."""
    if g.numel_out(0) == 0 or np.all(np.asarray(g(x0)).ravel() >= 0):
        return x0
    import casadi as ca

    th = ca.MX.sym("theta", len(x0))
    solver = ca.nlpsol("inside", "ipopt", {"x": th, "f": ca.sumsqr(th - x0), "g": g(th)},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 200})
    x = np.asarray(solver(x0=x0, lbx=lo, ubx=hi, lbg=INSIDE_MARGIN, ubg=np.inf)["x"]).ravel()
    return x if np.all(np.asarray(g(x)).ravel() >= 0) else x0


def cmaes(pop: Population, x0, lower, upper, *, budget: int, seed: int, sigma0: float = SIGMA0) -> Outcome:
    """CMA-ES (Hansen's ``cma``) with its default population for the dimension, bounds by its
    own transform, stopped by the budget or by its tolerances (tolx: 0.1 % of a gain)."""
    import cma

    opts = {"bounds": [list(lower), list(upper)], "seed": seed + 1, "maxfevals": budget, "verbose": -9,
            "tolx": 1e-3, "tolfun": 1e-6, "tolflatfitness": 3}
    es = cma.CMAEvolutionStrategy(list(np.clip(x0, lower, upper)), sigma0, opts)
    while not es.stop():
        X = es.ask()
        es.tell(X, pop([np.clip(x, lower, upper) for x in X]))
    stop = {k: v for k, v in es.stop().items() if k != "callback"}
    words = ", ".join(f"{k} {v}" for k, v in stop.items())
    return Outcome("cmaes", "budget_exhausted" if "maxfevals" in stop else "converged", words, es.countiter)


def de(pop: Population, x0, lower, upper, *, budget: int, seed: int, sigma0: float = SIGMA0) -> Outcome:
    """scipy's differential evolution (best1bin, deferred updating: one population per call),
    started from x0 and a seeded normal cloud around it, no polishing (no gradient exists)."""
    from scipy.optimize import differential_evolution

    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    n = lo.size
    size = max(5, DE_POPSIZE * n)
    rng = np.random.default_rng(seed)
    init = np.clip(np.asarray(x0, float) + sigma0 * rng.standard_normal((size, n)), lo, hi)
    init[0] = np.clip(x0, lo, hi)
    maxiter = max(1, budget // size - 1)
    res = differential_evolution(lambda X: np.array(pop(np.atleast_2d(X.T))), list(zip(lo, hi)), init=init,
                                 maxiter=maxiter, polish=False, updating="deferred", vectorized=True, seed=seed,
                                 tol=1e-3)
    return Outcome("de", "budget_exhausted" if res.nit >= maxiter else "converged", str(res.message), int(res.nit))


def nelder_mead(pop: Population, x0, lower, upper, *, budget: int, seed: int, sigma0: float = SIGMA0) -> Outcome:
    """scipy's bounded Nelder-Mead from x0 (first simplex: steps of sigma0/2 in θ, seeded random
    signs), restarted from the best point with a fresh simplex when it converges, until ``budget``
    evaluations: a local search that steps over J's kinks (``grid+gradient``'s local phase)."""
    from scipy.optimize import minimize

    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    rng = np.random.default_rng(seed)
    x, n0, restarts, msg = np.clip(np.asarray(x0, float), lo, hi), len(pop.points), 0, "no evaluation"
    while (left := budget - (len(pop.points) - n0)) > 0:
        simplex = np.vstack([x] + [np.clip(x + 0.5 * sigma0 * rng.choice([-1, 1]) * np.eye(x.size)[i], lo, hi)
                                   for i in range(x.size)])
        res = minimize(lambda th: pop([th])[0], x, method="Nelder-Mead", bounds=list(zip(lo, hi)),
                       options={"initial_simplex": simplex, "xatol": 1e-3, "fatol": 1e-6, "maxfev": left})
        msg, restarts = str(res.message), restarts + 1
        x = min(pop.points, key=lambda p: p.f).theta
    return Outcome("nelder-mead", "budget_exhausted", f"{msg} ({restarts} simplex(es))", restarts)


def minimise(method: str, pop: Population, x0, lower, upper, *, budget: int, seed: int) -> Outcome:
    return {"cmaes": cmaes, "de": de}[method](pop, x0, lower, upper, budget=check_budget(budget), seed=seed)


def derivative_free_run(sc, method: str, case_name: str, *, params, bandwidth: bool, plants: tuple,
                        effort_weight: float, Ts: float, noise_seeds, max_torque_rate, max_evals, workers, scheduler,
                        seed: int, say, x0=None) -> dict:
    """One derivative-free tune (``tune.tune``'s other path): the sampled objective with
    [sampling] (K noise seeds × the draws, the torque-rate limit), else the continuous one;
    judged against the scenario's own gains on the same objective. ``x0``: start there (θ)
    instead of at the scenario's gains (the frontier's warm starts)."""
    from .optimise import constraint_function

    t0 = time.perf_counter()
    sampled = sc.sampling is not None
    K = noise_seeds or noisy.DEFAULT_NOISE_SEEDS
    if sampled:
        problem = noisy.SampledProblem(sc.source, case_name, params, bandwidth, plants, noisy.tuning_seeds(sc, K),
                                       effort_weight)
        prep = noisy.prepared(problem)
        case, space = prep.case, prep.space
        own = noisy.evaluate_case(problem, case)   # the scenario's gains, whatever the parametrisation
    else:
        problem = Problem(sc.source, case_name, params, bandwidth, plants, effort_weight)
        _, case, space, _, _ = built(problem)
        plain = Problem(sc.source, case_name, None, False, plants, effort_weight)
        own = continuous_batch((plain, [built(plain)[2].theta0]))[0]
    if own["failed"] or not math.isfinite(own["J"]):
        raise ConfigError(f"tune: case {case_name!r} at the scenario's gains fails on the objective "
                          f"({own['failed'] or 'non-finite'}); tuning needs a start that tracks")
    J_start = own["J"]
    rate = None
    if sampled:
        given = max_torque_rate is not None
        rate = {"value": float(max_torque_rate) if given else 2.0 * own["rate_rms_Nm_per_s"],
                "source": ("--max-torque-rate" if given
                           else "2 x the starting gains' RMS torque rate on the objective's loop"),
                "start_Nm_per_s": own["rate_rms_Nm_per_s"]}
    budget = check_budget(max_evals if max_evals is not None else DEFAULT_EVALS)
    n_workers = max(1, workers or 1)
    say(f"tune {case_name}: {method} on the {'sampled' if sampled else 'continuous'} objective"
        + (f" ({K} noise seed(s) x {len(plants) or 1} plant(s), Ts = {sc.sampling.Ts:g} s)" if sampled else "")
        + f", {len(space.names)} gains, budget {budget} evaluations; start rms {math.sqrt(J_start):.5g} rad"
        + (f", torque-rate limit {rate['value']:.4g} N·m/s ({rate['source']})" if rate else ""))
    g = constraint_function(space, case, Ts)
    ex = executor(problem, n_workers, scheduler)
    pop = Population(problem, g, J_start, rate["value"] if rate else None, ex, 64 if scheduler else n_workers)
    lo, hi = np.array(space.lower), np.array(space.upper)
    try:
        x0 = np.clip(space.theta0 if x0 is None else x0, lo, hi)
        inside = feasible_start(g, x0, lo, hi)
        pop([x0] if inside is x0 else [x0, inside])   # the start is a candidate result too
        x0 = inside
        if bandwidth:   # start from the best of the bandwidth rule's candidates (as the gradient path)
            from .space import bandwidth_candidates

            cands = [np.clip(np.log(w), lo, hi) for w in bandwidth_candidates(case)]
            pop(cands)
            first = min((p for p in pop.points if p.feasible), key=lambda p: p.f, default=None)
            x0 = first.theta if first is not None else x0
        out = minimise(method, pop, x0, lo, hi, budget=budget, seed=seed)
    finally:
        ex.close()
    top = pop.best()
    if top is None:
        raise IntegrationError(f"tune: {method} evaluated {len(pop.points)} points and none met the constraints with a "
                               f"finite objective")
    status = "not_improved" if not top.result["J"] < J_start else out.status
    wall = time.perf_counter() - t0
    say(f"  {method}: {out.optimiser_status}; {len(pop.points)} evaluations, {out.generations} generations, "
        f"best rms {math.sqrt(top.result['J']):.5g} rad, {wall:.1f} s")
    names = space.names
    start = {"start": 0, "status": out.optimiser_status, "iterations": out.generations,
             "rms_rad": math.sqrt(top.result["J"]), "objective": top.result["J"], "feasible": True, "wall_s": wall,
             "from": dict(zip(names, map(float, np.exp(x0)))), "to": dict(zip(names, map(float, np.exp(top.theta))))}
    if rate:
        rate["tuned_Nm_per_s"] = top.result["rate_rms_Nm_per_s"]
    costs = {"population_wall_s": pop.wall_s, "failed_evaluations": sum(1 for p in pop.points if not p.feasible),
             "simulated_evaluations": sum(1 for p in pop.points if p.result["failed"] != UNSTABLE),
             "workers": n_workers, "executor": ex.label, "optimiser_wall_s": wall,
             "runs_per_evaluation": (K if sampled else 1) * (len(plants) or 1)}
    return {"space": space, "case": case, "theta": top.theta, "J_start": J_start, "J_after": top.result["J"],
            "result_after": top.result, "problem": problem,
            "status": status, "optimiser_status": out.optimiser_status, "check": None, "starts": [start],
            "iterations": out.generations, "evaluations": len(pop.points), "costs": costs,
            "objective": "sampled" if sampled else "continuous", "noise_seeds": K if sampled else 0,
            "max_torque_rate": rate, **({"objective_rms_rad": top.result["rms_rad"]} if sampled else {})}
