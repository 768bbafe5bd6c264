"""Reference trajectories: the AD derivatives of ``derivatives``/``reference_function`` against
hand-derived closed forms."""

import numpy as np
import pytest

from frictionlab.model import Expression, PaperReference, Sine, Step, reference_function

T = np.linspace(0.0, 40.0, 4001)
# The closed forms and the AD graph evaluate the same elementary functions in different orders:
# agreement to ~1e-13 relative (a few hundred ulp for the second derivative, which sums terms of
# both signs) plus 1e-13 absolute near the zeros.
RTOL, ATOL = 1e-12, 1e-13


def evaluate(ref, t):
    fn = reference_function(ref).map(t.size)
    return [np.asarray(a).ravel() for a in fn(t[None, :])]


def paper_closed_form(ref: PaperReference, t):
    A, w, c = ref.amplitude, ref.omega, ref.c
    q = A * np.sin(w * t)
    g = np.arctan(q)
    g1 = A * w * np.cos(w * t) / (1 + q**2)
    g2 = -A * w**2 * np.sin(w * t) / (1 + q**2) - 2 * q * (A * w * np.cos(w * t)) ** 2 / (1 + q**2) ** 2
    ex = np.exp(-c * t**3)
    h, h1, h2 = 1 - ex, 3 * c * t**2 * ex, (6 * c * t - 9 * c**2 * t**4) * ex
    return g * h, g1 * h + g * h1, g2 * h + 2 * g1 * h1 + g * h2


@pytest.mark.parametrize("ref", [PaperReference(), PaperReference(amplitude=-1.5, omega=2.0, c=0.3)])
def test_paper_reference_derivatives(ref):
    for got, want in zip(evaluate(ref, T), paper_closed_form(ref, T)):
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL)


def test_paper_reference_starts_at_rest():
    xr, vr, ar = evaluate(PaperReference(), np.array([0.0]))
    assert xr[0] == 0.0 and vr[0] == 0.0 and ar[0] == 0.0


@pytest.mark.parametrize("ref", [Step(), Step(amplitude=-0.3, t0=0.0, rise=1.5)])
def test_step_derivatives_and_smoothness(ref):
    t = np.linspace(0.0, ref.t0 + ref.rise + 1.0, 2001)
    s = np.clip((t - ref.t0) / ref.rise, 0, 1)
    A, r = ref.amplitude, ref.rise
    want = (A * (10 * s**3 - 15 * s**4 + 6 * s**5), A * (30 * s**2 - 60 * s**3 + 30 * s**4) / r,
            A * (60 * s - 180 * s**2 + 120 * s**3) / r**2)
    for got, w in zip(evaluate(ref, t), want):
        np.testing.assert_allclose(got, w, rtol=RTOL, atol=ATOL)
    # C² at both ends: velocity and acceleration vanish there (a bounded feedforward m·ẍ_r)
    _, vr, ar = evaluate(ref, np.array([ref.t0, ref.t0 + ref.rise]))
    np.testing.assert_allclose(np.r_[vr, ar], 0.0, atol=1e-12)


def test_sine_derivatives():
    ref = Sine(amplitude=0.7, frequency=0.3)
    w = 2 * np.pi * ref.frequency
    want = (0.7 * np.sin(w * T), 0.7 * w * np.cos(w * T), -0.7 * w**2 * np.sin(w * T))
    for got, x in zip(evaluate(ref, T), want):
        np.testing.assert_allclose(got, x, rtol=RTOL, atol=ATOL)


def test_expression_derivatives():
    ref = Expression("0.3*sin(2*t)*(1-exp(-t**2)) + pi*0.01*t")
    f, f1 = 0.3 * np.sin(2 * T), 0.6 * np.cos(2 * T)
    f2 = -1.2 * np.sin(2 * T)
    h, h1, h2 = 1 - np.exp(-T**2), 2 * T * np.exp(-T**2), (2 - 4 * T**2) * np.exp(-T**2)
    want = (f * h + np.pi * 0.01 * T, f1 * h + f * h1 + np.pi * 0.01, f2 * h + 2 * f1 * h1 + f * h2)
    for got, x in zip(evaluate(ref, T), want):
        np.testing.assert_allclose(got, x, rtol=RTOL, atol=ATOL)


def test_constant_expression_has_zero_derivatives():
    xr, vr, ar = evaluate(Expression("0.25"), T[:5])
    np.testing.assert_array_equal(xr, 0.25)
    np.testing.assert_array_equal(vr, 0.0)
    np.testing.assert_array_equal(ar, 0.0)


def test_reference_function_is_named():
    fn = reference_function(Sine())
    assert fn.name() == "reference" and fn.name_in() == ["t"] and fn.name_out() == ["xr", "vr", "ar"]
