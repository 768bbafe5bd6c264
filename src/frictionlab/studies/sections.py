"""Report sections beyond the paper: the sampled-data loop and the optimal-control ladder.

Each section is ``(sc, out, progress) -> markdown``, runs its study, writes its CSV and figure
into ``out`` and returns the report text.
"""

import os
from concurrent.futures import ProcessPoolExecutor

from ..plotting import plt


def _pool_map(fn, items):
    workers = min(2, os.cpu_count() or 1, len(items))
    if workers <= 1:
        return [fn(i) for i in items]
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(fn, items))


def _sampling_rows(args):
    from ..sampled.study import run_sampling_study

    sc, case = args
    return run_sampling_study(sc, cases=(case,))


def sampling_section(sc, out, progress) -> str:
    from ..sampled.study import STUDY_CASES, format_table, plot_sampling_study
    from .report import write_csv

    rows = [r for part in _pool_map(_sampling_rows, [(sc, c) for c in STUDY_CASES]) for r in part]
    write_csv(out / "sampling.csv", rows, list(rows[0]))
    fig, _ = plot_sampling_study(rows)
    fig.savefig(out / "sampling.png", dpi=110)
    plt.close(fig)
    progress(f"  sampled loop: {len(rows)} runs")
    return "\n".join([
        "## The digital servo loop: sample rate and encoder resolution", "",
        "The paper simulates continuous time. Here the observer (forward Euler) and the controller run at "
        "1-10 kHz, the position is read from an encoder with 2^12-2^20 counts per revolution, the torque is "
        "held over each sample and the plant is integrated inside each sample (RK4, steps <= 50 µs). "
        "Order per sample: sample position → observer update with the torque applied over the last sample → "
        "control → apply (docs/sampled.md). Table in `sampling.csv`; the last column is the continuous loop.", "",
        format_table(rows), "", "![sampling study](sampling.png)", ""])
