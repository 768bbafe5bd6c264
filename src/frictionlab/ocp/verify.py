"""What the bound's number is worth: replays on the exact plant inside the actuator limits, the
back-off check where a limit binds, the N vs 2N mesh check, and the achievable value.

Every replay drives the exact plant through the actuator model of ``model/actuator.py`` (|u| <=
u_max and, under a rate limit, the tanh slew state), reports the peak torque and rate it applied,
and is called achievable only when both are inside the limits to 0.1 % (``replay.within_limits``).
"""

import dataclasses
import time

import numpy as np

from ..integrate import Tolerances
from ..model.plant import Plant
from ..model.reference import Reference
from . import guess
from .collocation import Transcription, bisect, transcribe
from .problem import BoundOptions
from .replay import replay
from .starts import rms_of, solve_limits

#: Margin left to the stabiliser in the back-off replay: the OCP is re-solved with every binding
#: limit scaled by (1 − margin) and replayed under the full limits (10 %: on the paper at u_max =
#: 0.3 N·m over 5 s the stabiliser used 0.002 N·m rms, well inside the 0.03 N·m margin).
REPLAY_MARGIN = 0.1

#: Stabilised replay: correction bandwidth ω [rad/s] around the optimiser's trajectory,
#: kp = m ω², kd = 2 m ω (critically damped on the inertia alone). ω = 400 gives kd = 2 N·m·s/rad,
#: above the steepest negative slope of the Stribeck curve (~1.5 N·m·s/rad for the paper), which
#: a weaker correction (ω = 100) could not overcome: its replay drifted off by 4e-4 rad.
REPLAY_OMEGA = 400.0


def stabilised_gains(plant: Plant) -> tuple[float, float]:
    return plant.m * REPLAY_OMEGA**2, 2 * plant.m * REPLAY_OMEGA


def _replay_record(rp: dict, rms_opt: float, floor: float, gains) -> dict:
    ratio = rp["rms_rad"] / rms_opt if rms_opt > 0 else float("inf")
    return {"rms_rad": rp["rms_rad"], "ratio": ratio, "within_10pct": bool(abs(ratio - 1) <= 0.1), "floor_rad": floor,
            "agrees_within_tolerance": bool(abs(rp["rms_rad"] - rms_opt) <= 0.1 * rms_opt + floor),
            "rms_correction_Nm": rp["rms_correction_Nm"], "kp": gains[0], "kd": gains[1],
            "peak_torque_Nm": rp["peak_torque_Nm"], "peak_rate_Nm_per_s": rp["peak_rate_Nm_per_s"],
            "within_limits": rp["within_limits"], "wall_s": rp["wall_s"]}


def replays(tr: Transcription, best: dict, plant: Plant, ref: Reference, opts: BoundOptions, tol: Tolerances,
            floor: float) -> dict:
    """{"replay_open": ..., "replay_stabilised": ...} of the solution ``best``, under opts' limits;
    floor [rad]: the replay's resolution, below which two RMS values agree."""
    X, U = tr.unpack(best["w"])
    rms = rms_of(best)
    out = {}
    for key, gains in (("replay_open", (0.0, 0.0)), ("replay_stabilised", stabilised_gains(plant))):
        rp = replay(plant, ref, tr.mesh, tr.nodes(X), tr.torque_ends(U), u_max=opts.u_max, rate_max=opts.rate_max,
                    kp=gains[0], kd=gains[1], tol=tol)
        out[key] = _replay_record(rp, rms, floor, gains)
    return out


def backoff_replay(tr: Transcription, best: dict, binding: list, plant: Plant, ref: Reference, opts: BoundOptions,
                   tol: Tolerances) -> dict:
    """Re-solve with every binding limit scaled by (1 − REPLAY_MARGIN) (warm from ``best``) and replay
    that torque, stabilised, on the exact plant under the full limits: the margin is the
    stabiliser's authority, so the replay is a trajectory of the exact plant and, if it stays
    inside the limits (checked, reported), its RMS is achievable."""
    scale = 1 - REPLAY_MARGIN
    o2 = dataclasses.replace(opts, u_max=opts.u_max * (scale if "u_max" in binding else 1),
                             rate_max=opts.rate_max * (scale if "rate_max" in binding else 1))
    sol = solve_limits(tr, best["w"], o2, opts.eps_v, "bound (replay back-off)", lam_x0=best["lam_x"], lam_g0=best["lam_g"])
    its, wall = sol["iterations"], sol["wall_s"] + sol["build_wall_s"]
    if not sol["success"]:
        sol = solve_limits(tr, best["w"], o2, opts.eps_v, "bound (replay back-off, cold)")
        its, wall = its + sol["iterations"], wall + sol["wall_s"] + sol["build_wall_s"]
    out = {"margin": REPLAY_MARGIN, "limits_backed_off": list(binding), "u_max_Nm": o2.u_max,
           "rate_max_Nm_per_s": o2.rate_max if np.isfinite(o2.rate_max) else None,
           "status": sol["status"], "iterations": its, "wall_s": wall}
    if sol["success"]:
        X, U = tr.unpack(sol["w"])
        kp, kd = stabilised_gains(plant)
        rp = replay(plant, ref, tr.mesh, tr.nodes(X), tr.torque_ends(U), u_max=opts.u_max, rate_max=opts.rate_max,
                    kp=kp, kd=kd, tol=tol)
        r0 = rms_of(sol)
        ratio = rp["rms_rad"] / r0 if r0 > 0 else float("inf")
        out.update({"rms_optimiser_rad": r0, "rms_replay_rad": rp["rms_rad"], "ratio": ratio,
                    "within_10pct": bool(abs(ratio - 1) <= 0.1), "rms_correction_Nm": rp["rms_correction_Nm"],
                    "peak_torque_Nm": rp["peak_torque_Nm"], "peak_rate_Nm_per_s": rp["peak_rate_Nm_per_s"],
                    "within_limits": rp["within_limits"], "replay_wall_s": rp["wall_s"]})
    return out


def check_mesh(tr: Transcription, best: dict, plant: Plant, ref: Reference, opts: BoundOptions, t_end: float) -> dict:
    """Re-solve on 2N intervals (every interval halved) from the N solution, which that mesh
    contains (piecewise-linear torque), warm with its multipliers; relative change of the RMS."""
    t0 = time.perf_counter()
    opts2 = dataclasses.replace(opts, N=2 * tr.mesh.N)
    tr2 = transcribe(plant, ref, opts2, t_end, mesh=bisect(tr.mesh))
    lam = guess.refine_multipliers(tr2, tr, best["lam_x"], best["lam_g"])
    kw = {} if lam is None else {"lam_x0": lam[0], "lam_g0": lam[1]}
    sol = solve_limits(tr2, guess.refine(tr2, tr, best["w"]), opts2, opts.eps_v, "bound (mesh check, 2N)", **kw)
    rms1 = rms_of(best)
    out = {"N2": tr2.mesh.N, "status": sol["status"], "iterations": sol["iterations"], "solve_wall_s": sol["wall_s"]}
    if sol["success"]:
        rms2 = rms_of(sol)
        rel = abs(rms2 - rms1) / max(rms2, 1e-300)
        out.update({"rms_2N_rad": rms2, "abs_change_rad": abs(rms2 - rms1), "rel_change": rel,
                    "within_5pct": bool(rel < 0.05)})
    out["wall_s"] = time.perf_counter() - t0
    return out


def achievable(replay_stabilised: dict, backoff: dict | None) -> tuple[float | None, str | None, str]:
    """(rms_achievable_rad, which replay, reason): the smallest RMS of a replay that stayed inside
    every limit (stabilised or back-off); None with the reason when no replay did."""
    cands, why = [], []
    for name, rec, key in (("stabilised", replay_stabilised, "rms_rad"), ("backoff", backoff or {}, "rms_replay_rad")):
        if key not in rec:
            if name == "backoff" and backoff:
                why.append(f"the back-off re-solve ended {backoff.get('status')!r}")
            continue
        if rec.get("within_limits"):
            cands.append((rec[key], name))
        else:
            why.append(f"the {name} replay left the limits (peak {rec['peak_torque_Nm']:.4g} N·m, "
                       f"{rec['peak_rate_Nm_per_s']:.4g} N·m/s)")
    if not cands:
        return None, None, "; ".join(why) or "no replay was run"
    rms, name = min(cands)
    return rms, name, f"the {name} replay: a trajectory of the exact plant inside every limit (to 0.1 %)"
