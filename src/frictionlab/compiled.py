"""CasADi functions compiled to machine code once, cached on disk, loaded with ``ca.external``.

    from frictionlab.compiled import compiled, cache_dir
    fc = compiled(f)                              # f and its Jacobian as C, compiled, loaded
    fc = compiled(f, derivatives=("jacobian", "forward", "reverse"))

``compiled(f)`` generates C for ``f`` with CasADi's code generator, together with the derivative
functions asked for under the names ``ca.external`` looks up (``jac_<name>``, ``fwd1_<name>``,
``adj1_<name>``), compiles it with the system C compiler into a shared library and returns
``ca.external(name, library)``: a Function with f's signature that CasADi evaluates as compiled
code, and that an integrator built on it (``ca.integrator(..., fc, ...)``) calls for its
right-hand side and Newton Jacobian. The first call in any process pays the compile (~0.2-1 s);
later calls in the same process are a dictionary look-up, in a new process a checksum and a
``dlopen``.

The Jacobian is generated block by block (``ca.jacobian(output_i, input_j)`` of f's own
expressions), which is what CasADi's integrators compute for the virtual machine: an integrator
on the compiled function then takes the same steps and returns the same numbers, bit for bit
(tests/test_compiled.py). Floating-point contraction is off (``-ffp-contract=off``) for the same
reason.

Cache. Directory: ``$FRICTIONLAB_CACHE_DIR``, else ``$XDG_CACHE_HOME/frictionlab``, else
``~/.cache/frictionlab``; created 0700 (a shared library is code: nobody else may write what we
load). The mode of a directory that exists is never changed: one that is group- or
world-writable, owned by another user, a symlink or not a directory is not used (one warning,
then the virtual machine, as without a compiler); point the variable at a path of its own. A
``.build-*`` folder or ``.tmp-*`` file older than ``STALE_S`` (left by a compile that was killed)
is removed by the next build. Entry key: SHA-256 of f's serialised form, the derivatives, the
CasADi version, the compiler (path and ``--version``) and the flags. Each entry is ``<key>.so``
and a sidecar ``<key>.json`` holding the key and the library's SHA-256, written after the
library; both are written to a temporary file and renamed into place, under a per-key lock
(``fcntl.flock``), so concurrent processes never see half a file. An entry is loaded only if its sidecar names this key
and the library's checksum matches; a corrupt, truncated or foreign entry is rebuilt.

No C compiler (``$CC`` or ``cc`` not found, or the compile fails): ``compiled`` returns f itself
(CasADi's virtual machine: same results, slower) after one warning line per process, never an
error. ``FRICTIONLAB_COMPILE=0`` asks for that path explicitly, without a warning.

``COUNTS`` tallies what happened (``memory``, ``disk``, ``built``, ``fallback``) for tests and
benchmarks.
"""

import fcntl
import hashlib
import json
import logging
import os
import shlex
import shutil
import stat
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

from .files import TMP_PREFIX, atomic_write, remove_stale

__all__ = ["compiled", "cache_dir", "compiler", "FLAGS", "COUNTS"]

#: Compiler flags: optimised, position independent, and no contraction of a*b+c into an FMA, so
#: the compiled code rounds exactly as CasADi's virtual machine does.
FLAGS = ("-O3", "-fPIC", "-shared", "-ffp-contract=off")
DERIVATIVES = ("jacobian", "forward", "reverse")
COUNTS = {"memory": 0, "disk": 0, "built": 0, "fallback": 0}

_log = logging.getLogger("frictionlab")
_loaded: dict[str, ca.Function] = {}
_warned = False
_compiler_ids: dict[str, str | None] = {}


def cache_dir() -> Path:
    """The cache directory (``$FRICTIONLAB_CACHE_DIR``, ``$XDG_CACHE_HOME/frictionlab`` or
    ``~/.cache/frictionlab``), created 0700 if absent.

    Raises PermissionError, naming the path and why, if it is a symlink, not a directory, owned by
    another user or group/world-writable; its mode is left as it is (it may be shared, e.g. /tmp).
    """
    env = os.environ.get("FRICTIONLAB_CACHE_DIR")
    if env:
        d = Path(env).expanduser()
    else:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        d = Path(base).expanduser() / "frictionlab"
    try:
        d.parent.mkdir(parents=True, exist_ok=True)
        d.mkdir(mode=0o700)
        d.chmod(0o700)          # ours: the umask may have taken bits off, never added any
    except FileExistsError:
        pass
    st = d.lstat()
    if stat.S_ISLNK(st.st_mode):
        raise PermissionError(f"frictionlab cache {str(d)!r} is a symlink (to {os.readlink(d)!r}); "
                              f"give the directory itself")
    if not stat.S_ISDIR(st.st_mode):
        raise PermissionError(f"frictionlab cache {str(d)!r} is not a directory")
    if st.st_uid != os.getuid():
        raise PermissionError(f"frictionlab cache {str(d)!r} belongs to another user (uid {st.st_uid})")
    if st.st_mode & 0o022:
        raise PermissionError(f"frictionlab cache {str(d)!r} is group- or world-writable (mode "
                              f"{stat.S_IMODE(st.st_mode):04o}); frictionlab loads code from its cache and "
                              f"leaves the mode of a directory it did not create alone: give a private "
                              f"directory or a new path")
    return d


#: Age [s] after which a ``.build-*`` folder or ``.tmp-*`` file is a dead build's: a build is
#: bounded by the compiler's 600 s timeout plus the code generation, so an hour is never a live one.
STALE_S = 3600.0


def _remove_stale(d: Path) -> None:
    """Remove what killed builds left in ``d``: ``.build-*`` folders and ``.tmp-*`` files of ours
    older than STALE_S (a live build's are younger; removal races with nothing that is still running)."""
    remove_stale(d, (".build-", TMP_PREFIX), STALE_S)


def compiler() -> list[str] | None:
    """The C compiler command (``$CC``, split like a shell would, else ``cc``), or None if it is
    not found."""
    cmd = shlex.split(os.environ.get("CC", "") or "cc")
    if not cmd or shutil.which(cmd[0]) is None:
        return None
    return [shutil.which(cmd[0]), *cmd[1:]]


def _compiler_id(cmd: list[str]) -> str | None:
    """Path and first ``--version`` line of the compiler: part of the cache key."""
    k = " ".join(cmd)
    if k not in _compiler_ids:
        try:
            out = subprocess.run([*cmd, "--version"], capture_output=True, text=True, timeout=60)
            _compiler_ids[k] = f"{k} :: {out.stdout.splitlines()[0] if out.stdout else ''}" if out.returncode == 0 else None
        except (OSError, subprocess.SubprocessError):
            _compiler_ids[k] = None
    return _compiler_ids[k]


def _jacobian(f: ca.Function) -> ca.Function:
    """``jac_<name>`` in the layout ``ca.external`` expects (f.jacobian()'s signature), each block
    ``ca.jacobian(out_i, in_j)`` of f's SX expressions, as CasADi's integrators form it."""
    ref = f.jacobian()
    if not f.is_a("SXFunction"):
        return ref
    ins = [f.sx_in(i) for i in range(f.n_in())]
    outs = f.call(ins)
    nominal = [ca.SX.sym(ref.name_in(f.n_in() + i), ref.sparsity_in(f.n_in() + i)) for i in range(f.n_out())]
    blocks = [ca.jacobian(outs[i], ins[j]) for i in range(f.n_out()) for j in range(f.n_in())]
    return ca.Function(ref.name(), ins + nominal, blocks, ref.name_in(), ref.name_out())


def _functions(f: ca.Function, derivatives) -> list[ca.Function]:
    fs = [f]
    for d in derivatives:
        if d == "jacobian":
            fs.append(_jacobian(f))
        elif d == "forward":
            fs.append(f.forward(1))
        elif d == "reverse":
            fs.append(f.reverse(1))
    return fs


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _valid(so: Path, side: Path, key: str) -> bool:
    """The entry exists, is ours, its sidecar names this key and the library matches its checksum."""
    try:
        meta = json.loads(side.read_text())
        st = so.lstat()
        return (stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid() and meta.get("key") == key
                and meta.get("sha256") == _sha256(so))
    except (OSError, ValueError, AttributeError):
        return False


def _build(fs: list[ca.Function], cmd: list[str], d: Path, so: Path, side: Path, key: str) -> None:
    """Generate, compile (in a private temporary folder) and install library then sidecar."""
    with tempfile.TemporaryDirectory(dir=d, prefix=".build-") as tmp:
        src = f"{fs[0].name()}.c"
        cg = ca.CodeGenerator(src, {"with_header": False})
        for g in fs:
            cg.add(g)
        cg.generate(tmp + os.sep)
        out = Path(tmp) / "lib.so"
        proc = subprocess.run([*cmd, *FLAGS, str(Path(tmp) / src), "-o", str(out), "-lm"],
                              capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            raise OSError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()[-500:]}")
        atomic_write(so, out.read_bytes())
    atomic_write(side, json.dumps({"key": key, "sha256": _sha256(so), "name": fs[0].name()}).encode())


def _fallback(f: ca.Function, reason: str) -> ca.Function:
    global _warned
    COUNTS["fallback"] += 1
    if not _warned:
        _warned = True
        _log.warning(f"frictionlab: {reason}; using CasADi's virtual machine (same results, slower)")
    return f


#: Revision of the code generation below (bump it when _functions / _jacobian change what they emit).
GENERATOR_REV = "1"


def compiled(f: ca.Function, *, derivatives: tuple[str, ...] = ("jacobian",)) -> ca.Function:
    """``f`` as compiled code: generated, compiled once, cached on disk, loaded with ``ca.external``.

    Parameters
    ----------
    f : casadi.Function
        Any code-generatable function (SX is best: its Jacobian is generated block by block, as
        CasADi's integrators form it, so results match the virtual machine bit for bit).
    derivatives : tuple of {"jacobian", "forward", "reverse"}
        Derivative functions compiled alongside: the Jacobian (what CVODES' Newton iteration and
        ``ca.jacobian`` of the external use), one forward and one reverse direction (what
        forward or adjoint sensitivities use). Other derivatives of the result are not available.

    Returns
    -------
    casadi.Function
        The external function, with f's name, inputs and outputs; or ``f`` itself when no C
        compiler is available (one warning line per process) or ``FRICTIONLAB_COMPILE=0``.
    """
    bad = [d for d in derivatives if d not in DERIVATIVES]
    if bad:
        raise ValueError(f"compiled: derivatives {bad} are invalid: allowed {list(DERIVATIVES)}")
    derivatives = tuple(d for d in DERIVATIVES if d in derivatives)
    if os.environ.get("FRICTIONLAB_COMPILE", "1") == "0":
        COUNTS["fallback"] += 1
        return f
    cmd = compiler()
    ident = _compiler_id(cmd) if cmd is not None else None
    if ident is None:
        return _fallback(f, f"no working C compiler (CC={os.environ.get('CC', 'cc')!r})")
    h = hashlib.sha256()
    # GENERATOR_REV: how this module generates the derivative blocks; a change to that code
    # must not load an entry written by the old one.
    for part in (f.serialize(), repr(derivatives), GENERATOR_REV, ca.__version__, ident, " ".join(FLAGS)):
        h.update(part.encode() if isinstance(part, str) else part)
        h.update(b"\0")
    key = h.hexdigest()
    if key in _loaded:
        COUNTS["memory"] += 1
        return _loaded[key]
    try:
        d = cache_dir()
    except OSError as exc:
        return _fallback(f, f"cache directory unusable ({exc})")
    so, side = d / f"{key}.so", d / f"{key}.json"
    if _valid(so, side, key):
        COUNTS["disk"] += 1
    else:
        try:
            with os.fdopen(os.open(d / f"{key}.lock", os.O_RDWR | os.O_CREAT, 0o600), "r+") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)
                if _valid(so, side, key):   # another process built it while we waited
                    COUNTS["disk"] += 1
                else:
                    side.unlink(missing_ok=True)
                    _remove_stale(d)
                    _build(_functions(f, derivatives), cmd, d, so, side, key)
                    COUNTS["built"] += 1
        except (OSError, subprocess.SubprocessError) as exc:
            return _fallback(f, f"compiling {f.name()!r} failed ({str(exc).splitlines()[0] if str(exc) else exc})")
    fe = ca.external(f.name(), str(so))
    _loaded[key] = fe
    return fe
