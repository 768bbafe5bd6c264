"""Plots of results; each function takes results and returns (fig, axes). Headless (Agg)."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_result(res, *, title: str | None = None):
    """Reference vs position, tracking error, true vs estimated friction, torque."""
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True, constrained_layout=True)
    ax = axes[0]
    ax.plot(res.t, res.xr, "k--", lw=1, label="reference $x_r$")
    ax.plot(res.t, res.x, "C0", lw=1, label="position $x$")
    ax.set_ylabel("position [rad]")
    ax.legend(loc="upper right")
    axes[1].plot(res.t, res.e, "C3", lw=1)
    axes[1].set_ylabel("error $x_r-x$ [rad]")
    axes[2].plot(res.t, res.F, "k", lw=1, label="true $F$")
    axes[2].plot(res.t, res.Fhat, "C1", lw=1, label=r"estimate $\hat F$")
    axes[2].set_ylabel("friction [N·m]")
    axes[2].legend(loc="upper right")
    axes[3].plot(res.t, res.u, "C2", lw=1)
    axes[3].set_ylabel("torque u [N·m]")
    axes[3].set_xlabel("time [s]")
    fig.suptitle(title or f"{res.case}: RMS error {res.metrics['rms_rad']:.4g} rad")
    return fig, axes
