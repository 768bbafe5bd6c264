"""``frictionlab tune SCENARIO --case NAME``: tune a case's gains by gradients through CVODES."""

import json
import math
import sys
from pathlib import Path

from ..errors import ConfigError
from ..tuning import tune


def register(sub):
    p = sub.add_parser("tune", help="tune a case's observer and controller gains (Ipopt, CVODES adjoint gradients)")
    p.add_argument("scenario", help="preset name or path to a scenario .toml")
    p.add_argument("--case", required=True, help="the case to tune")
    p.add_argument("--params", help="comma-separated dotted paths of the gains to tune, e.g. "
                                    "observers.nonlinear.l1,controllers.npd.kp (default: the observer's l1, l2, l3 "
                                    "and the controller's kp, kd)")
    p.add_argument("--bandwidth", action="store_true", help="tune Gao's bandwidths (w_o, w_c) instead")
    p.add_argument("--robust", type=int, help="minimise the mean over N seeded friction draws (+-30 %% on Fc, Fs, "
                                              "sigma0, sigma1, vs)")
    p.add_argument("--seed", type=int, default=0, help="seed of the friction draws and of the extra starts (default 0)")
    p.add_argument("--starts", type=int, default=3, help="Ipopt starts, the first from the scenario's gains (default 3)")
    p.add_argument("--max-iter", type=int, default=15, help="Ipopt iterations per start (default 15)")
    p.add_argument("--effort-weight", type=float, default=0.0, help="weight on the integral of u^2 [rad^2/(N m)^2]")
    p.add_argument("--noise-weight", type=float, default=0.0,
                   help="weight W on the mean square error of the sampled loop with the scenario's [sampling] "
                        "noise and encoder (seeded); needs [sampling] (default 0: off)")
    p.add_argument("--out", type=Path, help="write the tuned scenario TOML here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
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


def run(args):
    for name in ("starts", "max_iter"):
        v = getattr(args, name)
        if v < 1:
            raise ConfigError(f"--{name.replace('_', '-')} = {v!r} is invalid: must be an integer >= 1")
    if not (math.isfinite(args.effort_weight) and args.effort_weight >= 0):
        raise ConfigError(f"--effort-weight = {args.effort_weight!r} is invalid: must be a finite number >= 0")
    progress = None if args.json else print
    res = tune(args.scenario, args.case, params=args.params, bandwidth=args.bandwidth, robust=args.robust,
               seed=args.seed, effort_weight=args.effort_weight, noise_weight=args.noise_weight,
               starts=args.starts, max_iter=args.max_iter,
               progress=progress)
    if args.out is not None:
        args.out.write_text(res.toml)
    s = res.summary()
    if args.json:
        print(json.dumps(_finite(s)))
        return 0
    print(f"{'parameter':<32}{'before':>14}{'after':>14}")
    for k, v in s["params"].items():
        print(f"{k:<32}{v['before']:>14.6g}{v['after']:>14.6g}")
    print(f"rms {s['rms_before_rad']:.6g} -> {s['rms_after_rad']:.6g} rad; status {s['status']}, "
          f"{s['iterations']} iterations, {s['wall_s']:.1f} s; gradient check {s['gradient_check']:.3g}")
    print(f"{'held-out run':<24}{'before':>12}{'after':>12}")
    for k, v in s["validation"].items():
        print(f"{k:<24}{v['before']:>12.5g}{v['after']:>12.5g}{'  rises' if k in s['overfitting'] else ''}")
    if args.out is not None:
        print(f"wrote {args.out}", file=sys.stderr)
    return 0
