"""Benchmark: the paper's NPD closed loop (case npd_nl_rej, 20 s) with frictionlab and with scipy's
solve_ivp LSODA on a plain numpy right-hand side, at equal accuracy, every path in one run.

Paths: LSODA (the baseline); CVODES on CasADi's virtual machine (the old path); CVODES on
compiled C (``frictionlab.compiled``, the default of ``simulate``); and the fixed-step compiled
RK4 loop (``[tolerances] method = "fixed"``). Accuracy is measured against a tight reference
(CVODES at rtol 1e-12): the relative error of the RMS of eq. (8) and the largest final-state
error, each state in units of its scale. The target is what frictionlab reaches at the preset's
tolerances (or --target-rms/--target-final). CVODES and LSODA are scanned over the same tolerance
ladder (rtol, atol = rtol/100 on the same scaled states), with and without a step limit
(--max-steps); RK4 over a ladder of steps; each is timed at the fastest setting that meets the
target in both errors together with its next tighter neighbour (a guard against a setting that
meets it by luck: the errors are not monotone on this stick-slip loop). The two CVODES paths take
the same steps and return the same numbers (checked), so one scan serves both. Timings are
integration only (best of --repeats), side by side in one process.

Per CVODES step, the cost is split into evaluation (right-hand side and Jacobian calls × their
cost, measured by a C program calling the generated code 65,536 times) and the rest (CVODES' own
algebra and CasADi's interface: callbacks, timers, the Newton linear solver), from CVODES' call
counts; the floor is the same CVODES set-up on a right-hand side that costs nothing.

    python scripts/bench_simulate.py            # 20 s, the issue's benchmark
    python scripts/bench_simulate.py --cases    # also: every paper case, steps and RK4 error
    python scripts/bench_simulate.py --quick    # 2 s horizon, one repeat (used by the tests)
"""

import argparse
import dataclasses
import json
import math
import time

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from frictionlab import scenario
from frictionlab.compiled import compiled
from frictionlab.integrate import Horizon, Tolerances, cvodes
from frictionlab.loop import simulate
from frictionlab.loop.parametric import _built, param_vector, structure_of

LADDER = tuple(float(f"{10 ** (-k / 4):.3g}") for k in range(12, 37))   # 1e-3 ... 1e-9, 4 per decade
H_LADDER = tuple(1e-3 / k for k in (1, 2, 3, 4, 5, 6, 8, 12, 16, 32))    # RK4 steps 1 ms ... 31 µs
CHAIN = 65_536                                                            # calls per cost measurement


def numpy_rhs(sc, case):
    """The closed loop as a user would write it for scipy: a Python function of (t, y) with
    math-module scalars (faster than numpy ufuncs on scalars) and the eq. (10) reference with
    hand-derived derivatives. y = (x, v, z, x̂, v̂, δ̂, ∫e² dt), physical units."""
    fr, m = sc.plant.friction, sc.plant.m
    ob, ct = case.observer, case.controller
    A, w, c = sc.reference.amplitude, sc.reference.omega, sc.reference.c
    s0, s1, s2, Fc, Fs, vs = fr.sigma0, fr.sigma1, fr.sigma2, fr.Fc, fr.Fs, fr.vs
    l1, l2, l3, ao, eo = ob.l1, ob.l2, ob.l3, ob.a, ob.eps
    kp, kd, ac, ec = ct.kp, ct.kd, ct.a, ct.eps
    ff, rej = float(ct.feedforward), float(ct.rejection)
    mo, mc = ob.m, ct.m

    def reference(t):
        sn, cs = math.sin(w * t), math.cos(w * t)
        q = A * sn
        g, g1 = math.atan(q), A * w * cs / (1 + q * q)
        g2 = -A * w * w * sn / (1 + q * q) - 2 * q * (A * w * cs) ** 2 / (1 + q * q) ** 2
        ex = math.exp(-c * t**3)
        h, h1, h2 = 1 - ex, 3 * c * t * t * ex, (6 * c * t - 9 * c * c * t**4) * ex
        return g * h, g1 * h + g * h1, g2 * h + 2 * g1 * h1 + g * h2

    def rhs(t, y):
        x, v, z, xh, vh, dh, _ = y
        xr, vr, ar = reference(t)
        gv = Fc + (Fs - Fc) * math.exp(-((v / vs) ** 2))
        zdot = v - s0 * abs(v) / gv * z
        F = s0 * z + s1 * zdot + s2 * v
        eo_ = xh - x
        fo = eo_ * max(abs(eo_), eo) ** (ao - 1)
        ec_ = xr - xh
        fc = ec_ * max(abs(ec_), ec) ** (ac - 1)
        u = ff * mc * ar + kp * fc + kd * (vr - vh) - rej * mc * dh
        return np.array([v, (u - F) / m, zdot, vh - l1 * fo, u / mo + dh - l2 * fo, -l3 * fo, (xr - x) ** 2])

    return rhs, reference


def run_frictionlab(sc, case, hz, rtol, max_step=math.inf, *, compiled=True, method="cvodes", h=1.25e-4):
    tol = Tolerances(rtol=rtol, atol=rtol * 1e-2, max_num_steps=1_000_000, max_step=max_step, method=method,
                     fixed_step=h)
    res = simulate(sc.plant, sc.reference, case, horizon=hz, actuator=sc.actuator, tol=tol, compiled=compiled)
    final = np.array([res.x[-1], res.v[-1], res.z[-1], res.xhat[-1], res.vhat[-1], -res.Fhat[-1] / case.observer.m])
    return res.metrics["rms_rad"], final, res.sim_wall_s


def run_lsoda(sc, case, hz, rtol, scale, max_step=math.inf):
    rhs, _ = numpy_rhs(sc, case)
    # atol on the same scaled states as frictionlab, the ∫e² state included (scale 1), as
    # frictionlab carries it.
    atol = np.r_[rtol * 1e-2 * scale, rtol * 1e-2]
    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, hz.t_end), np.zeros(7), method="LSODA", rtol=rtol, atol=atol, t_eval=hz.grid(),
                    max_step=max_step)
    wall = time.perf_counter() - t0
    if not sol.success:
        raise RuntimeError(f"LSODA failed at rtol {rtol:g}: {sol.message}")
    return math.sqrt(sol.y[6, -1] / hz.t_end), sol.y[:6, -1], wall


def errors(rms, final, ref_rms, ref_final, scale):
    return abs(rms / ref_rms - 1), float(np.max(np.abs(final - ref_final) / scale))


def scan(name, runner, ref, scale, target, ladder, max_step, key="rtol"):
    """Loosest setting on the ladder (rtol, or the RK4 step) that meets both targets at this step
    limit and whose next tighter neighbour does too (so that a lucky hit next to a cliff is not
    picked), or None."""
    previous = None
    for value in ladder:
        rms, final, wall = runner(value, max_step)
        e_rms, e_fin = errors(rms, final, *ref, scale)
        ok = e_rms <= target[0] and e_fin <= target[1]
        print(f"  {name:<12} max_step {max_step:<5g} {key} {value:8.2e}: RMS rel err {e_rms:8.2e}, "
              f"final-state err {e_fin:8.2e}, {wall:7.3f} s{'' if ok else '  (misses the target)'}", flush=True)
        if ok and previous is not None:
            return previous
        previous = {key: value, "max_step": max_step, "rms_rel_err": e_rms, "final_err": e_fin} if ok else None
    return None


def fastest(name, runner, ref, scale, target, ladder, caps, repeats, key="rtol", timer=None):
    """For each step limit, the setting ``scan`` picks; time each (best of repeats, with ``timer``
    if given: the same numbers on another path) and return the fastest."""
    picks = [p for p in (scan(name, runner, ref, scale, target, ladder, cap, key) for cap in caps) if p is not None]
    if not picks:
        raise SystemExit(f"{name}: no setting on the ladder meets the target {target}")
    for p in picks:
        p["wall_s"] = min((timer or runner)(p[key], p["max_step"])[2] for _ in range(repeats))
    return min(picks, key=lambda p: p["wall_s"])


HARNESS = r"""
#include <math.h>
#include <stdio.h>
#include <time.h>
static double now(void) { struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts); return ts.tv_sec + 1e-9 * ts.tv_nsec; }
int main(void) {
  double t = 1.0, x[NX], p[NP] = {PVAL}, ode[NX], jac[NJ];
  for (int i = 0; i < NX; ++i) x[i] = 0.1;
  const casadi_real *arg[SZ_ARG] = {0};
  casadi_real *res[SZ_RES] = {0};
  casadi_int iw[SZ_IW + 1];
  casadi_real w[SZ_W + 1];
  double best_f = 1e9, best_j = 1e9;
  for (int rep = 0; rep < 5; ++rep) {
    arg[0] = &t; arg[1] = x; arg[3] = p; res[0] = ode;
    double t0 = now();
    for (long k = 0; k < N; ++k) {   /* dependent calls: x moves by 1e-9 f(x), as in a step */
      frictionlab_loop(arg, res, iw, w, 0);
      for (int i = 0; i < NX; ++i) x[i] += 1e-9 * ode[i];
    }
    double t1 = now();
    for (int i = 0; i < SZ_RES; ++i) res[i] = 0;
    res[1] = jac;   /* jac_ode_x only, as CVODES' Newton matrix */
    for (long k = 0; k < N; ++k) {
      jac_frictionlab_loop(arg, res, iw, w, 0);
      x[0] += 1e-12 * jac[0];
    }
    double t2 = now();
    if (t1 - t0 < best_f) best_f = t1 - t0;
    if (t2 - t1 < best_j) best_j = t2 - t1;
    res[1] = 0;
  }
  printf("%.3f %.3f\n", best_f / N * 1e9, best_j / N * 1e9);
  return 0;
}
"""


def _c_double(v: float) -> str:
    return repr(float(v)) if math.isfinite(v) else ("INFINITY" if v > 0 else "-INFINITY")


def call_cost(dae: ca.Function, p: np.ndarray) -> tuple[float, float] | None:
    """ns per call of the loop's compiled right-hand side and Jacobian (jac_ode_x), from a C
    program that includes the generated code and calls each CHAIN times back to back (each call
    depending on the last, as in an integrator), best of 5; None without a C compiler."""
    import subprocess
    import tempfile
    from pathlib import Path

    from frictionlab.compiled import FLAGS, _functions, compiler

    cc = compiler()
    if cc is None:
        return None
    fs = _functions(ca.Function("frictionlab_loop", [dae.sx_in(i) for i in range(dae.n_in())],
                                dae.call([dae.sx_in(i) for i in range(dae.n_in())]), dae.name_in(), dae.name_out()),
                    ("jacobian",))
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("loop.c", {"with_header": False})
        for g in fs:
            cg.add(g)
        cg.generate(tmp + "/")
        sz = [max(g.sz_arg() for g in fs), max(g.sz_res() for g in fs), max(g.sz_iw() for g in fs),
              max(g.sz_w() for g in fs)]
        defs = (f"#define NX {dae.size1_in(1)}\n#define NP {p.size}\n#define PVAL {', '.join(_c_double(v) for v in p)}\n"
                f"#define NJ {fs[1].nnz_out(1)}\n#define N {CHAIN}\n"
                f"#define SZ_ARG {sz[0]}\n#define SZ_RES {sz[1]}\n#define SZ_IW {sz[2]}\n#define SZ_W {sz[3]}\n")
        Path(tmp, "harness.c").write_text('#include "loop.c"\n' + defs + HARNESS)
        flags = [f for f in FLAGS if f not in ("-shared", "-fPIC")]
        r = subprocess.run([*cc, *flags, "harness.c", "-o", "harness", "-lm"], cwd=tmp, capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"compiling the cost harness failed: {r.stderr[-2000:]}")
        out = subprocess.run([str(Path(tmp, "harness"))], check=True, capture_output=True, text=True).stdout.split()
    return float(out[0]), float(out[1])


def _timed(f, *args):
    t0 = time.perf_counter()
    f(*args)
    return time.perf_counter() - t0


def step_split(sc, case, hz, rtol, max_step, repeats):
    """µs per CVODES step on the compiled and VM paths, split into evaluation and the rest."""
    tol = Tolerances(rtol=rtol, atol=rtol * 1e-2, max_num_steps=1_000_000, max_step=max_step)
    p = param_vector(sc.plant, case, sc.actuator)
    st = structure_of(case, sc.reference, hz, tol, sc.actuator, outputs=False)
    dae = _built(st, False).integrator.oracle()   # the SX right-hand side (t, x, z, p, u)
    nx = dae.size1_in(1)
    cost = call_cost(dae, p)
    t_rhs, t_jac = (c * 1e-9 for c in cost) if cost is not None else (math.nan, math.nan)
    out = {"rhs_ns": t_rhs * 1e9, "jac_ns": t_jac * 1e9}
    for label, comp in (("compiled", True), ("vm", False)):
        integ = _built(st, comp).integrator
        wall = min(_timed(lambda: integ(x0=np.zeros(nx), p=p)) for _ in range(repeats))
        s = integ.stats()
        n = s["nsteps"]
        ev = s["n_call_daeF"] * t_rhs + s["n_call_jacF"] * t_jac   # evaluation, at compiled cost
        out[label] = {"us_per_step": wall / n * 1e6, "eval_us_per_step": ev / n * 1e6,
                      "rest_us_per_step": (wall - ev) / n * 1e6, "nsteps": n, "rhs_calls": s["n_call_daeF"],
                      "jac_calls": s["n_call_jacF"], "netfails": s["netfails"], "wall_s": wall}
    # The floor: the same CVODES set-up (states, output grid, tolerances) on a right-hand side that
    # costs nothing (ẋ = -x, compiled), held to the same number of steps by its step limit.
    t, x, z = ca.SX.sym("t"), ca.SX.sym("x", nx), ca.SX(0, 1)
    trivial = compiled(ca.Function("trivial_rhs", [t, x, z, ca.SX.sym("p", p.size), z], [-x, z, z, z],
                                   ["t", "x", "z", "p", "u"], ["ode", "alg", "quad", "zero"]))
    n = out["compiled"]["nsteps"]
    floor = cvodes("floor", trivial, st.grid(), dataclasses.replace(tol, max_step=hz.t_end / n))
    wall = min(_timed(lambda: floor(x0=np.ones(nx), p=p)) for _ in range(repeats))
    fs = floor.stats()
    out["floor"] = {"us_per_step": wall / fs["nsteps"] * 1e6, "nsteps": fs["nsteps"], "rhs_calls": fs["n_call_daeF"],
                    "jac_calls": fs["n_call_jacF"], "wall_s": wall}
    return out


def case_table(sc, hz, repeats):
    """Every paper case: CVODES steps, error-test failures and velocity reversals at the preset
    tolerances, and the error of the fixed-step RK4 loop (default step) and of the preset CVODES
    run against CVODES at rtol 1e-11."""
    tight = Tolerances(rtol=1e-11, atol=1e-13, max_num_steps=1_000_000)
    fixed = Tolerances(method="fixed")
    rows = []
    print(f"\nper case ({hz.t_end:g} s; errors against CVODES at rtol 1e-11; RK4 at h = {fixed.fixed_step:g} s)")
    print(f"  {'case':<12}{'steps':>7}{'netfails':>9}{'reversals':>10}{'steps/rev':>10}{'CVODES err':>11}"
          f"{'RK4 err':>9}{'RK4 |x| err':>12}{'CVODES s':>9}{'RK4 s':>7}")
    for c in sc.cases:
        run = lambda tol, **kw: simulate(sc.plant, sc.reference, c, horizon=hz, tol=tol, actuator=sc.actuator, **kw)  # noqa: E731
        ref, pre, fx = run(tight), run(sc.tolerances), run(fixed)
        t_pre = min(run(sc.tolerances).sim_wall_s for _ in range(repeats))
        t_fx = min(run(fixed).sim_wall_s for _ in range(repeats))
        rev = int(np.sum(np.diff(np.sign(pre.v)) != 0))
        row = {"case": c.name, "nsteps": pre.stats["nsteps"], "netfails": pre.stats["netfails"], "reversals": rev,
               "cvodes_rms_rel_err": abs(pre.metrics["rms_rad"] / ref.metrics["rms_rad"] - 1),
               "rk4_rms_rel_err": abs(fx.metrics["rms_rad"] / ref.metrics["rms_rad"] - 1),
               "rk4_max_x_err_rad": float(np.max(np.abs(fx.x - ref.x))), "cvodes_s": t_pre, "rk4_s": t_fx}
        rows.append(row)
        print(f"  {c.name:<12}{row['nsteps']:>7}{row['netfails']:>9}{rev:>10}{row['nsteps'] / max(rev, 1):>10.0f}"
              f"{row['cvodes_rms_rel_err']:>11.1e}{row['rk4_rms_rel_err']:>9.1e}{row['rk4_max_x_err_rad']:>12.1e}"
              f"{t_pre:>9.3f}{t_fx:>7.3f}", flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="npd_nl_rej", help="case of the paper preset (default npd_nl_rej)")
    ap.add_argument("--t-end", type=float, default=20.0, help="horizon [s] (default 20)")
    ap.add_argument("--target-rms", type=float, help="allowed relative error of the RMS of eq. (8) "
                    "(default: what frictionlab reaches at the preset tolerances)")
    ap.add_argument("--target-final", type=float, help="allowed final-state error, per state scale "
                    "(default: what frictionlab reaches at the preset tolerances)")
    ap.add_argument("--max-steps", type=float, nargs="+",
                    help="step limits [s] tried for both solvers, inf for none (default: inf 1e-3; --quick: inf)")
    ap.add_argument("--repeats", type=int, default=5, help="timing repeats, best is reported (default 5)")
    ap.add_argument("--cases", action="store_true", help="also tabulate every paper case (steps, RK4 error)")
    ap.add_argument("--quick", action="store_true", help="2 s horizon, one repeat: a smoke run")
    ap.add_argument("--json", action="store_true", help="also print the result as one JSON line")
    args = ap.parse_args(argv)
    if args.quick:
        args.t_end, args.repeats = 2.0, 1
    if args.max_steps is None:
        args.max_steps = [math.inf] if args.quick else [math.inf, 1e-3]
    if (args.target_rms is None) != (args.target_final is None):
        ap.error("give both --target-rms and --target-final, or neither")
    if any(not (m > 0) for m in args.max_steps):
        ap.error("--max-steps needs one or more values > 0 (inf for no limit)")
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")

    sc = scenario.load("paper")
    case = sc.case(args.case)
    if case.observer is None:
        ap.error(f"case {args.case!r} has no observer; pick one of the observer cases")
    hz = Horizon(t_end=args.t_end, dt_out=sc.horizon.dt_out)
    scale = np.array([1.0, 1.0, sc.plant.friction.z_max, 1.0, 1.0, sc.plant.friction.Fs / case.observer.m])
    print(f"{args.case}, {hz.t_end:g} s, output every {hz.dt_out:g} s", flush=True)

    ref_rms, ref_final, _ = run_frictionlab(sc, case, hz, 1e-12)
    ref = (ref_rms, ref_final)
    print(f"  reference (frictionlab, rtol 1e-12): RMS {ref_rms:.8g} rad", flush=True)

    def fl(rtol, max_step):
        return run_frictionlab(sc, case, hz, rtol, max_step)

    def vm(rtol, max_step):
        return run_frictionlab(sc, case, hz, rtol, max_step, compiled=False)

    def ls(rtol, max_step):
        return run_lsoda(sc, case, hz, rtol, scale, max_step)

    def rk4(h, _max_step, compiled=True):
        return run_frictionlab(sc, case, hz, 1e-7, method="fixed", h=h, compiled=compiled)

    preset = sc.tolerances
    rms, final, _ = run_frictionlab(sc, case, hz, preset.rtol, preset.max_step) if math.isclose(preset.atol, preset.rtol * 1e-2) \
        else (math.nan, None, None)
    if args.target_rms is None:
        if final is None:
            ap.error("the preset's atol is not rtol/100; give --target-rms and --target-final")
        target = errors(rms, final, *ref, scale)
        print(f"  frictionlab at the preset tolerances (rtol {preset.rtol:g}, max_step {preset.max_step:g}): "
              f"RMS rel err {target[0]:8.2e}, final-state err {target[1]:8.2e}")
    else:
        target = (args.target_rms, args.target_final)
    print(f"  target: RMS rel err <= {target[0]:.2e}, final-state err <= {target[1]:.2e}", flush=True)
    pick_fl = fastest("CVODES", fl, ref, scale, target, LADDER, args.max_steps, args.repeats)
    # the VM path at the same setting: the same steps, so the same numbers (checked) and accuracy
    a, b = vm(pick_fl["rtol"], pick_fl["max_step"]), fl(pick_fl["rtol"], pick_fl["max_step"])
    same = a[0] == b[0] and np.array_equal(a[1], b[1])
    pick_vm = {**pick_fl, "wall_s": min(vm(pick_fl["rtol"], pick_fl["max_step"])[2] for _ in range(args.repeats)),
               "same_numbers_as_compiled": bool(same)}
    # RK4: scanned on the VM loop (the same numbers as compiled, without a compile per step size)
    pick_rk = fastest("RK4 fixed", lambda h, c: rk4(h, c, compiled=False), ref, scale, target, H_LADDER, [math.inf],
                      args.repeats, key="h", timer=rk4)
    pick_ls = fastest("LSODA", ls, ref, scale, target, LADDER, args.max_steps, max(1, min(args.repeats, 3)))
    t_preset = min(fl(preset.rtol, preset.max_step)[2] for _ in range(args.repeats))
    split = step_split(sc, case, hz, pick_fl["rtol"], pick_fl["max_step"], args.repeats)

    print(f"\nat matched accuracy (RMS rel err <= {target[0]:.2e}, final-state err <= {target[1]:.2e}), one run:")
    rows = (("scipy LSODA, numpy RHS", pick_ls), ("CVODES, CasADi VM (old)", pick_vm),
            ("CVODES, compiled C", pick_fl), ("RK4 fixed, compiled C", pick_rk))
    for name, p in rows:
        setting = f"h {p['h']:.3g} s" if "h" in p else f"rtol {p['rtol']:.3g}, max_step {p['max_step']:g}"
        print(f"  {name:<25} {setting:<26} {p['wall_s']:8.4f} s  {pick_ls['wall_s'] / p['wall_s']:6.1f}x LSODA  "
              f"(RMS rel err {p['rms_rel_err']:.2e}, final-state err {p['final_err']:.2e})")
    n_rk = hz.t_end / (hz.dt_out / math.ceil(hz.dt_out / pick_rk["h"] - 1e-9))
    pick_rk["us_per_step"] = pick_rk["wall_s"] / n_rk * 1e6
    print(f"  RK4: {n_rk:.0f} steps, {pick_rk['us_per_step']:.3f} us per step (4 right-hand sides)")
    print(f"  CVODES compiled at the preset tolerances: {t_preset:.4f} s")
    print(f"\nper CVODES step (rtol {pick_fl['rtol']:.3g}, max_step {pick_fl['max_step']:g}; right-hand side "
          f"{split['rhs_ns']:.0f} ns, Jacobian {split['jac_ns']:.0f} ns per compiled call):")
    for label in ("vm", "compiled"):
        d = split[label]
        print(f"  {label:<9} {d['us_per_step']:6.2f} us/step = evaluation {d['eval_us_per_step']:5.2f} "
              f"({d['rhs_calls'] / d['nsteps']:.2f} RHS + {d['jac_calls'] / d['nsteps']:.2f} Jacobian calls/step "
              f"at their C cost) + CVODES and CasADi's interface {d['rest_us_per_step']:5.2f}; "
              f"{d['nsteps']} steps, {d['netfails']} error-test failures")
    d = split["floor"]
    print(f"  floor     {d['us_per_step']:6.2f} us/step: CasADi's CVODES on a right-hand side that costs nothing "
          f"(x' = -x, {d['nsteps']} steps, {d['rhs_calls'] / d['nsteps']:.2f} RHS + "
          f"{d['jac_calls'] / d['nsteps']:.2f} Jacobian calls/step)")
    ratio = pick_ls["wall_s"] / pick_fl["wall_s"]
    print(f"ratio LSODA / frictionlab: {ratio:.1f}x (CVODES compiled); "
          f"{pick_ls['wall_s'] / pick_vm['wall_s']:.1f}x (CVODES VM); {pick_ls['wall_s'] / pick_rk['wall_s']:.1f}x (RK4 fixed)")
    table = case_table(sc, hz, args.repeats) if args.cases else None
    if args.json:
        def js(p):  # JSON has no inf: a step limit of null means none
            return {**p, "max_step": p["max_step"] if math.isfinite(p["max_step"]) else None}

        print(json.dumps({"case": args.case, "t_end": hz.t_end, "target": list(target), "frictionlab": js(pick_fl),
                          "vm": js(pick_vm), "fixed": js(pick_rk), "lsoda": js(pick_ls), "preset_wall_s": t_preset,
                          "ratio": ratio, "ratio_vm": pick_ls["wall_s"] / pick_vm["wall_s"],
                          "ratio_fixed": pick_ls["wall_s"] / pick_rk["wall_s"], "per_step": split, "cases": table}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
