"""Benchmark of the optimal-control bound: the whole ``frictionlab bound`` command against its
solve, side by side in one run, for several N (and, optionally, a warm-started re-solve at a
neighbouring limit against a cold one).

    python scripts/bench_ocp.py                          # N = 1000 2000 over 20 s, rate 3 N·m/s
    python scripts/bench_ocp.py --N 500 1000 2000 4000 --neighbour 0.01
    python scripts/bench_ocp.py --umax 0.3 --rate inf    # the torque limit below Fs (see docs/ocp.md)

"command" is the wall time of ``python -m frictionlab.cli bound SCENARIO --json ...`` measured
from outside (interpreter start to exit: scenario, every start in parallel processes, the mesh
sequence, the replays, the back-off check; --mesh-check adds the 2N re-solve). "solve" is the
winning start's path: its solve on N/2 plus the warm N solve (iterations and Ipopt seconds), and
"N solve" that last solve alone. The neighbouring limit (``--neighbour``) is the binding one (the
rate limit if finite, else u_max) changed by that fraction; "cold" solves it from the homotopy
start, "warm" from the solution at the limit (primal and multipliers).
"""

import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import time

os.environ.setdefault("MPLBACKEND", "Agg")

from frictionlab import scenario  # noqa: E402
from frictionlab.ocp import BoundOptions, bound  # noqa: E402
from frictionlab.ocp.solve import warm_resolve  # noqa: E402


def run_command(args, N) -> tuple[dict, float]:
    """(the command's JSON, its wall time measured from outside [s])."""
    cmd = [sys.executable, "-m", "frictionlab.cli", "bound", args.scenario, "--json", "--N", str(N),
           "--t-end", repr(args.t_end), "--umax", repr(args.umax), "--rate", repr(args.rate), "--refine", repr(args.refine)]
    if args.mesh_check:
        cmd.append("--mesh-check")
    if args.starts:
        cmd += ["--starts", args.starts]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    return json.loads(out.stdout), wall


def neighbour(sc, args, N) -> tuple[int, int]:
    """(cold iterations, warm iterations) at the neighbouring limit."""
    limit = "rate_max" if math.isfinite(args.rate) else "u_max"
    opts = BoundOptions(N=N, u_max=args.umax, rate_max=args.rate, refine=args.refine)
    kw = dict(t_end=args.t_end, starts=("homotopy",), backoff=False, tol=sc.tolerances)
    at = bound(sc.plant, sc.reference, opts=opts, **kw)
    nb = dataclasses.replace(opts, **{limit: getattr(opts, limit) * (1 + args.neighbour)})
    cold = bound(sc.plant, sc.reference, opts=nb, **kw)
    return cold.iterations, warm_resolve(at, nb)["iterations"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--N", type=int, nargs="+", default=[1000, 2000])
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--umax", type=float, default=0.4, help="torque limit [N·m]")
    ap.add_argument("--rate", type=float, default=3.0, help="torque rate limit [N·m/s] (inf: none)")
    ap.add_argument("--refine", type=float, default=BoundOptions.refine)
    ap.add_argument("--starts", help="comma-separated starts (default: the command's)")
    ap.add_argument("--mesh-check", action="store_true", help="pass --mesh-check to the command")
    ap.add_argument("--neighbour", type=float, help="also time a warm vs cold re-solve at the binding limit x (1 + this)")
    args = ap.parse_args(argv)
    sc = scenario.load(args.scenario)
    print(f"bound benchmark: {sc.name}, {args.t_end:g} s, u_max = {args.umax:g} N·m, rate_max = {args.rate:g} N·m/s, "
          f"refine {args.refine:g}, Radau degree 3, Ipopt/MUMPS exact Hessian; {os.cpu_count()} cores, load "
          f"{os.getloadavg()[0]:.2f}", flush=True)
    rows = []
    for N in args.N:
        s, wall = run_command(args, N)
        nb = neighbour(sc, args, N) if args.neighbour else None
        rows.append((N, s, wall, nb))
        print(f"N = {N}: command {wall:.1f} s (inside: {s['total_wall_s']:.1f} s, {s['total_iterations']} it), solve "
              f"{s['iterations']} it {s['solve_wall_s']:.1f} s, rms {s['rms_bound_rad']:.4g} rad, achievable "
              f"{s['rms_achievable_rad']}", flush=True)
    print()
    print(f"{'N':>6}{'cmd_s':>8}{'total_it':>9}{'starts_s':>9}{'solve_it':>9}{'solve_s':>8}{'N_it':>6}{'N_s':>7}"
          f"{'cmd/solve':>10}{'rms_rad':>12}{'achiev_rad':>12}{'peak_rate':>10}" + ("" if not args.neighbour else
                                                                                  f"{'cold_it':>8}{'warm_it':>8}"))
    for N, s, wall, nb in rows:
        fine = s["mesh_sequence"][-1]
        ach = s["rms_achievable_rad"]
        bo = s["backoff_check"] or {}
        peak = bo.get("peak_rate_Nm_per_s", s["replay_peak_rate_Nm_per_s"]) if s["achievable_from"] == "backoff" \
            else s["replay_peak_rate_Nm_per_s"]
        line = (f"{N:>6}{wall:>8.1f}{s['total_iterations']:>9}{s['starts_wall_s']:>9.1f}{s['iterations']:>9}"
                f"{s['solve_wall_s']:>8.2f}{fine['iterations']:>6}{fine['solve_wall_s']:>7.2f}{wall / s['solve_wall_s']:>10.1f}"
                f"{s['rms_bound_rad']:>12.4g}{'-' if ach is None else f'{ach:.4g}':>12}{peak:>10.4g}")
        if nb:
            line += f"{nb[0]:>8}{nb[1]:>8}"
        print(line)
    print("cmd_s: the whole command from outside; total_it: every Ipopt iteration of the command (all starts, "
          "sequence, back-off, mesh check); starts_s: the parallel starts' wall; solve_it/solve_s: the winning "
          "start's path (N/2 then N); N_it/N_s: the N solve alone; achiev_rad: rms_achievable_rad; peak_rate: "
          "the peak |du/dt| applied by the replay that gave it [N·m/s].")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
