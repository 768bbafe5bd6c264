"""Benchmark: the sampled loop as one CasADi function vs a Python loop over a one-sample CVODES
integrator (the obvious way), same machine, same run; prints the times and the ratios.

    python scripts/bench_sampled.py [--case npd_nl_rej] [--rate 10000] [--t-end 20] [--baseline-t-end 2]

The baseline costs ~0.1 ms per sample; by default it runs 2 s of simulated time and its cost is
scaled per sample (``--baseline-t-end 20`` runs it over the whole horizon).
"""

import argparse
import time

import casadi as ca
import numpy as np

from frictionlab import scenario
from frictionlab.controllers.pd import control_function
from frictionlab.integrate import Horizon, Tolerances, scaled_dae
from frictionlab.model.plant import plant_rhs
from frictionlab.model.reference import reference_function
from frictionlab.sampled import observer_step_function, observer_vector, simulate_sampled


def python_cvodes_loop(sc, case, Ts: float, t_end: float, tol: Tolerances):
    """Per sample in Python: y = x(t_k); x̂ = observer step; u = sat(control); CVODES over one
    sample with u as a parameter. Returns (t, x, wall seconds)."""
    pl = sc.plant
    t, x, u = ca.SX.sym("t"), ca.SX.sym("x", 3), ca.SX.sym("u")
    dae, _ = scaled_dae(t, x, plant_rhs(pl, x, u)[0], pl.state_scale())
    dae["p"] = u
    F = ca.integrator("one_sample", "cvodes", dae, 0.0, Ts,
                      {"abstol": tol.atol, "reltol": tol.rtol, "max_num_steps": tol.max_num_steps})
    S = np.array(pl.state_scale())
    obs, ctl, ref = observer_step_function("euler"), control_function(), reference_function(sc.reference)
    po, pc = observer_vector(case.observer, Ts, "euler"), case.controller.vector()
    N = int(round(t_end / Ts))
    xs, xh, u_prev = np.zeros(3), np.zeros(3), 0.0
    X = np.zeros((N + 1, 3))
    t0 = time.perf_counter()
    for k in range(N):
        X[k] = xs
        xh = obs(xh, xs[0], u_prev, po)
        r = ca.vertcat(*ref(k * Ts))
        u_k = float(sc.actuator.apply(float(ctl(r, xh, pc))))
        xs = np.asarray(F(x0=xs / S, p=u_k)["xf"]).ravel() * S
        u_prev = u_k
    X[N] = xs
    return np.arange(N + 1) * Ts, X, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--case", default="npd_nl_rej")
    ap.add_argument("--rate", type=float, default=10000.0, help="sample rate [Hz]")
    ap.add_argument("--t-end", type=float, default=20.0, help="simulated time of the CasADi loop [s]")
    ap.add_argument("--baseline-t-end", type=float, default=2.0, help="simulated time of the Python loop [s]")
    ap.add_argument("--no-jit", action="store_true", help="skip the JIT-compiled variant")
    args = ap.parse_args(argv)
    sc = scenario.load(args.scenario)
    case, Ts = sc.case(args.case), 1.0 / args.rate
    hz = Horizon(t_end=args.t_end, dt_out=max(Ts, min(1e-3, args.t_end)))
    print(f"case {case.name}, Ts = {Ts:g} s, {args.t_end:g} s = {int(round(args.t_end / Ts))} samples")

    results = {}
    for jit in ([False] if args.no_jit else [False, True]):
        t0 = time.perf_counter()
        res = simulate_sampled(sc.plant, sc.reference, case, Ts=Ts, horizon=hz, actuator=sc.actuator, jit=jit)
        total = time.perf_counter() - t0
        label = "mapaccum, JIT -O2" if jit else "mapaccum, CasADi VM"
        results[label] = (res.sim_wall_s, total, res.stats["samples"])
        print(f"{label:<24} evaluate {res.sim_wall_s:7.3f} s, build+evaluate {total:7.3f} s "
              f"({1e6 * total / res.stats['samples']:.2f} us/sample), rms {res.metrics['rms_rad']:.5g} rad")

    tb, Xb, wall_b = python_cvodes_loop(sc, case, Ts, args.baseline_t_end, sc.tolerances)
    nb = tb.size - 1
    per_b = wall_b / nb
    print(f"{'Python + CVODES/sample':<24} {wall_b:7.3f} s for {nb} samples ({1e6 * per_b:.1f} us/sample), "
          f"{per_b * results['mapaccum, CasADi VM'][2]:.1f} s for the whole horizon at that rate")
    # Same loop, same samples: the two trajectories must agree (the scheme inside the sample differs).
    short = simulate_sampled(sc.plant, sc.reference, case, Ts=Ts, horizon=Horizon(t_end=args.baseline_t_end, dt_out=Ts),
                             actuator=sc.actuator, every_sample=True)
    print(f"agreement with the Python loop over {args.baseline_t_end:g} s: max |dx| = "
          f"{np.max(np.abs(short.x - Xb[:, 0])):.2e} rad")
    for label, (ev, total, n) in results.items():
        print(f"ratio Python loop / {label}: {per_b * n / ev:6.1f}x (evaluate), {per_b * n / total:6.1f}x (build+evaluate)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
