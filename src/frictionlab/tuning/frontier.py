"""The trade-off between tracking and torque rate (``frictionlab tune --frontier``): the case
tuned again under a ladder of RMS torque-rate limits, each point a tuned gain set on the same
sampled objective, with the starting gains, the bandwidth rule and the chosen point beside them.

The limits are FACTORS × the starting gains' RMS torque rate, tuned from the lowest up, each
warm-started at the previous point (feasible for the next, looser limit) with half the main
tune's budget. Written as ``frontier.csv`` and ``frontier.png`` beside ``--out``.
"""

import json
import math
import os
from pathlib import Path

import numpy as np

from ..errors import IntegrationError
from ..files import TMP_PREFIX, atomic_file
from ..tables import write_csv
from . import noisy, search
from . import space as sp

#: Rate limits as factors of the starting gains' RMS torque rate (8 tuned points).
FACTORS = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0)
NO_RESULT = {"rms_rad": math.nan, "rate_rms_Nm_per_s": math.nan, "saturated_fraction": math.nan}
COLUMNS = ("kind", "limit_Nm_per_s", "rms_rad", "torque_rate_rms_Nm_per_s", "saturated_fraction", "status", "gains")


def _row(kind, limit, result, status, gains) -> dict:
    return {"kind": kind, "limit_Nm_per_s": math.nan if limit is None else float(limit),
            "rms_rad": result["rms_rad"], "torque_rate_rms_Nm_per_s": result["rate_rms_Nm_per_s"],
            "saturated_fraction": result["saturated_fraction"], "status": status, "gains": json.dumps(gains)}


def trace(sc, case_name: str, run: dict, *, method: str, plants: tuple, effort_weight: float, Ts: float,
          noise_seeds, max_evals, workers, scheduler, seed: int, say) -> list[dict]:
    """Rows (COLUMNS) of the frontier for the main tune ``run`` (``search.derivative_free_run``'s
    dict): one "frontier" row per limit, then "start", "bandwidth_rule" and "chosen"."""
    problem, space, case = run["problem"], run["space"], run["case"]
    start_rate = run["max_torque_rate"]["start_Nm_per_s"]
    budget = max(2, (max_evals or search.DEFAULT_EVALS) // 2)
    rows, x0 = [], None
    for f in FACTORS:
        R = f * start_rate
        say(f"  frontier: limit {R:.4g} N·m/s ({f:g} x the start's)")
        try:
            r = search.derivative_free_run(sc, method, case_name, params=problem.params, bandwidth=problem.bandwidth,
                                           plants=plants, effort_weight=effort_weight, Ts=Ts, noise_seeds=noise_seeds,
                                           max_torque_rate=R, max_evals=budget, workers=workers, scheduler=scheduler,
                                           seed=seed, say=lambda s: None, x0=x0)
        except IntegrationError as exc:   # nothing within this limit found: a row that says so
            rows.append(_row("frontier", R, NO_RESULT, f"no feasible point: {exc}", {}))
            continue
        x0 = r["theta"]
        rows.append(_row("frontier", R, r["result_after"], r["status"], _gains(space, x0)))
    own = noisy.evaluate_case(problem, case)
    rows.append(_row("start", None, own, "", _gains(space, space.theta0)))
    rows.append(bandwidth_rule(problem, case))
    rows.append(_row("chosen", run["max_torque_rate"]["value"], run["result_after"], run["status"],
                     _gains(space, run["theta"])))
    return rows


def _gains(space, theta) -> dict:
    return dict(zip(space.names, map(float, np.exp(theta))))


def bandwidth_rule(problem, case) -> dict:
    """The best of the bandwidth rule's candidates (``space.bandwidth_candidates``) on the sampled
    objective: the point a user following Gao's rule from the scenario's gains would pick."""
    import tomllib

    bw = sp.make_space(tomllib.loads(problem.scenario_text), case, problem.case, None, bandwidth=True)
    scored = []
    for w in sp.bandwidth_candidates(case):
        th = np.log(w)
        res = noisy.evaluate_case(problem, sp.apply(case, bw, th))
        if math.isfinite(res["J"]):
            scored.append((res["J"], res, th))
    if not scored:
        return _row("bandwidth_rule", None, NO_RESULT, "every candidate diverged", {})
    _, res, th = min(scored, key=lambda s: s[0])
    return _row("bandwidth_rule", None, res, "", _gains(bw, th))


def paths(out: Path) -> tuple[Path, Path]:
    folder = Path(out).parent
    return folder / "frontier.csv", folder / "frontier.png"


def write(rows: list[dict], out: Path) -> tuple[Path, Path]:
    """frontier.csv and frontier.png beside ``out``, each replaced atomically."""
    csv_path, png_path = paths(out)
    tmp = csv_path.parent / f"{TMP_PREFIX}{csv_path.name}.{os.getpid()}.tmp"
    try:
        write_csv(tmp, rows, COLUMNS)
        os.replace(tmp, csv_path)
    finally:
        tmp.unlink(missing_ok=True)
    fig, _ = plot(rows)
    with atomic_file(png_path) as fh:
        fig.savefig(fh, format="png", dpi=120)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return csv_path, png_path


def plot(rows: list[dict]):
    """Tracking RMS against RMS torque rate: the tuned frontier as a line, the three reference
    points marked. Returns (fig, ax)."""
    import matplotlib.pyplot as plt  # the backend is the caller's (the CLI chooses Agg)

    fig, ax = plt.subplots(figsize=(6.4, 4.4), constrained_layout=True)
    fr = sorted((r for r in rows if r["kind"] == "frontier" and math.isfinite(r["rms_rad"])),
                key=lambda r: r["torque_rate_rms_Nm_per_s"])
    ax.plot([r["torque_rate_rms_Nm_per_s"] for r in fr], [1e3 * r["rms_rad"] for r in fr], "o-", color="C0",
            label="tuned under a torque-rate limit")
    marks = {"start": ("s", "C3", "starting gains"), "bandwidth_rule": ("^", "C2", "bandwidth rule (best candidate)"),
             "chosen": ("*", "C1", "chosen (the tuned result)")}
    for r in rows:
        if r["kind"] in marks and math.isfinite(r["rms_rad"]):
            m, c, label = marks[r["kind"]]
            ax.plot(r["torque_rate_rms_Nm_per_s"], 1e3 * r["rms_rad"], m, color=c, ms=12 if m == "*" else 9,
                    label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("RMS torque rate [N·m/s]")
    ax.set_ylabel("tracking RMS on the sampled objective [mrad]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("tracking against torque rate")
    return fig, ax
