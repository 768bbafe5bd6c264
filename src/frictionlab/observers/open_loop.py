"""Run an observer alone on recorded (or simulated) position and torque samples."""

import re

import casadi as ca
import numpy as np

from ..errors import ConfigError, IntegrationError
from ..integrate import Tolerances, cvodes, scaled_dae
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
    # One CVODES solve per sample interval, each on normalised time τ in [0, 1] with
    # t = t_k + τ·h_k and parameters (y_k, slope_k, t_k, u_k, h_k): an exact first-order hold of y
    # and zero-order hold of u, with a fresh start at every jump of u. (Replaying u through the
    # integrator's piecewise-constant "u" input instead failed with CV_ERR_FAILURE at rtol <= 1e-8
    # on a jagged torque record: CVODES did not restart cleanly at the jumps; cf. casadi#3189, a
    # multi-point CVODES call with a changing u failing where chained one-interval calls work.)
    tau, xh = ca.SX.sym("tau"), ca.SX.sym("xhat", 3)
    w = ca.SX.sym("w", 5)
    ts = w[2] + tau * w[4]
    ode = w[4] * eso_rhs(xh, w[0] + w[1] * (ts - w[2]), w[3], ca.DM(eso.vector()))
    scale = np.asarray(eso.state_scale(disturbance_scale), dtype=float)
    dae, _ = scaled_dae(tau, xh, ode, scale)
    dae["p"] = w
    step = cvodes("observe_step", dae, np.array([0.0, 1.0]), tol)
    # the step's output grid is (0, 1): keep only τ = 1 so that it chains as a recursion
    x0s, ps = ca.MX.sym("x0", 3), ca.MX.sym("p", 5)
    one = ca.Function("observe_interval", [x0s, ps], [step(x0=x0s, p=ps)["xf"][:, -1]])
    F = one.mapaccum("observe", t.size - 1)
    h = np.diff(t)
    W = np.vstack([y[:-1], np.diff(y) / h, t[:-1], u[:-1], h])
    x0 = np.asarray(xhat0, dtype=float)
    try:
        Xs = np.asarray(F(x0 / scale, W))
    except RuntimeError:
        # Failure path only: replay interval by interval to name the time where CVODES failed.
        xk = x0 / scale
        for k in range(t.size - 1):
            try:
                xk = one(xk, W[:, k])
            except RuntimeError as exc:
                flag = re.search(r'CVode returned "(\w+)"', str(exc))
                reason = flag.group(1) if flag else str(exc).strip().splitlines()[-1]
                raise IntegrationError(f"case 'observe': CVODES failed on the sample interval "
                                       f"[{t[k]:.6g}, {t[k + 1]:.6g}] s ({reason}); try looser tolerances "
                                       f"or a larger max_num_steps", case="observe", time=float(t[k])) from None
        raise
    X = np.hstack([x0[:, None], Xs * scale[:, None]])
    p = eso.vector()
    _, _, Fh = estimates(X, p)
    return {"t": t, "xhat": X[0], "vhat": X[1], "dhat": X[2], "Fhat": np.asarray(Fh).ravel()}
