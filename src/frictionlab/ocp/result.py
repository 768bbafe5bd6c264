"""Result object of the bound: the optimum, its starts, replays and mesh check."""

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class BoundResult:
    """Best tracking found by Ipopt with full knowledge of plant and reference (a local optimum:
    an achievable benchmark, tight where the starts agree, not a certified lower bound:
    ``certified`` is False and ``rms_best_found_rad`` is the same number as ``rms_bound_rad``).

    t: interval boundaries [s]; x, v, z: optimiser's states there; u: mean torque on each interval,
    u_ends (2 × N): torque at each interval's start and end (linear in between, equal where held) [N·m].
    iterations, solve_wall_s: Ipopt's iterations and time along the best start's mesh sequence
    (``sequence``: one dict per level, coarsest first; the starts are solved on the coarsest).
    starts: one dict per start (name, status, rms_rad, iterations, wall_s). replay_open /
    replay_stabilised: CVODES replays on the exact plant through the actuator (rms_rad, ratio, peak
    torque and rate applied, within_limits). mesh: the N vs 2N check (None: not run).
    rms_achievable_rad: smallest RMS of a replay inside every limit (None: none was, see
    achievable_reason). verified: the optimiser's own number reproduced by its replay (and mesh
    check when run). stages: the ledger, one dict per stage (stage, N, status, iterations, wall_s);
    total_wall_s: the whole computation (the starts' stages overlap when run in parallel).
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
    u_ends: np.ndarray | None = None
    starts: list = field(default_factory=list)
    replay_open: dict = field(default_factory=dict)
    replay_stabilised: dict = field(default_factory=dict)
    replay_backoff: dict = field(default_factory=dict)
    mesh: dict | None = None
    inverse_dynamics: dict = field(default_factory=dict)
    sequence: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    rms_achievable_rad: float | None = None
    achievable_from: str | None = None
    achievable_reason: str = ""
    verified: bool = False
    verification: str = ""
    stages: list = field(default_factory=list)
    starts_wall_s: float = 0.0
    workers: int = 1
    total_wall_s: float = 0.0
    w: np.ndarray | None = field(default=None, repr=False)
    lam_x: np.ndarray | None = field(default=None, repr=False)
    lam_g: np.ndarray | None = field(default=None, repr=False)
    transcription: object = field(default=None, repr=False)

    @property
    def spread_rad(self) -> float:
        """max − min RMS over the starts that converged (0 with one start)."""
        ok = [s["rms_rad"] for s in self.starts if s["success"]]
        return float(max(ok) - min(ok)) if ok else float("nan")

    @property
    def widths(self) -> np.ndarray:
        """The N interval lengths [s]."""
        return np.diff(self.t)

    @property
    def peak_torque(self) -> float:
        """max |u| [N·m] (attained at a node: the torque is linear or constant in between)."""
        return float(np.max(np.abs(self.u_ends)))

    @property
    def peak_rate(self) -> float:
        """Largest |du/dt| [N·m/s]: the slope of a linear torque, or a held torque's jump over its
        hold period (the rate limit's discrete form, as constrained)."""
        a, b = self.u_ends
        if self.hold is None:
            return float(np.max(np.abs(b - a) / self.widths))
        steps = np.abs(np.diff(a))
        return float(np.max(steps)) / self.hold if steps.size else 0.0

    @property
    def binding(self) -> list[str]:
        """The limits the optimal torque reaches (to 0.1 %): "u_max", "rate_max"."""
        out = []
        if math.isfinite(self.u_max) and self.peak_torque >= 0.999 * self.u_max:
            out.append("u_max")
        if math.isfinite(self.rate_max) and self.peak_rate >= 0.999 * self.rate_max:
            out.append("rate_max")
        return out

    #: The optimiser's value is a local optimum, never a certified lower bound (docs/ocp.md,
    #: "A certified lower bound?": the convex relaxations tried give 0).
    certified = False

    @property
    def total_iterations(self) -> int:
        """Ipopt iterations of every stage: all starts, the sequence, back-off and mesh check."""
        return int(sum(s["iterations"] for s in self.stages))

    def summary(self) -> dict:
        """JSON-ready dict (no arrays)."""
        def f(v):
            return None if v is None or (isinstance(v, float) and not np.isfinite(v)) else v
        ro, rs = self.replay_open, self.replay_stabilised
        return {
            "status": self.status, "success": self.success, "rms_bound_rad": self.rms_bound_rad,
            "rms_best_found_rad": self.rms_bound_rad, "certified": self.certified,
            "verified": self.verified, "verification": self.verification,
            "rms_replay_rad": rs.get("rms_rad"), "replay_ratio": rs.get("ratio"),
            "replay_peak_torque_Nm": rs.get("peak_torque_Nm"), "replay_peak_rate_Nm_per_s": rs.get("peak_rate_Nm_per_s"),
            "replay_within_limits": rs.get("within_limits"),
            "replay_within_10pct": rs.get("within_10pct"),
            "replay_agrees_within_tolerance": rs.get("agrees_within_tolerance"),
            "replay_correction_rms_Nm": rs.get("rms_correction_Nm"),
            "rms_replay_open_loop_rad": ro.get("rms_rad"), "replay_open_loop_ratio": ro.get("ratio"),
            "backoff_check": self.replay_backoff or None,
            "rms_achievable_rad": self.rms_achievable_rad, "achievable_from": self.achievable_from,
            "achievable_reason": self.achievable_reason,
            "iterations": self.iterations, "solve_wall_s": self.solve_wall_s, "best_start": self.best_start,
            "total_wall_s": self.total_wall_s, "total_iterations": self.total_iterations, "stages": self.stages,
            "starts_wall_s": self.starts_wall_s, "workers": self.workers,
            "starts": self.starts, "starts_spread_rad": f(self.spread_rad),
            "mesh_check": self.mesh, "inverse_dynamics": self.inverse_dynamics or None, "u_max_Nm": f(self.u_max), "rate_max_Nm_per_s": f(self.rate_max),
            "hold_s": self.hold, "N": self.N, "degree": self.degree, "eps_v_rad_per_s": self.eps_v,
            "t_end_s": self.t_end, "max_abs_torque_Nm": self.peak_torque,
            "max_abs_rate_Nm_per_s": self.peak_rate,
            "binding_limits": self.binding, "mesh_sequence": self.sequence,
            "interval_s": [float(np.min(self.widths)), float(np.max(self.widths))], "notes": self.notes,
        }
