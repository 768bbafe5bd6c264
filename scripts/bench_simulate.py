"""Benchmark: the paper's NPD closed loop (case npd_nl_rej, 20 s) with frictionlab (CasADi +
CVODES) and with scipy's solve_ivp LSODA on a plain numpy right-hand side, at equal accuracy.

Accuracy is measured against a tight reference (frictionlab at rtol 1e-12): the relative error
of the RMS of eq. (8) and the largest final-state error, each state in units of its scale. The
target is what frictionlab reaches at the preset's tolerances (or --target-rms/--target-final).
Each solver is then scanned over the same tolerance ladder (rtol, atol = rtol/100 on the same
scaled states), with and without a step limit (--max-steps), and timed at the fastest setting
that meets the target in both errors, together with the next tighter rtol (a guard against a
setting that meets it by luck: the errors are not monotone in rtol on this stick-slip loop). Timings are integration only (best of --repeats), side
by side in one process.

    python scripts/bench_simulate.py            # 20 s, the issue's benchmark
    python scripts/bench_simulate.py --quick    # 2 s horizon, one repeat (used by the tests)
"""

import argparse
import json
import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from frictionlab import scenario
from frictionlab.integrate import Horizon, Tolerances
from frictionlab.loop import simulate

LADDER = tuple(float(f"{10 ** (-k / 4):.3g}") for k in range(12, 37))   # 1e-3 ... 1e-9, 4 per decade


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


def run_frictionlab(sc, case, hz, rtol, max_step=math.inf):
    res = simulate(sc.plant, sc.reference, case, horizon=hz, actuator=sc.actuator,
                   tol=Tolerances(rtol=rtol, atol=rtol * 1e-2, max_num_steps=1_000_000, max_step=max_step))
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


def scan(name, runner, ref, scale, target, ladder, max_step):
    """Loosest rtol on the ladder that meets both targets at this step limit and whose next
    tighter neighbour does too (so that a lucky hit next to a cliff is not picked), or None."""
    previous = None
    for rtol in ladder:
        rms, final, wall = runner(rtol, max_step)
        e_rms, e_fin = errors(rms, final, *ref, scale)
        ok = e_rms <= target[0] and e_fin <= target[1]
        print(f"  {name:<12} max_step {max_step:<5g} rtol {rtol:8.2e}: RMS rel err {e_rms:8.2e}, "
              f"final-state err {e_fin:8.2e}, {wall:7.3f} s{'' if ok else '  (misses the target)'}", flush=True)
        if ok and previous is not None:
            return previous
        previous = {"rtol": rtol, "max_step": max_step, "rms_rel_err": e_rms, "final_err": e_fin} if ok else None
    return None


def fastest(name, runner, ref, scale, target, ladder, caps, repeats):
    """For each step limit, the setting ``scan`` picks; time each (best of repeats) and return the
    fastest, so each solver is timed at its own best setting for that accuracy."""
    picks = [p for p in (scan(name, runner, ref, scale, target, ladder, cap) for cap in caps) if p is not None]
    if not picks:
        raise SystemExit(f"{name}: no setting on the ladder meets the target {target}")
    for p in picks:
        p["wall_s"] = min(runner(p["rtol"], p["max_step"])[2] for _ in range(repeats))
    return min(picks, key=lambda p: p["wall_s"])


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

    def ls(rtol, max_step):
        return run_lsoda(sc, case, hz, rtol, scale, max_step)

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
    pick_fl = fastest("frictionlab", fl, ref, scale, target, LADDER, args.max_steps, args.repeats)
    pick_ls = fastest("LSODA", ls, ref, scale, target, LADDER, args.max_steps, max(1, min(args.repeats, 3)))
    t_preset = min(fl(preset.rtol, preset.max_step)[2] for _ in range(args.repeats))
    ratio = pick_ls["wall_s"] / pick_fl["wall_s"]
    for name, p in (("frictionlab (CVODES)", pick_fl), ("scipy LSODA, numpy RHS", pick_ls)):
        print(f"{name:<23} rtol {p['rtol']:.3g}, max_step {p['max_step']:g}: {p['wall_s']:.3f} s "
              f"(RMS rel err {p['rms_rel_err']:.2e}, final-state err {p['final_err']:.2e})")
    print(f"frictionlab at the preset tolerances: {t_preset:.3f} s")
    print(f"ratio LSODA / frictionlab: {ratio:.1f}x")
    if args.json:
        def js(p):  # JSON has no inf: a step limit of null means none
            return {**p, "max_step": p["max_step"] if math.isfinite(p["max_step"]) else None}

        print(json.dumps({"case": args.case, "t_end": hz.t_end, "target": list(target), "frictionlab": js(pick_fl),
                          "lsoda": js(pick_ls), "preset_wall_s": t_preset, "ratio": ratio}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
