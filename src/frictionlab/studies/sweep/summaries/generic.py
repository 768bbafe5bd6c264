"""The default summary: per case, how many runs, how many failed or diverged, the RMS distribution."""

from pathlib import Path

import numpy as np
import pandas as pd

from .... import tables

OPTIONS = {"metric": "rms_rad"}


def case_stats(table: pd.DataFrame, cases, metric: str = "rms_rad") -> pd.DataFrame:
    """Per case: runs, ok, failed, median, p90, p99, worst of ``metric`` over the ok runs, diverged."""
    rows = []
    for case in cases:
        sub = table[table["case"] == case]
        ok = sub.loc[sub["status"] == "ok", metric].to_numpy(dtype=float)
        q = np.quantile(ok, [0.5, 0.9, 0.99]) if ok.size else [np.nan] * 3
        diverged = int((sub["status"] == "diverged").sum())
        rows.append({"case": case, "runs": len(sub), "ok": int(ok.size), "failed": int(len(sub) - ok.size - diverged),
                     "median": q[0], "p90": q[1], "p99": q[2], "worst": ok.max() if ok.size else np.nan,
                     "diverged": diverged})
    # the columns also without cases (a sweep summarised before its first batch is stored)
    return pd.DataFrame(rows, columns=["case", "runs", "ok", "failed", "median", "p90", "p99", "worst", "diverged"])


def markdown_table(df: pd.DataFrame, formats: dict) -> str:
    """``df`` as the summaries write it (``tables.markdown_table``): format strings per column, a
    number without one as Python prints it, NaN as "-"."""
    return tables.markdown_table(df, None, formats, default="{}", nan="-")


def failures(table: pd.DataFrame, limit: int = 10, *, status: str = "failed") -> list[str]:
    bad = table[table["status"] == status]
    lines = [f"- sample {r.sample_id}, `{r.case}` (`{r.run_id}`): {r.error}" for r in bad.head(limit).itertuples()]
    if len(bad) > limit:
        lines.append(f"- ... and {len(bad) - limit} more (`status == '{status}'` in the table)")
    return lines


def header(table: pd.DataFrame, spec: dict) -> list[str]:
    adjusted = table.drop_duplicates("sample_id")["adjusted"].astype(bool).sum() if len(table) else 0
    axes = ", ".join(f"`{a['path']}`" for a in spec["axes"])
    lines = [f"# Sweep `{spec['name']}`", "", spec.get("description", ""), "",
             f"Base scenario `{spec['scenario']}`; design {spec['design']}"
             + (f", {spec['draws']} draws" if spec.get("draws") else "") + f", seed {spec['seed']}; axes {axes}; "
             f"{len(table)} runs stored, {_count(table, 'failed')} failed, {_count(table, 'diverged')} diverged. "
             f"Spec hash `{spec['hash'][:12]}`."]
    if adjusted:
        lines += ["", f"{adjusted} samples drew Fc > Fs; rule `on_invariant = \"{spec['on_invariant']}\"`"
                  + (" set Fc = Fs for them (column `adjusted`)." if spec["on_invariant"] == "clip" else ".")]
    return lines


def stats_section(table, cases, metric) -> list[str]:
    st = case_stats(table, cases, metric)
    for c in ("median", "p90", "p99", "worst"):
        st[c] = st[c] * 1e3
    st = st.rename(columns={c: f"{c} [m{metric.split('_')[-1]}]" for c in ("median", "p90", "p99", "worst")})
    fmt = {c: "{:.4g}" for c in st.columns if "[" in c}
    fmt["case"] = "`{}`"
    return [markdown_table(st, fmt)]


def summarise(table, spec: dict, out: Path, options: dict) -> Path:
    from ....plotting import plot_sweep, plt

    metric, cases = options["metric"], spec["cases"]
    lines = header(table, spec) + ["", f"## `{metric}` per case", ""] + stats_section(table, cases, metric)
    if len(table):
        fig, _ = plot_sweep(table, metric=metric, kind="ecdf")
        fig.savefig(out / "ecdf.png", dpi=110)
        plt.close(fig)
        lines += ["", "![ECDF](ecdf.png)"]
    return write_summary(out, lines, table)


def write_summary(out: Path, lines: list[str], table: pd.DataFrame | None = None) -> Path:
    """Write ``out/summary.md`` from ``lines``, with the failed and diverged runs of ``table`` (if
    given) last."""
    for status in ("failed", "diverged"):
        listed = failures(table, status=status) if table is not None and len(table) else []
        if listed:
            lines = lines + ["", f"## {status.capitalize()} runs", ""] + listed
    path = out / "summary.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _count(table: pd.DataFrame, status: str) -> int:
    return int((table["status"] == status).sum()) if len(table) else 0
