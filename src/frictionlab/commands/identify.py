"""``frictionlab identify LOG.csv [LOG2.csv ...] --out MODEL.toml``: LuGre and inertia from logs,
with intervals, identifiability and a scenario TOML every command reads."""

import json
from pathlib import Path

from .. import scenario as scen


def register(sub):
    p = sub.add_parser("identify", help="estimate m, sigma0, sigma1, sigma2, Fc, Fs, vs from logged (t, y, u) data")
    p.add_argument("logs", nargs="+", type=Path, help="log CSV files (t [s], y [rad], u [N·m]); docs/logs.md")
    p.add_argument("--out", type=Path, required=True, help="scenario TOML to write (plant + friction identified)")
    p.add_argument("--validate", type=Path, action="append", help="held-out log: report its simulation RMS (repeatable)")
    p.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                   help="hold a parameter at a known value (repeatable), e.g. --fix m=0.0025")
    p.add_argument("--base", default="paper", help="scenario for everything but plant and friction (default: paper)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args):
    from ..ident.identify import identify
    from ..ident.logs import read_log
    from ..ident.model_toml import model_text
    from ..ident.logs import atomic_write
    from ..ident.params import PARAM_NAMES, parse_fix

    fixed = parse_fix(args.fix)
    base = scen.load(args.base)             # a bad --base fails before the fit, not after
    logs = [read_log(p) for p in args.logs]
    val = [read_log(p) for p in args.validate] if args.validate else None
    out = identify(logs, fixed=fixed, validate=val, m_ref=base.plant.m)
    full = out.pop("_full")
    notes = [c["sentence"] for c in out["checks"] if not c["ok"]] + [w["sentence"] for w in out["weak"]]
    text = model_text(full["estimate"], base=args.base, source=", ".join(p.name for p in args.logs), notes=notes)
    atomic_write(args.out, text)
    if args.json:
        keys = ("status", "params", "correlation", "residual_rms_rad", "validation_rms_rad", "passivity",
                "iterations", "wall_s")
        print(json.dumps({k: out[k] for k in keys}))
        return 0
    print(f"identified from {len(logs)} log(s): Ipopt {out['status']}, {out['iterations']} iterations, "
          f"{out['wall_s']:.1f} s; residual RMS {out['residual_rms_rad']:.3g} rad"
          + (f", validation RMS {out['validation_rms_rad']:.3g} rad" if out["validation_rms_rad"] is not None else ""))
    print(f"  multiple shooting, continuity {_continuity(out['stages'])}; noise s = {out['s_rad']:.3g} rad")
    for c in out["checks"]:
        print(f"  check: {c['sentence']}")
    print(f"  {'param':<8}{'estimate':>13}{'std':>12}{'95% low':>13}{'95% high':>13}  identifiable")
    for k in PARAM_NAMES:
        e = out["params"][k]
        f = lambda v: "unbounded" if v is None else f"{v:.6g}"
        print(f"  {k:<8}{e['estimate']:>13.6g}{f(e['std']):>12}{f(e['ci95_low']):>13}{f(e['ci95_high']):>13}  {e['identifiable']}")
    for w in out["weak"]:
        print(f"  weak: {w['sentence']}")
    print(f"  passivity sigma2 > sigma1 (Fs - Fc)/Fc: {'holds' if out['passivity'] else 'does not hold'}")
    print(f"wrote {args.out}")
    return 0


def _continuity(stages) -> str:
    done = [st for st in stages if st["status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")]
    if not done:
        return "not converged"
    w = done[-1]["W"]
    return "exact" if w is None else f"penalised with weight {w:g} (docs/calibrate.md)"
