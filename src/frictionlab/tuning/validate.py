"""Held-out validation: the case before and after tuning on runs the tuner never saw.

Every run goes through the project's own simulators (``loop.closed.simulate`` and the sampled
loop), not through the tuner's parametric loop, so a tuner bug cannot validate itself:

* ``step``: a smoothed (quintic) 0.5 rad step, 3 s;
* ``sine_0.5rad_0.2Hz`` and ``sine_0.05rad_1Hz``: two amplitudes and frequencies, 10 s and 5 s;
* ``friction_draw_<i>``: the scenario's reference on plants drawn (``draws``) with a seed the
  robust tuner never uses (seed + HELD_OUT_OFFSET);
* ``sampled_10kHz_2^16``: the scenario's reference through the sampled loop at 10 kHz with a
  2^16-count encoder (Euler observer);
* ``noise_seed_<s>`` (with [sampling]): the scenario's own sampled loop (its Ts, discretisation,
  delay, encoder, noise and actuator) with noise seeds the tuner never saw (``noisy.held_out_seeds``).

A run whose RMS rises after tuning is listed as overfitting; a held-out noise seed whose RMS is
more than OVERFIT_FACTOR times the tuned objective's (``flag_overfit``) gets ``overfit: true``.
"""

import dataclasses
import math

from ..errors import ConfigError, IntegrationError
from ..integrate import Horizon
from ..loop.closed import simulate
from ..model.reference import Sine, Step
from ..sampled.loop import simulate_sampled, simulate_scenario_case
from .draws import HELD_OUT_OFFSET, plant_draws
from .noisy import held_out_seeds

HELD_OUT_DRAWS = 4
HELD_OUT_NOISE_SEEDS = 8
#: A held-out noise seed more than 20 % worse than the tuned objective is flagged.
OVERFIT_FACTOR = 1.2
SAMPLED_TS = 1e-4
SAMPLED_COUNTS = 2**16


def held_out_runs(sc, *, seed: int = 0, draws: int = HELD_OUT_DRAWS) -> list[dict]:
    """Plain descriptions of the held-out runs (name, kind, reference, horizon, friction)."""
    dt = sc.horizon.dt_out
    runs = [
        {"name": "step", "reference": Step(amplitude=0.5, t0=0.5, rise=0.2), "horizon": Horizon(3.0, dt)},
        {"name": "sine_0.5rad_0.2Hz", "reference": Sine(amplitude=0.5, frequency=0.2), "horizon": Horizon(10.0, dt)},
        {"name": "sine_0.05rad_1Hz", "reference": Sine(amplitude=0.05, frequency=1.0), "horizon": Horizon(5.0, dt)},
    ]
    for i, plant in enumerate(plant_draws(sc.plant, draws, seed + HELD_OUT_OFFSET)):
        runs.append({"name": f"friction_draw_{i}", "reference": sc.reference, "horizon": sc.horizon, "plant": plant})
    runs.append({"name": "sampled_10kHz_2^16", "reference": sc.reference, "horizon": sc.horizon, "sampled": True})
    if sc.sampling is not None:
        runs += [{"name": f"noise_seed_{s}", "noise_seed": s} for s in held_out_seeds(sc, HELD_OUT_NOISE_SEEDS)]
    return runs


def run_rms(sc, case, run: dict) -> float:
    """RMS tracking error [rad] of one held-out run; NaN when the loop is unstable or diverges."""
    plant = run.get("plant", sc.plant)
    try:
        if "noise_seed" in run:
            res = simulate_scenario_case(dataclasses.replace(sc, sampling=dataclasses.replace(
                sc.sampling, seed=run["noise_seed"])), case)
        elif run.get("sampled"):
            res = simulate_sampled(plant, run["reference"], case, Ts=SAMPLED_TS, horizon=run["horizon"],
                                   encoder_counts=SAMPLED_COUNTS, actuator=sc.actuator)
        else:
            res = simulate(plant, run["reference"], case, horizon=run["horizon"], tol=sc.tolerances,
                           actuator=sc.actuator)
    except (ConfigError, IntegrationError):
        return math.nan
    return res.metrics["rms_rad"]


def validate(sc, before, after, *, seed: int = 0) -> dict:
    """{run name: {"before": rms, "after": rms}} over the held-out runs [rad]."""
    return {r["name"]: {"before": run_rms(sc, before, r), "after": run_rms(sc, after, r)}
            for r in held_out_runs(sc, seed=seed)}


def overfitting(validation: dict) -> list[str]:
    """Held-out runs whose RMS rose after tuning (or that went unstable)."""
    return [name for name, v in validation.items()
            if not (v["after"] <= v["before"]) and not math.isnan(v["before"])]


def flag_overfit(validation: dict, tuned_rms: float) -> dict:
    """Set ``overfit`` on every held-out noise seed: true where its RMS after tuning exceeds
    OVERFIT_FACTOR × ``tuned_rms`` [rad] (the tuned objective's RMS) or the run failed."""
    for name, v in validation.items():
        if name.startswith("noise_seed_"):
            v["overfit"] = not v["after"] <= OVERFIT_FACTOR * tuned_rms
    return validation
