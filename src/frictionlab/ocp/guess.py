"""Initial guesses for the bound, each clipped to the torque limit.

* inverse dynamics (NUMERICS.md): x = x_r, v = ẋ_r, z integrated along ẋ_r by CVODES,
  u = m·ẍ_r + F(z, ẋ_r) at the torque nodes (averaged over each hold block where held);
* a closed loop's own trajectory (e.g. the NPD loop run with the same saturation), sampled at
  the collocation points, its torque at the torque nodes (averaged over each hold block where held).
"""

import casadi as ca
import numpy as np

from ..integrate import Tolerances, cvodes, run
from ..loop.result import SimResult
from ..model.friction import lugre
from ..model.plant import Plant
from ..model.reference import Reference, derivatives
from .collocation import Transcription, radau_coefficients


def _block_mean(tr: Transcription, u_points: np.ndarray) -> np.ndarray:
    """The M torque values from a torque given at the collocation points: interpolated at the
    nodes (linear torque), or its mean over each hold block (Radau weights)."""
    m = tr.mesh
    if m.linear:
        return np.interp(m.grid(), m.points(), u_points)
    _, _, B = radau_coefficients(m.d)
    per_interval = u_points.reshape(m.N, m.d) @ B
    return per_interval.reshape(m.M, m.per).mean(axis=1)


def clipped(tr: Transcription, X: np.ndarray, u_points: np.ndarray, u_max: float) -> np.ndarray:
    """w0 from states and a torque at the collocation points, the torque averaged per hold block
    and clipped to ±u_max."""
    return tr.pack(X, np.clip(_block_mean(tr, u_points), -u_max, u_max))


def inverse_dynamics_torque(tr: Transcription, plant: Plant, ref: Reference,
                            tol: Tolerances = Tolerances()) -> tuple[np.ndarray, np.ndarray]:
    """States (x_r, ẋ_r, z along ẋ_r) and the exact torque m·ẍ_r + F at the collocation points:
    the torque that makes the exact plant follow the reference exactly."""
    tp = tr.mesh.points()
    t, z = ca.SX.sym("t"), ca.SX.sym("z")
    _, vr, ar = derivatives(ref, t)
    zdot, _ = lugre(plant.friction, z * plant.friction.z_max, vr)
    dae = {"t": t, "x": z, "ode": zdot / plant.friction.z_max}
    F = cvodes("bound_guess_z", dae, np.r_[0.0, tp], tol)
    out, _, _ = run(F, case="bound inverse-dynamics guess", x0=tr.x_init[2] / plant.friction.z_max)
    zp = out["xf"].ravel()[1:] * plant.friction.z_max
    rp = tr.ref_points
    _, force = lugre(plant.friction, ca.DM(zp), ca.DM(rp["vr"]))
    u = plant.m * rp["ar"] + np.asarray(force).ravel()
    return np.vstack([rp["xr"], rp["vr"], zp]), u


def from_trajectory(tr: Transcription, res: SimResult, u_max: float) -> np.ndarray:
    """w0 from a simulated trajectory (linear interpolation onto the collocation points)."""
    tp = tr.mesh.points()
    X = np.vstack([np.interp(tp, res.t, getattr(res, k)) for k in ("x", "v", "z")])
    return clipped(tr, X, np.interp(tp, res.t, res.u), u_max)


def refine(tr_fine: Transcription, tr_coarse: Transcription, w_coarse: np.ndarray) -> np.ndarray:
    """w0 on a finer mesh from a coarse solution: states interpolated, torques interpolated
    (linear torque: exactly the coarse torque, which the finer mesh contains) or sampled (held)."""
    Xc, Uc = tr_coarse.unpack(w_coarse)
    tc = np.r_[0.0, tr_coarse.mesh.points()]
    Xc = np.hstack([tr_coarse.x_init[:, None], Xc])
    tf = tr_fine.mesh.points()
    X = np.vstack([np.interp(tf, tc, Xc[i]) for i in range(3)])
    cg = tr_coarse.mesh.control_grid()
    if tr_coarse.mesh.linear and tr_fine.mesh.linear:
        return tr_fine.pack(X, np.interp(tr_fine.mesh.grid(), cg, Uc))
    mid = 0.5 * (tr_fine.mesh.control_grid()[1:] + tr_fine.mesh.control_grid()[:-1])
    U = Uc[np.clip(np.searchsorted(cg, mid, side="right") - 1, 0, Uc.size - 1)]
    return tr_fine.pack(X, U)


def refine_multipliers(tr_fine: Transcription, tr_coarse: Transcription, lam_x: np.ndarray,
                       lam_g: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Multipliers on the bisected mesh from the coarse ones (linear torque only, else None): the
    torque bounds' interpolated at the fine nodes; the collocation equations' interpolated in time
    at the fine points and halved (each equation carries h times the dynamics, and h is halved);
    each coarse rate constraint's for both halves of its interval. With them the N solve starts
    warm: on the paper under a 3 N·m/s rate limit, 45 iterations at N = 2000 instead of 98."""
    mc, mf = tr_coarse.mesh, tr_fine.mesh
    if not (mc.linear and mf.linear) or mf.N != 2 * mc.N:
        return None
    from .collocation import NX

    nc, nf = NX * mc.d * mc.N, NX * mf.d * mf.N
    lx = np.zeros(tr_fine.nw)
    lx[nf:] = np.interp(mf.grid(), mc.grid(), np.asarray(lam_x)[nc:])
    lg = np.zeros(nf + tr_fine.n_rate)
    lc = np.asarray(lam_g)[:nc].reshape((NX, mc.d * mc.N), order="F")
    tc, tf = mc.points(), mf.points()
    lg[:nf] = 0.5 * np.vstack([np.interp(tf, tc, lc[i]) for i in range(NX)]).ravel(order="F")
    if tr_fine.n_rate and tr_coarse.n_rate:
        lg[nf:] = np.repeat(np.asarray(lam_g)[nc:], 2)
    return lx, lg
