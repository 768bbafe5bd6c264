"""The practitioner's baselines (issue 20, item 3), each against a closed form or its reference.

Standalone: every loop here is built in the test from the kind's own rhs/step/estimates/law, so
the tests do not depend on the loops' wiring. CVODES runs at rtol 1e-10 / atol 1e-12 unless a
test says otherwise, far tighter than the assertions.
"""

import dataclasses
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

from frictionlab.compensators.base import SIGNAL_NAMES, ControllerKind, ObserverKind
from frictionlab.compensators.dob import DOB
from frictionlab.compensators.feedforward import PID, StribeckFeedforward
from frictionlab.compensators.ladrc import LADRC, LADRCController, rigid_loop_stability
from frictionlab.compensators.smo import SuperTwisting
from frictionlab.errors import ConfigError
from frictionlab.model.friction import LuGre, lugre, static_friction

KINDS = [DOB(), LADRC(), SuperTwisting(), StribeckFeedforward(), LADRCController(), PID()]
FLAGS = ("feedforward", "rejection")
M = 0.0025


def _sig(**given):
    return SimpleNamespace(**{k: given.get(k, ca.SX(0)) for k in SIGNAL_NAMES})


def _integrate(x, ode, x0, tgrid, t=None, rtol=1e-10, atol=1e-12):
    """States on ``tgrid`` (columns) of dx/dt = ode(t, x) from x0 at tgrid[0]."""
    dae = {"x": x, "ode": ode} if t is None else {"x": x, "t": t, "ode": ode}
    opts = {"reltol": rtol, "abstol": atol, "max_num_steps": 1_000_000}
    sim = ca.integrator("sim", "cvodes", dae, float(tgrid[0]), [float(s) for s in tgrid[1:]], opts)
    xf = np.array(sim(x0=x0)["xf"]).reshape(len(x0), -1)
    return np.column_stack([np.asarray(x0, dtype=float), xf])


def _jacobian_at_zero(kind, f_of_xhat):
    xh = ca.SX.sym("xh", kind.nx())
    J = ca.jacobian(f_of_xhat(xh), xh)
    return np.array(ca.evalf(ca.substitute(J, xh, ca.DM.zeros(kind.nx()))))


# ---- the declared interface --------------------------------------------------------------------

@pytest.mark.parametrize("kind", KINDS, ids=lambda k: type(k).__name__)
def test_each_kind_declares_names_units_bounds_and_vector_in_agreement(kind):
    fields = tuple(f.name for f in dataclasses.fields(kind))
    names = kind.param_names()
    assert names == fields
    assert kind.vector().shape == (len(names),)
    np.testing.assert_array_equal(kind.vector(), [float(getattr(kind, n)) for n in names])
    assert set(kind.UNITS) == set(names)
    # the tuning box: every parameter but the inertia and the structural flags (tuning/space.py)
    assert set(kind.BOUNDS) == set(names) - {"m", *FLAGS}
    for n, (lo, hi) in kind.BOUNDS.items():
        assert lo < hi and lo <= getattr(kind, n) <= hi, n
    assert kind.kind and kind.REFERENCE
    assert dataclasses.replace(kind) == kind and hash(kind) == hash(dataclasses.replace(kind))


@pytest.mark.parametrize("sym", [ca.SX, ca.MX], ids=["SX", "MX"])
@pytest.mark.parametrize("kind", [k for k in KINDS if isinstance(k, ObserverKind)], ids=lambda k: type(k).__name__)
def test_observer_methods_take_symbolic_or_numeric_parameters(kind, sym):
    """The same rhs/step/estimates for p as symbols (tuning, codegen) and as numbers (a run), in
    an SX or an MX loop, each output concatenating with the loop's own expressions."""
    xh, y, u = sym.sym("xh", kind.nx()), sym.sym("y"), sym.sym("u")
    sig = _sig(**{k: sym.sym(k) for k in SIGNAL_NAMES})
    assert set(kind.SIGNALS) <= set(SIGNAL_NAMES)
    ps = sym.sym("p", len(kind.param_names()))
    outs = []
    for p in (ps, ca.DM(kind.vector())):
        r = kind.rhs(xh, y, u, p, sig)
        s = kind.step(xh, y, u, p, 1e-4, sig)
        e = ca.vertcat(*kind.estimates(xh, y, p, sig))
        assert r.shape == (kind.nx(), 1) and s.shape == (kind.nx(), 1) and e.shape == (3, 1)
        outs.append(ca.vertcat(y, r, s, e))
    inputs = [xh, y, u, *(getattr(sig, k) for k in SIGNAL_NAMES)]
    f_sym = ca.Function("f", [*inputs, ps], [outs[0]])
    f_num = ca.Function("f", inputs, [outs[1]])
    vals = [np.linspace(0.1, 0.3, kind.nx()), 0.05, 0.2, 0.4, 0.3, -0.2, 1.5, 0.06]   # xh, y, u, SIGNAL_NAMES
    np.testing.assert_allclose(np.array(f_sym(*vals, kind.vector())), np.array(f_num(*vals)), rtol=1e-14)


@pytest.mark.parametrize("sym", [ca.SX, ca.MX], ids=["SX", "MX"])
@pytest.mark.parametrize("kind", [k for k in KINDS if isinstance(k, ControllerKind)], ids=lambda k: type(k).__name__)
def test_controller_methods_take_symbolic_or_numeric_parameters(kind, sym):
    ref, est, xc = sym.sym("ref", 3), sym.sym("est", 3), sym.sym("xc", kind.nx())
    ps = sym.sym("p", len(kind.param_names()))
    outs = []
    for p in (ps, ca.DM(kind.vector())):
        u, r, s = kind.law(ref, est, p, xc), kind.rhs(xc, ref, est, p), kind.step(xc, ref, est, p, 1e-4)
        assert u.shape == (1, 1) and r.shape == s.shape == (kind.nx(), 1)
        outs.append(ca.vertcat(ref[0], u, r, s))
    f_sym = ca.Function("f", [ref, est, xc, ps], [outs[0]])
    f_num = ca.Function("f", [ref, est, xc], [outs[1]])
    vals = [[0.3, 0.2, -1.0], [0.25, 0.1, 0.2], [0.01] * kind.nx()]
    np.testing.assert_allclose(np.array(f_sym(*vals, kind.vector())), np.array(f_num(*vals)), rtol=1e-14)


@pytest.mark.parametrize("make, field, value", [
    (DOB, "g", -1.0), (DOB, "gv", 0.0), (DOB, "m", -0.1),
    (LADRC, "wo", 0.0), (LADRC, "m", float("nan")),
    (SuperTwisting, "L", -5.0), (SuperTwisting, "eps", 0.0),
    (StribeckFeedforward, "vs", 0.0), (StribeckFeedforward, "sigma2", -0.1),
    (LADRCController, "wc", -3.0), (LADRCController, "feedforward", "yes"),
    (PID, "kp", 0.0), (PID, "ki", -1.0), (PID, "rejection", 1),
])
def test_bad_parameters_are_refused_naming_kind_field_and_value(make, field, value):
    with pytest.raises(ConfigError, match=rf"{make.__name__}\.{field} = {value!r} is invalid"):
        make(**{field: value})


def test_feedforward_refuses_coulomb_above_static():
    with pytest.raises(ConfigError, match=r"StribeckFeedforward\.Fc = 0\.5 is invalid: must be <= Fs = 0\.39"):
        StribeckFeedforward(Fc=0.5)


# ---- DOB ---------------------------------------------------------------------------------------

def _dob_run(dob, y_of_t, u0, tgrid):
    t, xh = ca.SX.sym("t"), ca.SX.sym("xh", 2)
    p = ca.DM(dob.vector())
    y = y_of_t(t)
    X = _integrate(xh, dob.rhs(xh, y, u0, p, _sig()), [0.0, 0.0], tgrid, t=t)
    est = ca.Function("est", [t, xh], [ca.vertcat(*dob.estimates(xh, y, p, _sig()))])
    return np.array(est.map(len(tgrid))(tgrid, X))


def test_dob_on_a_locked_axis_is_the_q_filter_of_the_holding_torque():
    """y ≡ 0 and u ≡ u0 (static friction holds the axis, F = u0): F̂(t) = u0·(1 − e^(−g t))."""
    dob, u0 = DOB(g=80.0, gv=400.0), 0.3
    tg = np.linspace(0, 0.1, 101)
    est = _dob_run(dob, lambda t: 0 * t, u0, tg)
    np.testing.assert_allclose(est[2], u0 * (1 - np.exp(-dob.g * tg)), rtol=0, atol=1e-9)
    assert np.abs(est[1]).max() < 1e-18


@pytest.mark.parametrize("g, gv", [(80.0, 400.0), (150.0, 150.0), (300.0, 60.0)])
def test_dob_on_an_accelerating_axis_matches_its_transfer_function(g, gv):
    """m·ẍ = u0 − F0 from rest: F̂ = g/(s+g)·u − m·g·g_v·s²/((s+g)(s+g_v))·y inverts to
    F̂(t) = u0(1 − e^(−gt)) − (u0 − F0)(1 − (g_v e^(−gt) − g e^(−g_v t))/(g_v − g)) → F0
    (g = g_v: 1 − (1 + g t) e^(−gt) in the last bracket)."""
    dob, u0, F0 = DOB(g=g, gv=gv, m=M), 0.5, 0.22
    tg = np.linspace(0, 0.4, 201)
    est = _dob_run(dob, lambda t: (u0 - F0) / M * t ** 2 / 2, u0, tg)
    if g == gv:     # the double root's limit
        lag2 = 1 - np.exp(-g * tg) - g * tg * np.exp(-g * tg)
    else:
        lag2 = 1 - (gv * np.exp(-g * tg) - g * np.exp(-gv * tg)) / (gv - g)
    expected = u0 * (1 - np.exp(-g * tg)) - (u0 - F0) * lag2
    # the pseudo-derivative: v̂ = g_v s/(s+g_v) y, i.e. (a/g_v)(g_v t − 1 + e^(−g_v t)), a = (u0−F0)/m
    a = (u0 - F0) / M
    np.testing.assert_allclose(est[1], a / gv * (gv * tg - 1 + np.exp(-gv * tg)), rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(est[2], expected, rtol=0, atol=1e-8)
    assert abs(est[2, -1] - F0) < 1e-6


def test_dob_euler_stability_boundary_is_the_closed_form():
    dob = DOB(g=120.0, gv=700.0)
    ts_max = 2 / 700.0
    assert dob.stability(0.0) is None and dob.stability(ts_max * (1 - 1e-6)) is None
    assert "max(g, gv)·Ts = 2 >= 2" in dob.stability(ts_max)
    for Ts in ts_max * np.array([0.5, 0.999, 1.001, 1.5]):
        assert (dob.stability(Ts) is None) == (ObserverKind.stability(dob, Ts) is None), Ts
    J = _jacobian_at_zero(dob, lambda xh: dob.rhs(xh, 0, 0, ca.DM(dob.vector()), _sig()))
    np.testing.assert_allclose(sorted(np.linalg.eigvals(J).real), [-700.0, -120.0], rtol=1e-14)


# ---- LADRC -------------------------------------------------------------------------------------

def test_ladrc_gains_and_error_dynamics_are_gaos_triple_pole():
    obs = LADRC(wo=230.0, m=M)
    assert obs.gains() == (690.0, 3 * 230.0 ** 2, 230.0 ** 3)
    J = _jacobian_at_zero(obs, lambda xh: obs.rhs(xh, 0, 0, ca.DM(obs.vector()), _sig()))
    # characteristic polynomial coefficients are well conditioned even for a triple root
    np.testing.assert_allclose(np.poly(J), np.poly([-230.0] * 3), rtol=1e-12)
    ctrl = LADRCController(wc=40.0, m=M)
    assert ctrl.gains() == (1600.0, 80.0)
    ref, est = ca.SX.sym("ref", 3), ca.SX.sym("est", 3)
    u = ctrl.law(ref, est, ca.DM(ctrl.vector()), ca.SX(0, 1))
    grad = np.array(ca.evalf(ca.jacobian(u, ca.vertcat(ref, est)))).ravel()
    # u = m·(ẍ_r + ω_c²(x_r − x̂) + 2ω_c(ẋ_r − v̂)) + F̂
    np.testing.assert_allclose(grad, [M * 1600, M * 80, M, -M * 1600, -M * 80, 1.0], rtol=1e-14)


def test_ladrc_closed_loop_poles_separate_into_observer_and_controller_bandwidths():
    """Rigid body m·ẍ = u with the LADRC observer and controller: the loop's characteristic
    polynomial is (s + ω_c)²·(s + ω_o)³ (the separation principle of Gao 2003)."""
    obs, ctrl = LADRC(wo=120.0, m=M), LADRCController(wc=25.0, m=M)
    x = ca.SX.sym("x", 5)          # (position, velocity, x̂, v̂, δ̂)
    p_o, p_c = ca.DM(obs.vector()), ca.DM(ctrl.vector())
    xh = x[2:5]
    u = ctrl.law(ca.DM.zeros(3), ca.vertcat(*obs.estimates(xh, x[0], p_o, _sig())), p_c, ca.SX(0, 1))
    f = ca.vertcat(x[1], u / M, obs.rhs(xh, x[0], u, p_o, _sig()))
    J = np.array(ca.evalf(ca.jacobian(f, x)))
    np.testing.assert_allclose(np.poly(J), np.poly([-25.0] * 2 + [-120.0] * 3), rtol=1e-10)


def test_ladrc_rejects_a_constant_friction_torque():
    """m·ẍ = u − F0: F̂ → F0 and the position error → 0 (the ESO's integral channel)."""
    obs, ctrl, F0, xr = LADRC(wo=100.0, m=M), LADRCController(wc=20.0, m=M), 0.3, 0.5
    x = ca.SX.sym("x", 5)
    p_o, p_c = ca.DM(obs.vector()), ca.DM(ctrl.vector())
    est = ca.vertcat(*obs.estimates(x[2:5], x[0], p_o, _sig()))
    u = ctrl.law(ca.DM([xr, 0, 0]), est, p_c, ca.SX(0, 1))
    f = ca.vertcat(x[1], (u - F0) / M, obs.rhs(x[2:5], x[0], u, p_o, _sig()))
    X = _integrate(x, f, [0.0] * 5, np.linspace(0, 2.0, 3))
    final = np.array(ca.Function("e", [x], [est])(X[:, -1])).ravel()
    assert abs(X[0, -1] - xr) < 1e-9 and abs(final[2] - F0) < 1e-9


@pytest.mark.parametrize("factor, stable", [(0.99, True), (1.01, False)])
def test_ladrc_euler_step_stability_boundary_at_two_over_wo(factor, stable):
    """|1 − ω_o·Ts| < 1: iterating the Euler step of the error dynamics decays or grows."""
    obs = LADRC(wo=300.0, m=M)
    Ts = factor * 2 / obs.wo
    assert (obs.stability(Ts) is None) is stable
    assert (ObserverKind.stability(obs, Ts) is None) is stable
    xh = ca.SX.sym("xh", 3)
    step = ca.Function("step", [xh], [obs.step(xh, 0, 0, ca.DM(obs.vector()), Ts, _sig())])
    x = ca.DM([1e-3, 0.1, 10.0])
    x = step.mapaccum(3000)(x)[:, -1]
    grown = float(ca.norm_inf(x)) / 10.0
    assert (grown < 1e-6) if stable else (grown > 1e6)


# ---- super-twisting ----------------------------------------------------------------------------

def _smo_error_run(smo, delta, e0, ev0, tgrid):
    """The observer on m·ẍ = u − F with u ≡ 0 and a constant F = −m·δ: errors and F̂ on tgrid."""
    x = ca.SX.sym("x", 4)           # (position, velocity, x̂, v̂)
    p = ca.DM(smo.vector())
    f = ca.vertcat(x[1], delta, smo.rhs(x[2:4], x[0], 0, p, _sig()))
    X = _integrate(x, f, [e0, ev0, 0.0, 0.0], tgrid, rtol=1e-9, atol=1e-14)
    fhat = ca.Function("F", [x], [smo.estimates(x[2:4], x[0], p, _sig())[2]]).map(len(tgrid))(X)
    return X[0] - X[2], X[1] - X[3], np.array(fhat).ravel()


def test_smo_uses_levants_gains():
    np.testing.assert_allclose(SuperTwisting(L=400.0).gains(), (30.0, 440.0), rtol=1e-15)


def test_smo_converges_within_the_lyapunov_time_bound():
    """Unperturbed (δ = 0): Moreno & Osorio's quadratic form V = ζᵀPζ, ζ = (|e|^½ sgn e, e_v),
    AᵀP + PA = −Q with A = [[−k1/2, ½], [−k2, 0]], gives dV/dt <= −λmin(Q)·V^½/λmax(P)^½, so
    e = e_v = 0 by T = 2·V(0)^½·λmax(P)^½/λmin(Q)."""
    smo = SuperTwisting(L=200.0, eps=1e-12, m=M)
    k1, k2 = smo.gains()
    A = np.array([[-k1 / 2, 0.5], [-k2, 0.0]])
    P = scipy.linalg.solve_continuous_lyapunov(A.T, -np.eye(2))
    e0, ev0 = 0.02, -3.0
    zeta0 = np.array([np.sqrt(e0), ev0])
    gamma = 1 / np.sqrt(np.linalg.eigvalsh(P).max())
    T = 2 * np.sqrt(zeta0 @ P @ zeta0) / gamma
    # the bound is conservative (T ~ 13 s here, the errors vanish in ~0.05 s), so check the
    # integrated inequality V(t)^½ <= V(0)^½ − γt/2 along the way as well as the end point
    tg = np.linspace(0.0, T, 4001)
    e, ev, _ = _smo_error_run(smo, 0.0, e0, ev0, tg)
    zeta = np.vstack([np.sqrt(np.abs(e)) * np.sign(e), ev])
    root_V = np.sqrt(np.einsum("it,ij,jt->t", zeta, P, zeta))
    assert np.all(root_V <= np.maximum(root_V[0] - gamma * tg / 2, 0) + 1e-6)
    assert abs(e[-1]) < 1e-11 and abs(ev[-1]) < 1e-5


def test_smo_finite_time_exact_disturbance_estimate_within_the_bound():
    """A constant δ = −F0/m with |δ| <= L: the errors reach their rest point (e, e_v) =
    (ε, √ε·k1)·δ/k2 (zero as ε → 0) in finite time: the time to fall from 1e-2 to 1e-6 of the
    initial error is a small fraction of the time to reach 1e-2, where an exponential observer
    needs as long again for every factor 100. Then F̂ = F0 (to the integrator's resolution of
    F̂ = m·k2·e/ε, atol·m·k2/ε ~ 5e-4 N·m at ε = 1e-12)."""
    F0 = 0.39
    smo = SuperTwisting(L=1.05 * F0 / M, eps=1e-12, m=M)
    k1, k2 = smo.gains()
    delta = -F0 / M
    tg = np.linspace(0, 0.2, 20_001)
    e, ev, fhat = _smo_error_run(smo, delta, 0.0, 2.0, tg)
    e_rest, ev_rest = smo.eps * delta / k2, np.sqrt(smo.eps) * k1 * delta / k2
    size = np.maximum(np.abs(ev - ev_rest) / 2.0, np.sqrt(np.abs(e - e_rest) / 1e-2))
    t_fall = [tg[np.argmax(size < level)] for level in (1e-2, 1e-6)]
    assert np.all(size[tg > t_fall[1]] < 1e-6)
    assert 0 < t_fall[0] < 0.1 and t_fall[1] - t_fall[0] < 0.2 * t_fall[0]
    # the equivalent output injection is the friction torque
    assert abs(fhat[-1] - F0) < 2e-3


def test_smo_boundary_layer_makes_the_estimate_continuous_and_exact():
    """With ε > 0 the errors settle at (e, e_v) = (ε, √ε·k1)·δ/k2 and F̂ = F0 exactly; in the
    sampled (Euler) observer the default ε gives a still estimate where ε → 0 chatters by about
    k2·m."""
    F0 = 0.3
    smo = SuperTwisting(L=200.0, m=M)
    k1, k2 = smo.gains()
    delta = -F0 / M
    e, ev, fhat = _smo_error_run(smo, delta, 0.0, 1.0, np.array([0.0, 1.0]))
    np.testing.assert_allclose([e[-1], ev[-1]], np.array([smo.eps, np.sqrt(smo.eps) * k1]) * delta / k2, rtol=1e-6)
    assert abs(fhat[-1] - F0) < 1e-9

    Ts, n = 1e-4, 5000
    spreads = {}
    for eps in (smo.eps, 1e-12):
        obs = SuperTwisting(L=200.0, eps=eps, m=M)
        x = ca.SX.sym("x", 4)
        p = ca.DM(obs.vector())
        plant = ca.vertcat(x[0] + Ts * x[1] - Ts ** 2 / 2 * F0 / M, x[1] - Ts * F0 / M)
        nxt = ca.vertcat(plant, obs.step(x[2:4], x[0], 0, p, Ts, _sig()))
        fh = obs.estimates(x[2:4], x[0], p, _sig())[2]
        F = ca.Function("k", [x], [nxt, fh]).mapaccum(n)
        _, fhs = F(ca.DM([0, 1.0, 0, 0]))
        tail = np.array(fhs).ravel()[n // 2:]
        spreads[eps] = (np.ptp(tail), np.mean(tail))
    assert obs.stability(Ts) is not None and smo.stability(Ts) is None
    # still to round-off: F̂ = m·k2·(y − x̂)/ε carries y's rounding (|y| ~ 15 rad) times m·k2/ε
    assert spreads[smo.eps][0] < 1e-6 and abs(spreads[smo.eps][1] - F0) < 1e-6
    assert spreads[1e-12][0] > 0.5 * k2 * M


@pytest.mark.parametrize("Ts", [1e-5, 2e-4, 4.3e-4, 4.6e-4, 9e-4, 1e-3, 3e-3])
def test_smo_boundary_layer_euler_stability_is_jury_exact(Ts):
    smo = SuperTwisting(L=200.0, eps=1e-4)
    assert (smo.stability(Ts) is None) == (ObserverKind.stability(smo, Ts) is None)
    assert smo.stability(0.0) is None


# ---- Stribeck feedforward and PID --------------------------------------------------------------

def test_feedforward_is_the_lugre_steady_state_at_the_reference_velocity():
    fr = LuGre(sigma2=0.004)
    ff = StribeckFeedforward.from_friction(fr)
    vr = ca.SX.sym("vr")
    fhat = ca.Function("ff", [vr], [ff.estimates(ca.SX(0, 1), 0.1, ca.DM(ff.vector()), _sig(vr=vr, v=0.7))[2]])
    grid = np.array([-2.0, -0.3, -0.05, 0.0, 0.02, 0.1, 0.5, 3.0])
    np.testing.assert_allclose(np.array(fhat(grid.reshape(1, -1))).ravel(), static_friction(fr, grid), rtol=1e-15)
    # and the LuGre bristle ODE driven at each constant velocity settles there
    z = ca.SX.sym("z")
    for v in grid[grid != 0]:
        zdot, force = lugre(fr, z, v)
        Z = _integrate(z, zdot, [0.0], np.array([0.0, 5.0 / abs(v)]))
        F_ss = float(ca.Function("F", [z], [force])(Z[0, -1]))
        assert abs(F_ss - float(fhat(v))) < 1e-9
    xh, vh, _ = ff.estimates(ca.SX(0, 1), 0.1, ca.DM(ff.vector()), _sig(vr=0.3, v=0.7))
    assert (float(xh), float(vh)) == (0.1, 0.7) and ff.stability(1e-3) is None and ff.nx() == 0


def _pid_hold(pid, D, xr=0.2, t_end=5.0):
    """Rigid body m·ẍ = u − D at a constant reference, exact states, F̂ = 0: final error."""
    x = ca.SX.sym("x", 2 + pid.nx())
    p, ref = ca.DM(pid.vector()), ca.DM([xr, 0, 0])
    est = ca.vertcat(x[0], x[1], 0)
    u = pid.law(ref, est, p, x[2:])
    X = _integrate(x, ca.vertcat(x[1], (u - D) / M, pid.rhs(x[2:], ref, est, p)), [0.0] * (2 + pid.nx()),
                   np.array([0.0, t_end]))
    return xr - X[0, -1]


def test_pid_integral_removes_a_constant_disturbance_and_pd_keeps_d_over_kp():
    """Final value theorem: E(s) = D·s/(m s³ + kd s² + kp s + ki)·(1/s) → 0 with ki > 0,
    and → D/kp with ki = 0."""
    D = 0.25
    assert abs(_pid_hold(PID(kp=2.0, ki=8.0, kd=0.02, m=M), D, t_end=12.0)) < 1e-9
    np.testing.assert_allclose(_pid_hold(PID(kp=2.0, ki=0.0, kd=0.02, m=M), D), D / 2.0, rtol=1e-8)


def test_pid_with_the_stribeck_feedforward_tracks_a_ramp_on_the_lugre_plant():
    """A constant-velocity reference x_r = v0·t: the LuGre friction settles at its static map,
    which the feedforward supplies, so even a PD (ki = 0) ends with zero error; without it the
    PD's steady-state error is F_ss(v0)/kp (at a v0 well above vs: slower, the uncompensated PD
    stick-slips on the Stribeck dip and has no steady state)."""
    fr, v0 = LuGre(), 2.0
    ff = StribeckFeedforward.from_friction(fr)
    errors = {}
    for rejection in (True, False):
        pid = PID(kp=2.0, ki=0.0, kd=0.05, m=M, rejection=rejection)
        t, x = ca.SX.sym("t"), ca.SX.sym("x", 3)       # (position, velocity, z)
        ref = ca.vertcat(v0 * t, v0, 0)
        fhat = ff.estimates(ca.SX(0, 1), x[0], ca.DM(ff.vector()), _sig(v=x[1], vr=ref[1]))[2]
        u = pid.law(ref, ca.vertcat(x[0], x[1], fhat), ca.DM(pid.vector()), ca.DM([0.0]))
        zdot, force = lugre(fr, x[2], x[1])
        X = _integrate(x, ca.vertcat(x[1], (u - force) / M, zdot), [0.0, v0, 0.0], np.array([0.0, 3.0]), t=t)
        errors[rejection] = v0 * 3.0 - X[0, -1]
    assert abs(errors[True]) < 1e-6 * abs(errors[False])
    np.testing.assert_allclose(errors[False], static_friction(fr, v0) / 2.0, rtol=1e-6)


def test_nominal_loop_stability_is_routh_hurwitz_and_its_sampled_limit():
    m, kp, kd = M, 2.0, 0.02
    ki_max = kp * kd / m
    for ki, stable in ((0.99 * ki_max, True), (1.01 * ki_max, False), (0.0, True)):
        poles = np.roots([m, kd, kp, ki]) if ki else np.roots([m, kd, kp])
        assert bool(poles.real.max() < 0) is stable
        assert (PID(kp=kp, ki=ki, kd=kd, m=m).stability(0.0) is None) is stable
        assert (PID(kp=kp, ki=ki, kd=kd, m=m).stability(1e-5) is None) is stable
    assert LADRCController(wc=50.0).stability(0.0) is None
    # sampled: the rigid body's ZOH loop with u = −m(ω_c² x + 2ω_c v) is lost near ω_c·Ts ~ 1
    assert LADRCController(wc=50.0, m=m).stability(1e-3) is None
    assert "spectral radius" in LADRCController(wc=50.0, m=m).stability(0.05)
    # the ZOH matrix's eigenvalues tend to e^(s_i·Ts) of the continuous poles
    Ts = 1e-6
    msg = rigid_loop_stability(kp, 0.5 * ki_max, kd, m, Ts)
    assert msg is None
    ki = 0.5 * ki_max
    b = np.array([Ts ** 2 / (2 * m), Ts / m, 0.0])
    A = np.array([[1.0, Ts, 0.0], [0.0, 1.0, 0.0], [Ts, 0.0, 1.0]]) - np.outer(b, [kp, kd, ki])
    s_from_z = np.sort_complex(np.log(np.linalg.eigvals(A).astype(complex)) / Ts)
    np.testing.assert_allclose(s_from_z, np.sort_complex(np.roots([m, kd, kp, ki])), rtol=1e-4)


def test_controllers_are_controller_kinds_and_observers_observer_kinds():
    assert all(isinstance(k, ControllerKind) for k in (PID(), LADRCController()))
    assert all(isinstance(k, ObserverKind) for k in (DOB(), LADRC(), SuperTwisting(), StribeckFeedforward()))
    assert [k.kind for k in KINDS] == ["dob", "ladrc", "smo", "feedforward", "ladrc", "pid"]
