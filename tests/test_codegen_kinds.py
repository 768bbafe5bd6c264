"""Generated C for every CasADi-expressible observer and controller kind (codegen/kinds.py): the
C API compiled with gcc and driven sample by sample in a closed loop with the paper's plant,
against the kinds' own CasADi step, estimates, law and state step evaluated in Python."""

import ctypes
import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

from frictionlab.observers.true_states import TrueStates
from frictionlab import scenario
from frictionlab.codegen import generate
from frictionlab.compensators.base import SIGNAL_NAMES
from frictionlab.compensators.registry import controller_kind, observer_kind
from frictionlab.errors import ConfigError
from frictionlab.loop.closed import Case
from frictionlab.model.plant import plant_function
from frictionlab.model.reference import reference_function
from frictionlab.observers.lugre_known import LuGreKnown

ROOT = Path(__file__).resolve().parents[1]
USER = ROOT / "examples" / "user_observer"
SC = scenario.load("paper")
TS = 1e-4                 # 10 kHz: the super-twisting observer's Euler step needs Ts < ~5e-4 s
N_EAGER = 300            # samples also replayed with the methods evaluated on DM
T0, N = 4.9, 5000         # 0.5 s from t = 4.9 s: across the reference's first reversal (t ~ 5.2 s)
NSUB = 4                  # RK4 substeps of the plant per sample (h = 25 us << 1/2500 s)
HAVE_CC = shutil.which("gcc") is not None and shutil.which("make") is not None
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler (gcc/make)")
# C (the CasADi-generated kernels) and CasADi's eager DM arithmetic run the same double operations;
# only their order may differ in a few places: 1e-12 relative to each series' magnitude, as the
# ESO's round trip (tests/test_codegen.py).
RTOL = 1e-12
U_MAX = 0.5               # N m: below the largest torques smo/npd and feedforward/pid ask for: saturation acts
FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion", "-Wfloat-conversion"]

if str(USER) not in sys.path:
    sys.path.insert(0, str(USER))


def _obs(name):
    if name == "lugre":
        return LuGreKnown.known(SC.plant.friction)
    cls = observer_kind(name)
    return None if name == "none" else cls()


def _ctl(name, rejection):
    cls = controller_kind(name)
    kw = {"rejection": rejection} if "rejection" in cls.param_names() else {}
    return cls(**kw)


#: (observer kind, controller kind, rejection): every shipped observer and controller kind and the
#: user example, each at least once (the ESO with PD/NPD is the hand-written API: test_codegen.py).
PAIRS = [("eso", "pid", True), ("none", "pd", False), ("lugre", "pd", True), ("dob", "pd", True),
         ("ladrc", "ladrc", False), ("smo", "npd", True), ("feedforward", "pid", True),
         ("observer:GaussMarkov", "pd", True), ("ladrc", "pid", True)]


def _scenario(o, c, rej):
    case = Case(name="k", controller=_ctl(c, rej), observer=_obs(o))
    return dataclasses.replace(SC, name="kinds", cases=(case,), sampling=None,
                               actuator=dataclasses.replace(SC.actuator, u_max=U_MAX))


def _build(out: Path, P: str) -> ctypes.CDLL:
    so = out / f"lib{P}_api.so"
    r = subprocess.run(["gcc", *FLAGS, "-fPIC", "-shared", "-o", str(so), str(out / f"{P}.c"),
                        str(out / f"{P}_kernels.c"), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0 and not r.stderr, r.stderr
    return ctypes.CDLL(str(so))


@pytest.fixture(scope="module", params=PAIRS, ids=lambda p: f"{p[0].split(':')[-1]}-{p[1]}")
def built(request, tmp_path_factory):
    if not HAVE_CC:
        pytest.skip("no C compiler (gcc/make)")
    sc = _scenario(*request.param)
    out = tmp_path_factory.mktemp("kinds") / "c"
    info = generate(sc, out, Ts=TS)
    return sc, sc.cases[0], out, info, _build(out, info["prefix"])


class Api:
    """The generated API through ctypes: every struct is a run of doubles (kind_templates.py)."""

    def __init__(self, lib, P, case):
        self.lib, self.P, self.case = lib, P, case
        obs = case.observer
        self.sig = [s for s in SIGNAL_NAMES if s in (obs if obs is not None else TrueStates).SIGNALS]
        self.nx = 0 if obs is None else obs.nx()
        self.nc = case.controller.nx()
        d, pd = ctypes.c_double, ctypes.POINTER(ctypes.c_double)
        getattr(lib, f"{P}_step").argtypes = [pd, pd, d, d, *([d] * len(self.sig)), pd]
        getattr(lib, f"{P}_control").argtypes = [pd, pd, d, d, d, pd]
        getattr(lib, f"{P}_control").restype = d
        getattr(lib, f"{P}_init").argtypes = [pd, pd, d]
        getattr(lib, f"{P}_check_params").argtypes = [pd]
        getattr(lib, f"{P}_params_default").argtypes = [pd, ctypes.c_char_p]
        self.po = np.r_[(obs.vector() if obs is not None else []), TS]
        self.pc = np.r_[case.controller.vector(), U_MAX]
        self.p = np.r_[self.po, self.pc]
        self.s = np.zeros(self.nx + self.nc + 3)

    def ptr(self, a):
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def check(self, p):
        return getattr(self.lib, f"{self.P}_check_params")(self.ptr(np.ascontiguousarray(p, dtype=float)))


def _plant_step():
    return _rk4(plant_function(SC.plant), TS / NSUB)


def _rk4(f, h):
    x0, u = ca.SX.sym("x", 3), ca.SX.sym("u")
    x = x0
    for _ in range(NSUB):
        k1 = f(0, x, u)[0]
        k2 = f(0, x + h / 2 * k1, u)[0]
        k3 = f(0, x + h / 2 * k2, u)[0]
        k4 = f(0, x + h * k3, u)[0]
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("plant_step", [x0, u], [x])


def _closed_loop_c(api):
    """The C API in the loop "measure -> observer update with the torque applied -> control -> apply"."""
    plant = _plant_step()
    t = T0 + np.arange(N) * TS
    R = np.vstack([np.asarray(v).ravel() for v in reference_function(SC.reference).map(N)(t[None, :])])
    lib, P, s, p = api.lib, api.P, api.s, api.p
    assert getattr(lib, f"{P}_check_params")(api.ptr(p)) == 0
    assert getattr(lib, f"{P}_init")(api.ptr(s), api.ptr(p), R[0, 0]) == 0     # the observer at rest at y0
    x, u_prev = np.array([R[0, 0], R[1, 0], 0.0]), 0.0            # the plant on the reference
    rec = {k: np.zeros(N) for k in ("y", "v", "u_prev", "u")}
    rec["s"] = np.zeros((N, s.size))
    rec["init"] = s.copy()
    for k in range(N):
        y, v = x[0], x[1]
        sig = {"x": y, "v": v, "xr": R[0, k], "vr": R[1, k], "ar": R[2, k]}
        assert getattr(lib, f"{P}_step")(api.ptr(s), api.ptr(p), y, u_prev, *(sig[n] for n in api.sig), api.ptr(s)) == 0
        rec["s"][k] = s      # after the observer update: its states and the estimates
        u = getattr(lib, f"{P}_control")(api.ptr(s), api.ptr(p), R[0, k], R[1, k], R[2, k], api.ptr(s))
        rec["y"][k], rec["v"][k], rec["u_prev"][k], rec["u"][k] = y, v, u_prev, u
        x = np.asarray(plant(x, u)).ravel()
        u_prev = u
    rec["xc_end"] = s[api.nx:api.nx + api.nc].copy()
    return rec, R


def _kind_methods(case, api, eager):
    """(observer step -> (x̂, est), controller -> (u, xc_next)) on numbers, from the kinds' own
    methods: evaluated on DM sample by sample (eager), or as SX Functions built here from them
    (the same expressions, ~100x faster)."""
    obs, ctl = case.observer, case.controller
    u_max = U_MAX

    def observer(xhat, y, u, v, xr, vr, ar, p):
        ns = SimpleNamespace(v=v, xr=xr, vr=vr, ar=ar)
        if obs is None:
            return xhat, ca.vertcat(y, v, 0)
        nxt = obs.step(xhat, y, u, p, TS, ns)
        return nxt, ca.vertcat(*obs.estimates(nxt, y, p, ns))

    def controller(ref, est, xc, p):
        u = ca.fmin(ca.fmax(ctl.law(ref, est, p, xc), -u_max), u_max)
        return u, ctl.step(xc, ref, est, p, TS)

    if eager:
        return (lambda *a: tuple(ca.DM(r) for r in observer(*(ca.DM(x) for x in a))),
                lambda *a: tuple(ca.DM(r) for r in controller(*(ca.DM(x) for x in a))))
    sym = ca.SX.sym
    xo = [sym("xhat", api.nx), *(sym(n) for n in ("y", "u", "v", "xr", "vr", "ar")), sym("p", api.po.size - 1)]
    xk = [sym("ref", 3), sym("est", 3), sym("xc", api.nc), sym("p", api.pc.size - 1)]
    return (ca.Function("obs", xo, [ca.SX(r) for r in observer(*xo)]),
            ca.Function("ctl", xk, [ca.SX(r) for r in controller(*xk)]))


def _python_replay(case, rec, R, api, *, n=N, eager=False):
    """The kinds' own CasADi methods sample by sample on the C loop's measurements."""
    f_obs, f_ctl = _kind_methods(case, api, eager)
    po, pc = api.po[:-1], api.pc[:-1]
    xhat, xc = rec["init"][:api.nx], rec["init"][api.nx:api.nx + api.nc]
    out = {"s": np.zeros((n, api.s.size)), "u": np.zeros(n)}
    for k in range(n):
        xhat, est = f_obs(xhat, rec["y"][k], rec["u_prev"][k], rec["v"][k], *R[:, k], po)
        u, xc_next = f_ctl(R[:, k], est, xc, pc)
        out["s"][k] = np.r_[np.asarray(xhat).ravel(), np.asarray(xc).ravel(), np.asarray(est).ravel()]
        out["u"][k] = float(u)
        xc = xc_next
    out["xc_end"] = np.asarray(xc).ravel()
    return out


def _close(a, b, what):
    if np.size(b) == 0:
        return
    scale = max(1.0, float(np.max(np.abs(b))))
    err = float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
    assert err <= RTOL * scale, f"{what}: max error {err:.3g} > {RTOL * scale:.3g}"


@needs_cc
def test_closed_loop_round_trip(built):
    sc, case, out, info, lib = built
    api = Api(lib, info["prefix"], case)
    rec, R = _closed_loop_c(api)
    assert np.ptp(rec["u"]) > 1e-3 and np.all(np.isfinite(rec["s"]))      # a loop that does something
    ref = _python_replay(case, rec, R, api)
    eager = _python_replay(case, rec, R, api, n=N_EAGER, eager=True)     # CasADi's arithmetic on numbers
    for key in ("s", "u"):
        _close(eager[key], ref[key][:N_EAGER], f"eager vs SX-function replay {key}")
    names = [*(case.observer.STATES if case.observer is not None else ()), *case.controller.STATES,
             "xhat", "vhat", "Fhat"]
    for i, name in enumerate(names):
        if i < api.nx or i >= api.nx + api.nc:      # the controller's states are recorded before control
            _close(rec["s"][:, i], ref["s"][:, i], f"{case.observer_label}/{case.controller_label} {name}")
    _close(rec["xc_end"], ref["xc_end"], "controller states at the end")
    _close(rec["u"], ref["u"], f"{case.observer_label}/{case.controller_label} u")
    assert np.max(np.abs(R[0] - rec["y"])) < 0.25                         # and stays on the reference


@needs_cc
def test_check_params(built):
    sc, case, out, info, lib = built
    api = Api(lib, info["prefix"], case)
    P = info["prefix"]
    assert api.check(api.p) == 0
    for i in range(api.p.size):
        bad = api.p.copy()
        bad[i] = np.nan
        assert api.check(bad) == i + 1, i
    header = (out / f"{P}.h").read_text()
    unstable = int(header.split(f"#define {P.upper()}_CHECK_UNSTABLE ")[1].split()[0])
    assert unstable == api.p.size + 1
    obs = case.observer
    if obs is None or obs.nx() == 0:
        return
    steps = (1e-4, 3e-4, 7e-4, 1.5e-3, 3.7e-3, 1.2e-2, 3e-2)     # none on a kind's exact bound
    # every kind with states has a C stability check (Jury at rest, or its declared margins),
    # except one that declares no margins (lugre: its exact step is stable at every Ts)
    margins = obs.stability_margins(ca.SX.sym("p", api.po.size - 1), ca.SX.sym("Ts"))
    assert (f"else {P.upper()}_CHECK_UNSTABLE." in header) == (margins != []), margins
    for Ts in steps:
        p = api.p.copy()
        p[api.po.size - 1] = Ts
        assert (api.check(p) == 0) == (obs.stability(Ts) is None), Ts


@needs_cc
def test_strict_make_and_client(built):
    """The folder's own Makefile (strict flags) builds; the client reproduces the API's loop."""
    sc, case, out, info, lib = built
    r = subprocess.run(["make", "-C", str(out), "all", "shared"], capture_output=True, text=True)
    assert r.returncode == 0 and "warning" not in (r.stdout + r.stderr).lower(), r.stdout + r.stderr
    api = Api(lib, info["prefix"], case)
    rec, R = _closed_loop_c(api)
    n = 200
    cols = [np.arange(n) * TS, rec["y"][:n], rec["u"][:n], R[0, :n], R[1, :n], R[2, :n]]
    if "v" in api.sig:
        cols.append(rec["v"][:n])
    csv = "\n".join(",".join(f"{v:.17g}" for v in row) for row in np.column_stack(cols)) + "\n"
    r = subprocess.run([str(out / "example_client"), "k"], input=csv, capture_output=True, text=True, check=True)
    C = np.array([[float(v) for v in line.split(",")] for line in r.stdout.strip().splitlines()[1:]])
    np.testing.assert_array_equal(C[:, 1:4], rec["s"][:n, -3:])
    np.testing.assert_array_equal(C[:, 4], rec["u"][:n])


def test_mixed_kinds_need_a_case(tmp_path):
    a = Case(name="a", controller=_ctl("pd", True), observer=_obs("eso"))
    b = Case(name="b", controller=_ctl("pd", True), observer=_obs("dob"))
    sc = dataclasses.replace(SC, cases=(a, b), sampling=None)
    with pytest.raises(ConfigError, match=r"one observer kind.*\(eso, pd\): a; \(dob, pd\): b.*--case"):
        generate(sc, tmp_path / "x")
    info = generate(sc, tmp_path / "b", default_case="b")
    assert info["observer_kind"] == "dob" and '"b"' in (tmp_path / "b" / "paper.c").read_text()
    assert '"a"' not in (tmp_path / "b" / "paper.c").read_text()
    info = generate(sc, tmp_path / "a", default_case="a")          # the ESO's hand-written API
    assert "observer_kind" not in info and (tmp_path / "a" / "paper_fal.h").is_file()


@pytest.mark.parametrize("kw, match", [({"real": "float"}, "float is the ESO/PD API's"),
                                       ({"Ts": 2e-3}, "unstable")])
def test_bad_kind_codegen_input(tmp_path, kw, match):
    with pytest.raises(ConfigError, match=match):
        generate(_scenario("smo", "npd", True), tmp_path / "x", **kw)
    assert not (tmp_path / "x").exists()


@needs_cc
def test_cli_on_the_user_example(tmp_path):
    """`frictionlab codegen examples/user_observer/scenario.toml` with the example on PYTHONPATH."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "src"), str(USER)]))
    out = tmp_path / "c"
    r = subprocess.run([sys.executable, "-m", "frictionlab.cli", "codegen", str(USER / "scenario.toml"),
                        "--out", str(out)], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert "observer kind markov, controller kind pd" in r.stdout
    header = (out / "user_observer.h").read_text()
    assert "double w;" in header and "double tau;" in header and "Jury" in header
    r = subprocess.run(["make", "-C", str(out)], capture_output=True, text=True)
    assert r.returncode == 0 and "warning" not in (r.stdout + r.stderr).lower(), r.stderr
    r = subprocess.run([str(out / "bench"), "user", "20000"], capture_output=True, text=True, check=True)
    assert float(dict(line.split() for line in r.stdout.splitlines())["observer_step_ns"]) > 0


@needs_cc
def test_init_is_the_rest_state(built):
    """P_init(y0): controller states 0; an observer that follows y0 starts where its rhs vanishes
    at y = y0, u = 0 (the header says which)."""
    sc, case, out, info, lib = built
    api = Api(lib, info["prefix"], case)
    P, y0 = info["prefix"], 0.37
    assert getattr(lib, f"{P}_init")(api.ptr(api.s), api.ptr(api.p), y0) == 0
    np.testing.assert_array_equal(api.s[api.nx:], np.r_[np.zeros(api.nc), y0, 0.0, 0.0])
    obs = case.observer
    if obs is None:
        return
    x0 = api.s[:api.nx]
    if "at rest at position y0" in (out / f"{P}.h").read_text():
        sig = SimpleNamespace(**{n: 0.0 for n in SIGNAL_NAMES})
        f = np.asarray(obs.rhs(ca.DM(x0), y0, 0.0, ca.DM(api.po[:-1]), sig)).ravel()
        np.testing.assert_allclose(f, 0.0, atol=1e-9 * max(1.0, float(np.max(np.abs(api.po)))))
        assert np.any(x0 != 0)
    else:
        np.testing.assert_array_equal(x0, 0.0)


@dataclasses.dataclass(frozen=True)
class _PythonBranch(LuGreKnown):
    """A kind whose step branches in Python on its input: not CasADi-expressible."""

    def rhs(self, xhat, y, u, p, sig):
        return xhat if float(y) > 0 else -xhat

    def step(self, xhat, y, u, p, Ts, sig):
        return xhat + Ts * self.rhs(xhat, y, u, p, sig)


def test_a_kind_that_is_not_casadi_is_a_clear_error(tmp_path):
    case = Case(name="k", controller=_ctl("pd", True), observer=_PythonBranch.known(SC.plant.friction))
    sc = dataclasses.replace(SC, cases=(case,), sampling=None)
    with pytest.raises(ConfigError, match=r"codegen: observer kind 'lugre' with controller kind 'pd' is "
                                          r"not CasADi-expressible: its step on CasADi symbols differs"):
        generate(sc, tmp_path / "x")
    assert not (tmp_path / "x").exists()
