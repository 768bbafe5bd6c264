"""``frictionlab identify LOG.csv [LOG2.csv ...] --out MODEL.toml``: LuGre and inertia from logs,
with intervals, identifiability and a scenario TOML every command reads."""

import json
import math
import os
from pathlib import Path

from .. import scenario as scen
from ..errors import ConfigError


def register(sub):
    p = sub.add_parser("identify", help="estimate m, sigma0, sigma1, sigma2, Fc, Fs, vs from logged (t, y, u) data")
    p.add_argument("logs", nargs="+", type=Path, help="log CSV files (t [s], y [rad], u [N·m]); docs/logs.md")
    p.add_argument("--out", type=Path, required=True, help="scenario TOML to write (plant + friction identified)")
    p.add_argument("--validate", type=Path, action="append", help="held-out log: report its simulation RMS (repeatable)")
    p.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                   help="hold a parameter at a known value (repeatable), e.g. --fix m=0.0025")
    p.add_argument("--base", default="paper", help="scenario for everything but plant and friction (default: paper)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--torque-noise", choices=("applied", "measured"), default="applied",
                   help="what the logged torque is: the applied torque (default; its noise moves the axis) or a "
                        "measurement of it with white sensor noise, whose std is estimated (docs/calibrate.md)")
    p.add_argument("--threads", type=int, metavar="N",
                   help="threads of the fit's model evaluations (default: one per core; the estimate does not "
                        "depend on it: 1.4-1.6x faster with 2 than 1 on 2 cores, docs/calibrate.md)")
    p.set_defaults(func=run)


def run(args):
    from ..ident.identify import MEASURED_FAILED_NOTE, MEASURED_ONE_STEP_NOTE, continuity_note, identify
    from ..ident.logs import read_log
    from ..ident.model_toml import model_text
    from ..files import atomic_write
    from ..ident.params import parse_fix

    measured = (MEASURED_FAILED_NOTE, MEASURED_ONE_STEP_NOTE.split("{")[0])    # notes on the torque-noise model
    threads = (os.cpu_count() or 1) if args.threads is None else args.threads
    if threads < 1:
        raise ConfigError(f"--threads = {threads!r} is invalid: must be an integer >= 1")
    fixed = parse_fix(args.fix)
    base = scen.load(args.base)             # a bad --base fails before the fit, not after
    logs = [read_log(p) for p in args.logs]
    val = [read_log(p) for p in args.validate] if args.validate else None
    out = identify(logs, fixed=fixed, validate=val, m_ref=base.plant.m, torque_noise=args.torque_noise,
                   fit_options={"threads": threads})
    # Starts out of bounds go into the model file too: which source gave a value that was replaced.
    notes = ([c["sentence"] for c in out["checks"] if not c["ok"]] + [w["sentence"] for w in out["weak"]]
             + [n for n in out["notes"] if n.startswith(("start out of bounds",) + measured)])
    note = continuity_note(out["continuity"])
    if note:
        notes.append(note)
    s_u = (out.get("torque_noise") or {}).get("std_Nm")
    if s_u is not None:
        notes.append(f"torque measurement noise: white, std {s_u:.3g} N·m (estimated)")
    text = model_text(out["model_params"], base=args.base, source=", ".join(p.name for p in args.logs), notes=notes)
    atomic_write(args.out, text)
    if args.json:
        keys = ("status", "continuity", "params", "correlation", "residual_rms_rad", "validation_rms_rad", "passivity",
                "iterations", "wall_s") + (("torque_noise",) if args.torque_noise == "measured" else ())
        print(json.dumps({k: out[k] for k in keys}))
        return 0
    print(f"identified from {len(logs)} log(s): Ipopt {out['status']}, {out['iterations']} iterations, "
          f"{out['wall_s']:.1f} s; residual RMS {out['residual_rms_rad']:.3g} rad"
          + (f", validation RMS {out['validation_rms_rad']:.3g} rad" if out["validation_rms_rad"] is not None else ""))
    print(f"  multiple shooting, continuity {out['continuity']}; noise s = {out['s_rad']:.3g} rad")
    if s_u is not None:
        print(f"  torque measured with white noise of std {s_u:.3g} N·m (estimated)")
    if note:
        print(f"  note: {note}")
    for n in out["notes"]:
        if n.startswith(measured):
            print(f"  note: {n}")
        elif n != note:
            print(f"  start: {n}")
    for c in out["checks"]:
        print(f"  check: {c['sentence']}")
    for line in param_table(out["params"]):
        print(line)
    for w in out["weak"]:
        print(f"  weak: {w['sentence']}")
    print(f"  passivity sigma2 > sigma1 (Fs - Fc)/Fc: {'holds' if out['passivity'] else 'does not hold'}")
    print(f"wrote {args.out}")
    return 0


def param_table(params: dict) -> list[str]:
    """The estimates as text lines, with enough digits that an interval's ends differ from the
    estimate (a narrow interval would otherwise print as [0.22, 0.22])."""
    from ..ident.params import PARAM_NAMES

    lines = [f"  {'param':<8}{'estimate':>17}{'std':>12}{'95% low':>17}{'95% high':>17}  identifiable"]
    for k in PARAM_NAMES:
        e = params[k]
        rel = (e["std"] or 0.0) / abs(e["estimate"]) if e["estimate"] else 0.0
        d = int(min(12, max(6, 2 - math.floor(math.log10(rel))))) if rel > 0 else 6
        f = lambda v, d=d: "unbounded" if v is None else f"{v:.{d}g}"
        std = "unbounded" if e["std"] is None else format(e["std"], ".3g")
        lines.append(f"  {k:<8}{f(e['estimate']):>17}{std:>12}{f(e['ci95_low']):>17}{f(e['ci95_high']):>17}"
                     f"  {e['identifiable']}")
    return lines
