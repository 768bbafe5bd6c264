"""The paper's figures, recomputed. Each function returns (fig, axes); colours are fixed per case
so a case looks the same in every figure."""

import numpy as np

from ..observers.fal import fal_two_branch
from ..plotting import plt

CASE_COLORS = {"pd_true": "0.45", "pd_lin": "#9ecae1", "pd_lin_rej": "#1f77b4", "pd_nl": "#fdae6b",
               "pd_nl_rej": "#e6550d", "npd_nl_rej": "#2ca02c", "npd_lin_rej": "#9467bd"}
OBSERVER_COLORS = {"linear": "#1f77b4", "nonlinear": "#e6550d"}
CASE_LABELS = {"pd_true": "PD, true states", "pd_lin": "PD + linear ESO", "pd_lin_rej": "PD + linear ESO + rejection",
               "pd_nl": "PD + nonlinear ESO", "pd_nl_rej": "PD + nonlinear ESO + rejection",
               "npd_nl_rej": "NPD + nonlinear ESO + rejection", "npd_lin_rej": "NPD + linear ESO + rejection"}


def _label(name: str) -> str:
    return CASE_LABELS.get(name, name)


def fig2_fal(eps: float, *, a_values=(1 / 3, 1.0), span: float | None = None):
    """Fig. 2: fal(e) for a = 1/3 against the linear gain a = 1 (same l = 1), at linear zone ε."""
    span = span or max(20 * eps, 0.5)
    e = np.linspace(-span, span, 4001)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for a, c in zip(a_values, ("#e6550d", "#1f77b4")):
        lab = "linear, a = 1" if a == 1 else f"nonlinear, a = {a:.3g}"
        ax.plot(e, fal_two_branch(e, a, eps), color=c, label=lab)
        ez = np.linspace(-5 * eps, 5 * eps, 2001)
        ax2.plot(ez, fal_two_branch(ez, a, eps), color=c, label=lab)
    for axis in (ax, ax2):
        axis.axvline(eps, color="0.6", ls=":", lw=1)
        axis.axvline(-eps, color="0.6", ls=":", lw=1)
        axis.set_xlabel("error e [rad]")
        axis.set_ylabel("fal(e) [rad^a]")
        axis.grid(alpha=0.3)
        axis.legend()
    ax.set_title("Fig. 2: nonlinear gain fal(e) vs linear gain")
    ax2.set_title(f"zoom on the linear zone |e| < ε = {eps:g} rad")
    return fig, (ax, ax2)


def fig4_open_loop(ol, *, torque_text: str):
    """Fig. 4: open-loop responses of the linear and nonlinear observers on the same motion."""
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True, constrained_layout=True)
    axes[0].plot(ol.t, ol.u, "k", lw=1)
    axes[0].set_ylabel("torque u [N·m]")
    axes[0].set_title(f"Fig. 4: observers in open loop; {torque_text}")
    truth = (ol.x, ol.v, ol.F)
    keys = ("xhat", "vhat", "Fhat")
    ylabels = ("position [rad]", "velocity [rad/s]", "friction [N·m]")
    for ax, true, key, yl in zip(axes[1:], truth, keys, ylabels):
        ax.plot(ol.t, true, "k", lw=1.6, label="true")
        for name, est in ol.estimates.items():
            ax.plot(ol.t, est[key], color=OBSERVER_COLORS.get(name), lw=1, label=f"{name} observer")
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    return fig, axes


def fig_errors(results: dict, names, *, title: str):
    """Tracking error of several cases (Figs. 5 and 6)."""
    fig, ax = plt.subplots(figsize=(9, 4), constrained_layout=True)
    for name in names:
        r = results[name]
        ax.plot(r.t, r.e, color=CASE_COLORS.get(name), lw=1,
                label=f"{_label(name)} (RMS {r.metrics['rms_rad']:.4g} rad)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tracking error $x_r - x$ [rad]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig, ax


def fig7_reference(ref, t):
    """Fig. 7: the reference and its first two derivatives, all by automatic differentiation."""
    from ..model.reference import reference_function

    xr, vr, ar = (np.asarray(v).ravel() for v in reference_function(ref).map(t.size)(t[None, :]))
    fig, axes = plt.subplots(3, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    for ax, y, lab in zip(axes, (xr, vr, ar), ("$x_r$ [rad]", r"$\dot x_r$ [rad/s]", r"$\ddot x_r$ [rad/s²]")):
        ax.plot(t, y, "k")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].set_title("Fig. 7: reference trajectory, eq. (10), and its AD derivatives")
    axes[-1].set_xlabel("time [s]")
    return fig, axes


def fig8_tracking(res):
    fig, ax = plt.subplots(figsize=(9, 4), constrained_layout=True)
    ax.plot(res.t, res.xr, "k--", lw=1.2, label="reference $x_r$")
    ax.plot(res.t, res.x, color=CASE_COLORS.get(res.case), lw=1, label=f"position, {_label(res.case)}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position [rad]")
    ax.set_title("Fig. 8: position tracking response")
    ax.grid(alpha=0.3)
    ax.legend()
    return fig, ax


def fig9_friction(res):
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    ax.plot(res.t, res.F, "k:", lw=1.6, label="true friction F")
    ax.plot(res.t, res.Fhat, color=CASE_COLORS.get(res.case), lw=1, label=r"estimate $\hat F = -m\hat\delta$")
    ax.set_ylabel("friction [N·m]")
    ax.set_title(f"Fig. 9: true and estimated friction, nonlinear observer ({_label(res.case)})")
    ax.grid(alpha=0.3)
    ax.legend()
    ax2.plot(res.t, res.Fhat - res.F, color=CASE_COLORS.get(res.case), lw=1)
    ax2.set_ylabel(r"$\hat F - F$ [N·m]")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    return fig, (ax, ax2)


def fig_sensitivity(rows: list[dict]):
    """RMS of the reported cases against each unstated choice, with the paper's value."""
    params = ["eps", "horizon", "l1", "l2", "l3", "l_all", "bandwidth"]
    fig, axes = plt.subplots(2, 4, figsize=(16, 7), constrained_layout=True)
    axes.ravel()[-1].set_axis_off()
    for ax, param in zip(axes.ravel(), params):
        for case in dict.fromkeys(r["case"] for r in rows):
            sel = [r for r in rows if r["parameter"] == param and r["case"] == case]
            xs = [r["value"] for r in sel]
            ax.plot(xs, [r["rms_rad"] for r in sel], "o-", color=CASE_COLORS.get(case), label=_label(case))
            ax.axhline(sel[0]["paper_rms_rad"], color=CASE_COLORS.get(case), ls="--", lw=0.8)
        ax.set_yscale("log")
        if param in ("eps", "bandwidth"):
            ax.set_xscale("log")
        ax.set_xlabel({"eps": "ε [rad]", "horizon": "horizon [s]"}.get(param, f"{param} factor"))
        ax.set_ylabel("RMS error [rad]")
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Sensitivity of the RMS to the paper's unstated choices (dashed: the paper's values)")
    return fig, axes
