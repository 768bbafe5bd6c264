"""The independent runs of ``frictionlab reproduce`` as sweep-engine plans, on one process pool.

``reproduce`` is a client of the sweep engine (docs/sweep.md): each study below is a list of plain
plan rows (run_id, sample_id, case, seed, overrides) over a base scenario's TOML text, executed
by ``studies.sweep.execute.run_batch`` through ``studies.sweep.executors`` (serial or one local
process pool for everything), and read back as rows. What is not a closed-loop run (the
optimal-control ladder and frontier, whose frontier warm-starts from limit to limit) travels on
the same pool as a *call job*: ``{"call": "module:function", "args": [...]}``.

Studies planned here: the sensitivity variants (one unstated choice changed at a time), the
sampled-loop study (rate × encoder counts), the explanation sweep of its two odd rows, and a
small draw of the robustness preset. Numbers are those of a serial run, whatever the executor
(the rows carry everything; nothing depends on the worker or the order).
"""

import hashlib
import importlib
import json
import math
import os
import threading
import time
import tomllib

from .sweep import executors
from .sweep.execute import run_batch
from .sweep.planning import run_id

ROWS_PER_JOB = 4   # small batches: the pool balances ~150 runs of 0.05-1 s each; a task costs ~0.25 ms


def run_job(job: dict) -> dict:
    """A pool job: a batch of plan rows (``run_batch``) or a call job (``{"call", "args"}``).
    Returns {"result", "cpu_s"}: the worker's CPU time for the job, so a report can tell its cost
    from the wall time a loaded machine gives it."""
    t = time.process_time()
    if "call" in job:
        module, name = job["call"].split(":")
        result = getattr(importlib.import_module(module), name)(*job["args"])
    else:
        result = run_batch(job)
    return {"result": result, "cpu_s": time.process_time() - t}


def executor(workers: int | None = None):
    """One executor for the whole report: serial for 1 worker, else a process pool (default: all cores)."""
    workers = workers or os.cpu_count() or 1
    return executors.Serial(fn=run_job) if workers == 1 else executors.Pool(workers, fn=run_job)


class Running:
    """Jobs running on the executor in a background thread (the main thread meanwhile integrates
    the cases and draws the figures); ``result(i)`` waits for job i."""

    def __init__(self, jobs: list, workers: int | None = None):
        self.jobs, self.results, self.error, self.done_at, self.cpu_s = jobs, {}, None, {}, {}
        self._t0, self._clock = time.perf_counter(), time.perf_counter
        self._ex = executor(workers)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        try:
            for i, out in self._ex.run(self.jobs):
                tag = self.jobs[i].get("tag", "")
                self.results[i] = out["result"]
                self.done_at[tag] = self._clock() - self._t0
                self.cpu_s[tag] = self.cpu_s.get(tag, 0.0) + out["cpu_s"]
        except BaseException as exc:  # re-raised in the main thread by wait()
            self.error = exc

    def wait(self) -> dict:
        self._thread.join()
        if self.error is not None:
            raise self.error
        return self.results

    @property
    def label(self) -> str:
        return self._ex.label


def context(text: str, model_based: dict | None = None) -> dict:
    """The engine's worker context for a base scenario text (the case's m as the scenario says:
    no plant.m is varied here, so nothing needs pinning)."""
    return {"scenario_text": text, "pin_nominal": False, "model_based": model_based or {}, "trajectories": []}


def horizon_overrides(sc) -> dict:
    """The horizon of ``sc`` as overrides of its source text (``--t-end`` replaces sc.horizon only)."""
    from .. import scenario as scen

    base = scen.parse(sc.source).horizon
    return {} if base == sc.horizon else {"horizon.t_end": sc.horizon.t_end, "horizon.dt_out": sc.horizon.dt_out}


def plan_rows(text: str, runs: list[tuple[str, dict, dict]], *, seed: int = 0) -> list[dict]:
    """Plan rows for (case, overrides, extra columns) over base scenario ``text``: sample_id is the
    index, run_id the engine's hash of the inputs."""
    sha = hashlib.sha256(text.encode()).hexdigest()
    return [{**extra, "run_id": run_id(sha, {"kind": "scenario", "name": case}, over, seed, False), "sample_id": i,
             "case": case, "seed": seed, "overrides": json.dumps(over, sort_keys=True)}
            for i, (case, over, extra) in enumerate(runs)]


def jobs_of(ctx: dict, rows: list[dict], tag: str, size: int = ROWS_PER_JOB) -> list[dict]:
    return [{"context": ctx, "rows": rows[i:i + size], "tag": tag} for i in range(0, len(rows), size)]


def collect(jobs: list[dict], results: dict, tag: str) -> list[dict]:
    """The result rows of every job tagged ``tag``, in plan order."""
    rows = [r for i, job in enumerate(jobs) if job.get("tag") == tag for r in results[i]]
    return sorted(rows, key=lambda r: r["sample_id"])


def _case_tables(text: str) -> dict:
    """{case name: (observer table or None, controller table)} from a scenario's TOML text."""
    data = tomllib.loads(text)
    return {c["name"]: (None if c.get("observer", "none") == "none" else c["observer"], c["controller"])
            for c in data.get("cases", [])}


# ----------------------------------------------------------------------------- sensitivity
def variant_overrides(sc, tables: dict, case: str, parameter: str, value) -> dict:
    """The overrides that change one unstated choice of ``case`` (as ``reproduce._variant``)."""
    obs_name, ctrl_name = tables[case]
    obs = sc.observers[obs_name] if obs_name else None
    o, c = f"observers.{obs_name}", f"controllers.{ctrl_name}"
    if parameter == "eps":  # the linear zone of every fal in the loop (observer and NPD alike)
        return {f"{c}.eps": value, **({f"{o}.eps": value} if obs else {})}
    if parameter in ("l1", "l2", "l3"):
        return {f"{o}.{parameter}": getattr(obs, parameter) * value}
    if parameter == "l_all":
        return {f"{o}.{g}": getattr(obs, g) * value for g in ("l1", "l2", "l3")}
    if parameter == "bandwidth":
        return {f"{o}.l{j}": getattr(obs, f"l{j}") * value**j for j in (1, 2, 3)}
    if parameter == "feedforward":
        return {f"{c}.feedforward": value}
    if parameter == "horizon":
        return {"horizon.t_end": value}
    raise ValueError(parameter)


def sensitivity_plan(sc) -> list[dict]:
    from .reproduce import sensitivity_plan as variants

    tables, hz = _case_tables(sc.source), horizon_overrides(sc)
    runs = []
    for parameter, value, base in variants(sc):
        over = {**hz, **variant_overrides(sc, tables, base.name, parameter, value)}
        if parameter == "horizon":
            over["horizon.dt_out"] = sc.horizon.dt_out
        runs.append((base.name, over, {"parameter": parameter, "value": value}))
    return plan_rows(sc.source, runs)


def sensitivity_rows(rows: list[dict]) -> list[dict]:
    from .reproduce import PAPER_RMS

    out = []
    for r in rows:
        _check(r)
        paper = PAPER_RMS[r["case"]]
        out.append({"parameter": r["parameter"], "value": r["value"], "case": r["case"], "rms_rad": r["rms_rad"],
                    "paper_rms_rad": paper, "ratio": r["rms_rad"] / paper})
    return out


def _check(r: dict) -> None:
    if r["status"] != "ok":
        from ..errors import IntegrationError

        raise IntegrationError(f"reproduce: run {r['case']} ({r['overrides']}) failed: {r['error']}", case=r["case"])


# ----------------------------------------------------------------------------- sampled loop
SAMPLING_RATES_HZ = (1000, 2000, 5000, 10000)
SAMPLING_COUNTS = (2**12, 2**16, 2**20)


def sampled_text(sc) -> str:
    """The scenario's text with a [sampling] table (the sampled study's defaults) if it has none."""
    if sc.sampling is not None:
        return sc.source
    return sc.source.rstrip() + '\n\n[sampling]  # added by reproduce: the sampled-loop study\nTs = 0.001\n'


def sampling_plan(sc, points, *, tag_extra=None) -> list[dict]:
    """Rows of the sampled loop for points (case, rate_hz, counts, discretisation, noise_std, seed[,
    delay]); noise_std / seed None: the scenario's (the study's default: no noise, seed 0); delay
    (one-sample computation delay) default: the scenario's."""
    smp = sc.sampling
    base_seed = smp.seed if smp is not None else 0
    hz, runs = horizon_overrides(sc), []
    for case, rate, counts, disc, noise, seed, *delay in points:
        seed = base_seed if seed is None else seed
        over = {**hz, "sampling.Ts": 1.0 / rate, "sampling.encoder_counts": counts, "sampling.discretisation": disc,
                "sampling.seed": seed}
        if delay:
            over["sampling.delay"] = delay[0]
        if noise is not None:
            over["sampling.noise_std"] = noise
        runs.append((case, over, {"rate_hz": rate, "encoder_counts": counts, "discretisation": disc, "noise_seed": seed,
                                  "delay": bool(delay[0]) if delay else bool(smp and smp.delay),
                                  "noise_std": noise if noise is not None else (smp.noise_std if smp else 0.0)}))
    return plan_rows(sampled_text(sc), runs, seed=base_seed)


def study_points(cases) -> list[tuple]:
    return [(c, rate, n, "euler", None, None) for c in cases for rate in SAMPLING_RATES_HZ for n in SAMPLING_COUNTS]


def study_rows(sc, rows: list[dict], continuous: dict) -> list[dict]:
    """Engine rows as ``sampled.study.run_sampling_study`` rows (continuous: {case: RMS})."""
    from ..sampled.loop import encoder_step

    out = []
    for r in rows:
        case = sc.case(r["case"])
        status = "ok" if r["status"] == "ok" else (
            "unstable: " + r["error"].removeprefix("invalid draw: ") if r["error"].startswith("invalid draw:")
            else "diverged: " + r["error"])
        out.append({"case": r["case"], "observer": case.observer_label, "controller": case.controller_label,
                    "discretisation": r["discretisation"], "rate_hz": r["rate_hz"], "Ts_s": 1.0 / r["rate_hz"],
                    "encoder_counts": r["encoder_counts"], "encoder_step_rad": encoder_step(r["encoder_counts"]),
                    "delay": r["delay"], "noise_std_rad": r["noise_std"], "noise_seed": r["noise_seed"], "rms_rad": r["rms_rad"], "max_abs_error_rad": r["max_abs_error_rad"],
                    "rms_torque_Nm": r["rms_torque_Nm"], "rms_continuous_rad": continuous.get(r["case"], math.nan),
                    "status": status, "sim_wall_s": r["sim_wall_s"]})
    return out


# ----------------------------------------------------------------------------- robustness
ROBUSTNESS_DRAWS = 8   # the preview: ~7 CPU-s of the report (16 draws cost 14 CPU-s on the compiled loops)


def robustness_plan(sc, draws: int = ROBUSTNESS_DRAWS):
    """The robustness preset at ``draws`` draws: (spec, context, rows). The preset's base scenario
    (paper) on this report's horizon."""
    from .sweep.planning import context as spec_context
    from .sweep.planning import plan
    from .sweep.spec import load

    spec = load("robustness", draws=draws)
    rows = plan(spec)
    hz = horizon_overrides(sc)
    if hz:
        for r in rows:
            r["overrides"] = json.dumps({**json.loads(r["overrides"]), **hz}, sort_keys=True)
    return spec, spec_context(spec), rows


def robustness_summary(spec, rows: list[dict], out) -> dict:
    """Write ``out/summary.md`` and figures with the preset's summariser; return its key tables."""
    import pandas as pd

    from .sweep.summaries import options
    from .sweep.summaries import robustness as summ
    from .sweep.summaries.generic import case_stats

    out.mkdir(parents=True, exist_ok=True)
    table = pd.DataFrame([{k: v for k, v in r.items() if not k.startswith("_")} for r in rows])
    d = spec.to_dict()
    opts = options(d["summary"])
    summ.summarise(table, d, out, opts)
    wide = summ.paired(table, opts["metric"])
    stats = case_stats(table, d["cases"], opts["metric"])
    beats = summ.beats(wide, d["cases"], opts["baseline"], opts["oracle"])
    return {"stats": stats, "beats": beats, "findings": summ.findings(stats, beats, opts["baseline"], opts["metric"]),
            "failed": int((table["status"] != "ok").sum()), "runs": len(table), "options": opts}


# ----------------------------------------------------------------------------- compensators
def compensator_plan(sc, robustness_rows: list[dict]):
    """The comparison's cases (``reproduce.COMPENSATOR_CASES``) over the robustness preview's draws:
    (context, rows). The same draws: each sample's plant values (the preview's overrides, less its
    horizon) on the comparison's text, under the preset's pin_nominal (the kinds keep the nominal
    m and friction fields)."""
    from .reproduce import COMPENSATOR_CASES, compensator_text

    text, hz = compensator_text(sc), horizon_overrides(sc)
    draws = {}
    for r in robustness_rows:
        over = {k: v for k, v in json.loads(r["overrides"]).items() if not k.startswith("horizon.")}
        draws.setdefault(r["sample_id"], over)
    runs = [(case, {**over, **hz}, {"draw": sid}) for sid, over in sorted(draws.items())
            for case, *_ in COMPENSATOR_CASES]
    return {**context(text), "pin_nominal": True}, plan_rows(text, runs)
