"""``frictionlab bound SCENARIO``: the best tracking RMS any controller could reach under the
scenario's actuator limits, with full knowledge of friction and future reference (Ipopt)."""

import json
import math

from .. import scenario as scen
from ..errors import ConfigError
from ..ocp import BoundOptions, SolveError, bound
from ..ocp.problem import EPS_V, limits_for
from ..ocp.solve import STARTS


def register(sub):
    p = sub.add_parser("bound", help="optimal-control bound on the tracking RMS (Ipopt, Radau collocation)")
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
    p.add_argument("--no-mesh-check", action="store_true", help="skip the N vs 2N re-solve")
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
                        eps_v=args.eps_v, refine=args.refine, sequence=args.sequence, progress=args.progress and not args.json)
    loop_case = next((c for c in sc.cases if c.name == "npd_nl_rej"), None) or \
        next((c for c in sc.cases if c.controller.a < 1 and c.observer is not None), None)
    try:
        res = bound(sc.plant, sc.reference, t_end=t_end, opts=opts, starts=starts, loop_case=loop_case,
                    mesh_check=not args.no_mesh_check, tol=sc.tolerances)
    except SolveError as exc:
        if args.json:
            print(json.dumps({"status": exc.status, "success": False, "iterations": exc.iterations, "error": str(exc)}))
        raise ConfigError(str(exc)) from None
    s = {"scenario": sc.name, "u_max_source": source, **res.summary()}
    if args.json:
        print(json.dumps(s))
        return 0
    rate_txt = "" if not math.isfinite(rate) else f", |du/dt| <= {rate:g} N·m/s"
    print(f"scenario {sc.name}: bound over {t_end:g} s, |u| <= {u_max:g} N·m ({source}){rate_txt}, N = {res.N}, "
          f"degree {res.degree}, intervals {1e3 * s['interval_s'][0]:.3g}-{1e3 * s['interval_s'][1]:.3g} ms")
    print(f"  Ipopt status {s['status']}, {s['iterations']} iterations, {s['solve_wall_s']:.2f} s (best start: {s['best_start']})")
    for lv in s["mesh_sequence"]:
        print(f"    N = {lv['N']:<6} {lv['status']:<28} {lv['iterations']:>5} it  {lv['wall_s']:.2f} s  rms {lv['rms_rad']:.6g}")
    print(f"  binding limits     {', '.join(s['binding_limits']) or 'none'}")
    print(f"  rms_bound_rad      {s['rms_bound_rad']:.6g}")
    print(f"  rms_replay_rad     {s['rms_replay_rad']:.6g}  (stabilised replay, ratio {s['replay_ratio']:.4g})")
    print(f"  open-loop replay   {s['rms_replay_open_loop_rad']:.6g}  (ratio {s['replay_open_loop_ratio']:.4g})")
    for st in s["starts"]:
        rms = "-" if st["rms_rad"] is None else f"{st['rms_rad']:.6g}"
        print(f"  start {st['name']:<17} {st['status']:<28} rms {rms:>12}  {st['iterations']:>5} it  {st['wall_s']:.2f} s")
    print(f"  spread over starts {s['starts_spread_rad']:.3g} rad")
    m = s["mesh_check"]
    if m:
        extra = f"rms {m['rms_2N_rad']:.6g}, change {100 * m['rel_change']:.3g}%" if "rel_change" in m else "not converged"
        print(f"  mesh check N = {m['N2']}: {m['status']}, {m['iterations']} it, {extra}")
    for n in s["notes"]:
        print(f"  note: {n}")
    return 0
