"""The sampled objective: the digital loop the scenario's ``[sampling]`` describes (its Ts,
discretisation, delay, encoder, noise, saturation and rate limit), as the expectation over K
seeded noise realisations (and, with ``--robust``, over friction draws too).

J_s(θ) = mean over the runs (seed × draw) of (∫e² dt + w_u·∫u² dt) / T, each run the compiled
parametric loop of ``sampled.parametric`` (one function over ``sampled_param_names`` of the
case's structure, any observer and controller kind, built and compiled once per structure) evaluated with the gains of θ: the same chunk, reference rows and
noise rows ``frictionlab simulate`` uses, so a run with the scenario's own seed is the run
``simulate`` makes. The tuning seeds are the scenario's ``sampling.seed`` + 0..K−1; the held-out
seeds of ``validate`` start at ``sampling.seed + HELD_OUT_SEED_OFFSET``, disjoint for every
allowed K.

J_s is piecewise constant at fine scales (the encoder quantises y, the noise is fixed per seed),
so no gradient exists; ``search`` minimises it without one. A worker rebuilds everything from the
plain ``SampledProblem`` (``prepared`` is cached per process).
"""

import functools
import math
import tomllib
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from .. import scenario as scen
from ..errors import ConfigError
from ..loop.result import divergence, travel
from ..sampled.loop import check_samples, encoder_step
from ..sampled.parametric import (OUTPUT_NAMES, carry_names, chunk_blocks, padded_length, reference_rows,
                                  run_chunks, runner, sampled_param_vector, sampled_structure)
from . import space as sp

#: --noise-seeds' default, measured (docs/tune.md, "Noise seeds"; scripts/bench_noise_seeds.py):
#: on the drive case every tune with K >= 2 kept each of 16 fresh seeds within 5 % of its
#: objective (max 4.7 %); K = 1 missed once (9.8 %, before the start was projected inside the
#: constraints); K = 4 costs ~1.5x the wall of K = 2 for no measured gain.
DEFAULT_NOISE_SEEDS = 2
MAX_NOISE_SEEDS = 1000
#: The first held-out seed is sampling.seed + this (tuning seeds stay below + MAX_NOISE_SEEDS).
HELD_OUT_SEED_OFFSET = 1_000_000


def check_seeds(k) -> int:
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= MAX_NOISE_SEEDS:
        raise ConfigError(f"--noise-seeds = {k!r} is invalid: must be an integer from 1 to {MAX_NOISE_SEEDS} "
                          f"(the number of seeded noise realisations the objective averages)")
    return k


def tuning_seeds(sc, k: int) -> tuple[int, ...]:
    return tuple(sc.sampling.seed + i for i in range(check_seeds(k)))


def held_out_seeds(sc, n: int) -> tuple[int, ...]:
    return tuple(sc.sampling.seed + HELD_OUT_SEED_OFFSET + i for i in range(n))


@dataclass(frozen=True)
class SampledProblem:
    """Plain data of one sampled tuning problem: the scenario TOML text, the case, the tuned
    gains (``params`` text or None; ``bandwidth``), the friction draws (empty: the scenario's
    plant), the noise seeds and the effort weight w_u [rad²/(N·m)²]."""

    scenario_text: str
    case: str
    params: str | None = None
    bandwidth: bool = False
    plants: tuple = ()
    seeds: tuple = (0,)
    effort_weight: float = 0.0


@functools.lru_cache(maxsize=4)
def prepared(problem: SampledProblem) -> SimpleNamespace:
    """Scenario, case, space, the compiled chunk and the rows every run shares, once per process."""
    sc = scen.parse(problem.scenario_text)
    if sc.sampling is None:
        raise ConfigError(f"the sampled objective needs a [sampling] section in scenario {sc.name!r}")
    smp, case = sc.sampling, sc.case(problem.case)
    space = sp.make_space(tomllib.loads(problem.scenario_text), case, problem.case, problem.params,
                          bandwidth=problem.bandwidth)
    s = sampled_structure(case, Ts=smp.Ts, discretisation=smp.discretisation, delay=smp.delay, actuator=sc.actuator)
    N = check_samples(sc.horizon.t_end, smp.Ts, s.nsub)
    # The stride and padding `simulate_sampled` chooses: the same compiled chunk serves both.
    stride = math.gcd(N, max(1, int(round(sc.horizon.dt_out / smp.Ts))))
    n_blocks = N // stride + 1
    n_pad = padded_length(n_blocks, stride)
    chunk, _ = runner(s, n_blocks, stride)
    noise = {}
    for seed in problem.seeds:
        row = np.zeros(n_pad)
        if smp.noise_std > 0:
            row[:N + 1] = np.random.default_rng(seed).standard_normal(N + 1) * smp.noise_std
        noise[seed] = row
    return SimpleNamespace(sc=sc, case=case, space=space, structure=s, chunk=chunk, n_blocks=n_blocks,
                           n_chunks=n_pad // (stride * chunk_blocks(n_blocks, stride)), T=N * smp.Ts,
                           ref=reference_rows(sc.reference, smp.Ts, s.nsub, n_pad, True), noise=noise,
                           qstep=encoder_step(smp.encoder_counts))


def run_once(prep, plant, case, seed: int) -> dict:
    """One run's quadratures at the horizon and whether it diverged (``loop.result.divergence``)."""
    p = sampled_param_vector(plant, case, prep.sc.actuator, prep.structure)
    out = run_chunks(prep.chunk, prep.n_chunks, np.zeros(len(carry_names(prep.structure))), (prep.ref, prep.noise[seed]),
                     (prep.qstep, p))[:, :prep.n_blocks]
    o = dict(zip(OUTPUT_NAMES, out))
    finite = bool(np.all(np.isfinite(out)))
    e = np.abs(o["xr"] - o["x"])
    why = divergence(float(e.max()) if finite else math.nan, travel(o["xr"]), finite=finite)
    return {"ise": o["ise"][-1], "effort": o["effort"][-1], "rate_sq": o["rate_sq"][-1], "t_sat": o["t_sat"][-1],
            "diverged": why}


def evaluate_case(problem: SampledProblem, case) -> dict:
    """The objective's parts for a case (the scenario's, or one with the gains of θ): J [rad²],
    the RMS error over all runs, the pooled RMS torque rate [N·m/s], the mean saturated fraction,
    per-run mean square errors, and ``failed`` (why, "" if every run stayed bounded)."""
    prep = prepared(problem)
    runs = [run_once(prep, plant, case, seed) for plant in (problem.plants or (prep.sc.plant,))
            for seed in problem.seeds]
    T = prep.T
    failed = next((r["diverged"] for r in runs if r["diverged"]), "")
    mse = np.array([r["ise"] / T for r in runs])
    J = float(np.mean(mse + problem.effort_weight * np.array([r["effort"] / T for r in runs])))
    rate = math.sqrt(max(np.mean([r["rate_sq"] for r in runs]), 0.0) / T)
    return {"J": J if not failed else math.nan, "rms_rad": math.sqrt(np.mean(mse)) if not failed else math.nan,
            "rate_rms_Nm_per_s": rate if not failed else math.nan,
            "saturated_fraction": float(np.mean([r["t_sat"] for r in runs]) / T), "mse_runs": mse.tolist(),
            "failed": failed}


def evaluate_theta(problem: SampledProblem, theta) -> dict:
    prep = prepared(problem)
    return evaluate_case(problem, sp.apply(prep.case, prep.space, np.asarray(theta, dtype=float)))


def evaluate_batch(job) -> list[dict]:
    """Executor job (plain data): (problem, [θ, ...]) -> one ``evaluate_theta`` dict per θ."""
    problem, thetas = job
    return [evaluate_theta(problem, th) for th in thetas]
