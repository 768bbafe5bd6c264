"""One tuning run end to end: problem → gradient check → multi-start Ipopt → tuned scenario →
held-out validation. Returns a plain ``TuneResult``; nothing here prints or writes files."""

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .. import scenario as scen
from ..errors import ConfigError
from ..loop.closed import simulate
from . import constraints as cons
from . import optimise as op
from . import space as sp
from .draws import check_count, distribution, plant_draws
from .objective import Evaluator, Problem, built, default_workers, evaluate_draw
from .toml_out import tuned_toml
from .validate import overfitting, validate

#: Central finite-difference step in θ = log(gain) for the gradient check.
FD_STEP = 1e-4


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
    gradient_check: float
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
    method: str = "gradient"      # Ipopt on CVODES adjoint gradients (the only method yet)

    def summary(self) -> dict:
        params = {n: {"before": self.before[n], "after": self.after[n]} for n in self.after}
        return {"status": self.status, "method": self.method, "optimiser_status": self.optimiser_status,
                "evaluations": self.evaluations, "params": params, "rms_before_rad": self.rms_before_rad,
                "rms_after_rad": self.rms_after_rad, "validation": self.validation,
                "gradient_check": self.gradient_check, "iterations": self.iterations, "wall_s": self.wall_s,
                "case": self.case, "robust_draws": self.robust, "bandwidth": self.bandwidth,
                "objective_rms_before_rad": math.sqrt(self.objective_before),
                "objective_rms_after_rad": math.sqrt(self.objective_after),
                "overfitting": overfitting(self.validation), "draw_distribution": distribution()[1], "gradient_detail": self.gradient_detail,
                "starts": self.starts, "costs": self.costs}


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
         seed: int = 0, effort_weight: float = 0.0, noise_weight: float = 0.0, starts: int = 3,
         max_iter: int = 15,
         workers: int | None = None, progress=None) -> TuneResult:
    """Tune one case of a scenario (preset name, path or Scenario).

    Parameters
    ----------
    params : comma-separated dotted paths of the gains to tune (default: the observer's l1, l2,
        l3 and the controller's kp, kd); bandwidth: tune Gao's (ω_o, ω_c) instead.
    robust : minimise the mean of J over this many seeded friction draws (None: nominal plant).
    seed : seeds the friction draws and the extra Ipopt starts.
    effort_weight : w_u on ∫u² dt [rad²/(N·m)²].
    noise_weight : W on the mean square error of the sampled loop with the scenario's
        [sampling] noise and encoder (``tuning.noise``; needs [sampling]).
    starts, max_iter : Ipopt multi-start settings.
    """
    t_start, cpu_start = time.perf_counter(), time.process_time()
    sc = spec if isinstance(spec, scen.Scenario) else scen.load(spec)
    if robust is not None:
        check_count(robust)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"--seed = {seed!r} is invalid: must be an integer >= 0")
    case = sc.case(case_name)
    start_run = cli_result(sc, case)
    why = start_run.divergence()
    if why:
        raise ConfigError(f"tune: case {case_name!r} at the scenario's gains {why}; tuning needs a start "
                          f"that tracks (lower the gains, or fix the scenario)")
    plants = tuple(plant_draws(sc.plant, robust, seed)) if robust else ()
    from . import noise

    problem = Problem(sc.source, case_name, params, bandwidth, plants, float(effort_weight),
                      noise.check(sc, noise_weight))
    _, case, space, _, _ = built(problem)
    say = progress or (lambda s: None)

    n_workers = workers or (default_workers(len(plants)) if plants else 1)
    Ts = sc.sampling.Ts if sc.sampling is not None else cons.VALIDATION_TS
    opts = op.Options(starts=starts, max_iter=max_iter, seed=seed, Ts=Ts)
    with Evaluator(problem, workers=n_workers) as ev:
        t0 = time.perf_counter()
        J0 = ev.value(space.theta0)
        t_fwd = time.perf_counter() - t0
        t0 = time.perf_counter()
        ev.gradient(space.theta0)      # what the optimiser pays per gradient (J it already has)
        t_grad = time.perf_counter() - t0
        say(f"tune {case_name}: {len(space.names)} gains, {ev.n_draws} draw(s), J0 rms {math.sqrt(J0):.5g} rad; "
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
                 "value_evaluations": ev.n_value, "value_repeats_reused": ev.n_cached, "gradient_evaluations": ev.n_gradient,
                 "failed_evaluations": ev.failures, "workers": ev.workers,
                 "noise_weight": ev.noise_weight, "noise_term_cpu_s": ev.cpu_noise,
                 "optimiser_wall_s": sum(s.wall_s for s in runs)}
    top = op.best(runs)
    status = op.outcome(top, J_start)
    tuned_case = sp.apply(case, space, top.theta)
    after = {**dict(zip(space.names, map(float, np.exp(top.theta)))), **sp.changed_entries(case, space, top.theta)}
    # Before: the scenario's own values (with --bandwidth, the start ω's map to other gains).
    before = {k: (sp.current_value(case, k) if not k.startswith("bandwidth.") else float(v))
              for k, v in zip(after, [*space.start, *[None] * (len(after) - len(space.start))])}
    header = (f"Tuned by `frictionlab tune` from scenario {sc.name!r}, case {case_name!r}"
              f"{f', robust over {robust} friction draws (seed {seed})' if robust else ', nominal plant'}.\n"
              + "\n".join(f"{k}: {before[k]:.6g} -> {after[k]:.6g}" for k in after))
    entries = {k: v for k, v in after.items() if not k.startswith("bandwidth.")}
    text = tuned_toml(sc.source, case_name, entries, header)
    sc_after = scen.parse(text)
    rms_before = start_run.metrics["rms_rad"]
    rms_after = cli_rms(sc_after, sc_after.case(case_name))
    say(f"  rms {rms_before:.5g} -> {rms_after:.5g} rad; validating on held-out runs")
    val = validate(sc, case, sc_after.case(case_name), seed=seed)
    costs["cpu_s_main_process"] = time.process_time() - cpu_start
    return TuneResult(case=case_name, names=space.names, before=before, after=after, rms_before_rad=rms_before,
                      rms_after_rad=rms_after, objective_before=J_start, objective_after=top.objective, validation=val,
                      gradient_check=check["max_relative"], gradient_detail=check,
                      starts=[s.summary(space.names) for s in runs], status=status, optimiser_status=top.status,
                      evaluations=costs["value_evaluations"] + costs["gradient_evaluations"],
                      iterations=sum(s.iterations for s in runs), wall_s=time.perf_counter() - t_start,
                      robust=robust or 0, bandwidth=bandwidth, toml=text, costs=costs)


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
    J_first, th_first = min((s for s in scored if math.isfinite(s[0])), default=(ev.value(space.theta0), tuple(space.theta0)))
    plain = Problem(problem.scenario_text, problem.case, None, False, problem.plants, problem.effort_weight,
                    problem.noise_weight)
    with Evaluator(plain, workers=workers) as own:
        J_start = own.value(built(plain)[2].theta0)
    return np.array(th_first), J_first, J_start
