"""Generated C: strict compilation, the API's promises, and round trips against CasADi over a
whole recorded closed-loop trajectory (through casadi.external and through the example client)."""

import importlib
import os
import re
import shutil
import stat
import subprocess

import casadi as ca
import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.cli import main
from frictionlab.codegen import control_kernel, generate, observer_kernel
from frictionlab.errors import ConfigError
from frictionlab.model.plant import plant_function
from frictionlab.model.reference import reference_function
from frictionlab.sampled import sample_step_function, simulate_sampled

SC = scenario.load("paper")
TS = 1e-3                       # 1 kHz: 20,000 samples over the scenario's 20 s
CASES = ("pd_lin_rej", "npd_nl_rej")   # linear and nonlinear observer
HAVE_CC = shutil.which("gcc") is not None and shutil.which("make") is not None
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler (gcc/make)")
# Same double-precision operations in C and in CasADi's virtual machine; only the order of a
# few operations, libm's last bit and, with the pow-free gain for a = 1/3, up to 6 ulp in
# |e|^(a-1) (tests/test_codegen_fal.py) may differ. The observer contracts errors, so they stay at
# round-off over the trajectory: 1e-12 relative to each series' magnitude, as the issue asks.
RTOL = 1e-12


@pytest.fixture(scope="module", params=["specialised", "generic"])
def gen(tmp_path_factory, request):
    """The generated folder with fal's pow-free gains (the default) and with pow throughout."""
    out = tmp_path_factory.mktemp("gen") / "paper_c"
    info = generate(SC, out, Ts=TS, fal=request.param)
    assert info["specialised"] == ([1.0, 1 / 3] if request.param == "specialised" else [])
    return out, info


@pytest.fixture(scope="module")
def built(gen):
    if not HAVE_CC:
        pytest.skip("no C compiler (gcc/make)")
    out, info = gen
    r = subprocess.run(["make", "-C", str(out), "all", "shared", f"{info['prefix']}_kernels.o"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "warning" not in (r.stdout + r.stderr).lower()
    return out, info


@pytest.fixture(scope="module", params=CASES)
def record(request):
    """A whole closed-loop run of the sampled loop, every sample recorded."""
    case = SC.case(request.param)
    res = simulate_sampled(SC.plant, SC.reference, case, Ts=TS, horizon=SC.horizon, every_sample=True)
    ref = reference_function(SC.reference).map(res.t.size)
    xr, vr, ar = (np.asarray(v).ravel() for v in ref(res.t[None, :]))
    return case, res, np.vstack([xr, vr, ar])


def _close(a, b, what):
    scale = max(1.0, float(np.max(np.abs(b))))
    err = float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
    assert err <= RTOL * scale, f"{what}: max error {err:.3g} > {RTOL * scale:.3g}"


def _params(case):
    o, c = case.observer, case.controller
    return (np.r_[o.vector(), TS], np.r_[c.vector(), SC.actuator.u_max])


def test_files_and_header(gen):
    out, info = gen
    P = info["prefix"]
    assert P == "paper"
    for name in (f"{P}.h", f"{P}.c", f"{P}_kernels.c", "example_client.c", "bench.c", "Makefile", "README.md"):
        assert (out / name).is_file(), name
    header = (out / f"{P}.h").read_text()
    assert "casadi" not in header.lower()           # no CasADi types or names in the public API
    for sym in (f"{P}_state", f"{P}_params", f"{P}_init", f"{P}_step", f"{P}_control", f"{P}_params_default"):
        assert sym in header
    for src in (out / f"{P}.c", out / f"{P}_kernels.c", out / "example_client.c"):
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", src.read_text()), src.name


@needs_cc
def test_no_mutable_globals(built):
    out, info = built
    for obj in (f"{info['prefix']}.o", f"{info['prefix']}_kernels.o"):
        r = subprocess.run(["nm", str(out / obj)], capture_output=True, text=True, check=True)
        mutable = [line for line in r.stdout.splitlines() if re.search(r"\s[BbDdCGgSs]\s", line)]
        assert not mutable, (obj, mutable)


def _replay_symbolic(f_obs, f_ctl, res, R, po, pc):
    """Recursive replay of the recorded (y, u) through observer and control functions."""
    N = res.t.size - 1
    u_prev = np.r_[0.0, res.u[:N - 1]]
    X = f_obs.mapaccum(N)(np.zeros(3), res.y[None, :N], u_prev[None, :], po)
    X = np.asarray(X)
    U = np.asarray(f_ctl.map(N)(R[:, :N], X, pc)).ravel()
    return X, U


@needs_cc
def test_external_round_trip(built, record):
    out, info = built
    case, res, R = record
    P = info["prefix"]
    lib = str(out / f"lib{P}_kernels.so")
    ext_obs, ext_ctl = ca.external(f"{P}_observer_kernel", lib), ca.external(f"{P}_control_kernel", lib)
    po, pc = _params(case)
    Xc, Uc = _replay_symbolic(ext_obs, ext_ctl, res, R, po, pc)
    Xs, Us = _replay_symbolic(observer_kernel(P), control_kernel(P), res, R, po, pc)
    N = res.t.size - 1
    for i, name in enumerate(("xhat", "vhat", "dhat")):
        _close(Xc[i], Xs[i], f"{case.name} external vs CasADi {name}")
    _close(Uc, Us, f"{case.name} external vs CasADi u")
    # ... and both reproduce the closed loop's own estimates and torque.
    _close(Xc[0], res.xhat[:N], f"{case.name} external vs loop xhat")
    _close(Xc[1], res.vhat[:N], f"{case.name} external vs loop vhat")
    _close(-case.observer.m * Xc[2], res.Fhat[:N], f"{case.name} external vs loop Fhat")
    _close(Uc, res.u[:N], f"{case.name} external vs loop u")


@needs_cc
def test_client_round_trip(built, record, tmp_path):
    out, info = built
    case, res, R = record
    N = res.t.size - 1
    rows = np.column_stack([res.t[:N], res.y[:N], res.u[:N], R[0, :N], R[1, :N], R[2, :N]])
    csv = "t,y,u,xr,vr,ar\n" + "\n".join(",".join(f"{v:.17g}" for v in row) for row in rows) + "\n"
    r = subprocess.run([str(out / "example_client"), case.name], input=csv, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0] == "t,xhat,vhat,Fhat,u"
    C = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    assert C.shape == (N, 5)
    np.testing.assert_array_equal(C[:, 0], res.t[:N])
    _close(C[:, 1], res.xhat[:N], f"{case.name} client xhat")
    _close(C[:, 2], res.vhat[:N], f"{case.name} client vhat")
    _close(C[:, 3], res.Fhat[:N], f"{case.name} client Fhat")
    _close(C[:, 4], res.u[:N], f"{case.name} client u")


@needs_cc
def test_client_rejects_unknown_case_and_bad_rows(built):
    out, _ = built
    r = subprocess.run([str(out / "example_client"), "nope"], input="", capture_output=True, text=True)
    assert r.returncode == 2 and "npd_nl_rej" in r.stderr
    r = subprocess.run([str(out / "example_client")], input="0,1\n", capture_output=True, text=True)
    assert r.returncode == 1 and "expected 4 or 6" in r.stderr


@needs_cc
def test_bench_prints_ns_per_call(built):
    out, _ = built
    r = subprocess.run([str(out / "bench"), "npd_nl_rej", "20000"], capture_output=True, text=True, check=True)
    vals = dict(line.split() for line in r.stdout.splitlines())
    assert float(vals["observer_step_ns"]) > 0 and float(vals["control_ns"]) > 0


def test_casadi_exports_round_trip(gen):
    out, _ = gen
    plant = ca.Function.load(str(out / "casadi" / "plant.casadi"))
    x, u = [0.1, -0.3, 2e-4], 0.2
    np.testing.assert_array_equal(np.asarray(plant(0.0, x, u)[0]), np.asarray(plant_function(SC.plant)(0.0, x, u)[0]))
    for name in CASES:
        f = ca.Function.load(str(out / "casadi" / f"sample_step_{name}.casadi"))
        g = sample_step_function(SC.plant, SC.reference, SC.case(name), Ts=TS)
        c = np.array([0.01, 0.2, 1e-4, 0, 0, 0.0, 0.1, -10.0, 0.05, 0.05, 0.3, 0.01])  # CARRY_NAMES
        for a, b in zip(f(c, 0.3, 0.0, 0.0), g(c, 0.3, 0.0, 0.0)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert (out / "casadi" / f"closed_loop_{name}.casadi").is_file()


def test_never_overwrites_a_non_empty_folder(tmp_path):
    (tmp_path / "mine.txt").write_text("keep")
    with pytest.raises(ConfigError, match="not empty.*--force"):
        generate(SC, tmp_path)
    assert main(["codegen", "paper", "--out", str(tmp_path)]) == 2
    assert main(["codegen", "paper", "--out", str(tmp_path), "--force"]) == 0
    assert (tmp_path / "mine.txt").read_text() == "keep" and (tmp_path / "paper.h").is_file()


@pytest.mark.parametrize("kw, match", [({"prefix": "9x-y"}, "prefix"), ({"default_case": "pd_true"}, "case"),
                                       ({"Ts": 0.05}, "unstable"), ({"Ts": -1.0}, "sampling.Ts")])
def test_bad_codegen_input(tmp_path, kw, match):
    with pytest.raises(ConfigError, match=match):
        generate(SC, tmp_path / "out", **kw)


def test_short_recording_is_the_loop(record):
    """The record the round trips use is the sampled loop's, every sample (guards the fixture)."""
    case, res, _ = record
    assert res.stats["stride"] == 1 and res.t.size == int(round(SC.horizon.t_end / TS)) + 1
    assert np.max(np.abs(res.u)) > 0.1


@needs_cc
def test_client_four_columns_gives_the_same_estimates(built, record):
    """Without vr, ar the client differentiates xr; the observer does not read the reference,
    so its estimates equal the six-column run's bit for bit."""
    out, _ = built
    case, res, R = record
    N = 500
    def run(cols):
        rows = np.column_stack([res.t[:N], res.y[:N], res.u[:N], *R[:cols - 3, :N]])
        csv = "\n".join(",".join(f"{v:.17g}" for v in row) for row in rows) + "\n"
        r = subprocess.run([str(out / "example_client"), case.name], input=csv, capture_output=True, text=True,
                           check=True)
        return np.array([[float(v) for v in line.split(",")] for line in r.stdout.strip().splitlines()[1:]])
    four, six = run(4), run(6)
    np.testing.assert_array_equal(four[:, :4], six[:, :4])
    assert np.all(np.isfinite(four[:, 4]))


@needs_cc
def test_generic_api_is_the_casadi_kernel_bit_for_bit(built, record):
    """With --fal generic the API's step and control (plain C in CasADi's order of operations) give
    the CasADi kernels' numbers exactly over the whole recorded run."""
    out, info = built
    if info["fal"] != "generic":
        pytest.skip("the pow-free gain differs from pow by a few ulp (tests/test_codegen_fal.py)")
    case, res, R = record
    P, N = info["prefix"], res.t.size - 1
    lib = str(out / f"lib{P}_kernels.so")
    po, pc = _params(case)
    X, U = _replay_symbolic(ca.external(f"{P}_observer_kernel", lib), ca.external(f"{P}_control_kernel", lib),
                            res, R, po, pc)
    rows = np.column_stack([res.t[:N], res.y[:N], res.u[:N], R[0, :N], R[1, :N], R[2, :N]])
    csv = "\n".join(",".join(f"{v:.17g}" for v in row) for row in rows) + "\n"
    r = subprocess.run([str(out / "example_client"), case.name], input=csv, capture_output=True, text=True,
                       check=True)
    C = np.array([[float(v) for v in line.split(",")] for line in r.stdout.strip().splitlines()[1:]])
    np.testing.assert_array_equal(C[:, 1], X[0])
    np.testing.assert_array_equal(C[:, 2], X[1])
    np.testing.assert_array_equal(C[:, 3], -case.observer.m * X[2])
    np.testing.assert_array_equal(C[:, 4], U)


def _tree(folder):
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None) for p in sorted(folder.rglob("*"))}


def test_unwritable_target_is_a_clear_error(tmp_path, capsys):
    # Used to end in CasADi's RuntimeError traceback. The tests run as root, whom permission bits
    # do not stop, so the unwritable target is a path under a regular file (ENOTDIR stops root too).
    (tmp_path / "file").write_text("")
    out = tmp_path / "file" / "out"
    with pytest.raises(ConfigError, match=r"codegen --out = '.*file/out' is not writable: Not a directory"):
        generate(SC, out)
    assert main(["codegen", "paper", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "is not writable" in err
    assert _tree(tmp_path) == {"file": b""}


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a 0500 folder: the ENOTDIR test covers root")
def test_read_only_empty_folder_is_a_clear_error(tmp_path):
    out = tmp_path / "ro"
    out.mkdir(mode=0o500)
    with pytest.raises(ConfigError, match=r"'.*ro' is not writable: Permission denied"):
        generate(SC, out)
    assert not list(out.iterdir())


def test_casadi_file_in_the_target_is_refused_before_anything_is_written(tmp_path):
    # `--force` into a folder whose `casadi` is a file: used to fail after paper_kernels.c/.h were written.
    (tmp_path / "casadi").write_text("a file of mine")
    (tmp_path / "paper.h").write_text("old header")
    before = _tree(tmp_path)
    with pytest.raises(ConfigError, match=r"'.*casadi' is a file where the generated folder 'casadi' goes"):
        generate(SC, tmp_path, force=True)
    assert main(["codegen", "paper", "--out", str(tmp_path), "--force"]) == 2
    assert _tree(tmp_path) == before


def test_a_failure_while_generating_leaves_the_target_as_it_was(tmp_path, monkeypatch):
    G = importlib.import_module("frictionlab.codegen.generate")     # the module, not the function

    def broken(*a, **k):
        raise RuntimeError("disk full")              # after the kernels were written, as a full disk would

    real_export = G.export_casadi
    monkeypatch.setattr(G, "export_casadi", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        generate(SC, tmp_path / "new")
    assert _tree(tmp_path) == {}                      # neither the folder nor a staging folder
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "paper.h").write_text("old header")
    with pytest.raises(RuntimeError, match="disk full"):
        generate(SC, tmp_path / "old", force=True)
    assert _tree(tmp_path / "old") == {"paper.h": b"old header"}
    monkeypatch.setattr(G, "export_casadi", real_export)
    info = generate(SC, tmp_path / "new")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE((tmp_path / "new").stat().st_mode) == 0o777 & ~umask     # not mkdtemp's 0700
    assert sorted(_tree(tmp_path / "new")) == sorted([*info["files"], "casadi",
                                                      *(f"casadi/{n}" for n in info["casadi"])])


def test_a_killed_codegens_staging_folder_is_removed_by_the_next_one(tmp_path):
    """SIGKILL leaves the hidden staging folder (nothing runs at a kill); the next codegen into
    the same place removes those older than a generation may live (compiled.STALE_S) and keeps a
    younger one (a codegen that may still be running)."""
    import os

    from frictionlab.compiled import STALE_S
    from frictionlab.codegen.generate import generate

    out = tmp_path / "drive"
    out.mkdir()
    old, young = out / ".codegen-dead", out / ".codegen-live"
    beside = tmp_path / ".new.codegen-dead"
    for d in (old, young, beside):
        d.mkdir()
        (d / "paper_kernels.c").write_text("half")
    for d, age in ((old, STALE_S + 60), (young, 60), (beside, STALE_S + 60)):
        t = os.stat(d).st_mtime - age
        os.utime(d, (t, t))
    generate(SC, out, force=True)
    generate(SC, tmp_path / "new")
    assert not old.exists() and young.exists() and not beside.exists()
