"""``frictionlab sweep SPEC --out DIR``: a sweep or Monte Carlo study, resumable; ``--print-spec``
prints a preset's spec to copy and edit."""

import argparse
import json
import sys
from pathlib import Path

from ..errors import EXIT_ALL_FAILED, ConfigError
from ..studies.sweep import spec as sweep_spec

EPILOG = f"""exit status: 0 when the sweep ran, also with some runs failed or diverged (a result of the study:
the last line and the JSON count them); {EXIT_ALL_FAILED} when every run failed (the table and summary are
written, stderr gives the first error); 2 for bad input (one line on stderr)."""


def register(sub):
    p = sub.add_parser("sweep", help="run a sweep / Monte Carlo study into a Parquet table (resumable)",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", help=f"sweep preset ({', '.join(sweep_spec.preset_names())}) or path to a sweep .toml")
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory (DIR/runs is the Parquet table); rerun to resume")
    p.add_argument("--workers", type=int, default=1, metavar="N", help="local worker processes (1: run in this process)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="dask.distributed scheduler address, e.g. tcp://host:8786")
    p.add_argument("--draws", type=int, metavar="N", help="number of draws (overrides the spec's design.draws)")
    p.add_argument("--seed", type=int, metavar="S", help="design seed (overrides the spec's design.seed)")
    p.add_argument("--cases", metavar="a,b,...", help="comma-separated case names (default: the spec's cases)")
    p.add_argument("--json", action="store_true", help="print one JSON object when the sweep ends")
    p.add_argument("--print-spec", action="store_true", help="print the spec (a preset's TOML) and exit")
    p.set_defaults(func=run)


def run(args):
    if args.print_spec:
        path = Path(args.spec)
        text = path.read_text() if path.is_file() else sweep_spec.preset_text(args.spec)
        print(text, end="")
        return 0
    if args.out is None:
        raise ConfigError("--out DIR is required (the directory the sweep writes and resumes from)")
    from ..studies.sweep import summarise, sweep

    cases = [c for c in args.cases.split(",") if c] if args.cases is not None else None
    table = sweep(args.spec, args.out, workers=args.workers, scheduler=args.scheduler, draws=args.draws,
                  seed=args.seed, cases=cases, progress=not args.json and sys.stdout.isatty())
    counts = table.attrs["sweep"]
    summary = summarise(args.out)
    if args.json:
        print(json.dumps({k: counts[k] for k in ("runs", "done", "skipped", "failed", "diverged", "wall_s", "out")}))
    else:
        print(f"table: {args.out / 'runs'} (pandas.read_parquet); summary: {summary}")
        print(f"sweep: {counts['runs']} runs ({counts['done']} done now, {counts['skipped']} already in {args.out}), "
              f"{counts['failed']} failed, {counts['diverged']} diverged, {counts['wall_s']:.1f} s on "
              f"{counts['executor']}")
    if counts["runs"] and counts["failed"] == counts["runs"]:
        first = table.loc[table["status"] == "failed", "error"].iloc[0]
        print(f"frictionlab sweep: error: every one of the {counts['runs']} runs failed (the first: {first}); "
              f"table and summary written", file=sys.stderr)
        return EXIT_ALL_FAILED
    return 0
