"""Result object of the bound: the optimum, its starts, replays and mesh check."""

from dataclasses import dataclass, field

import numpy as np


@dataclass
class BoundResult:
    """Best tracking found by Ipopt with full knowledge of plant and reference (a local optimum:
    an achievable benchmark, tight where the starts agree, not a certified lower bound).

    t: interval boundaries [s]; x, v, z: optimiser's states there; u: torque on each interval [N·m].
    starts: one dict per start (name, status, rms_rad, iterations, wall_s). replay_open /
    replay_stabilised: CVODES replays on the exact plant (rms_rad, ratio). mesh: the N vs 2N check.
    """

    status: str
    success: bool
    rms_bound_rad: float
    iterations: int
    solve_wall_s: float
    best_start: str
    u_max: float
    rate_max: float
    hold: float | None
    N: int
    degree: int
    eps_v: float
    t_end: float
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    z: np.ndarray
    u: np.ndarray
    xr: np.ndarray
    starts: list = field(default_factory=list)
    replay_open: dict = field(default_factory=dict)
    replay_stabilised: dict = field(default_factory=dict)
    replay_backoff: dict = field(default_factory=dict)
    mesh: dict | None = None
    inverse_dynamics: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    w: np.ndarray | None = field(default=None, repr=False)
    lam_x: np.ndarray | None = field(default=None, repr=False)
    lam_g: np.ndarray | None = field(default=None, repr=False)
    transcription: object = field(default=None, repr=False)

    @property
    def spread_rad(self) -> float:
        """max − min RMS over the starts that converged (0 with one start)."""
        ok = [s["rms_rad"] for s in self.starts if s["success"]]
        return float(max(ok) - min(ok)) if ok else float("nan")

    def summary(self) -> dict:
        """JSON-ready dict (no arrays)."""
        def f(v):
            return None if v is None or (isinstance(v, float) and not np.isfinite(v)) else v
        ro, rs = self.replay_open, self.replay_stabilised
        return {
            "status": self.status, "success": self.success, "rms_bound_rad": self.rms_bound_rad,
            "rms_replay_rad": rs.get("rms_rad"), "replay_ratio": rs.get("ratio"),
            "replay_within_10pct": rs.get("within_10pct"), "replay_correction_rms_Nm": rs.get("rms_correction_Nm"),
            "rms_replay_open_loop_rad": ro.get("rms_rad"), "replay_open_loop_ratio": ro.get("ratio"),
            "backoff_check": self.replay_backoff or None,
            "rms_achievable_rad": (self.replay_backoff or {}).get("rms_replay_rad", rs.get("rms_rad")),
            "iterations": self.iterations, "solve_wall_s": self.solve_wall_s, "best_start": self.best_start,
            "starts": self.starts, "starts_spread_rad": f(self.spread_rad),
            "mesh_check": self.mesh, "inverse_dynamics": self.inverse_dynamics or None, "u_max_Nm": f(self.u_max), "rate_max_Nm_per_s": f(self.rate_max),
            "hold_s": self.hold, "N": self.N, "degree": self.degree, "eps_v_rad_per_s": self.eps_v,
            "t_end_s": self.t_end, "max_abs_torque_Nm": float(np.max(np.abs(self.u))), "notes": self.notes,
        }
