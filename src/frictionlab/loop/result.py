"""Result object of a simulation: time series, metrics and solver statistics."""

import csv
import json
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


def tracking_metrics(t: np.ndarray, e: np.ndarray, u: np.ndarray, quad_final: np.ndarray) -> dict:
    """Metrics: RMS of e per eq. (8) from the CVODES quadrature of e² (not from grid samples),
    max |e| and max |u| on the output grid, and the control effort ∫u² dt."""
    T = t[-1] - t[0]
    ise, effort = float(quad_final[0]), float(quad_final[1])
    return {"rms_rad": float(np.sqrt(max(ise, 0.0) / T)), "max_abs_error_rad": float(np.max(np.abs(e))),
            "rms_torque_Nm": float(np.sqrt(max(effort, 0.0) / T)), "max_abs_torque_Nm": float(np.max(np.abs(u))),
            "effort_N2m2s": effort}
