"""The stored table of a sweep, read back: a pandas DataFrame with a plot."""

import warnings
from pathlib import Path

import pandas as pd
import pyarrow as pa

from ...errors import ConfigError, DataWarning
from .store import plan_ids, scan


class SweepTable(pd.DataFrame):
    """One row per run (run_id, sample_id, case, status, error, the axes by dotted name, seed,
    adjusted, overrides, rms_rad, max_abs_error_rad, rms_torque_Nm, sim_wall_s). A DataFrame
    (``.to_frame()`` gives a plain copy) whose ``plot()`` draws each case's empirical CDF;
    pandas' own plotting stays at ``.to_frame().plot``."""

    @property
    def _constructor(self):
        return pd.DataFrame  # slices and arithmetic give plain DataFrames

    def to_frame(self) -> pd.DataFrame:
        return pd.DataFrame(self).copy()

    def plot(self, metric: str = "rms_rad", *, kind: str = "ecdf", ax=None):  # noqa: D417
        """ECDF (kind="ecdf") or box plot (kind="box") of ``metric`` per case; returns (fig, ax)."""
        from ...plotting import plot_sweep

        return plot_sweep(self, metric=metric, kind=kind, ax=ax)


def read(out: str | Path, *, cases=None) -> SweepTable:
    """Read ``out/runs`` (any moment, also mid-sweep), ordered by sample and case. A damaged or
    foreign batch (``store.check_batch``) is left out with a DataWarning."""
    runs = Path(out) / "runs"
    if not runs.is_dir():
        raise ConfigError(f"--out {str(out)!r} holds no sweep results (no runs/ directory)")
    sound, bad = scan(runs, plan_ids=plan_ids(out))  # a writer may be at work: warn, move nothing
    for path, why in bad:
        warnings.warn(f"batch {path.name} is damaged or foreign ({why}): left out of the table (the next sweep "
                      f"on {str(out)!r} moves it to quarantine/ and runs its runs again)", DataWarning, stacklevel=2)
    df = pa.concat_tables([t for _, t in sound]).to_pandas() if sound else pd.DataFrame()
    if len(df) == 0:
        return SweepTable(df)
    if cases is not None:
        df = df[df["case"].isin(list(cases))]
        order = {c: i for i, c in enumerate(cases)}
        df = df.assign(_o=df["case"].map(order)).sort_values(["sample_id", "_o"]).drop(columns="_o")
    else:
        df = df.sort_values(["sample_id", "case"])
    return SweepTable(df.reset_index(drop=True))
