"""The sweep as one function: spec -> plan -> execute -> store; the table comes back."""

import math
import sys
import time
from pathlib import Path

from ...errors import ConfigError
from ...extras import require
from . import executors
from .planning import context, plan
from .spec import SweepSpec, load
from .store import Store, schema
from .table import read


def batch_size(n_runs: int, n_workers: int, target: int = 20) -> int:
    """~20 runs per batch (a dask task costs ~1-5 ms, a pool task ~0.25 ms), fewer when the
    sweep is small so that every worker gets several batches."""
    return max(1, min(target, math.ceil(n_runs / (4 * max(1, n_workers)))))


def sweep(spec: SweepSpec | str | Path, out: str | Path, *, workers: int = 1, scheduler: str | None = None,
          draws: int | None = None, seed: int | None = None, cases=None, progress: bool | None = None,
          start_method: str | None = None, batch: int | None = None, pool: bool | None = None):
    """Run a sweep into ``out`` (resuming what is there) and return its table.

    Parameters
    ----------
    spec : a SweepSpec, a preset name or the path of a sweep .toml.
    out : output directory (``out/runs`` is the Parquet dataset).
    workers : 1 runs in this process; N > 1 a local process pool of N workers.
    scheduler : address of a dask.distributed scheduler (then ``workers`` must stay 1).
    draws, seed, cases : override the spec's (as ``--draws``, ``--seed``, ``--cases``).
    progress : show a progress bar (default: when stdout is a terminal).
    start_method : multiprocessing start method of the pool (default forkserver on POSIX).
    batch : runs per task (default ~20, see ``batch_size``).
    pool : force (True) or avoid (False) a process pool; default: a pool when workers > 1.

    Returns
    -------
    SweepTable (a pandas DataFrame): one row per planned run; ``table.attrs["sweep"]`` holds
    runs, done, skipped, failed, diverged, wall_s, out, executor, requeued.
    """
    t0 = time.perf_counter()
    if not isinstance(spec, SweepSpec):
        spec = load(spec, draws=draws, seed=seed, cases=cases)
    elif draws is not None or seed is not None or cases is not None:
        raise ConfigError("sweep: draws, seed and cases override a spec loaded by name or path; "
                          "pass them to spec.load instead")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"--workers = {workers!r} is invalid: must be an integer >= 1")
    if scheduler and workers != 1:
        raise ConfigError("--workers applies to the local process pool; a Dask cluster (--scheduler) brings its own")
    if scheduler:
        require("dask", "--scheduler (a Dask cluster)")
    if spec.design == "saltelli" or spec.summary["kind"] == "sensitivity":
        require("sobol", f"sweep {spec.name!r} (design.kind = {spec.design!r}, summary {spec.summary['kind']!r})")
    full = plan(spec, spec.available)
    axis_paths = [a.path for a in spec.axes]
    ctx = context(spec)
    with Store(out, spec.to_dict()) as store:
        store.write_plan(full, schema(axis_paths, full))
        chosen = set(spec.cases)
        planned = [r for r in full if r["case"] in chosen]
        todo = [r for r in planned if not store.is_done(r["run_id"])]
        executor = executors.make(workers, scheduler, start_method=start_method, pool=pool)
        size = batch or batch_size(len(todo), workers if not scheduler else 2)
        jobs = [{"context": ctx, "rows": todo[i:i + size]} for i in range(0, len(todo), size)]
        show = sys.stdout.isatty() if progress is None else progress
        done = failed_now = 0
        from tqdm import tqdm

        with tqdm(total=len(todo), unit="run", disable=not show or not todo, file=sys.stderr,
                  desc=f"sweep {spec.name}") as bar:
            for _, rows in (executor.run(jobs) if jobs else ()):
                written = store.write(rows)
                done += len(written)
                failed_now += sum(r["status"] == "failed" for r in written)
                bar.update(len(written))
                bar.set_postfix(done=done, failed=failed_now, refresh=False)
    table = read(out, cases=spec.cases)
    table.attrs["sweep"] = {"runs": len(planned), "done": done, "skipped": len(planned) - len(todo),
                            "failed": int((table["status"] == "failed").sum()) if len(table) else 0,
                            "diverged": int((table["status"] == "diverged").sum()) if len(table) else 0,
                            "wall_s": time.perf_counter() - t0, "out": str(out), "executor": executor.label,
                            "requeued": executor.requeued}
    return table
