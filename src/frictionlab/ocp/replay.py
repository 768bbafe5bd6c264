"""Replay of an optimal torque on the exact (non-smoothed) plant with CVODES.

One CVODES integrator over a single collocation interval takes the interval's torque (its values
at both ends, linear in between), start time, length and the optimiser's position/velocity
polynomials as parameters and is chained over the N intervals with ``mapaccum``, so CVODES
restarts at every torque node (a kink, or a jump where held) and never steps across one.
(Feeding the torque through the integrator's ``u`` input instead made CVODES fail with repeated
error-test failures at the first breakaway on this plant, CasADi 3.8.2.) The squared tracking
error is a CVODES quadrature, as in the closed loops.

Two replays:

* ``open`` (gains 0): the torque alone, open loop. Tracking on the low-speed Stribeck branch is
  open-loop unstable, so on long horizons a tiny torque mismatch grows until the axis runs away:
  this replay checks the optimiser only until the first breakaway.
* ``stabilised``: u = sat(u* + kp (x* − x) + kd (v* − v)) around the optimiser's own trajectory
  (x*, v*). If the optimiser's plant matched the exact one the correction would vanish; the replay
  is a trajectory of the exact plant within the same torque limit, so its RMS is achievable.
"""

import time

import casadi as ca
import numpy as np

from ..errors import IntegrationError
from ..integrate import Tolerances, scaled_dae
from ..model.plant import Plant, plant_rhs
from ..model.reference import Reference, derivatives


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
           kp: float = 0.0, kd: float = 0.0, tol: Tolerances = Tolerances(), x_init=(0.0, 0.0, 0.0)) -> dict:
    """Replay the torque on the exact plant: ``U_ends`` = (torque at the start, at the end) of each
    of the N intervals, linear in between (equal ends: held).

    X_nodes: optimiser's states at the interval start and its d collocation points, shape
    (3, N, d+1). kp [N·m/rad], kd [N·m·s/rad]: gains of the correction around (x*, v*) (0: open
    loop). Returns {"rms_rad", "t", "x", "v", "z", "rms_correction_Nm", "wall_s"} on the mesh grid.
    """
    N, d = mesh.N, mesh.d
    tau_nodes = mesh.tau
    # Time within an interval as s in [0, 1] (t = t_k + h s), so one integrator serves intervals
    # of any length h, a parameter like the torque and the optimiser's polynomials.
    s, x = ca.SX.sym("s"), ca.SX.sym("x", 3)
    w = ca.SX.sym("w", 4 + 2 * (d + 1))  # (u* at start, u* at end, t_k, h, x* nodes, v* nodes)
    h = w[3]
    L = _lagrange(tau_nodes, s)
    xs, vs = ca.dot(L, w[4:5 + d]), ca.dot(L, w[5 + d:])
    tt = ca.SX.sym("t")
    xr = ca.substitute(derivatives(ref, tt)[0], tt, w[2] + h * s)
    corr = kp * (xs - x[0]) + kd * (vs - x[1])
    u_star = w[0] + (w[1] - w[0]) * s
    u_free = u_star + corr
    u = ca.fmin(ca.fmax(u_free, -u_max), u_max) if np.isfinite(u_max) else u_free
    xdot, _ = plant_rhs(plant, x, u)
    scale = np.asarray(plant.state_scale())
    dae, _ = scaled_dae(s, x, h * xdot, scale, h * ca.vertcat((xr - x[0]) ** 2, (u - u_star) ** 2))
    dae["p"] = w
    opts = {"abstol": tol.atol, "reltol": tol.rtol, "max_num_steps": tol.max_num_steps, "show_eval_warnings": False}
    max_step = getattr(tol, "max_step", np.inf)
    if np.isfinite(max_step):
        # In s units: the physical step limit over the longest interval (shorter ones get less).
        opts["max_step_size"] = float(max_step / np.max(mesh.widths()))
    F = ca.integrator("bound_replay_step", "cvodes", dae, 0.0, 1.0, opts)
    xm, wm = ca.MX.sym("xs", 3), ca.MX.sym("ws", w.numel())
    out = F(x0=xm, p=wm)
    step = ca.Function("bound_replay", [xm, wm], [out["xf"], out["qf"]], ["x", "w"], ["xf", "q"])
    chain = step.mapaccum(N)
    ua, ub = (np.asarray(u, float)[None, :] for u in U_ends)
    grid = mesh.grid()
    W = np.vstack([ua, ub, grid[None, :-1], np.diff(grid)[None, :], X_nodes[0].T, X_nodes[1].T])
    t0 = time.perf_counter()
    try:
        Xf, Q = chain(np.asarray(x_init, float) / scale, W)
    except RuntimeError as exc:
        raise IntegrationError(f"bound replay: CVODES failed ({str(exc).splitlines()[-1]}); "
                               f"try looser tolerances or a larger max_num_steps", case="bound replay") from None
    wall = time.perf_counter() - t0
    X = np.hstack([np.asarray(x_init, float)[:, None], np.asarray(Xf) * scale[:, None]])
    Q = np.asarray(Q).sum(axis=1)
    T = mesh.t_end
    return {"rms_rad": float(np.sqrt(max(Q[0], 0.0) / T)), "rms_correction_Nm": float(np.sqrt(max(Q[1], 0.0) / T)),
            "t": mesh.grid(), "x": X[0], "v": X[1], "z": X[2], "wall_s": wall}
