"""Stage 3, execute: one function over a batch of plain rows, returning plain rows.

``run_batch`` is what every executor (serial, process pool, Dask) calls; it receives only plain
data (the base scenario's TOML text and the rows) and rebuilds the scenario, the case and its
loop in the worker. CasADi objects never travel (SX does not pickle); ``loop.closed.simulate``
reuses a loop already built in this process for the same case structure.

A draw is applied to the scenario's TOML data before the scenario's own validation
(``scenario.parse_data``), so a bad draw fails with the same message as a bad file. A draw that
fails validation or an integration that fails becomes a ``failed`` row with the error text.
"""

import copy
import functools
import json
import tomllib

import numpy as np

from ... import scenario as scen
from ...errors import ConfigError, IntegrationError
from ...loop.closed import simulate
from ...loop.model_based import ModelBasedCase, simulate_model_based
from ...model.plant import Plant
from ...observers.lugre_known import LuGreObserver

METRICS = ("rms_rad", "max_abs_error_rad", "rms_torque_Nm", "sim_wall_s")


@functools.lru_cache(maxsize=8)
def _base_data(text: str, pin_nominal: bool) -> dict:
    data = tomllib.loads(text)
    if pin_nominal:  # scenario.parse defaults observer/controller m to plant.m: fix them at the nominal m
        m = data.get("plant", {}).get("m", Plant.m)
        for root in ("observers", "controllers"):
            for tab in data.get(root, {}).values():
                tab.setdefault("m", m)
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
    return data


def _model_based_case(ctx: dict, name: str, sc):
    mb = ctx["model_based"][name]
    known = _nominal(ctx["scenario_text"], ctx["pin_nominal"]) if mb["parameters"] == "nominal" else sc
    ctrl = sc.controllers[mb["controller"]]
    return ModelBasedCase(name, LuGreObserver(known.plant.friction, k=float(mb["k"])), kp=ctrl.kp, kd=ctrl.kd,
                          m=known.plant.m, feedforward=mb["feedforward"])


def simulate_row(ctx: dict, row: dict):
    """Build and integrate one run; returns its SimResult (raises ConfigError / IntegrationError)."""
    sc = scen.parse_data(scenario_data(ctx, json.loads(row["overrides"]), row["seed"]))
    name = row["case"]
    if name in ctx["model_based"]:
        return simulate_model_based(sc.plant, sc.reference, _model_based_case(ctx, name, sc), horizon=sc.horizon,
                                    tol=sc.tolerances, actuator=sc.actuator)
    case = sc.case(name)
    if sc.sampling is not None:
        from ...sampled.loop import simulate_scenario_case

        return simulate_scenario_case(sc, case)
    return simulate(sc.plant, sc.reference, case, horizon=sc.horizon, tol=sc.tolerances, actuator=sc.actuator)


def run_row(ctx: dict, row: dict) -> dict:
    out = {**row, "status": "ok", "error": "", **{k: float("nan") for k in METRICS}}
    try:
        res = simulate_row(ctx, row)
    except ConfigError as exc:
        out.update(status="failed", error=f"invalid draw: {exc}")
        return out
    except (IntegrationError, RuntimeError) as exc:
        out.update(status="failed", error=str(exc))
        return out
    out.update({k: float(res.metrics[k]) for k in METRICS[:-1]}, sim_wall_s=float(res.sim_wall_s))
    if row["sample_id"] in ctx["trajectories"]:
        out["_trajectory"] = {k: np.asarray(v) for k, v in res.to_frame().items()}
    return out


def run_batch(job: dict) -> list[dict]:
    """Execute a batch ``{"context": plan.context(spec), "rows": [...]}``; one result row per run."""
    return [run_row(job["context"], row) for row in job["rows"]]
