"""Stage 2, the plan: every run as a plain row, fixed before anything runs.

A sample is one point of the design (sample_id 0..n-1); a run is a sample × a case. Each row
holds run_id (a hash of the base scenario, the case definition, the overrides and the seed, so it
is stable across reruns and machines), sample_id, case, seed (from the sweep seed and the
sample id only: never from the worker or the batch), every axis value under its dotted name,
the exact overrides applied to the scenario (JSON) and ``adjusted`` (the invariant rule's record).

The invariant rule (spec key ``on_invariant``) for draws with Fc > Fs, which LuGre forbids:
"clip" sets Fc = Fs for that sample (friction without a Stribeck dip) and records
"friction.Fc 0.41 -> 0.38 (Fc <= Fs)" in ``adjusted``; "fail" leaves the draw as it is, so the
run becomes a ``failed`` row carrying LuGre's own error. No draw is ever dropped.
"""

import dataclasses
import hashlib
import itertools
import json
import tomllib

import numpy as np
from scipy.stats import qmc

from ...model.friction import LuGre
from .spec import SweepSpec


def unit_samples(kind: str, n: int, d: int, seed: int) -> np.ndarray:
    """n points in [0, 1)^d from the seeded design (random, lhs or sobol); for "saltelli", SALib's
    Saltelli matrix of n base points without second order: n·(d + 2) rows, in the order
    ``SALib.analyze.sobol.analyze`` expects (studies/sweep/sobol.py)."""
    if kind == "saltelli":
        from SALib.sample import sobol as saltelli

        problem = {"num_vars": d, "names": [f"u{j}" for j in range(d)], "bounds": [[0.0, 1.0]] * d}
        return saltelli.sample(problem, n, calc_second_order=False, scramble=True, seed=seed)
    rng = np.random.default_rng(seed)
    if kind == "random":
        return rng.random((n, d))
    if kind == "lhs":
        return qmc.LatinHypercube(d, rng=rng).random(n)
    if kind == "sobol":
        return qmc.Sobol(d, scramble=True, rng=rng).random(n)
    raise ValueError(kind)


def _from_unit(axis, u: np.ndarray) -> list:
    if axis.values is not None:
        idx = np.minimum((u * len(axis.values)).astype(int), len(axis.values) - 1)
        return [axis.values[i] for i in idx]
    if axis.distribution == "loguniform":
        x = axis.lo * (axis.hi / axis.lo) ** u
    else:
        x = axis.lo + u * (axis.hi - axis.lo)
    return [int(round(v)) for v in x] if axis.integer else [float(v) for v in x]


def _levels(axis) -> list:
    if axis.values is not None:
        return list(axis.values)
    space = np.geomspace if axis.distribution == "loguniform" else np.linspace
    x = space(axis.lo, axis.hi, axis.levels)
    return [int(round(v)) for v in x] if axis.integer else [float(v) for v in x]


def samples(spec: SweepSpec) -> list[dict]:
    """The design's points as {dotted path: value}, one dict per sample id."""
    if spec.design == "grid":
        return [dict(zip([a.path for a in spec.axes], point))
                for point in itertools.product(*[_levels(a) for a in spec.axes])]
    u = unit_samples(spec.design, spec.draws, len(spec.axes), spec.seed)
    cols = [_from_unit(a, u[:, j]) for j, a in enumerate(spec.axes)]
    return [{a.path: cols[j][i] for j, a in enumerate(spec.axes)} for i in range(len(u))]


def expand_derived(spec: SweepSpec, overrides: dict) -> dict:
    """Replace each derived axis ``scale.<name>`` = k by the fields it writes (nominal·k^power)."""
    out = dict(overrides)
    for a in spec.axes:
        if a.scales and a.path in out:
            k = out.pop(a.path)
            for target, power, nominal in a.scales:
                out[target] = nominal * k ** power
    return out


def run_seed(sweep_seed: int, sample_id: int) -> int:
    """A run's seed: from the sweep seed and the sample id alone (numpy SeedSequence spawn key)."""
    return int(np.random.SeedSequence(sweep_seed, spawn_key=(sample_id,)).generate_state(1, np.uint32)[0])


def _invariants(spec: SweepSpec, friction: dict, point: dict) -> tuple[dict, str]:
    fc = point.get("friction.Fc", friction.get("Fc", LuGre.Fc))
    fs = point.get("friction.Fs", friction.get("Fs", LuGre.Fs))
    if spec.on_invariant == "clip" and isinstance(fc, int | float) and isinstance(fs, int | float) and fc > fs:
        return {**point, "friction.Fc": fs}, f"friction.Fc {fc:.6g} -> {fs:.6g} (Fc <= Fs)"
    return dict(point), ""


def _case_def(spec: SweepSpec, case: str) -> dict:
    for mb in spec.model_based:   # the alias keeps the run ids of stores written before it was one
        if mb.name == case:
            return {"kind": "model_based", **dataclasses.asdict(mb)}
    defined = dict(spec.defined)
    if case in defined:
        return {"kind": "defined", "name": case, **defined[case]}
    return {"kind": "scenario", "name": case}


def run_id(scenario_sha: str, case_def: dict, overrides: dict, seed: int, pin: bool) -> str:
    key = json.dumps({"scenario": scenario_sha, "case": case_def, "overrides": overrides, "seed": seed, "pin": pin},
                     sort_keys=True)
    return hashlib.sha256(key.encode()).hexdigest()[:20]


def plan(spec: SweepSpec, cases=None) -> list[dict]:
    """Every run of the spec (or of ``cases``), sample-major: one row per sample × case."""
    scenario_sha = hashlib.sha256(spec.scenario_text.encode()).hexdigest()
    friction, rows = tomllib.loads(spec.scenario_text).get("friction", {}), []
    for sample_id, point in enumerate(samples(spec)):
        overrides, adjusted = _invariants(spec, friction, point)
        seed = run_seed(spec.seed, sample_id)
        applied = expand_derived(spec, overrides)
        for case in (cases or spec.cases):
            rows.append({"run_id": run_id(scenario_sha, _case_def(spec, case), applied, seed, spec.pin_nominal),
                         "sample_id": sample_id, "case": case, "seed": seed, **{p: overrides[p] for p in point}, "adjusted": adjusted,
                         "overrides": json.dumps(applied, sort_keys=True)})
    return rows


def context(spec: SweepSpec) -> dict:
    """What a worker needs besides the rows, as plain data (it rebuilds everything else)."""
    return {"scenario_text": spec.scenario_text, "pin_nominal": spec.pin_nominal,
            "model_based": {m.name: dataclasses.asdict(m) for m in spec.model_based},
            "defined": dict(spec.defined),
            "trajectories": list(spec.trajectories)}
