"""The closed loop as composed by frictionlab (controller + observer + plant + scenario), checked
against references that do not come from the code under test: exact tracking where the error
dynamics have the solution e ≡ 0, the matrix exponential of the linear error dynamics under a
constant disturbance, a hand-written right-hand side for a scenario with non-default inertia and
friction, and closed-form integrals for the RMS of eq. (8), the RMS torque and the effort.

The "frictionless" plant is a LuGre model whose friction cannot exceed 1e-12 N·m: σ1 = σ2 = 0 and
|F| = σ0·|z| <= Fs = 1e-12 for a bristle state that starts inside its bound (test_friction.py
checks that bound). σ0 = 1e-6 keeps the bristle relaxation rate σ0²|v|/Fs of order |v|, so the
plant is not stiff.
"""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from frictionlab import scenario
from frictionlab.controllers import NPD, PD
from frictionlab.integrate import Horizon, Tolerances
from frictionlab.loop import Case, closed_loop_model, simulate
from frictionlab.model import Expression, LuGre, PaperReference, Plant, Sine
from frictionlab.model.actuator import RATE_TRACKING, Actuator
from frictionlab.observers import ESO

NO_FRICTION = LuGre(sigma0=1e-6, sigma1=0.0, sigma2=0.0, Fc=1e-12, Fs=1e-12, vs=1.0)
M = 0.004                      # a non-default inertia [kg·m²] (the paper's is 0.0025)
TIGHT = Tolerances(rtol=1e-10, atol=1e-12)


def paper_accel(t):
    """ẍ_r of eq. (10) from the hand-derived closed form of test_reference.py (not by AD)."""
    from test_reference import paper_closed_form

    return paper_closed_form(PaperReference(), t)[2]


# ---------------------------------------------------------------------------------------------
# Exact tracking: frictionless plant, true states, feedforward with the plant's m. The error
# obeys m·ë + kd·ė + kp·fal(e) = F ≈ 0 from e(0) = ė(0) = 0 (eq. 10 starts at rest), whose
# solution is e ≡ 0: the only error left is the integrator's.
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [PD, NPD], ids=["pd", "npd"])
def test_feedforward_on_true_states_tracks_exactly(make):
    plant = Plant(m=M, friction=NO_FRICTION)
    res = simulate(plant, PaperReference(), Case("exact", make(m=M, feedforward=True)),
                   horizon=Horizon(5.0, 1e-3), tol=TIGHT)
    # Measured RMS 1.9e-11 (PD) and 1.2e-11 rad (NPD) at rtol 1e-10 on a reference of ~1 rad;
    # 1e-9 leaves a 50x margin. Without the feedforward, or with its sign or its m wrong, the
    # RMS is 1e-5 to 3e-4 rad.
    assert res.metrics["rms_rad"] < 1e-9
    assert res.metrics["max_abs_error_rad"] < 1e-9
    # and the torque is the feedforward alone, m·ẍ_r (ẍ_r by hand, not by AD): the PD terms
    # contribute kp·|e| + kd·|ė| ~ 1e-9 N·m at most against a peak of ~2.9e-3 N·m.
    np.testing.assert_allclose(res.u, M * paper_accel(res.t), rtol=0, atol=1e-8)


def test_feedforward_uses_its_own_inertia():
    # The controller's m, not the plant's, scales m·ẍ_r: with m 10 % off the loop no longer tracks
    # exactly, and the error is what the linear error dynamics m_p·ë + kd·ė + kp·e = Δm·ẍ_r give
    # (at least 1e-6 rad RMS, measured 4.7e-6).
    plant = Plant(m=M, friction=NO_FRICTION)
    res = simulate(plant, PaperReference(), Case("off", PD(m=1.1 * M, feedforward=True)),
                   horizon=Horizon(5.0, 1e-3), tol=TIGHT)
    assert res.metrics["rms_rad"] > 1e-6


# ---------------------------------------------------------------------------------------------
# Constant disturbance with rejection. With Fc = Fs, σ1 = σ2 = 0 and the bristle state at its
# sliding value z = Fc/σ0, ż = v − |v| = 0 while v > 0: the friction is exactly the constant Fc.
# A ramp reference x_r = V·t with the plant sliding at V from the start, the observer knowing
# position and velocity but not the disturbance (δ̂(0) = 0, δ = −Fc/m), gives a linear error
# system E = (e, ė, x̂ − x, v̂ − v, δ̂ − δ) (fal in its linear zone for the NPD, gain kp·ε^(a−1)):
#
#   ë = −(kp·(e − e_x) + kd·(ė − e_v))/m + e_δ,  ė_x = e_v − l1·e_x,  ė_v = e_δ − l2·e_x,  ė_δ = −l3·e_x
#
# whose solution expm(A t)·E(0) the simulated loop must follow.
# ---------------------------------------------------------------------------------------------
V, FC, SIGMA0 = 5.0, 0.05, 1.0


def error_matrix(ctrl: PD, eso: ESO) -> np.ndarray:
    kp, kd, m = ctrl.kp * ctrl.eps ** (ctrl.a - 1), ctrl.kd, ctrl.m     # fal's slope inside |e| < ε
    return np.array([[0, 1, 0, 0, 0],
                     [-kp / m, -kd / m, kp / m, kd / m, 1],
                     [0, 0, -eso.l1, 1, 0],
                     [0, 0, -eso.l2, 0, 1],
                     [0, 0, -eso.l3, 0, 0]], dtype=float)


@pytest.mark.parametrize("make", [PD, NPD], ids=["pd", "npd"])
def test_constant_disturbance_rejection_follows_linear_error_dynamics(make):
    plant = Plant(m=M, friction=LuGre(sigma0=SIGMA0, sigma1=0.0, sigma2=0.0, Fc=FC, Fs=FC, vs=0.1))
    ctrl, eso = make(m=M, feedforward=True, rejection=True), ESO(m=M)
    res = simulate(plant, Expression(f"{V}*t"), Case("dist", ctrl, eso), horizon=Horizon(3.0, 1e-2), tol=TIGHT,
                   x0=[0.0, V, FC / SIGMA0, 0.0, V, 0.0])
    # preconditions of the linear model: sliding throughout, NPD inside fal's linear zone
    assert np.min(res.v) > 0 and np.max(np.abs(res.F - FC)) < 1e-12
    if ctrl.a < 1:
        assert np.max(np.abs(res.xr - res.xhat)) < ctrl.eps
    A = error_matrix(ctrl, eso)
    E0 = np.array([0.0, 0.0, 0.0, 0.0, FC / M])
    exact = np.column_stack([expm(A * t) @ E0 for t in res.t])
    got = np.vstack([res.e, res.vr - res.v, res.xhat - res.x, res.vhat - res.v, -res.Fhat / M + FC / M])
    # Measured: every component within 1.1e-6 of its peak (rtol 1e-10 over 3 s of lightly damped
    # modes); 1e-5 of the peak. A factor 2 in any gain, a sign error in the rejection or the
    # observer's m wrong moves the trajectory by O(1) of its peak.
    peak = np.max(np.abs(exact), axis=1)
    err = np.max(np.abs(got - exact), axis=1)
    assert np.all(err < 1e-5 * peak), (err / peak)
    # The rate, stated on its own: in the eigenvector basis of A each modal coordinate of the
    # simulated error is η_i(0)·exp(λ_i t), so log|η_i| falls with slope Re λ_i (slowest: the
    # observer's pair at −1.49 ± 22.2j for the default gains, then the real pole at −2.02).
    lam, vecs = np.linalg.eig(A)
    eta = np.linalg.solve(vecs, got)
    for i in np.flatnonzero(np.abs(np.linalg.solve(vecs, E0)) > 0):
        slope = np.polyfit(res.t, np.log(np.abs(eta[i])), 1)[0]
        # measured within 1.5e-3 relative of Re λ_i (the NPD's fast, weakly excited tracking pair
        # at −1.875 ± 104j; the others within 1e-5); 5e-3. A factor 2 in kd, m or a gain moves
        # some Re λ_i by tens of per cent.
        assert slope == pytest.approx(lam[i].real, rel=5e-3), (lam[i], slope)
    assert abs(got[4][-1]) < 0.05 * FC / M                     # and it has converged


# ---------------------------------------------------------------------------------------------
# A scenario with non-default inertia and friction: every m in the loop is the plant's unless a
# table sets its own, checked on the built right-hand side against a hand-written one.
# ---------------------------------------------------------------------------------------------
SCENARIO_M = """
name = "heavy"
[plant]
m = 0.004
[friction]
sigma0 = 300.0
sigma1 = 0.8
sigma2 = 0.01
Fc = 0.2
Fs = 0.35
vs = 0.05
[reference]
kind = "sine"
amplitude = 0.5
frequency = 0.3
[observers.lin]
l1 = 6.0
l2 = 400.0
l3 = 900.0
[observers.nl]
a = 0.5
eps = 0.02
[observers.own]
m = 0.003
[controllers.pd]
kp = 3.0
kd = 0.02
[controllers.npd]
kp = 2.5
kd = 0.01
a = 0.4
eps = 0.005
[[cases]]
name = "pd_lin_rej"
controller = "pd"
observer = "lin"
rejection = true
[[cases]]
name = "npd_nl_rej"
controller = "npd"
observer = "nl"
rejection = true
[[cases]]
name = "pd_true"
controller = "pd"
[[cases]]
name = "pd_own_rej"
controller = "pd"
observer = "own"
rejection = true
"""


def fal_ref(e, a, eps):
    return np.where(np.abs(e) > eps, np.abs(e) ** a * np.sign(e), e / eps ** (1 - a))


def hand_loop(t, X, *, m, fr, obs, ctl, A=0.5, f=0.3, u_max=math.inf, rate_max=math.inf):
    """(Ẋ, u, F, F̂) of the closed loop written out from eqs. (1)-(9) with the scenario's numbers;
    u is the torque applied to plant and observer: clipped to ±u_max, and with a finite rate_max
    the last state u_a, driven by du_a/dt = r·tanh(ω_a·(sat(u_c) − u_a)/r) (model/actuator.py)."""
    w = 2 * np.pi * f
    xr, vr, ar = A * np.sin(w * t), A * w * np.cos(w * t), -A * w**2 * np.sin(w * t)
    x, v, z = X[:3]
    zdot, F = lugre_ref_np(LuGre(**fr), z, v)
    if obs is None:
        xh, vh, dh = x, v, 0.0
    else:
        xh, vh, dh = X[3:6]
    # rejection adds the observer's friction estimate F̂ = −m_o·δ̂ (its own inertia, issue 20's
    # interface: est = (x̂, v̂, F̂)); with m_o = m_c it is the paper's −m·δ̂
    u_c = (ctl["m"] * ar + ctl["kp"] * fal_ref(xr - xh, ctl["a"], ctl["eps"]) + ctl["kd"] * (vr - vh)
           - ctl["rej"] * (ctl["m"] if obs is None else obs["m"]) * dh)
    u_c = min(max(u_c, -u_max), u_max)
    u = X[-1] if math.isfinite(rate_max) else u_c
    xdot = [v, (u - F) / m, zdot]
    if obs is not None:
        ge = fal_ref(xh - x, obs["a"], obs["eps"])
        xdot += [vh - obs["l1"] * ge, u / obs["m"] + dh - obs["l2"] * ge, -obs["l3"] * ge]
    if math.isfinite(rate_max):
        xdot += [rate_max * math.tanh(RATE_TRACKING * (u_c - u) / rate_max)]
    return np.array(xdot), u, F, (0.0 if obs is None else -obs["m"] * dh)


def built_loop(plant, ref, case, actuator=None) -> ca.Function:
    """The loop frictionlab builds, as a function (t, X) -> (Ẋ, outputs)."""
    args = (plant, ref, case) if actuator is None else (plant, ref, case, actuator)
    t, X, xdot, _quad, outputs = closed_loop_model(*args)[:5]
    return ca.Function("built", [t, X], [xdot, outputs])


HAND = {
    "pd_lin_rej": ({"l1": 6.0, "l2": 400.0, "l3": 900.0, "a": 1.0, "eps": 0.01, "m": 0.004},
                   {"kp": 3.0, "kd": 0.02, "a": 1.0, "eps": 0.01, "m": 0.004, "rej": 1.0}),
    "npd_nl_rej": ({"l1": 5.0, "l2": 500.0, "l3": 1000.0, "a": 0.5, "eps": 0.02, "m": 0.004},
                   {"kp": 2.5, "kd": 0.01, "a": 0.4, "eps": 0.005, "m": 0.004, "rej": 1.0}),
    "pd_true": (None, {"kp": 3.0, "kd": 0.02, "a": 1.0, "eps": 0.01, "m": 0.004, "rej": 0.0}),
    "pd_own_rej": ({"l1": 5.0, "l2": 500.0, "l3": 1000.0, "a": 1.0, "eps": 0.01, "m": 0.003},
                   {"kp": 3.0, "kd": 0.02, "a": 1.0, "eps": 0.01, "m": 0.004, "rej": 1.0}),
}
FRICTION = {"sigma0": 300.0, "sigma1": 0.8, "sigma2": 0.01, "Fc": 0.2, "Fs": 0.35, "vs": 0.05}


@pytest.mark.parametrize("name", list(HAND))
def test_scenario_inertia_reaches_every_term_of_the_built_loop(name):
    sc = scenario.parse(SCENARIO_M)
    case = sc.case(name)
    obs, ctl = HAND[name]
    f = built_loop(sc.plant, sc.reference, case)
    rng = np.random.default_rng(1)
    nx = 3 if obs is None else 6
    for _ in range(20):
        t = rng.uniform(0, 5)
        # states of the sizes the loop visits: |x| ~ 0.5 rad, |v| ~ 1 rad/s, z inside Fs/σ0,
        # δ̂ ~ Fs/m; errors inside and outside the linear zones of both fal
        X = np.array([rng.normal(0, 0.5), rng.normal(0, 1.0), rng.uniform(-1, 1) * 0.35 / 300,
                      0, rng.normal(0, 1.0), rng.normal(0, 80.0)])[:nx]
        if nx == 6:
            X[3] = X[0] + rng.choice([1e-3, -4e-3, 0.05, -0.2])
        xdot, out = (np.asarray(a).ravel() for a in f(t, X))
        want, u, F, Fh = hand_loop(t, X, m=0.004, fr=FRICTION, obs=obs, ctl=ctl)
        # the same elementary operations in another order: agreement to round-off (1e-12 of
        # each term's size, ~1e5 for dv̂/dt with δ̂ ~ 80 and l2·e ~ 1e2)
        np.testing.assert_allclose(xdot, want, rtol=1e-11, atol=1e-11 * (1 + np.abs(want).max()))
        xr_, vr_, u_, F_, xh_, vh_, Fh_ = out
        assert u_ == pytest.approx(u, rel=1e-12, abs=1e-14)
        assert F_ == pytest.approx(F, rel=1e-12, abs=1e-14)
        assert Fh_ == pytest.approx(Fh, rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("name", ["pd_lin_rej", "npd_nl_rej", "pd_true"])
@pytest.mark.parametrize("u_max, rate_max", [(0.05, math.inf), (0.05, 3.0), (math.inf, 3.0)])
def test_built_loop_applies_the_actuator_limits(name, u_max, rate_max):
    # The same hand-written loop with the torque clipped and, with a rate limit, applied through
    # the slew state; the limits bind at most of these states (|u_c| ~ 0.1-1 N·m > 0.05).
    sc = scenario.parse(SCENARIO_M)
    obs, ctl = HAND[name]
    f = built_loop(sc.plant, sc.reference, sc.case(name), Actuator(u_max=u_max, rate_max=rate_max))
    rng = np.random.default_rng(2)
    nx = (3 if obs is None else 6) + math.isfinite(rate_max)
    clipped = 0
    for _ in range(20):
        X = np.array([rng.normal(0, 0.5), rng.normal(0, 1.0), rng.uniform(-1, 1) * 0.35 / 300])
        if obs is not None:
            X = np.r_[X, X[0] + rng.choice([1e-3, -0.05, 0.2]), rng.normal(0, 1.0), rng.normal(0, 80.0)]
        if math.isfinite(rate_max):
            X = np.r_[X, rng.uniform(-0.2, 0.2)]
        t = rng.uniform(0, 5)
        xdot, out = (np.asarray(a).ravel() for a in f(t, X))
        want, u, F, Fh = hand_loop(t, X, m=0.004, fr=FRICTION, obs=obs, ctl=ctl, u_max=u_max, rate_max=rate_max)
        assert xdot.size == nx
        np.testing.assert_allclose(xdot, want, rtol=1e-11, atol=1e-11 * (1 + np.abs(want).max()))
        assert out[2] == pytest.approx(u, rel=1e-12, abs=1e-14)
        clipped += abs(u) == u_max
    assert math.isinf(u_max) or math.isfinite(rate_max) or clipped >= 10


def test_scenario_masses_default_to_the_plant_and_an_own_value_is_kept():
    sc = scenario.parse(SCENARIO_M)
    assert sc.plant.m == 0.004 and sc.plant.friction == LuGre(**FRICTION)
    for name in ("pd_lin_rej", "npd_nl_rej", "pd_true"):
        c = sc.case(name)
        assert c.controller.m == 0.004 and (c.observer is None or c.observer.m == 0.004), name
    assert sc.case("pd_own_rej").observer.m == 0.003
    assert sc.case("pd_lin_rej").controller.rejection and not sc.case("pd_true").controller.rejection
    assert sc.case("npd_nl_rej").controller.a == 0.4 and sc.case("npd_nl_rej").observer.a == 0.5


# ---------------------------------------------------------------------------------------------
# Metrics with closed forms. Frictionless plant, true states, feedforward, kd = 0: the error is
# the undamped oscillation e = e0·cos(ω t), ω = √(kp/m), started by e(0) = e0, ė(0) = 0 on a sine
# reference x_r = R·sin(Ω t); the torque is u = m·ẍ_r + kp·e. Then over [0, T]
#   ∫e² = e0²·(T/2 + sin(2ωT)/(4ω)),
#   ∫u² = m²R²Ω⁴·(T/2 − sin(2ΩT)/(4Ω)) + kp²e0²·(T/2 + sin(2ωT)/(4ω)) − 2·m·R·Ω²·kp·e0·∫sin(Ωt)cos(ωt),
# and eq. (8)'s RMS is √(∫e²/T).
# ---------------------------------------------------------------------------------------------
R, FREQ, E0, KP = 0.3, 0.7, 0.02, 2.0


def closed_form_integrals(T: float, m: float):
    w, W = math.sqrt(KP / m), 2 * math.pi * FREQ
    ise = E0**2 * (T / 2 + math.sin(2 * w * T) / (4 * w))
    cross = 0.5 * ((1 - math.cos((W + w) * T)) / (W + w) + (1 - math.cos((W - w) * T)) / (W - w))
    effort = (m**2 * R**2 * W**4 * (T / 2 - math.sin(2 * W * T) / (4 * W)) + KP**2 * ise
              - 2 * m * R * W**2 * KP * E0 * cross)
    return ise, effort


@pytest.mark.parametrize("T, dt", [(1.0, 1e-3), (2.37, 1e-2)])
def test_rms_torque_and_effort_against_closed_forms(T, dt):
    plant = Plant(m=M, friction=NO_FRICTION)
    case = Case("osc", PD(kp=KP, kd=0.0, m=M, feedforward=True))
    ref = Sine(amplitude=R, frequency=FREQ)
    res = simulate(plant, ref, case, horizon=Horizon(T, dt), tol=Tolerances(rtol=1e-12, atol=1e-14),
                   x0=[-E0, R * 2 * math.pi * FREQ, 0.0])
    ise, effort = closed_form_integrals(T, M)
    # The integrator's error on an undamped oscillation over up to 8 periods: measured 2.8e-9
    # (RMS) and 4.2e-9 (effort) relative at rtol 1e-12, falling with the tolerance (1.5e-7 at
    # rtol 1e-10). 1e-7 catches a T off by one output step (5e-4 relative on the RMS at
    # dt/T = 1e-3) and every other normalisation slip.
    assert res.metrics["rms_rad"] == pytest.approx(math.sqrt(ise / T), rel=1e-7)
    assert res.metrics["effort_N2m2s"] == pytest.approx(effort, rel=1e-7)
    assert res.metrics["rms_torque_Nm"] == pytest.approx(math.sqrt(effort / T), rel=1e-7)
    # the grid maxima: |e| peaks at t = 0 (e0 exactly) and the torque's grid maximum is that of
    # the closed form on the same grid
    w, W = math.sqrt(KP / M), 2 * math.pi * FREQ
    u_exact = -M * R * W**2 * np.sin(W * res.t) + KP * E0 * np.cos(w * res.t)
    assert res.metrics["max_abs_error_rad"] == pytest.approx(E0, rel=1e-9)
    assert res.metrics["max_abs_torque_Nm"] == pytest.approx(np.max(np.abs(u_exact)), rel=1e-6)
    np.testing.assert_allclose(res.e, E0 * np.cos(w * res.t), rtol=0, atol=1e-7 * E0)


# ---------------------------------------------------------------------------------------------
# The model-based loop (known LuGre parameters): with k = 0 and ẑ(0) = z(0) the observer is a copy
# of the bristle dynamics, F̂ ≡ F is cancelled, and from a position offset x(0) = x0 the error
# obeys m·ë + kd·ė + kp·e = 0 with e(0) = −x0, ė(0) = 0: a damped oscillation in closed form.
# ---------------------------------------------------------------------------------------------
def test_model_based_loop_from_an_offset_follows_the_pd_error_dynamics(paper):
    from scipy.integrate import simpson

    from frictionlab.ocp.ladder import model_based_case

    kp, kd, m, x0 = 2.0, 0.015, paper.plant.m, 0.01
    z0 = 0.5 * paper.plant.friction.z_max          # a deflected bristle, copied by the observer
    case = model_based_case("mb_offset", paper.plant.friction, k=0.0, kp=kp, kd=kd, m=m)
    res = simulate(paper.plant, paper.reference, case, horizon=Horizon(2.0, 1e-4),
                               tol=TIGHT, x0=[x0, 0.0, z0, z0])
    A = np.array([[0.0, 1.0], [-kp / m, -kd / m]])
    E = np.column_stack([expm(A * t) @ np.array([-x0, 0.0]) for t in res.t[::100]])
    # measured 2e-12 rad against an error of 1e-2 rad; the injection sign, the feedforward or the
    # observer's cancellation wrong gives O(1e-3)
    np.testing.assert_allclose(res.e[::100], E[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose((res.vr - res.v)[::100], E[1], rtol=0, atol=1e-7)
    assert res.case == "mb_offset" and res.x[0] == x0 and res.t[-1] == 2.0 and res.t.size == 20001
    assert res.z[0] == pytest.approx(z0, rel=1e-14) and res.F[0] == pytest.approx(paper.plant.friction.sigma0 * z0,
                                                                                  rel=1e-12)
    np.testing.assert_array_equal(res.xhat, res.x)            # the controller measures x and v
    np.testing.assert_array_equal(res.vhat, res.v)
    np.testing.assert_allclose(res.Fhat, res.F, rtol=0, atol=1e-9)
    # u = m·ẍ_r + kp·e + kd·ė + F̂ on the grid; the reference is eq. (10)
    np.testing.assert_allclose(res.u, m * paper_accel(res.t) + kp * res.e + kd * (res.vr - res.v) + res.Fhat,
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.xr, np.arctan(4 * np.sin(0.5 * res.t)) * (1 - np.exp(-0.01 * res.t**3)),
                               rtol=0, atol=1e-15)
    # eq. (8) and the effort from the quadratures against Simpson's rule on the 0.1 ms grid
    # (error ~h⁴·max|f''''| < 1e-9 relative here)
    T = 2.0
    assert res.metrics["rms_rad"] == pytest.approx(math.sqrt(simpson(res.e**2, x=res.t) / T), rel=1e-7)
    assert res.metrics["effort_N2m2s"] == pytest.approx(simpson(res.u**2, x=res.t), rel=1e-7)
    assert res.metrics["rms_torque_Nm"] == pytest.approx(math.sqrt(simpson(res.u**2, x=res.t) / T), rel=1e-7)
    assert res.metrics["max_abs_error_rad"] == pytest.approx(x0, rel=1e-12)
    assert res.stats["nsteps"] > 0 and res.sim_wall_s > 0


def test_model_based_errors_name_the_case(paper):
    from frictionlab.errors import ConfigError, IntegrationError
    from frictionlab.ocp.ladder import model_based_case

    case = model_based_case("mb_err", paper.plant.friction, k=1.0, m=paper.plant.m)
    with pytest.raises(ConfigError, match=r"case 'mb_err': x0 must have 4 entries, got \(3,\)"):
        simulate(paper.plant, paper.reference, case, horizon=Horizon(0.1, 0.1), x0=[0.0, 0.0, 0.0])
    with pytest.raises(IntegrationError) as info:
        simulate(paper.plant, paper.reference, case, horizon=Horizon(2.0, 0.5),
                             tol=Tolerances(rtol=1e-12, atol=1e-14, max_num_steps=5))
    assert info.value.case == "mb_err" and "case 'mb_err': CVODES failed near t = " in str(info.value)


# ---------------------------------------------------------------------------------------------
# The parametric loop: one built function, new parameters without a rebuild, same numbers
# ---------------------------------------------------------------------------------------------
def test_loop_function_reuses_one_build_for_new_parameters(paper):
    import dataclasses

    from frictionlab.loop.parametric import loop_function, param_vector, structure_of

    case = paper.case("npd_nl_rej")
    hz, tol = Horizon(1.0, 1e-3), paper.tolerances
    f = loop_function(structure_of(case, paper.reference, hz, tol, paper.actuator))
    for kp in (2.0, 4.0):
        c = dataclasses.replace(case, controller=dataclasses.replace(case.controller, kp=kp))
        assert loop_function(structure_of(c, paper.reference, hz, tol, paper.actuator)) is f
        out = f(x0=np.zeros(6), p=param_vector(paper.plant, c, paper.actuator))
        res = simulate(paper.plant, paper.reference, c, horizon=hz, tol=tol, actuator=paper.actuator)
        assert math.sqrt(float(out["ise"]) / hz.t_end) == pytest.approx(res.metrics["rms_rad"], rel=1e-12)
        assert float(out["effort"]) == pytest.approx(res.metrics["effort_N2m2s"], rel=1e-12)
        assert float(out["max_abs_e"]) == pytest.approx(res.metrics["max_abs_error_rad"], rel=1e-12)
        np.testing.assert_allclose(np.asarray(out["xf"]).ravel()[:3], [res.x[-1], res.v[-1], res.z[-1]], rtol=1e-12,
                                   atol=1e-15)


@pytest.mark.parametrize("feedforward", [True, False])
def test_model_based_torque_law(feedforward):
    # u = ff·m·ẍ_r + kp·(x_r − x) + kd·(ẋ_r − v) + F̂ at random states of the built model-based loop
    from frictionlab.ocp.ladder import model_based_case

    fr = LuGre(**FRICTION)
    plant, ref = Plant(m=0.004, friction=fr), Sine(amplitude=0.5, frequency=0.3)
    case = model_based_case("mb", fr, k=3.0, kp=3.0, kd=0.02, m=0.005, feedforward=feedforward)
    t, X, xdot, _, outputs, _ = closed_loop_model(plant, ref, case)
    outputs = ca.vertcat(outputs[:4], outputs[6])   # (x_r, ẋ_r, u, F, F̂)
    f = ca.Function("mb", [t, X], [xdot, outputs])
    rng = np.random.default_rng(3)
    w = 2 * np.pi * 0.3
    for _ in range(10):
        tk = rng.uniform(0, 5)
        Xk = np.array([rng.normal(0, 0.5), rng.normal(0, 1.0), rng.uniform(-1, 1) * fr.z_max, rng.uniform(-1, 1) * fr.z_max])
        d, out = (np.asarray(a).ravel() for a in f(tk, Xk))
        xr, vr, ar = 0.5 * np.sin(w * tk), 0.5 * w * np.cos(w * tk), -0.5 * w**2 * np.sin(w * tk)
        zh_dot, Fh = lugre_ref_np(fr, Xk[3], Xk[1])          # the bristle copy ...
        zh_dot -= 3.0 * (Xk[0] - xr)                           # ... with the injection −k·e
        Fh -= fr.sigma1 * 3.0 * (Xk[0] - xr)
        u = feedforward * 0.005 * ar + 3.0 * (xr - Xk[0]) + 0.02 * (vr - Xk[1]) + Fh
        zdot, F = lugre_ref_np(fr, Xk[2], Xk[1])
        np.testing.assert_allclose(out[[2, 3, 4]], [u, F, Fh], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(d, [Xk[1], (u - F) / 0.004, zdot, zh_dot], rtol=1e-11, atol=1e-11)


def lugre_ref_np(fr, z, v):
    g = fr.Fc + (fr.Fs - fr.Fc) * np.exp(-(v / fr.vs) ** 2)
    zdot = v - fr.sigma0 * abs(v) * z / g
    return zdot, fr.sigma0 * z + fr.sigma1 * zdot + fr.sigma2 * v


def test_rms_torque_rate_against_the_closed_form_derivative():
    """The continuous loop's RMS torque rate is sqrt(∫(du/dt)² dt / T) from differences of the
    applied torque over dt_out. Against u' = −mRΩ³cos(Ωt) − kp·e0·ω·sin(ωt) of the oscillation
    above, integrated by quad: a difference quotient is u' at the interval's middle to
    O((ω·dt)²/24) = 3e-5 relative at dt = 1 ms, and the mean over intervals is the midpoint rule
    of the integral; 2e-4 leaves room for both and catches a missing 1/dt or √ (orders off)."""
    from scipy.integrate import quad

    T, dt = 2.0, 1e-3
    plant = Plant(m=M, friction=NO_FRICTION)
    case = Case("osc", PD(kp=KP, kd=0.0, m=M, feedforward=True))
    res = simulate(plant, Sine(amplitude=R, frequency=FREQ), case, horizon=Horizon(T, dt),
                   tol=Tolerances(rtol=1e-12, atol=1e-14), x0=[-E0, R * 2 * math.pi * FREQ, 0.0])
    w, W = math.sqrt(KP / M), 2 * math.pi * FREQ
    du2 = quad(lambda t: (-M * R * W**3 * math.cos(W * t) - KP * E0 * w * math.sin(w * t)) ** 2, 0, T, limit=500)[0]
    assert res.metrics["rms_torque_rate_Nm_per_s"] == pytest.approx(math.sqrt(du2 / T), rel=2e-4)
    assert res.metrics["saturated_fraction"] == 0.0
