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
- ``quarantine/``: batches found damaged or foreign, moved aside (their runs are run again).

Opening a DIR cleans what a killed writer left (``.tmp/*``) and checks every batch in ``runs/``
(``check_batch``: Parquet footer and page checksums, the row count of its manifest entry, run ids
of the plan, none stored twice); the run ids of the sound batches are done and are not run again.
"""

import contextlib
import fcntl
import json
import os
import platform
import time
import uuid
import warnings
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ...errors import ConfigError, DataWarning
from ...files import atomic_file, atomic_write, fsync_dir
from .execute import METRICS

# Format 2 adds "batches" {file name: row count}, written before the batch; a format-1 manifest
# (no batches) stays readable and gets the entries of its sound batches on the next sweep.
FORMAT = 2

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


@contextlib.contextmanager
def _naming(path: Path):
    """An OSError without a filename (a write on a full disk, pyarrow's) gets ``path``."""
    try:
        yield
    except OSError as exc:
        if exc.filename is not None:
            raise
        raise OSError(exc.errno, exc.strerror or str(exc) or type(exc).__name__, str(path)) from exc


def atomic_write_table(table: pa.Table, dest: Path, tmp_dir: Path) -> None:
    """Write ``table`` to ``dest`` so that ``dest`` is either absent or complete."""
    with _naming(dest), atomic_file(dest, tmp_dir=tmp_dir, durable=True) as fh:
        pq.write_table(table, fh, write_page_checksum=True)  # CRCs: damaged pages fail to read


def atomic_write_text(text: str, dest: Path, tmp_dir: Path) -> None:
    with _naming(dest):
        atomic_write(dest, text, tmp_dir=tmp_dir, durable=True)


def read_manifest(out: Path) -> dict:
    path = Path(out) / "manifest.json"
    if not path.is_file():
        raise ConfigError(f"--out {str(out)!r} holds no sweep (no manifest.json)")
    try:
        manifest = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{str(path)!r} is damaged ({exc}): delete the directory to start over") from None
    if not isinstance(manifest, dict):
        raise ConfigError(f"{str(path)!r} is damaged (not a JSON object): delete the directory to start over")
    return manifest


def check_batch(path: Path, *, rows: int | None = None, plan_ids=None, schema: pa.Schema | None = None):
    """Read one batch and check it: ``(table, "")`` when sound, ``(None, why)`` when it is damaged
    (unreadable footer or pages, invalid values, a row count other than ``rows``) or foreign
    (another schema, run ids outside ``plan_ids``, a run id twice)."""
    try:
        table = pq.read_table(path, page_checksum_verification=True)
        table.validate(full=True)  # e.g. strings that are not UTF-8 after a byte was overwritten
    except (pa.ArrowException, OSError, ValueError) as exc:
        return None, f"unreadable ({' '.join(str(exc).split())})"
    if rows is not None and table.num_rows != rows:
        return None, f"{table.num_rows} rows, its manifest entry says {rows}"
    if schema is not None:
        if table.schema.names != schema.names:
            return None, "its columns are not this sweep's"
        try:
            table = table.cast(schema)
        except (pa.ArrowException, ValueError):
            return None, "its column types are not this sweep's"
    if "run_id" not in table.schema.names:
        return None, "no run_id column"
    ids = table.column("run_id").to_pylist()
    if None in ids or len(set(ids)) != len(ids):
        return None, "a run_id appears twice (or is missing)"
    if plan_ids is not None:
        foreign = [i for i in ids if i not in plan_ids]
        if foreign:
            return None, f"{len(foreign)} run_id(s) not in this sweep's plan (e.g. {foreign[0]!r})"
    return table, ""


def scan(runs: Path, *, entries: dict | None = None, plan_ids=None, schema: pa.Schema | None = None):
    """Check every batch of ``runs`` (sorted by name, i.e. by write time): ``(sound, bad)``, sound a
    list of (path, table), bad of (path, why). ``entries`` (file name -> rows) is the manifest's;
    a batch it does not list is foreign. A run stored in an earlier batch makes a later one bad."""
    sound, bad, seen = [], [], set()
    for path in sorted(runs.glob("part-*.parquet")):
        if entries is not None and path.name not in entries:
            bad.append((path, "not listed in manifest.json"))
            continue
        table, why = check_batch(path, rows=None if entries is None else entries[path.name], plan_ids=plan_ids,
                                 schema=schema if schema is not None else (sound[0][1].schema if sound else None))
        if table is not None:
            ids = set(table.column("run_id").to_pylist())
            if ids & seen:
                table, why = None, f"{len(ids & seen)} run(s) already stored in an earlier batch"
            else:
                seen |= ids
        if table is None:
            bad.append((path, why))
        else:
            sound.append((path, table))
    return sound, bad


def plan_ids(out: Path) -> set | None:
    """The run ids of ``out/plan.parquet``, or None when it is missing or unreadable."""
    try:
        return set(pq.read_table(Path(out) / "plan.parquet", columns=["run_id"]).column("run_id").to_pylist())
    except (pa.ArrowException, OSError, ValueError, KeyError):
        return None


class Store:
    """The one writer of an output directory (hold it with ``with Store(out, spec_dict):``)."""

    def __init__(self, out: Path, spec: dict):
        self.out, self.spec = Path(out), spec
        self.runs, self.tmp = self.out / "runs", self.out / ".tmp"
        self._lock = None
        self.schema = None
        self._done: set[str] = set()
        self._manifest: dict = {}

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
        return self

    def __exit__(self, *exc):
        self._lock.close()  # releases the flock
        return False

    def _check_manifest(self) -> None:
        path = self.out / "manifest.json"
        if path.is_file():
            old = read_manifest(self.out)
            if old.get("spec_hash") != self.spec["hash"]:
                differ = sorted(k for k in ("scenario_text", "design", "draws", "seed", "axes", "model_based", "define",
                                            "pin_nominal", "on_invariant")
                                if old.get("spec", {}).get(k) != self.spec.get(k))
                raise ConfigError(
                    f"--out {str(self.out)!r} holds a sweep of another spec (hash {old.get('spec_hash', '?')[:12]}, "
                    f"this spec {self.spec['hash'][:12]}; they differ in {differ or 'their format'}): "
                    f"use another --out directory, or delete this one to start over")
            self._manifest = old
            return
        others = [p.name for p in self.out.iterdir() if p.name not in (".lock", ".tmp")]
        if others:
            raise ConfigError(f"--out {str(self.out)!r} is not empty and holds no sweep manifest "
                              f"({others[:3]}): give a new or empty directory")
        self.tmp.mkdir(exist_ok=True)
        self._manifest = {"format": FORMAT, "spec_hash": self.spec["hash"], "spec": self.spec, "versions": _versions(),
                          "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "batches": {}}
        self._save_manifest()

    def _save_manifest(self) -> None:
        atomic_write_text(json.dumps(self._manifest, indent=1, sort_keys=True), self.out / "manifest.json", self.tmp)

    def write_plan(self, rows: list[dict], schema: pa.Schema) -> None:
        """The plan, before anything runs (identical for the same spec hash); then check the stored
        batches against it (``check``)."""
        self.schema = schema
        plan_schema = pa.schema([f for f in schema if f.name in rows[0]]) if rows else schema
        ids = {r["run_id"] for r in rows}
        path = self.out / "plan.parquet"
        if plan_ids(self.out) != ids:
            if path.is_file():
                _warn(f"{str(path)!r} is damaged or not this spec's plan: written again")
            atomic_write_table(pa.Table.from_pylist(rows, schema=plan_schema), path, self.tmp)
        self.check(ids)

    def check(self, ids: set) -> None:
        """Check every stored batch (``scan``); move the bad ones to ``quarantine/`` with a
        warning, so that their runs are run again; bring the manifest's entries up to date."""
        entries = self._manifest.get("batches")
        sound, bad = scan(self.runs, entries=entries, plan_ids=ids, schema=self.schema)
        if bad:
            quarantine = self.out / "quarantine"
            quarantine.mkdir(exist_ok=True)
            for path, why in bad:
                dest = quarantine / path.name
                if dest.exists():
                    dest = quarantine / f"{path.stem}-{uuid.uuid4().hex[:8]}{path.suffix}"
                os.replace(path, dest)
                _warn(f"batch {path.name} is damaged or foreign ({why}): moved to {str(dest)!r}; its runs run again")
            fsync_dir(self.runs)
        now = {p.name: t.num_rows for p, t in sound}
        if now != entries:  # quarantined, never finished (killed before the rename) or format 1
            self._manifest.update(format=FORMAT, batches=now)
            self._save_manifest()
        self._done = {i for _, t in sound for i in t.column("run_id").to_pylist()}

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
        self._manifest["batches"][name] = table.num_rows  # the entry first: a listed file missing is a kill
        self._save_manifest()
        atomic_write_table(table, self.runs / name, self.tmp)
        self._done.update(r["run_id"] for r in new)
        return new


def _warn(message: str) -> None:
    warnings.warn(message, DataWarning, stacklevel=3)
