"""Summary of the robustness preset: the RMS distribution of every case under parameter drift,
and how often each observer loop beats model-based compensation with nominal parameters."""

from pathlib import Path

import numpy as np
import pandas as pd

from ....errors import ConfigError
from .generic import header, markdown_table, stats_section, write_summary

OPTIONS = {"metric": "rms_rad", "baseline": "mb_nominal", "oracle": "mb_true", "runaway": 1.0}


def check(options: dict, cases: list) -> None:
    for key in ("baseline", "oracle"):
        if options[key] not in cases:
            raise ConfigError(f"summary.{key} = {options[key]!r} is invalid: must be one of the spec's cases {cases}")


def paired(table: pd.DataFrame, metric: str) -> pd.DataFrame:
    """``metric`` as a sample × case matrix (NaN where a run failed or is missing)."""
    ok = table[table["status"] == "ok"]
    return ok.pivot(index="sample_id", columns="case", values=metric)


def beats(wide: pd.DataFrame, cases, baseline: str, oracle: str) -> pd.DataFrame:
    """Per case: over the samples where both ran, the fraction with a lower metric than the
    baseline (and the oracle), and the median ratio to the baseline."""
    rows = []
    for c in cases:
        if c in (baseline, oracle) or c not in wide:
            continue
        row = {"case": c}
        for ref in (baseline, oracle):
            both = wide[[c, ref]].dropna() if ref in wide else pd.DataFrame(columns=[c, ref])
            row[f"beats {ref}"] = float((both[c] < both[ref]).mean()) if len(both) else np.nan
            row[f"n ({ref})"] = len(both)
        both = wide[[c, baseline]].dropna() if baseline in wide else pd.DataFrame(columns=[c, baseline])
        row[f"median ratio to {baseline}"] = float((both[c] / both[baseline]).median()) if len(both) else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def drivers(table: pd.DataFrame, axes, cases, metric: str) -> pd.DataFrame:
    """Spearman rank correlation of each case's metric with each drawn parameter."""
    ok = table[table["status"] == "ok"]
    rows = []
    for c in cases:
        sub = ok[ok["case"] == c]
        if len(sub) < 3:
            continue
        rank = sub[[*axes, metric]].rank()
        rows.append({"case": c, **{a: float(rank[a].corr(rank[metric])) for a in axes}})
    return pd.DataFrame(rows)


def findings(stats: pd.DataFrame, beat: pd.DataFrame, baseline: str, metric: str,
             label: str = "model-based, nominal parameters") -> list[str]:
    """Sentences read off the numbers (whichever way they go); ``label`` says what the baseline is."""
    st = stats.set_index("case")
    out = []
    if baseline in st.index and np.isfinite(st.loc[baseline, "median"]):
        b = st.loc[baseline]
        out.append(f"- `{baseline}` ({label}): median {1e3 * b['median']:.3g}, p90 "
                   f"{1e3 * b['p90']:.3g}, worst {1e3 * b['worst']:.3g} m{metric.split('_')[-1]}.")
    for _, r in beat.iterrows():
        share, ratio = r[f"beats {baseline}"], r[f"median ratio to {baseline}"]
        if np.isfinite(share):
            verdict = "wins in most draws" if share > 0.5 else "loses in most draws"
            out.append(f"- `{r['case']}` has a lower {metric} than `{baseline}` in {100 * share:.1f} % of the draws: "
                       f"it {verdict} (median ratio {ratio:.3g}).")
    return out


def _limits(stats: pd.DataFrame, oracle: str, runaway: float):
    """Axis limits that show the loops' spread: the oracle (near zero) and runaway runs are in the
    table, not squeezing the figure."""
    loops = stats[(stats["case"] != oracle) & stats["median"].notna()]
    if not len(loops):
        return None, ""
    lo, hi = 0.5 * float(loops["median"].min()) / 4, min(2 * float(loops["p99"].max()), runaway)
    hidden = stats.loc[(stats["case"] == oracle) & (stats["worst"] < lo), "case"].tolist()
    note = (f"The figures show {lo:.2g} to {hi:.2g}" + (f"; `{oracle}` lies below" if hidden else "")
            + "; the tables cover every run.")
    return (lo, hi), note


def summarise(table, spec: dict, out: Path, options: dict) -> Path:
    from ....plotting import plot_sweep, plt
    from .generic import case_stats

    metric, cases = options["metric"], spec["cases"]
    baseline, oracle = options["baseline"], options["oracle"]
    axes = [a["path"] for a in spec["axes"]]
    lines = header(table, spec)
    lines += ["", f"## `{metric}` per case over the draws", ""] + stats_section(table, cases, metric)
    if len(table):
        stats = case_stats(table, cases, metric)
        limits, note = _limits(stats, oracle, options["runaway"])
        for kind in ("ecdf", "box"):
            fig, _ = plot_sweep(table, metric=metric, kind=kind, cases=cases, limits=limits)
            fig.savefig(out / f"robustness_{kind}.png", dpi=110)
            plt.close(fig)
        lines += ["", "![ECDF](robustness_ecdf.png)", "", "![box](robustness_box.png)"] + (["", note] if note else [])
        wide = paired(table, metric)
        beat = beats(wide, cases, baseline, oracle)
        if len(beat):
            fmt = {c: "{:.1%}" for c in beat.columns if c.startswith("beats")}
            fmt.update({c: "{:.0f}" for c in beat.columns if c.startswith("n (")})
            fmt.update({"case": "`{}`", f"median ratio to {baseline}": "{:.3g}"})
            # A baseline that is one of the scenario's own loops (robustness_drive) is not model-based.
            mb = baseline in (spec.get("model_based") or {})
            lines += ["", (f"## Against model-based compensation (`{baseline}`: nominal parameters, `{oracle}`: the "
                           f"true ones)" if mb else f"## Against `{baseline}` (the baseline) and `{oracle}`"), "",
                      f"Paired by sample: the share of draws in which the case's `{metric}` is lower.", "",
                      markdown_table(beat, fmt)]
            lines += ["", "## What the numbers say", ""] + findings(case_stats(table, cases, metric), beat, baseline,
                                                                    metric, *([] if mb else ["the baseline"]))
            ok = table[table["status"] == "ok"]
            runaway = ok[ok[metric] > options["runaway"]]
            for case, n in runaway.groupby("case").size().items():
                ids = ", ".join(str(i) for i in runaway.loc[runaway["case"] == case, "sample_id"].head(5))
                lines.append(f"- `{case}`: {n} run(s) finished with {metric} > {options['runaway']:g} (the loop ran "
                             f"away; samples {ids}).")
        drv = drivers(table, axes, cases, metric)
        if len(drv):
            lines += ["", f"## Which drift moves `{metric}` (Spearman rank correlation)", "",
                      markdown_table(drv, {**{a: "{:+.2f}" for a in axes}, "case": "`{}`"})]
    return write_summary(out, lines, table)
