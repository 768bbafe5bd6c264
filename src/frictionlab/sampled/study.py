"""The sampling study: linear and nonlinear observers with PD and NPD at 1-10 kHz and
2^12-2^20-count encoders (table rows and a figure)."""

import math

import numpy as np

from ..errors import ConfigError, IntegrationError
from ..integrate import Horizon
from ..loop.closed import simulate
from ..tables import markdown_table
from ..observers.eso import ESO
from .discrete import check_step_stability
from .loop import encoder_step, simulate_sampled

STUDY_CASES = ("pd_lin_rej", "pd_nl_rej", "npd_nl_rej", "npd_lin_rej")


def run_sampling_study(scenario, *, rates_hz=(1000, 2000, 5000, 10000), counts=(2**12, 2**16, 2**20),
                       cases=STUDY_CASES, discretisation: str = "euler", delay: bool | None = None,
                       noise_std: float | None = None, seed: int | None = None, t_end: float | None = None,
                       continuous: bool = True, compiled: bool = True) -> list[dict]:
    """One row per (case, rate, encoder counts): the sampled loop's tracking metrics.

    Parameters
    ----------
    scenario : Scenario
        Plant, reference, horizon, actuator (u_max) and cases; its ``[sampling]`` section, if
        any, supplies delay, noise_std and seed unless given here.
    rates_hz : sample rates [Hz]; counts : encoder counts per revolution (None: ideal sensor).
    discretisation : "euler" (every observer: the ESO's forward Euler, another kind's own
        ``step``) or "zoh" (linear ESOs; every other observer uses its Euler step, and the row
        says which).
    t_end : horizon [s] (default: the scenario's).
    continuous : add each case's continuous-loop RMS (CVODES) as ``rms_continuous_rad``.
    compiled : run the compiled loop (built once per rate: every case shares its structure).

    Returns
    -------
    list of dict with keys case, observer, controller, discretisation, rate_hz, Ts_s,
    encoder_counts, encoder_step_rad, rms_rad, max_abs_error_rad, rms_torque_Nm,
    max_abs_torque_Nm, rms_continuous_rad, status ("ok", or why the row has no numbers),
    sim_wall_s. Unstable discretisations and diverged runs give NaN metrics, not an exception.
    """
    sc = scenario
    smp = sc.sampling
    delay = (smp.delay if smp is not None else False) if delay is None else delay
    noise_std = (smp.noise_std if smp is not None else 0.0) if noise_std is None else noise_std
    seed = (smp.seed if smp is not None else 0) if seed is None else seed
    horizon = sc.horizon if t_end is None else Horizon(t_end=t_end, dt_out=min(sc.horizon.dt_out, t_end))
    for r in rates_hz:
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r <= 0:
            raise ConfigError(f"rates_hz entry {r!r} is invalid: must be a finite number > 0 [Hz]")
    rows = []
    for name in cases:
        case = sc.case(name)
        if case.observer is None:
            raise ConfigError(f"case {name!r} has no observer; the sampling study compares observers")
        zoh_ok = isinstance(case.observer, ESO) and case.observer.linear
        disc = discretisation if (discretisation == "euler" or zoh_ok) else "euler"
        rms_c = (simulate(sc.plant, sc.reference, case, horizon=horizon, tol=sc.tolerances,
                          actuator=sc.actuator).metrics["rms_rad"] if continuous else math.nan)
        for rate in rates_hz:
            Ts = 1.0 / rate
            base = {"case": name, "observer": case.observer_label, "controller": case.controller.kind,
                    "discretisation": disc, "rate_hz": rate, "Ts_s": Ts, "rms_continuous_rad": rms_c}
            try:
                check_step_stability(case.observer, Ts, disc)
            except ConfigError as exc:
                rows += [_failed(base, n, f"unstable: {exc}") for n in counts]
                continue
            for n in counts:
                # Every case and encoder at one rate shares one structure: the loop is built and
                # compiled (or loaded from the disk cache) once, then only evaluated.
                try:
                    res = simulate_sampled(sc.plant, sc.reference, case, Ts=Ts, horizon=horizon, discretisation=disc,
                                           delay=delay, encoder_counts=n, noise_std=noise_std, seed=seed,
                                           actuator=sc.actuator, compiled=compiled)
                except IntegrationError as exc:
                    rows.append(_failed(base, n, f"diverged: {exc}"))
                    continue
                m = res.metrics
                rows.append({**base, "encoder_counts": n, "encoder_step_rad": encoder_step(n), "rms_rad": m["rms_rad"],
                             "max_abs_error_rad": m["max_abs_error_rad"], "rms_torque_Nm": m["rms_torque_Nm"],
                             "max_abs_torque_Nm": m["max_abs_torque_Nm"], "status": "ok",
                             "sim_wall_s": res.sim_wall_s, "build_wall_s": res.build_wall_s})
    return rows


def _failed(base, n, why):
    return {**base, "encoder_counts": n, "encoder_step_rad": encoder_step(n), "rms_rad": math.nan,
            "max_abs_error_rad": math.nan, "rms_torque_Nm": math.nan, "max_abs_torque_Nm": math.nan,
            "status": why, "sim_wall_s": math.nan, "build_wall_s": math.nan}


def format_table(rows) -> str:
    """Markdown table: one line per (case, rate), one RMS column per encoder resolution [mrad]."""
    counts = sorted({r["encoder_counts"] for r in rows}, key=lambda n: math.inf if n is None else n)
    keyed = {}
    for r in rows:
        keyed.setdefault((r["case"], r["rate_hz"]), {})[r["encoder_counts"]] = r
    count_cols = [f"RMS [mrad], {'ideal' if n is None else f'2^{int(round(math.log2(n)))}'}" for n in counts]
    lines = []
    for (case, rate), by_n in keyed.items():
        any_row = next(iter(by_n.values()))
        cells = [f"{1e3 * by_n[n]['rms_rad']:.3f}" if n in by_n and by_n[n]["status"] == "ok" else
                 (by_n[n]["status"].split(":")[0] if n in by_n else "") for n in counts]
        lines.append({"case": case, "observer": any_row["observer"], "controller": any_row["controller"],
                      "rate [kHz]": f"{rate / 1e3:g}", **dict(zip(count_cols, cells)),
                      "continuous [mrad]": f"{1e3 * any_row['rms_continuous_rad']:.3f}"})
    return markdown_table(lines, ["case", "observer", "controller", "rate [kHz]", *count_cols, "continuous [mrad]"])


def plot_sampling_study(rows):
    """RMS tracking error against sample rate, one panel per encoder resolution, one line per
    case; the continuous loop's RMS dashed. Returns (fig, axes)."""
    import matplotlib.pyplot as plt  # the backend is the caller's (the CLI chooses Agg)

    counts = sorted({r["encoder_counts"] for r in rows}, key=lambda n: math.inf if n is None else n)
    cases = list(dict.fromkeys(r["case"] for r in rows))
    fig, axes = plt.subplots(1, len(counts), figsize=(4.2 * len(counts), 3.8), sharey=True, squeeze=False,
                             constrained_layout=True)
    axes = axes[0]
    for ax, n in zip(axes, counts):
        for i, case in enumerate(cases):
            sel = sorted((r for r in rows if r["case"] == case and r["encoder_counts"] == n), key=lambda r: r["rate_hz"])
            if not sel:
                continue
            rate = np.array([r["rate_hz"] for r in sel]) / 1e3
            rms = np.array([r["rms_rad"] for r in sel])
            ax.plot(rate, rms, "o-", color=f"C{i}", label=case)
            if np.isfinite(sel[0]["rms_continuous_rad"]):
                ax.axhline(sel[0]["rms_continuous_rad"], color=f"C{i}", ls="--", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("sample rate [kHz]")
        ax.set_title("ideal encoder" if n is None else f"{n} counts/rev (2^{int(round(math.log2(n)))})")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("RMS tracking error [rad]")
    axes[-1].legend(loc="best", fontsize=8)
    fig.suptitle("Sampled-data loop: RMS error vs rate and encoder resolution (dashed: continuous loop)")
    return fig, axes
