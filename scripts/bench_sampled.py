"""Benchmark: the sampled loop in CasADi's virtual machine, compiled (cold, with the compile;
cached in the same process; a second process loading it from the disk cache), and a Python loop
over a one-sample CVODES integrator (the obvious way); same machine, same run, side by side.

    python scripts/bench_sampled.py [--case npd_nl_rej] [--rate 10000] [--t-end 20] [--baseline-t-end 2]
                                    [--repeat 3] [--cache-dir DIR]

µs per sample are per sample evaluated (the padded length), from wall time and from the
process's CPU time (on a shared machine the wall time also counts waiting for a core; the CPU
time is the cost). The compiled runs use a fresh temporary cache directory unless --cache-dir is
given, so "cold" pays the compile. The baseline costs ~0.1 ms per sample; by default it runs 2 s
of simulated time and its cost is scaled per sample.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import casadi as ca
import numpy as np

from frictionlab import scenario
from frictionlab.controllers.pd import control_function
from frictionlab.integrate import Horizon, Tolerances, scaled_dae
from frictionlab.model.plant import plant_rhs
from frictionlab.model.reference import reference_function
from frictionlab.sampled import observer_step_function, observer_vector, simulate_sampled

_CHILD = """
import json, sys, time
t0 = time.perf_counter()
from frictionlab import compiled, scenario
from frictionlab.integrate import Horizon
from frictionlab.sampled import simulate_sampled
a = json.loads(sys.argv[1])
sc = scenario.load(a["scenario"])
t1 = time.perf_counter()
r = simulate_sampled(sc.plant, sc.reference, sc.case(a["case"]), Ts=a["Ts"], horizon=Horizon(**a["horizon"]),
                     actuator=sc.actuator)
print(json.dumps({"sim_wall_s": r.sim_wall_s, "build_wall_s": r.build_wall_s, "cpu_s": r.stats["sim_cpu_s"],
                  "call_s": time.perf_counter() - t1, "rms": r.metrics["rms_rad"], "counts": compiled.COUNTS}))
"""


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
    ap.add_argument("--repeat", type=int, default=3, help="cached evaluations; the fastest is reported")
    ap.add_argument("--cache-dir", help="compiled-code cache (default: a fresh temporary one, so cold is cold)")
    ap.add_argument("--no-jit", action="store_true", help="skip the compiled variants")
    args = ap.parse_args(argv)
    saved = os.environ.get("FRICTIONLAB_CACHE_DIR")
    tmp = None if args.cache_dir else tempfile.mkdtemp(prefix="frictionlab_bench_cache_")
    os.environ["FRICTIONLAB_CACHE_DIR"] = args.cache_dir or tmp
    try:
        return _bench(args)
    finally:
        if saved is None:
            os.environ.pop("FRICTIONLAB_CACHE_DIR", None)
        else:
            os.environ["FRICTIONLAB_CACHE_DIR"] = saved
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _bench(args) -> int:
    sc = scenario.load(args.scenario)
    case, Ts = sc.case(args.case), 1.0 / args.rate
    hz = Horizon(t_end=args.t_end, dt_out=max(Ts, min(1e-3, args.t_end)))
    kw = dict(Ts=Ts, horizon=hz, actuator=sc.actuator)
    print(f"case {case.name}, Ts = {Ts:g} s, {args.t_end:g} s = {int(round(args.t_end / Ts))} samples")

    rows = {}   # label -> (evaluate wall, evaluate cpu, build, samples evaluated, rms)

    def run(label, **extra):
        t0 = time.perf_counter()
        res = simulate_sampled(sc.plant, sc.reference, case, **kw, **extra)
        total = time.perf_counter() - t0
        n = res.stats["padded_samples"]
        rows[label] = (res.sim_wall_s, res.stats["sim_cpu_s"], res.build_wall_s, n, res.metrics["rms_rad"])
        print(f"{label:<34} evaluate {res.sim_wall_s:7.4f} s wall, {res.stats['sim_cpu_s']:7.4f} s cpu "
              f"({1e6 * res.sim_wall_s / n:5.3f} / {1e6 * res.stats['sim_cpu_s'] / n:5.3f} us/sample); "
              f"build {res.build_wall_s:6.3f} s; call {total:6.3f} s; rms {res.metrics['rms_rad']:.6g} rad")
        return res

    def best(label, repeat, **extra):
        keep = None
        for i in range(max(1, repeat)):
            run(f"{label} #{i + 1}", **extra)
            r = rows.pop(f"{label} #{i + 1}")
            keep = r if keep is None or r[1] < keep[1] else keep
        rows[label] = keep

    run("CasADi VM, first call", compiled=False)
    best("CasADi VM, cached", args.repeat, compiled=False)
    if not args.no_jit:
        run("compiled, cold (compile)")
        best("compiled, cached in process", args.repeat)
        spec = {"scenario": args.scenario, "case": args.case, "Ts": Ts,
                "horizon": {"t_end": hz.t_end, "dt_out": hz.dt_out}}
        out = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(spec)], capture_output=True, text=True,
                             check=True, env=os.environ.copy()).stdout.strip().splitlines()[-1]
        child = json.loads(out)
        n = rows["compiled, cached in process"][3]
        rows["compiled, second process (disk)"] = (child["sim_wall_s"], child["cpu_s"], child["build_wall_s"], n,
                                                   child["rms"])
        print(f"{'compiled, second process (disk)':<34} evaluate {child['sim_wall_s']:7.4f} s wall, "
              f"{child['cpu_s']:7.4f} s cpu ({1e6 * child['sim_wall_s'] / n:5.3f} / {1e6 * child['cpu_s'] / n:5.3f} "
              f"us/sample); build {child['build_wall_s']:6.3f} s (load; cache {child['counts']}); "
              f"call {child['call_s']:6.3f} s")

    tb, Xb, wall_b = python_cvodes_loop(sc, case, Ts, args.baseline_t_end, sc.tolerances)
    nb = tb.size - 1
    per_b = wall_b / nb
    vm = rows["CasADi VM, cached"]
    print(f"{'Python + CVODES/sample':<34} {wall_b:7.3f} s for {nb} samples ({1e6 * per_b:.1f} us/sample), "
          f"{per_b * vm[3]:.1f} s for the whole horizon at that rate")
    # Same loop, same samples: the two trajectories must agree (the scheme inside the sample differs).
    short = simulate_sampled(sc.plant, sc.reference, case, Ts=Ts, horizon=Horizon(t_end=args.baseline_t_end, dt_out=Ts),
                             actuator=sc.actuator, every_sample=True, compiled=False)
    print(f"agreement with the Python loop over {args.baseline_t_end:g} s: max |dx| = "
          f"{np.max(np.abs(short.x - Xb[:, 0])):.2e} rad")
    print("side by side (us per sample evaluated, wall / cpu; build s):")
    for label, (ev, cpu, build, n, rms) in rows.items():
        print(f"  {label:<34} {1e6 * ev / n:7.3f} / {1e6 * cpu / n:7.3f}   build {build:6.3f}   "
              f"VM/this (cpu) {vm[1] / cpu:5.1f}x   rms {rms:.10g}")
    if not args.no_jit:
        cold, disk = rows["compiled, cold (compile)"][2], rows["compiled, second process (disk)"][2]
        print(f"compile time: {cold - disk:.3f} s (cold build {cold:.3f} s - second process build {disk:.3f} s, "
              f"which builds the graph and the reference rows and loads the library but compiles nothing)")
    for label, (ev, cpu, build, n, rms) in rows.items():
        print(f"ratio Python loop / {label}: {per_b * n / ev:6.1f}x (evaluate), {per_b * n / (ev + build):6.1f}x "
              f"(build+evaluate)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
