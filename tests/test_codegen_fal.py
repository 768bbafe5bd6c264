"""The pow-free fal gain of the generated C (codegen/falc.py) against pow, in double and float, and
the float build's whole-trajectory error against the double build, bounded from float's epsilon
and the loop's measured error amplification."""

import ctypes
import platform
import re
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.codegen import control_kernel, generate, observer_kernel
from frictionlab.codegen.falc import MAGIC, fal_header, gain_code, lit, seed_error, specialised_exponents
from frictionlab.errors import ConfigError
from frictionlab.model.reference import reference_function
from frictionlab.sampled import simulate_sampled

HAVE_GCC = shutil.which("gcc") is not None
needs_gcc = pytest.mark.skipif(not HAVE_GCC, reason="no C compiler (gcc)")
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion", "-Wfloat-conversion"]
EPS = 0.01                       # the paper preset's eps: the smallest |e|^(a-1) argument the observer sees
P = "t"

HARNESS = r'''
#include <float.h>
#include <math.h>
#include "t_fal.h"
int long_double_is_wider(void) { return LDBL_MANT_DIG > DBL_MANT_DIG; }
/* Gain of the pow-free kernel, of pow with a run-time a (the REAL nearest 1/3), and the reference
 * x^(-2/3) in long double (exponent -2/3 to 64 bits) rounded to REAL, and the kernel's signed error. */
void sweep(const REAL *x, REAL *third, REAL *generic, REAL *ref, double *err, long n) {
  long i;
  for (i = 0; i < n; ++i) {
    long double r = powl((long double)x[i], -2.0L / 3.0L);
    third[i] = t_fal_gain_third(x[i]);
    generic[i] = t_fal_gain_pow(x[i], T_A_THIRD);
    ref[i] = (REAL)r;
    err[i] = (double)((long double)third[i] - r);
  }
}
/* How many x (and y) give a t_fmax/t_fmin different, bit for bit, from libm's fmax/fmin. */
long minmax_mismatches(const REAL *x, long n, const REAL *y, long m) {
  long i, j, bad = 0;
  for (i = 0; i < n; ++i)
    for (j = 0; j < m; ++j) {
      const REAL a = t_fmax(x[i], y[j]), b = FMAX(x[i], y[j]), c = t_fmin(x[i], y[j]), d = FMIN(x[i], y[j]);
      bad += memcmp(&a, &b, sizeof a) != 0 || memcmp(&c, &d, sizeof c) != 0;
    }
  return bad;
}
/* fal(e) as the generated step computes it, a = 1/3. */
void fal(const REAL *e, REAL eps, REAL *g, long n) {
  long i;
  for (i = 0; i < n; ++i) {
  const REAL a = T_A_THIRD, ei = e[i];
  REAL gi;
GAIN  g[i] = gi;
  }
}
'''


def _lib(tmp_path, real: str):
    """The generated t_fal.h and a harness around it, compiled with warnings as errors, via ctypes."""
    (tmp_path / f"{P}_fal.h").write_text(fal_header(P, real))
    src = tmp_path / f"harness_{real}.c"
    f = "f" if real == "float" else ""
    src.write_text(HARNESS.replace("GAIN", gain_code(P, real, "gi", "ei", "a", "eps", [1 / 3])).replace("REAL", real)
                   .replace("FMAX", f"fmax{f}").replace("FMIN", f"fmin{f}"))
    so = tmp_path / f"harness_{real}.so"
    r = subprocess.run(["gcc", *CFLAGS, "-fPIC", "-shared", "-I", str(tmp_path), "-o", str(so), str(src), "-lm"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and not r.stderr, r.stderr
    lib = ctypes.CDLL(str(so))
    t = np.float32 if real == "float" else np.float64
    arr = np.ctypeslib.ndpointer(t, flags="C")
    lib.sweep.argtypes = [arr, arr, arr, arr, np.ctypeslib.ndpointer(np.float64, flags="C"), ctypes.c_long]
    lib.fal.argtypes = [arr, ctypes.c_float if real == "float" else ctypes.c_double, arr, ctypes.c_long]
    lib.minmax_mismatches.argtypes = [arr, ctypes.c_long, arr, ctypes.c_long]
    lib.minmax_mismatches.restype = ctypes.c_long
    if not lib.long_double_is_wider():
        pytest.skip("long double is no wider than double: no independent pow reference")
    return lib, t


def _points(t):
    """|e| in [eps, 1e3]: dense log-spaced sweep, random points, and the eps boundary."""
    rng = np.random.default_rng(9)
    x = np.r_[np.geomspace(EPS, 1e3, 1_000_001), 10 ** rng.uniform(np.log10(EPS), 3, 1_000_000)].astype(t)
    e = t(EPS)
    return np.r_[x, e, np.nextafter(e, t(1)), np.nextafter(np.nextafter(e, t(1)), t(1))].astype(t)


def _ulps(a, b, t):
    """Distance in units in the last place between positive arrays of the same type."""
    i = np.int32 if t == np.float32 else np.int64
    return np.abs(a.view(i).astype(np.int64) - b.view(i).astype(np.int64))


@needs_gcc
@pytest.mark.parametrize("real", ["double", "float"])
def test_third_within_2_ulp_of_pow(tmp_path, real):
    """Measured over 2e6 points (gcc 12, glibc, x86-64): max 2 ulp in both double and float against
    the reference rounded, 1.59 (double) and 1.58 (float) ulp against it unrounded. The reference is
    powl with the exponent -2/3 itself: pow(x, a - 1) with a the double (float) nearest 1/3 evaluates
    a different exponent, a - 1 being -2/3 rounded, and is itself up to 5 ulp from x^(-2/3) over this
    range; kernel and pow(x, a - 1) differ by up to 6 ulp, inside the bound derived below."""
    lib, t = _lib(tmp_path, real)
    x = _points(t)
    third, generic, ref = (np.empty_like(x) for _ in range(3))
    err = np.empty(x.size)
    lib.sweep(x, third, generic, ref, err, x.size)
    assert np.all(np.isfinite(third)) and np.all(third > 0)
    d = _ulps(third, ref, t)
    ulp = np.spacing(ref).astype(float)
    frac = float(np.max(np.abs(err) / ulp))
    assert d.max() <= 2, f"{real}: {d.max()} ulp at x = {x[np.argmax(d)]!r}"
    assert frac <= 2.0, frac
    # The generic path differs from x^(-2/3) by |(a - 1) + 2/3|·|ln x| relatively (the rounding of
    # the exponent) plus pow's own < 1 ulp; so the two paths agree to 2 + 1 + that many ulp.
    a = np.float32(1 / 3) if real == "float" else 1 / 3
    da = abs(float(t(a) - t(1)) + 2 / 3)
    bound = 2 + 1 + np.ceil(da * np.log(1e3) / (np.finfo(t).eps / 2))
    assert _ulps(third, generic, t).max() <= bound


@needs_gcc
@pytest.mark.parametrize("real", ["double", "float"])
def test_fal_dispatch_signs_and_linear_zone(tmp_path, real):
    """fal(e) = e·gain(fmax(|e|, eps)): odd in e; inside |e| <= eps the gain is the one at eps, i.e.
    exactly what fmax gives, so fal is linear there."""
    lib, t = _lib(tmp_path, real)
    e = _points(t)
    e = np.r_[e, -e, t(0.5 * EPS), t(-0.25 * EPS), t(0), t(-EPS)].astype(t)
    g = np.empty_like(e)
    lib.fal(e, EPS, g, e.size)
    n = (e.size - 4) // 2
    np.testing.assert_array_equal(g[n:2 * n], -g[:n])
    inside = np.abs(e) <= t(EPS)
    k = g[np.argmax(e == t(EPS))] / t(EPS)
    np.testing.assert_array_equal(g[inside], e[inside] * k)
    ref = e.astype(float) * np.maximum(np.abs(e.astype(float)), EPS) ** (-2 / 3)
    assert np.max(np.abs(g - ref) / np.maximum(np.abs(ref), 1e-300)) <= 4 * np.finfo(t).eps
    # A subnormal eps (below the seed's range) takes the pow path: still fal.
    tiny = float(np.finfo(t).tiny) / 64
    e2 = np.array([tiny / 2, -tiny, 3 * tiny, 1e-3, -2.0], dtype=t)
    g2 = np.empty_like(e2)
    lib.fal(e2, tiny, g2, e2.size)
    am1 = float(t(t(1 / 3) - t(1)))          # a - 1 as the C code rounds it
    ref2 = e2.astype(float) * np.maximum(np.abs(e2.astype(float)), float(t(tiny))) ** am1
    np.testing.assert_allclose(g2, ref2, rtol=8 * np.finfo(t).eps)
    nan = np.array([np.nan], dtype=t)
    lib.fal(nan, EPS, g[:1], 1)
    assert np.isnan(g[0])
    # The inlined fmax/fmin (no libm call) are libm's for every x, NaN, zeros and infinities included,
    # and every bound the code passes (eps > 0, ±u_max with u_max > 0: not NaN, not zero; for a zero
    # bound the sign of a zero result is unspecified in C99 and may differ).
    special = np.array([np.nan, -np.nan, 0.0, -0.0, np.inf, -np.inf, EPS, -EPS, 1e-30, -1e30], dtype=t)
    x = np.r_[special, e[::4001]].astype(t)
    y = np.array([EPS, -EPS, 1e-30, 1.5, -1.5, np.inf, -np.inf], dtype=t)
    assert lib.minmax_mismatches(x, x.size, y, y.size) == 0


def test_seed_constant_is_the_minimax_one():
    """MAGIC is the seed constant with the smallest max relative error (3.42 %): neighbours at a
    coarse and a fine offset are worse."""
    for real, step in (("double", 1 << 40), ("float", 1 << 10)):
        K = MAGIC[real]
        e0 = seed_error(K, real)
        assert e0 <= 0.0343
        for dk in (-16 * step, -step, step, 16 * step):
            assert seed_error(K + dk, real) > e0


def test_literals_and_options():
    assert lit(1 / 3, "float") == "0.3333333432674408f" and lit(1 / 3, "double") == "0.3333333333333333"
    assert lit(float("inf"), "float") == "HUGE_VALF"
    with pytest.raises(ConfigError, match="overflows float"):
        lit(1e39, "float")
    assert specialised_exponents([1.0, 1 / 3, 0.5, 1 / 3], "specialised") == [1.0, 1 / 3]
    assert specialised_exponents([1.0, 1 / 3], "generic") == []
    for kw, match in (({"real": "long double"}, "--real"), ({"fal": "fast"}, "--fal")):
        with pytest.raises(ConfigError, match=match):
            generate(SC, "/nonexistent/never_written", **kw)


# --- the float build: no double arithmetic, and its whole-trajectory error against double ---------

SC = scenario.load("paper")
TS = 1e-3
EPS_F = float(np.finfo(np.float32).eps)
#: Rounded operations in the longest update of one component (the vhat update: e, the gain (2 ulp),
#: e*gain, l2*g, u/m, + dhat, -, Ts*, vhat+): the float build's local error per step is at most
#: this many roundings, each counted as eps_f (twice the half-ulp rounding bound, for the gain).
N_OPS = 9


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    if shutil.which("gcc") is None or shutil.which("make") is None:
        pytest.skip("no C compiler (gcc/make)")
    out = {}
    for real in ("double", "float"):
        d = tmp_path_factory.mktemp(real) / "c"
        generate(SC, d, Ts=TS, real=real)
        r = subprocess.run(["make", "-C", str(d), "all", "paper.o"], capture_output=True, text=True)
        assert r.returncode == 0 and "warning" not in (r.stdout + r.stderr).lower(), r.stdout + r.stderr
        out[real] = d
    return out


def test_float_build_computes_in_float_only(builds):
    """Built with -Wdouble-promotion -Wfloat-conversion -Werror (the Makefile's flags); and the object
    calls only float libm functions (and, on x86-64, holds no double instruction at all)."""
    d = builds["float"]
    assert "-Wdouble-promotion -Wfloat-conversion" in (d / "Makefile").read_text()
    undef = subprocess.run(["nm", "-u", str(d / "paper.o")], capture_output=True, text=True, check=True).stdout.split()
    assert "powf" in undef
    assert not {"pow", "fmax", "fmin", "fabs", "exp", "log"} & set(undef)
    if platform.machine() == "x86_64" and shutil.which("objdump"):
        asm = subprocess.run(["objdump", "-d", str(d / "paper.o")], capture_output=True, text=True, check=True).stdout
        assert not re.findall(r"\b\w+sd\b", asm), "double-precision instructions in the float build"
    src = re.sub(r"/\*.*?\*/", "", (d / "paper.c").read_text() + (d / "paper_fal.h").read_text(), flags=re.S)
    assert not re.search(r"\b(pow|fmax|fmin|fabs)\(", src)


def _client(d, case, rows):
    csv = "\n".join(",".join(f"{v:.17g}" for v in row) for row in rows) + "\n"
    r = subprocess.run([str(d / "example_client"), case], input=csv, capture_output=True, text=True, check=True)
    return np.array([[float(v) for v in line.split(",")] for line in r.stdout.strip().splitlines()[1:]])


def _replay(case, y, u_prev, R, p_scale=None, xi=None):
    """Double replay through the CasADi kernels; xi (3 x N): each step's new state multiplied by
    (1 + eps_f·xi), a rounding-sized perturbation of every state at every step."""
    o_k, c_k = observer_kernel("r"), control_kernel("r")
    po = np.r_[case.observer.vector(), TS]
    pc = np.r_[case.controller.vector(), SC.actuator.u_max]
    if p_scale is not None:
        po, pc = p_scale(po), p_scale(pc)
    x, yy, uu, pp, z = ca.SX.sym("x", 3), ca.SX.sym("y"), ca.SX.sym("u"), ca.SX.sym("p", po.size), ca.SX.sym("z", 3)
    step = ca.Function("s", [x, yy, uu, pp, z], [o_k(x, yy, uu, pp) * (1 + EPS_F * z)])
    N = y.size
    xi = np.zeros((3, N)) if xi is None else xi
    X = np.asarray(step.mapaccum(N)(np.zeros(3), y[None, :], u_prev[None, :], po, xi))
    U = np.asarray(c_k.map(N)(R, X, pc)).ravel()
    return np.vstack([X[0], X[1], -case.observer.m * X[2], U])


@pytest.mark.parametrize("name", ["npd_nl_rej", "pd_lin_rej"])
def test_float_trajectory_error_is_bounded(builds, name):
    """Measured (20 s at 1 kHz, example client, float build vs double build), max error over the
    run relative to each series' largest magnitude, npd_nl_rej / pd_lin_rej: xhat 4.0e-7 / 8.8e-7,
    vhat 7.3e-6 / 4.6e-6, Fhat 8.1e-7 / 8.8e-7, u 3.4e-5 / 6.1e-6; the bound below is 1.3e-5 / 4.5e-5,
    3.1e-4 / 2.3e-4, 3.0e-5 / 4.3e-5, 1.1e-3 / 2.7e-4 (measured amplification A: 12, 286, 28, 1000 /
    42, 210, 40, 253). NPD's u is the most sensitive: kp·fal' = 43 N m/rad at e = 0.

    Bound, by the triangle inequality, of two measured parts: (i) the parameters and inputs as float
    holds them (each rounded once), replayed in double; (ii) the float arithmetic: N_OPS roundings per
    step and component, at most eps_f each relative, perturb the recursion as much as N_OPS times
    the measured amplification A of a random ±eps_f relative perturbation of every state at every
    step (that amplification, replayed in double through the CasADi kernels, is the loop's own)."""
    case = SC.case(name)
    res = simulate_sampled(SC.plant, SC.reference, case, Ts=TS, horizon=SC.horizon, every_sample=True)
    N = res.t.size - 1
    R = np.vstack([np.asarray(v).ravel() for v in reference_function(SC.reference).map(N)(res.t[None, :N])])
    u_prev = np.r_[0.0, res.u[:N - 1]]
    rows = np.column_stack([res.t[:N], res.y[:N], res.u[:N], *R])
    dbl, flt = (_client(builds[r], name, rows)[:, 1:].T for r in ("double", "float"))
    scale = np.max(np.abs(dbl), axis=1)
    err = np.max(np.abs(flt - dbl), axis=1) / scale

    def f32(v):
        return np.asarray(v, dtype=np.float32).astype(float)

    base = _replay(case, res.y[:N], u_prev, R)
    rounded = _replay(case, f32(res.y[:N]), f32(u_prev), f32(R), p_scale=f32)
    e_in = np.max(np.abs(rounded - base), axis=1) / scale
    xi = np.random.default_rng(3).choice([-1.0, 1.0], size=(3, N))
    amp = np.max(np.abs(_replay(case, res.y[:N], u_prev, R, xi=xi) - base), axis=1) / scale / EPS_F
    tol = e_in + N_OPS * amp * EPS_F
    assert np.all(np.max(np.abs(base - dbl), axis=1) <= 1e-12 * np.maximum(scale, 1))   # double build = CasADi
    assert np.all(err <= tol), f"{name}: error {err} > bound {tol} (inputs {e_in}, amplification {amp})"
    assert np.all(err > 0) and np.all(err < 1e-4)      # float is float: not bit-equal, but close
