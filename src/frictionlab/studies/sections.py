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


# The ladder and the frontier (issue 5). The ladder runs on the paper's horizon under the bound's
# default limit; the frontier on a shorter horizon so that the whole report stays under a minute.
MESH_H = 0.02            # [s] collocation interval of ladder and frontier (N = 1000 over 20 s)
FRONTIER_T_END = 5.0     # [s]: the first rise and velocity reversal of eq. (10)
FRONTIER_LIMITS = (0.25, 0.3, 0.35, 0.39, 0.45, float("inf"))


def _ladder_task(args):
    from ..ocp.ladder import run_frontier, run_ladder
    from ..ocp.problem import DEFAULT_U_MAX

    sc, which = args
    if which == "ladder":
        u_max = sc.actuator.u_max if sc.actuator.saturates else DEFAULT_U_MAX
        return run_ladder(sc, u_max=u_max, N=_intervals(sc.horizon.t_end), starts=("inverse_dynamics",))
    t_end = min(FRONTIER_T_END, sc.horizon.t_end)
    return run_frontier(sc, FRONTIER_LIMITS, N=_intervals(t_end), t_end=t_end)


def _intervals(t_end: float) -> int:
    return max(10, round(t_end / MESH_H))


def ladder_section(sc, out, progress) -> str:
    from ..ocp.ladder import plot_frontier, plot_ladder
    from ..ocp.problem import DEFAULT_U_MAX
    from .report import _md_table, write_csv

    ladder, frontier = _pool_map(_ladder_task, [(sc, "ladder"), (sc, "frontier")])
    f_t_end = min(FRONTIER_T_END, sc.horizon.t_end)
    u_max = sc.actuator.u_max if sc.actuator.saturates else DEFAULT_U_MAX
    write_csv(out / "ladder.csv", ladder, ("rung", "rms_rad", "max_abs_torque_Nm", "notes"))
    write_csv(out / "frontier.csv", frontier, ("u_max_Nm", "rung", "rms_rad", "notes"))
    for rows, plot, name, title in ((ladder, plot_ladder, "ladder", f"Ladder under |u| <= {u_max:g} N·m, {sc.horizon.t_end:g} s"),
                                    (frontier, plot_frontier, "frontier", f"RMS against the torque limit, {f_t_end:g} s")):
        fig, ax = plot(rows)
        ax.set_title(title)
        fig.savefig(out / f"{name}.png", dpi=110)
        plt.close(fig)
    progress(f"  ladder and frontier: {len(ladder)} rungs, {len(frontier)} points")
    lims = sorted({r["u_max_Nm"] for r in frontier})
    rungs = list(dict.fromkeys(r["rung"] for r in frontier))
    by = {(r["rung"], r["u_max_Nm"]): r["rms_rad"] for r in frontier}
    head = "| rung | " + " | ".join("no limit" if u == float("inf") else f"{u:g} N·m" for u in lims) + " |"
    ftab = [head, "|" + "---|" * (len(lims) + 1)]
    ftab += ["| " + r + " | " + " | ".join(f"{by.get((r, u), float('nan')):.3g}" for u in lims) + " |" for r in rungs]
    return "\n".join([
        "## How far from the best possible? The optimal-control ladder", "",
        f"All rungs under the same torque limit |u| <= {u_max:g} N·m (just above Fs = {sc.plant.friction.Fs:g} N·m; the "
        f"paper gives none), over the paper's {sc.horizon.t_end:g} s. The model-based rung compensates friction with the "
        "LuGre observer of Canudas de Wit et al. (1995) and the true parameters (its gain k picked from a grid); the last "
        f"rung is the Ipopt optimum (Radau collocation, N = {_intervals(sc.horizon.t_end)}, degree 3, torque constant per interval) with full "
        "knowledge of friction and future reference: the best tracking found, a local optimum, not a certified bound "
        "(docs/ocp.md). Table in `ladder.csv`.", "",
        _md_table(ladder, ["rung", "rms_rad", "max_abs_torque_Nm", "notes"]), "", "![ladder](ladder.png)", "",
        _ladder_reading(ladder, u_max), "",
        f"### Frontier: RMS against u_max ({f_t_end:g} s horizon, intervals of {MESH_H * 1e3:g} ms)", "",
        "The closed loops run with the same saturation; the bound is warm-started from limit to limit. "
        "Table in `frontier.csv`.", "", "\n".join(ftab), "", "![frontier](frontier.png)", "",
        "Below Fs the PD and NPD loops cannot break the axis away and keep the reference's own RMS, while the "
        "known-model rung and the optimiser still move it by exploiting the bristle dynamics (a torque that rocks the "
        "presliding mode). There the optimiser's numbers are **not verified**: its torque changes on the scale of the "
        "presliding period (about 19 ms), which the 20 ms mesh does not resolve, so they move with N and a replay on the "
        "exact plant does not reproduce them (docs/ocp.md). Above Fs the limit does not bind and the bound is ~0 up to "
        "discretisation.", ""])


def _ladder_reading(ladder, u_max) -> str:
    bound_row = ladder[-1]
    loops = [r for r in ladder[:-1] if r["case"] != "model_based"]
    lo, hi = (min(r["rms_rad"] for r in loops) / bound_row["rms_rad"], max(r["rms_rad"] for r in loops) / bound_row["rms_rad"])
    binds = bound_row["max_abs_torque_Nm"] >= 0.999 * u_max
    first = ("The optimum rides the torque limit." if binds else
             "At this limit the optimum does not ride the limit: with full knowledge the axis tracks the reference to "
             "within the discretisation of a torque held constant over each interval.")
    return (f"{first} The observer loops stay {lo:.3g} to {hi:.3g} times above the bound: the price of not knowing "
            "the friction (and, for the model-based rung, what knowing it buys).")
