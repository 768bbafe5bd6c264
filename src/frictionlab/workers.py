"""Process pools whose workers end with the process that started them.

A SIGKILL of a command alone (not its process group) would otherwise leave its pool workers
blocked on their task queue for ever (every worker holds that pipe's write end too), and with them
a forkserver (each worker holds its liveness pipe) and the resource tracker (which waits for
both). Every pool frictionlab starts comes from ``process_pool``.
"""

import os
import select
import threading
import time
from concurrent.futures import ProcessPoolExecutor


def exit_with(pid: int, *, poll_s: float = 0.5) -> None:
    """Pool initializer: end this worker as soon as process ``pid`` is gone.

    A parent-death signal does not reach forkserver workers, whose parent is the forkserver; so a
    daemon thread waits on a pidfd of ``pid`` (polls where there is none) and exits the process.
    It needs the GIL to do so: a worker inside one long CasADi call goes when that call returns."""
    def watch():
        try:
            fd = os.pidfd_open(pid)
        except AttributeError:  # no pidfd (not Linux >= 5.3): poll
            fd = None
        except OSError:  # already gone
            os._exit(1)
        if fd is not None:
            select.select([fd], [], [])  # readable once pid has exited
        else:
            while _exists(pid):
                time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="frictionlab-exit-with-parent", daemon=True).start()


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _init(pid: int, initializer, initargs) -> None:
    exit_with(pid)
    if initializer is not None:
        initializer(*initargs)


def process_pool(workers: int, *, mp_context=None, initializer=None, initargs=()) -> ProcessPoolExecutor:
    """A ProcessPoolExecutor whose workers exit when this process is gone (``exit_with``), then run
    ``initializer(*initargs)`` as ProcessPoolExecutor would."""
    return ProcessPoolExecutor(workers, mp_context=mp_context, initializer=_init,
                               initargs=(os.getpid(), initializer, tuple(initargs)))
