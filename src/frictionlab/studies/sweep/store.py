"""Stage 4, store: one writer, atomic Parquet batches, a manifest.

Layout of an output directory DIR:

- ``manifest.json``: the spec (plain data), its hash, the versions of frictionlab, Python and
  the numeric libraries. The same DIR with a spec of another hash is refused.
- ``plan.parquet``: every planned run, written before anything runs.
- ``runs/part-*.parquet``: the results, one file per finished batch. Each file is written under
  a temporary name in ``DIR/.tmp``, fsync'ed and renamed into ``runs/`` (then the directory is
  fsync'ed), so ``pandas.read_parquet(DIR / "runs")`` reads a complete table at any moment,
  also right after a SIGKILL. All files share one explicit schema.
- ``trajectories/<run_id>.parquet``: time series of the runs the spec asks to keep.
- ``.lock``: an flock held by the one writer; a second sweep on the same DIR is refused.

Opening a DIR cleans what a killed writer left (``.tmp/*``); the run ids found in ``runs/``
are done and are not run again.
"""

import fcntl
import json
import os
import platform
import time
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ...errors import ConfigError
from .execute import METRICS

FIXED_FRONT = (("run_id", pa.string()), ("sample_id", pa.int64()), ("case", pa.string()), ("status", pa.string()),
               ("error", pa.string()))
FIXED_BACK = (("seed", pa.int64()), ("adjusted", pa.string()), ("overrides", pa.string()))


def _versions() -> dict:
    import casadi
    import numpy
    import pandas
    import scipy

    from ... import __version__

    return {"frictionlab": __version__, "python": platform.python_version(), "casadi": casadi.__version__,
            "numpy": numpy.__version__, "scipy": scipy.__version__, "pyarrow": pa.__version__,
            "pandas": pandas.__version__}


def _type_of(values) -> pa.DataType:
    if all(isinstance(v, bool) for v in values):
        return pa.bool_()
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return pa.int64()
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return pa.float64()
    return pa.string()


def schema(axis_paths, plan_rows) -> pa.Schema:
    """The runs table's schema: ids, status, every axis under its dotted name, seed, metrics."""
    axes = [(p, _type_of([r[p] for r in plan_rows])) for p in axis_paths]
    return pa.schema([*FIXED_FRONT, *axes, *FIXED_BACK, *[(m, pa.float64()) for m in METRICS]])


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_table(table: pa.Table, dest: Path, tmp_dir: Path) -> None:
    """Write ``table`` to ``dest`` so that ``dest`` is either absent or complete."""
    tmp = tmp_dir / f"{uuid.uuid4().hex}.parquet"
    with open(tmp, "wb") as fh:
        pq.write_table(table, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, dest)
    _fsync_dir(dest.parent)


def atomic_write_text(text: str, dest: Path, tmp_dir: Path) -> None:
    tmp = tmp_dir / f"{uuid.uuid4().hex}.txt"
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, dest)
    _fsync_dir(dest.parent)


def read_manifest(out: Path) -> dict:
    path = Path(out) / "manifest.json"
    if not path.is_file():
        raise ConfigError(f"--out {str(out)!r} holds no sweep (no manifest.json)")
    return json.loads(path.read_text())


class Store:
    """The one writer of an output directory (hold it with ``with Store(out, spec_dict):``)."""

    def __init__(self, out: Path, spec: dict):
        self.out, self.spec = Path(out), spec
        self.runs, self.tmp = self.out / "runs", self.out / ".tmp"
        self._lock = None
        self.schema = None
        self._done: set[str] = set()

    def __enter__(self):
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.out / ".lock", "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise ConfigError(f"--out {str(self.out)!r} is in use by another running sweep (one writer per "
                              f"directory)") from None
        self._check_manifest()
        self.tmp.mkdir(exist_ok=True)
        for leftover in self.tmp.iterdir():  # a killed writer's half-written batch
            leftover.unlink()
        self.runs.mkdir(exist_ok=True)
        (self.out / "trajectories").mkdir(exist_ok=True)
        self._done = set(self.done_ids())
        return self

    def __exit__(self, *exc):
        self._lock.close()  # releases the flock
        return False

    def _check_manifest(self) -> None:
        path = self.out / "manifest.json"
        if path.is_file():
            old = json.loads(path.read_text())
            if old.get("spec_hash") != self.spec["hash"]:
                differ = sorted(k for k in ("scenario_text", "design", "draws", "seed", "axes", "model_based",
                                            "pin_nominal", "on_invariant") if old.get("spec", {}).get(k) != self.spec[k])
                raise ConfigError(
                    f"--out {str(self.out)!r} holds a sweep of another spec (hash {old.get('spec_hash', '?')[:12]}, "
                    f"this spec {self.spec['hash'][:12]}; they differ in {differ or 'their format'}): "
                    f"use another --out directory, or delete this one to start over")
            return
        others = [p.name for p in self.out.iterdir() if p.name not in (".lock", ".tmp")]
        if others:
            raise ConfigError(f"--out {str(self.out)!r} is not empty and holds no sweep manifest "
                              f"({others[:3]}): give a new or empty directory")
        self.tmp.mkdir(exist_ok=True)
        manifest = {"format": 1, "spec_hash": self.spec["hash"], "spec": self.spec, "versions": _versions(),
                    "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        atomic_write_text(json.dumps(manifest, indent=1, sort_keys=True), path, self.tmp)

    def done_ids(self) -> list[str]:
        if not any(self.runs.glob("part-*.parquet")):
            return []
        return pq.read_table(self.runs, columns=["run_id"]).column("run_id").to_pylist()

    def write_plan(self, rows: list[dict], schema: pa.Schema) -> None:
        """The plan, before anything runs (identical for the same spec hash)."""
        self.schema = schema
        plan_schema = pa.schema([f for f in schema if f.name in rows[0]]) if rows else schema
        if not (self.out / "plan.parquet").is_file():
            atomic_write_table(pa.Table.from_pylist(rows, schema=plan_schema), self.out / "plan.parquet", self.tmp)

    def is_done(self, run_id: str) -> bool:
        return run_id in self._done

    def write(self, rows: list[dict]) -> list[dict]:
        """Persist a finished batch atomically; returns the rows written (a requeued batch that
        finished twice is written once)."""
        new = [r for r in rows if r["run_id"] not in self._done]
        if not new:
            return []
        for r in new:
            traj = r.pop("_trajectory", None)
            if traj is not None:
                atomic_write_table(pa.table(traj), self.out / "trajectories" / f"{r['run_id']}.parquet", self.tmp)
        table = pa.Table.from_pylist(new, schema=self.schema)
        name = f"part-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}.parquet"
        atomic_write_table(table, self.runs / name, self.tmp)
        self._done.update(r["run_id"] for r in new)
        return new
