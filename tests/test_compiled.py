"""frictionlab.compiled: generated C agrees with CasADi's virtual machine, the on-disk cache is
reused by a second process, private, and never loads a corrupt, truncated or foreign entry; with
no C compiler it falls back to the virtual machine with one warning."""

import json
import logging
import os
import signal
import stat
import subprocess
import sys
import textwrap
import time

import casadi as ca
import numpy as np
import pytest

from frictionlab import compiled as C


def _function(name="fl_test_f", k=2.0):
    # pow with a run-time exponent, exp, fmax and a product: the operations the loop uses
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 2)
    y = ca.vertcat(x[0] * ca.fmax(ca.fabs(x[1]), 0.01) ** (p[0] - 1), ca.exp(-x[2] ** 2) * p[1], k * x[0] * x[1])
    return ca.Function(name, [x, p], [y], ["x", "p"], ["y"])


# The child process: build the function and report what the cache did (COUNTS) and a value.
CHILD = textwrap.dedent("""
    import json, sys
    import casadi as ca
    from frictionlab import compiled as C
    sys.path.insert(0, {tests!r})
    from test_compiled import _function
    f = C.compiled(_function())
    y = f([0.3, -0.2, 0.5], [1 / 3, 2.0])
    print(json.dumps({{"counts": C.COUNTS, "y": [float(v) for v in ca.vertsplit(ca.DM(y))],
                      "external": f.is_a("External")}}))
""").format(tests=os.path.dirname(os.path.abspath(__file__)))


def child(cache, **env):
    e = {**os.environ, "FRICTIONLAB_CACHE_DIR": str(cache), **env}
    e["PYTHONPATH"] = os.pathsep.join([os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"),
                                       e.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=e, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("FRICTIONLAB_CACHE_DIR", str(d))
    monkeypatch.setattr(C, "_loaded", {})
    monkeypatch.setattr(C, "COUNTS", dict.fromkeys(C.COUNTS, 0))
    return d


def test_compiled_matches_virtual_machine_with_derivatives(cache):
    f = _function("fl_test_roundtrip")
    fc = C.compiled(f, derivatives=("jacobian", "forward", "reverse"))
    assert fc.is_a("External") and C.COUNTS["built"] == 1
    rng = np.random.default_rng(1)
    x, p = ca.MX.sym("x", 3), ca.MX.sym("p", 2)
    jac = {g: ca.Function("j", [x, p], [ca.jacobian(g(x, p), x), ca.jacobian(g(x, p), p)]) for g in (f, fc)}
    for _ in range(20):
        xv, pv = rng.uniform(-2, 2, 3), np.array([rng.uniform(0.2, 1.0), rng.uniform(-3, 3)])
        # The same operations in the same order without FMA contraction: equal to the last bit.
        assert np.array_equal(np.asarray(f(xv, pv)), np.asarray(fc(xv, pv)))
        for a, b in zip(jac[f](xv, pv), jac[fc](xv, pv)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-14, atol=1e-14)
    # forward and reverse directions are in the library (what sensitivities use)
    assert fc.forward(1).is_a("External") and fc.reverse(1).is_a("External")


def test_second_process_hits_the_disk_cache(cache):
    first, _ = child(cache)
    second, _ = child(cache)
    assert first["counts"]["built"] == 1 and first["external"]
    assert second["counts"] == {"memory": 0, "disk": 1, "built": 0, "fallback": 0}
    assert second["y"] == first["y"]
    assert first["y"] == [float(v) for v in ca.vertsplit(_function()([0.3, -0.2, 0.5], [1 / 3, 2.0]))]


def _entry(cache):
    (so,) = cache.glob("*.so")
    return so, so.with_suffix(".json")


@pytest.mark.parametrize("damage", ["truncated", "corrupt", "foreign", "no_sidecar", "bad_sidecar"])
def test_damaged_entry_is_rebuilt_not_loaded(cache, damage):
    first, _ = child(cache)
    so, side = _entry(cache)
    data = so.read_bytes()
    if damage == "truncated":
        so.write_bytes(data[: len(data) // 2])
    elif damage == "corrupt":   # same length, one byte changed
        so.write_bytes(data[:1000] + bytes([data[1000] ^ 0xFF]) + data[1001:])
    elif damage == "foreign":   # another function's library and sidecar under this key
        other = C.compiled(_function("fl_test_other", k=3.0))
        assert other.is_a("External")
        so_o = [p for p in cache.glob("*.so") if p != so][0]
        so.write_bytes(so_o.read_bytes())
        side.write_text(so_o.with_suffix(".json").read_text())
    elif damage == "no_sidecar":
        side.unlink()
    else:
        side.write_text("{not json")
    again, _ = child(cache)
    assert again["counts"]["built"] == 1 and again["counts"]["disk"] == 0, damage
    assert again["y"] == first["y"]
    assert C._valid(so, side, so.stem) and json.loads(side.read_text())["key"] == so.stem


def test_cache_directory_is_private(cache, tmp_path):
    C.compiled(_function("fl_test_perm"))
    assert stat.S_IMODE(cache.stat().st_mode) == 0o700
    for p in cache.iterdir():
        assert not stat.S_IMODE(p.stat().st_mode) & 0o077, p
    cache.chmod(0o777)   # made group/world-writable behind our back: refused, its mode left alone
    with pytest.raises(PermissionError, match="group- or world-writable"):
        C.cache_dir()
    assert stat.S_IMODE(cache.stat().st_mode) == 0o777


@pytest.mark.parametrize("mode", [0o1777, 0o777, 0o770])
def test_shared_directory_is_refused_not_chmodded(cache, monkeypatch, caplog, mode):
    # FRICTIONLAB_CACHE_DIR=/tmp (1777) run as root used to become 0700, sticky bit gone.
    cache.mkdir()
    cache.chmod(mode)
    monkeypatch.setattr(C, "_warned", False)
    f = _function("fl_test_shared")
    with caplog.at_level(logging.WARNING, logger="frictionlab"):
        assert C.compiled(f) is f                      # the virtual machine, not a library from there
    assert stat.S_IMODE(cache.stat().st_mode) == mode and not list(cache.iterdir())
    msg = caplog.records[0].getMessage()
    assert len(caplog.records) == 1 and f"{str(cache)!r} is group- or world-writable (mode {mode:04o})" in msg


def test_symlinked_directory_is_named_as_a_symlink(tmp_path, monkeypatch):
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    (tmp_path / "link").symlink_to(real)
    monkeypatch.setenv("FRICTIONLAB_CACHE_DIR", str(tmp_path / "link"))
    with pytest.raises(PermissionError, match=r"'.*link' is a symlink \(to '.*real'\)"):
        C.cache_dir()
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("FRICTIONLAB_CACHE_DIR", str(tmp_path / "file"))
    with pytest.raises(PermissionError, match="is not a directory"):
        C.cache_dir()


def _age(path, seconds):
    t = path.stat().st_mtime - seconds
    os.utime(path, (t, t))


def test_stale_build_leftovers_are_removed_by_the_next_build(cache):
    cache.mkdir(mode=0o700)
    old, fresh = cache / ".build-old", cache / ".build-fresh"
    for d in (old, fresh):
        d.mkdir()
        (d / "x.c").write_text("int x;")
    tmp = cache / ".tmp-old.so"
    tmp.write_bytes(b"half a library")
    _age(old, C.STALE_S + 60)
    _age(tmp, C.STALE_S + 60)
    _age(fresh, C.STALE_S - 600)                       # younger than a build may live: kept
    C.compiled(_function("fl_test_stale"))
    assert C.COUNTS["built"] == 1
    assert not old.exists() and not tmp.exists() and (fresh / "x.c").exists()


def test_sigkill_during_a_compile_leaves_a_build_folder_the_next_build_removes(cache, tmp_path, monkeypatch):
    # A real process killed with SIGKILL while its compiler runs (a fake cc that sleeps), then a
    # build in this process with the age limit at 0 s: the dead build's folder is gone.
    fake = tmp_path / "slowcc"
    fake.write_text(f"#!/bin/sh\n[ \"$1\" = --version ] && echo slowcc 1.0 && exit 0\n"
                    f"touch {tmp_path / 'compiling'}\nexec sleep 60\n")
    fake.chmod(0o755)
    e = {**os.environ, "FRICTIONLAB_CACHE_DIR": str(cache), "CC": str(fake)}
    e["PYTHONPATH"] = os.pathsep.join([os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"),
                                       e.get("PYTHONPATH", "")])
    proc = subprocess.Popen([sys.executable, "-c", CHILD], env=e, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (tmp_path / "compiling").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "the child never reached the compiler"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)            # the child and its compiler, mid-compile
        proc.wait(timeout=30)
    left = list(cache.glob(".build-*"))
    assert len(left) == 1 and list(left[0].glob("*.c"))
    monkeypatch.setattr(C, "STALE_S", 0.0)
    C.compiled(_function("fl_test_after_kill"))
    assert C.COUNTS["built"] == 1 and not list(cache.glob(".build-*"))


def test_xdg_cache_home_is_the_default(tmp_path, monkeypatch):
    monkeypatch.delenv("FRICTIONLAB_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert C.cache_dir() == tmp_path / "xdg" / "frictionlab"
    assert stat.S_IMODE((tmp_path / "xdg" / "frictionlab").stat().st_mode) == 0o700


@pytest.mark.parametrize("how", ["CC", "PATH"])
def test_missing_compiler_falls_back_with_one_warning(cache, monkeypatch, caplog, tmp_path, how):
    monkeypatch.setattr(C, "_warned", False)
    if how == "CC":
        monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    else:
        monkeypatch.delenv("CC", raising=False)
        monkeypatch.setenv("PATH", str(tmp_path))   # an empty folder: no cc on it
    f, g = _function("fl_test_nocc"), _function("fl_test_nocc2")
    with caplog.at_level(logging.WARNING, logger="frictionlab"):
        assert C.compiled(f) is f and C.compiled(g) is g
    assert len(caplog.records) == 1 and "\n" not in caplog.records[0].getMessage()
    assert "C compiler" in caplog.records[0].getMessage()
    assert C.COUNTS["fallback"] == 2 and not cache.exists()


def test_failing_compiler_falls_back(cache, monkeypatch, caplog, tmp_path):
    monkeypatch.setattr(C, "_warned", False)
    fake = tmp_path / "fakecc"
    fake.write_text("#!/bin/sh\n[ \"$1\" = --version ] && echo fakecc 1.0 && exit 0\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CC", str(fake))
    f = _function("fl_test_badcc")
    with caplog.at_level(logging.WARNING, logger="frictionlab"):
        assert C.compiled(f) is f
    assert len(caplog.records) == 1 and not list(cache.glob("*.so"))


def test_unknown_derivative_is_an_error():
    with pytest.raises(ValueError, match="hessian"):
        C.compiled(_function(), derivatives=("hessian",))


def test_concurrent_processes_build_once(cache):
    # Two processes asking for the same function at once: the per-key lock lets one build it; the
    # other waits and loads the finished, checksummed entry (never a half-written library).
    e = {**os.environ, "FRICTIONLAB_CACHE_DIR": str(cache)}
    e["PYTHONPATH"] = os.pathsep.join([os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"),
                                       e.get("PYTHONPATH", "")])
    procs = [subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=e) for _ in range(2)]
    outs = [json.loads(p.communicate(timeout=300)[0].strip().splitlines()[-1]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert sum(o["counts"]["built"] for o in outs) == 1 and sum(o["counts"]["disk"] for o in outs) == 1
    assert outs[0]["y"] == outs[1]["y"]
    assert len(list(cache.glob("*.so"))) == 1
