"""The named CasADi functions that other tools load (plant, LuGre, observer, control law) and the
actuator's limit models, against formulas written out here."""

import math

import casadi as ca
import numpy as np
import pytest

from frictionlab.controllers import PARAM_NAMES as CONTROL_PARAMS
from frictionlab.controllers import PD, control_function
from frictionlab.model import LuGre, Plant, lugre_function, plant_function, plant_ode, static_friction
from frictionlab.model.actuator import RATE_TRACKING, Actuator, rate_limit_step, rate_limited_rhs, saturate
from frictionlab.observers import ESO, eso_function

FR = LuGre(sigma0=300.0, sigma1=0.8, sigma2=0.01, Fc=0.2, Fs=0.35, vs=0.05)
RNG = np.random.default_rng(7)


def lugre_ref(fr, z, v):
    g = fr.Fc + (fr.Fs - fr.Fc) * np.exp(-(v / fr.vs) ** 2)
    zdot = v - fr.sigma0 * abs(v) * z / g
    return zdot, fr.sigma0 * z + fr.sigma1 * zdot + fr.sigma2 * v


def fal_ref(e, a, eps):
    return abs(e) ** a * math.copysign(1.0, e) if abs(e) > eps else e / eps ** (1 - a)


def test_lugre_and_plant_functions():
    f, p = lugre_function(FR), plant_function(Plant(m=0.004, friction=FR))
    assert f.name_in() == ["z", "v"] and f.name_out() == ["zdot", "F"]
    assert p.name_in() == ["t", "x", "u"] and p.name_out() == ["xdot", "F"]
    for _ in range(20):
        z, v, x, u = RNG.uniform(-1, 1) * FR.z_max, RNG.normal(0, 0.3), RNG.normal(), RNG.normal(0, 0.4)
        zdot, F = lugre_ref(FR, z, v)
        got = [float(a) for a in f(z, v)]
        assert got == pytest.approx([zdot, F], rel=1e-12, abs=1e-14)
        xdot, Fp = (np.asarray(a).ravel() for a in p(RNG.uniform(0, 9), [x, v, z], u))
        np.testing.assert_allclose(xdot, [v, (u - F) / 0.004, zdot], rtol=1e-12, atol=1e-12)
        assert float(Fp[0]) == pytest.approx(F, rel=1e-12, abs=1e-14)


def test_static_friction_is_the_sliding_limit_of_lugre():
    # At constant v the bristle state settles where ż = 0, z = sgn(v)·g(v)/σ0, and F is then
    # the static map σ0·g(v)·sgn(v) + σ2·v (eq. 3), on numpy arrays and CasADi alike.
    v = np.array([-2.0, -0.1, -0.01, 0.003, 0.05, 1.5])
    g = FR.Fc + (FR.Fs - FR.Fc) * np.exp(-(v / FR.vs) ** 2)
    want = g * np.sign(v) + FR.sigma2 * v
    np.testing.assert_allclose(static_friction(FR, v), want, rtol=1e-14)
    np.testing.assert_allclose(np.asarray(static_friction(FR, ca.DM(v))).ravel(), want, rtol=1e-14)
    for vi, wi in zip(v, want):
        zdot, F = lugre_ref(FR, np.sign(vi) * (FR.Fc + (FR.Fs - FR.Fc) * np.exp(-(vi / FR.vs) ** 2)) / FR.sigma0, vi)
        assert abs(zdot) < 1e-12 and F == pytest.approx(wi, rel=1e-12)


@pytest.mark.parametrize("a", [1.0, 1 / 3])
def test_observer_and_control_functions(a):
    eso, pd = ESO(l1=6.0, l2=400.0, l3=900.0, a=a, eps=0.02, m=0.004), PD(kp=3.0, kd=0.02, a=a, eps=0.005, m=0.004,
                                                                          feedforward=True, rejection=True)
    fo, fc = eso_function(), control_function()
    assert fo.name_in() == ["xhat", "y", "u", "p"] and fc.name_in() == ["ref", "est", "p"]
    assert list(CONTROL_PARAMS) == ["kp", "kd", "a", "eps", "m", "feedforward", "rejection"]
    for _ in range(20):
        xh = np.array([RNG.normal(), RNG.normal(), RNG.normal(0, 80)])
        y, u = xh[0] + RNG.choice([1e-3, -0.01, 0.3]), RNG.normal(0, 0.3)
        g = fal_ref(xh[0] - y, a, 0.02)
        want = [xh[1] - 6.0 * g, u / 0.004 + xh[2] - 400.0 * g, -900.0 * g]
        np.testing.assert_allclose(np.asarray(fo(xh, y, u, eso.vector())).ravel(), want, rtol=1e-12, atol=1e-10)
        ref = np.array([RNG.normal(), RNG.normal(), RNG.normal(0, 5)])
        for ff, rej in ((True, True), (False, False), (True, False)):
            c = PD(kp=3.0, kd=0.02, a=a, eps=0.005, m=0.004, feedforward=ff, rejection=rej)
            want_u = (ff * 0.004 * ref[2] + 3.0 * fal_ref(ref[0] - xh[0], a, 0.005) + 0.02 * (ref[1] - xh[1])
                      - rej * 0.004 * xh[2])
            assert float(fc(ref, xh, c.vector())) == pytest.approx(want_u, rel=1e-12, abs=1e-14)
    assert pd.kind == ("pd" if a == 1.0 else "npd")


def test_torque_saturation():
    act = Actuator(u_max=0.3)
    u = np.array([-1.0, -0.3, -0.299, 0.0, 0.1, 0.3, 0.5])
    want = np.clip(u, -0.3, 0.3)
    np.testing.assert_array_equal(np.asarray(saturate(ca.DM(u), 0.3)).ravel(), want)
    np.testing.assert_array_equal(np.asarray(act.apply(ca.DM(u))).ravel(), want)
    assert act.saturates and not act.rate_limited and not Actuator().saturates
    assert Actuator().apply(5.0) == 5.0                       # no limit: the identity
    assert Actuator(rate_max=2.0).rate_limited


def test_rate_limit_models():
    # continuous: du_a/dt = r·tanh(ω·(u_c − u_a)/r): bounded by r, slope ω for small differences
    r = 3.0
    for d in (-10.0, -0.5, -1e-6, 0.0, 1e-6, 0.2, 4.0):
        got = float(rate_limited_rhs(ca.DM(d), ca.DM(0.0), r))
        assert got == pytest.approx(r * math.tanh(RATE_TRACKING * d / r), rel=1e-14, abs=1e-300)
        assert abs(got) < r or abs(d) * RATE_TRACKING / r > 18    # tanh rounds to 1 only far out
    assert float(rate_limited_rhs(ca.DM(1.5), ca.DM(1.5 - 1e-8), r)) == pytest.approx(RATE_TRACKING * 1e-8, rel=1e-6)
    # sampled: the applied torque moves towards the command by at most r·Ts per sample
    for cmd, prev, step, want in ((1.0, 0.0, 0.1, 0.1), (-1.0, 0.0, 0.1, -0.1), (0.05, 0.0, 0.1, 0.05),
                                  (0.2, 0.25, 0.1, 0.2), (-0.3, 0.25, 0.1, 0.15)):
        assert float(rate_limit_step(ca.DM(cmd), ca.DM(prev), step)) == pytest.approx(want, abs=1e-15)


def test_plant_ode_passes_time_and_state_to_the_input_law():
    plant = Plant(m=0.004, friction=FR)
    ode = plant_ode(plant, lambda t, x: 0.1 * ca.sin(3 * t) - 2.0 * x[0])
    f = ca.Function("f", [ode["t"], ode["x"]], [ode["ode"], ode["u_expr"], ode["F_expr"]])
    for _ in range(10):
        t, x = RNG.uniform(0, 5), np.array([RNG.normal(), RNG.normal(0, 0.3), RNG.uniform(-1, 1) * FR.z_max])
        xdot, u, F = (np.asarray(a).ravel() for a in f(t, x))
        zdot, F_want = lugre_ref(FR, x[2], x[1])
        u_want = 0.1 * math.sin(3 * t) - 2.0 * x[0]
        assert float(u[0]) == pytest.approx(u_want, rel=1e-13, abs=1e-15)
        np.testing.assert_allclose(xdot, [x[1], (u_want - F_want) / 0.004, zdot], rtol=1e-12, atol=1e-12)
        assert float(F[0]) == pytest.approx(F_want, rel=1e-12, abs=1e-15)


def test_static_friction_at_rest_and_on_symbols():
    assert static_friction(FR, np.array([0.0]))[0] == 0.0          # sgn(0) = 0: no torque at rest
    v = ca.SX.sym("v")
    f = ca.Function("sf", [v], [static_friction(FR, v)])
    for vi in (-0.3, 0.0, 0.02, 2.0):
        want = 0.0 if vi == 0 else (FR.Fc + (FR.Fs - FR.Fc) * math.exp(-(vi / FR.vs) ** 2)) * math.copysign(1, vi) \
            + FR.sigma2 * vi
        assert float(f(vi)) == pytest.approx(want, rel=1e-14, abs=0)


def test_linear_poles_are_the_roots_of_the_error_polynomial():
    eso = ESO(l1=6.0, l2=400.0, l3=900.0)
    for k in (1.0, 2.5):
        s = eso.linear_poles(k) if k != 1.0 else eso.linear_poles()
        assert s.size == 3
        for si in s:                                   # s³ + k·l1 s² + k·l2 s + k·l3 = 0
            assert abs(si**3 + k * 6.0 * si**2 + k * 400.0 * si + k * 900.0) < 1e-9 * (1 + abs(si) ** 3)
        assert np.prod(-s).real == pytest.approx(k * 900.0, rel=1e-12)
        assert np.sum(-s).real == pytest.approx(k * 6.0, rel=1e-12)


def test_summary_keeps_integer_counts_and_float_values():
    from frictionlab.loop import SimResult

    z = np.zeros(3)
    res = SimResult(case="c", t=z, x=z, v=z, z=z, xhat=z, vhat=z, Fhat=z, u=z, F=z, xr=z, vr=z,
                    metrics={"rms_rad": 0.5}, stats={"nsteps": np.int64(12), "us_per_sample": 0.75,
                                                     "qlast": 3, "tcur": np.float64(2.5)}, sim_wall_s=0.1)
    s = res.summary()
    assert s["stats"] == {"nsteps": 12, "us_per_sample": 0.75, "qlast": 3, "tcur": 2.5}
    assert [type(v) for v in s["stats"].values()] == [int, float, int, float]
    assert s["case"] == "c" and s["rms_rad"] == 0.5 and s["sim_wall_s"] == 0.1
    import json

    assert json.loads(res.to_json()) == s
    assert '"nsteps": 12,' in res.to_json()
    # a build time that was measured is kept; one that was not (NaN) is JSON null
    assert s["build_wall_s"] is None
    res.build_wall_s = 0.25
    assert res.summary()["build_wall_s"] == 0.25 and json.loads(res.to_json())["build_wall_s"] == 0.25


def test_known_parameter_lugre_observer_function():
    from frictionlab.observers.lugre_known import LuGreObserver, lugre_observer_function

    obs = LuGreObserver(friction=FR, k=7.0)
    f = lugre_observer_function(obs)
    for _ in range(20):
        zh, v, e = RNG.uniform(-1, 1) * FR.z_max, RNG.normal(0, 0.3), RNG.normal(0, 0.01)
        g = FR.Fc + (FR.Fs - FR.Fc) * math.exp(-(v / FR.vs) ** 2)
        zdot = v - FR.sigma0 * abs(v) * zh / g - 7.0 * e
        got = [float(a) for a in f(zh, v, e)]
        assert got == pytest.approx([zdot, FR.sigma0 * zh + FR.sigma1 * zdot + FR.sigma2 * v], rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("a, eps", [(1.0, 0.01), (1 / 3, 0.01), (0.5, 0.002)])
def test_linear_zone_gain_is_the_slope_of_fal_at_zero(a, eps):
    from frictionlab.observers.fal import fal, linear_zone_gain

    e = ca.SX.sym("e")
    slope = float(ca.Function("d", [e], [ca.jacobian(fal(e, a, eps), e)])(0.0))
    assert linear_zone_gain(a, eps) == pytest.approx(slope, rel=1e-14)
    assert linear_zone_gain(a, eps) == pytest.approx(fal_ref(0.5 * eps, a, eps) / (0.5 * eps), rel=1e-14)
