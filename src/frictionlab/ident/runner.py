"""An open- or closed-loop sampled run of the true plant for synthetic experiments.

Per sample k: y[k] = Q(x(t[k]) + n[k]); torque u[k] = u_ff[k] + kp[k]·(x_r[k] − x) + kd[k]·(v_r[k] − v)
+ w[k] on the true states (an idealised experiment controller: the identification sees only y
and the logged torque); the plant integrates over [t[k], t[k+1]] with u[k] held, by the RK4 step
of ``sampled.plant_step`` (the same model and substeps as the sampled servo loop). w is torque
noise (current-loop ripple) in the applied torque, and the log records the torque applied, as a
drive logging its measured current does. A white error between logged and applied torque would
be replayed by any output-error fit as a disturbance: at 0.5 % of Fs it integrates to a position
random walk of ~0.01·√t rad on the paper's axis, far above the encoder quantum (docs/logs.md). Everything runs
inside one CasADi mapaccum; numpy only prepares the rows.
"""

import numpy as np
import casadi as ca

from ..errors import IntegrationError
from ..model.plant import Plant
from ..model.reference import Step
from ..sampled.loop import quantise
from ..sampled.plant_step import plant_step_function, substeps

ROW_NAMES = ("xr", "vr", "uff", "kp", "kd", "n_y", "w_u")
#: Samples per inlined block: the mapaccum folds blocks (a 20,000-call mapaccum is slow to build).
BLOCK = 50


def _block_function(plant: Plant, Ts: float, nsub: int) -> ca.Function:
    pstep = plant_step_function(plant, Step(amplitude=0.0), Ts, nsub)
    x, q = ca.SX.sym("x", 3), ca.SX.sym("qstep")
    R = ca.SX.sym("rows", len(ROW_NAMES), BLOCK)
    xk, outs = x, []
    for j in range(BLOCK):
        xr, vr, uff, kp, kd, n_y, w_u = (R[i, j] for i in range(len(ROW_NAMES)))
        y = quantise(xk[0] + n_y, q)
        u = uff + kp * (xr - xk[0]) + kd * (vr - xk[1]) + w_u
        outs.append(ca.vertcat(y, u, u, xk))
        xk, _ = pstep(0, xk, ca.DM.zeros(2), u)
    return ca.Function("ident_block", [x, R, q], [xk, ca.horzcat(*outs)], ["x", "rows", "qstep"],
                       ["x_next", "out"], {"cse": True})


def run(plant: Plant, Ts: float, rows: dict, *, qstep: float, x0=(0.0, 0.0, 0.0), name: str = "experiment") -> dict:
    """Run N samples; ``rows`` maps ROW_NAMES to arrays of length N (missing rows are 0).

    Returns numpy arrays t, y (encoder), u (logged torque), u_true (applied), x, v, z.
    """
    N = len(next(iter(rows.values())))
    nb = -(-N // BLOCK)
    R = np.zeros((len(ROW_NAMES), nb * BLOCK))
    for i, key in enumerate(ROW_NAMES):
        if key in rows:
            R[i, :N] = rows[key]
    f = _block_function(plant, Ts, substeps(Ts))
    F = f.mapaccum("ident_run", nb)
    _, out = F(np.asarray(x0, float), R, qstep)
    out = out.full()[:, :N]
    if not np.all(np.isfinite(out)):
        k = int(np.argmax(~np.all(np.isfinite(out), axis=0)))
        raise IntegrationError(f"{name}: plant diverged near t = {k * Ts:.6g} s (Ts = {Ts:g} s)", case=name, time=k * Ts)
    t = np.arange(N) * Ts
    return {"t": t, "y": out[0], "u": out[1], "u_true": out[2], "x": out[3], "v": out[4], "z": out[5]}
