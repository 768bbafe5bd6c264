"""``frictionlab reproduce [--out DIR]``: the paper's Section 5, every case and figure, in one report."""

from pathlib import Path

from .. import scenario as scen
from ..integrate import Horizon


def register(sub):
    p = sub.add_parser("reproduce", help="reproduce the paper: RMS table, figures, sensitivity, report.md")
    p.add_argument("--out", type=Path, default=Path("results"), help="output folder (default: results/)")
    p.add_argument("--scenario", default="paper", help="preset name or .toml path (default: paper)")
    p.add_argument("--t-end", type=float, help="override the horizon [s] (e.g. a quick check)")
    p.add_argument("--no-sensitivity", action="store_true", help="skip the sensitivity study")
    p.add_argument("--no-sampled", action="store_true", help="skip the sampled-loop study")
    p.add_argument("--no-bound", action="store_true", help="skip the optimal-control ladder and frontier")
    p.add_argument("--no-robustness", action="store_true", help="skip the robustness preview")
    p.add_argument("--robustness-draws", type=int, help="draws of the robustness preview (default 8)")
    p.add_argument("--tuned-gains", action="store_true",
                   help="add the tuned-gains section (a nominal tune of npd_nl_rej; ~40 CPU-s more)")
    p.add_argument("--workers", type=int, help="processes of the one pool (default: all cores; 1: serial)")
    p.set_defaults(func=run)


def run(args):
    from ..errors import ConfigError
    from ..studies.report import write_reproduction

    sc = scen.load(args.scenario)
    if args.t_end is not None:
        import dataclasses

        sc = dataclasses.replace(sc, horizon=Horizon(t_end=args.t_end, dt_out=sc.horizon.dt_out))
    for name in ("workers", "robustness_draws"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise ConfigError(f"--{name.replace('_', '-')} = {v} is invalid: must be an integer >= 1")
    write_reproduction(sc, args.out, sensitivity=not args.no_sensitivity, sampled=not args.no_sampled,
                       bound=not args.no_bound, robustness=not args.no_robustness, workers=args.workers,
                       robustness_draws=args.robustness_draws, tuned_gains=args.tuned_gains)
    return 0
