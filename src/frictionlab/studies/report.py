"""Writes the reproduction report: figures, CSV tables and report.md, from computed results."""

import math
import time
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from ..integrate import Horizon
from ..loop.open_loop import simulate_open_loop
from ..model.actuator import Actuator
from ..plotting import plt
from ..scenario import Scenario
from ..tables import markdown_table, write_csv
from . import figures, reproduce

# Fig. 4's drive (reading 13 in paper_readings.md): a spring pulled sinusoidally.
SPRING_K, SPRING_A, SPRING_W = 1.0, 1.0, math.pi / 2
SPRING_TEXT = "spring drive u = 1 N·m/rad · (sin(πt/2) rad − x)"


def _save(fig, path: Path) -> None:
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig4(sc: Scenario, out: Path) -> None:
    obs = {sc.case(n).observer_label: sc.case(n).observer for n in ("pd_lin_rej", "pd_nl_rej")}
    horizon = Horizon(t_end=min(8.0, sc.horizon.t_end * 2), dt_out=sc.horizon.dt_out)
    ol = simulate_open_loop(sc.plant, lambda t, x: SPRING_K * (SPRING_A * ca.sin(SPRING_W * t) - x[0]), obs,
                            horizon=horizon, tol=sc.tolerances, name="fig4_open_loop")
    _save(figures.fig4_open_loop(ol, torque_text=SPRING_TEXT)[0], out / "fig4.png")
    return ol


def _rms_diff(a, b) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def _open_loop_rows(ol) -> list[dict]:
    return [{"observer": name, "rms_x_err_rad": _rms_diff(est["xhat"], ol.x),
             "rms_v_err_rad_s": _rms_diff(est["vhat"], ol.v), "rms_F_err_Nm": _rms_diff(est["Fhat"], ol.F)}
            for name, est in ol.estimates.items()]


def write_reproduction(sc: Scenario, out: Path, *, progress=print, sensitivity: bool = True, sampled: bool = True,
                       bound: bool = True, robustness: bool = True, workers: int | None = None,
                       robustness_draws: int | None = None, tuned_gains: bool = False, extra_sections=()) -> dict:
    """Run every case, write figures, tables and report.md to ``out``; return the table rows.

    The independent runs (sensitivity variants, sampled-loop study and its explanation sweep, a
    small draw of the robustness preset, the ladder and the frontier) are sweep-engine plans on
    one executor (``studies.tasks``; ``workers`` processes, default all cores, 1: serial), running
    while this process integrates the cases and draws the figures. ``extra_sections`` are
    callables ``(sc, out, progress) -> markdown`` appended to the report. ``tuned_gains`` adds the
    "tuned gains" section of issue 11 (``frictionlab.tuning.tuned_gains_section``: a nominal tune
    of npd_nl_rej, ~40 CPU-s, so off by default: it does not fit the report's 20 s).
    """
    from . import sections, tasks
    from ..sampled.study import STUDY_CASES

    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    progress(f"reproduce: scenario {sc.name}, {sc.horizon.t_end:g} s, {len(sc.cases)} cases")
    jobs, rob = [], None
    if bound:  # the longest tasks first: the pool starts them at once
        jobs += [{"call": "frictionlab.studies.sections:_ladder_task", "args": [(sc, w)], "tag": w}
                 for w in ("frontier", "ladder")]
    if sampled:
        ctx = tasks.context(tasks.sampled_text(sc))
        jobs += tasks.jobs_of(ctx, tasks.sampling_plan(sc, tasks.study_points(STUDY_CASES)), "sampling")
        jobs += tasks.jobs_of(ctx, tasks.sampling_plan(sc, sections.explanation_points()), "explain")
    if robustness:
        rob = tasks.robustness_plan(sc, robustness_draws or tasks.ROBUSTNESS_DRAWS)
        jobs += tasks.jobs_of(rob[1], rob[2], "robustness")
        jobs += tasks.jobs_of(*tasks.compensator_plan(sc, rob[2]), "compensators")
    if sensitivity:
        jobs += tasks.jobs_of(tasks.context(sc.source), tasks.sensitivity_plan(sc), "sensitivity")
    running = tasks.Running(jobs, workers)
    stages = {}

    t, c = time.perf_counter(), time.process_time()
    results = reproduce.run_cases(sc, progress=progress)
    table = [reproduce.table_row(sc.case(n), r.metrics["rms_rad"]) for n, r in results.items()]
    write_csv(out / "rms_table.csv", table, reproduce.TABLE_COLUMNS)
    u_max = sections.bound_u_max(sc)
    acts = {"free": sc.actuator, **({"limited": Actuator(u_max=u_max, rate_max=sc.actuator.rate_max)} if bound else {})}
    compensators = reproduce.run_compensators(sc, acts)
    stages["cases"] = time.perf_counter() - t
    t = time.perf_counter()
    nl_eps = sc.case("pd_nl_rej").observer.eps
    _save(figures.fig2_fal(nl_eps)[0], out / "fig2.png")
    ol = _fig4(sc, out)
    progress("  fig4 open-loop observers done")
    _save(figures.fig_errors(results, ["pd_lin_rej", "pd_nl_rej"],
                             title="Fig. 5: tracking error, PD + disturbance rejection, linear vs nonlinear observer")[0],
          out / "fig5.png")
    _save(figures.fig_errors(results, ["npd_nl_rej"], title="Fig. 6: tracking error, NPD + nonlinear observer + rejection")[0],
          out / "fig6.png")
    _save(figures.fig7_reference(sc.reference, results["npd_nl_rej"].t)[0], out / "fig7.png")
    _save(figures.fig8_tracking(results["npd_nl_rej"])[0], out / "fig8.png")
    _save(figures.fig9_friction(results["npd_nl_rej"])[0], out / "fig9.png")
    _save(figures.fig_errors(results, list(results), title="All cases: tracking error")[0], out / "all_errors.png")
    stages["fig4 and figures"] = time.perf_counter() - t
    main_cpu = time.process_time() - c

    t = time.perf_counter()
    done = running.wait()
    stages["waiting for the pool"] = time.perf_counter() - t
    sens, extras = [], []
    if sensitivity:
        sens = tasks.sensitivity_rows(tasks.collect(jobs, done, "sensitivity"))
        progress(f"  sensitivity: {len(sens)} runs")
        write_csv(out / "sensitivity.csv", sens, ("parameter", "value", "case", "rms_rad", "paper_rms_rad", "ratio"))
        _save(figures.fig_sensitivity(sens)[0], out / "sensitivity.png")
    if sampled:
        cont = {n: r.metrics["rms_rad"] for n, r in results.items()}
        study = tasks.study_rows(sc, tasks.collect(jobs, done, "sampling"), cont)
        explain = tasks.study_rows(sc, tasks.collect(jobs, done, "explain"), cont)
        extras.append(sections.sampling_section(sc, out, progress, study, explain))
    if robustness:
        extras.append(_robustness_md(rob[0], tasks.collect(jobs, done, "robustness"), out, progress))
    if bound:
        ladder, frontier = (next(done[i] for i, j in enumerate(jobs) if j["tag"] == w) for w in ("ladder", "frontier"))
        extras.append(sections.ladder_section(sc, out, progress, (ladder, frontier)))
    rows = sections.compensator_rows(sc, compensators, tasks.collect(jobs, done, "compensators") if robustness else None,
                                     ladder[-1]["rms_rad"] if bound else None)
    extras.append(sections.compensators_section(sc, out, progress, rows, u_max if bound else None,
                                                ladder[-1]["rms_rad"] if bound else None))
    if tuned_gains:
        extras.append(_tuned_md(sc, out, progress, ladder[-1]["rms_rad"] if bound else None))
    extras += [section(sc, out, progress) for section in extra_sections]
    elapsed = time.perf_counter() - t_start
    timing = {"stages_s": stages, "pool_done_at_s": dict(running.done_at), "pool_cpu_s": dict(running.cpu_s),
              "main_cpu_s": main_cpu, "executor": running.label, "pool_jobs": len(jobs), "elapsed_s": elapsed}
    (out / "report.md").write_text(_report_md(sc, results, table, ol, sens, extras, elapsed, timing))
    progress("  " + "; ".join(f"{k} {v:.1f} s" for k, v in stages.items()) + f"; on {running.label}, last job of "
             + ", ".join(f"{k} at {v:.1f} s" for k, v in sorted(running.done_at.items(), key=lambda kv: kv[1])))
    progress("  CPU: cases and figures " + f"{main_cpu:.1f} s; pool " + ", ".join(
        f"{k} {v:.1f} s" for k, v in sorted(running.cpu_s.items(), key=lambda kv: -kv[1])))
    progress(f"reproduce: wrote {out}/report.md in {elapsed:.1f} s")
    return {"table": table, "sensitivity": sens, "compensators": rows, "elapsed_s": elapsed, "timing": timing}


def _robustness_md(spec, rows, out, progress) -> str:
    from . import tasks
    from .sweep.summaries.generic import markdown_table, stats_section

    s = tasks.robustness_summary(spec, rows, out / "robustness")
    progress(f"  robustness: {s['runs']} runs, {s['failed']} failed")
    base, oracle = s["options"]["baseline"], s["options"]["oracle"]
    table = pd_rows(rows)
    beat = s["beats"]
    fmt = {c: "{:.0%}" for c in beat.columns if c.startswith("beats")}
    fmt.update({c: "{:.0f}" for c in beat.columns if c.startswith("n (")})
    fmt.update({"case": "`{}`", f"median ratio to {base}": "{:.3g}"})
    n = spec.draws
    return "\n".join([
        "## Robustness to friction and inertia drift (a small draw of the `robustness` preset)", "",
        f"{n} Latin-hypercube draws of the plant (Fc, Fs, σ0, σ1, vs ±50 %, m ±20 %; observers and controllers keep "
        f"the nominal values), every case and model-based LuGre compensation with the nominal (`{base}`) and the true "
        f"(`{oracle}`) parameters. This is a preview: the full preset (1000 draws) is "
        "`frictionlab sweep robustness --out out/rob --workers 2` (docs/sweep.md). Summary and figures of these "
        "draws: [robustness/summary.md](robustness/summary.md).", "",
        "RMS over the draws [mrad]:", ""] + stats_section(table, list(spec.cases), "rms_rad") + [
        *([f"", f"{sum(r['status'] != 'ok' for r in rows)} runs failed (CVODES; listed with their errors in "
            "robustness/summary.md): failed rows are results of the preset, kept and counted, not dropped."]
          if any(r["status"] != "ok" for r in rows) else []),
        "", f"Paired by draw: the share of draws in which each loop has a lower RMS than `{base}` and `{oracle}`:", "",
        markdown_table(beat, fmt), "", f"What these {n} draws show (a preview; the full preset's 1000 draws decide):",
        ""] + s["findings"] + ["", "![robustness](robustness/robustness_box.png)", ""])


def _tuned_md(sc, out, progress, bound_rms) -> str:
    from ..tuning import tuned_gains_section

    t = time.perf_counter()
    md, (fig, _), _ = tuned_gains_section(sc, "npd_nl_rej", robust=0, bound_rms=bound_rms)
    _save(fig, out / "tuned_gains.png")
    progress(f"  tuned gains: {time.perf_counter() - t:.1f} s")
    return md + "\n![tuned gains](tuned_gains.png)\n"


def pd_rows(rows):
    import pandas as pd

    return pd.DataFrame([{k: v for k, v in r.items() if not k.startswith("_")} for r in rows])


def _timing_md(timing) -> list[str]:
    st = "; ".join(f"{k} {v:.1f} s" for k, v in timing["stages_s"].items())
    pool = ", ".join(f"{k} {v:.1f} s" for k, v in sorted(timing["pool_done_at_s"].items(), key=lambda kv: kv[1]))
    cpu = ", ".join(f"{k} {v:.1f} s" for k, v in sorted(timing["pool_cpu_s"].items(), key=lambda kv: -kv[1]))
    return [f"Time: {timing['elapsed_s']:.1f} s wall. In this process: {st}. {timing['pool_jobs']} jobs on one "
            f"{timing['executor']}, started with the cases; each study's last job returned after: {pool or '-'}. "
            f"CPU time: cases and figures {timing['main_cpu_s']:.1f} s; pool jobs {cpu or '-'}.", ""]


def _report_md(sc, results, table, ol, sens, extras, elapsed, timing=None) -> str:
    ratio_fmt = {"ratio": lambda v: f"{v:.3g}", "rms_rad": lambda v: f"{v:.4g}"}
    md = [f"# Reproduction of the NDOB/NPD friction-compensation paper (scenario `{sc.name}`)", "",
          f"Generated by `frictionlab reproduce`. Horizon {sc.horizon.t_end:g} s, output grid {sc.horizon.dt_out:g} s, "
          f"CVODES rtol {sc.tolerances.rtol:g}, atol {sc.tolerances.atol:g} on states scaled to order one. "
          "RMS per eq. (8) from a CVODES quadrature of e² over the whole horizon. "
          f"Whole run: {elapsed:.1f} s wall.", "",
          ] + (_timing_md(timing) if timing else []) + [
          "## RMS tracking error", "", markdown_table(table, reproduce.TABLE_COLUMNS, ratio_fmt), ""]
    md += _discussion(results, sens)
    md += ["## Figures", ""]
    for f, cap in [("fig2", "Fig. 2: fal against the linear gain"), ("fig4", "Fig. 4: observers in open loop"),
                   ("fig5", "Fig. 5: PD + rejection, linear vs nonlinear observer"), ("fig6", "Fig. 6: NPD + rejection"),
                   ("fig7", "Fig. 7: reference"), ("fig8", "Fig. 8: tracking response"),
                   ("fig9", "Fig. 9: true vs estimated friction"), ("all_errors", "All cases")]:
        md += [f"![{cap}]({f}.png)", ""]
    md += ["Open-loop observer errors (Fig. 4, " + SPRING_TEXT + "):", "",
           markdown_table(_open_loop_rows(ol), ["observer", "rms_x_err_rad", "rms_v_err_rad_s", "rms_F_err_Nm"]), ""]
    readings = resources.files("frictionlab.studies").joinpath("paper_readings.md").read_text()
    md += [readings.replace("# What the paper does not say", "## What the paper does not say", 1), ""]
    if sens:
        md += _sensitivity_md(sens)
    for section in extras:
        md += [section, ""]
    md += ["## Every parameter used", "", "The scenario, exactly as run (`frictionlab scenario " + sc.name + "`):", "",
           "```toml", sc.source.strip(), "```", ""]
    return "\n".join(md)


def _discussion(results, sens) -> list[str]:
    rms = {n: r.metrics["rms_rad"] for n, r in results.items()}
    lines = ["### What the numbers say", ""]
    claims = [("pd_nl_rej", "pd_lin_rej", "the nonlinear observer beats the linear one (PD + rejection)"),
              ("npd_nl_rej", "pd_nl_rej", "NPD beats PD (nonlinear observer + rejection)"),
              ("pd_nl_rej", "pd_nl", "rejection helps with the nonlinear observer")]
    for better, worse, text in claims:
        if better in rms and worse in rms:
            verdict = "holds" if rms[better] < rms[worse] else "does NOT hold"
            lines.append(f"- The paper's claim that {text} {verdict} here: {rms[better]:.4g} vs {rms[worse]:.4g} rad "
                         f"({rms[worse] / rms[better]:.2g}×).")
    for name, paper in reproduce.PAPER_RMS.items():
        if name in rms:
            lines.append(f"- `{name}`: {rms[name]:.4g} rad against the paper's {paper} rad, ratio {rms[name] / paper:.3g}.")
    if "pd_true" in rms and "pd_lin_rej" in rms and rms["pd_lin_rej"] > rms["pd_true"]:
        lines.append(f"- With the paper's gains the linear observer makes PD worse than PD on the true states "
                     f"({rms['pd_lin_rej']:.4g} vs {rms['pd_true']:.4g} rad): its error dynamics have a slow real pole "
                     f"near −l3/l2 = −2 1/s, so its friction estimate lags the friction by about half a second.")
    lines.append("")
    return lines


def _sensitivity_md(sens) -> list[str]:
    md = ["## Sensitivity to the unstated choices", "",
          "Each row changes one choice of the reported cases and keeps the others at the preset: ε (the linear zone of "
          "every fal, observer and NPD alike), the horizon T of eq. (8), each observer gain and all three together "
          "(×0.5, ×1.5), the observer bandwidth k (l1·k, l2·k², l3·k³, which moves every pole by k; k = 0.5, 2) "
          "and the feedforward m·ẍ_r. Table in `sensitivity.csv`.", "",
          "![sensitivity](sensitivity.png)", ""]
    cases = list(dict.fromkeys(r["case"] for r in sens))
    params = list(dict.fromkeys(r["parameter"] for r in sens))
    rows = []
    for c in cases:
        for p in params:
            vals = [r["rms_rad"] for r in sens if r["case"] == c and r["parameter"] == p]
            rows.append({"case": c, "parameter": p, "RMS range [rad]": f"{min(vals):.4g} – {max(vals):.4g}",
                         "max/min": f"{max(vals) / min(vals):.3g}", "paper [rad]": str(reproduce.PAPER_RMS[c])})
    md.append(markdown_table(rows, ["case", "parameter", "RMS range [rad]", "max/min", "paper [rad]"]))
    md += ["", "Closest reading to each of the paper's values (one choice changed at a time):", ""]
    for c, r in reproduce.closest_reading(sens).items():
        md.append(f"- `{c}`: {r['parameter']} = {r['value']:g} gives {r['rms_rad']:.4g} rad, ratio {r['ratio']:.3g} "
                  f"to the paper's {r['paper_rms_rad']}.")
    joint = reproduce.best_joint_reading(sens)
    if joint:
        p, v = joint[0]["parameter"], joint[0]["value"]
        md += ["", f"One choice for all three reported cases at once: {p} = {v:g} comes closest (smallest worst-case "
               "ratio), giving " + "; ".join(f"`{r['case']}` {r['rms_rad']:.4g} rad (ratio {r['ratio']:.3g})" for r in joint)
               + ". This is a hypothesis about the paper's set-up, not a reading we adopt: the preset keeps the "
               "printed gains."]
    md += ["", "We did not tune anything to match: the preset is fixed before the comparison, and the sweep only "
           "shows how far each unstated choice can move the numbers.", "",
           "Most likely reasons for the differences, in our reading of the sweep: the RMS of the observer cases is "
           "governed by how fast the friction estimate follows the friction, i.e. by the observer's slowest pole "
           "(about −l3/l2 = −2 1/s with the printed gains) and, for the nonlinear cases, by ε, which multiplies "
           "every gain by ε^(a−1) inside the linear zone. A faster observer than the printed gains give (a bandwidth "
           "factor k > 1, or gains defined on another time or unit scale) or a smaller ε than our 0.01 rad moves "
           "our numbers towards the paper's; the horizon and the feedforward barely matter. The paper gives "
           "neither ε nor its simulation set-up (solver, step, sampling), so we cannot tell which it used.", ""]
    return md
