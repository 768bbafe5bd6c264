"""Result object of a simulation: time series, metrics and solver statistics."""

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class SimResult:
    """Time series on the output grid (SI units) plus metrics and CVODES statistics.

    Arrays have one entry per output time. ``xhat``, ``vhat``, ``Fhat`` are the estimates the
    controller used (the true states where the case has no observer).
    """

    case: str
    t: np.ndarray
    x: np.ndarray          # position [rad]
    v: np.ndarray          # velocity [rad/s]
    z: np.ndarray          # bristle state [rad]
    xhat: np.ndarray
    vhat: np.ndarray
    Fhat: np.ndarray       # estimated friction torque [N·m]
    u: np.ndarray          # applied torque [N·m]
    F: np.ndarray          # true friction torque [N·m]
    xr: np.ndarray         # reference position [rad]
    vr: np.ndarray
    metrics: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    sim_wall_s: float = float("nan")   # the integration itself [s]
    success: bool = True
    build_wall_s: float = float("nan")  # building and compiling the loop [s]; ~0 when cached

    @property
    def e(self) -> np.ndarray:
        """Tracking error x_r − x [rad]."""
        return self.xr - self.x

    SERIES = ("t", "xr", "vr", "x", "v", "z", "xhat", "vhat", "F", "Fhat", "u")

    def summary(self) -> dict:
        """JSON-ready summary: case, metrics, integration and build wall times, solver statistics."""
        return {"case": self.case, **self.metrics, "sim_wall_s": self.sim_wall_s, "build_wall_s": _finite_or_none(self.build_wall_s),
                "stats": {k: (float(v) if isinstance(v, (float, np.floating)) else int(v)) for k, v in self.stats.items()}}

    def to_frame(self):
        """The time series as a pandas DataFrame (columns SERIES and e, one row per output time)."""
        import pandas as pd

        return pd.DataFrame({**{name: np.asarray(getattr(self, name)) for name in self.SERIES}, "e": self.e})

    def plot(self, *, title: str | None = None):
        """Reference vs position, error, true vs estimated friction, torque; returns (fig, axes)."""
        from ..plotting import plot_result

        return plot_result(self, title=title)

    def divergence(self) -> str:
        """Why this run diverged (``divergence``), or "" when it stayed within the bound."""
        finite = all(np.isfinite(np.asarray(getattr(self, n), dtype=float)).all() for n in self.SERIES)
        e = np.abs(np.asarray(self.e, dtype=float))
        return divergence(float(e.max()) if e.size else 0.0, travel(self.xr, float(self.x[0]) if self.x.size else 0.0),
                          finite=finite)

    def to_json(self) -> str:
        return json.dumps(self.summary())

    def write_csv(self, path: Path) -> None:
        cols = [np.asarray(getattr(self, name)) for name in self.SERIES]
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(list(self.SERIES) + ["e"])
            for row in zip(*cols, self.e):
                w.writerow([f"{value:.12g}" for value in row])


def _finite_or_none(v: float):
    """JSON has no NaN: a time that was not measured is null."""
    return None if v != v else float(v)


def tracking_metrics(t: np.ndarray, e: np.ndarray, u: np.ndarray, quad_final: np.ndarray, *,
                     u_max: float = math.inf, rate_integral: float | None = None,
                     saturated_time: float | None = None) -> dict:
    """Metrics: RMS of e per eq. (8) from the CVODES quadrature of e² (not from grid samples),
    max |e| and max |u| on the output grid, the control effort ∫u² dt, the RMS torque rate
    sqrt(∫(du/dt)² dt / T) and the fraction of the time in saturation.

    The sampled loop passes its own ∫(du/dt)² dt (per-sample differences of the applied torque
    over Ts, from rest) and time in saturation (samples whose command exceeds u_max, times Ts);
    in continuous time both come from the output grid: differences of the applied torque over
    dt_out, and the grid points where |u| has reached u_max."""
    T = t[-1] - t[0]
    ise, effort = float(quad_final[0]), float(quad_final[1])
    if rate_integral is None:
        rate = np.diff(u) / np.diff(t) if u.size > 1 else np.zeros(1)
        rms_rate = float(np.sqrt(np.mean(rate**2)))
    else:
        rms_rate = float(np.sqrt(max(rate_integral, 0.0) / T))
    if saturated_time is None:
        saturated = float(np.mean(np.abs(u) >= u_max * (1 - 1e-12))) if math.isfinite(u_max) else 0.0
    else:
        saturated = float(saturated_time / T)
    return {"rms_rad": float(np.sqrt(max(ise, 0.0) / T)), "max_abs_error_rad": float(np.max(np.abs(e))),
            "rms_torque_Nm": float(np.sqrt(max(effort, 0.0) / T)), "max_abs_torque_Nm": float(np.max(np.abs(u))),
            "effort_N2m2s": effort, "rms_torque_rate_Nm_per_s": rms_rate, "saturated_fraction": saturated}


# A loop diverged when its error leaves a bound far above anything a working loop shows: the
# paper's seven cases reach max|e| <= 0.47 rad on a travel of 2.65 rad (bound 265 rad); the runs
# that ran away in the robustness sweep had RMS errors of 5e3-2e6 rad. A reference that does not
# move gets the floor.
DIVERGENCE_FACTOR = 100.0
DIVERGENCE_FLOOR_RAD = 1.0


def travel(xr, x0: float = 0.0) -> float:
    """The span the position must cover [rad]: the reference's range with the initial position."""
    xr = np.asarray(xr, dtype=float)
    return float(max(xr.max(initial=x0), x0) - min(xr.min(initial=x0), x0))


def divergence_bound(span: float) -> float:
    """The largest |e| [rad] a run may reach without counting as diverged."""
    return DIVERGENCE_FACTOR * max(span, DIVERGENCE_FLOOR_RAD)


def divergence(max_abs_e: float, span: float, *, finite: bool = True) -> str:
    """The one divergence criterion (``simulate`` and sweeps): a non-finite state or error, or
    max |e| above ``divergence_bound(span)``, span being the reference's travel [rad] (``travel``).
    Returns why the run diverged, or "" when it did not."""
    if not finite or not math.isfinite(max_abs_e):
        return "diverged: a state or the error is not finite"
    bound = divergence_bound(span)
    if max_abs_e > bound:
        return (f"diverged: max|e| = {max_abs_e:.3g} rad exceeds the bound {bound:.3g} rad "
                f"({DIVERGENCE_FACTOR:g} x the reference's travel of {span:.3g} rad, at least {DIVERGENCE_FLOOR_RAD:g} rad)")
    return ""
