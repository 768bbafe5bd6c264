"""``frictionlab simulate SCENARIO``: run each case of a scenario and print its metrics."""

import argparse
import json
import sys
from pathlib import Path

from .. import scenario as scen
from ..errors import EXIT_DIVERGED
from ..loop.closed import simulate
from ..loop.result import DIVERGENCE_FACTOR, DIVERGENCE_FLOOR_RAD


def register(sub):
    p = sub.add_parser("simulate", help="simulate a scenario's cases and print the metrics",
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=(
                           f"A case diverged when a state or the error is not finite or max|e| exceeds "
                           f"{DIVERGENCE_FACTOR:g} x the\nreference's travel (at least {DIVERGENCE_FLOOR_RAD:g} rad): "
                           f"its line is printed, a message on stderr names it,\nthe other cases run, "
                           f"and the exit status is {EXIT_DIVERGED}. Bad input: exit status 2."))
    p.add_argument("scenario", help="preset name or path to a scenario .toml")
    p.add_argument("--case", action="append", help="run only this case (repeatable)")
    p.add_argument("--out", type=Path, help="folder for per-case CSV time series and PNG plots")
    p.add_argument("--json", action="store_true", help="print one JSON object per case")
    p.set_defaults(func=run)


def run(args):
    sc = scen.load(args.scenario)
    cases = [sc.case(n) for n in args.case] if args.case else list(sc.cases)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    if not args.json:
        print(f"scenario {sc.name}: {sc.horizon.t_end:g} s, output every {sc.horizon.dt_out:g} s"
              + (f", sampled loop at Ts = {sc.sampling.Ts:g} s" if sc.sampling is not None else ""))
        print(f"{'case':<16}{'observer':<11}{'controller':<11}{'rejection':<10}{'rms_rad':>12}{'max|e|_rad':>12}{'sim_s':>8}{'build_s':>8}")
    diverged = []
    for case in cases:
        if sc.sampling is not None:  # [sampling] section: the digital loop (frictionlab.sampled)
            from ..sampled.loop import simulate_scenario_case

            res = simulate_scenario_case(sc, case)
        else:
            res = simulate(sc.plant, sc.reference, case, horizon=sc.horizon, tol=sc.tolerances, actuator=sc.actuator)
        why = res.divergence()
        if args.json:
            print(json.dumps({"case": case.name, "observer": case.observer_label, "controller": case.controller_label,
                              "rejection": case.rejection, **res.summary(),
                              "status": "diverged" if why else "ok", "divergence": why}), flush=True)
        else:
            m = res.metrics
            print(f"{case.name:<16}{case.observer_label:<11}{case.controller_label:<11}{str(case.rejection):<10}"
                  f"{m['rms_rad']:>12.5g}{m['max_abs_error_rad']:>12.4g}{res.sim_wall_s:>8.3f}{res.build_wall_s:>8.3f}", flush=True)
        if args.out is not None:
            from ..plotting import plot_result

            res.write_csv(args.out / f"{case.name}.csv")
            fig, _ = plot_result(res)
            fig.savefig(args.out / f"{case.name}.png", dpi=120)
            import matplotlib.pyplot as plt

            plt.close(fig)
        if why:
            diverged.append(case.name)
            print(f"frictionlab simulate: case {case.name!r} {why}", file=sys.stderr, flush=True)
    return EXIT_DIVERGED if diverged else 0
