"""Sweep throughput: runs per second of one case in-process (serial), on a local process pool of
1 and 2 workers and on a local Dask cluster of 2 single-threaded worker processes, all in one
run, with the speed-up and each executor's per-run overhead against a bare call.

    python scripts/bench_sweep.py                  # 1000 runs of the 20 s npd_nl_rej case
    python scripts/bench_sweep.py --runs 50 --t-end 2 --no-dask

Every executor runs the same plan (friction.Fc drawn +-10 % so no two runs are equal) into its
own fresh directory, store and Parquet writes included. "bare" is the mean wall time of the same
runs' loop call in this process, measured on a sample of them first; a pool's or cluster's
per-run cost is its wall time x workers / runs, so the overhead includes worker start-up,
scheduling, pickling and the writer. The machine may be shared: the load average is printed.
"""

import argparse
import os
import re
import tempfile
import time
from pathlib import Path

from frictionlab import scenario
from frictionlab.studies.sweep import load, plan, sweep
from frictionlab.studies.sweep.execute import run_row
from frictionlab.studies.sweep.planning import context

SPEC = """name = "bench"
scenario = "base.toml"
cases = ["{case}"]
[design]
kind = "lhs"
draws = {runs}
seed = 1
[[axes]]
path = "friction.Fc"
relative = [-0.1, 0.1]
"""


def write_spec(folder: Path, *, runs: int, t_end: float, case: str) -> Path:
    text = re.sub(r"(?m)^t_end = 20\.0", f"t_end = {t_end}", scenario.preset_text("paper"))
    (folder / "base.toml").write_text(text)
    path = folder / "spec.toml"
    path.write_text(SPEC.format(case=case, runs=runs))
    return path


def bare(spec, n: int) -> float:
    """Mean seconds per run of the worker's own call (build amortised: the first run is warm-up)."""
    rows, ctx = plan(spec)[: n + 1], context(spec)
    run_row(ctx, rows[0])
    t0 = time.perf_counter()
    for r in rows[1:]:
        assert run_row(ctx, r)["status"] == "ok"
    return (time.perf_counter() - t0) / max(1, len(rows) - 1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--t-end", type=float, default=20.0, help="horizon of each run [s]")
    ap.add_argument("--case", default="npd_nl_rej")
    ap.add_argument("--bare-runs", type=int, default=20, help="runs timed in-process for the bare cost")
    ap.add_argument("--no-dask", action="store_true", help="skip the local Dask cluster")
    ap.add_argument("--serial", action="store_true", help="also time the in-process (serial) executor")
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        spec = load(write_spec(tmp, runs=args.runs, t_end=args.t_end, case=args.case))
        load_before = os.getloadavg()
        per_run = bare(spec, min(args.bare_runs, args.runs - 1))
        rows = []

        def timed(label, n_workers, **kw):
            t0 = time.perf_counter()
            table = sweep(spec, tmp / label.replace(" ", "_"), progress=False, **kw)
            wall = time.perf_counter() - t0
            assert table.attrs["sweep"]["done"] == args.runs and (table["status"] == "ok").all()
            rows.append({"executor": label, "workers": n_workers, "wall_s": wall, "runs_per_s": args.runs / wall,
                         "per_run_s": wall * n_workers / args.runs})
            return table

        if args.serial:
            timed("serial", 1)
        for w in (1, 2):
            timed(f"pool {w}", w, workers=w, pool=True)
        if not args.no_dask:
            from distributed import LocalCluster

            with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                              host="127.0.0.1") as cluster:
                timed("dask 2", 2, scheduler=cluster.scheduler_address)
        load_after = os.getloadavg()

    print(f"{args.runs} runs of {args.case}, {args.t_end:g} s horizon; bare call {per_run * 1e3:.1f} ms/run "
          f"(mean of {min(args.bare_runs, args.runs - 1)} in this process); load average "
          f"{load_before[0]:.1f} before, {load_after[0]:.1f} after, {os.cpu_count()} CPUs")
    print(f"{'executor':<10}{'workers':>8}{'wall_s':>10}{'runs/s':>10}{'s/run x workers':>17}{'overhead vs bare':>18}")
    for r in rows:
        print(f"{r['executor']:<10}{r['workers']:>8}{r['wall_s']:>10.2f}{r['runs_per_s']:>10.2f}"
              f"{r['per_run_s']:>17.4f}{(r['per_run_s'] / per_run - 1):>18.1%}")
    by = {r["executor"]: r for r in rows}
    print(f"speed-up pool 1 -> 2 workers: {by['pool 1']['wall_s'] / by['pool 2']['wall_s']:.2f}x")
    if "dask 2" in by:
        print(f"dask vs pool (2 workers): wall {by['dask 2']['wall_s'] / by['pool 2']['wall_s'] - 1:+.1%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
