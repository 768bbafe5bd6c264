"""Every pool frictionlab starts (``workers.process_pool``: the sweep's, tuning's, the OCP
starts', the report's) ends with the process that started it: a real SIGKILL of that process
alone, with the default fork context and with forkserver."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from sweep_support import env

SCRIPT = textwrap.dedent("""
    import multiprocessing as mp, sys, time
    from frictionlab.workers import process_pool

    def pid_then_sleep(_):
        import os
        time.sleep(60)

    def worker_pid(_):
        import os
        return os.getpid()

    if __name__ == "__main__":
        ctx = None if sys.argv[1] == "default" else mp.get_context(sys.argv[1])
        pool = process_pool(2, mp_context=ctx)
        pids = set(pool.map(worker_pid, range(8)))
        print(" ".join(map(str, sorted(pids))), flush=True)
        pool.submit(pid_then_sleep, 0)
        time.sleep(60)
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie has exited: only its parent's wait is missing
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):   # reaped between the kill(0) and the read (ESRCH)
        return False


@pytest.mark.parametrize("method", ["default", "forkserver"])
def test_pool_workers_exit_when_their_parent_is_killed(tmp_path, method):
    script = tmp_path / "pool.py"
    script.write_text(SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script), method], stdout=subprocess.PIPE, text=True, env=env())
    try:
        pids = [int(p) for p in proc.stdout.readline().split()]
        assert pids and all(_alive(p) for p in pids)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10  # a generous bound on "within a few seconds"
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in pids), f"workers {pids} outlived their parent"
    finally:
        proc.kill()
