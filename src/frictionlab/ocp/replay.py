"""Replay of an optimal torque on the exact (non-smoothed) plant with CVODES, through the actuator.

One CVODES integrator over a single collocation interval takes the interval's torque (its values
at both ends, linear in between), start time, length and the optimiser's position/velocity
polynomials as parameters and is chained over the N intervals with ``mapaccum``, so CVODES
restarts at every torque node (a kink, or a jump where held) and never steps across one.
(Feeding the torque through the integrator's ``u`` input instead made CVODES fail with repeated
error-test failures at the first breakaway on this plant, CasADi 3.8.2.) The squared tracking
error is a CVODES quadrature, as in the closed loops.

The torque reaches the plant through the one actuator model of ``model/actuator.py``, as in the
closed loops: the command is saturated to ±u_max and, under a rate limit, the applied torque u_a
is a state with du_a/dt = ``rate_limited_rhs`` (|du_a/dt| < rate_max always), starting at the
optimiser's first torque. The applied torque and its rate are sampled ``SAMPLES`` times per
interval and their peaks reported, so a replay is called achievable only on what it applied.

Two replays:

* ``open`` (gains 0): the torque alone, open loop. Tracking on the low-speed Stribeck branch is
  open-loop unstable, so on long horizons a tiny torque mismatch grows until the axis runs away:
  this replay checks the optimiser only until the first breakaway.
* ``stabilised``: command sat(u* + kp (x* − x) + kd (v* − v)) around the optimiser's own
  trajectory (x*, v*). If the optimiser's plant matched the exact one the correction would vanish;
  the replay is a trajectory of the exact plant inside the same limits, so its RMS is achievable.
"""

import math
import time

import casadi as ca
import numpy as np

from ..errors import IntegrationError
from ..integrate import Tolerances, scaled_dae
from ..model.actuator import Actuator, rate_limited_rhs
from ..model.plant import Plant, plant_rhs
from ..model.reference import Reference, derivatives

#: Samples of the applied torque and its rate per collocation interval (at s = 1/8, 2/8, ..., 1
#: of it) for the reported peaks; at N = 2000 on the paper an interval is 7-29 ms, so 1-4 ms apart,
#: against the rate limiter's 0.1 ms lag (its rate is below rate_max by construction anyway).
SAMPLES = 8


def _lagrange(tau_nodes: np.ndarray, s):
    """Lagrange basis polynomials on ``tau_nodes`` evaluated at the symbol s."""
    out = []
    for r, tr in enumerate(tau_nodes):
        b = 1
        for q, tq in enumerate(tau_nodes):
            if q != r:
                b = b * (s - tq) / (tr - tq)
        out.append(b)
    return ca.vertcat(*out)


def replay(plant: Plant, ref: Reference, mesh, X_nodes: np.ndarray, U_ends, *, u_max: float,
           rate_max: float = math.inf, kp: float = 0.0, kd: float = 0.0, tol: Tolerances = Tolerances(),
           x_init=(0.0, 0.0, 0.0)) -> dict:
    """Replay the torque on the exact plant through the actuator (|u| <= u_max, |du/dt| <= rate_max):
    ``U_ends`` = (torque at the start, at the end) of each of the N intervals, linear in between
    (equal ends: held).

    X_nodes: optimiser's states at the interval start and its d collocation points, shape
    (3, N, d+1). kp [N·m/rad], kd [N·m·s/rad]: gains of the correction around (x*, v*) (0: open
    loop). Returns {"rms_rad", "t", "x", "v", "z", "rms_correction_Nm", "peak_torque_Nm",
    "peak_rate_Nm_per_s", "within_limits", "wall_s"} (states on the mesh grid).
    """
    actuator = Actuator(u_max=u_max, rate_max=rate_max)
    N, d = mesh.N, mesh.d
    tau_nodes = mesh.tau
    limited = actuator.rate_limited
    # Time within an interval as s in [0, 1] (t = t_k + h s), so one integrator serves intervals
    # of any length h, a parameter like the torque and the optimiser's polynomials.
    s, x = ca.SX.sym("s"), ca.SX.sym("x", 4 if limited else 3)
    w = ca.SX.sym("w", 4 + 2 * (d + 1))  # (u* at start, u* at end, t_k, h, x* nodes, v* nodes)
    h = w[3]
    L = _lagrange(tau_nodes, s)
    xs, vs = ca.dot(L, w[4:5 + d]), ca.dot(L, w[5 + d:])
    tt = ca.SX.sym("t")
    xr = ca.substitute(derivatives(ref, tt)[0], tt, w[2] + h * s)
    corr = kp * (xs - x[0]) + kd * (vs - x[1])
    u_star = w[0] + (w[1] - w[0]) * s
    u_cmd = actuator.apply(u_star + corr)
    u = x[3] if limited else u_cmd
    xdot, _ = plant_rhs(plant, x[:3], u)
    if limited:
        xdot = ca.vertcat(xdot, rate_limited_rhs(u_cmd, x[3], actuator.rate_max))
        rate = xdot[3]
    else:  # the applied torque is the saturated command itself: its total time derivative
        rate = ca.jacobian(u_cmd, s) / h + ca.jtimes(u_cmd, x, xdot)
    scale = np.asarray(plant.state_scale() + ((plant.friction.Fs,) if limited else ()))
    dae, _ = scaled_dae(s, x, h * xdot, scale, h * ca.vertcat((xr - x[0]) ** 2, (u - u_star) ** 2))
    dae["p"] = w
    opts = {"abstol": tol.atol, "reltol": tol.rtol, "max_num_steps": tol.max_num_steps, "show_eval_warnings": False}
    max_step = getattr(tol, "max_step", np.inf)
    if np.isfinite(max_step):
        # In s units: the physical step limit over the longest interval (shorter ones get less).
        opts["max_step_size"] = float(max_step / np.max(mesh.widths()))
    s_out = np.arange(1, SAMPLES + 1) / SAMPLES
    F = ca.integrator("bound_replay_step", "cvodes", dae, 0.0, list(s_out), opts)
    nx = x.numel()
    xm, wm = ca.MX.sym("xs", nx), ca.MX.sym("ws", w.numel())
    out = F(x0=xm, p=wm)
    step = ca.Function("bound_replay", [xm, wm], [out["xf"][:, -1], out["qf"][:, -1], out["xf"]],
                       ["x", "w"], ["xf", "q", "xs"])
    chain = step.mapaccum(N)
    ua, ub = (np.asarray(u, float)[None, :] for u in U_ends)
    grid = mesh.grid()
    W = np.vstack([ua, ub, grid[None, :-1], np.diff(grid)[None, :], X_nodes[0].T, X_nodes[1].T])
    x0 = np.r_[np.asarray(x_init, float), [float(ua[0, 0])] if limited else []]
    t0 = time.perf_counter()
    try:
        Xf, Q, Xs = chain(x0 / scale, W)
    except RuntimeError as exc:
        raise IntegrationError(f"bound replay: CVODES failed ({str(exc).splitlines()[-1]}); "
                               f"try looser tolerances or a larger max_num_steps", case="bound replay") from None
    # The applied torque and its rate at the samples (and at t = 0).
    Xs0 = np.hstack([x0[:, None], np.asarray(Xs) * scale[:, None]])
    S0 = np.r_[0.0, np.tile(s_out, N)]
    W0 = np.hstack([W[:, :1], np.repeat(W, SAMPLES, axis=1)])
    probe = ca.Function("bound_replay_probe", [s, x, w], [u, rate]).map(Xs0.shape[1])
    uu, rr = (np.asarray(a).ravel() for a in probe(S0[None, :], Xs0, W0))
    wall = time.perf_counter() - t0
    X = np.hstack([x0[:3, None], np.asarray(Xf)[:3] * scale[:3, None]])
    Q = np.asarray(Q).sum(axis=1)
    T = mesh.t_end
    peak_u, peak_rate = float(np.max(np.abs(uu))), float(np.max(np.abs(rr)))
    return {"rms_rad": float(np.sqrt(max(Q[0], 0.0) / T)), "rms_correction_Nm": float(np.sqrt(max(Q[1], 0.0) / T)),
            "peak_torque_Nm": peak_u, "peak_rate_Nm_per_s": peak_rate,
            "within_limits": within_limits(peak_u, peak_rate, u_max, rate_max),
            "t": mesh.grid(), "x": X[0], "v": X[1], "z": X[2], "wall_s": wall}


#: A replay is inside a limit when its peak is at most the limit × (1 + LIMIT_SLACK) (0.1 %).
LIMIT_SLACK = 1e-3


def within_limits(peak_torque: float, peak_rate: float, u_max: float, rate_max: float) -> bool:
    """Both peaks inside their limits to LIMIT_SLACK (an infinite limit always holds)."""
    return bool(peak_torque <= u_max * (1 + LIMIT_SLACK) and peak_rate <= rate_max * (1 + LIMIT_SLACK))
