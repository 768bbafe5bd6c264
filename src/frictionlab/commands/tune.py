"""``frictionlab tune SCENARIO --case NAME``: tune a case's gains (CVODES adjoint gradients, or CMA-ES / DE on
the sampled loop)."""

import json
import math
import sys
from pathlib import Path

from ..errors import EXIT_NOT_IMPROVED, ConfigError
from ..files import atomic_write
from ..tuning import noisy, search, tune


def register(sub):
    p = sub.add_parser("tune", help="tune a case's observer and controller gains (Ipopt, CVODES adjoint gradients)")
    p.add_argument("scenario", help="preset name or path to a scenario .toml")
    p.add_argument("--case", required=True, help="the case to tune")
    p.add_argument("--params", help="comma-separated dotted paths of the gains to tune, e.g. "
                                    "observers.nonlinear.l1,controllers.npd.kp (default: the observer's l1, l2, l3 "
                                    "and the controller's kp, kd)")
    p.add_argument("--bandwidth", action="store_true", help="tune Gao's bandwidths (w_o, w_c) instead")
    p.add_argument("--robust", type=int, help="minimise the mean over N seeded friction draws (the robustness "
                                              "preset's distribution: Fc, Fs, sigma0, sigma1, vs +-50 %%, m +-20 %%)")
    p.add_argument("--seed", type=int, default=0, help="seed of the friction draws and of the extra starts (default 0)")
    p.add_argument("--starts", type=int, help="Ipopt starts (default 3, the first from the scenario's gains; "
                   "grid+gradient, auto's method without [sampling]: 1, from the local phase's point)")
    p.add_argument("--max-iter", type=int, default=15, help="Ipopt iterations per start (default 15)")
    p.add_argument("--effort-weight", type=float, default=0.0, help="weight on the integral of u^2 [rad^2/(N m)^2]")
    p.add_argument("--noise-weight", type=float, default=0.0,
                   help="weight W on the mean square error of the sampled loop with the scenario's [sampling] "
                        "noise and encoder (seeded); needs [sampling] (default 0: off)")
    p.add_argument("--out", type=Path, help="write the tuned scenario TOML here (not when the result is no better "
                                            "than the scenario's gains on the objective: status not_improved, "
                                            f"exit status {EXIT_NOT_IMPROVED}; --force writes it anyway)")
    p.add_argument("--force", action="store_true", help="write --out even when the status is not_improved")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--method", default="auto", metavar="auto|gradient|cmaes|de",
                   help="optimiser: gradient (Ipopt on CVODES adjoints, the continuous objective), cmaes (CMA-ES) or de "
                        "(differential evolution), derivative-free on the sampled objective; auto (default): gradient "
                        "without [sampling] or with --noise-weight, else cmaes")
    p.add_argument("--noise-seeds", metavar="K", help="with [sampling]: the sampled objective is the mean over K seeded "
                                                      "noise realisations of the scenario's own loop (default "
                                                      f"{noisy.DEFAULT_NOISE_SEEDS}, measured: docs/tune.md)")
    p.add_argument("--max-torque-rate", metavar="R", help="with [sampling]: limit on the tuned loop's RMS torque rate "
                                                          "[N m/s] (default: 2x the starting gains' on the same loop)")
    p.add_argument("--max-evals", metavar="N", help="derivative-free budget in objective evaluations "
                                                    f"(default {search.DEFAULT_EVALS})")
    p.add_argument("--workers", metavar="N", help="worker processes: the population members (cmaes, de) or the friction "
                                                  "draws (gradient) in parallel (default 1; gradient: one per draw)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="dask.distributed scheduler address for the population "
                                                          "(cmaes, de), e.g. tcp://host:8786")
    p.add_argument("--frontier", action="store_true",
                   help="with [sampling]: also tune under 8 torque-rate limits and write the trade-off (tracking RMS "
                        "against RMS torque rate) as frontier.csv and frontier.png beside --out (needs --out)")
    p.set_defaults(func=run)


def _finite(obj):
    """NaN/inf -> None so that the output is strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def _number(args, name: str, kind, allowed: str):
    """The option's value as ``kind`` (None if not given); a ConfigError naming it otherwise."""
    text = getattr(args, name)
    if text is None:
        return None
    try:
        v = kind(text)
    except ValueError:
        raise ConfigError(f"--{name.replace('_', '-')} = {text!r} is invalid: must be {allowed}") from None
    return v


def run(args):
    if args.frontier and args.out is None:
        raise ConfigError("--frontier needs --out: frontier.csv and frontier.png are written beside the tuned scenario")
    noise_seeds = _number(args, "noise_seeds", int, f"an integer from 1 to {noisy.MAX_NOISE_SEEDS}")
    if noise_seeds is not None:
        noisy.check_seeds(noise_seeds)
    rate = _number(args, "max_torque_rate", float, "a finite number > 0 [N·m/s]")
    if rate is not None:
        search.check_rate(rate)
    max_evals = _number(args, "max_evals", int, "an integer >= 2")
    workers = _number(args, "workers", int, "an integer >= 1")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers = {workers!r} is invalid: must be an integer >= 1")
    search.choose(args.method, sampled=False, noise_weight=0.0)   # an unknown --method, before any work
    for name in ("starts", "max_iter"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise ConfigError(f"--{name.replace('_', '-')} = {v!r} is invalid: must be an integer >= 1")
    if not (math.isfinite(args.effort_weight) and args.effort_weight >= 0):
        raise ConfigError(f"--effort-weight = {args.effort_weight!r} is invalid: must be a finite number >= 0")
    progress = None if args.json else print
    res = tune(args.scenario, args.case, params=args.params, bandwidth=args.bandwidth, robust=args.robust,
               seed=args.seed, effort_weight=args.effort_weight, noise_weight=args.noise_weight,
               starts=args.starts, max_iter=args.max_iter, method=args.method, noise_seeds=noise_seeds,
               max_torque_rate=rate, max_evals=max_evals, workers=workers, scheduler=args.scheduler,
               frontier=args.frontier, progress=progress)
    s = res.summary()
    refused = s["status"] == "not_improved" and not args.force
    if args.out is not None and not refused:
        if res.frontier:
            from ..tuning import frontier

            frontier.write(res.frontier, args.out)
        atomic_write(args.out, res.toml)
    if args.json:
        print(json.dumps(_finite(s)))
        return _refused(args, s) if refused else 0
    print(f"{'parameter':<32}{'before':>14}{'after':>14}")
    for k, v in s["params"].items():
        print(f"{k:<32}{v['before']:>14.6g}{v['after']:>14.6g}")
    check = "" if s["gradient_check"] is None else f"; gradient check {s['gradient_check']:.3g}"
    print(f"rms {s['rms_before_rad']:.6g} -> {s['rms_after_rad']:.6g} rad; status {s['status']} "
          f"({s['method']}: {'Ipopt ' if s['method'].endswith('gradient') else ''}{s['optimiser_status']}), {s['iterations']} "
          f"iterations, {s['evaluations']} evaluations, {s['wall_s']:.1f} s{check}")
    print(f"RMS torque rate {s['torque_rate_rms_before_Nm_per_s']:.4g} -> {s['torque_rate_rms_after_Nm_per_s']:.4g} "
          f"N·m/s; saturated {100 * s['saturated_fraction_after']:.3g} % of the time"
          + (f"; limit {s['max_torque_rate']['value']:.4g} N·m/s ({s['max_torque_rate']['source']})"
             if s["max_torque_rate"] else ""))
    print(f"{'held-out run':<24}{'before':>12}{'after':>12}")
    for k, v in s["validation"].items():
        print(f"{k:<24}{v['before']:>12.5g}{v['after']:>12.5g}{'  rises' if k in s['overfitting'] else ''}"
              f"{'  overfit' if v.get('overfit') else ''}")
    if refused:
        return _refused(args, s)
    if args.out is not None:
        print(f"wrote {args.out}", file=sys.stderr)
        if res.frontier:
            from ..tuning.frontier import paths

            print(f"wrote {', '.join(map(str, paths(args.out)))}", file=sys.stderr)
    return 0


def _refused(args, s) -> int:
    """The result is no better than the scenario's gains: say so (and that --out was not written)."""
    print(f"frictionlab tune: status not_improved: the objective's RMS {s['objective_rms_after_rad']:.6g} rad is not "
          f"below the scenario's gains' {s['objective_rms_before_rad']:.6g} rad"
          + (f"; {args.out} not written (--force writes it)" if args.out is not None else ""), file=sys.stderr)
    return EXIT_NOT_IMPROVED
