"""The studies' values, not only their presence: the sensitivity variants change what they say
they change, Fig. 4's open-loop observers give the estimates an independent integration of the
observer gives on the same motion (and the errors against the truth the report states), and an
expression reference written in a scenario TOML has the derivatives worked out by hand."""

import dataclasses
import math
import os

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline
from scipy.signal import lsim

from frictionlab import scenario
from frictionlab.integrate import Horizon, Tolerances
from frictionlab.loop import Case, simulate
from frictionlab.loop.open_loop import simulate_open_loop
from frictionlab.model import reference_function
from frictionlab.observers import ESO
from frictionlab.studies import report, reproduce


# ---------------------------------------------------------------------------------------------
# Sensitivity variants
# ---------------------------------------------------------------------------------------------
def test_bandwidth_variant_scales_the_gains_and_moves_every_pole_by_k(paper):
    base = paper.case("pd_nl_rej")
    o = base.observer
    for k in reproduce.BANDWIDTH_FACTORS + (3.0,):
        v = reproduce._variant(base, "bandwidth", k).observer
        assert (v.l1, v.l2, v.l3) == pytest.approx((k * o.l1, k**2 * o.l2, k**3 * o.l3), rel=1e-15)
        assert (v.a, v.eps, v.m) == (o.a, o.eps, o.m)
        # s³ + k·l1 s² + k²·l2 s + k³·l3 = k³·p(s/k): every root scaled by k
        np.testing.assert_allclose(np.sort_complex(v.linear_poles()), np.sort_complex(k * o.linear_poles()),
                                   rtol=1e-10)
    assert reproduce._variant(base, "bandwidth", 2.0).controller == base.controller


@pytest.mark.parametrize("parameter, value, check", [
    ("l1", 1.5, lambda b, v: (v.observer.l1, v.observer.l2, v.observer.l3) == (1.5 * b.observer.l1, b.observer.l2, b.observer.l3)),
    ("l2", 0.5, lambda b, v: (v.observer.l1, v.observer.l2, v.observer.l3) == (b.observer.l1, 0.5 * b.observer.l2, b.observer.l3)),
    ("l3", 1.5, lambda b, v: (v.observer.l1, v.observer.l2, v.observer.l3) == (b.observer.l1, b.observer.l2, 1.5 * b.observer.l3)),
    ("l_all", 0.5, lambda b, v: (v.observer.l1, v.observer.l2, v.observer.l3)
     == (0.5 * b.observer.l1, 0.5 * b.observer.l2, 0.5 * b.observer.l3)),
    ("eps", 1e-3, lambda b, v: v.observer.eps == 1e-3 and v.controller.eps == 1e-3
     and v.controller.kp == b.controller.kp and v.observer.l1 == b.observer.l1),
    ("feedforward", False, lambda b, v: v.controller.feedforward is False and v.observer == b.observer),
    ("horizon", 10.0, lambda b, v: v == b),
])
def test_each_variant_changes_only_its_parameter(paper, parameter, value, check):
    base = paper.case("npd_nl_rej")
    assert check(base, reproduce._variant(base, parameter, value))


def test_variant_rms_is_the_rms_of_the_varied_loop(paper):
    # The study's row for bandwidth k is the RMS of a loop built here by hand with l1·k, l2·k²,
    # l3·k³ (a 2 s horizon keeps it fast). Same model, same tolerances: equal to round-off.
    sc = dataclasses.replace(paper, horizon=Horizon(t_end=2.0, dt_out=1e-3))
    base = sc.case("pd_lin_rej")
    for k in reproduce.BANDWIDTH_FACTORS:
        row = reproduce._run_variant((sc, "bandwidth", k, base))
        o = base.observer
        by_hand = Case("k", base.controller, ESO(l1=o.l1 * k, l2=o.l2 * k**2, l3=o.l3 * k**3, a=o.a, eps=o.eps, m=o.m))
        want = simulate(sc.plant, sc.reference, by_hand, horizon=sc.horizon, tol=sc.tolerances,
                        actuator=sc.actuator).metrics["rms_rad"]
        assert row["rms_rad"] == pytest.approx(want, rel=1e-12)
        assert row["ratio"] == pytest.approx(want / reproduce.PAPER_RMS["pd_lin_rej"], rel=1e-12)


def test_sensitivity_plan_covers_each_reported_case_once_per_variant(paper):
    plan = reproduce.sensitivity_plan(paper)
    keys = [(p, v, c.name) for p, v, c in plan]
    assert len(keys) == len(set(keys))
    per_case = len(reproduce.EPS_VALUES) + len(reproduce.HORIZON_FACTORS) + 4 * len(reproduce.GAIN_FACTORS) \
        + len(reproduce.BANDWIDTH_FACTORS) + 2
    for name in reproduce.REPORTED:
        assert sum(1 for k in keys if k[2] == name) == per_case
    assert {v for p, v, c in keys if p == "horizon"} == {f * paper.horizon.t_end for f in reproduce.HORIZON_FACTORS}


# ---------------------------------------------------------------------------------------------
# Fig. 4: the observers in open loop on the spring-driven plant
# ---------------------------------------------------------------------------------------------
T4 = 4.0


@pytest.fixture(scope=lambda fixture_name, config: "function" if os.environ.get("MUTANT_UNDER_TEST") else "module")
def fig4(paper):
    obs = {paper.case(n).observer_label: paper.case(n).observer for n in ("pd_lin_rej", "pd_nl_rej")}
    torque = lambda t, x: report.SPRING_K * (report.SPRING_A * ca.sin(report.SPRING_W * t) - x[0])  # noqa: E731
    ol = simulate_open_loop(paper.plant, torque, obs, horizon=Horizon(T4, 1e-3),
                            tol=Tolerances(rtol=1e-10, atol=1e-12))
    return obs, ol


def _truth_inputs(ol):
    """y(t) = x(t) as a cubic spline through the 1 ms record and u(t) = K·(A·sin(W t) − y(t)), the
    spring drive, so that the inputs between samples are not a hold of the record."""
    y = CubicSpline(ol.t, ol.x)
    u = lambda t: report.SPRING_K * (report.SPRING_A * np.sin(report.SPRING_W * t) - y(t))  # noqa: E731
    return y, u


def test_fig4_linear_observer_against_scipy_lsim(fig4):
    # The a = 1 observer is the LTI system ẋ̂ = A x̂ + B (y, u); scipy's lsim propagates it exactly
    # for piecewise-linear inputs, here on a 0.1 ms grid from the spline of the recorded motion.
    obs, ol = fig4
    o = obs["linear"]
    A = np.array([[-o.l1, 1, 0], [-o.l2, 0, 1], [-o.l3, 0, 0]], dtype=float)
    B = np.array([[o.l1, 0], [o.l2, 1 / o.m], [o.l3, 0]])
    C = np.array([[1, 0, 0], [0, 1, 0], [0, 0, -o.m]], dtype=float)
    t = np.linspace(0, T4, 40001)
    y, u = _truth_inputs(ol)
    _, out, _ = lsim((A, B, C, np.zeros((3, 2))), np.column_stack([y(t), u(t)]), t, X0=np.zeros(3))
    est = ol.estimates["linear"]
    # Differences: spline error of y (~h⁴·max|x''''|, h = 1 ms) and lsim's linear interpolation
    # on 0.1 ms; measured 3.0e-8 rad, 5.6e-7 rad/s, 7.3e-9 N·m. Bounds ~20x that, far below the
    # 0.1 rad, 1 rad/s, 0.1 N·m the estimates err from the truth.
    assert np.max(np.abs(out[::10, 0] - est["xhat"])) < 5e-7
    assert np.max(np.abs(out[::10, 1] - est["vhat"])) < 1e-5
    assert np.max(np.abs(out[::10, 2] - est["Fhat"])) < 2e-7


def test_fig4_nonlinear_observer_against_scipy_lsoda(fig4):
    # The a = 1/3 observer integrated by scipy's LSODA (its own step and stiffness control) from
    # eqs. (4)-(5) written here in numpy, on the same spline-interpolated motion.
    obs, ol = fig4
    o = obs["nonlinear"]
    y, u = _truth_inputs(ol)

    def rhs(t, xh):
        e = xh[0] - y(t)
        g = np.abs(e) ** o.a * np.sign(e) if abs(e) > o.eps else e / o.eps ** (1 - o.a)
        return [xh[1] - o.l1 * g, u(t) / o.m + xh[2] - o.l2 * g, -o.l3 * g]

    sol = solve_ivp(rhs, (0, T4), np.zeros(3), method="LSODA", t_eval=ol.t, rtol=1e-9, atol=1e-11)
    assert sol.success
    est = ol.estimates["nonlinear"]
    # measured 1.3e-8 rad, 1.2e-6 rad/s, 6.3e-9 N·m; bounds ~20x that
    assert np.max(np.abs(sol.y[0] - est["xhat"])) < 3e-7
    assert np.max(np.abs(sol.y[1] - est["vhat"])) < 2e-5
    assert np.max(np.abs(-o.m * sol.y[2] - est["Fhat"])) < 2e-7


def test_fig4_estimates_against_the_truth(fig4, paper):
    # What Fig. 4 shows with the paper's gains, measured on 1-4 s (after the first breakaway):
    # RMS x̂ − x 0.12 rad (linear) and 6.3e-3 rad (nonlinear); v̂ − v 1.15 and 0.58 rad/s;
    # F̂ − F 0.14 N·m for both (~0.36·Fs: the printed gains put the slowest observer pole near
    # −2 1/s, too slow for the friction's reversals). Bands of ±25 % around the measurements: a
    # factor 2 in a gain, m or the sign of the injection leaves them.
    _, ol = fig4
    late = ol.t >= 1.0
    rms = lambda a, b: float(np.sqrt(np.mean((a[late] - b[late]) ** 2)))  # noqa: E731
    lin, nl = ol.estimates["linear"], ol.estimates["nonlinear"]
    measured = {("linear", "x"): 0.1204, ("nonlinear", "x"): 0.006256, ("linear", "v"): 1.146,
                ("nonlinear", "v"): 0.5794, ("linear", "F"): 0.1421, ("nonlinear", "F"): 0.1424}
    for (name, what), value in measured.items():
        est = {"linear": lin, "nonlinear": nl}[name]
        got = rms(est[{"x": "xhat", "v": "vhat", "F": "Fhat"}[what]], {"x": ol.x, "v": ol.v, "F": ol.F}[what])
        assert got == pytest.approx(value, rel=0.25), (name, what, got)
    # the paper's claim of Fig. 4: the nonlinear observer tracks the position far better
    assert rms(nl["xhat"], ol.x) < 0.1 * rms(lin["xhat"], ol.x)
    # the friction output is the LuGre torque of the plant's own bristle state (σ2 = 0 here)
    fr = paper.plant.friction
    g = fr.Fc + (fr.Fs - fr.Fc) * np.exp(-(ol.v / fr.vs) ** 2)
    zdot = ol.v - fr.sigma0 * np.abs(ol.v) * ol.z / g
    np.testing.assert_allclose(ol.F, fr.sigma0 * ol.z + fr.sigma1 * zdot, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(ol.z)) <= fr.z_max and np.max(np.abs(ol.z)) > 0.5 * fr.z_max
    assert ol.stats["nsteps"] > 0 and ol.sim_wall_s > 0
    # and the open loop is the spring drive: u = K·(A sin(W t) − x) on the grid
    np.testing.assert_allclose(ol.u, report.SPRING_K * (report.SPRING_A * np.sin(report.SPRING_W * ol.t) - ol.x),
                               rtol=0, atol=1e-14)


# ---------------------------------------------------------------------------------------------
# The expression reference, from a scenario TOML to the loop
# ---------------------------------------------------------------------------------------------
EXPRESSION_TOML = scenario.preset_text("paper").replace(
    'kind = "paper"', 'kind = "expression"\nexpression = "0.3*sin(2*t)*(1-exp(-t**2)) + pi/10"', 1)


def test_expression_reference_from_toml_has_the_hand_derivatives():
    sc = scenario.parse(EXPRESSION_TOML)
    t = np.linspace(0.0, 6.0, 601)
    xr, vr, ar = (np.asarray(a).ravel() for a in reference_function(sc.reference).map(t.size)(t[None, :]))
    s, c, g = np.sin(2 * t), np.cos(2 * t), np.exp(-t**2)
    h, h1, h2 = 1 - g, 2 * t * g, (2 - 4 * t**2) * g
    np.testing.assert_allclose(xr, 0.3 * s * h + math.pi / 10, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(vr, 0.3 * (2 * c * h + s * h1), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(ar, 0.3 * (-4 * s * h + 4 * c * h1 + s * h2), rtol=1e-12, atol=1e-13)
    # ... and it is the reference the loop tracks
    res = simulate(sc.plant, sc.reference, sc.case("npd_nl_rej"), horizon=Horizon(1.0, 1e-2), tol=sc.tolerances)
    tt = res.t
    gg = np.exp(-tt**2)
    np.testing.assert_allclose(res.xr, 0.3 * np.sin(2 * tt) * (1 - gg) + math.pi / 10, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(res.vr, 0.3 * (2 * np.cos(2 * tt) * (1 - gg) + np.sin(2 * tt) * 2 * tt * gg),
                               rtol=1e-12, atol=1e-13)
