"""The ladder (closed loops of increasing knowledge and the bound, all under the same actuator:
one torque limit and, when set, one rate limit) and the frontier (RMS against u_max), with their
plots. Every closed loop gets the same ``Actuator(u_max, rate_max)`` as the bound, so no rung is
allowed a torque or a slew the optimiser is not.

Rungs: PD with true states; PD + linear ESO + rejection; PD + nonlinear ESO + rejection;
NPD + nonlinear ESO + rejection (the scenario's cases pd_true, pd_lin_rej, pd_nl_rej,
npd_nl_rej); model-based LuGre compensation with known parameters (Canudas de Wit et al. 1995,
its gain k picked from a small grid, so the rung is tuned fairly); the Ipopt bound.
"""

import dataclasses
import math

import numpy as np

from ..controllers.pd import PD
from ..integrate import Horizon
from ..loop.closed import Case, simulate
from ..model.actuator import Actuator
from ..observers.lugre_known import LuGreKnown
from .ipopt import SolveError
from .problem import BoundOptions
from .solve import bound, warm_resolve, rms_of

LOOP_RUNGS = (("pd_true", "PD, true states"), ("pd_lin_rej", "PD + linear ESO + rejection"),
              ("pd_nl_rej", "PD + nonlinear ESO + rejection"), ("npd_nl_rej", "NPD + nonlinear ESO + rejection"))
MODEL_BASED = "model-based LuGre (known parameters)"
BOUND = "Ipopt bound (full knowledge)"
OBSERVER_K = (0.0, 1.0, 10.0, 100.0)


def model_based_case(name: str, friction, *, k: float = 1.0, kp: float = 2.0, kd: float = 0.015,
                     m: float = 0.0025, feedforward: bool = True) -> Case:
    """Model-based LuGre compensation with known parameters (Canudas de Wit et al. 1995) as the
    ordinary case it is: the observer kind "lugre" knowing ``friction`` with injection gain k
    [1/s], feeding a linear PD (kp [N·m/rad], kd [N·m·s/rad], m [kg·m²] of the feedforward m·ẍ_r)
    with rejection +F̂. State X = (x, v, z, ẑ), plus the applied torque under a rate limit."""
    return Case(name, PD(kp=kp, kd=kd, a=1.0, m=m, feedforward=feedforward, rejection=True),
                LuGreKnown.known(friction, k=k))


def _horizon(scenario, t_end):
    return scenario.horizon if t_end is None else Horizon(t_end, min(scenario.horizon.dt_out, t_end / 10))


def _rate(scenario, rate_max):
    return scenario.actuator.rate_max if rate_max is None else rate_max


def closed_loop_rows(scenario, *, u_max: float, rate_max: float | None = None, t_end: float | None = None,
                     observer_k=OBSERVER_K) -> list[dict]:
    """The causal rungs under |u| <= u_max and |du/dt| <= rate_max (None: the scenario's): one row
    per rung {rung, case, rms_rad, max_abs_torque_Nm, notes, result} (result: the SimResult)."""
    hz, act = _horizon(scenario, t_end), Actuator(u_max=u_max, rate_max=_rate(scenario, rate_max))
    rows = []
    for case_name, label in LOOP_RUNGS:
        if case_name not in {c.name for c in scenario.cases}:
            continue
        res = simulate(scenario.plant, scenario.reference, scenario.case(case_name), horizon=hz,
                       tol=scenario.tolerances, actuator=act)
        rows.append({"rung": label, "case": case_name, "rms_rad": res.metrics["rms_rad"],
                     "max_abs_torque_Nm": res.metrics["max_abs_torque_Nm"], "notes": "", "result": res})
    pd = next((c.controller for c in scenario.cases if c.name == "pd_true"), None)
    kp, kd = (pd.kp, pd.kd) if pd is not None else (2.0, 0.015)
    best = None
    for k in observer_k:
        case = model_based_case("model_based", scenario.plant.friction, k=k, kp=kp, kd=kd, m=scenario.plant.m)
        res = simulate(scenario.plant, scenario.reference, case, horizon=hz, tol=scenario.tolerances, actuator=act)
        if best is None or res.metrics["rms_rad"] < best[1].metrics["rms_rad"]:
            best = (k, res)
    k, res = best
    rows.append({"rung": MODEL_BASED, "case": "model_based", "rms_rad": res.metrics["rms_rad"],
                 "max_abs_torque_Nm": res.metrics["max_abs_torque_Nm"],
                 "notes": f"PD kp={kp:g}, kd={kd:g} + observer k={k:g} 1/s (best of {list(observer_k)})",
                 "result": res})
    return rows


def _best_loop(rows):
    return min(rows, key=lambda r: r["rms_rad"])["result"]


def _bound_row(res) -> dict:
    s = res.summary()
    mesh = s["mesh_check"]
    ach = s["rms_achievable_rad"]
    note = (f"{s['status']}, {s['iterations']} it, {s['solve_wall_s']:.1f} s ({s['total_iterations']} it, "
            f"{s['total_wall_s']:.1f} s in all), N={s['N']}, best start {s['best_start']}, spread "
            f"{s['starts_spread_rad']:.2g} rad, stabilised replay ratio {s['replay_ratio']:.3g}, "
            + ("verified" if s["verified"] else "not verified") + ", achievable "
            + ("none" if ach is None else f"{ach:.3g} rad ({s['achievable_from']} replay)"))
    if mesh and "rel_change" in mesh:
        note += f", mesh N->2N change {100 * mesh['rel_change']:.2g}%"
    idyn = s.get("inverse_dynamics") or {}
    if idyn.get("exact_tracking_feasible"):
        note += (f"; the exact inverse-dynamics torque (peak {idyn['peak_torque_Nm']:.3g} N·m) is within the limit, so "
                 "exact tracking is feasible: the continuous-time bound is 0")
    return {"rung": BOUND, "case": "bound", "rms_rad": res.rms_bound_rad, "max_abs_torque_Nm": s["max_abs_torque_Nm"],
            "notes": note, "summary": s}


def run_ladder(scenario, *, u_max: float, rate_max: float | None = None, N: int = 1000, t_end: float | None = None,
               starts=("inverse_dynamics", "homotopy"), mesh_check: bool = False, degree: int = 3,
               observer_k=OBSERVER_K, progress: bool = False) -> list[dict]:
    """Ladder rows under |u| <= u_max [N·m] and |du/dt| <= rate_max [N·m/s] (None: the scenario's
    [actuator] rate_max) over t_end [s] (default the scenario's horizon), every rung under both.

    The bound uses N collocation intervals and the ``starts`` given plus "loop": the trajectory of
    the best closed-loop rung under the same limit, so the bound can never exceed that rung.
    """
    rate = _rate(scenario, rate_max)
    rows = closed_loop_rows(scenario, u_max=u_max, rate_max=rate, t_end=t_end, observer_k=observer_k)
    T = scenario.horizon.t_end if t_end is None else t_end
    starts = tuple(starts) + (() if "loop" in starts else ("loop",))
    res = bound(scenario.plant, scenario.reference, t_end=T,
                opts=BoundOptions(N=N, u_max=u_max, rate_max=rate, degree=degree, progress=progress),
                starts=starts, loop_result=_best_loop(rows), mesh_check=mesh_check, tol=scenario.tolerances)
    rows.append(_bound_row(res))
    for r in rows:
        r.pop("result", None)
    return rows


def run_frontier(scenario, u_maxes, *, rate_max: float | None = None, N: int = 500, t_end: float | None = None,
                 degree: int = 3, observer_k=OBSERVER_K) -> list[dict]:
    """RMS against u_max: rows {u_max_Nm, rung, rms_rad, notes} for every closed-loop rung and the
    bound, all under the same rate limit (None: the scenario's).

    The bound is solved cold at the largest limit, then warm-started from its neighbour at each
    smaller one. Where that warm start fails, or ends above the best closed loop at that limit (a
    worse local optimum: a closed-loop trajectory is feasible), it is solved cold from the best
    closed loop's trajectory and the inverse dynamics. A limit where Ipopt fails gets
    rms_rad = nan and Ipopt's message in its notes.
    """
    u_maxes = sorted({float(u) for u in u_maxes}, reverse=True)
    T = scenario.horizon.t_end if t_end is None else t_end
    rows, prev, rate = [], None, _rate(scenario, rate_max)
    for um in u_maxes:
        loops = closed_loop_rows(scenario, u_max=um, rate_max=rate, t_end=t_end, observer_k=observer_k)
        for r in loops:
            rows.append({"u_max_Nm": um, "rung": r["rung"], "rms_rad": r["rms_rad"], "notes": r["notes"]})
        best_loop = _best_loop(loops)
        opts = BoundOptions(N=N, u_max=um, rate_max=rate, degree=degree)
        sol = warm_resolve(prev, opts) if prev is not None else None
        if sol is not None and sol["success"] and rms_of(sol) <= best_loop.metrics["rms_rad"]:
            note = f"{sol['status']}, warm start, {sol['iterations']} it, {sol['wall_s']:.1f} s"
            rms = rms_of(sol)
            prev = dataclasses.replace(prev, w=sol["w"], lam_x=sol["lam_x"], lam_g=sol["lam_g"])
        else:
            warm_from = prev
            try:
                # Directly on N (no mesh sequence): the closed loop's trajectory is feasible on the
                # full mesh, a coarser mesh may not hold it.
                res = bound(scenario.plant, scenario.reference, t_end=T, opts=dataclasses.replace(opts, sequence=0),
                            starts=("loop", "inverse_dynamics"), loop_result=best_loop,
                            mesh_check=False, tol=scenario.tolerances)
            except SolveError as exc:  # one failed limit must not hide the others: report it in the row
                rows.append({"u_max_Nm": um, "rung": BOUND, "rms_rad": float("nan"), "notes": str(exc)})
                continue
            rms, prev = res.rms_bound_rad, res
            note = (f"{res.status}, cold (best start {res.best_start}), {res.iterations} it, {res.solve_wall_s:.1f} s, "
                    f"stabilised replay ratio {res.replay_stabilised['ratio']:.3g}")
            if sol is not None:
                note += f"; warm start gave {sol['status']}" + (f" at {rms_of(sol):.3g} rad" if sol["success"] else "")
                if sol["success"] and rms_of(sol) < rms:  # keep the better of the two local optima
                    rms = rms_of(sol)
                    prev = dataclasses.replace(warm_from, w=sol["w"], lam_x=sol["lam_x"], lam_g=sol["lam_g"])
                    note += " (kept)"
        rows.append({"u_max_Nm": um, "rung": BOUND, "rms_rad": rms, "notes": note})
    return rows


def plot_ladder(rows):
    """Horizontal bars of RMS per rung (log scale). Returns (fig, ax)."""
    from ..plotting import plt

    fig, ax = plt.subplots(figsize=(8, 0.5 * len(rows) + 1.5), constrained_layout=True)
    names = [r["rung"] for r in rows]
    vals = [max(r["rms_rad"], 1e-12) for r in rows]
    ax.barh(range(len(rows)), vals, color=["C0"] * (len(rows) - 1) + ["C3"])
    ax.set_yticks(range(len(rows)), names)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_xlabel("RMS tracking error [rad]")
    for i, v in enumerate(vals):
        ax.text(v, i, f" {v:.3g}", va="center")
    return fig, ax


def plot_frontier(rows):
    """RMS against u_max, one line per rung (log y). Returns (fig, ax)."""
    from ..plotting import plt

    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    finite = [r["u_max_Nm"] for r in rows if math.isfinite(r["u_max_Nm"])]
    x_none = 1.25 * max(finite) if finite else 1.0   # where "no limit" is drawn
    for rung in dict.fromkeys(r["rung"] for r in rows):
        pts = sorted((r["u_max_Nm"], r["rms_rad"]) for r in rows if r["rung"] == rung)
        xs = [p[0] if math.isfinite(p[0]) else x_none for p in pts]
        style = "k-o" if rung == BOUND else "-o"
        ax.plot(xs, [max(p[1], 1e-12) for p in pts], style, ms=4, label=rung)
    ax.set_yscale("log")
    if len(finite) < len(rows):
        ax.axvline(x_none, color="0.8", lw=0.8)
        ax.annotate("no limit", (x_none, 1), xycoords=("data", "axes fraction"), ha="center", va="bottom", fontsize=8)
    ax.set_xlabel("torque limit $u_{max}$ [N·m]")
    ax.set_ylabel("RMS tracking error [rad]")
    ax.legend(fontsize=8)
    return fig, ax
