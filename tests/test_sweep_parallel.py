"""The sweep on real worker processes: a local pool and a Dask cluster (a real `dask scheduler`
and `dask worker` on 127.0.0.1, random free ports, no dashboard). Same numbers as in-process
runs, per run id, and a worker killed mid-sweep loses nothing."""

import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import threading
import time

import pandas as pd
import pytest
from sweep_support import cli, env, write_spec

from frictionlab.studies.sweep import sweep

METRICS = ["rms_rad", "max_abs_error_rad", "rms_torque_Nm"]


def _metrics(table) -> pd.DataFrame:
    return table.set_index("run_id").sort_index()[["status", *METRICS]]


@pytest.fixture(scope="module")
def serial_reference(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ref")
    spec = write_spec(folder, draws=12, cases=("npd_nl_rej", "pd_lin_rej", "mb_nominal"), t_end=1.0)
    return spec, _metrics(sweep(spec, folder / "out"))


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and two single-threaded worker processes (under a nanny, which restarts a
    killed worker), stopped after the module."""
    folder = tmp_path_factory.mktemp("dask")
    sched_file = folder / "scheduler.json"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
                              env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.is_file():
            assert time.monotonic() < deadline and procs[0].poll() is None, "dask scheduler did not start"
            time.sleep(0.1)
        time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "2",
                                       "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"],
                                      env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        yield address
    finally:
        for p in reversed(procs):  # workers first; SIGINT is dask's clean stop (~2 s)
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _kill_when_stored(out, kill, timeout=120):
    """Call ``kill()`` as soon as the first batch file is in out/runs (from a watcher thread)."""
    def watch():
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if (out / "runs").is_dir() and any((out / "runs").glob("part-*.parquet")):
                kill()
                return
            time.sleep(0.005)
    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


def test_pool_equals_serial(serial_reference, tmp_path):
    spec, ref = serial_reference
    table = sweep(spec, tmp_path / "out", workers=2)
    assert table.attrs["sweep"]["executor"].startswith("process pool (2 workers")
    pd.testing.assert_frame_equal(_metrics(table), ref)  # bit-identical: same code, same inputs


def test_pool_requeues_the_batches_of_a_killed_worker(serial_reference, tmp_path):
    spec, ref = serial_reference
    out, killed = tmp_path / "out", []

    def kill():
        workers = mp.active_children()
        if workers:
            os.kill(workers[0].pid, signal.SIGKILL)
            killed.append(workers[0].pid)

    watcher = _kill_when_stored(out, kill)
    table = sweep(spec, out, workers=2, batch=1)
    watcher.join()
    assert killed, "no pool worker to kill"
    assert table.attrs["sweep"]["requeued"] > 0 and table.attrs["sweep"]["done"] == len(ref)
    pd.testing.assert_frame_equal(_metrics(table), ref)
    assert pd.read_parquet(out / "runs")["run_id"].is_unique


def test_dask_equals_serial(serial_reference, cluster, tmp_path):
    spec, ref = serial_reference
    table = sweep(spec, tmp_path / "out", scheduler=cluster)
    assert table.attrs["sweep"]["executor"] == f"dask ({cluster})"
    pd.testing.assert_frame_equal(_metrics(table), ref)


def test_dask_survives_a_killed_worker(serial_reference, cluster, tmp_path):
    from distributed import Client

    spec, ref = serial_reference
    with Client(cluster, timeout="30s") as client:
        pids = sorted(client.run(os.getpid).values())
    out, killed = tmp_path / "out", []

    def kill():
        os.kill(pids[0], signal.SIGKILL)
        killed.append(pids[0])

    watcher = _kill_when_stored(out, kill)
    table = sweep(spec, out, scheduler=cluster, batch=1)
    watcher.join()
    assert killed
    assert table.attrs["sweep"]["done"] == len(ref)
    pd.testing.assert_frame_equal(_metrics(table), ref)
    assert pd.read_parquet(out / "runs")["run_id"].is_unique


def test_pool_workers_die_with_the_sweep(tmp_path):
    """SIGKILL of the sweep's main process only (not its group): its workers, the forkserver and
    the resource tracker are gone within seconds (they used to stay for good)."""
    import psutil

    spec = write_spec(tmp_path, draws=40, cases=("npd_nl_rej", "pd_nl_rej"), t_end=1.0)
    proc = subprocess.Popen(cli("sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "2", "--json"),
                            env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    main = psutil.Process(proc.pid)
    try:
        deadline = time.monotonic() + 120
        while len(family := main.children(recursive=True)) < 4:  # tracker, forkserver, 2 workers
            assert proc.poll() is None and time.monotonic() < deadline, "the pool did not start"
            time.sleep(0.05)
        assert sum("forkserver" in " ".join(p.cmdline()) for p in family) == 3  # the server and its 2 workers
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()

    def alive():
        out = []
        for p in family:
            try:
                if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                    out.append(p)
            except psutil.NoSuchProcess:
                pass
        return out

    deadline = time.monotonic() + 10
    while alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    left = alive()
    for p in left:  # do not leak them into the rest of the session
        p.kill()
    assert not left, [" ".join(p.cmdline())[:100] for p in left]


def test_dask_raises_a_batchs_own_error_without_resubmitting(cluster):
    """A batch that raises on a worker (a bug, not a lost worker) stops the sweep with that very
    exception at once: resubmitting it would fail the same way, and a generic "ended 'error'"
    would hide the cause."""
    from frictionlab.studies.sweep.execute import run_batch
    from frictionlab.studies.sweep.executors import Dask

    job = {"context": None, "rows": [{"run_id": "x"}]}
    with pytest.raises(Exception) as local:
        run_batch(job)
    ex = Dask(cluster)
    with pytest.raises(type(local.value)) as remote:
        list(ex.run([job]))
    assert str(remote.value) == str(local.value) and ex.requeued == 0


def test_dask_leaves_the_processs_default_client_alone(cluster):
    """The sweep's client is not made the process's default dask client: while the sweep runs
    (its generator suspended at a batch's rows), code of the caller that uses dask's default
    still finds none (or its own)."""
    from distributed import default_client

    from frictionlab.studies.sweep.executors import Dask

    runs = Dask(cluster).run([{"context": None, "rows": []}])
    try:
        assert next(runs) == (0, [])
        with pytest.raises(ValueError, match="No clients found"):
            default_client()
    finally:
        runs.close()


def test_dask_raises_the_error_of_fetching_a_finished_batchs_rows_without_resubmitting(cluster):
    """A batch that finished but whose rows cannot be fetched for a reason other than a lost
    worker (here they fail to unpickle in this process) stops the sweep with that error at once:
    resubmitting would fail the same way and end in a generic "ended 'finished'"."""
    from frictionlab.studies.sweep.executors import Dask

    class Unreadable:  # local: pickled by value; unpickles as int("rows"), a ValueError
        def __reduce__(self):
            return int, ("rows",)

    def batch(job):
        return Unreadable()

    ex = Dask(cluster, fn=batch)
    with pytest.raises(ValueError, match="invalid literal for int"):
        list(ex.run([None]))
    assert ex.requeued == 0
