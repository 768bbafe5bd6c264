"""The bound: several Ipopt starts, the best kept, replayed on the exact plant, mesh-checked.

Starts (each clipped to the torque limit):

* ``inverse_dynamics``: the reference's inverse dynamics;
* ``loop``: the trajectory of a closed loop of the scenario (the NPD loop by default) run with
  the same saturation;
* ``homotopy``: the inverse-dynamics guess solved with a blunt |v| (ε_v = 1e-2, then 1e-3 rad/s),
  each solution warm-starting the next, ending at the requested ε_v.
"""

import math

import numpy as np

from ..integrate import Horizon, Tolerances
from ..loop.closed import Case, simulate
from ..model.actuator import Actuator
from ..model.plant import Plant
from ..model.reference import Reference
from . import guess, ipopt
from .collocation import Transcription, bisect, mesh_sequence, sample_reference, transcribe
from .ipopt import SolveError
from .problem import HOMOTOPY_EPS, BoundOptions
from .replay import replay
from .result import BoundResult

STARTS = ("inverse_dynamics", "loop", "homotopy")

#: Torque margin left to the stabiliser in the back-off replay: the OCP is re-solved at
#: (1 − margin)·u_max and replayed with the full u_max (10%: on the paper at u_max = 0.3 N·m over
#: 5 s the stabiliser used 0.002 N·m rms, well inside the 0.03 N·m margin).
REPLAY_MARGIN = 0.1

#: Stabilised replay: correction bandwidth ω [rad/s] around the optimiser's trajectory,
#: kp = m ω², kd = 2 m ω (critically damped on the inertia alone). ω = 400 gives kd = 2 N·m·s/rad,
#: above the steepest negative slope of the Stribeck curve (~1.5 N·m·s/rad for the paper), which
#: a weaker correction (ω = 100) could not overcome: its replay drifted off by 4e-4 rad.
REPLAY_OMEGA = 400.0

#: The optimiser's RMS (its objective ×1e-6: f is in mrad²) from an Ipopt solution.
def rms_of(sol: dict) -> float:
    return float(math.sqrt(max(sol["f"], 0.0) * 1e-6))


def _record(name: str, sol: dict | None, status=None, iterations=0, wall=0.0) -> dict:
    if sol is None:
        return {"name": name, "status": status, "success": False, "rms_rad": None,
                "iterations": iterations, "wall_s": wall}
    return {"name": name, "status": sol["status"], "success": sol["success"], "rms_rad": rms_of(sol),
            "iterations": sol["iterations"], "wall_s": sol["wall_s"]}


def _solve(tr, w0, opts, eps_v, label, **kw):
    return ipopt.solve(tr, w0, u_max=opts.u_max, rate_max=opts.rate_max, eps_v=eps_v, tol=opts.tol,
                       max_iter=opts.max_iter, progress=opts.progress, print_every=opts.print_every,
                       label=label, raise_on_failure=False, **kw)


def _homotopy(tr, w0, opts, label):
    """Solve from w0 through the ε_v homotopy (blunt |v| first), each solution and its multipliers
    warm-starting the next; iterations and time summed."""
    sol, its, wall, w, lam = None, 0, 0.0, w0, None
    for eps in [e for e in HOMOTOPY_EPS if e > opts.eps_v] + [opts.eps_v]:
        kw = {} if lam is None else {"lam_x0": lam[0], "lam_g0": lam[1]}
        sol = _solve(tr, w, opts, eps, f"{label}, eps_v = {eps:g})", **kw)
        its, wall = its + sol["iterations"], wall + sol["wall_s"]
        if not sol["success"]:
            break
        w, lam = sol["w"], (sol["lam_x"], sol["lam_g"])
    return {**sol, "iterations": its, "wall_s": wall}


def run_starts(tr: Transcription, plant: Plant, ref: Reference, opts: BoundOptions, *, starts=STARTS,
               loop_case: Case | None = None, loop_result=None, tol: Tolerances = Tolerances(),
               inverse=None) -> tuple[list, list]:
    """Solve from each start. Returns (records, solutions); a failed start is recorded, not raised.

    The ``loop`` start uses ``loop_result`` (a SimResult run with the same saturation) when given,
    else simulates ``loop_case`` with |u| <= u_max."""
    records, sols = [], []
    X_id, u_id = inverse if inverse is not None else guess.inverse_dynamics_torque(tr, plant, ref, tol)
    w_id = guess.clipped(tr, X_id, u_id, opts.u_max)
    for name in starts:
        if name == "inverse_dynamics":
            sol = _solve(tr, w_id, opts, opts.eps_v, "bound (inverse-dynamics start)")
        elif name == "loop":
            res = loop_result
            if res is None and loop_case is None:
                records.append(_record(name, None, status="skipped: no loop case"))
                continue
            if res is None:
                dt = min(1e-3, float(np.min(tr.mesh.widths())) / 4)
                res = simulate(plant, ref, loop_case, horizon=Horizon(tr.mesh.t_end, dt), tol=tol,
                               actuator=Actuator(u_max=opts.u_max))
            sol = _solve(tr, guess.from_trajectory(tr, res, opts.u_max), opts, opts.eps_v,
                         f"bound ({res.case} start)")
            name = f"loop:{res.case}"
        elif name == "homotopy":
            sol = _homotopy(tr, w_id, opts, "bound (homotopy start")
        else:
            raise ValueError(f"bound: unknown start {name!r}; allowed: {STARTS}")
        records.append(_record(name, sol))
        sols.append((name, sol))
    return records, sols


def stabilised_gains(plant: Plant) -> tuple[float, float]:
    return plant.m * REPLAY_OMEGA**2, 2 * plant.m * REPLAY_OMEGA


def bound(plant: Plant, ref: Reference, *, t_end: float, opts: BoundOptions = BoundOptions(),
          starts=STARTS, loop_case: Case | None = None, loop_result=None, mesh_check: bool = True,
          backoff: bool = True, tol: Tolerances = Tolerances()) -> BoundResult:
    """Best tracking RMS [rad] over [0, t_end] under ``opts``' limits, with replays and mesh check.

    Raises SolveError (Ipopt's status, iterations and what to change) when no start converges.
    """
    meshes = mesh_sequence(opts, t_end, ref, plant)
    tr = transcribe(plant, ref, opts, t_end, mesh=meshes[0])
    inverse = guess.inverse_dynamics_torque(tr, plant, ref, tol)
    records, sols = run_starts(tr, plant, ref, opts, starts=starts, loop_case=loop_case, loop_result=loop_result,
                               tol=tol, inverse=inverse)
    ok = [(n, s) for n, s in sols if s["success"]]
    if not ok:
        worst = sols[-1][1] if sols else {"status": "no start run", "iterations": 0}
        summary = "; ".join(f"{r['name']}: {r['status']} after {r['iterations']} iterations" for r in records)
        raise SolveError(f"bound: no start converged ({summary}); {ipopt.ADVICE.get(worst['status'], 'check the limits and N')}",
                         status=worst["status"], iterations=worst["iterations"])
    name, best = min(ok, key=lambda ns: ns[1]["f"])
    # Mesh sequencing: each halving contains the coarser torque, so the coarse optimum is a
    # near-solution there and the solve stays on its branch (cold solves on the fine mesh of this
    # non-convex problem land on other local optima and take several times more iterations).
    path = [_level(tr, best)]
    for mesh in meshes[1:]:
        tr2 = transcribe(plant, ref, opts, t_end, mesh=mesh)
        sol = _solve(tr2, guess.refine(tr2, tr, best["w"]), opts, opts.eps_v, f"bound (mesh sequence, N = {mesh.N})")
        path.append(_level(tr2, sol))
        if not sol["success"]:
            raise SolveError(f"bound: the mesh sequence failed at N = {mesh.N}: Ipopt returned {sol['status']!r} after "
                             f"{sol['iterations']} iterations (N = {tr.mesh.N} had converged); "
                             f"{ipopt.ADVICE.get(sol['status'], 'try sequence = 0 or another N')}",
                             status=sol["status"], iterations=sol["iterations"])
        tr, best = tr2, sol
    if len(meshes) > 1:
        inverse = guess.inverse_dynamics_torque(tr, plant, ref, tol)
    X, U = tr.unpack(best["w"])
    E = tr.ends(X)
    rms = rms_of(best)
    res = BoundResult(status=best["status"], success=True, rms_bound_rad=rms,
                      iterations=sum(p["iterations"] for p in path), solve_wall_s=sum(p["wall_s"] for p in path),
                      best_start=name, u_max=opts.u_max, rate_max=opts.rate_max,
                      hold=opts.hold, N=tr.mesh.N, degree=opts.degree, eps_v=opts.eps_v, t_end=float(t_end),
                      t=tr.mesh.grid(), x=E[0], v=E[1], z=E[2], u=tr.interval_torque(U),
                      u_ends=np.vstack(tr.torque_ends(U)),
                      xr=sample_reference(ref, tr.mesh.grid())["xr"],
                      starts=records, w=best["w"], lam_x=best["lam_x"], lam_g=best["lam_g"])
    res.sequence = path
    res.transcription = tr
    res.inverse_dynamics = exact_tracking_check(tr, inverse[1], opts)
    nodes = tr.nodes(X)
    # Position resolution of the replay: CVODES' relative tolerance on the largest position.
    # Below it the bound is zero to this toolchain and a ratio of two residues means nothing.
    floor = tol.rtol * float(np.max(np.abs(res.xr)))
    for key, gains in (("replay_open", (0.0, 0.0)), ("replay_stabilised", stabilised_gains(plant))):
        rp = replay(plant, ref, tr.mesh, nodes, res.u_ends, u_max=opts.u_max, kp=gains[0], kd=gains[1], tol=tol)
        ratio = rp["rms_rad"] / rms if rms > 0 else float("inf")
        setattr(res, key, {"rms_rad": rp["rms_rad"], "ratio": ratio, "within_10pct": bool(abs(ratio - 1) <= 0.1),
                           "floor_rad": floor,
                           "agrees_within_tolerance": bool(abs(rp["rms_rad"] - rms) <= 0.1 * rms + floor),
                           "rms_correction_Nm": rp["rms_correction_Nm"], "kp": gains[0], "kd": gains[1],
                           "wall_s": rp["wall_s"]})
    # The back-off check verifies an optimum that rides the limit; where the limit does not bind
    # it would only re-solve a different, binding problem.
    if backoff and "u_max" in res.binding:
        res.replay_backoff = backoff_replay(tr, best, plant, ref, opts, tol)
    if mesh_check:
        res.mesh = check_mesh(tr, best, plant, ref, opts, t_end)
        if "abs_change_rad" in res.mesh:
            res.mesh["floor_rad"] = floor
            res.mesh["agrees_within_tolerance"] = bool(res.mesh["abs_change_rad"] <= 0.05 * res.mesh["rms_2N_rad"] + floor)
    res.notes = notes_for(res, plant)
    return res


def _level(tr: Transcription, sol: dict) -> dict:
    return {"N": tr.mesh.N, "status": sol["status"], "iterations": sol["iterations"], "wall_s": sol["wall_s"],
            "rms_rad": rms_of(sol)}


def exact_tracking_check(tr: Transcription, u: np.ndarray, opts: BoundOptions) -> dict:
    """Does the reference's exact inverse-dynamics torque satisfy the limits? Then a controller
    with full knowledge tracks exactly (RMS 0) in continuous time, and the optimiser's small
    number is the residue of holding the torque constant over each interval. ``u``: that torque
    at the collocation points."""
    peak = float(np.max(np.abs(u)))
    tp = tr.mesh.points()
    rate = float(np.max(np.abs(np.diff(u) / np.diff(tp)))) if u.size > 1 else 0.0
    feasible = peak <= opts.u_max and rate <= opts.rate_max and opts.hold is None
    return {"peak_torque_Nm": peak, "peak_rate_Nm_per_s": rate, "exact_tracking_feasible": bool(feasible)}


def backoff_replay(tr: Transcription, best: dict, plant: Plant, ref: Reference, opts: BoundOptions,
                   tol: Tolerances) -> dict:
    """Re-solve at (1 − REPLAY_MARGIN)·u_max (warm from ``best``) and replay that torque, stabilised,
    on the exact plant with the full u_max: the margin is the stabiliser's torque authority, so
    the replay is a trajectory of the exact plant within the limit and its RMS is achievable."""
    import dataclasses

    o2 = dataclasses.replace(opts, u_max=opts.u_max * (1 - REPLAY_MARGIN))
    sol = _solve(tr, best["w"], o2, opts.eps_v, "bound (replay back-off)", lam_x0=best["lam_x"], lam_g0=best["lam_g"])
    its, wall = sol["iterations"], sol["wall_s"]
    if not sol["success"]:
        sol = _solve(tr, best["w"], o2, opts.eps_v, "bound (replay back-off, cold)")
        its, wall = its + sol["iterations"], wall + sol["wall_s"]
    out = {"margin": REPLAY_MARGIN, "u_max_Nm": o2.u_max, "status": sol["status"], "iterations": its, "wall_s": wall}
    if sol["success"]:
        X, U = tr.unpack(sol["w"])
        kp, kd = stabilised_gains(plant)
        rp = replay(plant, ref, tr.mesh, tr.nodes(X), tr.torque_ends(U), u_max=opts.u_max, kp=kp, kd=kd, tol=tol)
        r0 = rms_of(sol)
        ratio = rp["rms_rad"] / r0 if r0 > 0 else float("inf")
        out.update({"rms_optimiser_rad": r0, "rms_replay_rad": rp["rms_rad"], "ratio": ratio,
                    "within_10pct": bool(abs(ratio - 1) <= 0.1), "rms_correction_Nm": rp["rms_correction_Nm"]})
    return out


def check_mesh(tr: Transcription, best: dict, plant: Plant, ref: Reference, opts: BoundOptions, t_end: float) -> dict:
    """Re-solve on 2N intervals (every interval halved) from the N solution, which that mesh
    contains (piecewise-linear torque); relative change of the RMS."""
    import dataclasses

    opts2 = dataclasses.replace(opts, N=2 * tr.mesh.N)
    tr2 = transcribe(plant, ref, opts2, t_end, mesh=bisect(tr.mesh))
    sol = _solve(tr2, guess.refine(tr2, tr, best["w"]), opts2, opts.eps_v, "bound (mesh check, 2N)")
    rms1 = rms_of(best)
    out = {"N2": tr2.mesh.N, "status": sol["status"], "iterations": sol["iterations"], "wall_s": sol["wall_s"]}
    if sol["success"]:
        rms2 = rms_of(sol)
        rel = abs(rms2 - rms1) / max(rms2, 1e-300)
        out.update({"rms_2N_rad": rms2, "abs_change_rad": abs(rms2 - rms1), "rel_change": rel,
                    "within_5pct": bool(rel < 0.05)})
    return out


def _widths(res: BoundResult) -> str:
    w = res.widths
    return f"{w[0]:.3g} s" if np.ptp(w) < 1e-9 * w.max() else f"{w.min():.3g}-{w.max():.3g} s"


def notes_for(res: BoundResult, plant: Plant) -> list[str]:
    fr = plant.friction
    notes = ["local optimum of a non-convex NLP: an achievable benchmark with full knowledge of plant and "
             "reference, tight where the starts agree; not a certified lower bound"]
    idyn = res.inverse_dynamics
    if idyn.get("exact_tracking_feasible"):
        notes.append(f"the reference's inverse-dynamics torque (peak {idyn['peak_torque_Nm']:.4g} N·m) satisfies the "
                     f"limits: with full knowledge exact tracking is feasible, the bound in continuous time is 0, and "
                     f"{res.rms_bound_rad:.3g} rad is the residue of a piecewise-linear torque on {_widths(res)} "
                     f"intervals (it falls as h^4)")
    binding = res.binding
    if not binding:
        notes.append("no actuator limit binds: the bound is (near) zero up to discretisation, a valid answer")
    if "rate_max" in binding:
        notes.append(f"the rate limit binds: |du/dt| <= {res.rate_max:g} N·m/s holds for the optimal torque; the "
                     f"stabilised replay's correction (rms {res.replay_stabilised.get('rms_correction_Nm', float('nan')):.2g} N·m) "
                     f"is clipped to u_max only, not rate-limited")
    if res.u_max <= fr.Fc:
        notes.append(f"u_max = {res.u_max:g} N·m <= Fc = {fr.Fc:g} N·m: the axis cannot slide, only deflect "
                     f"the bristles (|x| <~ u_max/sigma0); the bound is close to the reference's own RMS")
    rs = res.replay_stabilised
    if not rs.get("within_10pct", False):
        if rs.get("agrees_within_tolerance"):
            notes.append(f"the bound ({res.rms_bound_rad:.3g} rad) and its stabilised replay ({rs['rms_rad']:.3g} rad) "
                         f"differ by less than the replay's resolution (CVODES rtol x max|x_r| = {rs['floor_rad']:.2g} "
                         f"rad): they agree to that tolerance and their ratio is not meaningful")
        else:
            notes.append("stabilised replay of the optimal torque differs from the optimiser's RMS by more than 10%"
                         + (" (the optimum rides the torque limit: the correction has no authority left)"
                            if "u_max" in binding else ""))
    mesh = res.mesh or {}
    if "within_5pct" in mesh and not mesh["within_5pct"]:
        notes.append(f"mesh check: N = {mesh['N2']} changes the bound by {mesh['rel_change']:.3g} relative, "
                     f"{mesh['abs_change_rad']:.2g} rad absolute"
                     + (f", within the replay's resolution {mesh['floor_rad']:.2g} rad" if mesh.get("agrees_within_tolerance") else ""))
    bo = res.replay_backoff
    if bo and "within_10pct" in bo:
        notes.append(f"back-off check: at {bo['u_max_Nm']:g} N·m the optimiser reaches {bo['rms_optimiser_rad']:.3g} rad "
                     f"and its stabilised replay on the exact plant within u_max {bo['rms_replay_rad']:.3g} rad "
                     f"(ratio {bo['ratio']:.3g}): an achievable value under u_max")
    if not res.replay_open.get("within_10pct", False):
        notes.append("open-loop replay differs by more than 10%: open-loop tracking on the low-speed Stribeck "
                     "branch is unstable, a small torque mismatch grows after the first breakaway")
    return notes


def warm_resolve(res: BoundResult, opts: BoundOptions) -> dict:
    """Re-solve the same mesh at ``opts``' limits, warm-started from ``res`` (primal and multipliers)."""
    return _solve(res.transcription, res.w, opts, opts.eps_v, f"bound (warm start, u_max = {opts.u_max:g})",
                  lam_x0=res.lam_x, lam_g0=res.lam_g)
