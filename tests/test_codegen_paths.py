"""Broad tests of codegen/: each test generates its own folder (mutmut maps a mutant only to the
tests that call the mutated code, and a module-scoped fixture's call is recorded for its first
test only), compiles what it runs with gcc, and checks the compiled API against closed forms and
the kinds' own methods evaluated in Python; the generated text is checked where it carries
numbers (array sizes, return codes, constants, counts)."""

import ctypes
import dataclasses
import math
import os
import re
import shutil
import struct
import subprocess
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

from frictionlab import __version__, scenario
from frictionlab.codegen import (API_VERSION, CONTROL_KERNEL_PARAMS, OBSERVER_KERNEL_PARAMS, c_prefix,
                                 control_kernel, export_casadi, generate, observer_kernel)
from frictionlab.codegen import falc, kinds
from frictionlab.codegen.generate import DEFAULT_TS, codegen_cases, default_params
from frictionlab.codegen.kernels import generate_kernels, silence_unused_parameters
from frictionlab.compensators.base import SIGNAL_NAMES, ObserverKind
from frictionlab.compensators.registry import controller_kind, observer_kind
from frictionlab.errors import ConfigError
from frictionlab.loop.closed import Case
from frictionlab.observers.lugre_known import LuGreKnown
from frictionlab.observers.true_states import TrueStates
from frictionlab.sampled import sample_step_function

SC = scenario.load("paper")
ESO_CASES = [c for c in SC.cases if c.observer is not None]      # the six ESO cases (pd_true has none)
HAVE_CC = shutil.which("gcc") is not None
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler (gcc)")
# -O1: the generated code's strictness is what matters here (test_codegen*.py build at -O2)
CFLAGS = ["-std=c99", "-O1", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion", "-Wfloat-conversion"]
PD, NPD, PID = controller_kind("pd"), controller_kind("npd"), controller_kind("pid")


def _lib(out, *sources, name="api"):
    so = out / f"lib{name}.so"
    r = subprocess.run(["gcc", *CFLAGS, "-fPIC", "-shared", "-o", str(so), *map(str, sources), "-lm"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and not r.stderr, r.stderr
    return ctypes.CDLL(str(so))


def _exe(out, name, *sources):
    r = subprocess.run(["gcc", *CFLAGS, "-o", str(out / name), *map(str, sources), "-lm"],
                       capture_output=True, text=True, cwd=out)
    assert r.returncode == 0 and not r.stderr, r.stderr
    return out / name


def _scenario(cases, **kw):
    return dataclasses.replace(SC, cases=tuple(cases), **kw)


# ---------------------------------------------------------------------------------------------
# names, literals, options (pure Python)

@pytest.mark.parametrize("name, prefix", [("Paper", "paper"), ("My Axis-2", "my_axis_2"), ("__x__", "x"),
                                          ("", "frictionlab"), ("--", "frictionlab"), ("9ax", "fl_9ax"),
                                          ("a9", "a9"), ("_9", "fl_9"), ("Ümlaut", "mlaut")])
def test_c_prefix_is_a_lower_case_identifier_not_starting_with_a_digit(name, prefix):
    assert c_prefix(name) == prefix


def test_literals_are_the_c_types_exact_values():
    assert falc.lit(0.1, "double") == "0.1"
    assert falc.lit(0.1, "float") == "0.10000000149011612f"      # float32(0.1), written exactly
    assert falc.lit(-2.5, "float") == "-2.5f"
    assert falc.lit(math.inf, "double") == "HUGE_VAL"
    assert falc.lit(math.inf, "float") == "HUGE_VALF"
    fmax = float(np.finfo(np.float32).max)
    assert falc.lit(fmax, "float") == repr(fmax) + "f"              # the largest float still fits
    assert falc.lit(-fmax, "float") == repr(-fmax) + "f"
    assert falc.lit(1e300, "double") == "1e+300"
    for x in (3.5e38, -3.5e38):
        with pytest.raises(ConfigError, match=re.escape(f"parameter value {x!r} overflows float")):
            falc.lit(x, "float")
    for x in (-math.inf, math.nan):
        with pytest.raises(ConfigError, match=re.escape(f"parameter value {x!r} cannot be written to C")):
            falc.lit(x, "double")
    assert falc.to_real(0.1, "float") == float(np.float32(0.1)) != 0.1
    assert falc.to_real(0.1, "double") == 0.1


def test_real_and_fal_options_name_the_allowed_values():
    assert falc.check_real("float") == "float" and falc.check_fal("generic") == "generic"
    with pytest.raises(ConfigError, match=re.escape("codegen --real = 'half' is invalid: must be one of "
                                                    "['double', 'float']")):
        falc.check_real("half")
    with pytest.raises(ConfigError, match=re.escape("codegen --fal = 'pow' is invalid: must be one of "
                                                    "['specialised', 'generic']")):
        falc.check_fal("pow")


def test_specialised_exponents_are_the_distinct_pow_free_ones_largest_first():
    third = 1.0 / 3.0
    assert falc.specialised_exponents([third, 1.0, 0.5, third, 1.0], "specialised") == [1.0, third]
    assert falc.specialised_exponents([third], "specialised") == [third]
    assert falc.specialised_exponents([0.5, 0.3333333], "specialised") == []     # not the double 1/3
    assert falc.specialised_exponents([1.0, third], "generic") == []
    with pytest.raises(ConfigError, match="--fal"):
        falc.specialised_exponents([1.0], "fast")


def _seed_error_by_hand(K, real, xs):
    """The seed r0 = bits⁻¹(K − bits(x) // 3) by struct packing, its worst relative error."""
    fmt, ifmt = ("<d", "<Q") if real == "double" else ("<f", "<I")
    worst = 0.0
    for x in xs:
        if real == "float":
            x = struct.unpack("<f", struct.pack("<f", x))[0]
        i = struct.unpack(ifmt, struct.pack(fmt, x))[0]
        r = struct.unpack(fmt, struct.pack(ifmt, K - i // 3))[0]
        worst = max(worst, abs(r * x ** (1 / 3) - 1))
    return worst


@pytest.mark.parametrize("real", ["double", "float"])
def test_seed_error_is_the_worst_relative_error_over_three_octaves(real):
    K = falc.MAGIC[real]
    n = 7
    xs = np.exp(np.linspace(0.0, math.log(8.0), n))
    # same operations in another order (struct, Python ints): equal to rounding, 1e-12 absolute
    assert falc.seed_error(K, real, n=n) == pytest.approx(_seed_error_by_hand(K, real, xs), abs=1e-12)
    e = falc.seed_error(K, real, n=2001)
    assert 0.030 < e <= 0.0343                         # the documented bound of the tuned seed
    # a seed off by 2^-12 of its mantissa range is worse: K is the tuned constant
    step = 1 << (40 if real == "double" else 11)
    assert falc.seed_error(K + step, real, n=2001) > e and falc.seed_error(K - step, real, n=2001) > e
    # the default grid: 200,001 points (the worst point moves with the grid by >~1e-10, the two
    # computations differ by rounding, ~1e-16)
    xs = np.exp(np.linspace(0.0, math.log(8.0), 200_001))
    assert falc.seed_error(K, real) == pytest.approx(_seed_error_by_hand(K, real, xs), abs=1e-14)


@pytest.mark.parametrize("real", ["double", "float"])
def test_fal_header_carries_the_seed_the_third_and_the_newton_steps(real):
    text = falc.fal_header("ax", real)
    one = "1.0f" if real == "float" else "1.0"
    assert f"#define AX_A_THIRD {falc.lit(1 / 3, real)}" in text
    assert ("0.3333333432674408f" if real == "float" else "0.3333333333333333") in text
    assert f"#define AX_X_MIN {'FLT_MIN' if real == 'float' else 'DBL_MIN'}" in text
    magic = {"double": "UINT64_C(0x553ef0feec03c800)", "float": "UINT32_C(0x54a232a2)"}[real]
    assert f"i = {magic} - i / 3u;" in text
    assert f"{'uint32_t' if real == 'float' else 'uint64_t'} i;" in text
    newton = f"  r = (r * ({one} / 3)) * (4 * {one} - (x * r) * (r * r));\n"
    assert text.count(newton) == {"double": 2, "float": 1}[real]
    assert f"{falc.NEWTON_STEPS[real]} Newton step(s)" in text
    assert f"h = {one} - (x * r) * y;" in text
    powf = "powf" if real == "float" else "pow"
    assert f"return {powf}(x, a - 1); }}" in text
    assert f"static inline {real} ax_fmax({real} x, {real} y)" in text
    assert text.startswith(f"/* ax_fal.h -- fal's gain fmax(|e|, eps)^(a - 1) in {real} for ax.c.")
    with pytest.raises(ConfigError, match="--real"):
        falc.fal_header("ax", "long double")


def test_gain_code_dispatches_on_the_run_time_exponent():
    gen = "  g = e * P_fal_gain_pow(P_fmax(fabs(e), eps), a);\n"
    assert falc.gain_code("P", "double", "g", "e", "a", "eps", []) == gen
    assert falc.gain_code("P", "float", "g", "e", "a", "eps", []) == gen.replace("fabs(", "fabsf(")
    one = ("  if (a == 1.0)\n    g = e;  /* fal(e; 1, eps) = e * x^0 = e */\n")
    third = "(a == P_A_THIRD && eps >= P_X_MIN)\n    g = e * P_fal_gain_third(P_fmax(fabs(e), eps));\n"
    els = "  else\n  " + gen
    assert falc.gain_code("P", "double", "g", "e", "a", "eps", [1.0]) == one + els
    assert falc.gain_code("P", "double", "g", "e", "a", "eps", [1 / 3]) == "  if " + third + els
    assert falc.gain_code("P", "double", "g", "e", "a", "eps", [1.0, 1 / 3]) == one + "  else if " + third + els
    assert "if (a == 1.0f)" in falc.gain_code("P", "float", "g", "e", "a", "eps", [1.0])


# ---------------------------------------------------------------------------------------------
# the ESO / PD kernels and their post-processing

def _fal(e, a, eps):
    return e * np.maximum(np.abs(e), eps) ** (a - 1)


def _eso_step(x, y, u, po):
    l1, l2, l3, a, eps, m, Ts = po
    g = _fal(x[0] - y, a, eps)
    return np.array([x[0] + Ts * (x[1] - l1 * g), x[1] + Ts * (u / m + x[2] - l2 * g), x[2] + Ts * (-l3 * g)])


def _pd(ref, est, pc):
    kp, kd, a, eps, m, ff, rej, u_max = pc
    u = ff * m * ref[2] + kp * _fal(ref[0] - est[0], a, eps) + kd * (ref[1] - est[1]) - rej * m * est[2]
    return min(max(u, -u_max), u_max)


def test_eso_and_pd_kernels_are_the_euler_step_and_the_saturated_law():
    assert OBSERVER_KERNEL_PARAMS == ("l1", "l2", "l3", "a", "eps", "m", "Ts")
    assert CONTROL_KERNEL_PARAMS == ("kp", "kd", "a", "eps", "m", "feedforward", "rejection", "u_max")
    fo, fc = observer_kernel("ax"), control_kernel("ax")
    assert (fo.name(), fc.name()) == ("ax_observer_kernel", "ax_control_kernel")
    assert fo.name_in() == ["xhat", "y", "u", "p"] and fo.name_out() == ["xhat_next"]
    assert fc.name_in() == ["ref", "est", "p"] and fc.name_out() == ["u"]
    rng = np.random.default_rng(3)
    for a in (1.0, 1 / 3, 0.6):
        po = [40.0, 600.0, 2000.0, a, 0.01, 0.0025, 1e-3]
        for _ in range(6):
            x, y, u = rng.normal(0, 0.05, 3), rng.normal(0, 0.05), rng.normal(0, 0.3)
            # the same double operations in the same order but for pow: 1e-13 relative
            np.testing.assert_allclose(fo(x, y, u, po).full().ravel(), _eso_step(x, y, u, po), rtol=1e-13, atol=1e-15)
        for u_max in (0.2, 5.0, math.inf):
            pc = [2.0, 0.015, a, 0.01, 0.0025, 1.0, 1.0, u_max]
            for _ in range(6):
                ref, est = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3) * [1, 1, 100]
                assert float(fc(ref, est, pc)) == pytest.approx(_pd(ref, est, pc), rel=1e-13, abs=1e-15)
    # the saturation acts on both sides
    pc = [2.0, 0.0, 1.0, 0.01, 0.0025, 0.0, 0.0, 0.3]
    assert float(fc([1, 0, 0], [0, 0, 0], pc)) == 0.3 and float(fc([-1, 0, 0], [0, 0, 0], pc)) == -0.3


def test_unused_parameters_are_cast_to_void_in_every_definition():
    src = ("static int f(const double** arg, double** res, long* iw) {\n  return 0;\n}\n"
           "CASADI_SYMBOL_EXPORT int g(void) {\n  return 1;\n}\n"
           "int h() {\n  return 2;\n}\n"
           "double k(double x, int *n) {\n  return x;\n}\n"
           "  y = q(a, b);\n")
    assert silence_unused_parameters(src) == (
        "static int f(const double** arg, double** res, long* iw) { (void)arg; (void)res; (void)iw;\n  return 0;\n}\n"
        "CASADI_SYMBOL_EXPORT int g(void) {\n  return 1;\n}\n"
        "int h() {\n  return 2;\n}\n"
        "double k(double x, int *n) { (void)x; (void)n;\n  return x;\n}\n"
        "  y = q(a, b);\n")


def test_generate_kernels_writes_the_prefixed_pair_and_reports_the_work_sizes(tmp_path):
    kc, kh, sizes = generate_kernels("ax", tmp_path)
    assert (kc, kh) == ("ax_kernels.c", "ax_kernels.h")
    fo, fc = observer_kernel("ax"), control_kernel("ax")
    assert sizes == {r: {"arg": f.sz_arg(), "res": f.sz_res(), "iw": f.sz_iw(), "w": f.sz_w()}
                     for r, f in (("OBS", fo), ("CTL", fc))}
    assert sizes["OBS"]["arg"] == 4 and sizes["CTL"]["arg"] == 3
    c = (tmp_path / kc).read_text()
    assert "casadi_real" in c and "#define casadi_real double" in c and "#define casadi_int long" in c
    assert re.search(r"int ax_observer_kernel\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
                     r"casadi_real\* w, int mem\) ?\{ \(void\)arg; \(void\)res; \(void\)iw; \(void\)w; \(void\)mem;", c)
    assert "#define CASADI_PREFIX(ID) ax__ ## ID" in c
    assert "ax_control_kernel" in (tmp_path / kh).read_text()
    # other functions: those are written, the work sizes are those of the first two
    x = ca.SX.sym("x")
    _, _, s2 = generate_kernels("ax", tmp_path, [fc, fo, ca.Function("ax_twice", [x], [2 * x])])
    assert s2["OBS"]["arg"] == 3 and s2["CTL"]["arg"] == 4
    assert "ax_twice" in (tmp_path / kh).read_text()
    # CasADi's own indent option: two spaces
    assert "\n  return 0;\n}" in (tmp_path / kc).read_text()


# ---------------------------------------------------------------------------------------------
# the kinds' layout, rules and kernels (pure Python)

@dataclasses.dataclass(frozen=True)
class _Four(ObserverKind):
    """Four decoupled states x' = -k·(x - y): stable, but Jury's criterion is written for 1 to 3."""

    k: float = 50.0
    STATES = ("q1", "q2", "q3", "q4")

    def rhs(self, xhat, y, u, p, sig):
        return -p[0] * (xhat - y)

    def estimates(self, xhat, y, p, sig):
        return xhat[0], ca.SX(0), ca.SX(0)


@dataclasses.dataclass(frozen=True)
class _Growing(ObserverKind):
    """x' = +k·x: unstable at rest, but its own stability() says fine (a kind that knows better)."""

    k: float = 10.0
    STATES = ("q",)

    def rhs(self, xhat, y, u, p, sig):
        return p[0] * xhat + 0 * y

    def estimates(self, xhat, y, p, sig):
        return xhat[0], ca.SX(0), ca.SX(0)

    def stability(self, Ts=0.0):
        return None


@dataclasses.dataclass(frozen=True)
class _TsNamed(ObserverKind):
    Ts: float = 1.0
    STATES = ("q",)


def test_law_owner_is_the_class_defining_law():
    assert kinds.law_owner(NPD) is PD and kinds.law_owner(PD) is PD and kinds.law_owner(PID) is PID


def test_layout_lists_parameters_states_and_signals_in_the_apis_order():
    lay = kinds.layout(LuGreKnown.known(SC.plant.friction), PID())
    assert lay.obs_params == ("k", "sigma0", "sigma1", "sigma2", "Fc", "Fs", "vs", "Ts")
    assert lay.ctl_params == ("kp", "ki", "kd", "m", "feedforward", "rejection", "u_max")
    assert (lay.obs_states, lay.ctl_states, lay.signals) == (("zhat",), ("xi",), ("v", "xr"))
    assert (lay.obs_label, lay.ctl_label) == ("lugre", "pid")
    none = kinds.layout(None, PD())
    assert (none.obs_params, none.obs_states, none.signals, none.obs_label) == (("Ts",), (), ("v", "x"), "none")
    with pytest.raises(ConfigError, match=re.escape("codegen: _TsNamed has a parameter named 'Ts', which the C API "
                                                    "adds itself; rename it")):
        kinds.layout(_TsNamed(), PD())
    umax = dataclasses.make_dataclass("UmaxPD", [("u_max", float, 1.0)], bases=(PD,), frozen=True)
    with pytest.raises(ConfigError, match=re.escape("codegen: UmaxPD has a parameter named 'u_max'")):
        kinds.layout(None, umax())


@dataclasses.dataclass(frozen=True)
class _WithSetting(_Growing):
    """A parameter k and a setting that is not a parameter (refused <= 0, not probed)."""

    scale: float = dataclasses.field(default=1.0, metadata={"param": False})

    def __post_init__(self):
        if self.scale <= 0 or self.k < 0:
            raise ValueError("scale > 0 and k >= 0")


def test_sign_rules_probe_each_parameter_at_zero_and_minus_one():
    assert kinds.sign_rules(_WithSetting()) == {"k": ">=0"}
    assert kinds.c_field("k_1", "x") == "k_1"
    for bad in ("int", "a b", "1k"):
        with pytest.raises(ConfigError, match=re.escape(f"codegen: where {bad!r} cannot be a C struct field")):
            kinds.c_field(bad, "where")
    assert kinds.sign_rules(PD()) == {"kp": ">0", "kd": ">=0", "a": ">0", "eps": ">0", "m": ">0",
                                      "feedforward": "flag", "rejection": "flag"}
    assert kinds.sign_rules(LuGreKnown.known(SC.plant.friction)) == {
        "k": ">=0", "sigma0": ">0", "sigma1": ">=0", "sigma2": ">=0", "Fc": ">0", "Fs": ">0", "vs": ">0"}
    assert kinds.sign_rules(_Growing()) == {}                  # no rule the probe can see: any finite k
    assert kinds.sign_rules(TrueStates()) == {}


def test_jury_margins_are_the_closed_form_conditions():
    assert np.allclose(ca.evalf(ca.vertcat(*kinds.jury_margins(ca.DM([[0.5]])))).full().ravel(), [0.5, 1.5])
    A = np.array([[0.5, 0.2], [-0.1, 0.3]])
    tr, det = np.trace(A), np.linalg.det(A)
    got = ca.evalf(ca.vertcat(*kinds.jury_margins(ca.DM(A)))).full().ravel()
    np.testing.assert_allclose(got, [1 - det, 1 + det, 1 - tr + det, 1 + tr + det], rtol=1e-14)
    A = np.array([[0.2, 0.1, -0.3], [0.05, -0.4, 0.2], [0.3, 0.1, 0.5]])
    a2, a1, a0 = np.poly(A)[1:]                         # z^3 + a2 z^2 + a1 z + a0
    got = ca.evalf(ca.vertcat(*kinds.jury_margins(ca.DM(A)))).full().ravel()
    want = [1 + a2 + a1 + a0, 1 - a2 + a1 - a0, 1 - a0, 1 + a0, 1 - a0 * a0 - abs(a0 * a2 - a1)]
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-15)      # np.poly: eigenvalues, rounding only


def _num_jac(fun, x0, h=1e-6):
    """Central differences of fun (a vector of numbers) at x0: second order, error ~h² ≈ 1e-12."""
    cols = []
    for i in range(len(x0)):
        d = np.zeros(len(x0))
        d[i] = h
        cols.append((np.asarray(fun(x0 + d), float).ravel() - np.asarray(fun(x0 - d), float).ravel()) / (2 * h))
    return np.column_stack(cols)


def test_init_kernel_is_minus_j_inverse_b_times_y0_or_zero_when_j_is_singular():
    dob = observer_kind("dob")()
    fn, follows = kinds.init_kernel("ax", kinds.layout(dob, PD()))
    assert follows and fn.name() == "ax_init_kernel" and fn.name_in() == ["y0", "p"]
    sig = SimpleNamespace(**{s: 0.0 for s in SIGNAL_NAMES})
    p = ca.DM(dob.vector())
    rhs = lambda x, y: np.asarray(ca.evalf(ca.DM(dob.rhs(ca.DM(x), ca.DM(y), 0.0, p, sig)))).ravel()
    J = _num_jac(lambda x: rhs(x, 0.0), np.zeros(2))
    B = _num_jac(lambda y: rhs(np.zeros(2), y[0]), np.zeros(1))
    want = -np.linalg.solve(J, B).ravel() * 0.25
    got = np.asarray(fn(0.25, np.r_[dob.vector(), 1e-4])).ravel()
    # the rhs is linear: central differences are exact up to rounding of ~1e-16/h relative
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-12)
    lugre = LuGreKnown.known(SC.plant.friction)          # ∂rhs/∂ẑ = 0 at rest: no rest state that follows y
    fl, fol = kinds.init_kernel("ax", kinds.layout(lugre, PD()))
    assert not fol and float(fl(0.25, np.r_[lugre.vector(), 1e-4])) == 0.0
    fn0, fol0 = kinds.init_kernel("ax", kinds.layout(None, PD()))
    assert not fol0 and fn0.size1_out(0) == 0


def test_check_kernel_is_declared_margins_else_jury_at_rest_for_one_to_three_states():
    lugre = LuGreKnown.known(SC.plant.friction)
    assert kinds.check_kernel("ax", kinds.layout(lugre, PD())).size1_out(0) == 0    # declares [] (always stable)
    assert kinds.check_kernel("ax", kinds.layout(None, PD())) is None                   # no state
    assert kinds.check_kernel("ax", kinds.layout(_Four(), PD())) is None               # 4 states
    dob = observer_kind("dob")()
    lay = kinds.layout(dob, PD())
    fn = kinds.check_kernel("ax", lay)
    assert fn.name() == "ax_check_kernel" and fn.size1_out(0) == 4                     # 2 states: 4 conditions
    sig = SimpleNamespace(**{s: 0.0 for s in SIGNAL_NAMES})
    for Ts in (1e-4, 3e-3, 2e-2):
        step = lambda x: np.asarray(ca.evalf(ca.DM(dob.step(ca.DM(x), 0.0, 0.0, ca.DM(dob.vector()), Ts, sig))))
        A = _num_jac(step, np.zeros(2))
        tr, det = np.trace(A), np.linalg.det(A)
        got = np.asarray(fn(np.r_[dob.vector(), Ts])).ravel()
        np.testing.assert_allclose(got, [1 - det, 1 + det, 1 - tr + det, 1 + tr + det], rtol=1e-6, atol=1e-9)
        assert kinds.check_applies(fn, lay, Ts) == (dob.stability(Ts) is None) == bool(np.all(got > 0))
    assert kinds.check_kernel("ax", kinds.layout(observer_kind("ladrc")(), PD())).size1_out(0) == 5   # 3 states
    one = kinds.check_kernel("ax", kinds.layout(_Undeclared(), PD()))     # 1 state: z = 1 - k·Ts
    for Ts in (1e-3, 0.019, 0.021):
        z = 1 - 100.0 * Ts
        np.testing.assert_allclose(np.asarray(one([100.0, Ts])).ravel(), [1 - z, 1 + z], rtol=1e-14)


def test_kernel_functions_report_init_following_and_declared_margins():
    k = kinds.kernel_functions("ax", kinds.layout(observer_kind("dob")(), PD()), 1e-4)
    assert set(k) == {"observer", "control", "init", "check", "init_follows", "margins_declared"}
    assert k["init_follows"] is True and k["margins_declared"] is False and k["check"].size1_out(0) == 4
    k = kinds.kernel_functions("ax", kinds.layout(LuGreKnown.known(SC.plant.friction), PID()), 1e-4)
    assert k["init_follows"] is False and k["margins_declared"] is True and k["check"].size1_out(0) == 0
    assert [f.name() for f in (k["observer"], k["control"])] == ["ax_observer_kernel", "ax_control_kernel"]
    assert k["observer"].name_in() == ["xhat", "y", "u", "sig", "p"] and k["observer"].name_out() == ["xhat_next", "est"]
    assert k["control"].name_in() == ["ref", "est", "xc", "p", "Ts"] and k["control"].name_out() == ["u", "xc_next"]
    # Jury at rest fails where the kind's own stability() passes: no check in C
    assert kinds.kernel_functions("ax", kinds.layout(_Growing(), PD()), 1e-4)["check"] is None
    assert kinds.kernel_functions("ax", kinds.layout(None, PD()), 1e-4)["check"] is None


@dataclasses.dataclass(frozen=True)
class _PyLaw(PD):
    """A PD whose law branches in Python on the type of its input: on symbols it is 0."""

    def law(self, ref, est, p, xc):
        return p[0] * (ref[0] - est[0]) if isinstance(ref, ca.DM) else ca.SX(0)


@dataclasses.dataclass(frozen=True)
class _Raising(PD):
    def law(self, ref, est, p, xc):
        raise TypeError("no symbols here\nsecond line")


def test_a_kind_wrong_or_failing_on_symbols_is_a_config_error_naming_the_method():
    lay = kinds.layout(None, _PyLaw())
    with pytest.raises(ConfigError, match=r"controller kind 'pd' is not CasADi-expressible: its law on "
                                          r"CasADi symbols differs from its law on numbers \(\[0\.\] vs \[-?\d"):
        kinds.kernel_functions("ax", lay, 1e-4)
    with pytest.raises(ConfigError, match=r"is not CasADi-expressible \(its methods fail on CasADi symbols\): "
                                          r"TypeError: no symbols here$"):
        kinds.kernel_functions("ax", kinds.layout(None, _Raising()), 1e-4)


# ---------------------------------------------------------------------------------------------
# which cases a folder holds, and generate's refusals

def test_codegen_cases_holds_the_observer_cases_and_defaults_to_the_first_rejecting_one():
    cases, default, lay = codegen_cases(SC, None)
    assert [c.name for c in cases] == [c.name for c in ESO_CASES] and default == "pd_lin_rej" and lay is None
    cases, default, _ = codegen_cases(SC, "npd_lin_rej")
    assert len(cases) == 6 and default == "npd_lin_rej"
    no_rej = _scenario([c for c in ESO_CASES if not c.rejection])
    assert codegen_cases(no_rej, None)[1] == "pd_lin"                        # none rejects: the first
    names = [c.name for c in ESO_CASES]
    with pytest.raises(ConfigError, match=re.escape(f"codegen --case = 'pd_true' is invalid: must be one of {names} "
                                                    "(cases with an observer)")):
        codegen_cases(SC, "pd_true")
    only_true = _scenario([SC.case("pd_true")])
    with pytest.raises(ConfigError, match=re.escape("must be one of ['pd_true'] (cases)")):
        codegen_cases(only_true, "x")
    cases, default, lay = codegen_cases(only_true, None)
    assert [c.name for c in cases] == ["pd_true"] and lay.obs_label == "none" and lay.signals == ("v", "x")


def test_mixed_kinds_list_each_group_and_a_case_picks_its_group():
    dob = observer_kind("dob")()
    sc = _scenario([SC.case("pd_lin"), SC.case("npd_nl_rej"), Case(name="d1", controller=PD(), observer=dob),
                    Case(name="d2", controller=NPD(), observer=dob), Case(name="d3", controller=PID(), observer=dob)])
    with pytest.raises(ConfigError, match=re.escape(
            "(eso, pd): pd_lin, npd_nl_rej; (dob, pd): d1, d2; (dob, pid): d3); pass --case NAME")):
        codegen_cases(sc, None)
    true_only = _scenario([SC.case("pd_true"), Case(name="q", controller=PID(rejection=False), observer=None)])
    with pytest.raises(ConfigError, match=re.escape("((none, pd): pd_true; (none, pid): q)")):
        codegen_cases(true_only, None)
    cases, default, lay = codegen_cases(sc, "d2")
    assert [c.name for c in cases] == ["d1", "d2"] and default == "d2" and lay.obs_label == "dob"
    cases, _, lay = codegen_cases(sc, "npd_nl_rej")
    assert [c.name for c in cases] == ["pd_lin", "npd_nl_rej"] and lay is None


def test_default_params_are_the_c_structs_fields_in_order():
    c = SC.case("npd_nl_rej")
    sc = dataclasses.replace(SC, actuator=dataclasses.replace(SC.actuator, u_max=0.7))
    o, k = c.observer, c.controller
    assert default_params(sc, c, 2e-4) == ([o.l1, o.l2, o.l3, o.a, o.eps, o.m, 2e-4],
                                           [k.kp, k.kd, k.a, k.eps, k.m, 1.0, 1.0, 0.7])
    assert default_params(sc, SC.case("pd_lin"), 1e-3)[1][6] == 0.0          # no rejection


def test_generate_refuses_bad_targets_and_options_before_writing(tmp_path):
    sc = _scenario([SC.case("pd_lin_rej")])
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match=re.escape(f"codegen --out = {str(tmp_path / 'f')!r} is a file; give a folder")):
        generate(sc, tmp_path / "f")
    with pytest.raises(ConfigError, match=re.escape(f"codegen --out = {str(tmp_path)!r} is not empty; pass --force")):
        generate(sc, tmp_path)
    for kw, msg in [({"prefix": "9ax"}, "codegen --prefix = '9ax' is invalid: must be a C identifier"),
                    ({"prefix": "a-b"}, "codegen --prefix = 'a-b' is invalid"),
                    ({"real": "half"}, "codegen --real = 'half'"), ({"fal": "x"}, "codegen --fal = 'x'"),
                    ({"default_case": "nope"}, "codegen --case = 'nope'"),
                    ({"Ts": 0.05}, "sampling.Ts = 0.05 s makes the euler observer unstable")]:
        with pytest.raises(ConfigError, match=re.escape(msg)):
            generate(sc, tmp_path / "new", **kw)
        assert not (tmp_path / "new").exists()
    dob = _scenario([Case(name="k", controller=PD(), observer=observer_kind("dob")())], name="kinds")
    with pytest.raises(ConfigError, match=re.escape(
            "codegen --real = 'float' is invalid for observer kind 'dob' with controller kind 'pd': their C is "
            "CasADi-generated in double")):
        generate(dob, tmp_path / "new", real="float")
    lad = _scenario([Case(name="k", controller=PD(), observer=observer_kind("ladrc")())], name="kinds")
    with pytest.raises(ConfigError, match=re.escape(
            "case 'k': codegen at Ts = 0.02 s: observer 'ladrc' is unstable: at Ts = 0.02 s the LADRC observer's")):
        generate(lad, tmp_path / "new", Ts=0.02)
    pid = _scenario([Case(name="q", controller=PID(rejection=False), observer=None)], name="kinds")
    with pytest.raises(ConfigError, match=re.escape("case 'q': codegen at Ts = 0.5 s: controller 'pid' is unstable: ")):
        generate(pid, tmp_path / "new", Ts=0.5)
    assert not (tmp_path / "new").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["f"]


def test_sample_time_is_the_argument_else_the_scenarios_else_1e_4(tmp_path):
    from frictionlab.scenario import Sampling

    base = _scenario([SC.case("pd_lin_rej")], sampling=None)
    assert generate(base, tmp_path / "a")["Ts"] == DEFAULT_TS == 1e-4
    assert generate(dataclasses.replace(base, sampling=Sampling(Ts=5e-4)), tmp_path / "b")["Ts"] == 5e-4
    assert generate(dataclasses.replace(base, sampling=Sampling(Ts=5e-4)), tmp_path / "c", Ts=2e-4)["Ts"] == 2e-4
    assert "0.0005" in (tmp_path / "b" / "paper.c").read_text().split("CASES[]")[1].split("};")[0]
    kb = _scenario([Case(name="k", controller=PD(), observer=observer_kind("dob")())], name="kinds", sampling=None)
    assert generate(kb, tmp_path / "d")["Ts"] == 1e-4
    assert generate(dataclasses.replace(kb, sampling=Sampling(Ts=2e-4)), tmp_path / "e")["Ts"] == 2e-4


# ---------------------------------------------------------------------------------------------
# the ESO / PD API compiled

class _EsoApi:
    """``P.c`` through ctypes: a P_state is 3 reals, a P_params 7 + 8 reals (templates.py)."""

    def __init__(self, lib, P, real):
        self.lib, self.P = lib, P
        self.ct = ctypes.c_float if real == "float" else ctypes.c_double
        self.dt = np.float32 if real == "float" else np.float64
        pr = ctypes.POINTER(self.ct)
        self.fn("step").argtypes = [pr, pr, self.ct, self.ct, pr]
        self.fn("control").argtypes = [pr, pr, self.ct, self.ct, self.ct]
        self.fn("control").restype = self.ct
        self.fn("friction_estimate").argtypes = [pr, pr]
        self.fn("friction_estimate").restype = self.ct
        self.fn("init").argtypes = [pr, pr, self.ct]
        self.fn("params_default").argtypes = [pr, ctypes.c_char_p]
        self.fn("check_params").argtypes = [pr]
        self.fn("case_name").restype = ctypes.c_char_p

    def fn(self, name):
        return getattr(self.lib, f"{self.P}_{name}")

    def ptr(self, a):
        return a.ctypes.data_as(ctypes.POINTER(self.ct))

    def defaults(self, name):
        p = np.full(15, -7.0, dtype=self.dt)
        rc = self.fn("params_default")(self.ptr(p), None if name is None else name.encode())
        return rc, p

    def check(self, p):
        return self.fn("check_params")(self.ptr(np.ascontiguousarray(p, dtype=self.dt)))


def _eso_build(tmp_path, cases, **kw):
    out = tmp_path / "c"
    info = generate(_scenario(cases), out, **kw)
    return info, out, _EsoApi(_lib(out, out / f"{info['prefix']}.c"), info["prefix"], info["real"])


@needs_cc
def test_eso_api_case_table_is_the_scenarios_defaults(tmp_path):
    sc = dataclasses.replace(_scenario(SC.cases), actuator=dataclasses.replace(SC.actuator, u_max=0.45))
    out = tmp_path / "c"
    info = generate(sc, out, Ts=2e-4, prefix="Ax_1")
    assert info == {"prefix": "Ax_1", "files": sorted(["Ax_1_kernels.c", "Ax_1_kernels.h", "Ax_1_fal.h", "Ax_1.h",
                                                       "Ax_1.c", "example_client.c", "bench.c", "Makefile", "README.md"]),
                    "casadi": info["casadi"], "default_case": "pd_lin_rej", "Ts": 2e-4, "real": "double",
                    "fal": "specialised", "specialised": [1.0, 1 / 3]}
    assert sorted(p.name for p in out.iterdir()) == sorted([*info["files"], "casadi"])
    api = _EsoApi(_lib(out, out / "Ax_1.c"), "Ax_1", "double")
    names = [c.name for c in ESO_CASES]
    assert api.fn("n_cases")() == 6
    assert [api.fn("case_name")(i).decode() for i in range(6)] == names
    assert api.fn("case_name")(-1) is None and api.fn("case_name")(6) is None
    for c in ESO_CASES:
        rc, p = api.defaults(c.name)
        po, pc = default_params(sc, c, 2e-4)
        assert rc == 0 and p.tolist() == po + pc                      # the literals are the doubles exactly
    assert api.defaults(None)[1].tolist() == sum(default_params(sc, sc.case("pd_lin_rej"), 2e-4), [])
    rc, p = api.defaults("pd_true")
    assert rc == -1 and np.all(p == -7.0)                             # untouched
    text = (out / "Ax_1.c").read_text()
    assert f"char name[{len('npd_lin_rej') + 1}];" in text            # the longest name and its NUL
    assert f"#define AX_1_API_VERSION {API_VERSION}" in (out / "Ax_1.h").read_text() and API_VERSION == 1
    assert '#include "Ax_1_fal.h"' in text and "#ifndef AX_1_FAL_H" in (out / "Ax_1_fal.h").read_text()


# (field index 0-based in the params vector, bad values, allowed values): templates.SOURCE's checks
ESO_FIELDS = [(0, [0, -1], [1e-30]), (1, [0, -5], [1e-30]), (2, [0, -5], [1e-30]),
              (3, [0, -0.5, 1.0000001], [1, 1e-9]), (4, [0, -0.01], [1e-12]), (5, [0, -1], [1e-9]),
              (6, [0, -1e-4], [1e-9]), (7, [0, -2], [1e-9]), (8, [-1e-12, -1], [0]), (9, [0, 2], [1, 1e-3]),
              (10, [0, -1], [1e-12]), (11, [0, -1], [1e-9]), (12, [0.5, 2, -1], [0, 1]), (13, [0.5, 2, -1], [0, 1]),
              (14, [0, -0.3], [math.inf, 1e-9])]


@needs_cc
@pytest.mark.parametrize("real", ["double", "float"])
def test_eso_check_params_returns_the_first_bad_fields_1_based_index(tmp_path, real):
    _, _, api = _eso_build(tmp_path, [SC.case("pd_lin_rej")], Ts=1e-3, real=real)
    rc, p0 = api.defaults(None)
    assert rc == 0 and api.check(p0) == 0
    for i, bad, good in ESO_FIELDS:
        for v in [*bad, math.nan]:
            p = p0.copy()
            p[i] = v
            assert api.check(p) == i + 1, (i, v)
        for v in good:
            p = p0.copy()
            p[i] = v
            assert api.check(p) == 0, (i, v)
    p = p0.copy()
    p[[2, 9]] = 0                                                     # two bad fields: the first one's index
    assert api.check(p) == 3


def _eso_inputs(rng, n):
    """States, measurements, torques, references: errors of both signs, inside and outside eps."""
    for k in range(n):
        scale = 10 ** rng.uniform(-4, -0.5)
        x = rng.normal(0, scale, 3) * [1, 10, 1000]
        yield x, x[0] + rng.choice([-1, 1]) * scale * rng.uniform(0.01, 3), rng.normal(0, 0.3), \
            rng.normal(0, scale, 3) * [1, 10, 100] + [x[0], 0, 0]


@needs_cc
@pytest.mark.parametrize("fal", ["specialised", "generic"])
def test_eso_step_control_and_friction_estimate_are_the_closed_forms_in_double(tmp_path, fal):
    cases = [SC.case("pd_lin_rej"), SC.case("npd_nl_rej")]            # a = 1 and a = 1/3
    info, out, api = _eso_build(tmp_path, cases, Ts=1e-3, fal=fal)
    assert info["specialised"] == ([1.0, 1 / 3] if fal == "specialised" else [])
    rng = np.random.default_rng(11)
    _, p0 = api.defaults("npd_nl_rej")
    for a_o, a_c, eps in [(1.0, 1.0, 0.01), (1 / 3, 1 / 3, 0.01), (0.6, 0.45, 0.02), (1 / 3, 1.0, 1e-310)]:
        p = p0.copy()
        p[[3, 4, 9, 10]] = a_o, eps, a_c, eps                         # eps 1e-310: subnormal, the pow path
        p[14] = 0.4
        po, pc = p[:7], p[7:]
        for x, y, u, ref in _eso_inputs(rng, 25):
            s = np.array(x, dtype=float)
            nxt = np.zeros(3)
            assert api.fn("step")(api.ptr(s), api.ptr(p), y, u, api.ptr(nxt)) == 0
            # the pow-free x^(-2/3) is within 2 ulp of pow, and a handful of operations follow:
            # 1e-13 relative to the largest term of each sum
            want = _eso_step(x, y, u, po)
            terms = np.abs(x) + po[6] * np.abs(np.array([x[1], u / po[5] + x[2], 0])) + np.abs(want)
            np.testing.assert_allclose(nxt, want, rtol=0, atol=1e-13 * terms.max())
            uc = api.fn("control")(api.ptr(s), api.ptr(p), *ref)
            assert uc == pytest.approx(_pd(ref, x, pc), rel=1e-12, abs=1e-14)
            assert api.fn("friction_estimate")(api.ptr(s), api.ptr(p)) == -po[5] * x[2]
        # the torque limit on both sides
        s = np.zeros(3)
        assert api.fn("control")(api.ptr(s), api.ptr(p), 10.0, 0.0, 0.0) == 0.4
        assert api.fn("control")(api.ptr(s), api.ptr(p), -10.0, 0.0, 0.0) == -0.4
    s = np.array([1.0, 2.0, 3.0])
    assert api.fn("init")(api.ptr(s), api.ptr(p0), 0.125) == 0 and s.tolist() == [0.125, 0.0, 0.0]


def _eso_step32(x, y, u, po):
    """The float API's step in float arithmetic, CasADi's order of operations (templates.SOURCE)."""
    f = np.float32
    l1, l2, l3, a, eps, m, Ts = (f(v) for v in po)
    x = x.astype(f)
    e = f(x[0] - f(y))
    g = e * np.maximum(np.abs(e), eps) ** f(a - f(1))
    return np.array([x[0] + Ts * (x[1] - l1 * g), x[1] + Ts * (f(u) / m + x[2] - l2 * g), x[2] + Ts * (-l3 * g)], f)


@needs_cc
@pytest.mark.parametrize("fal", ["specialised", "generic"])
def test_float_api_holds_float_defaults_and_steps_in_float(tmp_path, fal):
    cases = [SC.case("pd_lin_rej"), SC.case("npd_nl_rej")]
    info, out, api = _eso_build(tmp_path, cases, Ts=1e-3, real="float", fal=fal)
    assert info["real"] == "float" and info["fal"] == fal
    rc, p = api.defaults("npd_nl_rej")
    want = np.array(sum(default_params(_scenario(cases), SC.case("npd_nl_rej"), 1e-3), []), dtype=np.float32)
    assert rc == 0 and p.tolist() == want.tolist()                    # rounded to float once, u_max = HUGE_VALF
    assert math.isinf(p[14])
    h = (out / f"{info['prefix']}.h").read_text()
    assert "typedef struct {\n  float xhat;" in h and "(HUGE_VALF: no limit)" in h
    assert "0.0010000000474974513f" in (out / f"{info['prefix']}.c").read_text()      # Ts as a float literal
    rng = np.random.default_rng(5)
    for x, y, u, ref in _eso_inputs(rng, 40):
        s = np.array(x, dtype=np.float32)
        nxt = np.zeros(3, np.float32)
        api.fn("step")(api.ptr(s), api.ptr(p), float(np.float32(y)), float(np.float32(u)), api.ptr(nxt))
        w = _eso_step32(s, np.float32(y), np.float32(u), p[:7])
        # float: the C gain (pow-free or powf) and numpy's differ by a few float ulp (6e-8 each),
        # carried through one Euler step: 2e-6 relative to the step's largest term
        terms = np.abs(s.astype(float)).max() + np.abs(w.astype(float)).max()
        np.testing.assert_allclose(nxt.astype(float), w.astype(float), rtol=0, atol=2e-6 * terms)


@needs_cc
def test_eso_folder_texts_name_the_fal_choice_and_list_every_casadi_file(tmp_path):
    out = tmp_path / "c"
    info = generate(_scenario([SC.case("pd_lin_rej"), SC.case("npd_nl_rej")]), out, Ts=1e-3)
    h, mk, rd = ((out / n).read_text() for n in ("paper.h", "Makefile", "README.md"))
    assert "fal: pow-free fal for a = 1, 1/3, pow otherwise." in h
    assert "Real type: double" in h and "(HUGE_VAL: no limit)" in h
    assert "OBJS = paper.o\n" in mk and "%.o: %.c paper.h paper_fal.h paper_kernels.h\n" in mk
    lines = [ln for ln in rd.split("## Serialised functions")[1].splitlines() if ln.startswith("- `casadi/")]
    assert [ln.split("`")[1] for ln in lines] == [f"casadi/{n}" for n in export_order(info)]
    assert len(lines) == len(info["casadi"]) == 7 + 2 * 2        # 7 shared, 2 per case
    assert "Cases with defaults: pd_lin_rej, npd_nl_rej." in rd
    g = generate(_scenario([SC.case("pd_lin_rej")]), tmp_path / "g", Ts=1e-3, fal="generic")
    assert g["specialised"] == [] and "fal: generic pow." in (tmp_path / "g" / "paper.h").read_text()
    one = generate(_scenario([SC.case("npd_nl_rej")]), tmp_path / "t", Ts=1e-3)
    assert one["specialised"] == [1 / 3]
    assert "fal: pow-free fal for a = 1/3, pow otherwise." in (tmp_path / "t" / "paper.h").read_text()
    # the bench runs: the build line names the real type and the fal mode
    b = _exe(tmp_path / "t", "bench", tmp_path / "t" / "bench.c", tmp_path / "t" / "paper.c")
    r = subprocess.run([str(b), "npd_nl_rej", "2000"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0 and r.stdout.splitlines()[:2] == ["case npd_nl_rej", "build double_specialised"]


def export_order(info):
    """The README lists the casadi files in the order export_casadi wrote them."""
    fixed = ["plant.casadi", "eso.casadi", "observer_step_euler.casadi", "observer_step_zoh.casadi", "control.casadi",
             "observer_kernel.casadi", "control_kernel.casadi"]
    per_case = [n for c in ("pd_lin_rej", "npd_nl_rej") for n in (f"closed_loop_{c}.casadi", f"sample_step_{c}.casadi")]
    assert sorted(fixed + per_case) == info["casadi"]
    return fixed + per_case


# ---------------------------------------------------------------------------------------------
# the kinds' API compiled

U_MAX = 0.5            # N m: the saturation acts on some of the drawn inputs
KIND_TS = 1e-4
KIND_PAIRS = [("none", "pd"), ("lugre", "pid"), ("dob", "ladrc"), ("ladrc", "npd"), ("feedforward", "pd")]


def _kind_obs(name):
    if name == "none":
        return None
    return LuGreKnown.known(SC.plant.friction) if name == "lugre" else observer_kind(name)()


def _kind_ctl(name):
    cls = controller_kind(name)
    return cls(rejection=False) if "rejection" in cls.param_names() else cls()


def _kind_scenario(o, c):
    """Two cases of one kind pair: the second with a 1.5 times larger first controller parameter."""
    ctl = _kind_ctl(c)
    first = ctl.param_names()[0]
    cases = (Case(name="k", controller=ctl, observer=_kind_obs(o)),
             Case(name="k_stiff", controller=dataclasses.replace(ctl, **{first: 1.5 * getattr(ctl, first)}),
                  observer=_kind_obs(o)))
    return dataclasses.replace(SC, name="Kinds Test", cases=cases, sampling=None,
                               actuator=dataclasses.replace(SC.actuator, u_max=U_MAX))


class _KindApi:
    """The kinds' API through ctypes: every struct is a run of doubles (kind_templates.py)."""

    def __init__(self, out, info, sc):
        P = self.P = info["prefix"]
        self.lib = _lib(out, out / f"{P}.c", out / f"{P}_kernels.c")
        self.case = sc.cases[0]
        self.lay = kinds.layout(self.case.observer, self.case.controller)
        self.obs = self.case.observer or TrueStates()
        self.ctl = self.case.controller
        self.no, self.nc, self.ns = len(self.lay.obs_states), len(self.lay.ctl_states), len(self.lay.signals)
        self.npo, self.npc = len(self.lay.obs_params), len(self.lay.ctl_params)
        d, pd = ctypes.c_double, ctypes.POINTER(ctypes.c_double)
        self.fn("step").argtypes = [pd, pd, d, d, *([d] * self.ns), pd]
        self.fn("control").argtypes = [pd, pd, d, d, d, pd]
        self.fn("control").restype = d
        self.fn("friction_estimate").argtypes = [pd, pd]
        self.fn("friction_estimate").restype = d
        self.fn("init").argtypes = [pd, pd, d]
        self.fn("check_params").argtypes = [pd]
        self.fn("params_default").argtypes = [pd, ctypes.c_char_p]
        self.fn("case_name").restype = ctypes.c_char_p

    def fn(self, name):
        return getattr(self.lib, f"{self.P}_{name}")

    @staticmethod
    def ptr(a):
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def state(self):
        return np.zeros(self.no + self.nc + 3)

    def defaults(self, name=None):
        p = np.full(self.npo + self.npc, -7.0)
        return self.fn("params_default")(self.ptr(p), None if name is None else name.encode()), p

    def check(self, p):
        return self.fn("check_params")(self.ptr(np.ascontiguousarray(p, dtype=float)))


def _kind_build(tmp_path, pair):
    sc = _kind_scenario(*pair)
    out = tmp_path / "c"
    info = generate(sc, out, Ts=KIND_TS)
    return sc, out, info, _KindApi(out, info, sc)


def _ids(p):
    return f"{p[0]}-{p[1]}"


@needs_cc
@pytest.mark.parametrize("pair", KIND_PAIRS, ids=_ids)
def test_kind_api_case_table_is_the_kinds_vectors_then_ts_and_u_max(tmp_path, pair):
    sc, out, info, api = _kind_build(tmp_path, pair)
    P = "kinds_test"
    assert info == {"prefix": P, "files": sorted([f"{P}_kernels.c", f"{P}_kernels.h", f"{P}.h", f"{P}.c",
                                                  "example_client.c", "bench.c", "Makefile", "README.md"]),
                    "casadi": sorted(["plant.casadi", "observer_kernel.casadi", "control_kernel.casadi",
                                      "init_kernel.casadi", "closed_loop_k.casadi", "sample_step_k.casadi",
                                      "closed_loop_k_stiff.casadi", "sample_step_k_stiff.casadi"]),
                    "default_case": "k", "Ts": KIND_TS, "real": "double", "fal": "specialised", "specialised": [],
                    "observer_kind": pair[0], "controller_kind": pair[1]}
    assert api.fn("n_cases")() == 2
    assert [api.fn("case_name")(i) for i in (-1, 0, 1, 2)] == [None, b"k", b"k_stiff", None]
    for c in sc.cases:
        rc, p = api.defaults(c.name)
        o = c.observer or TrueStates()
        assert rc == 0 and p.tolist() == [*o.vector(), KIND_TS, *c.controller.vector(), U_MAX]
    assert api.defaults(None)[1].tolist() == api.defaults("k")[1].tolist()
    rc, p = api.defaults("K")
    assert rc == -1 and np.all(p == -7.0)
    assert f"char name[{len('k_stiff') + 1}];" in (out / f"{P}.c").read_text()


def _rule_values(rule):
    """(values that must be refused, values that must pass this field's own check)."""
    return {">0": ([0.0, -1.0, math.inf], [1e-3]), ">=0": ([-1e-12, -1.0, math.inf], [0.0]),
            "flag": ([0.5, 2.0, -1.0], [0.0, 1.0]), "finite": ([math.inf, -math.inf], [1e3, -1e3]),
            "<=inf": ([0.0, -1.0], [math.inf, 1e-9])}[rule]


@needs_cc
@pytest.mark.parametrize("pair", KIND_PAIRS, ids=_ids)
def test_kind_check_params_refuses_each_field_by_its_rule_and_an_unstable_step(tmp_path, pair):
    sc, out, info, api = _kind_build(tmp_path, pair)
    nf = api.npo + api.npc
    assert f"#define KINDS_TEST_CHECK_UNSTABLE {nf + 1}\n" in (out / "kinds_test.h").read_text()
    rc, p0 = api.defaults()
    assert api.check(p0) == 0
    rules = {**{("o", n): r for n, r in kinds.sign_rules(api.obs).items()},
             **{("c", n): r for n, r in kinds.sign_rules(api.ctl).items()}, ("o", "Ts"): ">0", ("c", "u_max"): "<=inf"}
    for i, n in enumerate((*api.lay.obs_params, *api.lay.ctl_params)):
        rule = rules.get(("o" if i < api.npo else "c", n), "finite")
        bad, good = _rule_values(rule)
        for v in [*bad, math.nan]:
            p = p0.copy()
            p[i] = v
            assert api.check(p) == i + 1, (n, rule, v)
        for v in good:
            p = p0.copy()
            p[i] = v
            assert api.check(p) != i + 1, (n, rule, v)      # a later field or the stability may still refuse
    # the stability check at run-time Ts: the kind's own verdict where C checks it
    k = kinds.kernel_functions("t", api.lay, KIND_TS)
    checked = k["check"] is not None and k["check"].size1_out(0) > 0
    its = api.lay.obs_params.index("Ts")
    for Ts in (1e-4, 2e-3, 6e-3, 1.2e-2, 1.4e-2, 3e-2, 0.2):
        p = p0.copy()
        p[its] = Ts
        unstable = checked and api.obs.stability(Ts) is not None
        assert api.check(p) == (nf + 1 if unstable else 0), Ts
    if pair[0] == "ladrc":                                   # wo·Ts = 150·Ts >= 2 is unstable: the boundary
        assert checked and api.check(np.r_[p0[:its], 2 / 150 * 0.999, p0[its + 1:]]) == 0
        assert api.check(np.r_[p0[:its], 2 / 150 * 1.001, p0[its + 1:]]) == nf + 1


def _py_observer(api, xh, y, u, sig, p):
    """The observer kind's own step and estimates on numbers: (x̂ next, estimates, estimates as DM)."""
    po = p[:api.npo]
    ns = SimpleNamespace(**{s: ca.DM(sig.get(s, 0.0)) for s in SIGNAL_NAMES})
    Ts = po[-1]
    nxt = ca.DM(api.obs.step(ca.DM(xh), ca.DM(y), ca.DM(u), ca.DM(po[:-1]), Ts, ns))
    est = ca.vertcat(*(ca.DM(e) for e in api.obs.estimates(nxt, ca.DM(y), ca.DM(po[:-1]), ns)))
    return nxt.full().ravel(), est.full().ravel(), est


def _close(a, b):
    # C (CasADi's generated kernels) and CasADi's DM arithmetic run the same double operations, in
    # an order that may differ in places: 1e-12 relative to each vector's magnitude
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    assert a.shape == b.shape and np.all(np.abs(a - b) <= 1e-12 * np.max(np.abs(b), initial=1.0)), (a, b)


@needs_cc
@pytest.mark.parametrize("pair", KIND_PAIRS, ids=_ids)
def test_kind_init_step_and_control_are_the_kinds_methods(tmp_path, pair):
    sc, out, info, api = _kind_build(tmp_path, pair)
    rc, p = api.defaults()
    no, nc = api.no, api.nc
    k = kinds.kernel_functions("t", api.lay, KIND_TS)
    s = np.full(no + nc + 3, 9.0)
    assert api.fn("init")(api.ptr(s), api.ptr(p), 0.3) == 0
    x0 = np.asarray(k["init"](0.3, p[:api.npo])).ravel() if no else np.zeros(0)
    _close(s[:no], x0)
    assert s[no:].tolist() == [0.0] * nc + [0.3, 0.0, 0.0]
    if k["init_follows"]:
        assert np.any(x0 != 0)                          # the rest state moves with y0
    rng = np.random.default_rng(7)
    for sgn in (1, -1, 1, -1):
        xh, xc = 0.02 * rng.standard_normal(no), 0.02 * rng.standard_normal(nc)
        y, u = sgn * rng.uniform(0.05, 0.2), 0.2 * rng.standard_normal()
        sig = {n: sgn * rng.uniform(0.05, 0.3) for n in api.lay.signals}
        ref = sgn * rng.uniform(0.05, 0.3, 3) * [1, 10, 100]
        s = np.r_[xh, xc, 0.1, 0.2, 0.3]
        o = np.full(no + nc + 3, 5.0)
        assert api.fn("step")(api.ptr(s), api.ptr(p), y, u, *[sig[n] for n in api.lay.signals], api.ptr(o)) == 0
        nxt, est, est_dm = _py_observer(api, xh, y, u, sig, p)
        _close(o[:no], nxt)
        assert o[no:no + nc].tolist() == xc.tolist()        # the controller's states pass through the step
        _close(o[no + nc:], est)
        assert api.fn("friction_estimate")(api.ptr(o), api.ptr(p)) == o[-1]
        pc = p[api.npo:]
        law = float(ca.DM(api.ctl.law(ca.DM(ref), est_dm, ca.DM(pc[:-1]), ca.DM(xc))))
        xcn = ca.DM(api.ctl.step(ca.DM(xc), ca.DM(ref), est_dm, ca.DM(pc[:-1]), p[api.npo - 1])).full().ravel()
        o2 = np.full(no + nc + 3, 4.0)
        uc = api.fn("control")(api.ptr(o), api.ptr(p), *ref, api.ptr(o2))
        assert uc == pytest.approx(min(max(law, -U_MAX), U_MAX), rel=1e-12, abs=1e-15)
        _close(o2[no:no + nc], xcn)
        assert o2[:no].tolist() == o[:no].tolist() and o2[no + nc:].tolist() == o[no + nc:].tolist()
        # in place: the same torque, the controller's states advanced
        assert api.fn("control")(api.ptr(o), api.ptr(p), *ref, api.ptr(o)) == uc
        _close(o[no:no + nc], xcn)
    s = api.state()
    for xr, lim in ((50.0, U_MAX), (-50.0, -U_MAX)):                 # both saturation sides
        assert api.fn("control")(api.ptr(s), api.ptr(p), xr, 0.0, 0.0, api.ptr(s)) == lim


@pytest.mark.parametrize("pair", KIND_PAIRS, ids=_ids)
def test_kind_sources_size_every_array_and_index_every_field_by_the_layout(tmp_path, pair):
    sc = _kind_scenario(*pair)
    out = tmp_path / "c"
    generate(sc, out, Ts=KIND_TS)
    P, PU = "kinds_test", "KINDS_TEST"
    c, h = (out / f"{P}.c").read_text(), (out / f"{P}.h").read_text()
    cl, bench, mk, rd = ((out / n).read_text() for n in ("example_client.c", "bench.c", "Makefile", "README.md"))
    case = sc.cases[0]
    obs, ctl = case.observer or TrueStates(), case.controller
    lay = kinds.layout(case.observer, ctl)
    k = kinds.kernel_functions("t", lay, KIND_TS)
    no, nc, ns = len(lay.obs_states), len(lay.ctl_states), len(lay.signals)
    npo, npc = len(lay.obs_params), len(lay.ctl_params)
    one = lambda n: max(n, 1)
    assert f"  double xo[{one(no)}], po[{npo}];\n" in c                                       # init
    assert f"  double xo[{one(no)}], xo_next[{one(no)}], sig[{one(ns)}], po[{npo}], est[3];\n" in c     # step
    assert f"  double ref[3], est[3], xc[{one(nc)}], xcn[{one(nc)}], pc[{npc}], u = 0;\n" in c       # control
    roles = {"observer": k["observer"], "control": k["control"], "init": k["init"]}
    n_margins = k["check"].size1_out(0) if k["check"] is not None else 0
    if n_margins:
        roles["check"] = k["check"]
    for role, f in roles.items():
        K = f"{P}_{role}_kernel"
        # the pointer arrays hold at least one entry per kernel input and output
        assert f"arg[{K}_SZ_ARG > {f.n_in()} ? {K}_SZ_ARG : {f.n_in()}];" in c, role
        assert f"res[{K}_SZ_RES > {f.n_out()} ? {K}_SZ_RES : {f.n_out()}];" in c, role
        assert f"iw[{K}_SZ_IW > 0 ? {K}_SZ_IW : 1];" in c and f"w[{K}_SZ_W > 0 ? {K}_SZ_W : 1];" in c
    assert c.count("_SZ_ARG >") == len(roles)
    if n_margins:
        K = f"{P}_check_kernel"                                   # the check's block is indented by 4
        assert f"\n    casadi_int iw[{K}_SZ_IW > 0" in c and f"\n    casadi_real w[{K}_SZ_W > 0" in c
        assert f"    double po[{npo}], m[{n_margins}];\n" in c and f"for (i = 0; i < {n_margins}; ++i)" in c
        assert f"return {PU}_CHECK_UNSTABLE;  /* also NaN */" in c
    else:
        assert "_check_kernel" not in c and "CHECK_UNSTABLE;" not in c
    assert re.findall(r"if \(!\(.*\)\) return (\d+);", c) == [str(i + 1) for i in range(npo + npc)]
    assert re.findall(r"  v\[(\d+)\] = p->observer\.(\w+);", c) == [(str(i), n) for i, n in enumerate(lay.obs_params)]
    assert re.findall(r"  v\[(\d+)\] = p->control\.(\w+);", c) == [(str(i), n) for i, n in enumerate(lay.ctl_params)]
    assert re.findall(r"  xo\[(\d+)\] = s->observer\.(\w+);", c) == [(str(i), n) for i, n in enumerate(lay.obs_states)]
    assert re.findall(r"  out->observer\.(\w+) = xo_next\[(\d+)\];", c) == [(n, str(i)) for i, n in enumerate(lay.obs_states)]
    assert re.findall(r"  s->observer\.(\w+) = xo\[(\d+)\];", c) == [(n, str(i)) for i, n in enumerate(lay.obs_states)]
    assert re.findall(r"  xc\[(\d+)\] = s->controller\.(\w+);", c) == [(str(i), n) for i, n in enumerate(lay.ctl_states)]
    assert re.findall(r"  out->controller\.(\w+) = xcn\[(\d+)\];", c) == [(n, str(i)) for i, n in enumerate(lay.ctl_states)]
    assert re.findall(r"  sig\[(\d+)\] = (\w+);", c) == [(str(i), n) for i, n in enumerate(lay.signals)]
    assert c.count("out->controller.") == 2 * nc and c.count("= 0;\n  s->xhat = y0;") == (1 if nc else 0)
    # the header: one double per field, Ts and u_max with their units, the step's signal arguments
    sig = "".join(f", double {s}" for s in lay.signals)
    assert (f"int {P}_step(const {P}_state *s, const {P}_params *p, double y, double u_applied{sig}, "
            f"{P}_state *out);") in h
    assert "  double Ts;  /* [s] */\n" in h and "  double u_max;  /* [N m] */\n" in h
    for names, units in ((lay.obs_params, {**getattr(case.observer, "UNITS", {}), "Ts": "s"}),
                         (lay.ctl_params, {**ctl.UNITS, "u_max": "N m"})):
        for n in names:
            assert ((f"  double {n};  /* [{units[n]}] */\n" if units.get(n) else f"  double {n};\n") in h), n
    assert h.startswith(f'/* {P}.h -- observer kind "{pair[0]}" and' if case.observer is not None else
                        f'/* {P}.h -- the true states (kind "none") and controller kind "{pair[1]}"')
    for role, kind in (("observer", obs), ("controller", ctl)):
        shown = ", ".join(f"{n} {r.replace('0', ' 0')}" for n, r in kinds.sign_rules(kind).items() if r != "flag")
        assert (f" *   {role}: {shown}" in h) == bool(shown), role
    assert h.count("typedef struct {") == 4 + (no > 0) + (nc > 0) and h.count("  double ") == no + nc + 3 + npo + npc
    assert f"#define {PU}_API_VERSION {API_VERSION}\n" in h
    assert f'Generated by frictionlab {__version__} from scenario "{sc.name}". API version {API_VERSION}.' in h
    assert ("(its linearisation's rest state)" in h) == k["init_follows"]
    assert ("else KINDS_TEST_CHECK_UNSTABLE." in h) == bool(n_margins)
    flags = [n for n, r in kinds.sign_rules(ctl).items() if r == "flag"]
    assert (f"flags 0 or 1: {', '.join(flags)}" in h) == bool(flags)
    # the client reads 6 columns, 7 with the measured velocity; the bench passes one value per signal
    nsig = 7 if "v" in lay.signals else 6
    cols = "t,y,u,xr,vr,ar" + (",v" if nsig == 7 else "")
    assert f"if (n != {nsig})" in cl and f"expected {nsig} numbers ({cols})" in cl and f'"{cols}"' in cl
    col = {"x": "v[1]", "v": "v[6]", "xr": "v[3]", "vr": "v[4]", "ar": "v[5]"}
    assert f"{P}_step(&s, &p, v[1], u_prev{''.join(', ' + col[s] for s in lay.signals)}, &s)" in cl
    assert f"(double)1e-3 * s.xhat{', 0.1' * ns}, &s);" in bench and "(double)0.1, 0, &s);" in bench
    assert "build double_kernels" in bench
    assert f"OBJS = {P}.o {P}_kernels.o\n" in mk and f"%.o: %.c {P}.h {P}_kernels.h\n" in mk
    assert f'scenario "{sc.name}"' in mk and f"kinds {lay.obs_label}/{lay.ctl_label}: the CasADi kernels" in mk
    assert f"(`{cols}`)" in rd and "Cases with defaults: k, k_stiff." in rd
    assert rd.count("- `casadi/") == 1 + 4 + 2 * 2                 # `*.casadi`, 4 shared files, 2 per case


@needs_cc
def test_kind_client_reads_the_true_states_from_its_columns(tmp_path):
    sc = _kind_scenario("none", "pd")
    out = tmp_path / "c"
    generate(sc, out, Ts=KIND_TS)
    exe = _exe(out, "client", out / "example_client.c", out / "kinds_test.c", out / "kinds_test_kernels.c")
    rows = [(0.0, 0.01, 0.1, 0.05, 0.2, 1.0, -0.3), (1e-4, -0.02, 0.2, 0.04, 0.1, -2.0, 0.4),
            (2e-4, 0.03, -0.1, -0.2, -0.5, 3.0, 0.05)]
    csv = "t,y,u,xr,vr,ar,v\n# comment\n" + "".join(",".join(map(repr, r)) + "\n" for r in rows)
    r = subprocess.run([str(exe), "k_stiff"], input=csv, capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "t,xhat,vhat,Fhat,u" and len(lines) == 1 + len(rows)
    ctl = sc.case("k_stiff").controller
    for ln, (t, y, u, xr, vr, ar, v) in zip(lines[1:], rows):
        got = [float(z) for z in ln.split(",")]
        law = float(ca.DM(ctl.law(ca.DM([xr, vr, ar]), ca.DM([y, v, 0.0]), ca.DM(ctl.vector()), ca.DM(0, 1))))
        # x̂ = x = y (column 2), v̂ = the measured v (column 7), F̂ = 0; the law saturated
        assert got[:4] == [t, y, v, 0.0]
        assert got[4] == pytest.approx(min(max(law, -U_MAX), U_MAX), rel=1e-12, abs=1e-15)
    bad = subprocess.run([str(exe)], input="0,1,2,3,4,5\n", capture_output=True, text=True, timeout=30)
    assert bad.returncode == 1 and "row 1: expected 7 numbers (t,y,u,xr,vr,ar,v), got 6" in bad.stderr
    unk = subprocess.run([str(exe), "nope"], input="", capture_output=True, text=True, timeout=30)
    assert unk.returncode == 2 and "unknown case 'nope'; cases: k k_stiff" in unk.stderr


# ---------------------------------------------------------------------------------------------
# the serialised functions

def _eval(f, seed):
    """f at one seeded random input (inputs of any size), its outputs as flat arrays."""
    rng = np.random.default_rng(seed)
    args = [0.01 * rng.standard_normal(f.size_in(i)) for i in range(f.n_in())]
    return [np.asarray(o, float).ravel() for o in f.call(args)]


def test_export_casadi_steps_each_case_with_the_scenarios_sampling(tmp_path):
    from frictionlab.scenario import Sampling

    lin, nl = SC.case("pd_lin_rej"), SC.case("pd_nl_rej")
    act = dataclasses.replace(SC.actuator, u_max=0.3)
    sc = dataclasses.replace(_scenario([lin, nl]), actuator=act,
                             sampling=Sampling(Ts=1e-3, discretisation="zoh", delay=True))
    made = export_casadi(sc, tmp_path / "cas", "ax", 1e-3)
    assert made["sample_step_pd_lin_rej.casadi"] == ("case pd_lin_rej: one sample of the digital loop at Ts = 0.001 s "
                                                     "(c, t, n, qstep) -> (c_next, out)")
    assert made["closed_loop_pd_nl_rej.casadi"].startswith("case pd_nl_rej: continuous closed loop (t, X)")
    assert made["observer_step_zoh.casadi"].startswith("one zoh observer sample")
    assert sorted(made) == sorted(p.name for p in (tmp_path / "cas").iterdir()) and len(made) == 7 + 2 * 2
    for case, disc in ((lin, "zoh"), (nl, "euler")):      # zoh is the linear ESO's only
        saved = ca.Function.load(str(tmp_path / "cas" / f"sample_step_{case.name}.casadi"))
        want = sample_step_function(sc.plant, sc.reference, case, Ts=1e-3, discretisation=disc, delay=True, actuator=act)
        for a, b in zip(_eval(saved, 1), _eval(want, 1)):
            np.testing.assert_array_equal(a, b)
        other = sample_step_function(sc.plant, sc.reference, case, Ts=1e-3, delay=False)
        assert saved.size_in(0) != other.size_in(0) or any(
            not np.array_equal(a, b) for a, b in zip(_eval(saved, 1), _eval(other, 1)))
    zoh_off = sample_step_function(sc.plant, sc.reference, lin, Ts=1e-3, discretisation="euler", delay=True, actuator=act)
    saved = ca.Function.load(str(tmp_path / "cas" / "sample_step_pd_lin_rej.casadi"))
    assert any(not np.array_equal(a, b) for a, b in zip(_eval(saved, 2), _eval(zoh_off, 2)))
    # without a [sampling] section: Euler, no delay
    made = export_casadi(_scenario([lin], sampling=None), tmp_path / "plain", "ax", 2e-4)
    saved = ca.Function.load(str(tmp_path / "plain" / "sample_step_pd_lin_rej.casadi"))
    want = sample_step_function(SC.plant, SC.reference, lin, Ts=2e-4, actuator=SC.actuator)
    for a, b in zip(_eval(saved, 3), _eval(want, 3)):
        np.testing.assert_array_equal(a, b)
    assert "at Ts = 0.0002 s" in made["sample_step_pd_lin_rej.casadi"]
    assert len(export_casadi(_scenario([lin]), tmp_path / "x" / "y", "ax", 1e-3)) == 7 + 2    # parents made
    kern = ca.Function.load(str(tmp_path / "plain" / "observer_kernel.casadi"))
    assert kern.name() == "ax_observer_kernel"


# ---------------------------------------------------------------------------------------------
# staging and installing the folder

def test_a_new_folder_gets_the_users_umask_and_a_forced_one_keeps_other_files(tmp_path):
    sc = _scenario([SC.case("pd_lin_rej")])
    old = os.umask(0o027)
    try:
        generate(sc, tmp_path / "a" / "b" / "c", Ts=1e-3)          # parents made too
    finally:
        os.umask(old)
    assert (tmp_path / "a" / "b" / "c").stat().st_mode & 0o777 == 0o750
    out = tmp_path / "a" / "b" / "c"
    assert not [p for p in out.parent.iterdir() if p.name != "c"]       # no staging folder left beside it
    (out / "notes.txt").write_text("mine")
    (out / "paper.c").write_text("stale")
    info = generate(sc, out, force=True, Ts=1e-3)
    assert (out / "notes.txt").read_text() == "mine" and "paper_step" in (out / "paper.c").read_text()
    assert sorted(p.name for p in out.iterdir()) == sorted([*info["files"], "casadi", "notes.txt"])
    (out / "casadi" / "plant.casadi").unlink()
    generate(sc, out, force=True, Ts=1e-3)
    assert (out / "casadi" / "plant.casadi").is_file()
    shutil.rmtree(out / "casadi")                                   # a generated folder removed: made again
    generate(sc, out, force=True, Ts=1e-3)
    assert sorted(p.name for p in (out / "casadi").iterdir()) == info["casadi"]
    (tmp_path / "empty").mkdir()
    generate(sc, tmp_path / "empty", Ts=1e-3)                       # an empty folder needs no --force
    assert (tmp_path / "empty" / "paper.c").is_file()
    (out / "paper.h").unlink()
    (out / "paper.h").mkdir()
    with pytest.raises(ConfigError, match=re.escape(f"{str(out / 'paper.h')!r} is a folder where a generated file "
                                                    f"goes; remove or rename it")):
        generate(sc, out, force=True, Ts=1e-3)
    (out / "paper.h").rmdir()
    shutil.rmtree(out / "casadi")
    (out / "casadi").write_text("x")
    with pytest.raises(ConfigError, match=re.escape(f"{str(out / 'casadi')!r} is a file where the generated folder "
                                                    f"'casadi' goes")):
        generate(sc, out, force=True, Ts=1e-3)
    assert not [p for p in out.iterdir() if p.name.startswith(".codegen-")]


def test_staging_folders_older_than_an_hour_are_removed_and_younger_ones_kept(tmp_path):
    sc = _scenario([SC.case("pd_lin_rej")])
    beside_old, beside_new = tmp_path / ".c.codegen-dead", tmp_path / ".c.codegen-live"
    for d in (beside_old, beside_new):
        d.mkdir()
    hours = os.path.getmtime(beside_old) - 2 * 3600
    os.utime(beside_old, (hours, hours))
    generate(sc, tmp_path / "c", Ts=1e-3)
    assert not beside_old.exists() and beside_new.is_dir()
    inside_old, inside_new = tmp_path / "c" / ".codegen-dead", tmp_path / "c" / ".codegen-live"
    for d in (inside_old, inside_new):
        d.mkdir()
    t = os.path.getmtime(inside_old) - 3700
    os.utime(inside_old, (t, t))
    generate(sc, tmp_path / "c", force=True, Ts=1e-3)
    assert not inside_old.exists() and inside_new.is_dir()


def test_an_out_below_a_file_is_a_clear_error(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match=re.escape(f"codegen --out = {str(tmp_path / 'f' / 'sub' / 'c')!r} is not "
                                                    f"writable: Not a directory ({tmp_path / 'f'})")):
        generate(_scenario([SC.case("pd_lin_rej")]), tmp_path / "f" / "sub" / "c", Ts=1e-3)


def test_an_unwritable_target_and_a_failed_move_are_clear_errors(tmp_path, monkeypatch):
    sc = _scenario([SC.case("pd_lin_rej")])
    (tmp_path / "c").mkdir()
    asked = []
    # root may write anywhere: os.access is what _staging asks, so it answers "no" here
    monkeypatch.setattr(os, "access", lambda path, mode: asked.append(mode) or False)
    with pytest.raises(ConfigError, match=re.escape(f"codegen --out = {str(tmp_path / 'c')!r} is not writable: "
                                                    f"Permission denied ({tmp_path / 'c'})")):
        generate(sc, tmp_path / "c", Ts=1e-3)
    assert asked == [os.W_OK | os.X_OK]
    monkeypatch.undo()

    def full(src, dst):
        raise OSError(28, "No space left on device", str(dst))

    generate(sc, tmp_path / "c", Ts=1e-3)
    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(ConfigError, match=re.escape(f"is not writable: No space left on device ({tmp_path / 'c'}/")):
        generate(sc, tmp_path / "c", force=True, Ts=1e-3)
    assert not [p for p in (tmp_path / "c").iterdir() if p.name.startswith(".codegen-")]


def test_observer_and_controller_gains_follow_their_own_exponents(tmp_path):
    out = tmp_path / "c"
    c = SC.case("pd_nl_rej")                                        # observer a = 1/3, controller a = 1
    assert (c.observer.a, c.controller.a) == (1 / 3, 1.0)
    generate(_scenario([c]), out, Ts=1e-3)
    src = (out / "paper.c").read_text()
    step, control = src.split("int paper_step(")[1].split("\n}\n")[0], src.split("paper_control(")[1].split("\n}\n")[0]
    assert "o->a == PAPER_A_THIRD && o->eps >= PAPER_X_MIN" in step and "== 1.0" not in step
    assert "if (c->a == 1.0)" in control and "A_THIRD" not in control
    assert "fal: pow-free fal for a = 1, 1/3, pow otherwise." in (out / "paper.h").read_text()


@dataclasses.dataclass(frozen=True)
class _Margined(ObserverKind):
    """x' = -k·(x - y): Euler multiplies the error by 1 - k·Ts; its margin 2 - k·Ts > 0 iff stable."""

    k: float = 100.0
    STATES = ("q",)

    def rhs(self, xhat, y, u, p, sig):
        return -p[0] * (xhat - y)

    def estimates(self, xhat, y, p, sig):
        return xhat[0], ca.SX(0), ca.SX(0)

    def stability(self, Ts=0.0):
        return None if self.k * Ts < 2 else f"k Ts = {self.k * Ts:g} >= 2"

    def stability_margins(self, p, Ts):
        return [2 - p[0] * Ts]


@needs_cc
def test_declared_stability_margins_are_checked_in_c_at_the_run_time_ts(tmp_path):
    sc = dataclasses.replace(SC, name="m", sampling=None,
                             cases=(Case(name="k", controller=PD(rejection=False), observer=_Margined()),))
    out = tmp_path / "c"
    generate(sc, out, Ts=1e-3)
    k = kinds.kernel_functions("m", kinds.layout(_Margined(), PD()), 1e-3)
    assert k["margins_declared"] is True and k["check"].size1_out(0) == 1 and k["init_follows"] is True
    h, c = (out / "m.h").read_text(), (out / "m.c").read_text()
    assert "the kind's stability margins (its stability(Ts) in closed form) > 0 at p.observer.Ts" in h
    assert "#define M_CHECK_UNSTABLE 11\n" in h                       # 2 + 8 fields, then 11
    assert "double po[2], m[1];" in c and "for (i = 0; i < 1; ++i)" in c
    lib = _lib(out, out / "m.c", out / "m_kernels.c")
    pd = ctypes.POINTER(ctypes.c_double)
    lib.m_check_params.argtypes = [pd]
    p = np.r_[_Margined().vector(), 1e-3, PD(rejection=False).vector(), math.inf]
    for Ts, want in ((1e-3, 0), (0.0199, 0), (0.0201, 11), (0.5, 11)):   # k·Ts = 2 at Ts = 0.02
        p[1] = Ts
        assert lib.m_check_params(p.ctypes.data_as(pd)) == want, Ts
    with pytest.raises(ConfigError, match=re.escape("case 'k': codegen at Ts = 0.03 s: observer")):
        generate(sc, tmp_path / "u", Ts=0.03)


@dataclasses.dataclass(frozen=True)
class _Undeclared(_Margined):
    """_Margined without its margins: codegen checks Jury's criterion on its one state."""

    def stability_margins(self, p, Ts):
        return None
