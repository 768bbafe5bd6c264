"""The observer run open loop on recorded data (``observe``): against an exact discrete
propagation for a = 1, and against the estimates the same observer produced inside a closed loop."""

import dataclasses

import numpy as np
import pytest
from scipy.linalg import expm

from frictionlab.integrate import Horizon, Tolerances
from frictionlab.loop import simulate
from frictionlab.observers import ESO, observe


def exact_linear_observe(eso: ESO, t, y, u, xhat0):
    """Exact solution of the a = 1 observer for the inputs ``observe`` documents: y linear between
    samples (first-order hold) and u held (zero-order hold). The augmented state
    Z = (x̂, v̂, δ̂, y, ẏ, u) is linear with constant matrix on each interval, so
    Z(t_{k+1}) = expm(A·h_k)·Z(t_k), with (y, ẏ, u) reset to the k-th sample at each t_k."""
    l1, l2, l3, m = eso.l1, eso.l2, eso.l3, eso.m
    A = np.zeros((6, 6))
    A[0, :] = [-l1, 1, 0, l1, 0, 0]
    A[1, :] = [-l2, 0, 1, l2, 0, 1 / m]
    A[2, :] = [-l3, 0, 0, l3, 0, 0]
    A[3, 4] = 1.0
    X = np.zeros((3, t.size))
    X[:, 0] = xhat0
    slopes = np.diff(y) / np.diff(t)
    Phi = expm(A[None, :, :] * np.diff(t)[:, None, None])      # all intervals in one batch
    for k in range(t.size - 1):
        Z = np.r_[X[:, k], y[k], slopes[k], u[k]]
        X[:, k + 1] = (Phi[k] @ Z)[:3]
    return X


def recorded_data(n=1500, seed=0):
    rng = np.random.default_rng(seed)
    t = np.r_[0.0, np.cumsum(rng.uniform(0.5e-3, 1.5e-3, n - 1))]     # non-uniform sampling
    y = 0.3 * np.sin(3 * t) + 0.1 * t
    u = 0.05 * np.cos(5 * t) + 0.01 * rng.standard_normal(n)           # a jagged torque record
    return t, y, u


def test_linear_observer_matches_exact_propagation():
    eso = ESO(a=1.0)
    t, y, u = recorded_data()
    xhat0 = np.array([0.01, -0.1, 5.0])
    scale = np.array([1.0, 1.0, 100.0])                                # observe's disturbance_scale
    exact = exact_linear_observe(eso, t, y, u, xhat0)
    peak = np.max(np.abs(exact / scale[:, None]), axis=1, keepdims=True)
    max_err = {}
    for rtol in (1e-6, 1e-8, 1e-10):
        tol = Tolerances(rtol=rtol, atol=rtol * 1e-2)
        est = observe(eso, t, y, u, xhat0=tuple(xhat0), tol=tol, disturbance_scale=scale[2])
        X = np.vstack([est["xhat"], est["vhat"], est["dhat"]])
        err = np.abs((X - exact) / scale[:, None])
        # Error in units of the requested tolerance on the scaled states. Every sample interval
        # is a fresh CVODES start (u jumps there) with its own local error of ~1 unit; the
        # observer remembers them for ~1/|slowest pole| = 0.5 s, i.e. ~500 intervals of 1 ms,
        # so up to ~10³ units accumulate (measured 800 at rtol 1e-10). Accept 1500; a
        # misplaced hold (y or u applied on the wrong interval) shows as ~10⁵ units.
        units = float(np.max(err / (tol.atol + tol.rtol * peak)))
        assert units < 1500, (rtol, units)
        max_err[rtol] = float(np.max(err))
        np.testing.assert_allclose(est["Fhat"], -eso.m * est["dhat"], rtol=1e-15)
        np.testing.assert_array_equal(est["t"], t)
    # and the error follows the tolerance: 100x tighter, at least 30x smaller (measured ~50x)
    assert max_err[1e-6] / max_err[1e-8] >= 30 and max_err[1e-8] / max_err[1e-10] >= 30, max_err


def test_linear_observer_recovers_constant_disturbance():
    # y = ½·a0·t² under constant torque u: the true disturbance δ = a0 − u/m is constant, and the
    # a = 1 observer's error decays like its slowest pole (−2 1/s): after 12 s, e^-24 ~ 4e-11.
    eso = ESO(a=1.0)
    a0, u0 = 0.8, 0.001
    t = np.linspace(0.0, 12.0, 1201)
    est = observe(eso, t, 0.5 * a0 * t**2, np.full(t.size, u0), tol=Tolerances(rtol=1e-11, atol=1e-13))
    delta = a0 - u0 / eso.m
    assert est["dhat"][-1] == pytest.approx(delta, rel=1e-6)
    assert est["vhat"][-1] == pytest.approx(a0 * t[-1], rel=1e-6)
    assert est["Fhat"][-1] == pytest.approx(-eso.m * delta, rel=1e-6)


@pytest.mark.parametrize("case_name", ["pd_lin", "pd_nl"])
def test_open_loop_observer_reproduces_closed_loop_estimates(paper, case_name):
    # Inside the closed loop the observer sees the exact y(t) and u(t). Replayed from the 0.2 ms
    # record, y is interpolated linearly (error <= h²·max|ÿ|/8 ~ 1e-8 rad) and u is held (error
    # <= max|Δu| ~ 6e-5 N·m per sample): the estimates differ by the observer's response to that
    # input error, first order in h (measured 6e-6 rad in x̂ and 5e-5·Fs in F̂, halving with h).
    # Bounds with a ~20x margin: 1e-4 rad and 1e-3·Fs.
    case = paper.case(case_name)
    res = simulate(paper.plant, paper.reference, case, horizon=Horizon(t_end=2.0, dt_out=2e-4),
                   tol=Tolerances(rtol=1e-9, atol=1e-11), actuator=paper.actuator)
    est = observe(case.observer, res.t, res.x, res.u, tol=Tolerances(rtol=1e-9, atol=1e-11))
    Fs = paper.plant.friction.Fs
    assert np.max(np.abs(est["xhat"] - res.xhat)) < 1e-4
    assert np.max(np.abs(est["Fhat"] - res.Fhat)) < 1e-3 * Fs
    # and the estimate follows the true friction after the first breakaway: measured RMS
    # 0.1004·Fs for the linear, 0.1696·Fs for the nonlinear observer on 1.5-2 s. Bands of ±10 %
    # (the integration error is ~1e-4·Fs): l2 or l3 doubled moves them by 30-35 % (measured; l1
    # and the observer's m doubled move them by < 1 %, which the first two checks cover).
    late = res.t > 1.5
    measured = {"pd_lin": 0.1004, "pd_nl": 0.1696}[case_name]
    assert np.sqrt(np.mean((est["Fhat"][late] - res.F[late]) ** 2)) == pytest.approx(measured * Fs, rel=0.1)


def test_observer_mass_is_its_own_parameter():
    # The observer uses its own nominal m (ESO.m), not the plant's: doubling it changes the
    # steady δ̂ for the same records exactly as δ = ÿ − u/m predicts.
    t = np.linspace(0.0, 12.0, 1201)
    a0, u0 = 0.8, 0.001
    tol = Tolerances(rtol=1e-11, atol=1e-13)
    for m in (0.0025, 0.005):
        eso = dataclasses.replace(ESO(a=1.0), m=m)
        est = observe(eso, t, 0.5 * a0 * t**2, np.full(t.size, u0), tol=tol)
        assert est["dhat"][-1] == pytest.approx(a0 - u0 / m, rel=1e-6)
