"""LuGre friction (paper eqs. 2-3) against closed forms: the static map at constant velocity, the
bristle bound |z| <= Fs/σ0, and the presliding stiffness σ0."""

import dataclasses

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from frictionlab.integrate import Tolerances, cvodes, run, scaled_dae
from frictionlab.model import LuGre, Plant, lugre, plant_ode, static_friction, stribeck

FR = LuGre()                                   # the paper's parameters
FR_VISCOUS = dataclasses.replace(FR, sigma2=0.01)
TIGHT = Tolerances(rtol=1e-11, atol=1e-13)

VELOCITIES = [1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0]


def relaxation_rate(fr: LuGre, v: float) -> float:
    """λ = σ0|v|/g(v) [1/s]: at constant v, z relaxes to its steady value like exp(−λ t)."""
    return fr.sigma0 * abs(v) / float(stribeck(fr, v))


def constant_velocity_run(fr: LuGre, v: float, n_tau: float = 30.0):
    """Plant driven by the input law u = F(x) (so v̇ = 0 and v stays v0), from z = 0, over
    n_tau relaxation times. Returns (t, x, v, z, F) on the output grid."""
    def input_law(t, x):                       # cancel the friction exactly: v̇ = (u − F)/m = 0
        return lugre(fr, x[2], x[1])[1]

    plant = Plant(friction=fr)
    ode = plant_ode(plant, input_law)
    t_end = n_tau / relaxation_rate(fr, v)
    tgrid = np.linspace(0.0, t_end, 301)
    scale = np.array([max(abs(v) * t_end, 1.0), max(abs(v), 1e-12), fr.z_max])
    dae, _ = scaled_dae(ode["t"], ode["x"], ode["ode"], scale)
    out, _, _ = run(cvodes("const_v", dae, tgrid, TIGHT), case=f"v={v}", x0=np.array([0.0, v, 0.0]) / scale)
    X = out["xf"] * scale[:, None]
    F_fn = ca.Function("F", [ode["x"]], [ode["F_expr"]]).map(tgrid.size)
    return tgrid, X[0], X[1], X[2], np.asarray(F_fn(X)).ravel()


@pytest.mark.parametrize("fr", [FR, FR_VISCOUS], ids=["paper", "viscous"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("speed", VELOCITIES)
def test_constant_velocity_converges_to_static_map(fr, sign, speed):
    v = sign * speed
    t, x, vel, z, F = constant_velocity_run(fr, v)
    # v is held exactly (the input law cancels F): a drift would invalidate the comparison.
    np.testing.assert_allclose(vel, v, rtol=1e-9)
    # After 30 relaxation times the transient is e^-30 ~ 1e-13: the residual against the static
    # map is integration error (rtol 1e-11), far below the 1e-6 the issue asks for.
    F_static = float(static_friction(fr, v))
    assert F[-1] == pytest.approx(F_static, rel=1e-6)
    # The whole transient is the closed form z(t) = z_ss (1 − exp(−λ t)) for constant v; error in
    # units of the requested tolerance on the scaled state z/z_max: accept < 50 (CVODES's global
    # error is a modest multiple of its local tolerance on this monotone, one-mode problem).
    lam = relaxation_rate(fr, v)
    z_ss = float(stribeck(fr, v)) * np.sign(v) / fr.sigma0
    z_exact = z_ss * (1 - np.exp(-lam * t))
    err = np.max(np.abs(z - z_exact) / fr.z_max) / (TIGHT.rtol * np.max(np.abs(z_exact) / fr.z_max) + TIGHT.atol)
    assert err < 50, err


def test_static_map_closed_form():
    v = np.array([-10, -1, -0.1, -1e-4, 1e-4, 0.1, 1, 10])
    expected = (FR_VISCOUS.Fc + (FR_VISCOUS.Fs - FR_VISCOUS.Fc) * np.exp(-(v / FR_VISCOUS.vs) ** 2)) * np.sign(v) \
        + FR_VISCOUS.sigma2 * v
    np.testing.assert_allclose(static_friction(FR_VISCOUS, v), expected, rtol=1e-15)
    # the same function on CasADi expressions
    vs = ca.SX.sym("v")
    fn = ca.Function("s", [vs], [static_friction(FR_VISCOUS, vs)]).map(v.size)
    np.testing.assert_allclose(np.asarray(fn(v[None, :])).ravel(), expected, rtol=1e-15)


# Random velocity profiles: v(t) = p0 + Σ_k A_k sin(ω_k t + φ_k), three harmonics. One integrator,
# the profile enters as parameters, so each hypothesis example is one CVODES call.
N_HARM = 3
_t, _z, _p = ca.SX.sym("t"), ca.SX.sym("z"), ca.SX.sym("p", 1 + 3 * N_HARM)
_v = _p[0] + sum(_p[1 + 3 * k] * ca.sin(_p[2 + 3 * k] * _t + _p[3 + 3 * k]) for k in range(N_HARM))
_zdot, _ = lugre(FR, _z * FR.z_max, _v)
_TGRID = np.linspace(0.0, 2.0, 2001)
BOUND_TOL = Tolerances(rtol=1e-10, atol=1e-12)
BRISTLE = cvodes("bristle", {"t": _t, "x": _z, "p": _p, "ode": _zdot / FR.z_max}, _TGRID, BOUND_TOL)

harmonic = st.tuples(st.floats(-5.0, 5.0), st.floats(0.1, 60.0), st.floats(0.0, 2 * np.pi))


@settings(max_examples=60)  # one CVODES call (~30 ms) per example
@given(offset=st.floats(-2.0, 2.0), harmonics=st.lists(harmonic, min_size=N_HARM, max_size=N_HARM),
       z0=st.floats(-1.0, 1.0))
def test_bristle_bound_for_random_velocity_profiles(offset, harmonics, z0):
    # Velocities up to ~17 rad/s and 60 rad/s wiggles (frequent reversals), z0 anywhere inside
    # the bound. On |z| = Fs/σ0 ≥ g(v)/σ0, sgn(z)·ż <= 0, so the bound is invariant; the
    # integrator may overshoot it by its error, ~1e3·atol on the scaled state z/z_max.
    p = [offset] + [c for h in harmonics for c in h]
    out, _, _ = run(BRISTLE, case="bristle bound", x0=z0, p=p)
    zs = np.asarray(out["xf"]).ravel()   # z / (Fs/σ0)
    assert np.all(np.isfinite(zs))
    assert np.max(np.abs(zs)) <= 1.0 + 1e-9


@pytest.mark.parametrize("amplitude", [1e-8, 1e-7, 1e-6])
def test_presliding_stiffness_is_sigma0(amplitude):
    # Prescribed tiny displacement x(t) = A(1 − cos t)/2. For |z| <= A the nonlinear term
    # σ0|v|z/g(v) is at most σ0·A/Fc times v, so z = x·(1 + O(σ0 A/Fc)) and F = σ0 z + σ1 ż:
    # a least-squares fit F ≈ k·x + c·v gives k = σ0 to relative σ0·A/Fc. (c ≈ σ1 is not
    # asserted: σ1·v is 1/280 of σ0·x here, so the fit leaves c poorly determined.)
    t, z = ca.SX.sym("t"), ca.SX.sym("z")
    A = amplitude
    xt, vt = A * (1 - ca.cos(t)) / 2, A * ca.sin(t) / 2
    zdot, force = lugre(FR, z, vt)
    tgrid = np.linspace(0.0, np.pi, 401)
    dae, _ = scaled_dae(t, z, zdot, [A], None)
    out, _, _ = run(cvodes("presliding", dae, tgrid, TIGHT), case="presliding", x0=0.0)
    zg = np.asarray(out["xf"]).ravel() * A
    fns = ca.Function("fx", [t, z], [xt, vt, force]).map(tgrid.size)
    X, V, F = (np.asarray(a).ravel() for a in fns(tgrid[None, :], zg[None, :]))
    (k, c), *_ = np.linalg.lstsq(np.column_stack([X, V]), F, rcond=None)
    bound = FR.sigma0 * A / FR.Fc
    assert abs(k / FR.sigma0 - 1) <= bound
    assert abs(k / FR.sigma0 - 1) < 2e-3


def test_presliding_static_deflection_of_the_plant():
    # A constant torque U well below Fc holds the axis in presliding: at rest F = σ0 z = U, and
    # x − z = ∫σ0|v|z/g dt <= (σ0·max|z|/Fc)·∫|v| dt. With max|z| ≈ 1.1·U/σ0 (the overshoot of
    # the presliding step response, ζ ≈ 0.6) and ∫|v| dt ≈ 1.2·x∞ (both measured), x∞/z∞ − 1 is
    # at most ~1.3·U/Fc (measured 0.4·U/Fc): the static stiffness U/x∞ is σ0 to relative 3U/Fc.
    U = 1e-4
    plant = Plant()
    ode = plant_ode(plant, lambda t, x: U)
    tgrid = np.linspace(0.0, 0.2, 201)            # ζ ≈ 0.6 at √(σ0/m) ≈ 335 rad/s: settled in 0.2 s
    scale = np.array([U / FR.sigma0, 1e-3, U / FR.sigma0])
    dae, _ = scaled_dae(ode["t"], ode["x"], ode["ode"], scale)
    out, _, _ = run(cvodes("deflection", dae, tgrid, TIGHT), case="deflection", x0=np.zeros(3))
    x_inf, v_inf, z_inf = out["xf"][:, -1] * scale
    assert z_inf == pytest.approx(U / FR.sigma0, rel=1e-8)   # F = σ0 z at rest, exactly U
    assert abs(v_inf) < 1e-9
    stiffness = U / x_inf
    assert abs(stiffness / FR.sigma0 - 1) <= 3 * U / FR.Fc
