"""Plots of results; each function takes results and returns (fig, axes).

Importing this module leaves matplotlib's backend alone (a notebook keeps its inline figures);
the ``frictionlab`` command chooses Agg for itself.
"""

import inspect

import matplotlib.pyplot as plt
import numpy as np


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


def plot_sweep(table, *, metric: str = "rms_rad", kind: str = "ecdf", ax=None, cases=None, limits=None):
    """A sweep's ``metric`` per case over its ok runs: empirical CDFs (kind="ecdf") or box plots
    (kind="box"), on a log axis when the values span more than a decade; ``limits`` (low, high)
    of the metric axis."""
    if kind not in ("ecdf", "box"):
        raise ValueError(f"kind = {kind!r} is invalid: must be 'ecdf' or 'box'")
    ok = table[table["status"] == "ok"]
    cases = list(dict.fromkeys(table["case"])) if cases is None else list(cases)
    data = [np.sort(ok.loc[ok["case"] == c, metric].to_numpy(dtype=float)) for c in cases]
    if ax is None:
        fig, ax = plt.subplots(figsize=(8, 4.8) if kind == "ecdf" else (8, 0.5 * len(cases) + 1.5),
                               constrained_layout=True)
    else:
        fig = ax.figure
    values = np.concatenate([d for d in data if d.size]) if any(d.size for d in data) else np.array([1.0])
    log = values.min() > 0 and values.max() / values.min() > 10
    if kind == "ecdf":
        for i, (c, d) in enumerate(zip(cases, data)):
            if d.size:
                ax.step(d, np.arange(1, d.size + 1) / d.size, where="post", color=f"C{i % 10}", lw=1.3,
                        label=f"{c} (n={d.size})")
        ax.set_xlabel(metric)
        ax.set_ylabel("fraction of runs <= value")
        ax.grid(alpha=0.3)
        if any(d.size for d in data):
            ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8)
        else:  # every run failed or diverged: say so (and no legend warning on the command line)
            ax.text(0.5, 0.5, f"no successful runs: no {metric} to show", ha="center", va="center",
                    transform=ax.transAxes)
        if log:
            ax.set_xscale("log")
        if limits is not None:
            ax.set_xlim(*limits)
    else:
        keep = [(c, d) for c, d in zip(cases, data) if d.size]
        if not keep:  # every run failed: an empty figure that says so, not a matplotlib error
            ax.text(0.5, 0.5, f"no successful runs: no {metric} to show", ha="center", va="center",
                    transform=ax.transAxes)
            return fig, ax
        params = inspect.signature(ax.boxplot).parameters  # matplotlib 3.10 renamed vert and labels
        names = [c for c, _ in keep]
        ax.boxplot([d for _, d in keep], whis=(1, 99), showfliers=True, flierprops={"markersize": 2},
                   **({"orientation": "horizontal"} if "orientation" in params else {"vert": False}),
                   **({"tick_labels": names} if "tick_labels" in params else {"labels": names}))
        ax.set_xlabel(f"{metric} (whiskers: p1-p99)")
        ax.invert_yaxis()
        ax.grid(alpha=0.3, axis="x")
        if log:
            ax.set_xscale("log")
        if limits is not None:
            ax.set_xlim(*limits)
    return fig, ax
