"""Han's fal (paper eq. 5): the branch-free form used in every model against the paper's
two-branch definition (numpy reference), oddness, continuity at ±ε and a finite Jacobian."""

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from frictionlab.observers import ESO, eso_function, fal, fal_two_branch, linear_zone_gain

EPS64 = np.finfo(float).eps

# Physical ranges: a in (0, 1] (a = 1 is linear), linear zones from 0.1 mrad to 0.1 rad, errors
# up to a few rad (the paper's reference spans ±1.33 rad).
a_values = st.floats(min_value=0.05, max_value=1.0)
eps_values = st.floats(min_value=1e-4, max_value=0.1)
e_values = st.floats(min_value=-5.0, max_value=5.0, allow_subnormal=False)


def _fal_fn():
    e, a, eps = ca.SX.sym("e"), ca.SX.sym("a"), ca.SX.sym("eps")
    y = fal(e, a, eps)
    return (ca.Function("fal", [e, a, eps], [y]),
            ca.Function("dfal", [e, a, eps], [ca.jacobian(y, e)]))


FAL, DFAL = _fal_fn()


def f(e, a, eps):
    return float(FAL(e, a, eps))


def df(e, a, eps):
    return float(DFAL(e, a, eps))


@settings(max_examples=200)  # cheap: a few CasADi function calls per example
@given(e=e_values, a=a_values, eps=eps_values)
def test_equals_two_branch_to_round_off(e, a, eps):
    # Both forms are one libm pow (<= 1 ulp) and one multiply or division (0.5 ulp); the pow
    # arguments differ (|e|^(a-1) vs |e|^a), so allow 8 ulp of the result, relative.
    ref = float(fal_two_branch(e, a, eps))
    assert f(e, a, eps) == pytest.approx(ref, rel=8 * EPS64, abs=0.0)


@pytest.mark.parametrize("a", [1.0 / 3.0, 0.5, 1.0])
def test_equals_two_branch_on_dense_grid(a):
    eps = 0.01
    e = np.concatenate([np.linspace(-3, 3, 20001), eps * (1 + np.linspace(-1e-6, 1e-6, 101)),
                        -eps * (1 + np.linspace(-1e-6, 1e-6, 101)), [0.0, eps, -eps]])
    got = np.asarray(FAL.map(e.size)(e[None, :], a, eps)).ravel()
    ref = fal_two_branch(e, a, eps)
    np.testing.assert_allclose(got, ref, rtol=8 * EPS64, atol=0.0)  # as above: a few ulp


@settings(max_examples=200)  # cheap: a few CasADi function calls per example
@given(e=e_values, a=a_values, eps=eps_values)
def test_odd_exactly(e, a, eps):
    # fabs and fmax are symmetric and the sign enters only through the factor e: exact.
    assert f(-e, a, eps) == -f(e, a, eps)


@pytest.mark.parametrize("a", [0.2, 1.0 / 3.0, 0.75])
@pytest.mark.parametrize("eps", [1e-3, 0.01, 0.1])
def test_continuous_at_linear_zone_edges(a, eps):
    # fal is Lipschitz with constant ε^(a-1) (the linear-zone slope, its largest slope), so a
    # step h away from ±ε moves it by at most ε^(a-1)·h (plus a few ulp of round-off).
    L = linear_zone_gain(a, eps)
    for edge in (eps, -eps):
        f0 = f(edge, a, eps)
        assert f0 == pytest.approx(np.sign(edge) * eps**a, rel=8 * EPS64)
        for h in (1e-6, 1e-9, 1e-12):
            for side in (-1, 1):
                jump = abs(f(edge + side * h * eps, a, eps) - f0)
                assert jump <= L * h * eps + 8 * EPS64 * abs(f0)


@pytest.mark.parametrize("a", [0.2, 1.0 / 3.0, 0.5, 1.0])
def test_jacobian_finite_at_zero_and_edges(a):
    eps = 0.01
    slope_in, slope_out = eps ** (a - 1), a * eps ** (a - 1)  # one-sided slopes at ε
    assert df(0.0, a, eps) == pytest.approx(slope_in, rel=8 * EPS64)
    for edge in (eps, -eps):
        d = df(edge, a, eps)
        assert np.isfinite(d)
        # CasADi splits the fmax derivative at a tie: the value lies between the one-sided slopes
        assert min(slope_in, slope_out) - 1e-12 <= d <= max(slope_in, slope_out) + 1e-12
        # one-sided: just inside the linear zone and just outside (closed form a|e|^(a-1))
        assert df(edge * (1 - 1e-9), a, eps) == pytest.approx(slope_in, rel=1e-12)
        e_out = edge * (1 + 1e-3)
        assert df(e_out, a, eps) == pytest.approx(a * abs(e_out) ** (a - 1), rel=1e-12)


@settings(max_examples=200)  # cheap: a few CasADi function calls per example
@given(e=e_values.filter(lambda x: abs(x) > 1e-3), a=a_values, eps=eps_values)
def test_jacobian_matches_central_difference_away_from_kinks(e, a, eps):
    # Away from the kinks at ±ε fal is smooth: a central difference with step h = 1e-8·max(|e|, ε)
    # has relative truncation error ~(h/|e|)² ~ 1e-16 and relative round-off ~EPS·|e|/h ~ 2e-8,
    # so 1e-6 is a safe bound as long as the stencil does not straddle a kink (skipped).
    h = 1e-8 * max(abs(e), eps)
    if abs(abs(e) - eps) < 10 * h:
        return
    fd = (f(e + h, a, eps) - f(e - h, a, eps)) / (2 * h)
    assert df(e, a, eps) == pytest.approx(fd, rel=1e-6)


def test_observer_jacobian_finite_when_error_is_zero():
    # The trap of casadi#1805: an if_else form has |e|^(a-1) = inf in the unused branch at
    # x̂ = y, and the Jacobian CVODES needs becomes NaN. The branch-free form stays finite.
    fn = eso_function()
    xhat, y, u = ca.SX.sym("xhat", 3), ca.SX.sym("y"), ca.SX.sym("u")
    p = ESO(a=1.0 / 3.0).vector()
    J = ca.Function("J", [xhat, y, u], [ca.jacobian(fn(xhat, y, u, p), ca.vertcat(xhat, y, u))])
    for e0 in (0.0, 0.01, -0.01):
        Jv = np.asarray(J([e0, 0.0, 0.0], 0.0, 0.0))
        assert np.all(np.isfinite(Jv)), Jv
