"""The sampled loop on every compensator kind (issue 20): its carry and parameters per structure,
sampled = continuous as Ts -> 0 for every registered observer and controller kind, bad input, and
the sampled tuning objective and held-out validation of a user's kind."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.compensators import registry
from frictionlab.compensators.dob import DOB
from frictionlab.compensators.feedforward import PID, StribeckFeedforward
from frictionlab.compensators.smo import SuperTwisting
from frictionlab.errors import EXIT_NOT_IMPROVED, ConfigError
from frictionlab.integrate import Horizon
from frictionlab.loop.closed import Case, simulate
from frictionlab.loop.parametric import param_names, structure_of
from frictionlab.model.reference import derivatives
from frictionlab.observers.eso import ESO
from frictionlab.sampled import (CARRY_NAMES, SAMPLED_PARAM_NAMES, carry_names, sampled_param_names,
                                 sampled_param_vector, sampled_structure, simulate_sampled)

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "user_observer"
PAPER = scenario.load("paper")
SHORT = Horizon(0.05, 1e-3)


def _default(cls, plant=PAPER.plant):
    """The kind's default instance with the scenario's plant defaults (m, friction)."""
    fields = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in scenario.plant_defaults(plant).items() if k in fields})


def _observer_case(name: str, obs, rejection: bool | None = None) -> Case:
    """The paper's PD with ``obs``; rejection on where the observer estimates F (not "none")."""
    rej = name != "none" if rejection is None else rejection
    return Case(name, dataclasses.replace(PAPER.controllers["pd"], rejection=rej), obs)


# ---------------------------------------------------------------------------------------------
# Structure: carry and parameters per kind, the paper's ESO + PD unchanged
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", registry.known("observer"))
def test_carry_and_parameters_follow_the_kinds(name):
    case = _observer_case(name, _default(registry.observer_kind(name)))
    s = sampled_structure(case, Ts=1e-4, actuator=PAPER.actuator)
    cont = param_names(structure_of(case, PAPER.reference, PAPER.horizon, PAPER.tolerances, PAPER.actuator))
    extra = ("observer.lc1", "observer.lc2", "observer.lc3") if name == "eso" else ()
    assert sampled_param_names(s) == cont + extra
    assert sampled_param_vector(PAPER.plant, case, PAPER.actuator, s).shape == (len(cont + extra),)
    states = case.observer.STATES if case.observer is not None else ()
    assert carry_names(s) == ("x", "v", "z", "ise", "effort", *states, "u_applied", "u_pending", "rate_sq", "t_sat")


def test_the_papers_eso_pd_layout_is_unchanged():
    for case in PAPER.cases:
        if isinstance(case.observer, ESO):
            s = sampled_structure(case, Ts=1e-4, discretisation="zoh" if case.observer.linear else "euler")
            assert sampled_param_names(s) == SAMPLED_PARAM_NAMES and carry_names(s) == CARRY_NAMES
    assert CARRY_NAMES == ("x", "v", "z", "ise", "effort", "xhat", "vhat", "dhat", "u_applied", "u_pending",
                           "rate_sq", "t_sat")


def test_a_controller_state_rides_in_the_carry_and_integrates_by_forward_euler():
    """PID's ξ: carried after the observer's states; ξ[k+1] = ξ[k] + Ts·(x_r − x̂) with the
    feedforward kind's x̂ = y (ideal sensor: the plant's x), so ξ at the end is Σ Ts·e[k]."""
    case = Case("pid", PID(), StribeckFeedforward())
    s = sampled_structure(case, Ts=1e-3)
    assert carry_names(s)[5:7] == ("controller.xi", "u_applied")
    hz = Horizon(0.2, 1e-3)
    res = simulate_sampled(PAPER.plant, PAPER.reference, case, Ts=1e-3, horizon=hz, compiled=False)
    # u[k] − the terms without ξ is ki·ξ[k]
    pid, m = case.controller, case.controller.m
    t = ca.SX.sym("t")
    ar = ca.Function("ar", [t], [derivatives(PAPER.reference, t)[2]]).map(res.t.size)(res.t[None, :])
    ar = np.asarray(ar).ravel()
    e = res.xr - res.x
    xi = (res.u - m * ar - pid.kp * e - pid.kd * (res.vr - res.v) - res.Fhat) / pid.ki
    np.testing.assert_allclose(xi[1:-1], np.cumsum(1e-3 * e)[:-2], rtol=1e-9, atol=1e-13)
    assert np.ptp(xi) > 1e-4


# ---------------------------------------------------------------------------------------------
# Conformance: sampled = continuous as Ts -> 0
# ---------------------------------------------------------------------------------------------
#: The sampled closed loop (ideal sensor, no noise, no delay, the paper's plant, reference and PD
#: over 2 s) against the continuous loop (CVODES at rtol 1e-10, three orders below the smallest
#: difference measured, 2.5e-7 of the RMS): |RMS_sampled − RMS_continuous| at Ts, Ts/2, Ts/4 must fall at an observed
#: order in [MIN_ORDER, MAX_ORDER], monotonically, and at the finest Ts be below REL_BOUND of the
#: continuous RMS. The loop is first order in Ts (the torque is held over a sample and the
#: observer's and the controller's steps are forward Euler unless a kind declares better):
#: measured 1.00 for eso, none, ladrc, smo (without rejection, below) and the controllers pd,
#: npd, pid, ladrc, 1.003 feedforward, 1.36 lugre, 1.20 dob, 0.99 the user example; 0.8 leaves room for what is not yet asymptotic,
#: 1.5 catches a pre-asymptotic ladder that only looks fast.
CONFORMANCE_HORIZON = Horizon(2.0, 4e-4)
MIN_ORDER, MAX_ORDER, REL_BOUND = 0.8, 1.5, 0.05
#: The ladder's first Ts [s] per kind (default 4e-4: the brief's 4e-4, 2e-4, 1e-4), from the
#: largest at which the loop is in its first-order regime, measured: the DOB loop (g = 100, gv =
#: 500 rad/s) diverges at 4e-4 s and at 2e-4 s its RMS is 3x the continuous one; the LuGre
#: copy's exact step shows order 0.62 over 4e-4..1e-4 s, 1.36 from 1e-4 s down; the smo's own
#: stability(Ts) (Jury's criterion in its boundary layer) fails at 2e-4 s.
TS0 = {"dob": 5e-5, "lugre": 1e-4, "smo": 1e-4}


def _rms_differences(case, steps) -> np.ndarray:
    tol = dataclasses.replace(PAPER.tolerances, rtol=1e-10, atol=1e-12)
    rms_c = simulate(PAPER.plant, PAPER.reference, case, horizon=CONFORMANCE_HORIZON, tol=tol).metrics["rms_rad"]
    d = [simulate_sampled(PAPER.plant, PAPER.reference, case, Ts=Ts, horizon=CONFORMANCE_HORIZON,
                          compiled=False).metrics["rms_rad"] - rms_c for Ts in steps]
    return np.abs(d) / rms_c


def _check_converges(case, Ts0: float):
    steps = np.array([Ts0, Ts0 / 2, Ts0 / 4])
    d = _rms_differences(case, steps)
    order = np.polyfit(np.log(steps), np.log(d), 1)[0]
    assert np.all(np.diff(d) < 0) and MIN_ORDER <= order <= MAX_ORDER, (d, order)
    assert d[-1] < REL_BOUND, d


@pytest.mark.parametrize("name", registry.known("observer"))
def test_sampled_loop_converges_to_the_continuous_loop_for_every_observer_kind(name):
    # smo with rejection: see the xfail below; its estimates x̂, v̂ still close the loop
    _check_converges(_observer_case(name, _default(registry.observer_kind(name)), rejection=False if name == "smo"
                                    else None), TS0.get(name, 4e-4))


@pytest.mark.parametrize("name", registry.known("controller"))
def test_sampled_loop_converges_to_the_continuous_loop_for_every_controller_kind(name):
    ctrl = _default(registry.controller_kind(name))
    if "rejection" in {f.name for f in dataclasses.fields(ctrl)}:
        ctrl = dataclasses.replace(ctrl, rejection=True)
    _check_converges(Case(name, ctrl, PAPER.observers["linear"]), 4e-4)


def test_the_user_example_converges_in_the_sampled_loop(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE))
    _check_converges(_observer_case("user", _default(registry.observer_kind("observer:GaussMarkov"))), 4e-4)


@pytest.mark.xfail(strict=True, reason="measured: with rejection the super-twisting F̂ (a boundary layer of eps = 2e-6 "
                                       "rad, stiffness m·1.1·L/eps on the plant) saturates at m·1.1·L in the sampled "
                                       "loop down to Ts = 5e-6 s (bounded from 1e-6 s on, over 0.1 s); eps = 1e-3 "
                                       "converges. Its stability(Ts) checks the observer alone")
def test_smo_with_rejection_converges_in_the_sampled_loop():
    _check_converges(_observer_case("smo", _default(SuperTwisting)), 1e-4)


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------
def test_zoh_is_the_esos_only():
    case = _observer_case("dob", DOB())
    with pytest.raises(ConfigError, match=r"case 'dob': sampling.discretisation = 'zoh' is the ESO's current "
                                          r"observer; observer kind 'dob' steps with its own step"):
        simulate_sampled(PAPER.plant, PAPER.reference, case, Ts=1e-4, horizon=SHORT, discretisation="zoh")
    # a stateless kind has no step to discretise: zoh changes nothing, as for "none"
    ff = Case("ff", PID(), StribeckFeedforward())
    a, b = (simulate_sampled(PAPER.plant, PAPER.reference, ff, Ts=1e-4, horizon=SHORT, discretisation=d, compiled=False)
            for d in ("euler", "zoh"))
    np.testing.assert_array_equal(a.x, b.x)


def test_an_unstable_step_is_refused_naming_the_kind():
    case = _observer_case("dob", DOB(g=1e4, gv=500.0))
    with pytest.raises(ConfigError, match=r"sampling.Ts = 0.001 s: observer kind 'dob' is unstable: at Ts = 0.001 s "
                                          r"the DOB's Euler step is unstable"):
        simulate_sampled(PAPER.plant, PAPER.reference, case, Ts=1e-3, horizon=SHORT)


def test_lugre_copys_step_is_the_exact_solution_over_a_held_sample():
    """The LuGre copy's sampled step against scipy's DOP853 (rtol 1e-12) of dẑ/dt = v − σ0|v|/F(v)·ẑ
    − k·(y − x_r) with v, y, x_r held; F(v) typed in from eq. (3). Cases: rest (v = 0), αTs below
    and above the series switch (1e-4), the 1 kHz drive at |v| = 2 rad/s where forward Euler's
    factor 1 − αTs = −1.5 diverges, and αTs = 50."""
    from scipy.integrate import solve_ivp

    from frictionlab.observers.lugre_known import LuGreKnown

    fr = PAPER.plant.friction
    obs = LuGreKnown.known(fr, k=3.0)
    xh, y, Ts, v, xr = (ca.SX.sym(n) for n in ("xhat", "y", "Ts", "v", "xr"))
    step = ca.Function("step", [xh, y, Ts, v, xr], [obs.step(ca.vertcat(xh), y, 0, ca.DM(obs.vector()), Ts,
                                                             SimpleNamespace(v=v, xr=xr, x=0, vr=0, ar=0))])
    F = lambda vv: fr.Fc + (fr.Fs - fr.Fc) * np.exp(-(vv / fr.vs) ** 2)      # noqa: E731
    alpha = lambda vv: fr.sigma0 * abs(vv) / F(vv)                           # noqa: E731
    slow = lambda x: x * fr.Fs / (fr.sigma0 * 1e-3)    # noqa: E731  |v| with αTs ≈ x at 1 kHz (F(v) ≈ Fs)
    cases = [(0.0, 1e-3), (slow(0.99e-4), 1e-3), (-slow(1.01e-4), 1e-3), (2.0, 1e-3), (-0.7, 1e-4),
             (2.0, 50.0 / alpha(2.0))]
    for vv, T in cases:
        for z0, yy, r in ((4e-4, 0.01, 0.0105), (-1e-3, 0.0, 0.0)):
            w = vv - obs.k * (yy - r)
            ref = solve_ivp(lambda t, z: w - alpha(vv) * z, (0, T), [z0], method="DOP853", rtol=1e-12, atol=1e-16).y[0, -1]
            got = float(step(z0, yy, T, vv, r))
            assert abs(got - ref) <= 1e-10 * max(abs(ref), abs(z0), abs(w) * T), (vv, T, z0, got, ref)
    # stable where forward Euler is not: |∂ẑ⁺/∂ẑ| < 1 at 1 kHz and |v| = 2 rad/s, and no sampled bound
    assert 1 - alpha(2.0) * 1e-3 < -1
    d = ca.Function("d", [xh, y, Ts, v, xr], [ca.jacobian(step(xh, y, Ts, v, xr), xh)])
    assert 0 < float(d(0.0, 0.0, 1e-3, 2.0, 0.0)) < 1 and obs.stability(1e-3) is None and obs.stability(1.0) is None


# ---------------------------------------------------------------------------------------------
# Tuning: the sampled objective and the held-out sampled validation of a user's kind
# ---------------------------------------------------------------------------------------------
SAMPLING = "\n[horizon]\nt_end = 2.0\n\n[sampling]\nTs = 1e-4\nencoder_counts = 65536\nnoise_std = 1e-5\nseed = 7\n"


def test_tune_runs_the_user_examples_sampled_loop(tmp_path):
    """`frictionlab tune` on examples/user_observer/scenario.toml with a [sampling] table: CMA-ES
    on the sampled objective, and every held-out sampled run (the 10 kHz loop, the noise seeds)
    a number before and after (they were null before the sampled loop read the interface)."""
    path = tmp_path / "scenario.toml"
    path.write_text((EXAMPLE / "scenario.toml").read_text() + SAMPLING)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "src"), str(EXAMPLE)]))
    out = subprocess.run([sys.executable, "-m", "frictionlab.cli", "tune", str(path), "--case", "user",
                          "--max-evals", "12", "--noise-seeds", "1", "--json"],
                         env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode in (0, EXIT_NOT_IMPROVED), out.stderr   # a tiny budget may not improve
    row = json.loads(out.stdout.strip().splitlines()[-1])
    assert row["method"] == "cmaes" and row["objective"] == "sampled"
    assert list(row["params"]) == ["observers.gm.w", "observers.gm.tau", "controllers.pd.kp", "controllers.pd.kd"]
    sampled = {k: v for k, v in row["validation"].items() if k.startswith(("sampled_", "noise_seed_"))}
    assert len(sampled) == 9
    for name, v in sampled.items():
        assert isinstance(v["before"], float) and isinstance(v["after"], float) and v["before"] > 0, (name, v)
    # the scenario's own loop (10 kHz, 2^16 counts, 1e-5 rad noise) and the noise-free 10 kHz run agree
    assert row["validation"]["sampled_10kHz_2^16"]["before"] == pytest.approx(row["rms_before_rad"], rel=0.01)


def test_the_sampling_study_takes_any_observer_kind():
    """A dob case in the sampling study: zoh asked, the row says its own (Euler) step ran; a rate
    its stability(Ts) refuses is an "unstable" row, not an exception."""
    from frictionlab.sampled.study import run_sampling_study

    sc = scenario.parse(scenario.preset_text("paper") + '\n[observers.d]\nkind = "dob"\ng = 1500.0\n'
                        '[[cases]]\nname = "dob"\nobserver = "d"\ncontroller = "pd"\nrejection = true\n')
    rows = run_sampling_study(sc, rates_hz=(10000, 500), counts=(None,), cases=("dob", "pd_lin_rej"),
                              discretisation="zoh", t_end=0.05, continuous=False, compiled=False)
    by = {(r["case"], r["rate_hz"]): r for r in rows}
    assert by["dob", 10000]["status"] == "ok" and by["dob", 10000]["discretisation"] == "euler"
    assert by["dob", 10000]["observer"] == "dob" and np.isfinite(by["dob", 10000]["rms_rad"])
    assert by["dob", 500]["status"].startswith("unstable: sampling.Ts = 0.002 s: observer kind 'dob'")
    assert by["pd_lin_rej", 10000]["discretisation"] == "zoh"
