"""Benchmark of the optimal-control bound: solve time and iterations against N, and a warm-started
re-solve at a neighbouring torque limit against a cold one, measured side by side in one run.

    python scripts/bench_ocp.py                     # N = 500 1000 2000 4000 over 20 s, u_max = 0.3
    python scripts/bench_ocp.py --N 200 400 --t-end 5
"""

import argparse
import os
import time

os.environ.setdefault("MPLBACKEND", "Agg")

from frictionlab import scenario  # noqa: E402
from frictionlab.ocp import guess, ipopt  # noqa: E402
from frictionlab.ocp.collocation import transcribe  # noqa: E402
from frictionlab.ocp.problem import BoundOptions  # noqa: E402
from frictionlab.ocp.solve import rms_of  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--N", type=int, nargs="+", default=[500, 1000, 2000, 4000])
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--umax", type=float, default=0.3, help="torque limit [N·m]")
    ap.add_argument("--neighbour", type=float, default=0.01, help="relative change of u_max for the warm re-solve")
    ap.add_argument("--progress-from", type=int, default=2000, help="print Ipopt's iterations for N >= this")
    ap.add_argument("--max-iter", type=int, default=3000)
    args = ap.parse_args(argv)
    sc = scenario.load(args.scenario)
    plant, ref = sc.plant, sc.reference
    print(f"bound benchmark: {sc.name}, {args.t_end:g} s, u_max = {args.umax:g} N·m, Radau degree 3, "
          f"Ipopt/MUMPS exact Hessian, cold start = inverse dynamics", flush=True)
    rows = []
    for N in args.N:
        opts = BoundOptions(N=N, u_max=args.umax, max_iter=args.max_iter, progress=N >= args.progress_from, print_every=50)
        t0 = time.perf_counter()
        tr = transcribe(plant, ref, opts, args.t_end)
        w0 = guess.inverse_dynamics(tr, plant, ref, opts.u_max)
        build = time.perf_counter() - t0
        kw = dict(u_max=opts.u_max, rate_max=opts.rate_max, eps_v=opts.eps_v, max_iter=opts.max_iter,
                  progress=opts.progress, print_every=opts.print_every, raise_on_failure=False)
        cold = ipopt.solve(tr, w0, **kw)
        um2 = args.umax * (1 + args.neighbour)
        kw2 = {**kw, "u_max": um2, "progress": False}
        cold2 = ipopt.solve(tr, w0, **kw2)
        warm2 = ipopt.solve(tr, cold["w"], lam_x0=cold["lam_x"], lam_g0=cold["lam_g"], **kw2)
        rows.append((N, build, cold, cold2, warm2, um2))
        print(f"N = {N}: build {build:.1f} s; cold {cold['status']} {cold['iterations']} it {cold['wall_s']:.1f} s "
              f"rms {rms_of(cold):.4g} rad; at u_max = {um2:.4g}: cold {cold2['iterations']} it, "
              f"warm {warm2['iterations']} it ({warm2['status']})", flush=True)
    print()
    print(f"{'N':>6}{'build_s':>9}{'status':>28}{'iterations':>12}{'solve_s':>9}{'s/iter':>8}{'rms_rad':>12}"
          f"{'cold_nb_it':>12}{'warm_nb_it':>12}{'cold/warm':>10}")
    for N, build, c, c2, w2, _ in rows:
        ratio = c2["iterations"] / max(w2["iterations"], 1)
        print(f"{N:>6}{build:>9.2f}{c['status']:>28}{c['iterations']:>12}{c['wall_s']:>9.2f}"
              f"{c['wall_s'] / max(c['iterations'], 1):>8.3f}{rms_of(c):>12.4g}{c2['iterations']:>12}{w2['iterations']:>12}"
              f"{ratio:>10.1f}")
    print("cold_nb_it / warm_nb_it: iterations at the neighbouring u_max from the inverse-dynamics guess vs "
          "warm-started from the solution at u_max (primal and multipliers)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
