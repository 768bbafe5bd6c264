"""Tables the reports write: Markdown for report.md and summary.md, CSV beside them.

One formatter serves the reproduction report, the sweep summaries, the sampled-loop study and the
tuning section, so a table looks the same wherever it is printed.
"""

import csv
import math
from pathlib import Path


def markdown_table(rows, columns=None, formats=None, *, default: str = "{:.4g}", nan: str | None = None) -> str:
    """A Markdown table of ``rows`` (dicts, or a pandas DataFrame) in ``columns`` (default: the
    frame's columns).

    formats: column -> format string (``"{:.3f}"``) or callable for that column's cells; a float
    without one is written with ``default`` and anything else with ``str``; a missing cell is
    empty; nan: the text of a NaN cell (None: formatted like any float).
    """
    formats = formats or {}
    if hasattr(rows, "iterrows"):  # a DataFrame: its rows as Series, in its column order
        columns = list(rows.columns) if columns is None else columns
        rows = [r for _, r in rows.iterrows()]

    def cell(r, c):
        v = r.get(c, "")
        if nan is not None and isinstance(v, float) and math.isnan(v):
            return nan
        f = formats.get(c)
        if f is not None and not (isinstance(v, str) and v == ""):
            return f(v) if callable(f) else f.format(v)
        return default.format(v) if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(r, c) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def write_csv(path: Path, rows: list[dict], columns) -> None:
    """``rows`` as CSV in ``columns`` (other keys ignored), floats to 6 significant digits."""
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
