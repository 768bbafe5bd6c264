"""The bound: the starts (``starts.py``, in parallel), the best carried up the mesh sequence, then
replayed on the exact plant inside the limits and optionally mesh-checked (``verify.py``), with
every stage's iterations and time on the ledger."""

import math
import time

import numpy as np

from ..integrate import Tolerances
from ..loop.closed import Case
from ..model.plant import Plant
from ..model.reference import Reference
from . import guess, ipopt
from .collocation import Transcription, mesh_sequence, sample_reference, transcribe
from .ipopt import SolveError
from .problem import BoundOptions
from .result import BoundResult
from .starts import STARTS, rms_of, run_starts, solve_limits
from .verify import achievable, backoff_replay, check_mesh, replays

__all__ = ["STARTS", "bound", "warm_resolve", "rms_of", "run_starts", "exact_tracking_check", "notes_for"]


def bound(plant: Plant, ref: Reference, *, t_end: float, opts: BoundOptions = BoundOptions(),
          starts=STARTS, loop_case: Case | None = None, loop_result=None, mesh_check: bool = False,
          backoff: bool = True, tol: Tolerances = Tolerances(), workers: int = 1) -> BoundResult:
    """Best tracking RMS [rad] found over [0, t_end] under ``opts``' limits, with replays (and the
    N vs 2N mesh check when ``mesh_check``). ``workers``: processes for the starts (1: in this
    process; ``starts.default_workers(len(starts))``: one per start, at most one per core). The
    processes are spawned, so a script calling this with workers > 1 needs the
    ``if __name__ == "__main__":`` guard (the CLI and scripts/ have it).

    Raises SolveError (Ipopt's status, iterations and what to change) when no start converges.
    """
    t_start = time.perf_counter()
    stages = []
    meshes = mesh_sequence(opts, t_end, ref, plant)
    tr = transcribe(plant, ref, opts, t_end, mesh=meshes[0])
    t0 = time.perf_counter()
    records, sols = run_starts(tr, plant, ref, opts, starts=starts, loop_case=loop_case, loop_result=loop_result,
                               tol=tol, workers=workers, t_end=t_end)
    starts_wall = time.perf_counter() - t0
    for r in records:
        stages.append({"stage": f"start {r['name']}", "N": r["N"], "status": r["status"], "iterations": r["iterations"],
                       "wall_s": r.get("task_wall_s", r["wall_s"]), "rms_rad": r["rms_rad"]})
    ok = [(n, s) for n, s in sols if s["success"]]
    if not ok:
        worst = sols[-1][1] if sols else {"status": "no start run", "iterations": 0}
        summary = "; ".join(f"{r['name']}: {r['status']} after {r['iterations']} iterations" for r in records)
        raise SolveError(f"bound: no start converged ({summary}); {ipopt.ADVICE.get(worst['status'], 'check the limits and N')}",
                         status=worst["status"], iterations=worst["iterations"])
    name, best = min(ok, key=lambda ns: ns[1]["f"])
    # Mesh sequencing: each halving contains the coarser torque, so the coarse optimum is a
    # near-solution there and the solve stays on its branch (cold solves on the fine mesh of this
    # non-convex problem land on other local optima and take several times more iterations). The
    # coarse multipliers, carried over too, halve the iterations of the fine solve.
    path = [_level(tr, best, best["wall_s"])]
    for mesh in meshes[1:]:
        t0 = time.perf_counter()
        tr2 = transcribe(plant, ref, opts, t_end, mesh=mesh)
        w2 = guess.refine(tr2, tr, best["w"])
        lam = guess.refine_multipliers(tr2, tr, best["lam_x"], best["lam_g"])
        kw = {} if lam is None else {"lam_x0": lam[0], "lam_g0": lam[1]}
        sol = solve_limits(tr2, w2, opts, opts.eps_v, f"bound (mesh sequence, N = {mesh.N})", **kw)
        its = sol["iterations"]
        if not sol["success"] and lam is not None:  # a warm start that fails is retried cold
            sol = solve_limits(tr2, w2, opts, opts.eps_v, f"bound (mesh sequence, N = {mesh.N}, cold)")
            its += sol["iterations"]
        sol = {**sol, "iterations": its}
        level = _level(tr2, sol, time.perf_counter() - t0)
        path.append(level)
        stages.append({"stage": "sequence", **level})
        if not sol["success"]:
            raise SolveError(f"bound: the mesh sequence failed at N = {mesh.N}: Ipopt returned {sol['status']!r} after "
                             f"{its} iterations (N = {tr.mesh.N} had converged); "
                             f"{ipopt.ADVICE.get(sol['status'], 'try sequence = 0 or another N')}",
                             status=sol["status"], iterations=its)
        tr, best = tr2, sol
    inverse = guess.inverse_dynamics_torque(tr, plant, ref, tol)
    X, U = tr.unpack(best["w"])
    E = tr.ends(X)
    rms = rms_of(best)
    res = BoundResult(status=best["status"], success=True, rms_bound_rad=rms,
                      iterations=sum(p["iterations"] for p in path), solve_wall_s=sum(p["solve_wall_s"] for p in path),
                      best_start=name, u_max=opts.u_max, rate_max=opts.rate_max,
                      hold=opts.hold, N=tr.mesh.N, degree=opts.degree, eps_v=opts.eps_v, t_end=float(t_end),
                      t=tr.mesh.grid(), x=E[0], v=E[1], z=E[2], u=tr.interval_torque(U),
                      u_ends=np.vstack(tr.torque_ends(U)),
                      xr=sample_reference(ref, tr.mesh.grid())["xr"],
                      starts=records, w=best["w"], lam_x=best["lam_x"], lam_g=best["lam_g"])
    res.sequence = path
    res.transcription = tr
    res.inverse_dynamics = exact_tracking_check(tr, inverse[1], opts)
    # Position resolution of the replay: CVODES' relative tolerance on the largest position.
    # Below it the bound is zero to this toolchain and a ratio of two residues means nothing.
    floor = tol.rtol * float(np.max(np.abs(res.xr)))
    rp = replays(tr, best, plant, ref, opts, tol, floor)
    res.replay_open, res.replay_stabilised = rp["replay_open"], rp["replay_stabilised"]
    for key in ("replay_open", "replay_stabilised"):
        stages.append({"stage": key, "N": tr.mesh.N, "status": "ok", "iterations": 0, "wall_s": rp[key]["wall_s"],
                       "rms_rad": rp[key]["rms_rad"]})
    # The back-off check verifies an optimum that rides a limit; where none binds it would only
    # re-solve a different, binding problem.
    if backoff and res.binding:
        res.replay_backoff = backoff_replay(tr, best, res.binding, plant, ref, opts, tol)
        bo = res.replay_backoff
        stages.append({"stage": "backoff", "N": tr.mesh.N, "status": bo["status"], "iterations": bo["iterations"],
                       "wall_s": bo["wall_s"] + bo.get("replay_wall_s", 0.0), "rms_rad": bo.get("rms_replay_rad")})
    if mesh_check:
        res.mesh = check_mesh(tr, best, plant, ref, opts, t_end)
        if "abs_change_rad" in res.mesh:
            res.mesh["floor_rad"] = floor
            res.mesh["agrees_within_tolerance"] = bool(res.mesh["abs_change_rad"] <= 0.05 * res.mesh["rms_2N_rad"] + floor)
        stages.append({"stage": "mesh_check", "N": res.mesh["N2"], "status": res.mesh["status"],
                       "iterations": res.mesh["iterations"], "wall_s": res.mesh["wall_s"],
                       "rms_rad": res.mesh.get("rms_2N_rad")})
    res.rms_achievable_rad, res.achievable_from, res.achievable_reason = achievable(res.replay_stabilised,
                                                                                    res.replay_backoff)
    res.verified, res.verification = verification(res)
    res.stages = stages
    res.starts_wall_s = starts_wall
    res.workers = workers
    res.notes = notes_for(res, plant)
    res.total_wall_s = time.perf_counter() - t_start
    return res


def _level(tr: Transcription, sol: dict, wall: float) -> dict:
    return {"N": tr.mesh.N, "status": sol["status"], "iterations": sol["iterations"], "solve_wall_s": sol["wall_s"],
            "wall_s": wall, "rms_rad": rms_of(sol)}


def verification(res: BoundResult) -> tuple[bool, str]:
    """Is the optimiser's own number verified? Its stabilised replay stays inside every limit and
    agrees with it (10 %, or within the replay's resolution), and the mesh check, when run, agrees
    (5 %, or within the resolution). Returns (verified, why)."""
    rs, mesh = res.replay_stabilised, res.mesh
    why = []
    if not rs.get("within_limits"):
        why.append("its stabilised replay left the limits")
    elif not (rs.get("within_10pct") or rs.get("agrees_within_tolerance")):
        why.append(f"its stabilised replay differs (ratio {rs['ratio']:.3g})")
    if mesh and not (mesh.get("within_5pct") or mesh.get("agrees_within_tolerance")):
        why.append(f"the mesh check N = {mesh['N2']} "
                   + (f"changes it by {100 * mesh['rel_change']:.3g} %" if "rel_change" in mesh else f"ended {mesh['status']!r}"))
    if why:
        return False, "; ".join(why)
    return True, ("stabilised replay inside every limit and within 10 % (or the replay's resolution)"
                  + ("; mesh check within 5 %" if mesh else "; mesh check not run (--mesh-check)"))


def exact_tracking_check(tr: Transcription, u: np.ndarray, opts: BoundOptions) -> dict:
    """Does the reference's exact inverse-dynamics torque satisfy the limits? Then a controller
    with full knowledge tracks exactly (RMS 0) in continuous time, and the optimiser's small
    number is the residue of the discretised torque. ``u``: that torque at the collocation points."""
    peak = float(np.max(np.abs(u)))
    tp = tr.mesh.points()
    rate = float(np.max(np.abs(np.diff(u) / np.diff(tp)))) if u.size > 1 else 0.0
    feasible = peak <= opts.u_max and rate <= opts.rate_max and opts.hold is None
    return {"peak_torque_Nm": peak, "peak_rate_Nm_per_s": rate, "exact_tracking_feasible": bool(feasible)}


def _widths(res: BoundResult) -> str:
    w = res.widths
    return f"{w[0]:.3g} s" if np.ptp(w) < 1e-9 * w.max() else f"{w.min():.3g}-{w.max():.3g} s"


def notes_for(res: BoundResult, plant: Plant) -> list[str]:
    fr = plant.friction
    notes = ["rms_bound_rad (= rms_best_found_rad) is the best local optimum found of a non-convex NLP: a "
             "benchmark of what full knowledge of plant and reference reaches, tight where the starts agree; not a "
             "certified lower bound (certified: false), and achievable only as far as rms_achievable_rad says"]
    idyn = res.inverse_dynamics
    if idyn.get("exact_tracking_feasible"):
        notes.append(f"the reference's inverse-dynamics torque (peak {idyn['peak_torque_Nm']:.4g} N·m) satisfies the "
                     f"limits: with full knowledge exact tracking is feasible, the bound in continuous time is 0, and "
                     f"{res.rms_bound_rad:.3g} rad is the residue of a piecewise-linear torque on {_widths(res)} "
                     f"intervals (it falls as h^4)")
    binding = res.binding
    if not binding:
        notes.append("no actuator limit binds: the bound is (near) zero up to discretisation, a valid answer")
    rs = res.replay_stabilised
    if "rate_max" in binding:
        notes.append(f"the rate limit binds: |du/dt| <= {res.rate_max:g} N·m/s holds for the optimal torque; every "
                     f"replay applies its torque through the rate-limited actuator (stabilised replay: peak "
                     f"{rs.get('peak_rate_Nm_per_s', float('nan')):.4g} N·m/s, correction rms "
                     f"{rs.get('rms_correction_Nm', float('nan')):.2g} N·m)")
    if res.u_max <= fr.Fc:
        notes.append(f"u_max = {res.u_max:g} N·m <= Fc = {fr.Fc:g} N·m: the axis cannot slide, only deflect "
                     f"the bristles (|x| <~ u_max/sigma0); the bound is close to the reference's own RMS")
    if not rs.get("within_10pct", False):
        if rs.get("agrees_within_tolerance"):
            notes.append(f"the bound ({res.rms_bound_rad:.3g} rad) and its stabilised replay ({rs['rms_rad']:.3g} rad) "
                         f"differ by less than the replay's resolution (CVODES rtol x max|x_r| = {rs['floor_rad']:.2g} "
                         f"rad): they agree to that tolerance and their ratio is not meaningful")
        else:
            notes.append("stabilised replay of the optimal torque differs from the optimiser's RMS by more than 10%"
                         + (" (the optimum rides a limit: the correction has no authority left)" if binding else ""))
    mesh = res.mesh or {}
    if "within_5pct" in mesh and not mesh["within_5pct"]:
        notes.append(f"mesh check: N = {mesh['N2']} changes the bound by {mesh['rel_change']:.3g} relative, "
                     f"{mesh['abs_change_rad']:.2g} rad absolute"
                     + (f", within the replay's resolution {mesh['floor_rad']:.2g} rad" if mesh.get("agrees_within_tolerance") else ""))
    bo = res.replay_backoff
    if bo and "rms_replay_rad" in bo:
        lims = ", ".join(f"{k} x {1 - bo['margin']:g}" for k in bo["limits_backed_off"])
        notes.append(f"back-off check ({lims}): the optimiser reaches {bo['rms_optimiser_rad']:.3g} rad and its "
                     f"stabilised replay on the exact plant under the full limits {bo['rms_replay_rad']:.3g} rad "
                     f"(ratio {bo['ratio']:.3g}; peak {bo['peak_torque_Nm']:.4g} N·m, {bo['peak_rate_Nm_per_s']:.4g} N·m/s)")
    if res.rms_achievable_rad is None:
        notes.append(f"no achievable value: {res.achievable_reason}")
    if not res.verified:
        below = res.u_max < fr.Fs
        notes.append((f"u_max = {res.u_max:g} N·m < Fs = {fr.Fs:g} N·m: " if below else "")
                     + f"the optimiser's {res.rms_bound_rad:.3g} rad is NOT verified ({res.verification}) and is not "
                     + "called achievable"
                     + (f"; the achievable value is rms_achievable_rad = {res.rms_achievable_rad:.3g} rad "
                        f"({res.achievable_from} replay)" if res.rms_achievable_rad is not None else ""))
    if not res.replay_open.get("within_10pct", False):
        notes.append("open-loop replay differs by more than 10%: open-loop tracking on the low-speed Stribeck "
                     "branch is unstable, a small torque mismatch grows after the first breakaway")
    return notes


def warm_resolve(res: BoundResult, opts: BoundOptions) -> dict:
    """Re-solve the same mesh at ``opts``' limits, warm-started from ``res`` (primal and multipliers)."""
    return solve_limits(res.transcription, res.w, opts, opts.eps_v, f"bound (warm start, u_max = {opts.u_max:g})",
                  lam_x0=res.lam_x, lam_g0=res.lam_g)
