"""Stage 3, execute: one function over a batch of plain rows, returning plain rows.

``run_batch`` is what every executor (serial, process pool, Dask) calls; it receives only plain
data (the base scenario's TOML text and the rows) and rebuilds the scenario, the case and its
loop in the worker. CasADi objects never travel (SX does not pickle): a continuous closed loop
runs on ``loop.parametric``'s integrator of its structure, built once per worker process and
reused by every later run of that structure with new parameter values.

A draw is applied to the scenario's TOML data before the scenario's own validation
(``scenario.parse_data``), so a bad draw fails with the same message as a bad file. A draw that
fails validation or an integration that fails becomes a ``failed`` row with the error text; a
run that completes beyond the divergence bound (``loop.result.divergence``) a ``diverged`` row
with its metrics and the reason.
"""

import copy
import dataclasses
import functools
import json
import math
import tomllib

import numpy as np

from ... import scenario as scen
from ...compensators.registry import controller_kind, observer_kind
from ...errors import ConfigError, IntegrationError
from ...loop.closed import simulate
from ...loop.parametric import evaluate, param_vector, structure_of
from ...loop.result import divergence, travel
from ...model.reference import reference_function
from .spec import add_case, alias_definition

METRICS = ("rms_rad", "max_abs_error_rad", "rms_torque_Nm", "sim_wall_s")


@functools.lru_cache(maxsize=8)
def _base_data(text: str, pin_nominal: bool) -> dict:
    data = tomllib.loads(text)
    if pin_nominal:
        # scenario.parse defaults a kind's m (and a model-knowing kind's friction fields) to the
        # run's plant: fix them at the nominal plant's, so a draw changes the plant only
        shared = scen.plant_defaults(scen.parse_data(copy.deepcopy(data)).plant)
        for root, resolve, default in (("observers", observer_kind, "eso"), ("controllers", controller_kind, "pd")):
            for key, tab in data.get(root, {}).items():
                fields = {f.name for f in dataclasses.fields(scen.table_kind(resolve, default, root, key, tab))}
                for k in fields & set(shared):
                    tab.setdefault(k, shared[k])
    return data


@functools.lru_cache(maxsize=8)
def _nominal(text: str, pin_nominal: bool):
    return scen.parse_data(copy.deepcopy(_base_data(text, pin_nominal)))


def scenario_data(ctx: dict, overrides: dict, seed: int) -> dict:
    """The base scenario's TOML data with a run's overrides (dotted paths) written into it."""
    data = copy.deepcopy(_base_data(ctx["scenario_text"], ctx["pin_nominal"]))
    for path, value in overrides.items():
        *tables, key = path.split(".")
        node = data
        for t in tables:
            node = node.setdefault(t, {})
        node[key] = value
    if "sampling" in data and "sampling.seed" not in overrides:
        data["sampling"]["seed"] = seed  # the sampled loop's noise: per run, from the sweep seed
    defs = _definitions(ctx)
    if defs:  # spec-level cases become ordinary tables of this run's scenario
        nominal = scen.plant_defaults(_nominal(ctx["scenario_text"], ctx["pin_nominal"]).plant)
        for name, defn in defs.items():
            add_case(data, name, defn, nominal)
    return data


def _definitions(ctx: dict) -> dict:
    """{case: definition} of the spec-level cases of a worker context (``[define.NAME]`` and the
    ``[model_based.NAME]`` aliases)."""
    return {**{n: alias_definition(mb) for n, mb in ctx.get("model_based", {}).items()}, **ctx.get("defined", {})}


@functools.lru_cache(maxsize=32)
def _travel(reference, horizon) -> float:
    grid = horizon.grid()
    return travel(np.asarray(reference_function(reference).map(grid.size)(grid[None, :])[0]).ravel())


def simulate_row(ctx: dict, row: dict, *, series: bool = False):
    """Build and integrate one run: (metrics dict with METRICS, SimResult or None, why it diverged
    or ""). Continuous closed loops run metrics-only on the process's cached ``loop_function`` of
    their structure unless ``series`` asks for the time series. Raises ConfigError /
    IntegrationError."""
    sc = scen.parse_data(scenario_data(ctx, json.loads(row["overrides"]), row["seed"]))
    name = row["case"]
    kw = {"horizon": sc.horizon, "tol": sc.tolerances, "actuator": sc.actuator}
    case = sc.case(name)
    if sc.sampling is not None:
        from ...sampled.loop import simulate_scenario_case

        res = simulate_scenario_case(sc, case)
    elif series:
        res = simulate(sc.plant, sc.reference, case, **kw)
    else:
        structure = structure_of(case, sc.reference, sc.horizon, sc.tolerances, sc.actuator, outputs=False)
        out, wall, _ = evaluate(structure, param_vector(sc.plant, case, sc.actuator), case=name)
        T = sc.horizon.grid()[-1]  # as tracking_metrics: RMS over the output grid's span
        why = divergence(out["max_abs_e"], _travel(sc.reference, sc.horizon), finite=bool(np.isfinite(out["xf"]).all()))
        return {"rms_rad": math.sqrt(max(out["ise"], 0.0) / T), "max_abs_error_rad": out["max_abs_e"],
                "rms_torque_Nm": math.sqrt(max(out["effort"], 0.0) / T), "sim_wall_s": wall}, None, why
    return {**{k: res.metrics[k] for k in METRICS[:-1]}, "sim_wall_s": res.sim_wall_s}, res, res.divergence()


def run_row(ctx: dict, row: dict) -> dict:
    out = {**row, "status": "ok", "error": "", **{k: float("nan") for k in METRICS}}
    keep = row["sample_id"] in ctx["trajectories"]
    try:
        metrics, res, why = simulate_row(ctx, row, series=keep)
    except ConfigError as exc:
        out.update(status="failed", error=f"invalid draw: {exc}")
        return out
    except (IntegrationError, RuntimeError) as exc:
        out.update(status="failed", error=str(exc))
        return out
    out.update({k: float(v) for k, v in metrics.items()})
    if why:  # a result of the study (kept with its metrics), not an error of the run
        out.update(status="diverged", error=why)
    if keep:
        out["_trajectory"] = {k: np.asarray(v) for k, v in res.to_frame().items()}
    return out


def run_batch(job: dict) -> list[dict]:
    """Execute a batch ``{"context": plan.context(spec), "rows": [...]}``; one result row per run."""
    return [run_row(job["context"], row) for row in job["rows"]]
