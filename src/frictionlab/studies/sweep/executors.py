"""Executors: the only part of a sweep that differs between serial, process pool and Dask.

Each has ``run(jobs)``, yielding ``(job index, result rows)`` as batches finish, in any order,
and requeueing the batches of a worker that died. The writer consumes the iterator in the main
thread, so persisting a batch never waits for the others (``as_completed`` everywhere; dask's
console ``progress()`` would block that thread).
"""

import multiprocessing as mp
import uuid
from concurrent.futures import as_completed
from concurrent.futures.process import BrokenProcessPool

from ...errors import ConfigError
from ...workers import process_pool
from .execute import run_batch

# forkserver is Python 3.14's default on POSIX; set it explicitly so 3.11-3.13 behave the same
# (fork would copy the parent's threads and CasADi state).
DEFAULT_START_METHOD = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"


class Serial:
    label = "serial"
    requeued = 0

    def close(self):
        pass

    def __init__(self, *, fn=run_batch):
        self.fn = fn  # the job function: run_batch, or a module-level function over plain jobs

    def run(self, jobs):
        for i, job in enumerate(jobs):
            yield i, self.fn(job)


class Pool:
    """A local process pool; a worker killed mid-batch breaks the pool, which is rebuilt with
    every batch not yet returned (up to ``max_restarts`` times)."""

    def __init__(self, workers: int, *, start_method: str | None = None, max_restarts: int = 3, fn=run_batch,
                 keep: bool = False):
        self.workers, self.max_restarts, self.fn = workers, max_restarts, fn
        self.start_method = start_method or DEFAULT_START_METHOD
        self.label = f"process pool ({workers} workers, {self.start_method})"
        self.restarts = self.requeued = 0
        # keep: one pool serves every run() until close() (a tuner's generations: starting the
        # workers and loading the compiled loop again per generation would cost more than one).
        self.keep, self._ex = keep, None

    def close(self):
        if self._ex is not None:
            self._ex.shutdown(wait=True, cancel_futures=True)
            self._ex = None

    def run(self, jobs):
        pending = dict(enumerate(jobs))
        while pending:
            ex = self._ex or process_pool(self.workers, mp_context=mp.get_context(self.start_method))
            self._ex = ex if self.keep else None
            futures = {ex.submit(self.fn, job): i for i, job in pending.items()}
            try:
                for fut in as_completed(futures):
                    rows = fut.result()  # a worker's own exception (a bug) propagates
                    yield futures[fut], rows
                    del pending[futures[fut]]
            except BrokenProcessPool:
                for fut, i in futures.items():  # keep what finished before the break
                    if i in pending and fut.done() and not fut.cancelled() and fut.exception() is None:
                        yield i, fut.result()
                        del pending[i]
                self._ex = None
                self.restarts += 1
                self.requeued += len(pending)
                if self.restarts > self.max_restarts:
                    raise RuntimeError(f"sweep: pool workers died {self.restarts} times; {len(pending)} batches "
                                       f"not run (rerun the same command to resume, or --workers 1 to find the run "
                                       f"that kills its process)") from None
            finally:
                if ex is not self._ex:
                    ex.shutdown(wait=True, cancel_futures=True)


class Dask:
    """A dask.distributed cluster at ``address``. Tasks carry plain data, explicit unique keys and
    pure=False; the scheduler moves a dead worker's tasks elsewhere, and a batch that still ends
    in KilledWorker is resubmitted under a new key (up to ``max_resubmits`` times)."""

    def __init__(self, address: str, *, max_resubmits: int = 3, fn=run_batch):
        self.address, self.max_resubmits, self.fn = address, max_resubmits, fn
        self.label = f"dask ({address})"
        self.requeued = 0

    def close(self):
        pass

    def run(self, jobs):
        from distributed import Client, as_completed as dask_completed

        token = uuid.uuid4().hex[:12]
        try:
            client = Client(self.address, set_as_default=False, timeout="20s")
        except (OSError, ValueError, TypeError) as exc:
            raise ConfigError(f"--scheduler {self.address!r}: cannot connect to a dask scheduler there ({exc})") from None
        with client:
            tries = [0] * len(jobs)

            def submit(i):
                return client.submit(self.fn, jobs[i], key=f"frictionlab-sweep-{token}-{i}-try{tries[i]}",
                                     pure=False)

            futures = {submit(i): i for i in range(len(jobs))}
            queue = dask_completed(list(futures), loop=client.loop)
            for fut in queue:
                i = futures.pop(fut)
                rows, exc = None, None
                if fut.status == "finished":
                    try:  # the result lives on a worker: it can die before we fetch it
                        rows = fut.result()
                    except Exception as e:  # noqa: BLE001 - sorted below
                        exc = e
                elif fut.status == "error":
                    exc = fut.exception()
                fut.release()
                if rows is not None:
                    yield i, rows
                    continue
                # "lost" / "cancelled" futures carry no exception: the cluster dropped the batch
                if exc is not None and not _worker_lost(exc) or tries[i] >= self.max_resubmits:
                    raise exc if exc is not None else RuntimeError(
                        f"sweep: batch {i} ended {fut.status!r} on the cluster {tries[i] + 1} times")
                tries[i] += 1
                self.requeued += 1
                new = submit(i)
                futures[new] = i
                queue.add(new)


def _worker_lost(exc) -> bool:
    from distributed import KilledWorker
    from distributed.comm.core import CommClosedError

    return isinstance(exc, KilledWorker | CommClosedError | OSError)


def make(workers: int = 1, scheduler: str | None = None, *, start_method: str | None = None, pool: bool | None = None):
    """Dask with a scheduler; else a process pool for workers > 1 (or ``pool=True``); else serial."""
    if scheduler:
        return Dask(scheduler)
    use_pool = workers > 1 if pool is None else pool
    return Pool(workers, start_method=start_method) if use_pool else Serial()
