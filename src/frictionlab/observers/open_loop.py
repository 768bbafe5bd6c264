"""Run an observer alone on recorded (or simulated) position and torque samples."""

import casadi as ca
import numpy as np

from ..errors import ConfigError
from ..integrate import Tolerances, cvodes, run, scaled_dae
from .eso import ESO, eso_rhs, estimates


def observe(eso: ESO, t, y, u, *, xhat0=(0.0, 0.0, 0.0), tol: Tolerances = Tolerances(),
            disturbance_scale: float = 100.0) -> dict:
    """Observer estimates from samples of position y [rad] and torque u [N·m] at times t [s].

    Between samples y is interpolated linearly and u is held (zero-order hold, as a drive applies
    it). Returns a dict of arrays on t: "xhat", "vhat", "dhat", "Fhat".
    """
    t, y, u = (np.asarray(a, dtype=float).ravel() for a in (t, y, u))
    if not (t.size == y.size == u.size) or t.size < 2:
        raise ConfigError(f"observe: t, y, u must have equal lengths >= 2, got {t.size}, {y.size}, {u.size}")
    if np.any(np.diff(t) <= 0) or not np.all(np.isfinite(np.r_[t, y, u])):
        raise ConfigError("observe: t must be strictly increasing and t, y, u finite")
    ts, xh = ca.SX.sym("t"), ca.SX.sym("xhat", 3)
    # Per-interval inputs (y_k, slope_k, t_k, u_k) give an exact first-order hold of y.
    w = ca.SX.sym("w", 4)
    y_t = w[0] + w[1] * (ts - w[2])
    ode = eso_rhs(xh, y_t, w[3], ca.DM(eso.vector()))
    dae, _ = scaled_dae(ts, xh, ode, eso.state_scale(disturbance_scale))
    dae["u"] = w
    F = cvodes("observe", dae, t, tol)
    slopes = np.diff(y) / np.diff(t)
    W = np.vstack([y[:-1], slopes, t[:-1], u[:-1]])
    W = np.hstack([W[:, :1], W])  # column k acts on (t[k-1], t[k]]; column 0 on the empty [t0, t0]
    out, _, _ = run(F, case="observe", x0=np.asarray(xhat0, float) / eso.state_scale(disturbance_scale), u=W)
    X = out["xf"] * np.asarray(eso.state_scale(disturbance_scale))[:, None]
    p = eso.vector()
    _, _, Fh = estimates(X, p)
    return {"t": t, "xhat": X[0], "vhat": X[1], "dhat": X[2], "Fhat": np.asarray(Fh).ravel()}
