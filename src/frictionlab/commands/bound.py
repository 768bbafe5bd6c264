"""``frictionlab bound SCENARIO``: the best tracking RMS found for a controller under the
scenario's actuator limits, with full knowledge of friction and future reference (Ipopt)."""

import argparse
import json
import math
import time

from .. import scenario as scen
from ..errors import ConfigError
from ..ocp import BoundOptions, SolveError, bound
from ..ocp.problem import EPS_V, limits_for
from ..ocp.starts import STARTS, default_workers

DESCRIPTION = """\
The best tracking RMS Ipopt finds with full knowledge of the plant's friction and of the future
reference, under the actuator limits (|u| <= u_max, |du/dt| <= rate_max).

What the number is: rms_bound_rad (the same value as rms_best_found_rad) is the best LOCAL
optimum found of a non-convex problem, not a certified lower bound ("certified": false): a
controller could in principle do better. rms_achievable_rad is the RMS of a replay of an optimal
torque on the exact plant that stayed inside every limit (null, with achievable_reason, when none
did); "verified" says whether the replay (and, with --mesh-check, the N vs 2N re-solve)
reproduces rms_bound_rad itself. total_wall_s and total_iterations count the whole command;
"stages" lists each start (with its N), each mesh-sequence level, replay, back-off and mesh check.
"""


def register(sub):
    p = sub.add_parser("bound", help="best tracking RMS found with full knowledge (a local optimum, not a certified "
                                     "lower bound; Ipopt, Radau collocation)",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="preset name or path to a scenario .toml")
    p.add_argument("--N", type=int, default=BoundOptions.N, help=f"collocation intervals over the horizon (default {BoundOptions.N})")
    p.add_argument("--umax", type=float, help="torque limit [N·m] (default: the scenario's [actuator], else ocp.problem.DEFAULT_U_MAX = 0.4)")
    p.add_argument("--rate", type=float, help="torque rate limit [N·m/s] (default: the scenario's [actuator])")
    p.add_argument("--hold", help="hold the torque piecewise constant over this period [s], or 'Ts' for the "
                                  "scenario's sampling period")
    p.add_argument("--t-end", type=float, help="horizon [s] (default: the scenario's)")
    p.add_argument("--degree", type=int, default=3, help="Radau collocation degree (>= 3)")
    p.add_argument("--refine", type=float, default=BoundOptions.refine,
                   help="intervals this many times shorter where |dx_r/dt| < 3 vs (stick, breakaway, reversal); "
                        f"N stays the total (default {BoundOptions.refine:g}; 1: uniform)")
    p.add_argument("--sequence", type=int, default=BoundOptions.sequence,
                   help="solve on N/2^K intervals first, then halve every interval K times (default "
                        f"{BoundOptions.sequence}; 0: solve on N directly)")
    p.add_argument("--eps-v", type=float, default=EPS_V, help=f"smoothing of |v| [rad/s] (default {EPS_V:g})")
    p.add_argument("--starts", default=",".join(STARTS), help=f"comma-separated starts from {', '.join(STARTS)}")
    p.add_argument("--mesh-check", action="store_true", help="re-solve on 2N intervals (every interval halved) and "
                                                                "report the change (off by default: it costs about as much "
                                                                "as the rest of the command)")
    p.add_argument("--no-mesh-check", action="store_true", help="skip the N vs 2N re-solve (the default; overrides --mesh-check)")
    p.add_argument("--workers", type=int, help="processes for the starts (default: one per start, at most one per core)")
    p.add_argument("--stop-after", type=int, default=BoundOptions.stop_after,
                   help="stop a start whose RMS is above (1 + stop margin) x the best finished start's after this many "
                        f"iterations (default {BoundOptions.stop_after}, margin {BoundOptions.stop_margin:g}; 0: never)")
    p.add_argument("--progress", action="store_true", help="print Ipopt's iterations (not with --json)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _hold(value, sc):
    if value is None:
        return None
    if value == "Ts":
        if sc.sampling is None:
            raise ConfigError("--hold = 'Ts' needs a [sampling] table with Ts in the scenario")
        return sc.sampling.Ts
    try:
        return float(value)
    except ValueError:
        raise ConfigError(f"--hold = {value!r} is invalid: must be a period in seconds or 'Ts'") from None


def run(args):
    t_start = time.perf_counter()
    sc = scen.load(args.scenario)
    u_max, rate, source = limits_for(sc.actuator, args.umax, args.rate)
    starts = tuple(s.strip() for s in args.starts.split(",") if s.strip())
    bad = [s for s in starts if s not in STARTS]
    if bad or not starts:
        raise ConfigError(f"--starts = {args.starts!r} is invalid: must be a comma-separated subset of {list(STARTS)}")
    t_end = sc.horizon.t_end if args.t_end is None else args.t_end
    if not (math.isfinite(t_end) and t_end > 0):
        raise ConfigError(f"--t-end = {t_end!r} is invalid: must be a finite number > 0 [s]")
    opts = BoundOptions(N=args.N, degree=args.degree, u_max=u_max, rate_max=rate, hold=_hold(args.hold, sc),
                        eps_v=args.eps_v, refine=args.refine, sequence=args.sequence, progress=args.progress and not args.json,
                        stop_after=args.stop_after)
    workers = default_workers(len(starts)) if args.workers is None else args.workers
    if isinstance(workers, bool) or workers < 1:
        raise ConfigError(f"--workers = {workers!r} is invalid: must be an integer >= 1")
    loop_case = next((c for c in sc.cases if c.name == "npd_nl_rej"), None) or \
        next((c for c in sc.cases if getattr(c.controller, "a", 1.0) < 1 and c.observer is not None), None)
    try:
        res = bound(sc.plant, sc.reference, t_end=t_end, opts=opts, starts=starts, loop_case=loop_case,
                    mesh_check=args.mesh_check and not args.no_mesh_check, tol=sc.tolerances, workers=workers)
    except SolveError as exc:
        if args.json:
            print(json.dumps({"status": exc.status, "success": False, "iterations": exc.iterations, "error": str(exc)}))
        raise ConfigError(str(exc)) from None
    s = {"scenario": sc.name, "u_max_source": source, **res.summary()}
    s["bound_wall_s"] = s["total_wall_s"]
    s["total_wall_s"] = time.perf_counter() - t_start  # the whole command: scenario, starts, replays, checks
    if args.json:
        print(json.dumps(s))
        return 0
    rate_txt = "" if not math.isfinite(rate) else f", |du/dt| <= {rate:g} N·m/s"
    print(f"scenario {sc.name}: bound over {t_end:g} s, |u| <= {u_max:g} N·m ({source}){rate_txt}, N = {res.N}, "
          f"degree {res.degree}, intervals {1e3 * s['interval_s'][0]:.3g}-{1e3 * s['interval_s'][1]:.3g} ms")
    print(f"  whole command      {s['total_wall_s']:.1f} s, {s['total_iterations']} Ipopt iterations in all "
          f"({s['workers']} worker process{'es' if s['workers'] > 1 else ''} for the starts)")
    print(f"  Ipopt status {s['status']}, best start's path {s['iterations']} iterations, {s['solve_wall_s']:.2f} s "
          f"(best start: {s['best_start']})")
    for lv in s["mesh_sequence"]:
        print(f"    N = {lv['N']:<6} {lv['status']:<28} {lv['iterations']:>5} it  {lv['wall_s']:.2f} s  rms {lv['rms_rad']:.6g}")
    print(f"  binding limits     {', '.join(s['binding_limits']) or 'none'}")
    print(f"  rms_bound_rad      {s['rms_bound_rad']:.6g}  (best local optimum found, not certified; "
          f"{'verified' if s['verified'] else 'NOT verified: ' + s['verification']})")
    ach = s["rms_achievable_rad"]
    print(f"  rms_achievable_rad {'-' if ach is None else f'{ach:.6g}'}  ({s['achievable_reason']})")
    print(f"  rms_replay_rad     {s['rms_replay_rad']:.6g}  (stabilised replay, ratio {s['replay_ratio']:.4g}, peak "
          f"{s['replay_peak_torque_Nm']:.4g} N·m, {s['replay_peak_rate_Nm_per_s']:.4g} N·m/s)")
    print(f"  open-loop replay   {s['rms_replay_open_loop_rad']:.6g}  (ratio {s['replay_open_loop_ratio']:.4g})")
    for st in s["starts"]:
        rms = "-" if st["rms_rad"] is None else f"{st['rms_rad']:.6g}"
        stop = " (stopped: cannot win)" if st.get("stopped") else ""
        print(f"  start {st['name']:<17} N = {st['N']:<5} {st['status']:<28} rms {rms:>12}  {st['iterations']:>5} it  "
              f"{st['wall_s']:.2f} s{stop}")
    print(f"  spread over starts {s['starts_spread_rad']:.3g} rad")
    bo = s["backoff_check"]
    if bo and "rms_replay_rad" in bo:
        print(f"  back-off ({', '.join(bo['limits_backed_off'])} x {1 - bo['margin']:g}): optimiser {bo['rms_optimiser_rad']:.6g}, "
              f"replay {bo['rms_replay_rad']:.6g} (peak {bo['peak_torque_Nm']:.4g} N·m, {bo['peak_rate_Nm_per_s']:.4g} N·m/s), "
              f"{bo['iterations']} it")
    for st in s["stages"]:
        print(f"    stage {st['stage']:<24} N = {st['N']:<5} {st['iterations']:>5} it  {st['wall_s']:6.2f} s")
    m = s["mesh_check"]
    if m:
        extra = f"rms {m['rms_2N_rad']:.6g}, change {100 * m['rel_change']:.3g}%" if "rel_change" in m else "not converged"
        print(f"  mesh check N = {m['N2']}: {m['status']}, {m['iterations']} it, {extra}")
    for n in s["notes"]:
        print(f"  note: {n}")
    return 0
