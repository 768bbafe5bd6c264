"""Report sections beyond the paper: the sampled-data loop and the optimal-control ladder.

Each section is ``(sc, out, progress) -> markdown``, runs its study, writes its CSV and figure
into ``out`` and returns the report text.
"""

import os

from ..plotting import plt
from ..workers import process_pool


def _pool_map(fn, items):
    workers = min(2, os.cpu_count() or 1, len(items))
    if workers <= 1:
        return [fn(i) for i in items]
    with process_pool(workers) as pool:
        return list(pool.map(fn, items))


# The explanation sweep of the sampling study's two odd rows (issue 10): the observer's
# discretisation (forward Euler, the study's, against the exact zero-order-hold one) at every rate,
# more encoder resolutions at 1 kHz, and white position noise of the power of a 2^12 encoder's
# quantisation (q/sqrt(12)) on a near-ideal encoder, over several noise seeds.
ODD_CASES = ("npd_lin_rej", "pd_lin_rej")
EXPLAIN_COUNTS_1KHZ = (2**10, 2**14)
NOISE_SEEDS = (1, 2, 3, 4, 5)
DELAY_RATES_HZ = (1000, 2000, 5000, 10000)   # npd_lin_rej, exact observer, one-sample computation delay


def explanation_points() -> list[tuple]:
    from ..sampled.loop import encoder_step
    from .tasks import SAMPLING_COUNTS, SAMPLING_RATES_HZ

    fine = max(SAMPLING_COUNTS)
    q12 = encoder_step(2**12) / 12**0.5
    pts = [(c, rate, fine, "zoh", None, None) for c in ODD_CASES for rate in SAMPLING_RATES_HZ]
    pts += [(c, 1000, n, "euler", None, None) for c in ODD_CASES for n in EXPLAIN_COUNTS_1KHZ]
    pts += [(c, 1000, fine, "euler", q12, s) for c in ODD_CASES for s in NOISE_SEEDS]
    pts += [("npd_lin_rej", rate, fine, "zoh", None, None, True) for rate in DELAY_RATES_HZ]
    return pts


def sampling_section(sc, out, progress, rows=None, explain=None) -> str:
    """The sampled-loop study (rows: ``tasks.study_rows``; computed here, serially, when None) and
    the explanation of its two odd rows (``explain``: rows of ``explanation_points``)."""
    from ..sampled.study import STUDY_CASES, format_table, plot_sampling_study
    from ..tables import write_csv

    if rows is None:
        from ..sampled.study import run_sampling_study

        rows = run_sampling_study(sc, cases=STUDY_CASES)
    write_csv(out / "sampling.csv", rows, list(rows[0]))
    fig, _ = plot_sampling_study(rows)
    fig.savefig(out / "sampling.png", dpi=110)
    plt.close(fig)
    progress(f"  sampled loop: {len(rows)} runs")
    md = ["## The digital servo loop: sample rate and encoder resolution", "",
          "The paper simulates continuous time. Here the observer (forward Euler) and the controller run at "
          "1-10 kHz, the position is read from an encoder with 2^12-2^20 counts per revolution, the torque is "
          "held over each sample and the plant is integrated inside each sample (RK4, steps <= 50 µs). "
          "Order per sample: sample position → observer update with the torque applied over the last sample → "
          "control → apply (docs/sampled.md). Table in `sampling.csv`; the last column is the continuous loop.", "",
          format_table(rows), "", "![sampling study](sampling.png)", ""]
    if explain:
        write_csv(out / "sampling_explained.csv", explain, list(explain[0]))
        md += odd_rows_md(sc, rows, explain)
    return "\n".join(md)


def _eso_damping(obs, Ts):
    """Damping ratio of the linear ESO's oscillatory error mode, continuous and forward Euler at Ts."""
    import numpy as np

    A = np.array([[-obs.l1, 1.0, 0.0], [-obs.l2, 0.0, 1.0], [-obs.l3, 0.0, 0.0]])
    s_c = np.linalg.eigvals(A)
    s_d = np.log(np.linalg.eigvals(np.eye(3) + Ts * A).astype(complex)) / Ts
    zeta = lambda s: float(min(-v.real / abs(v) for v in s if abs(v.imag) > 1e-9))
    return zeta(s_c), zeta(s_d)


def odd_rows_md(sc, rows, explain) -> list[str]:
    """The two odd rows of the study explained from the explanation sweep's numbers."""
    import math

    from ..tables import markdown_table
    from .tasks import SAMPLING_COUNTS

    fine = max(SAMPLING_COUNTS)
    allr = [r for r in rows + explain if r["status"] == "ok"]

    def get(case, rate, n, disc="euler", noisy=False, delay=False):
        return [r for r in allr if r["case"] == case and r["rate_hz"] == rate and r["encoder_counts"] == n
                and r["discretisation"] == disc and (r["noise_std_rad"] > 0) == noisy and r["delay"] == delay]

    def one(*a, key="rms_rad"):  # [m-unit]
        got = get(*a)
        return 1e3 * got[0][key] if got else math.nan

    rates = sorted({r["rate_hz"] for r in rows})
    cont = {c: 1e3 * next(r["rms_continuous_rad"] for r in rows if r["case"] == c) for c in ODD_CASES}
    rate_cols = [f"{r / 1e3:g} kHz" for r in rates]
    tab = []
    for c in ODD_CASES:
        for disc, delay in (("euler", False), ("zoh", False), ("zoh", True)):
            if not get(c, rates[0], fine, disc, False, delay):
                continue
            tab.append({"case": c, "observer discretisation": f"{disc}{' + one-sample delay' if delay else ''}",
                        "continuous": f"{cont[c]:.1f}", **{col: (
                            f"{one(c, r, fine, disc, False, delay):.1f} "
                            f"(τ {one(c, r, fine, disc, False, delay, key='rms_torque_Nm'):.0f})")
                            for col, r in zip(rate_cols, rates)}})
    tab = markdown_table(tab, ["case", "observer discretisation", *rate_cols, "continuous"])
    counts = sorted({r["encoder_counts"] for r in allr if r["case"] == "pd_lin_rej" and r["rate_hz"] == 1000
                     and r["discretisation"] == "euler" and r["noise_std_rad"] == 0})
    noisy = {c: sorted(1e3 * r["rms_rad"] for r in get(c, 1000, fine, "euler", True)) for c in ODD_CASES}
    count_cols = [f"2^{int(round(math.log2(n)))}" for n in counts]
    noise_col = f"2^{int(round(math.log2(fine)))} + noise q₁₂/√12, {len(NOISE_SEEDS)} seeds"
    ctab = markdown_table([{"case": c, **{col: f"{one(c, 1000, n):.1f}" for col, n in zip(count_cols, counts)},
                            noise_col: ", ".join(f"{v:.1f}" for v in noisy[c])} for c in ODD_CASES],
                          ["case", *count_cols, noise_col])
    lin = sc.observers.get("linear") if hasattr(sc, "observers") else None
    z_c, z_1k = _eso_damping(lin, 1e-3) if lin is not None else (math.nan, math.nan)
    n_e, n_z = one("npd_lin_rej", 1000, fine), one("npd_lin_rej", 1000, fine, "zoh")
    tq_e, tq_z = (one("npd_lin_rej", 1000, fine, key="rms_torque_Nm"), one("npd_lin_rej", 10000, fine, key="rms_torque_Nm"))
    mx_e, mx_10 = (one("npd_lin_rej", 1000, fine, key="max_abs_error_rad"),
                   one("npd_lin_rej", 10000, fine, key="max_abs_error_rad"))
    p_e, p_z = one("pd_lin_rej", 1000, fine), one("pd_lin_rej", 1000, fine, "zoh")
    p12, lo, hi = one("pd_lin_rej", 1000, 2**12), min(noisy["pd_lin_rej"] or [math.nan]), max(noisy["pd_lin_rej"] or [math.nan])
    low_branch = sum(v < 0.5 * (lo + hi) for v in noisy["pd_lin_rej"])
    intro = [
        "### The two odd rows, explained", "",
        "A sweep over the sample rate, the observer's discretisation and the encoder (table "
        "`sampling_explained.csv`). RMS [mrad] with a 2^20 encoder, the torque RMS τ [mN·m] in brackets; "
        "`zoh` is the exact discretisation of the linear observer, `euler` the study's:", "", tab, "",
        "At 1 kHz with Euler, more encoder resolutions, and a near-ideal encoder plus white position noise with the "
        "power of a 2^12 encoder's quantisation (q₁₂/√12), one run per noise seed [mrad]:", "", ctab, ""]
    c_n = cont["npd_lin_rej"]
    npd_c = sc.controllers["npd"]
    kp_eff = npd_c.kp * npd_c.eps ** (npd_c.a - 1)
    zeta_npd = npd_c.kd / (2 * math.sqrt(kp_eff * npd_c.m))
    dl = {r: (one("npd_lin_rej", r, fine, "zoh", False, True), one("npd_lin_rej", r, fine, "zoh", False, True,
                                                                   key="rms_torque_Nm")) for r in DELAY_RATES_HZ}
    best_r = min(dl, key=lambda r: dl[r][0])
    if n_e < 0.95 * c_n:
        npd = (f"- **`npd_lin_rej` better at low rates ({n_e:.1f} mrad at 1 kHz against {c_n:.1f} continuous).** Not "
               f"the encoder: at 1 kHz every resolution gives {min(one('npd_lin_rej', 1000, n) for n in counts):.1f}-"
               f"{max(one('npd_lin_rej', 1000, n) for n in counts):.1f} mrad, and the noisy runs "
               f"{min(noisy['npd_lin_rej']):.1f}-{max(noisy['npd_lin_rej']):.1f}. The forward-Euler observer is a "
               f"part of it (the exact one gives {n_z:.1f} at 1 kHz), not most. What grows as the rate falls is the "
               "loop's delay (the held torque acts Ts/2 late on average; the Euler observer adds its lag), and the "
               "loop it acts on is NPD near e = 0: fal's slope ε^(a−1) makes the position gain "
               f"{kp_eff:.3g} N·m/rad inside |e| < ε with damping ζ = kd/(2√(kp·m)) = {zeta_npd:.3f}. Adding a "
               f"one-sample computation delay to the exact observer's loop shows it: at {best_r / 1e3:g} kHz the RMS "
               f"falls to {dl[best_r][0]:.1f} mrad with the torque RMS at {dl[best_r][1]:.0f} mN·m (against "
               f"{tq_z:.0f} at 10 kHz without delay), and with more delay (1 kHz + delay) the oscillation becomes a "
               f"limit cycle: {dl[1000][0]:.1f} mrad, τ {dl[1000][1]:.0f} mN·m. The delay drives this lightly damped "
               "high-gain loop into a torque oscillation that dithers the friction at the reversals, where the case "
               f"loses its accuracy (the worst error falls from {mx_10:.0f} at 10 kHz to {mx_e:.0f} mrad at 1 kHz with "
               f"Euler, τ {tq_e:.0f} mN·m). A lower RMS bought with a chattering torque and a shrinking margin is not "
               "a better design.")
    else:
        npd = (f"- `npd_lin_rej`: {n_e:.1f} mrad at 1 kHz, {c_n:.1f} continuous, torque RMS {tq_e:.0f} against "
               f"{tq_z:.0f} mN·m at 10 kHz: on this horizon the low-rate row is not odd (the 20 s preset shows it).")
    if p12 < p_e - 1.0 and hi - lo > 5.0:
        pd = (f"- **`pd_lin_rej` at 1 kHz better with 2^12 ({p12:.1f} mrad) than 2^20 ({p_e:.1f}).** Two effects. "
              f"(1) Forward Euler lowers the damping of the linear observer's lightly damped error mode (ζ {z_c:.3f} "
              f"continuous, {z_1k:.3f} at 1 kHz, from the eigenvalues of I + Ts·A): its friction estimate rings longer "
              f"after each breakaway, and with a fine encoder the 1 kHz loop is {p_e - cont['pd_lin_rej']:+.1f} mrad off "
              f"the continuous one, while the exact discretisation stays at {p_z:.1f}. (2) This 1 kHz loop is "
              f"bistable: a perturbation of the size of a coarse encoder's quantisation flips stick-slip events and "
              f"the RMS lands on one of two branches: white noise of the 2^12 quantisation's power gives {lo:.1f} to "
              f"{hi:.1f} mrad over {len(noisy['pd_lin_rej'])} seeds ({low_branch} on the low branch), and the "
              "resolutions at 1 kHz jump between the branches without order. The 2^12 row is on the low branch by "
              "chance: quantisation is a perturbation here, not a systematic improvement (a dither that helped "
              "would help every seed), and a fine encoder stays on the unperturbed, Euler-degraded branch.")
    else:
        pd = (f"- `pd_lin_rej` at 1 kHz: {p12:.1f} mrad with 2^12, {p_e:.1f} with 2^20, {p_z:.1f} with the exact "
              f"observer; noise runs {lo:.1f}-{hi:.1f} mrad: on this horizon the row is not odd (the 20 s preset "
              "shows it).")
    return intro + [npd, pd, ""]


# The ladder and the frontier (issue 5). The ladder runs on the paper's horizon under the bound's
# default limit; the frontier on a shorter horizon so that the whole report stays under a minute.
MESH_H = 0.02            # [s] mean collocation interval of ladder and frontier (N = 1000 over 20 s)
FRONTIER_T_END = 5.0     # [s]: the first rise of eq. (10), breakaway from rest included
FRONTIER_LIMITS = (0.25, 0.3, 0.35, 0.39, 0.45, float("inf"))


def bound_u_max(sc) -> float:
    """The torque limit of the ladder and its bound: the scenario's, else the bound's default."""
    from ..ocp.problem import DEFAULT_U_MAX

    return sc.actuator.u_max if sc.actuator.saturates else DEFAULT_U_MAX


def _ladder_task(args):
    from ..ocp.ladder import run_frontier, run_ladder

    sc, which = args
    if which == "ladder":
        u_max = bound_u_max(sc)
        # The mesh check is on here (and off by default in ``frictionlab bound``): the report's ladder
        # is where the bound's number is read against the loops.
        return run_ladder(sc, u_max=u_max, N=_intervals(sc.horizon.t_end), starts=("inverse_dynamics",), mesh_check=True)
    t_end = min(FRONTIER_T_END, sc.horizon.t_end)
    return run_frontier(sc, FRONTIER_LIMITS, N=_intervals(t_end), t_end=t_end)


def _intervals(t_end: float) -> int:
    """Intervals at MESH_H, even (the bound's mesh sequence solves on N/2 first)."""
    return 2 * max(5, round(t_end / MESH_H / 2))


def ladder_section(sc, out, progress, results=None) -> str:
    from ..ocp.ladder import plot_frontier, plot_ladder
    from ..tables import markdown_table, write_csv

    ladder, frontier = results or _pool_map(_ladder_task, [(sc, "ladder"), (sc, "frontier")])
    f_t_end = min(FRONTIER_T_END, sc.horizon.t_end)
    u_max = bound_u_max(sc)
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
    lim_cols = ["no limit" if u == float("inf") else f"{u:g} N·m" for u in lims]
    ftab = markdown_table([{"rung": r, **{col: by.get((r, u), float("nan")) for col, u in zip(lim_cols, lims)}}
                           for r in rungs], ["rung", *lim_cols], default="{:.3g}")
    return "\n".join([
        "## How far from the best possible? The optimal-control ladder", "",
        f"All rungs under the same torque limit |u| <= {u_max:g} N·m (just above Fs = {sc.plant.friction.Fs:g} N·m; the "
        f"paper gives none){rate_txt}, over the paper's {sc.horizon.t_end:g} s. The model-based rung compensates friction with the "
        "LuGre observer of Canudas de Wit et al. (1995) and the true parameters (its gain k picked from a grid); the last "
        f"rung is the Ipopt optimum (Radau collocation, N = {_intervals(sc.horizon.t_end)}, degree 3, piecewise-linear torque, intervals 4x shorter at low speed) with full "
        "knowledge of friction and future reference: the best tracking found, a local optimum, not a certified bound "
        "(docs/ocp.md). Table in `ladder.csv`.", "",
        markdown_table(ladder, ["rung", "rms_rad", "max_abs_torque_Nm", "notes"]), "", "![ladder](ladder.png)", "",
        _ladder_reading(ladder), "",
        f"### Frontier: RMS against u_max ({f_t_end:g} s horizon, mean interval {MESH_H * 1e3:g} ms)", "",
        "The closed loops run with the same actuator limits; the bound is warm-started from limit to limit. "
        "Table in `frontier.csv`.", "", ftab, "", "![frontier](frontier.png)", "",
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


# The comparison of every built-in kind (issue 20): reproduce.COMPENSATOR_CASES.
COMPENSATOR_COLUMNS = ("kind", "nominal [mrad]", "median [mrad]", "worst [mrad]", "ok draws", "limited [mrad]",
                       "limited / bound", "source")


def compensator_rows(sc, nominal: dict, draws: list[dict] | None, bound_rms: float | None) -> list[dict]:
    """One row per comparison case: nominal RMS (``reproduce.run_compensators``: keys "free" and,
    with a bound, "limited"), median and worst over the draws' ok runs, the limited RMS over the
    bound's RMS."""
    import math

    import numpy as np

    from .reproduce import COMPENSATOR_CASES, compensator_label, compensator_scenario

    ext, rows = compensator_scenario(sc), []
    for name, *_ in COMPENSATOR_CASES:
        kind, source = compensator_label(ext.case(name))
        ok = np.array([r["rms_rad"] for r in draws or () if r["case"] == name and r["status"] == "ok"])
        lim = nominal[name].get("limited", math.nan)
        rows.append({"case": name, "kind": kind, "source": source, "nominal_rms_rad": nominal[name]["free"],
                     "median_rms_rad": float(np.median(ok)) if ok.size else math.nan,
                     "worst_rms_rad": float(ok.max()) if ok.size else math.nan,
                     "ok_draws": f"{ok.size}/{sum(r['case'] == name for r in draws)}" if draws else "-",
                     "limited_rms_rad": lim, "limited_over_bound": lim / bound_rms if bound_rms else math.nan})
    return rows


def compensators_section(sc, out, progress, rows, u_max: float | None, bound_rms: float | None) -> str:
    from ..tables import markdown_table, write_csv
    from .reproduce import COMPENSATOR_RULE, compensator_defaults

    write_csv(out / "compensators.csv", rows, ("case", "kind", "nominal_rms_rad", "median_rms_rad", "worst_rms_rad",
                                               "ok_draws", "limited_rms_rad", "limited_over_bound", "source"))
    progress(f"  compensators: {len(rows)} kinds")
    import math

    mrad = lambda v: "-" if math.isnan(v) else f"{1e3 * v:.4g}"
    cells = [{"kind": r["kind"], "nominal [mrad]": mrad(r["nominal_rms_rad"]), "median [mrad]": mrad(r["median_rms_rad"]),
              "worst [mrad]": mrad(r["worst_rms_rad"]), "ok draws": r["ok_draws"],
              "limited [mrad]": mrad(r["limited_rms_rad"]), "limited / bound": "-" if math.isnan(r["limited_over_bound"]) else f"{r['limited_over_bound']:.3g}",
              "source": r["source"]} for r in rows]
    pd = sc.controllers.get("pd")
    bound_txt = (f"`limited` is the nominal run under the ladder's |u| <= {u_max:g} N·m, the limit of the OCP bound "
                 f"above, and `limited / bound` its RMS over the bound's {1e3 * bound_rms:.4g} mrad (the Ipopt "
                 "optimum with full knowledge of friction and future reference, a local optimum; where the exact "
                 "inverse-dynamics torque fits under the limit the bound is 0 up to discretisation, and the ratio "
                 "only says how far a loop is from exact tracking)."
                 if bound_rms is not None else "The OCP bound did not run (`--no-bound`).")
    return "\n".join([
        "## Compensators on the paper's axis", "",
        "Every built-in observer and controller kind on the paper's plant, reference and horizon, run through "
        "the ordinary loop (`simulate`; the draws as sweep-engine rows). `nominal`: the paper's plant, no torque "
        "limit (as the RMS table); `median` and `worst`: over the robustness preview's draws above (the same "
        "draws; observers and controllers keep the nominal values, failed or diverged runs not counted, `ok "
        f"draws` says how many ran). {bound_txt} Table in `compensators.csv`.", "",
        markdown_table(cells, COMPENSATOR_COLUMNS, nan="-"), "",
        COMPENSATOR_RULE.format(kp=pd.kp if pd else 2.0, kd=pd.kd if pd else 0.015,
                                defaults=compensator_defaults(sc)), ""])
