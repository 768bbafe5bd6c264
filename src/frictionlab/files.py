"""Files written whole or not at all: the one atomic writer of the compile cache, the sweep store,
identify's model and the experiment's logs.

The data go to a temporary file on the destination's filesystem, are flushed to the disk, and
the file is renamed onto the destination, so a reader (or a process killed half-way) sees the old
file or the new one, never a part. ``durable`` also syncs the directory, so that the rename
itself survives a power loss (the sweep store's batches, which a resume trusts).
"""

import contextlib
import os
import shutil
import stat
import tempfile
import time
from pathlib import Path

#: Prefix of the temporary files: ``compiled``'s clean-up removes stale ones by it.
TMP_PREFIX = ".tmp-"


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_file(dest, *, tmp_dir=None, durable: bool = False):
    """A binary file object whose contents replace ``dest`` when the block ends without an error
    (and vanish when it raises). tmp_dir: where the temporary file lives (default: dest's
    folder; it must be on dest's filesystem)."""
    dest = Path(dest)
    folder = Path(tmp_dir) if tmp_dir is not None else (dest.parent if str(dest.parent) else Path("."))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f"{TMP_PREFIX}{dest.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if durable:
        fsync_dir(dest.parent if str(dest.parent) else Path("."))


def atomic_write(dest, data: str | bytes, *, tmp_dir=None, durable: bool = False) -> None:
    """Write ``data`` (text as UTF-8) to ``dest`` atomically (``atomic_file``)."""
    with atomic_file(dest, tmp_dir=tmp_dir, durable=durable) as fh:
        fh.write(data.encode() if isinstance(data, str) else data)


def remove_stale(folder: Path, prefixes: tuple, age_s: float) -> None:
    """Remove the files and folders in ``folder`` whose names start with one of ``prefixes``, that
    this user owns and that are older than ``age_s``: what a killed writer left (a live writer's
    are younger). Errors are ignored: another process may remove the same entry."""
    now = time.time()
    try:
        entries = list(Path(folder).iterdir())
    except OSError:
        return
    for p in entries:
        if not p.name.startswith(prefixes):
            continue
        try:
            st = p.lstat()
            if st.st_uid != os.getuid() or now - st.st_mtime < age_s:
                continue
            if stat.S_ISDIR(st.st_mode):
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink()
        except OSError:
            continue
