"""Benchmark of the optimal-control bound: solve time and iterations against N, sequenced against
direct, and a warm-started re-solve at a neighbouring limit against a cold one, side by side in one run.

    python scripts/bench_ocp.py                          # N = 500 1000 2000 4000 over 20 s, rate 3 N·m/s
    python scripts/bench_ocp.py --N 500 1000 --no-direct
    python scripts/bench_ocp.py --umax 0.3 --rate inf    # the torque limit below Fs (see docs/ocp.md)

"cold" is the homotopy start (inverse dynamics, ε_v = 1e-2 → 1e-3 → 1e-4). "sequenced" solves it
on N/2 intervals and then on N (every interval halved, started from the N/2 optimum): the
default of ``frictionlab bound``; "direct" solves on N from the start (sequence = 0). The
neighbouring limit is the binding one (the rate limit if finite, else u_max) changed by 1 %.
"""

import argparse
import dataclasses
import math
import os

os.environ.setdefault("MPLBACKEND", "Agg")

from frictionlab import scenario  # noqa: E402
from frictionlab.ocp import BoundOptions, bound  # noqa: E402
from frictionlab.ocp.solve import warm_resolve  # noqa: E402


def _cold(sc, opts, t_end):
    return bound(sc.plant, sc.reference, t_end=t_end, opts=opts, starts=("homotopy",), mesh_check=False,
                 backoff=False, tol=sc.tolerances)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--N", type=int, nargs="+", default=[500, 1000, 2000, 4000])
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--umax", type=float, default=0.4, help="torque limit [N·m]")
    ap.add_argument("--rate", type=float, default=3.0, help="torque rate limit [N·m/s] (inf: none)")
    ap.add_argument("--refine", type=float, default=BoundOptions.refine)
    ap.add_argument("--neighbour", type=float, default=0.01, help="relative change of the binding limit for the warm re-solve")
    ap.add_argument("--no-direct", action="store_true", help="skip the direct (unsequenced) solves")
    ap.add_argument("--max-iter", type=int, default=3000)
    args = ap.parse_args(argv)
    sc = scenario.load(args.scenario)
    limit = "rate_max" if math.isfinite(args.rate) else "u_max"
    print(f"bound benchmark: {sc.name}, {args.t_end:g} s, u_max = {args.umax:g} N·m, rate_max = {args.rate:g} N·m/s, "
          f"refine {args.refine:g}, Radau degree 3, Ipopt/MUMPS exact Hessian; neighbour: {limit} x {1 + args.neighbour:g}",
          flush=True)
    rows = []
    for N in args.N:
        opts = BoundOptions(N=N, u_max=args.umax, rate_max=args.rate, refine=args.refine, max_iter=args.max_iter)
        seq = _cold(sc, opts, args.t_end)
        direct = None if args.no_direct else _cold(sc, dataclasses.replace(opts, sequence=0), args.t_end)
        nb = dataclasses.replace(opts, **{limit: getattr(opts, limit) * (1 + args.neighbour)})
        cold_nb = _cold(sc, nb, args.t_end)
        warm_nb = warm_resolve(seq, nb)
        rows.append((N, seq, direct, cold_nb, warm_nb))
        d = "" if direct is None else f"; direct {direct.iterations} it {direct.solve_wall_s:.1f} s rms {direct.rms_bound_rad:.4g}"
        print(f"N = {N}: sequenced {seq.status} {seq.iterations} it {seq.solve_wall_s:.1f} s rms {seq.rms_bound_rad:.4g} rad, "
              f"replay ratio {seq.replay_stabilised['ratio']:.4g}{d}; neighbour cold {cold_nb.iterations} it, "
              f"warm {warm_nb['iterations']} it ({warm_nb['status']})", flush=True)
    print()
    print(f"{'N':>6}{'seq_it':>8}{'seq_s':>8}{'s/iter':>8}{'seq_rms_rad':>13}{'replay':>8}"
          f"{'dir_it':>8}{'dir_s':>8}{'dir_rms_rad':>13}{'dir/seq_s':>10}{'cold_nb_it':>11}{'warm_nb_it':>11}{'cold/warm':>10}")
    for N, s, dr, c2, w2 in rows:
        fine = s.sequence[-1]
        dcol = (f"{'-':>8}{'-':>8}{'-':>13}{'-':>10}" if dr is None else
                f"{dr.iterations:>8}{dr.solve_wall_s:>8.2f}{dr.rms_bound_rad:>13.4g}{dr.solve_wall_s / s.solve_wall_s:>10.2f}")
        print(f"{N:>6}{s.iterations:>8}{s.solve_wall_s:>8.2f}{fine['wall_s'] / max(fine['iterations'], 1):>8.3f}"
              f"{s.rms_bound_rad:>13.4g}{s.replay_stabilised['ratio']:>8.4f}{dcol}"
              f"{c2.iterations:>11}{w2['iterations']:>11}{c2.iterations / max(w2['iterations'], 1):>10.1f}")
    print("seq: the N/2 solve plus the N solve started from it (iterations and seconds summed); s/iter: at N. "
          "replay: stabilised replay on the exact plant / optimiser. dir: one solve on N. cold_nb / warm_nb: "
          "iterations at the neighbouring limit, sequenced from the homotopy vs warm-started from the solution at "
          "the limit (primal and multipliers).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
