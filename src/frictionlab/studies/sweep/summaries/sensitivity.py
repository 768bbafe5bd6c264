"""Summary of a Saltelli sweep (the sensitivity preset): Sobol indices of each case's metric.

First-order S1 (the share of the metric's variance one input explains alone) and total ST (its
share with every interaction it takes part in), with SALib's bootstrap confidence intervals;
``sobol.csv`` holds them, ``sobol.png`` draws them. A failed or missing run stops the summary
with the sample ids (``sobol.SobolError``): SALib's estimators need the complete matrix.
"""

from pathlib import Path

import numpy as np

from ..sobol import analyse
from .generic import header, markdown_table, stats_section, write_summary

OPTIONS = {"metric": "rms_rad", "num_resamples": 1000, "conf_level": 0.95}


def indices(table, spec: dict, options: dict, *, log: bool = False) -> list[dict]:
    """One row per case × input: case, metric, input, S1, S1_conf, ST, ST_conf (raises SobolError)."""
    rows = []
    name = f"log {options['metric']}" if log else options["metric"]
    for case in spec["cases"]:
        rows += [{"case": case, "metric": name, **r} for r in analyse(
            table, spec, case, metric=options["metric"], log=log, num_resamples=options["num_resamples"],
            conf_level=options["conf_level"], seed=spec["seed"])]
    return rows


def plot_indices(rows: list[dict], *, conf_level: float = 0.95):
    """S1 and ST bars with their confidence intervals, one panel per case. Returns (fig, axes)."""
    from ....plotting import plt

    cases = list(dict.fromkeys(r["case"] for r in rows))
    fig, axes = plt.subplots(1, len(cases), figsize=(4.2 * len(cases), 4), sharey=True, constrained_layout=True,
                             squeeze=False)
    for ax, case in zip(axes[0], cases):
        sub = [r for r in rows if r["case"] == case]
        x = np.arange(len(sub))
        for off, key, label in ((-0.2, "S1", "first order S1"), (0.2, "ST", "total ST")):
            ax.bar(x + off, [r[key] for r in sub], 0.4, yerr=[r[f"{key}_conf"] for r in sub], capsize=3, label=label)
        ax.set_xticks(x, [r["input"].split(".")[-1] for r in sub], rotation=30, ha="right")
        ax.axhline(0, color="0.5", lw=0.6)
        ax.set_title(case)
    axes[0][0].set_ylabel(f"Sobol index ({100 * conf_level:g} % CI)")
    axes[0][0].legend(fontsize=8)
    return fig, axes


def summarise(table, spec: dict, out: Path, options: dict) -> Path:
    from ....extras import require
    from ....plotting import plt
    from ....tables import write_csv

    require("sobol", "the sensitivity summary (Sobol indices)")
    metric = options["metric"]
    rows = indices(table, spec, options)  # refuses an incomplete matrix before anything is written
    logs = indices(table, spec, options, log=True)
    write_csv(out / "sobol.csv", rows + logs, ("case", "metric", "input", "S1", "S1_conf", "ST", "ST_conf"))
    for rs, name in ((rows, "sobol.png"), (logs, "sobol_log.png")):
        fig, _ = plot_indices(rs, conf_level=options["conf_level"])
        fig.suptitle(f"Sobol indices of {rs[0]['metric']}")
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
    d = len(spec["axes"])
    lines = header(table, spec)
    lines += ["", f"Saltelli design: N = {spec['draws']} base points, {d} inputs, N·(D + 2) = "
              f"{spec['draws'] * (d + 2)} samples per case (second order not computed). Indices of `{metric}` "
              f"from `SALib.analyze.sobol` with {options['num_resamples']} bootstrap resamples, "
              f"{100 * options['conf_level']:g} % confidence intervals (±).", "",
              "## Inputs", ""]
    for a in spec["axes"]:
        rng = (f"values {a['values']}" if a.get("values") is not None
               else f"[{a['lo']:.4g}, {a['hi']:.4g}] {a['distribution']}")
        writes = ("; writes " + ", ".join(f"`{t}` = {n:g}·k^{p:g}" for t, p, n in a["scales"])) if a.get("scales") else ""
        lines.append(f"- `{a['path']}`: {rng}{writes}")
    lines += ["", "## Sobol indices", "", markdown_table(_frame(rows), {
        "case": "`{}`", "input": "`{}`", "S1": "{:.3f}", "S1_conf": "± {:.3f}", "ST": "{:.3f}", "ST_conf": "± {:.3f}"}),
        "", "![Sobol indices](sobol.png)", "", "## What the indices say", ""] + findings(rows)
    lines += ["", f"## Sobol indices of log {metric}", "",
              f"The RMS spans orders of magnitude over these ranges, so its variance is dominated by the worst "
              f"samples; the indices of log {metric} weigh a factor change the same everywhere:", "",
              markdown_table(_frame(logs), {"case": "`{}`", "input": "`{}`", "S1": "{:.3f}", "S1_conf": "± {:.3f}",
                                            "ST": "{:.3f}", "ST_conf": "± {:.3f}"}),
              "", "![Sobol indices of the log](sobol_log.png)", ""] + findings(logs)
    lines += ["", f"## `{metric}` per case over the samples", ""] + stats_section(table, spec["cases"], metric)
    return write_summary(out, lines)


def _frame(rows):
    import pandas as pd

    return pd.DataFrame(rows, columns=["case", "input", "S1", "S1_conf", "ST", "ST_conf"])


def findings(rows: list[dict]) -> list[str]:
    """Per case: the inputs ranked by ST, which ones are negligible, how much is interaction."""
    out = []
    for case in dict.fromkeys(r["case"] for r in rows):
        sub = sorted((r for r in rows if r["case"] == case), key=lambda r: -r["ST"])
        top = ", ".join(f"`{r['input']}` (ST {r['ST']:.2f} ± {r['ST_conf']:.2f}, S1 {r['S1']:.2f})" for r in sub[:2])
        small = [f"`{r['input']}`" for r in sub if r["ST"] + r["ST_conf"] < 0.05]
        s1 = sum(r["S1"] for r in sub)
        text = f"- `{case}`: driven by {top}; sum of S1 = {s1:.2f}"
        if s1 < 0.9:
            text += " (interactions carry the rest)"
        elif s1 <= 1.1:
            text += " (nearly additive)"
        else:  # first-order indices cannot sum above 1: sampling error at this N
            text += " (above 1: not converged at this sample size; increase design.draws)"
        if small:
            text += f"; negligible (ST + CI < 0.05): {', '.join(small)}"
        out.append(text + ".")
    return out
