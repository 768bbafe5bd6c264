"""Held-out validation: the case before and after tuning on runs the tuner never saw.

Every run goes through the project's own simulators (``loop.closed.simulate`` and the sampled
loop), not through the tuner's parametric loop, so a tuner bug cannot validate itself:

* ``step``: a smoothed (quintic) 0.5 rad step, 3 s;
* ``sine_0.5rad_0.2Hz`` and ``sine_0.05rad_1Hz``: two amplitudes and frequencies, 10 s and 5 s;
* ``friction_draw_<i>``: the scenario's reference on plants drawn (``draws``) with a seed the
  robust tuner never uses (seed + HELD_OUT_OFFSET);
* ``sampled_10kHz_2^16``: the scenario's reference through the sampled loop at 10 kHz with a
  2^16-count encoder (Euler observer).

A run whose RMS rises after tuning is flagged as overfitting.
"""

import math

from ..errors import ConfigError, IntegrationError
from ..integrate import Horizon
from ..loop.closed import simulate
from ..model.reference import Sine, Step
from ..sampled.loop import simulate_sampled
from .draws import HELD_OUT_OFFSET, plant_draws

HELD_OUT_DRAWS = 4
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
    return runs


def run_rms(sc, case, run: dict) -> float:
    """RMS tracking error [rad] of one held-out run; NaN when the loop is unstable or diverges."""
    plant = run.get("plant", sc.plant)
    try:
        if run.get("sampled"):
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
