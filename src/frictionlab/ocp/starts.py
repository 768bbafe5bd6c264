"""The starts of the bound, solved in parallel processes, a losing one stopped once it cannot win.

Starts (each clipped to the torque limit):

* ``inverse_dynamics``: the reference's inverse dynamics;
* ``loop``: the trajectory of a closed loop of the scenario (the NPD loop by default) run with
  the same actuator limits;
* ``homotopy``: the inverse-dynamics guess solved with a blunt |v| (ε_v = 1e-2, then 1e-3 rad/s),
  each solution warm-starting the next, ending at the requested ε_v.

Each start is one task of plain data (plant, reference, options, mesh: no CasADi object travels);
the worker builds its own NLP. With ``workers`` > 1 the tasks run in a process pool started with
the ``spawn`` method (a fresh interpreter: no forked CasADi/MUMPS state, and never Ipopt in a
thread), and the best objective a finished start reached is shared with the others through a
``multiprocessing.Value``, which their ``StopRule`` reads at every Ipopt iteration. With one
worker they run in this process, in the same order and under the same rule.
"""

import math
import multiprocessing
import os
import time
from concurrent.futures import as_completed

import numpy as np

from ..integrate import Horizon, Tolerances
from ..loop.closed import simulate
from ..model.actuator import Actuator
from ..workers import process_pool
from . import guess, ipopt
from .collocation import transcribe
from .problem import HOMOTOPY_EPS, BoundOptions

STARTS = ("inverse_dynamics", "loop", "homotopy")

#: Order in which the starts are launched: the one that won on the paper's binding problems first
#: (homotopy), the slowest last, so that a finished start exists when the others can be judged.
LAUNCH_ORDER = ("homotopy", "inverse_dynamics", "loop")

#: Start method of the pool, set explicitly (Linux's default, fork, would copy a parent that may
#: already hold CasADi solvers and MUMPS state).
START_METHOD = "spawn"


def rms_of(sol: dict) -> float:
    """The optimiser's RMS [rad] from an Ipopt solution (its objective f is in mrad²)."""
    return float(math.sqrt(max(sol["f"], 0.0) * 1e-6))


class _Best:
    """The best objective a finished start reached, in one process (same interface as a Value)."""

    def __init__(self):
        self.value = math.inf


def solve_limits(tr, w0, opts, eps_v, label, **kw):
    """One Ipopt solve of ``tr`` at ``opts``' limits and settings; a failure is returned, not raised."""
    return ipopt.solve(tr, w0, u_max=opts.u_max, rate_max=opts.rate_max, eps_v=eps_v, tol=opts.tol,
                       max_iter=opts.max_iter, progress=opts.progress, print_every=opts.print_every,
                       label=label, raise_on_failure=False, **kw)


def _homotopy(tr, w0, opts, label, stop=None):
    """Solve from w0 through the ε_v homotopy (blunt |v| first), each solution and its multipliers
    warm-starting the next; iterations and time summed. ``stop`` applies at the target ε_v only
    (the blunt problems' objectives are not comparable with the other starts')."""
    sol, its, wall, build, w, lam = None, 0, 0.0, 0.0, w0, None
    for eps in [e for e in HOMOTOPY_EPS if e > opts.eps_v] + [opts.eps_v]:
        kw = {} if lam is None else {"lam_x0": lam[0], "lam_g0": lam[1]}
        sol = solve_limits(tr, w, opts, eps, f"{label}, eps_v = {eps:g})", stop=stop if eps == opts.eps_v else None, **kw)
        its, wall, build = its + sol["iterations"], wall + sol["wall_s"], build + sol["build_wall_s"]
        if not sol["success"]:
            break
        w, lam = sol["w"], (sol["lam_x"], sol["lam_g"])
    return {**sol, "iterations": its, "wall_s": wall, "build_wall_s": build}


def solve_start(task: dict, best=None) -> dict:
    """Solve one start. ``task``: {name, plant, ref, opts, t_end, mesh, tol, loop_case, loop_result};
    ``best``: the shared best objective (None: no stopping). Returns {name, record, sol} with the
    solution's arrays (sol None when the start was skipped)."""
    t0 = time.perf_counter()
    name, plant, ref, opts, mesh, tol = (task[k] for k in ("name", "plant", "ref", "opts", "mesh", "tol"))
    tr = transcribe(plant, ref, opts, task["t_end"], mesh=mesh)
    rule = ipopt.StopRule(best, opts.stop_after, opts.stop_margin) if (best is not None and opts.stop_after) else None
    X_id, u_id = guess.inverse_dynamics_torque(tr, plant, ref, tol)
    w_id = guess.clipped(tr, X_id, u_id, opts.u_max)
    if name == "inverse_dynamics":
        sol = solve_limits(tr, w_id, opts, opts.eps_v, "bound (inverse-dynamics start)", stop=rule)
    elif name == "loop":
        res = task.get("loop_result")
        if res is None and task.get("loop_case") is None:
            return {"name": name, "sol": None, "record": _record(name, None, mesh.N, status="skipped: no loop case")}
        if res is None:
            dt = min(1e-3, float(np.min(mesh.widths())) / 4)
            res = simulate(plant, ref, task["loop_case"], horizon=Horizon(mesh.t_end, dt), tol=tol,
                           actuator=Actuator(u_max=opts.u_max, rate_max=opts.rate_max))
        sol = solve_limits(tr, guess.from_trajectory(tr, res, opts.u_max), opts, opts.eps_v, f"bound ({res.case} start)",
                     stop=rule)
        name = f"loop:{res.case}"
    elif name == "homotopy":
        sol = _homotopy(tr, w_id, opts, "bound (homotopy start", stop=rule)
    else:
        raise ValueError(f"bound: unknown start {name!r}; allowed: {STARTS}")
    rec = _record(name, sol, mesh.N)
    rec["task_wall_s"] = time.perf_counter() - t0
    return {"name": name, "sol": sol, "record": rec}


def _record(name: str, sol: dict | None, N: int, status=None) -> dict:
    if sol is None:
        return {"name": name, "N": N, "status": status, "success": False, "rms_rad": None, "iterations": 0,
                "wall_s": 0.0, "build_wall_s": 0.0, "stopped": None}
    st = sol.get("stopped")
    stopped = None if st is None else {"iteration": st[0], "rms_rad": st[1], "best_rms_rad": st[2]}
    return {"name": name, "N": N, "status": sol["status"], "success": sol["success"], "rms_rad": rms_of(sol),
            "iterations": sol["iterations"], "wall_s": sol["wall_s"], "build_wall_s": sol["build_wall_s"],
            "stopped": stopped}


_SHARED_BEST = None


def _init_worker(best):
    global _SHARED_BEST
    _SHARED_BEST = best


def _solve_in_worker(task: dict) -> dict:
    return solve_start(task, _SHARED_BEST)


def default_workers(n_starts: int) -> int:
    """One process per start, at most one per core (os.cpu_count)."""
    return max(1, min(n_starts, os.cpu_count() or 1))


def run_starts(tr, plant, ref, opts: BoundOptions, *, starts=STARTS, loop_case=None, loop_result=None,
               tol: Tolerances = Tolerances(), workers: int = 1, t_end: float | None = None) -> tuple[list, list]:
    """Solve every start on ``tr``'s mesh. Returns (records in the order of ``starts``, [(name,
    solution)] of the starts that ran); a failed or stopped start is recorded, not raised.

    workers > 1: in that many ``spawn`` processes. The ``loop`` start uses ``loop_result`` (a
    SimResult run under the same limits) when given, else simulates ``loop_case``."""
    for name in starts:
        if name not in STARTS:
            raise ValueError(f"bound: unknown start {name!r}; allowed: {STARTS}")
    base = {"plant": plant, "ref": ref, "opts": opts, "t_end": tr.mesh.t_end if t_end is None else t_end,
            "mesh": tr.mesh, "tol": tol, "loop_case": loop_case, "loop_result": loop_result}
    order = sorted(starts, key=lambda n: LAUNCH_ORDER.index(n))
    tasks = [{**base, "name": n} for n in order]
    outs = {}
    if workers <= 1 or len(tasks) == 1:
        best = _Best()
        for task in tasks:
            out = solve_start(task, best)
            outs[task["name"]] = out
            _update(best, out)
    else:
        ctx = multiprocessing.get_context(START_METHOD)
        best = ctx.Value("d", math.inf)
        with process_pool(min(workers, len(tasks)), mp_context=ctx, initializer=_init_worker,
                          initargs=(best,)) as pool:
            futures = {pool.submit(_solve_in_worker, task): task["name"] for task in tasks}
            for fut in as_completed(futures):
                out = fut.result()
                outs[futures[fut]] = out
                with best.get_lock():
                    _update(best, out)
    records = [outs[n]["record"] for n in starts]
    sols = [(outs[n]["name"], outs[n]["sol"]) for n in starts if outs[n]["sol"] is not None]
    return records, sols


def _update(best, out):
    sol = out["sol"]
    if sol is not None and sol["success"]:
        best.value = min(best.value, sol["f"])
