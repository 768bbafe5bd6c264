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
MESH_H = 0.02            # [s] mean collocation interval of ladder and frontier (N = 1000 over 20 s)
FRONTIER_T_END = 5.0     # [s]: the first rise of eq. (10), breakaway from rest included
FRONTIER_LIMITS = (0.25, 0.3, 0.35, 0.39, 0.45, float("inf"))


def _ladder_task(args):
    from ..ocp.ladder import run_frontier, run_ladder
    from ..ocp.problem import DEFAULT_U_MAX

    sc, which = args
    if which == "ladder":
        u_max = sc.actuator.u_max if sc.actuator.saturates else DEFAULT_U_MAX
        # The mesh check is on here (and off by default in ``frictionlab bound``): the report's ladder
        # is where the bound's number is read against the loops.
        return run_ladder(sc, u_max=u_max, N=_intervals(sc.horizon.t_end), starts=("inverse_dynamics",), mesh_check=True)
    t_end = min(FRONTIER_T_END, sc.horizon.t_end)
    return run_frontier(sc, FRONTIER_LIMITS, N=_intervals(t_end), t_end=t_end)


def _intervals(t_end: float) -> int:
    """Intervals at MESH_H, even (the bound's mesh sequence solves on N/2 first)."""
    return 2 * max(5, round(t_end / MESH_H / 2))


def ladder_section(sc, out, progress) -> str:
    from ..ocp.ladder import plot_frontier, plot_ladder
    from ..ocp.problem import DEFAULT_U_MAX
    from .report import _md_table, write_csv

    ladder, frontier = _pool_map(_ladder_task, [(sc, "ladder"), (sc, "frontier")])
    f_t_end = min(FRONTIER_T_END, sc.horizon.t_end)
    u_max = sc.actuator.u_max if sc.actuator.saturates else DEFAULT_U_MAX
    rate_txt = f" and the same rate limit |du/dt| <= {sc.actuator.rate_max:g} N·m/s" if sc.actuator.rate_limited else ""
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
        f"paper gives none){rate_txt}, over the paper's {sc.horizon.t_end:g} s. The model-based rung compensates friction with the "
        "LuGre observer of Canudas de Wit et al. (1995) and the true parameters (its gain k picked from a grid); the last "
        f"rung is the Ipopt optimum (Radau collocation, N = {_intervals(sc.horizon.t_end)}, degree 3, piecewise-linear torque, intervals 4x shorter at low speed) with full "
        "knowledge of friction and future reference: the best tracking found, a local optimum, not a certified bound "
        "(docs/ocp.md). Table in `ladder.csv`.", "",
        _md_table(ladder, ["rung", "rms_rad", "max_abs_torque_Nm", "notes"]), "", "![ladder](ladder.png)", "",
        _ladder_reading(ladder), "",
        f"### Frontier: RMS against u_max ({f_t_end:g} s horizon, mean interval {MESH_H * 1e3:g} ms)", "",
        "The closed loops run with the same actuator limits; the bound is warm-started from limit to limit. "
        "Table in `frontier.csv`.", "", "\n".join(ftab), "", "![frontier](frontier.png)", "",
        "Below Fs the PD and NPD loops cannot break the axis away and keep the reference's own RMS, while the "
        "known-model rung and the optimiser still move it by exploiting the bristle dynamics (a torque that rocks the "
        "presliding mode). There the optimiser's numbers are **not verified**: its torque changes on the scale of the "
        "presliding period (about 19 ms), so they move with N (docs/ocp.md gives N = 1000, 2000, 4000 at 0.3 N·m), "
        "a replay on the exact plant does not reproduce them, and this non-convex problem has local optima "
        "that can even lie above a closed loop's RMS (docs/ocp.md). Above Fs the limit does not bind and the bound is "
        "~0 up to discretisation." + _frontier_violations(frontier), ""])


def _frontier_violations(frontier) -> str:
    """Sentences for every limit where the optimiser's best local optimum lies above a closed loop
    (ignoring loops below 1e-6 rad: there no limit binds and the bound is the discretisation floor)."""
    from ..ocp.ladder import BOUND as BOUND_RUNG

    out = []
    for um in sorted({r["u_max_Nm"] for r in frontier}):
        at = [r for r in frontier if r["u_max_Nm"] == um]
        b = next((r for r in at if r["rung"] == BOUND_RUNG), None)
        loop = min((r for r in at if r["rung"] != BOUND_RUNG), key=lambda r: r["rms_rad"])
        if b is not None and b["rms_rad"] > loop["rms_rad"] and loop["rms_rad"] > 1e-6:
            out.append(f" At {um:g} N·m the optimiser's best local optimum, {b['rms_rad']:.3g} rad, lies above the "
                       f"{loop['rung']} rung's {loop['rms_rad']:.3g} rad: there it is no bound.")
    return "".join(out)


def _ladder_reading(ladder) -> str:
    bound_row = ladder[-1]
    loops = [r for r in ladder[:-1] if r["case"] != "model_based"]
    lo, hi = (min(r["rms_rad"] for r in loops) / bound_row["rms_rad"], max(r["rms_rad"] for r in loops) / bound_row["rms_rad"])
    summary = bound_row["summary"]
    binds = "u_max" in summary["binding_limits"]
    exact = (summary.get("inverse_dynamics") or {}).get("exact_tracking_feasible", False)
    if exact:
        return ("At this limit the exact inverse-dynamics torque fits, so with full knowledge the axis tracks the "
                f"reference exactly: the bound is 0 in continuous time ({bound_row['rms_rad']:.2g} rad is the residue of "
                "the piecewise-linear torque). The observer loops' "
                f"{min(r['rms_rad'] for r in loops):.3g} to {max(r['rms_rad'] for r in loops):.3g} rad are therefore "
                "entirely the price of not knowing the friction; the model-based rung shows what knowing it buys.")
    first = "The optimum rides the torque limit." if binds else "The optimum does not ride the torque limit."
    return (f"{first} The observer loops stay {lo:.3g} to {hi:.3g} times above the bound: the price of not knowing "
            "the friction (and, for the model-based rung, what knowing it buys).")
