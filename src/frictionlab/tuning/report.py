"""Comparison of gain sets (the paper's, nominal-tuned, robust-tuned, best bandwidth) and the
"tuned gains" section of the reproduce report.

``report_section`` is the entry point for ``frictionlab reproduce``: give it the scenario, the
case and the tuned gain sets (``TuneResult``s or cases), get markdown and a figure back.
"""

import math

import numpy as np

from .. import scenario as scen
from ..controllers.pd import PD
from ..loop.closed import simulate
from ..observers.eso import ESO
from ..sampled.loop import simulate_sampled
from ..tables import markdown_table
from ..workers import process_pool
from . import space as sp
from .constraints import VALIDATION_TS
from .draws import HELD_OUT_OFFSET, distribution, plant_draws
from .optimise import constraint_function
from .validate import SAMPLED_COUNTS, SAMPLED_TS

#: The bandwidth sweep: factors on the (ω_o, ω_c) that match the scenario's gains.
SWEEP_FACTORS = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)
COMPARE_DRAWS = 16


def _rms(args) -> float:
    sc, case, plant = args
    try:
        if plant == "sampled":
            return simulate_sampled(sc.plant, sc.reference, case, Ts=SAMPLED_TS, horizon=sc.horizon,
                                    encoder_counts=SAMPLED_COUNTS, actuator=sc.actuator).metrics["rms_rad"]
        plant = sc.plant if plant is None else plant
        return simulate(plant, sc.reference, case, horizon=sc.horizon, tol=sc.tolerances,
                        actuator=sc.actuator).metrics["rms_rad"]
    except Exception:  # an unstable gain set is a result here (NaN), not a failure of the study
        return math.nan


def _map(tasks, workers):
    if workers <= 1:
        return [_rms(t) for t in tasks]
    with process_pool(workers) as pool:
        return list(pool.map(_rms, tasks))


def bandwidth_sweep(sc, case_name: str, *, factors=SWEEP_FACTORS, workers: int = 2) -> list[dict]:
    """RMS [rad] on the nominal plant over a grid of (ω_o, ω_c) from the matching values up, and
    whether each point satisfies the tuner's constraints (``feasible``: the same stability
    margins and Euler steps the tuner imposes, so the best bandwidth is chosen fairly)."""
    case = sc.case(case_name)
    space = sp.make_space(_raw(sc), case, case_name, None, bandwidth=True)
    w0 = np.array(space.start)
    grid = [(fo, fc) for fo in factors for fc in factors] if case.observer is not None else [(1.0, fc) for fc in factors]
    thetas = [np.log(w0 * (np.array([fo, fc]) if w0.size == 2 else np.array([fc]))) for fo, fc in grid]
    cases = [sp.apply(case, space, th) for th in thetas]
    rms = _map([(sc, c, None) for c in cases], workers)
    g = constraint_function(space, case, sc.sampling.Ts if sc.sampling is not None else VALIDATION_TS)
    feasible = [bool(np.all(np.asarray(g(th)).ravel() >= 0)) for th in thetas]
    return [{"w_o": float(np.exp(th[0])) if w0.size == 2 else math.nan, "w_c": float(np.exp(th[-1])), "rms_rad": r,
             "feasible": f, "case": c} for th, c, r, f in zip(thetas, cases, rms, feasible)]


def _raw(sc):
    import tomllib

    return tomllib.loads(sc.source)


def compare(sc, variants: dict, *, draws: int = COMPARE_DRAWS, seed: int = 0, workers: int = 2) -> list[dict]:
    """Per gain set: RMS on the nominal plant, mean and worst over held-out plant draws, and the
    sampled loop at 10 kHz with a 2^16 encoder (NaN: unstable or diverged)."""
    frs = plant_draws(sc.plant, draws, seed + HELD_OUT_OFFSET)
    tasks, index = [], []
    for label, case in variants.items():
        for fr in [None, "sampled", *frs]:
            tasks.append((sc, case, fr))
            index.append(label)
    rms = np.array(_map(tasks, workers))
    rows = []
    for label, case in variants.items():
        r = rms[[i for i, lab in enumerate(index) if lab == label]]
        rows.append({"gains": label, "rms_nominal_rad": float(r[0]), "rms_sampled_rad": float(r[1]),
                     "rms_draws_mean_rad": float(np.mean(r[2:])), "rms_draws_worst_rad": float(np.max(r[2:])),
                     "rms_draws": r[2:].tolist(), "case": case})
    return rows


def _mrad(v: float) -> str:
    return "diverged" if not np.isfinite(v) else f"{1e3 * v:.3f}"


def _gains_text(case) -> str:
    o, c = case.observer, case.controller
    if o is None:
        obs = "no observer"
    elif isinstance(o, ESO):
        obs = f"l = ({o.l1:.3g}, {o.l2:.3g}, {o.l3:.3g})"
    else:   # another kind: its tunable fields
        obs = ", ".join(f"{k} = {getattr(o, k):.3g}" for k in sp.tunable(o))
    ctrl = (f"kp = {c.kp:.3g}, kd = {c.kd:.3g}" if isinstance(c, PD)
            else ", ".join(f"{k} = {getattr(c, k):.3g}" for k in sp.tunable(c)))
    return f"{obs}; {ctrl}"


def report_section(sc, case_name: str, tuned: dict, *, bound_rms: float | None = None, draws: int = COMPARE_DRAWS,
                   seed: int = 0, workers: int = 2):
    """Markdown "tuned gains" section and a figure (fig, axes).

    tuned: {label: TuneResult or Case}, e.g. {"nominal-tuned": r1, "robust-tuned": r2}; the
    paper's gains (the scenario's) and the best point of the bandwidth sweep are added.
    bound_rms: the optimal-control bound [rad] to print beside them, if known.
    """
    case = sc.case(case_name)
    variants = {"paper": case}
    for label, t in tuned.items():
        variants[label] = t if not hasattr(t, "toml") else scen.parse(t.toml).case(case_name)
    sweep = bandwidth_sweep(sc, case_name, workers=workers)
    best_bw = min((r for r in sweep if np.isfinite(r["rms_rad"]) and r["feasible"]), key=lambda r: r["rms_rad"])
    best_any = min((r for r in sweep if np.isfinite(r["rms_rad"])), key=lambda r: r["rms_rad"])
    variants["best bandwidth"] = best_bw["case"]
    if best_any is not best_bw:
        variants["best bandwidth, unconstrained"] = best_any["case"]
    rows = compare(sc, variants, draws=draws, seed=seed, workers=workers)
    lines = ["## Tuned gains", "",
             f"Case `{case_name}`: RMS tracking error on the nominal plant and over {draws} held-out friction "
             f"draws ({distribution()[1]}; seed {seed + HELD_OUT_OFFSET}), and in the sampled loop at 10 kHz "
             f"with a 2^16 encoder. Best bandwidth: ω_o = {best_bw['w_o']:.3g}, ω_c = {best_bw['w_c']:.3g} rad/s, "
             f"the best of a {len(sweep)}-point sweep that satisfies the tuner's stability constraints"
             + ("" if best_any is best_bw else f" (unconstrained best: ω_o = {best_any['w_o']:.3g}, "
                f"ω_c = {best_any['w_c']:.3g} rad/s)") + ".", ""]
    cols = ["gains", "values", "nominal [mrad]", "draws mean [mrad]", "draws worst [mrad]", "sampled 10 kHz [mrad]"]
    tab = [dict(zip(cols, (r["gains"], _gains_text(r["case"]), f"{1e3 * r['rms_nominal_rad']:.3f}",
                           f"{1e3 * r['rms_draws_mean_rad']:.3f}", f"{1e3 * r['rms_draws_worst_rad']:.3f}",
                           _mrad(r["rms_sampled_rad"])))) for r in rows]
    if bound_rms is not None:
        tab.append(dict(zip(cols, ("optimal-control bound", "(any controller, friction known)", f"{1e3 * bound_rms:.3g}"))))
    lines.append(markdown_table(tab, cols))
    fig, axes = plot_comparison(rows, sweep)
    return "\n".join(lines) + "\n", (fig, axes), rows


def plot_comparison(rows, sweep):
    """Left: RMS per gain set, nominal and over draws; right: the bandwidth sweep's RMS map."""
    import matplotlib.pyplot as plt  # the backend is the caller's (the CLI chooses Agg)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    ax = axes[0]
    x = np.arange(len(rows))
    for i, r in enumerate(rows):
        ax.scatter(np.full(len(r["rms_draws"]), i) + 0.08, 1e3 * np.array(r["rms_draws"]), s=10, color="0.6")
    ax.bar(x - 0.15, [1e3 * r["rms_nominal_rad"] for r in rows], 0.3, label="nominal plant")
    ax.bar(x + 0.15, [1e3 * r["rms_draws_mean_rad"] for r in rows], 0.3, label="mean over draws (dots: each)")
    ax.set_xticks(x, [r["gains"].replace(", ", "\n") for r in rows], rotation=20, ha="right", fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("RMS tracking error [mrad]")
    ax.legend(fontsize=8)
    ax = axes[1]
    wo = sorted({r["w_o"] for r in sweep})
    wc = sorted({r["w_c"] for r in sweep})
    Z = np.full((len(wo), len(wc)), np.nan)
    F = np.zeros((len(wo), len(wc)), dtype=bool)
    for r in sweep:
        Z[wo.index(r["w_o"]), wc.index(r["w_c"])] = 1e3 * r["rms_rad"]
        F[wo.index(r["w_o"]), wc.index(r["w_c"])] = r["feasible"]
    im = ax.imshow(np.log10(Z), origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(wc)), [f"{w:.3g}" for w in wc])
    ax.set_yticks(range(len(wo)), [f"{w:.3g}" for w in wo])
    ax.set_xlabel("ω_c [rad/s]")
    ax.set_ylabel("ω_o [rad/s]")
    for i in range(len(wo)):
        for j in range(len(wc)):
            ax.text(j, i, "unstable" if np.isnan(Z[i, j]) else f"{Z[i, j]:.2g}" + ("" if F[i, j] else "*"),
                    ha="center", va="center", fontsize=7, color="w")
    fig.colorbar(im, ax=ax, label="log10 RMS [mrad]")
    ax.set_title("bandwidth sweep, nominal plant (*: violates the tuner's constraints)")
    return fig, axes


def tuned_gains_section(sc, case_name: str = "npd_nl_rej", *, robust: int = 16, seed: int = 0,
                        bound_rms: float | None = None, starts: int | None = None, max_iter: int = 15, progress=None):
    """Run the nominal and the robust tune of ``case_name`` and return ``report_section``'s
    (markdown, (fig, axes), rows) with both beside the paper's gains and the best bandwidth.
    Costs one nominal and one robust tune (docs/tune.md gives the times)."""
    from .tune import tune

    tuned = {"nominal-tuned": tune(sc, case_name, seed=seed, starts=starts, max_iter=max_iter, progress=progress)}
    if robust:
        tuned["robust-tuned"] = tune(sc, case_name, robust=robust, seed=seed, starts=starts, max_iter=max_iter,
                                     progress=progress)
    return report_section(sc, case_name, tuned, bound_rms=bound_rms, seed=seed)
