"""The optimal-control bound: known optima, collocation vs multiple shooting, solver status,
failure messages, replay verification and the bound-below-closed-loops property."""

import math

import casadi as ca
import numpy as np
import pytest

from frictionlab.errors import ConfigError
from frictionlab.integrate import Horizon, Tolerances
from frictionlab.loop import simulate
from frictionlab.model import LuGre, Plant
from frictionlab.model.actuator import Actuator
from frictionlab.model.reference import Expression, Sine, Step
from frictionlab.ocp import BoundOptions, SolveError, bound
from frictionlab.ocp.collocation import radau_coefficients, transcribe
from frictionlab.ocp.problem import DEFAULT_U_MAX, limits_for, smooth_plant_rhs
from frictionlab.ocp.solve import rms_of, run_starts

# Friction-free within round-off: |F| <= Fs = 1e-8 N·m against torques of order 1e-2 N·m; σ0 = Fs
# keeps z of order one and its relaxation rate |v|, so the "frictionless" plant is not stiff.
FRICTIONLESS = LuGre(sigma0=1e-8, sigma1=0.0, sigma2=0.0, Fc=1e-8, Fs=1e-8, vs=0.1)
M = 0.0025


@pytest.mark.parametrize("d", [3, 4, 5])
def test_radau_coefficients_integrate_and_differentiate_polynomials(d):
    tau, C, B = radau_coefficients(d)
    for k in range(2 * d - 1):  # Radau quadrature is exact to degree 2d - 2
        assert np.dot(B, tau[1:] ** k) == pytest.approx(1 / (k + 1), rel=1e-12)
    for k in range(d + 1):      # the interpolant on d + 1 nodes differentiates degree <= d exactly
        deriv = C.T @ tau**k
        assert np.allclose(deriv[1:], k * tau[1:] ** max(k - 1, 0) if k else 0, atol=1e-10)


def test_double_integrator_closed_form():
    """x_r = A t²/2 needs acceleration A, the limit allows b = u_max/m < A. Any admissible x has
    x(t) <= b t²/2, so e(t) >= (A - b) t²/2 pointwise and u = u_max is optimal:
    RMS = (A - b) T² / sqrt(20)."""
    A, b, T = 4.0, 1.0, 1.0
    plant = Plant(m=M, friction=FRICTIONLESS)
    res = bound(plant, Expression(f"0.5*{A}*t**2"), t_end=T, opts=BoundOptions(N=20, u_max=M * b),
                starts=("inverse_dynamics",), mesh_check=False)
    assert res.status == "Solve_Succeeded"
    exact = (A - b) * T**2 / math.sqrt(20)
    # Radau (d = 3) integrates the degree-4 error exactly and the optimal x is quadratic, so only
    # Ipopt's tolerance and the 1e-8 N·m of residual friction remain: 1e-6 relative.
    assert res.rms_bound_rad == pytest.approx(exact, rel=1e-6)
    assert np.allclose(res.u, M * b, rtol=1e-6)
    # The open-loop replay on the exact plant agrees too (no unstable friction branch here).
    assert res.replay_open["ratio"] == pytest.approx(1.0, abs=1e-4)


def test_frictionless_loose_limits_bound_is_near_zero_and_converges_at_order_four():
    plant = Plant(m=M, friction=FRICTIONLESS)
    # Starts at rest like the plant (x_r(0) = ẋ_r(0) = 0); needs |m ẍ_r| <= 0.0025·0.25·π² ≈ 0.006 N·m.
    ref = Expression("0.25*(1-cos(pi*t))")
    rms = []
    for N in (50, 100, 200):
        res = bound(plant, ref, t_end=2.0, opts=BoundOptions(N=N, u_max=1.0), starts=("inverse_dynamics",),
                    mesh_check=False)
        assert res.status == "Solve_Succeeded"
        rms.append(res.rms_bound_rad)
    assert any("no actuator limit binds" in n for n in res.notes)
    # Exact tracking is feasible, so the bound is the residue of a piecewise-linear torque: its
    # O(h²) interpolation error, integrated twice over an interval, leaves an O(h⁴) position
    # error. Measured 3.8e-8, 2.3e-9, 1.5e-10 rad (order 4.0); the RMS of x_r itself is 0.31 rad.
    orders = np.log2(np.array(rms[:-1]) / np.array(rms[1:]))
    assert rms[1] < 1e-7
    assert np.all(orders > 3.5), orders


def _shooting_bound(plant, ref, T, M_int, u_max, eps_v, substeps, U0):
    """Independent reference: multiple shooting with RK4 (``substeps`` per interval), the cost as
    an RK4 quadrature of (x_r − x)², torque piecewise constant on M_int intervals."""
    h = T / M_int
    x, u, t = ca.SX.sym("x", 4), ca.SX.sym("u"), ca.SX.sym("t")
    xr = ref.expr(t)
    f, _ = smooth_plant_rhs(plant, x[:3], u, eps_v)
    S = np.array([1.0, 1.0, plant.friction.z_max, 1.0])
    rhs = ca.Function("rhs", [x, u, t], [ca.vertcat(f, (xr - x[0]) ** 2)])
    xs, us, ts = ca.SX.sym("xs", 4), ca.SX.sym("us"), ca.SX.sym("ts")
    xk, dt = xs * S, h / substeps
    for i in range(substeps):
        tk = ts + i * dt
        k1 = rhs(xk, us, tk)
        k2 = rhs(xk + dt / 2 * k1, us, tk + dt / 2)
        k3 = rhs(xk + dt / 2 * k2, us, tk + dt / 2)
        k4 = rhs(xk + dt * k3, us, tk + dt)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("step", [xs, us, ts], [xk / S])
    Xv, Uv = ca.MX.sym("X", 4, M_int + 1), ca.MX.sym("U", 1, M_int)
    Xn = step.map(M_int)(Xv[:, :-1], Uv, ca.DM(np.arange(M_int) * h).T)
    g = ca.vertcat(Xv[:, 0], ca.vec(Xv[:, 1:] - Xn))
    w = ca.vertcat(ca.vec(Xv), Uv.T)
    nlp = {"x": w, "f": Xv[3, -1] / T / 1e-6, "g": g}
    S_ = ca.nlpsol("shoot", "ipopt", nlp, {"ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-10},
                                           "print_time": False, "expand": True})
    nx = 4 * (M_int + 1)
    lbx = np.r_[np.full(nx, -np.inf), np.full(M_int, -u_max)]
    ubx = np.r_[np.full(nx, np.inf), np.full(M_int, u_max)]
    # Start from U0 and the states it produces (forward RK4), so both methods are compared at
    # the same local optimum of this non-convex problem rather than at two different ones.
    Xs = [np.zeros(4)]
    for k in range(M_int):
        Xs.append(np.asarray(step(Xs[-1], U0[k], k * h)).ravel())
    sol = S_(x0=np.r_[np.concatenate(Xs), U0], lbx=lbx, ubx=ubx, lbg=0, ubg=0)
    assert S_.stats()["return_status"] == "Solve_Succeeded"
    return math.sqrt(float(sol["f"]) * 1e-6)


def test_collocation_agrees_with_multiple_shooting():
    """A 0.6 s step on the paper's LuGre axis, torque limit binding (0.3 N·m < Fs), the torque
    held over 30 intervals of 20 ms in both methods: collocation refines each into 8 Radau
    intervals, shooting takes 160 RK4 steps of 0.125 ms (40 steps of 0.5 ms were 10x off: the
    smoothed |v| with ε_v = 1e-3 rad/s makes the dynamics near v = 0 too stiff for them)."""
    plant = Plant()
    ref = Step(amplitude=0.05, t0=0.1, rise=0.2)
    T, eps = 0.6, 1e-3
    res = bound(plant, ref, t_end=T, opts=BoundOptions(N=240, hold=0.02, u_max=0.3, eps_v=eps),
                starts=("inverse_dynamics",), mesh_check=False)
    assert res.status == "Solve_Succeeded"
    shoot = _shooting_bound(plant, ref, T, 30, 0.3, eps, 160, res.u[::8])
    # Two discretisations of one continuous problem (same torque space); measured agreement 4e-5
    # relative (collocation is mesh-converged: N = 240/480/960 agree to 1e-4), asserted at 1e-3.
    assert res.rms_bound_rad == pytest.approx(shoot, rel=1e-3)


def test_hold_and_rate_limit_are_respected():
    plant = Plant()
    ref = Sine(amplitude=0.2, frequency=0.5)
    res = bound(plant, ref, t_end=1.0, opts=BoundOptions(N=100, hold=0.05, u_max=0.35, rate_max=5.0),
                starts=("inverse_dynamics",), mesh_check=False)
    assert res.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    blocks = res.u.reshape(20, 5)
    assert np.all(blocks == blocks[:, :1])                      # constant over each 0.05 s hold
    assert np.max(np.abs(np.diff(blocks[:, 0]))) <= 5.0 * 0.05 * (1 + 1e-6)
    assert np.max(np.abs(res.u)) <= 0.35 * (1 + 1e-6)


def test_failed_solve_raises_with_status_and_advice():
    with pytest.raises(SolveError) as info:
        bound(Plant(), Sine(amplitude=0.2, frequency=0.5), t_end=1.0, opts=BoundOptions(N=50, u_max=0.3, max_iter=2),
              starts=("inverse_dynamics",), mesh_check=False)
    msg = str(info.value)
    assert info.value.status == "Maximum_Iterations_Exceeded"
    assert "Maximum_Iterations_Exceeded" in msg and "raise max_iter" in msg


@pytest.mark.parametrize("kw, field", [({"N": 0}, "N"), ({"degree": 2}, "degree"), ({"u_max": -1.0}, "u_max"),
                                       ({"eps_v": 0.0}, "eps_v"), ({"hold": float("nan")}, "hold"),
                                       ({"refine": 0.5}, "refine"), ({"refine_speed": -1.0}, "refine_speed"),
                                       ({"sequence": -1}, "sequence"), ({"N": 101}, "sequence")])
def test_bad_options_are_config_errors(kw, field):
    with pytest.raises(ConfigError, match=field):
        BoundOptions(**kw)


def test_low_speed_mesh_and_its_bisection(paper):
    """Intervals are ``refine`` times shorter where |ẋ_r| < 3 vs, N stays the total, and the 2N
    mesh of the mesh check halves every interval (so it contains the N mesh's torques)."""
    from frictionlab.ocp.collocation import bisect, make_mesh, sample_reference

    mesh = make_mesh(BoundOptions(N=400, refine=4.0), 20.0, paper.reference, paper.plant)
    w, g = mesh.widths(), mesh.grid()
    assert mesh.N == 400 and g[0] == 0.0 and g[-1] == 20.0 and np.all(w > 0)
    slow = np.abs(sample_reference(paper.reference, 0.5 * (g[1:] + g[:-1]))["vr"]) < 3 * paper.plant.friction.vs
    # Away from the switches between the two densities the ratio is exactly the factor.
    assert np.median(w[~slow]) / np.median(w[slow]) == pytest.approx(4.0, rel=1e-3)
    fine = bisect(mesh)
    assert fine.N == 800 and np.array_equal(fine.grid()[::2], g)
    assert np.allclose(fine.widths()[::2], w / 2) and np.allclose(fine.widths()[1::2], w / 2)
    held = make_mesh(BoundOptions(N=400, hold=0.1), 20.0, paper.reference, paper.plant)
    assert held.nodes is None and bisect(held).per == 2 * held.per  # a held torque keeps the uniform mesh


def test_hold_must_divide_horizon():
    with pytest.raises(ConfigError, match="hold"):
        transcribe(Plant(), Sine(), BoundOptions(N=10, hold=0.3), 1.0)


def test_default_limit_and_override():
    assert limits_for(Actuator())[0] == DEFAULT_U_MAX == 0.4
    assert limits_for(Actuator(u_max=0.5))[0] == 0.5
    assert limits_for(Actuator(u_max=0.5), 0.4)[0] == 0.4
    with pytest.raises(ConfigError, match="u_max"):
        limits_for(Actuator(), -1.0)


def test_replay_and_mesh_verification_where_the_rate_limit_binds(paper):
    """Paper plant, a 2 s move and return (the friction flips at t = 1 s), |du/dt| <= 5 N·m/s
    binding there: the stabilised replay on the exact plant reproduces the optimiser's RMS and
    N vs 2N agree (the issue's 10 % and 5 %). Measured: bound 2.149e-4 / 2.020e-4 / 2.018e-4 rad
    at N = 200 / 400 / 800 (h = 10 / 5 / 2.5 ms), replay ratio 1.0000, mesh change 0.09 %."""
    ref = Expression("0.25*(1-cos(pi*t))")
    res = bound(paper.plant, ref, t_end=2.0, opts=BoundOptions(N=400, u_max=0.4, rate_max=5.0), starts=("homotopy",),
                tol=paper.tolerances, mesh_check=True)
    assert res.binding == ["rate_max"]
    assert res.peak_rate <= 5.0 * (1 + 1e-6)
    assert res.mesh["status"] == "Solve_Succeeded" and res.mesh["rel_change"] < 0.05
    # The optimum rides the rate limit, so a stabiliser whose torque goes through the same
    # rate-limited actuator has no slew left: its replay fails (measured 0.85 rad, ratio 4e3) and
    # the number is not called verified; the back-off optimum (rate x 0.9, 2.75e-4 rad) replays
    # within 0.1 % inside both limits, and that is the achievable value.
    assert not res.verified
    bo = res.replay_backoff
    assert bo["limits_backed_off"] == ["rate_max"] and bo["rate_max_Nm_per_s"] == pytest.approx(4.5)
    assert abs(bo["ratio"] - 1) <= 0.1
    assert res.rms_achievable_rad == bo["rms_replay_rad"] and res.achievable_from == "backoff"
    assert res.rms_achievable_rad >= res.rms_bound_rad


def _replay_limits_ok(rec, u_max, rate_max):
    """Independent check of a replay's reported peaks against the limits (0.1 %)."""
    return rec["peak_torque_Nm"] <= u_max * 1.001 and rec["peak_rate_Nm_per_s"] <= rate_max * 1.001


@pytest.mark.parametrize("u_max, rate_max", [(0.4, 5.0), (0.3, math.inf), (0.35, 4.0)])
def test_every_replay_reported_achievable_stays_inside_both_limits(paper, u_max, rate_max):
    """Whatever rms_achievable_rad reports must come from a replay that stayed inside |u| <= u_max
    and |du/dt| <= rate_max; the replay's applied torque is re-derived here independently from
    its states (the actuator's torque state, or the saturated command) on a 1 ms grid."""
    from frictionlab.ocp.replay import replay
    from frictionlab.ocp.verify import stabilised_gains

    ref = Expression("0.25*(1-cos(pi*t))")
    res = bound(paper.plant, ref, t_end=2.0, opts=BoundOptions(N=100, u_max=u_max, rate_max=rate_max),
                starts=("inverse_dynamics",), tol=paper.tolerances)
    assert res.binding  # a limit binds in each case, so the back-off replay runs too
    s = res.summary()
    reps = {"stabilised": res.replay_stabilised, "backoff": res.replay_backoff}
    for name, rec in reps.items():
        if rec and "peak_torque_Nm" in rec:
            assert rec["within_limits"] == _replay_limits_ok(rec, u_max, rate_max)
    if s["rms_achievable_rad"] is None:
        assert s["achievable_reason"]
    else:
        rec = reps[s["achievable_from"]]
        assert rec["within_limits"] and _replay_limits_ok(rec, u_max, rate_max)
    # Independent re-derivation on the stabilised replay: its applied torque, differenced on the
    # mesh, never slews faster than the limit nor exceeds u_max.
    tr = res.transcription
    X, U = tr.unpack(res.w)
    kp, kd = stabilised_gains(paper.plant)
    rp = replay(paper.plant, ref, tr.mesh, tr.nodes(X), tr.torque_ends(U), u_max=u_max, rate_max=rate_max, kp=kp,
                kd=kd, tol=paper.tolerances)
    assert rp["peak_torque_Nm"] <= u_max * 1.001
    if math.isfinite(rate_max):
        assert rp["peak_rate_Nm_per_s"] <= rate_max * 1.001


def test_replay_rate_limited_actuator_against_an_explicit_slew():
    """Frictionless plant, a torque that asks for a jump: the replayed applied torque must follow
    the rate-limited ramp (slope rate_max) that an explicit slew computes, so the final position
    matches the closed form of the ramped torque (double integral of min(rate t, U)/m)."""
    from frictionlab.ocp.collocation import Mesh
    from frictionlab.ocp.replay import replay

    plant, T, N, U0, rate = Plant(m=M, friction=FRICTIONLESS), 0.2, 20, 0.01, 0.1
    mesh = Mesh(t_end=T, N=N, d=3, per=1, linear=True)
    # The optimiser's torque: 0 at t = 0, then U0 from the first node on (a jump over 10 ms).
    u_nodes = np.r_[0.0, np.full(N, U0)]
    X_nodes = np.zeros((3, N, 4))
    rp = replay(plant, Expression("0*t"), mesh, X_nodes, (u_nodes[:-1], u_nodes[1:]), u_max=1.0, rate_max=rate,
                tol=Tolerances(rtol=1e-10, atol=1e-12))
    # The command ramps at U0/0.01 = 1 N·m/s > rate over the first interval, then holds U0: the
    # applied torque ramps at `rate` (up to the limiter's 0.1 ms lag) and reaches U0 at t = 0.1 s.
    assert rp["peak_rate_Nm_per_s"] <= rate * (1 + 1e-6)
    assert rp["peak_rate_Nm_per_s"] == pytest.approx(rate, rel=1e-3)
    t1 = U0 / rate
    # x(T) for u = rate·t up to t1, U0 after: ∫∫ u/m.
    xT = (rate * t1**3 / 6 + rate * t1**2 / 2 * (T - t1) + U0 * (T - t1) ** 2 / 2) / M
    # Lag 1e-4 s of a ramp shifts the torque by rate·1e-4 over ~t1: relative effect ~1e-3.
    assert rp["x"][-1] == pytest.approx(xT, rel=3e-3)


def test_replay_correction_rms_is_that_of_the_pd_correction_around_the_optimum():
    """rms_correction_Nm is the RMS of u - u*: on a frictionless plant pushed by a constant U0
    from rest, with the optimiser's states held at zero, the correction is -(kp x + kd v); its
    RMS from the replayed states (trapezoid on the 200-interval grid) matches to 1e-3."""
    from frictionlab.ocp.collocation import Mesh
    from frictionlab.ocp.replay import replay

    plant, T, N, U0, kp, kd = Plant(m=M, friction=FRICTIONLESS), 0.2, 200, 0.01, 0.5, 0.05
    mesh = Mesh(t_end=T, N=N, d=3, per=1, linear=True)
    u = np.full(N, U0)
    rp = replay(plant, Expression("0*t"), mesh, np.zeros((3, N, 4)), (u, u), u_max=1.0, kp=kp, kd=kd,
                tol=Tolerances(rtol=1e-10, atol=1e-12))
    t, corr = np.asarray(rp["t"]), kp * np.asarray(rp["x"]) + kd * np.asarray(rp["v"])
    assert t.size == N + 1 and np.ptp(corr) > 1e-3
    assert rp["rms_correction_Nm"] == pytest.approx(math.sqrt(np.trapezoid(corr**2, t) / T), rel=1e-3)


def test_backoff_replay_where_the_torque_limit_binds(paper):
    """Below Fs (0.3 N·m) the optimum rides the limit, so the stabilised replay has no authority
    left; the back-off replay (optimum at 0.9·u_max replayed within u_max) reproduces its RMS."""
    tight = bound(paper.plant, paper.reference, t_end=2.0, opts=BoundOptions(N=200, u_max=0.3),
                  starts=("inverse_dynamics",), mesh_check=False)
    assert "u_max" in tight.binding
    assert tight.replay_backoff["status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert abs(tight.replay_backoff["ratio"] - 1) <= 0.1


def test_below_fs_the_optimisers_value_is_refused_as_achievable(paper):
    """u_max = 0.3 N·m < Fs: the optimum rocks the presliding mode, its stabilised replay cannot
    follow (measured ratio ~1e2-1e3 on this 2 s problem), so the result must not call the
    optimiser's number verified or achievable: rms_achievable_rad is the back-off replay's own
    (different, larger) value, and the notes say so in words."""
    res = bound(paper.plant, paper.reference, t_end=2.0, opts=BoundOptions(N=200, u_max=0.3),
                starts=("inverse_dynamics",), tol=paper.tolerances)
    s = res.summary()
    assert not s["verified"] and s["certified"] is False
    assert s["rms_best_found_rad"] == s["rms_bound_rad"]
    assert s["rms_achievable_rad"] is not None and s["rms_achievable_rad"] != s["rms_bound_rad"]
    assert s["achievable_from"] == "backoff" and s["rms_achievable_rad"] > s["rms_bound_rad"]
    assert any("< Fs" in n and "NOT verified" in n and "not called achievable" in n for n in s["notes"])


def test_bound_never_exceeds_the_closed_loops(paper):
    """A closed-loop trajectory is feasible, so the best found (from several starts, one of them
    the NPD loop's own trajectory) must not exceed any closed loop's RMS under the same limit."""
    T, u_max = 2.0, 0.3
    case = paper.case("npd_nl_rej")
    res = bound(paper.plant, paper.reference, t_end=T, opts=BoundOptions(N=200, u_max=u_max, stop_after=0),
                starts=("inverse_dynamics", "loop"), loop_case=case, mesh_check=False)
    assert [s["status"] for s in res.starts] == ["Solve_Succeeded"] * 2
    loops = [simulate(paper.plant, paper.reference, c, horizon=Horizon(T, 1e-3), tol=paper.tolerances,
                      actuator=Actuator(u_max=u_max)).metrics["rms_rad"] for c in paper.cases]
    assert res.rms_bound_rad <= min(loops)
    # The starts are solved on the coarsest mesh of the sequence, the best one carried to N.
    assert res.sequence[0]["rms_rad"] == min(s["rms_rad"] for s in res.starts)
    assert res.rms_bound_rad == res.sequence[-1]["rms_rad"] and res.sequence[-1]["N"] == 200


def test_homotopy_start_reaches_the_target_smoothing(paper):
    from frictionlab.ocp.collocation import transcribe as tr_

    opts = BoundOptions(N=100, u_max=0.3)
    tr = tr_(paper.plant, paper.reference, opts, 1.0)
    records, sols = run_starts(tr, paper.plant, paper.reference, opts, starts=("homotopy",))
    assert records[0]["status"] == "Solve_Succeeded"
    assert records[0]["rms_rad"] == pytest.approx(rms_of(sols[0][1]))


def test_exact_tracking_feasibility_from_inverse_dynamics():
    """Where the reference's exact inverse-dynamics torque is within the limit the result says so
    (the continuous-time bound is 0); where the limit cuts it, it does not."""
    from frictionlab.ocp.guess import inverse_dynamics_torque

    plant, ref, T = Plant(), Sine(amplitude=0.2, frequency=0.5), 1.0
    tr = transcribe(plant, ref, BoundOptions(N=50), T)
    _, u = inverse_dynamics_torque(tr, plant, ref)
    peak = float(np.max(np.abs(u)))
    # Independent check of the torque: m·ẍ_r + F along the reference, F ≈ ±Fs-ish while sliding.
    assert plant.friction.Fc * 0.5 < peak < plant.friction.Fs + plant.m * 0.2 * (2 * np.pi * 0.5) ** 2 + 1e-9
    loose = bound(plant, ref, t_end=T, opts=BoundOptions(N=50, u_max=1.5 * peak), starts=("inverse_dynamics",),
                  mesh_check=False)
    assert loose.inverse_dynamics["exact_tracking_feasible"]
    assert any("exact tracking is feasible" in n for n in loose.notes)
    tight = bound(plant, ref, t_end=T, opts=BoundOptions(N=50, u_max=0.9 * peak), starts=("inverse_dynamics",),
                  mesh_check=False)
    assert not tight.inverse_dynamics["exact_tracking_feasible"]


@pytest.mark.slow
def test_full_horizon_verification_under_a_binding_rate_limit(paper):
    """The paper's 20 s with N = 2000 (docs/ocp.md) under |du/dt| <= 3 N·m/s: N = 4000 changes the
    bound by < 5 %, and the back-off optimum (rate x 0.9) replays within 10 % inside both limits.
    Measured: 6.780e-5 rad, mesh change 0.41 %, back-off 1.229e-4 rad replayed at ratio 0.9993."""
    res = bound(paper.plant, paper.reference, t_end=20.0, opts=BoundOptions(N=2000, u_max=0.4, rate_max=3.0),
                starts=("inverse_dynamics", "homotopy"), tol=paper.tolerances, mesh_check=True)
    assert res.binding == ["rate_max"]
    assert res.mesh["status"] == "Solve_Succeeded" and res.mesh["rel_change"] < 0.05
    bo = res.replay_backoff
    assert bo["within_limits"] and abs(bo["ratio"] - 1) <= 0.1
    assert res.rms_achievable_rad is not None and res.rms_achievable_rad >= res.rms_bound_rad
    # A closed-loop trajectory is feasible only if it obeys the rate limit, which the loops do
    # not; the NPD loop without it is still far above (7.1e-3 rad).
    assert res.rms_bound_rad < 1e-3


def test_losing_start_is_stopped_and_parallel_starts_match_serial(paper):
    """The NPD-loop start under a binding limit is a poor local optimum (3.7e-3 rad against 2e-4 on
    this 2 s problem): with the stop rule it is stopped after ``stop_after`` iterations at an RMS
    above (1 + margin) x the finished start's, and the winner is unchanged. Without the rule, two
    spawned worker processes give exactly the serial result (same Ipopt path, same iterations)."""
    T, case = 2.0, paper.case("npd_nl_rej")
    opts = BoundOptions(N=200, u_max=0.3, stop_after=20)
    res = bound(paper.plant, paper.reference, t_end=T, opts=opts, starts=("inverse_dynamics", "loop"), loop_case=case,
                backoff=False)
    ident, loop = res.starts
    assert ident["status"] == "Solve_Succeeded" and loop["status"] == "User_Requested_Stop"
    st = loop["stopped"]
    assert st["iteration"] >= 20 and st["rms_rad"] > 1.25 * st["best_rms_rad"]
    assert st["best_rms_rad"] == pytest.approx(ident["rms_rad"], rel=1e-12)
    assert res.best_start == "inverse_dynamics"
    assert res.total_iterations == sum(s["iterations"] for s in res.stages) >= ident["iterations"] + loop["iterations"]
    free = BoundOptions(N=100, u_max=0.3, stop_after=0)
    kw = dict(t_end=1.0, opts=free, starts=("inverse_dynamics", "homotopy"), backoff=False)
    serial = bound(paper.plant, paper.reference, workers=1, **kw)
    par = bound(paper.plant, paper.reference, workers=2, **kw)
    for a, b in zip(serial.starts, par.starts):
        assert a["name"] == b["name"] and a["iterations"] == b["iterations"]
        assert a["rms_rad"] == pytest.approx(b["rms_rad"], rel=1e-10)
    assert par.rms_bound_rad == pytest.approx(serial.rms_bound_rad, rel=1e-10) and par.workers == 2


def test_replay_bristle_state_settles_at_the_stuck_deflection():
    """A constant torque U0 below Fc from rest: the axis comes to rest with the bristles carrying
    it, σ0·z = U0 (the σ1 damping's transient, ~e^-40 after 0.2 s, is long gone: 1e-3). z is
    the state CVODES integrates scaled by z_max: this checks the unscaling."""
    from frictionlab.ocp.collocation import Mesh
    from frictionlab.ocp.replay import replay

    plant, T, N, U0 = Plant(m=M, friction=LuGre()), 0.2, 20, 0.1
    mesh = Mesh(t_end=T, N=N, d=3, per=1, linear=True)
    rp = replay(plant, Expression("0*t"), mesh, np.zeros((3, N, 4)), (np.full(N, U0), np.full(N, U0)), u_max=1.0,
                tol=Tolerances(rtol=1e-10, atol=1e-12))
    assert U0 < plant.friction.Fc
    assert rp["z"][-1] == pytest.approx(U0 / plant.friction.sigma0, rel=1e-3) and abs(rp["v"][-1]) < 1e-9
