"""One tuning run end to end: problem → gradient check → multi-start Ipopt → tuned scenario →
held-out validation. Returns a plain ``TuneResult``; nothing here prints or writes files."""

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .. import scenario as scen
from ..errors import ConfigError, IntegrationError
from ..loop.closed import simulate
from . import constraints as cons
from . import optimise as op
from . import noisy, search
from . import space as sp
from .draws import check_count, distribution, plant_draws
from .objective import Evaluator, Problem, built, default_workers, evaluate_draw, raw_toml
from .toml_out import tuned_toml
from .validate import flag_overfit, overfitting, validate

#: Central finite-difference step in θ = log(gain) for the gradient check.
FD_STEP = 1e-4
#: Default Ipopt starts: the gradient method's multi-start; grid+gradient's (its grid is the
#: global search, Ipopt polishes the local phase's point: extra starts from the next-best grid
#: points never won on the paper preset, docs/tune.md).
GRADIENT_STARTS = 3
HYBRID_STARTS = 1


@dataclass
class TuneResult:
    case: str
    names: tuple
    before: dict                  # {path: value} at the scenario's gains
    after: dict                   # {path: value} tuned
    rms_before_rad: float         # the case as `frictionlab simulate` runs it, before / after
    rms_after_rad: float
    objective_before: float       # J (mean over draws) at the start and at the optimum [rad²]
    objective_after: float
    validation: dict
    gradient_check: float | None  # None: a derivative-free method (no gradient)
    gradient_detail: dict
    starts: list
    status: str                   # converged | budget_exhausted | not_improved (``optimise.outcome``)
    optimiser_status: str         # Ipopt's return status of the best start
    iterations: int
    wall_s: float
    robust: int
    bandwidth: bool
    toml: str = field(repr=False, default="")
    costs: dict = field(default_factory=dict)
    evaluations: int = 0          # objective evaluations (values and gradients)
    method: str = "gradient"      # gradient (Ipopt on CVODES adjoints) | cmaes | de (``search``)
    objective: str = "continuous"  # continuous (CVODES J) | sampled (``noisy``: the [sampling] loop)
    noise_seeds: int = 0          # K of the sampled objective (0: continuous)
    max_torque_rate: dict | None = None  # {"value": R [N·m/s], "source": why}, sampled objective only
    overfit_reference_rad: float = math.nan  # the RMS a held-out noise seed is judged against
    torque_rate_before: float = math.nan    # RMS torque rate [N·m/s] of the run `simulate` makes
    torque_rate_after: float = math.nan
    saturated_before: float = math.nan      # fraction of the time the command is beyond u_max
    saturated_after: float = math.nan
    frontier: list = field(default_factory=list)   # ``tuning.frontier`` rows (--frontier)

    def summary(self) -> dict:
        params = {n: {"before": self.before[n], "after": self.after[n]} for n in self.after}
        return {"status": self.status, "method": self.method, "optimiser_status": self.optimiser_status,
                "evaluations": self.evaluations, "params": params, "rms_before_rad": self.rms_before_rad,
                "rms_after_rad": self.rms_after_rad, "validation": self.validation,
                "gradient_check": self.gradient_check, "iterations": self.iterations, "wall_s": self.wall_s,
                "case": self.case, "robust_draws": self.robust, "bandwidth": self.bandwidth,
                "objective_rms_before_rad": _sqrt(self.objective_before),
                "objective_rms_after_rad": _sqrt(self.objective_after),
                "overfitting": overfitting(self.validation), "draw_distribution": distribution()[1], "gradient_detail": self.gradient_detail,
                "starts": self.starts, "costs": self.costs, "objective": self.objective,
                "noise_seeds": self.noise_seeds, "max_torque_rate": self.max_torque_rate,
                "torque_rate_rms_before_Nm_per_s": self.torque_rate_before,
                "torque_rate_rms_after_Nm_per_s": self.torque_rate_after,
                "saturated_fraction_before": self.saturated_before, "saturated_fraction_after": self.saturated_after,
                "overfit": any(v.get("overfit", False) for v in self.validation.values()),
                "overfit_reference_rad": self.overfit_reference_rad,
                **({"frontier": self.frontier} if self.frontier else {})}


def _sqrt(v: float) -> float:
    return math.sqrt(v) if v >= 0 else math.nan


def cli_result(sc, case):
    """The case as `frictionlab simulate` runs it (the sampled loop if [sampling])."""
    if sc.sampling is not None:
        from ..sampled.loop import simulate_scenario_case

        return simulate_scenario_case(sc, case)
    return simulate(sc.plant, sc.reference, case, horizon=sc.horizon, tol=sc.tolerances, actuator=sc.actuator)


def cli_rms(sc, case) -> float:
    """The RMS `frictionlab simulate` prints for this case."""
    return cli_result(sc, case).metrics["rms_rad"]


def gradient_check(problem: Problem, theta, *, h: float = FD_STEP, draw: int = 0) -> dict:
    """Adjoint gradient against central finite differences in θ on every tuned gain.

    Returns per-gain adjoint and FD values and the max relative difference, each component's
    difference divided by max(|FD_i|, 1e-3·max|FD|) so that a near-zero component does not
    dominate."""
    J, G, _ = evaluate_draw(problem, draw, theta, True)
    fd = np.empty_like(G)
    for i in range(G.size):
        e = np.zeros_like(G)
        e[i] = h
        fd[i] = (evaluate_draw(problem, draw, theta + e, False)[0] - evaluate_draw(problem, draw, theta - e, False)[0]) / (2 * h)
    den = np.maximum(np.abs(fd), 1e-3 * np.max(np.abs(fd)))
    rel = np.abs(G - fd) / den
    return {"adjoint": G.tolist(), "finite_difference": fd.tolist(), "relative": rel.tolist(),
            "max_relative": float(np.max(rel)), "step": h, "J": J}


def tune(spec, case_name: str, *, params: str | None = None, bandwidth: bool = False, robust: int | None = None,
         seed: int = 0, effort_weight: float = 0.0, noise_weight: float = 0.0, starts: int | None = None,
         max_iter: int = 15, method: str = "auto", noise_seeds: int | None = None,
         max_torque_rate: float | None = None, max_evals: int | None = None,
         workers: int | None = None, scheduler: str | None = None, frontier: bool = False,
         progress=None) -> TuneResult:
    """Tune one case of a scenario (preset name, path or Scenario).

    Parameters
    ----------
    params : comma-separated dotted paths of the gains to tune (default: the observer's l1, l2,
        l3 and the controller's kp, kd); bandwidth: tune Gao's (ω_o, ω_c) instead.
    robust : minimise the mean of J over this many seeded friction draws (None: nominal plant).
    seed : seeds the friction draws and the extra Ipopt starts (the optimiser's seed).
    effort_weight : w_u on ∫u² dt [rad²/(N·m)²].
    noise_weight : W on the mean square error of the sampled loop with the scenario's
        [sampling] noise and encoder (``tuning.noise``; needs [sampling]; the gradient path).
    starts, max_iter : Ipopt multi-start settings (the gradient paths; starts default
        GRADIENT_STARTS, HYBRID_STARTS for grid+gradient).
    method : "auto" | "gradient" | "cmaes" | "de" (``search.choose``): auto is grid+gradient
        (``tuning.grid``, then the adjoint gradient) on the continuous objective and CMA-ES on the
        sampled one ([sampling]).
    noise_seeds : K, the sampled objective's noise realisations (``noisy``; default
        ``noisy.DEFAULT_NOISE_SEEDS``); derivative-free path with [sampling] only.
    max_torque_rate : the limit on the tuned loop's RMS torque rate [N·m/s] (default: twice the
        starting gains' on the same loop); sampled objective only.
    max_evals : the derivative-free budget in objective evaluations (default ``search.DEFAULT_EVALS``).
    workers, scheduler : worker processes (draws for the gradient path, population members for the
        derivative-free one), or a Dask scheduler address (derivative-free path).
    frontier : also tune under a ladder of torque-rate limits (``tuning.frontier``; the sampled
        objective only); the rows are ``TuneResult.frontier``.
    """
    t_start, cpu_start = time.perf_counter(), time.process_time()
    sc = spec if isinstance(spec, scen.Scenario) else scen.load(spec)
    if robust is not None:
        check_count(robust)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"--seed = {seed!r} is invalid: must be an integer >= 0")
    from . import noise

    noise_weight = noise.check(sc, noise_weight)
    case = sc.case(case_name)
    requested, method = method, search.choose(method, sampled=sc.sampling is not None, noise_weight=noise_weight,
                                              grid=not bandwidth and sp.bandwidth_applies(case))
    _check_method_options(sc, method, noise_seeds, max_torque_rate, max_evals, scheduler, frontier, requested)
    start_run = cli_result(sc, case)
    why = start_run.divergence()
    if why:
        raise ConfigError(f"tune: case {case_name!r} at the scenario's gains {why}; tuning needs a start "
                          f"that tracks (lower the gains, or fix the scenario)")
    plants = tuple(plant_draws(sc.plant, robust, seed)) if robust else ()
    say = progress or (lambda s: None)
    Ts = sc.sampling.Ts if sc.sampling is not None else cons.VALIDATION_TS
    if method in ("gradient", search.HYBRID):
        problem = Problem(sc.source, case_name, params, bandwidth, plants, float(effort_weight), noise_weight)
        if method == "gradient":
            run = _gradient_run(problem, Ts, plants, workers, starts or GRADIENT_STARTS, max_iter, seed, bandwidth, say)
        else:
            run = _hybrid_run(problem, Ts, plants, workers, starts or HYBRID_STARTS, max_iter, seed, say)
    else:
        run = search.derivative_free_run(sc, method, case_name, params=params, bandwidth=bandwidth, plants=plants,
                                         effort_weight=float(effort_weight), Ts=Ts, noise_seeds=noise_seeds,
                                         max_torque_rate=max_torque_rate, max_evals=max_evals, workers=workers,
                                         scheduler=scheduler, seed=seed, say=say)
        if frontier:
            from . import frontier as fr

            run["frontier"] = fr.trace(sc, case_name, run, method=method, plants=plants,
                                       effort_weight=float(effort_weight), Ts=Ts, noise_seeds=noise_seeds,
                                       max_evals=max_evals, workers=workers, scheduler=scheduler, seed=seed, say=say)
    space, theta = run["space"], run["theta"]
    case = run["case"]
    after = {**dict(zip(space.names, map(float, np.exp(theta)))), **sp.changed_entries(case, space, theta)}
    # Before: the scenario's own values (with --bandwidth, the start ω's map to other gains).
    before = {k: (sp.current_value(case, k) if not k.startswith("bandwidth.") else float(v))
              for k, v in zip(after, [*space.start, *[None] * (len(after) - len(space.start))])}
    header = (f"Tuned by `frictionlab tune` ({method}) from scenario {sc.name!r}, case {case_name!r}"
              f"{f', robust over {robust} friction draws (seed {seed})' if robust else ', nominal plant'}.\n"
              + "\n".join(f"{k}: {before[k]:.6g} -> {after[k]:.6g}" for k in after))
    entries = {k: v for k, v in after.items() if not k.startswith("bandwidth.")}
    text = tuned_toml(sc.source, case_name, entries, header)
    sc_after = scen.parse(text)
    after_run = cli_result(sc_after, sc_after.case(case_name))
    rms_before, rms_after = start_run.metrics["rms_rad"], after_run.metrics["rms_rad"]
    say(f"  rms {rms_before:.5g} -> {rms_after:.5g} rad; validating on held-out runs")
    val = validate(sc, case, sc_after.case(case_name), seed=seed)
    # The tuned value a held-out noise seed is judged against: the sampled objective's RMS, or
    # (continuous objective) the scenario's own sampled run with the tuned gains.
    reference = run.get("objective_rms_rad", rms_after)
    flag_overfit(val, reference)
    costs = run["costs"]
    costs["cpu_s_main_process"] = time.process_time() - cpu_start
    m0, m1 = start_run.metrics, after_run.metrics
    return TuneResult(case=case_name, names=space.names, before=before, after=after, rms_before_rad=rms_before,
                      rms_after_rad=rms_after, objective_before=run["J_start"], objective_after=run["J_after"],
                      validation=val, gradient_check=run["check"]["max_relative"] if run["check"] else None,
                      gradient_detail=run["check"] or {}, starts=run["starts"], status=run["status"],
                      optimiser_status=run["optimiser_status"], evaluations=run["evaluations"],
                      iterations=run["iterations"], wall_s=time.perf_counter() - t_start,
                      robust=robust or 0, bandwidth=bandwidth, toml=text, costs=costs, method=method,
                      objective=run["objective"], noise_seeds=run.get("noise_seeds", 0),
                      max_torque_rate=run.get("max_torque_rate"), overfit_reference_rad=reference,
                      torque_rate_before=m0["rms_torque_rate_Nm_per_s"],
                      torque_rate_after=m1["rms_torque_rate_Nm_per_s"],
                      saturated_before=m0["saturated_fraction"], saturated_after=m1["saturated_fraction"],
                      frontier=run.get("frontier", []))


def _check_method_options(sc, method, noise_seeds, max_torque_rate, max_evals, scheduler, frontier=False,
                          requested=None):
    """Options that only one path reads are refused on the other, naming why (and the method as
    the user gave it: ``auto`` names what it chose)."""
    sampled_dfo = method in search.DERIVATIVE_FREE and sc.sampling is not None
    shown = method if requested in (None, method) else f"{requested}, which runs {method} here"

    def needs_sampled(what: str, why: str = "") -> ConfigError:
        return ConfigError(f"{what} needs the sampled objective{why}: a scenario with [sampling] and --method cmaes, "
                           f"de or auto (this run: --method {shown}"
                           f"{'' if sc.sampling is not None else f', scenario {sc.name!r} has no [sampling]'})")

    if frontier and not sampled_dfo:
        raise needs_sampled("--frontier", " (the torque rate of the scenario's own loop)")
    if noise_seeds is not None:
        noisy.check_seeds(noise_seeds)
        if not sampled_dfo:
            raise needs_sampled(f"--noise-seeds = {noise_seeds!r}")
    if max_torque_rate is not None:
        search.check_rate(max_torque_rate)
        if not sampled_dfo:
            raise needs_sampled(f"--max-torque-rate = {max_torque_rate!r}")
    if method not in search.DERIVATIVE_FREE:
        for name, v in (("--max-evals", max_evals), ("--scheduler", scheduler)):
            if v is not None:
                raise ConfigError(f"{name} = {v!r} is for the derivative-free methods (--method cmaes or de); "
                                  f"this run is --method {shown}")
    elif max_evals is not None:
        search.check_budget(max_evals)


def _gradient_run(problem, Ts, plants, workers, starts, max_iter, seed, bandwidth, say) -> dict:
    """Multi-start Ipopt on CVODES adjoint gradients (the continuous objective)."""
    _, case, space, _, _ = built(problem)
    n_workers = workers or (default_workers(len(plants)) if plants else 1)
    opts = op.Options(starts=starts, max_iter=max_iter, seed=seed, Ts=Ts)
    with Evaluator(problem, workers=n_workers) as ev:
        t0 = time.perf_counter()
        J0 = ev.value(space.theta0)
        t_fwd = time.perf_counter() - t0
        t0 = time.perf_counter()
        ev.gradient(space.theta0)      # what the optimiser pays per gradient (J it already has)
        t_grad = time.perf_counter() - t0
        say(f"tune {problem.case}: {len(space.names)} gains, {ev.n_draws} draw(s), J0 rms {math.sqrt(J0):.5g} rad; "
            f"forward {t_fwd:.2f} s, gradient {t_grad:.2f} s")
        check = gradient_check(problem, space.theta0)
        say(f"  gradient check at the start: max relative difference {check['max_relative']:.3g}")
        first, J_start = None, J0
        if bandwidth:
            first, J_first, J_start = _bandwidth_first(ev, problem, space, case, Ts, n_workers)
            say(f"  bandwidth start: the best of the rule's candidates, rms {math.sqrt(J_first):.5g} rad "
                f"(the scenario's gains: {math.sqrt(J_start):.5g} rad)")
        runs = op.multistart(ev, space, case, opts, scale=J0, progress=say, first=first)
        costs = {"forward_s": t_fwd, "gradient_s": t_grad, "gradient_over_forward": t_grad / t_fwd,
                 **_evaluator_costs(ev, ev.workers), "optimiser_wall_s": sum(s.wall_s for s in runs)}
    return _ipopt_record(space, case, op.best(runs), J_start, check, runs,
                         costs["value_evaluations"] + costs["gradient_evaluations"], costs)


def _evaluator_costs(ev, workers: int) -> dict:
    """The Ipopt evaluator's counters, as the costs of both gradient paths report them."""
    return {"value_evaluations": ev.n_value, "value_repeats_reused": ev.n_cached, "gradient_evaluations": ev.n_gradient,
            "failed_evaluations": ev.failures, "workers": workers,
            "noise_weight": ev.noise_weight, "noise_term_cpu_s": ev.cpu_noise}


def _ipopt_record(space, case, top, J_start, check, runs, evaluations, costs) -> dict:
    """What ``tune`` reads of a gradient path's run (``top``: the point reported, an ``op.Start``)."""
    return {"space": space, "case": case, "theta": top.theta, "J_start": J_start, "J_after": top.objective,
            "status": op.outcome(top, J_start), "optimiser_status": top.status, "check": check,
            "starts": [s.summary(space.names) for s in runs], "iterations": sum(s.iterations for s in runs),
            "evaluations": evaluations, "costs": costs, "objective": "continuous"}


def _hybrid_run(problem, Ts, plants, workers, starts, max_iter, seed, say) -> dict:
    """``grid+gradient``: the global phase (``tuning.grid``: Gao's bandwidths on a coarse grid,
    mapped into the gains' box), a Nelder-Mead local phase from its best point (``grid.LOCAL_EVALS``
    evaluations), both scored on the executors, then Ipopt from the local phase's best point (and,
    with ``starts`` > 1, from the next-best grid points). The result is the best point of all
    phases. The gradient check runs last, at the start, off the optimiser's clock."""
    from . import grid

    _, case, space, _, _ = built(problem)
    n_workers = workers or (default_workers(len(plants)) if plants else 1)
    t0 = time.perf_counter()
    own = search.continuous_batch((problem, [space.theta0]))[0]
    t_fwd = time.perf_counter() - t0
    if own["failed"] or not math.isfinite(own["J"]):
        raise ConfigError(f"tune: case {problem.case!r} at the scenario's gains fails on the objective "
                          f"({own['failed'] or 'non-finite'}); tuning needs a start that tracks")
    J_start = own["J"]
    g = op.constraint_function(space, case, Ts)
    bw = sp.make_space(raw_toml(problem.scenario_text), case, problem.case, None, bandwidth=True)
    groups = grid.points(space, case, bw)
    n_pts = sum(map(len, groups))
    say(f"tune {problem.case}: {len(space.names)} gains, {len(plants) or 1} draw(s), J0 rms {math.sqrt(J_start):.5g} "
        f"rad; global phase: {n_pts} bandwidth-grid points, then Nelder-Mead ({grid.LOCAL_EVALS} evaluations), "
        f"then Ipopt ({starts} start(s))")
    ex = search.executor(problem, n_workers, None)
    try:
        pop = search.Population(problem, g, J_start, None, ex, n_workers)
        grid.scan(pop, groups, n_workers)
        tops = grid.best_distinct(pop, starts)
        if not tops:
            raise IntegrationError(f"tune: the global phase scored {n_pts} points and none met the constraints "
                                   f"with a finite objective")
        n_global, t_global = len(pop.points), time.perf_counter() - t0
        say(f"  global phase: best rms {math.sqrt(tops[0].result['J']):.5g} rad, {t_global:.1f} s")
        local = search.nelder_mead(pop, tops[0].theta, space.lower, space.upper, budget=grid.LOCAL_EVALS, seed=seed)
    finally:
        ex.close()
    found = pop.best()
    t_local = time.perf_counter() - t0 - t_global
    say(f"  local phase: best rms {math.sqrt(found.result['J']):.5g} rad, {t_local:.1f} s")
    opts = op.Options(starts=starts, max_iter=max_iter, seed=seed, Ts=Ts, bound_push=grid.BOUND_PUSH)
    with Evaluator(problem, workers=n_workers) as ev:
        runs = op.multistart(ev, space, case, opts, scale=found.result["J"], progress=say,
                             first=[found.theta] + [p.theta for p in tops[1:]])
    costs = {"forward_s": t_fwd, "gradient_s": ev.wall_gradient / max(1, ev.n_gradient), **_evaluator_costs(ev, n_workers),
             "global_evaluations": n_global, "global_wall_s": t_global,
             "global_best_rms_rad": math.sqrt(tops[0].result["J"]), "local_evaluations": len(pop.points) - n_global,
             "local_wall_s": t_local, "local_status": local.optimiser_status,
             "local_best_rms_rad": math.sqrt(found.result["J"]),
             "optimiser_wall_s": t_global + t_local + sum(s.wall_s for s in runs)}
    costs["gradient_over_forward"] = costs["gradient_s"] / t_fwd
    top = op.best(runs) if any(s.feasible and math.isfinite(s.objective) for s in runs) else None
    if top is None or found.result["J"] < top.objective:    # never worse than the derivative-free phases
        top = op.Start(-1, found.theta, found.theta, found.result["J"], top.status if top else "no feasible Ipopt end",
                       0, t_global + t_local, True)
    check = gradient_check(problem, space.theta0)
    say(f"  gradient check at the start: max relative difference {check['max_relative']:.3g}")
    return _ipopt_record(space, case, top, J_start, check, runs, len(pop.points) + ev.n_value + ev.n_gradient, costs)


def _bandwidth_first(ev, problem: Problem, space, case, Ts, workers: int):
    """(θ of the best feasible bandwidth-rule candidate, its J, J at the scenario's own gains).

    The bandwidth parametrisation cannot express the scenario's gains, so its geometric-mean
    match may start far worse than them (43 vs 7.1 mrad on the paper preset); the result is
    judged against the scenario's gains on the same objective (their own problem, not tuned)."""
    gfun = op.constraint_function(space, case, Ts)
    scored = []
    for w in sp.bandwidth_candidates(case):
        th = np.clip(np.log(w), space.lower, space.upper)
        if gfun.numel_out(0) == 0 or np.all(np.asarray(gfun(th)).ravel() >= 0):
            scored.append((ev.value(th), tuple(th)))
    finite = [s for s in scored if math.isfinite(s[0])]
    # θ0 only when no candidate is finite (min's default= would run it every time)
    J_first, th_first = min(finite) if finite else (ev.value(space.theta0), tuple(space.theta0))
    plain = Problem(problem.scenario_text, problem.case, None, False, problem.plants, problem.effort_weight,
                    problem.noise_weight)
    with Evaluator(plain, workers=workers) as own:
        J_start = own.value(built(plain)[2].theta0)
    return np.array(th_first), J_first, J_start
