"""The sampled-data loop: discrete observers, the documented order of one sample, sensor and
actuator realism, convergence to the continuous loop, and bad input."""

import dataclasses
import json
import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from frictionlab import scenario
from frictionlab.cli import main
from frictionlab.controllers.pd import control_function
from frictionlab.errors import ConfigError
from frictionlab.integrate import Horizon, Tolerances
from frictionlab.loop import simulate
from frictionlab.model.actuator import Actuator
from frictionlab.model.reference import reference_function
from frictionlab.observers.eso import ESO
from frictionlab.sampled import (check_discrete_stability, euler_stable_ts, observer_step_function, observer_vector,
                                 simulate_sampled, zoh_gains, zoh_matrices)
from frictionlab.sampled.plant_step import plant_step_function, substeps

SC = scenario.load("paper")
SHORT = Horizon(t_end=0.3, dt_out=1e-3)


def _est_matrix(res, m):
    return np.vstack([res.xhat, res.vhat, -res.Fhat / m])


# ---------------------------------------------------------------- discrete observers

def test_euler_step_is_forward_euler_of_eq4():
    eso = SC.observers["nonlinear"]
    f = observer_step_function("euler")
    Ts, xh, y, u = 1e-4, np.array([0.01, -0.2, 30.0]), 0.0123, 0.05
    e = xh[0] - y
    g = np.sign(e) * abs(e) ** eso.a if abs(e) > eso.eps else e / eso.eps ** (1 - eso.a)
    expect = xh + Ts * np.array([xh[1] - eso.l1 * g, u / eso.m + xh[2] - eso.l2 * g, -eso.l3 * g])
    got = np.asarray(f(xh, y, u, observer_vector(eso, Ts, "euler"))).ravel()
    np.testing.assert_allclose(got, expect, rtol=1e-14, atol=1e-16)  # same arithmetic, round-off only


@pytest.mark.parametrize("omega, Ts", [(50.0, 1e-3), (300.0, 1e-4), (2000.0, 2e-4)])
def test_zoh_gains_match_the_bandwidth_formulas(omega, Ts):
    """Triple pole at −ω: Miklosovic, Radke & Gao (2006) give Lc in closed form, β = exp(−ωTs)."""
    eso = ESO(l1=3 * omega, l2=3 * omega**2, l3=omega**3, a=1.0, m=0.0025)
    b = math.exp(-omega * Ts)
    closed = np.array([1 - b**3, 1.5 / Ts * (1 - b) ** 2 * (1 + b), (1 - b) ** 3 / Ts**2])
    # Ackermann solves with [HΦ; HΦ²; HΦ³] (condition ~1/Ts³ in these units, but exact in
    # structure): agreement to 1e-9 relative leaves room for that conditioning.
    np.testing.assert_allclose(zoh_gains(eso, Ts), closed, rtol=1e-9)


def test_zoh_observer_places_the_mapped_poles():
    eso, Ts = SC.observers["linear"], 1e-3
    phi, _ = zoh_matrices(Ts, eso.m)
    M = (np.eye(3) - np.outer(zoh_gains(eso, Ts), [1, 0, 0])) @ phi
    got = np.sort_complex(np.linalg.eigvals(M))
    want = np.sort_complex(np.exp(Ts * eso.linear_poles()))
    np.testing.assert_allclose(got, want, rtol=1e-9)


def test_zoh_step_is_the_current_observer():
    """x̂[k] = (Φ − Lc H Φ) x̂[k−1] + (Γ − Lc H Γ) u[k−1] + Lc y[k], written out in numpy."""
    eso, Ts = SC.observers["linear"], 2e-4
    phi, gamma = zoh_matrices(Ts, eso.m)
    lc = zoh_gains(eso, Ts)
    H = np.array([1.0, 0.0, 0.0])
    f = observer_step_function("zoh")
    p = observer_vector(eso, Ts, "zoh")
    rng = np.random.default_rng(1)
    xh_num = xh_cas = np.zeros(3)
    for _ in range(200):
        y, u = rng.normal(0, 0.1), rng.normal(0, 0.2)
        xh_num = (phi - np.outer(lc, H @ phi)) @ xh_num + (gamma - lc * (H @ gamma)) * u + lc * y
        xh_cas = np.asarray(f(xh_cas, y, u, p)).ravel()
    np.testing.assert_allclose(xh_cas, xh_num, rtol=1e-10, atol=1e-12)


def test_zoh_step_matches_pyadrc():
    """pyadrc's StateSpace (order 2) is the same current observer with b0 = 1/m and a triple
    pole at k_eso·w_cl: a peer implementation of the ADRC literature's formulas."""
    pyadrc = pytest.importorskip("pyadrc")
    Ts, m, w_cl, k_eso = 1e-3, 0.0025, 10.0, 5.0
    w0 = w_cl * k_eso
    peer = pyadrc.StateSpace(2, Ts, 1 / m, w_cl, k_eso)
    eso = ESO(l1=3 * w0, l2=3 * w0**2, l3=w0**3, a=1.0, m=m)
    f, p = observer_step_function("zoh"), observer_vector(eso, Ts, "zoh")
    rng = np.random.default_rng(2)
    xh = np.zeros(3)
    for _ in range(200):
        y, u = rng.normal(0, 0.1), rng.normal(0, 0.2)
        peer._update_eso(y, u)
        xh = np.asarray(f(xh, y, u, p)).ravel()
    np.testing.assert_allclose(xh, np.asarray(peer.xhat).ravel(), rtol=1e-9, atol=1e-11)


def test_zoh_needs_a_linear_observer():
    with pytest.raises(ConfigError, match="zoh.*a = 1"):
        observer_vector(SC.observers["nonlinear"], 1e-4, "zoh")


def test_unstable_discretisation_names_a_stable_ts():
    eso = dataclasses.replace(SC.observers["nonlinear"], l1=500.0, l2=1e5, l3=1e6)
    ts_max = euler_stable_ts(eso)
    with pytest.raises(ConfigError, match=r"sampling.Ts = 0.001 s makes the euler observer unstable") as exc:
        check_discrete_stability(eso, 1e-3, "euler")
    named = float(str(exc.value).split("e.g. Ts = ")[1].split(" s")[0])
    assert named < ts_max < 1e-3
    assert check_discrete_stability(eso, named, "euler") < 1.0
    assert check_discrete_stability(eso, 0.999 * ts_max, "euler") < 1.0
    with pytest.raises(ConfigError):
        check_discrete_stability(eso, 1.001 * ts_max, "euler")


def test_paper_observers_are_stable_at_every_study_rate():
    for eso in SC.observers.values():
        for rate in (1000, 2000, 5000, 10000):
            assert check_discrete_stability(eso, 1 / rate, "euler") < 1.0


# ---------------------------------------------------------------- the order of one sample

@pytest.mark.parametrize("delay", [False, True])
@pytest.mark.parametrize("case_name, disc", [("npd_nl_rej", "euler"), ("pd_lin_rej", "zoh")])
def test_one_sample_runs_in_the_documented_order(case_name, disc, delay):
    """Replay the loop from its own record: x̂[k] = step(x̂[k−1], y[k], u_a[k−1]);
    u_c[k] = sat(control(ref(t[k]), x̂[k])); u_a[k] = u_c[k] (or u_c[k−1] with delay);
    x(t[k+1]) = plant_step(t[k], x(t[k]), u_a[k]). Any other order fails these identities."""
    case, Ts = SC.case(case_name), 5e-4
    act = Actuator(u_max=0.05)         # saturates after the 0.05 rad initial offset (checked below)
    res = simulate_sampled(SC.plant, SC.reference, case, Ts=Ts, horizon=SHORT, discretisation=disc, delay=delay,
                           encoder_counts=2**14, noise_std=1e-5, seed=3, actuator=act, every_sample=True,
                           x0=[0.05, 0.0, 0.0])
    m = case.observer.m
    X = _est_matrix(res, m)
    obs, ctl = observer_step_function(disc), control_function()
    po, pc = observer_vector(case.observer, Ts, disc), case.controller.vector()
    ref = reference_function(SC.reference)
    pstep = plant_step_function(SC.plant, SC.reference, Ts, substeps(Ts))
    N = res.t.size - 1
    u_a = res.u
    xh_prev, ua_prev, uc_prev = np.zeros(3), 0.0, 0.0
    saturated = 0
    for k in range(N):
        xh = np.asarray(obs(xh_prev, res.y[k], ua_prev, po)).ravel()
        np.testing.assert_allclose(xh, X[:, k], rtol=1e-12, atol=1e-12 * (1 + np.max(np.abs(xh))))  # round-off: F̂ = −m δ̂
        uc = float(act.apply(ctl(np.array([float(v) for v in ref(res.t[k])]), xh, pc)))
        saturated += abs(uc) == act.u_max
        assert u_a[k] == pytest.approx(uc_prev if delay else uc, abs=1e-14)
        xn, _ = pstep(res.t[k], [res.x[k], res.v[k], res.z[k]], [0, 0], u_a[k])
        np.testing.assert_allclose(np.asarray(xn).ravel(), [res.x[k + 1], res.v[k + 1], res.z[k + 1]],
                                   rtol=1e-13, atol=1e-16)
        xh_prev, ua_prev, uc_prev = xh, u_a[k], uc
    assert saturated > 0


def test_sensor_quantises_to_encoder_counts_and_noise_is_seeded():
    case = SC.case("pd_nl_rej")
    counts = 2**10
    kw = dict(Ts=1e-3, horizon=Horizon(t_end=3.0), encoder_counts=counts, every_sample=True)
    res = simulate_sampled(SC.plant, SC.reference, case, **kw)
    q = 2 * np.pi / counts
    np.testing.assert_allclose(res.y / q, np.round(res.y / q), atol=1e-9)
    assert np.max(np.abs(res.y - res.x)) <= q / 2 * (1 + 1e-9)
    a = simulate_sampled(SC.plant, SC.reference, case, noise_std=5e-3, seed=7, **kw)
    b = simulate_sampled(SC.plant, SC.reference, case, noise_std=5e-3, seed=7, **kw)
    c = simulate_sampled(SC.plant, SC.reference, case, noise_std=5e-3, seed=8, **kw)
    np.testing.assert_array_equal(a.y, b.y)
    assert np.max(np.abs(a.y - c.y)) > q


def test_saturation_bounds_the_applied_torque():
    res = simulate_sampled(SC.plant, SC.reference, SC.case("npd_nl_rej"), Ts=1e-4, horizon=Horizon(t_end=5.0),
                           actuator=Actuator(u_max=0.25))
    assert np.max(np.abs(res.u)) <= 0.25
    assert np.max(np.abs(res.u)) == pytest.approx(0.25)


# ---------------------------------------------------------------- convergence to the continuous loop

@pytest.mark.parametrize("case_name", ["pd_true", "pd_lin_rej"])
def test_sampled_loop_converges_to_continuous_loop(case_name):
    """max |x_sampled − x_continuous| on the 1 ms grid over 5 s for Ts = 1 ms ... 125 µs. The ZOH
    of the torque and the Euler observer are first-order in Ts, so the measured order must be 1."""
    case, hz = SC.case(case_name), Horizon(t_end=5.0, dt_out=1e-3)
    cont = simulate(SC.plant, SC.reference, case, horizon=hz, tol=Tolerances(rtol=1e-10, atol=1e-12))
    Tss = np.array([1e-3, 5e-4, 2.5e-4, 1.25e-4])
    errs = np.array([np.max(np.abs(simulate_sampled(SC.plant, SC.reference, case, Ts=Ts, horizon=hz).x - cont.x))
                     for Ts in Tss])
    order = np.polyfit(np.log(Tss), np.log(errs), 1)[0]
    # Measured 0.99 (pd_lin_rej) and 1.01 (pd_true); CVODES at rtol 1e-10 is 7 orders below errs.
    assert abs(order - 1.0) < 0.15, (errs, order)
    assert errs[-1] < 0.02


# ---------------------------------------------------------------- bad input

@pytest.mark.parametrize("Ts", [0.0, -1e-3, math.inf, math.nan])
def test_bad_sample_time(Ts):
    with pytest.raises(ConfigError, match="sampling.Ts"):
        simulate_sampled(SC.plant, SC.reference, SC.case("pd_true"), Ts=Ts, horizon=SHORT)


@pytest.mark.parametrize("counts", [0, -5, 2.5])
def test_bad_encoder_counts(counts):
    with pytest.raises(ConfigError, match="encoder_counts"):
        simulate_sampled(SC.plant, SC.reference, SC.case("pd_true"), Ts=1e-3, horizon=SHORT, encoder_counts=counts)


@pytest.mark.parametrize("section, key, value", [("sampling", "Ts", "-1e-4"), ("sampling", "encoder_counts", "0"),
                                                 ("actuator", "u_max", "0.0")])
def test_scenario_rejects_bad_sampling(section, key, value):
    text = SC.source + f"\n[{section}]\n{key} = {value}\n"
    with pytest.raises(ConfigError, match=key):
        scenario.parse(text)


def test_simulate_command_runs_the_sampled_loop(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(SC.source.replace("t_end = 20.0", "t_end = 1.0")
                    + "\n[sampling]\nTs = 0.0005\nencoder_counts = 65536\n")
    assert main(["simulate", str(path), "--case", "npd_nl_rej", "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["case"] == "npd_nl_rej" and row["stats"]["samples"] == 2000
    sc = scenario.load(path)
    direct = simulate_sampled(sc.plant, sc.reference, sc.case("npd_nl_rej"), Ts=5e-4, horizon=sc.horizon,
                              encoder_counts=65536)
    assert row["rms_rad"] == direct.metrics["rms_rad"]
    cont = simulate(sc.plant, sc.reference, sc.case("npd_nl_rej"), horizon=sc.horizon)
    assert set(row) >= set(cont.summary())


@settings(deadline=None, max_examples=40, derandomize=True)
@given(w=st.floats(10.0, 5000.0), zeta=st.floats(0.2, 2.0), a=st.sampled_from([1.0, 0.5, 1 / 3]))
def test_euler_stability_bound_is_the_spectral_radius_boundary(w, zeta, a):
    """Observer poles (s² + 2ζω s + ω²)(s + ω/2), physical bandwidths 10 Hz ... 1 kHz."""
    c = np.poly([-w / 2, *np.roots([1, 2 * zeta * w, w**2])]).real
    eso = ESO(l1=c[1], l2=c[2], l3=c[3], a=a, eps=0.01, m=0.0025)
    ts = euler_stable_ts(eso)
    assert check_discrete_stability(eso, 0.99 * ts, "euler") < 1.0
    with pytest.raises(ConfigError, match="unstable"):
        check_discrete_stability(eso, 1.01 * ts, "euler")


@pytest.mark.skipif(__import__("shutil").which("cc") is None, reason="no C compiler")
def test_compiled_loop_equals_virtual_machine_loop():
    kw = dict(Ts=1e-4, horizon=Horizon(t_end=0.5), encoder_counts=2**16)
    a = simulate_sampled(SC.plant, SC.reference, SC.case("npd_nl_rej"), compiled=True, **kw)
    b = simulate_sampled(SC.plant, SC.reference, SC.case("npd_nl_rej"), compiled=False, **kw)
    assert a.stats["compiled"] == 1 and b.stats["compiled"] == 0
    # Same expression graph, compiled without FMA contraction vs interpreted: the same libm
    # calls in the same order, so the trajectories agree to round-off.
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-12)
    assert a.metrics["rms_rad"] == pytest.approx(b.metrics["rms_rad"], rel=1e-10)


@pytest.mark.parametrize("stride", [None, 3], ids=["default_stride", "stride_3"])
def test_folded_loop_equals_the_step_called_sample_by_sample(stride):
    """The exported fold (``sampled_loop_function``) against the step it folds, called once per
    sample in Python: out[:, j] is the step's output at sample j·stride (stride 1 by default)."""
    from frictionlab.sampled import sample_step_function, sampled_loop_function
    from frictionlab.sampled.loop import padded_length

    Ts, n_blocks = 1e-3, 40
    step = sample_step_function(SC.plant, SC.reference, SC.case("npd_nl_rej"), Ts=Ts)
    f = sampled_loop_function(step, n_blocks, **({} if stride is None else {"stride": stride}))
    s = stride or 1
    L = padded_length(n_blocks, s)
    t, noise, q = np.arange(L) * Ts, 1e-5 * np.sin(np.arange(L)), 2 * np.pi / 2**12
    c0 = np.zeros(step.size1_in(0))
    out = np.array(f(c0, t[None, :], noise[None, :], q))
    c, want = ca.DM(c0), []
    for k in range(n_blocks * s):
        c, o = step(c, t[k], noise[k], q)
        want.append(np.array(o).ravel())
    want = np.array(want)[::s].T
    assert out.shape[0] == want.shape[0] and out.shape[1] >= n_blocks
    np.testing.assert_allclose(out[:, :n_blocks], want, rtol=1e-12, atol=1e-15)


def test_loop_function_is_the_loop_simulate_sampled_runs():
    """``loop_function`` (the whole loop as one CasADi function, for symbolic use) gives, block
    by block, the outputs ``simulate_sampled`` reports (stride 3, ideal sensor, no noise)."""
    from frictionlab.sampled.parametric import (CARRY_NAMES, OUTPUT_NAMES, loop_function, padded_length,
                                                reference_rows, sampled_param_vector, sampled_structure)

    case, Ts, N, stride = SC.case("npd_nl_rej"), 1e-3, 60, 3
    res = simulate_sampled(SC.plant, SC.reference, case, Ts=Ts, horizon=Horizon(t_end=N * Ts, dt_out=stride * Ts),
                           actuator=SC.actuator, compiled=False)
    s = sampled_structure(case, Ts=Ts, actuator=SC.actuator)
    n_blocks = N // stride + 1
    L = padded_length(n_blocks, stride)
    f = loop_function(s, n_blocks, stride)
    out = np.array(f(np.zeros(len(CARRY_NAMES)), reference_rows(SC.reference, Ts, s.nsub, L, False).T,
                     np.zeros((1, L)), 0.0, sampled_param_vector(SC.plant, case, SC.actuator, s)))
    assert out.shape[1] >= n_blocks
    o = dict(zip(OUTPUT_NAMES, out[:, :n_blocks]))
    for name in ("x", "v", "z", "xhat", "vhat", "Fhat", "F", "xr"):
        np.testing.assert_allclose(o[name], getattr(res, name), rtol=1e-12, atol=0, err_msg=name)
    np.testing.assert_allclose(o["u"][:-1], res.u[:-1], rtol=1e-12, atol=0)
    assert np.ptp(res.u) > 0 and np.ptp(res.xhat) > 0


@pytest.mark.parametrize("x", [math.nextafter(1e-3, 0.0), math.nextafter(10.0, 0.0), 0.0037, 2.0, 7.9e-5, 1.0])
def test_the_suggested_step_is_a_round_number_not_above_x(x):
    """The unstable-Ts message suggests a 1-2-5 number: also just below a power of ten, where
    log10 rounds up to the next decade (the last branch; within one ulp of x)."""
    from frictionlab.sampled.discrete import _round_down

    r = _round_down(x)
    mant = r / 10 ** math.floor(math.log10(r) + 1e-12)
    assert any(math.isclose(mant, f, rel_tol=1e-12) for f in (1, 2, 5)), (x, r)
    assert r <= x * (1 + 1e-15) and r > x / 10
