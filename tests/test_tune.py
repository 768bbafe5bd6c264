"""Tuning: constraints against polynomial roots, the parameter space, bad input, the tuned TOML,
and the adjoint gradient against central finite differences."""

import dataclasses
import json
import tomllib

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from frictionlab import scenario
from frictionlab.cli import main
from frictionlab.errors import ConfigError
from frictionlab.loop.closed import simulate
from frictionlab.tuning import constraints as cons
from frictionlab.tuning import space as sp
from frictionlab.tuning.draws import plant_draws
from frictionlab.tuning.objective import Problem, built
from frictionlab.tuning.toml_out import dumps, tuned_toml
from frictionlab.tuning.tune import gradient_check


def short(paper, t_end=2.5, rtol=None, atol=None):
    """The paper preset over a shorter horizon (the reference is still accelerating: no reversal)."""
    txt = paper.source.replace("t_end = 20.0", f"t_end = {t_end}")
    if rtol:
        txt = txt.replace("rtol = 1e-7", f"rtol = {rtol}").replace("atol = 1e-9", f"atol = {atol}")
    return txt


# --- constraints: the inequalities against numpy's roots -------------------------------------

gains = st.tuples(st.floats(-1.0, 3.0), st.floats(0.0, 5.0), st.floats(0.0, 5.5), st.floats(0.2, 1.0),
                  st.floats(-4.0, -1.0))


@given(gains)
def test_continuous_margin_matches_roots(g):
    l1, l2, l3, a, eps = 10 ** g[0], 10 ** g[1], 10 ** g[2], g[3], 10 ** g[4]
    po = np.array([l1, l2, l3, a, eps, 0.0025])
    s = cons.poles(po)
    ok = np.all(np.asarray(cons.continuous_margin(po)).ravel() > 0)
    margin = -np.max(s.real)
    if abs(margin - cons.DECAY_MARGIN) > 1e-6 * max(1.0, np.max(np.abs(s))):  # not on the boundary
        assert ok == (margin > cons.DECAY_MARGIN)


@given(gains, st.sampled_from([1e-4, 1e-3]))
def test_euler_margin_matches_roots(g, Ts):
    l1, l2, l3, a, eps = 10 ** g[0], 10 ** g[1], 10 ** g[2], g[3], 10 ** g[4]
    po = np.array([l1, l2, l3, a, eps, 0.0025])
    z = np.abs(1 + cons.TS_MARGIN * Ts * cons.poles(po))
    ok = np.all(np.asarray(cons.euler_margin(po, Ts)).ravel() > 0)
    if abs(np.max(z) - 1) > 1e-6:
        assert ok == (np.max(z) < 1)


def test_paper_gains_satisfy_the_constraints(paper):
    po = paper.observers["nonlinear"].vector()
    assert np.all(np.asarray(cons.observer_constraints(po, 1e-4)).ravel() > 0)
    # l1·l2 < l3: stable in fal's linear zone (k ≈ 21.5) but not at slope 1, so rejected.
    bad = np.array([1.2, 490.0, 11000.0, 1 / 3, 0.01, 0.0025])
    assert np.all(np.asarray(cons.continuous_margin(bad)).ravel() > 0)
    assert not np.all(np.asarray(cons.observer_constraints(bad, None)).ravel() > 0)


# --- the parameter space ---------------------------------------------------------------------

def test_bandwidth_map_places_the_poles(paper):
    case = paper.case("npd_nl_rej")
    space = sp.make_space(tomllib.loads(paper.source), case, "npd_nl_rej", None, bandwidth=True)
    wo, wc = 40.0, 25.0
    new = sp.apply(case, space, np.log([wo, wc]))
    o, c = new.observer, new.controller
    assert np.allclose(np.roots([1, o.l1, o.l2, o.l3]), -wo, rtol=1e-4)       # triple pole at −ω_o
    k = c.eps ** (c.a - 1)                                                       # fal's linear-zone slope
    assert np.allclose(np.roots([c.m, c.kd, c.kp * k]), -wc, rtol=1e-6)        # double pole at −ω_c


def test_default_space_and_bounds(paper):
    case = paper.case("npd_nl_rej")
    space = sp.make_space(tomllib.loads(paper.source), case, "npd_nl_rej", None, bandwidth=False)
    assert space.names == ("observers.nonlinear.l1", "observers.nonlinear.l2", "observers.nonlinear.l3",
                           "controllers.npd.kp", "controllers.npd.kd")
    assert np.allclose(np.exp(space.theta0), [5, 500, 1000, 2, 0.015])
    assert np.allclose(np.array(space.upper) - space.theta0, np.log(sp.BOUND_FACTOR))
    sa = sp.make_space(tomllib.loads(paper.source), case, "npd_nl_rej", "controllers.npd.a,observers.nonlinear.eps",
                       bandwidth=False)
    assert np.exp(sa.upper[0]) == pytest.approx(1.0)            # a <= 1


@pytest.mark.parametrize("params, words", [
    ("observers.nonlinear.l9", "unknown parameter path"),
    ("observers.missing.l1", "unknown parameter path"),
    ("controllers.npd.m", "cannot be tuned"),
    ("controllers.npd.feedforward", "cannot be tuned"),
    ("controllers.npd.rejection", "cannot be tuned"),
    ("friction.Fc", "not a parameter path"),
    ("plant.m.x", "cannot be tuned"),
    ("controllers.pd.kp", "not used by case"),
    ("observers.nonlinear.l1,observers.nonlinear.l1", "twice"),
])
def test_bad_params(paper, params, words):
    case = paper.case("npd_nl_rej")
    with pytest.raises(ConfigError, match=words):
        sp.make_space(tomllib.loads(paper.source), case, "npd_nl_rej", params, bandwidth=False)


@pytest.mark.parametrize("argv, words", [
    (["--case", "npd_nl_rej", "--params", "controllers.npd.feedforward"], "cannot be tuned"),
    (["--case", "npd_nl_rej", "--params", "observers.nonlinear.zeta"], "unknown parameter path"),
    (["--case", "npd_nl_rej", "--robust", "0"], "--robust = 0"),
    (["--case", "npd_nl_rej", "--robust", "-3"], "--robust = -3"),
    (["--case", "no_such_case"], "no_such_case"),
    (["--case", "npd_nl_rej", "--bandwidth", "--params", "controllers.npd.kp"], "--bandwidth"),
])
def test_cli_bad_input(capsys, argv, words):
    assert main(["tune", "paper", *argv]) == 2
    err = capsys.readouterr().err
    assert "frictionlab tune: error" in err and words in err


def test_friction_draws_are_seeded_and_valid(paper):
    ranges = {f"friction.{k}": (-0.3, 0.3) for k in ("Fc", "Fs", "sigma0", "sigma1", "vs")}
    a = plant_draws(paper.plant, 16, 3, ranges)
    assert a == plant_draws(paper.plant, 16, 3, ranges)
    assert a != plant_draws(paper.plant, 16, 4, ranges)
    for fr in (p.friction for p in a):
        assert fr.Fc <= fr.Fs
        for k in ("Fc", "Fs", "sigma0", "sigma1", "vs"):
            assert 0.7 <= getattr(fr, k) / getattr(paper.plant.friction, k) <= 1.3


# --- the tuned TOML ---------------------------------------------------------------------------

def test_toml_round_trip(paper):
    again = scenario.parse(dumps(tomllib.loads(paper.source)))
    for f in dataclasses.fields(paper):
        if f.name != "source":
            assert getattr(again, f.name) == getattr(paper, f.name), f.name


def test_tuned_toml_sets_only_the_tuned_case(paper):
    text = tuned_toml(paper.source, "npd_nl_rej", {"observers.nonlinear.l1": 7.5, "controllers.npd.kp": 3.25})
    sc = scenario.parse(text)
    tuned = sc.case("npd_nl_rej")
    assert tuned.observer.l1 == 7.5 and tuned.controller.kp == 3.25 and tuned.observer.l2 == 500.0
    # pd_nl_rej shares observers.nonlinear: it keeps the paper's gains (a copy was tuned).
    assert sc.case("pd_nl_rej").observer == paper.case("pd_nl_rej").observer
    assert [c.name for c in sc.cases] == [c.name for c in paper.cases]


# --- gradients --------------------------------------------------------------------------------

def test_parametric_loop_matches_simulate(paper):
    """The tuner's loop and `simulate` integrate the same ODE: ISE agrees to the tolerance."""
    txt = short(paper, 5.0)
    sc = scenario.parse(txt)
    _, case, space, fs, _ = built(Problem(txt, "npd_nl_rej"))
    res = simulate(sc.plant, sc.reference, case, horizon=sc.horizon, tol=sc.tolerances)
    J = float(fs[0](space.theta0))
    # rtol 1e-7 on the states; the ISE is a small difference of trajectories: 1e-4 relative.
    assert np.sqrt(J) == pytest.approx(res.metrics["rms_rad"], rel=1e-4)


def test_adjoint_gradient_matches_central_differences(paper):
    """Five gains at a smooth point (2.5 s: the axis breaks away once and never reverses).

    CVODES at rtol 1e-10: the integration error in J is ~1e-10 relative, divided by the FD step
    1e-4 gives ~1e-6 relative noise; the O(h²) truncation is ~1e-8. 1e-2 leaves room for the
    adjoint's own interpolation error (measured max 1.7e-3)."""
    txt = short(paper, 2.5, rtol=1e-10, atol=1e-12)
    problem = Problem(txt, "npd_nl_rej")
    _, _, space, _, _ = built(problem)
    check = gradient_check(problem, space.theta0, h=1e-4)
    assert len(check["adjoint"]) == 5
    assert check["max_relative"] < 1e-2, check


def test_forward_and_adjoint_sensitivities_agree(paper):
    """casadi#4383: forward sensitivities with >= 3 directions at once were wrong in 3.8.2. Here
    five directions at once are checked against one direction at a time (same method: to
    round-off of the sensitivity tolerances) and against the adjoint gradient (a different
    method: to 1e-2 of the largest component, cf. the FD test's budget)."""
    txt = short(paper, 2.5, rtol=1e-10, atol=1e-12)
    _, _, space, fs, fgs = built(Problem(txt, "npd_nl_rej"))
    th0, F = space.theta0, fs[0]
    J0 = F(th0)
    batch = np.asarray(F.forward(5)(th0, J0, ca.DM.eye(5))).ravel()
    single = np.array([float(F.forward(1)(th0, J0, ca.DM.eye(5)[:, k])) for k in range(5)])
    adjoint = np.asarray(fgs[0](th0)[1]).ravel()
    scale = np.max(np.abs(adjoint))
    assert np.max(np.abs(batch - single)) / scale < 1e-6
    assert np.max(np.abs(batch - adjoint)) / scale < 1e-2


def test_cli_tune_writes_a_scenario_simulate_reproduces(tmp_path, capsys, paper):
    src = tmp_path / "short.toml"
    src.write_text(short(paper, 2.0))
    out = tmp_path / "tuned.toml"
    assert main(["tune", str(src), "--case", "npd_nl_rej", "--starts", "1", "--max-iter", "2",
                 "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    for key in ("status", "params", "rms_before_rad", "rms_after_rad", "validation", "gradient_check",
                "iterations", "wall_s"):
        assert key in s
    assert set(s["params"]) >= {"observers.nonlinear.l1", "controllers.npd.kd"}
    assert all(set(v) == {"before", "after"} for v in s["validation"].values())
    assert s["rms_after_rad"] <= s["rms_before_rad"] * (1 + 1e-9)   # the start is among the candidates
    assert "case 'npd_nl_rej', nominal plant." in out.read_text()      # the header: no friction draws
    assert main(["simulate", str(out), "--case", "npd_nl_rej", "--json"]) == 0
    rms = json.loads(capsys.readouterr().out.splitlines()[-1])["rms_rad"]
    assert rms == pytest.approx(s["rms_after_rad"], rel=1e-12)


@given(st.floats(-2.0, 3.0), st.floats(-5.0, 0.0), st.floats(0.2, 1.0), st.sampled_from([1e-4, 1e-3]))
def test_controller_margin_matches_roots(lkp, lkd, a, Ts):
    kp, kd, eps, m = 10**lkp, 10**lkd, 0.01, 0.0025
    s = np.roots([m, kd, kp * eps ** (a - 1)])
    z = np.abs(1 + cons.TS_MARGIN * Ts * s)
    ok = np.all(np.asarray(cons.controller_margin([kp, kd, a, eps, m], Ts)).ravel() > 0)
    if abs(np.max(z) - 1) > 1e-6:
        assert ok == (np.max(z) < 1)


def test_bandwidth_tune_reports_knobs_and_gains(paper):
    from frictionlab.tuning import tune

    r = tune(scenario.parse(short(paper, 1.5)), "npd_nl_rej", bandwidth=True, starts=1, max_iter=1)
    s = r.summary()
    assert {"bandwidth.w_o", "bandwidth.w_c", "observers.nonlinear.l3", "controllers.npd.kp"} <= set(s["params"])
    wo = s["params"]["bandwidth.w_o"]["after"]
    assert s["params"]["observers.nonlinear.l3"]["after"] == pytest.approx(wo**3, rel=1e-9)
    assert s["params"]["observers.nonlinear.l3"]["before"] == 1000.0   # the scenario's value
    tuned = scenario.parse(r.toml).case("npd_nl_rej")
    assert tuned.observer.l1 == pytest.approx(3 * wo, rel=1e-9)


def test_report_section(paper):
    from frictionlab.tuning.report import report_section

    sc = scenario.parse(short(paper, 1.5))
    better = dataclasses.replace(sc.case("npd_nl_rej"), controller=dataclasses.replace(
        sc.case("npd_nl_rej").controller, kp=4.0))
    md, (fig, axes), rows = report_section(sc, "npd_nl_rej", {"kp x2": better}, draws=2, workers=1, bound_rms=1e-6)
    assert md.startswith("## Tuned gains") and "| kp x2 |" in md and "best bandwidth" in md
    assert [r["gains"] for r in rows][:3] == ["paper", "kp x2", "best bandwidth"]
    # The paper row is the scenario's own case, simulated independently here.
    ref = simulate(sc.plant, sc.reference, sc.case("npd_nl_rej"), horizon=sc.horizon, tol=sc.tolerances)
    assert rows[0]["rms_nominal_rad"] == pytest.approx(ref.metrics["rms_rad"], rel=1e-12)
    assert len(axes) == 2
    # the table's RMS columns are the rows' values in mrad
    for r in rows[:2]:
        cells = [c.strip() for c in next(ln for ln in md.splitlines() if ln.startswith(f"| {r['gains']} |")).split("|")]
        assert cells[3:6] == [f"{1e3 * r[k]:.3f}" for k in ("rms_nominal_rad", "rms_draws_mean_rad", "rms_draws_worst_rad")]


def test_draws_follow_a_robustness_preset_when_it_ships(paper):
    """With the sweep preset's ranges (±50 % friction, ±20 % m) the plant's m moves too."""
    ranges = {"friction.Fc": (-0.5, 0.5), "friction.Fs": (-0.5, 0.5), "plant.m": (-0.2, 0.2)}
    ps = plant_draws(paper.plant, 32, 1, ranges)
    ms = np.array([p.m for p in ps]) / paper.plant.m
    assert 0.8 <= ms.min() < 0.95 and 1.05 < ms.max() <= 1.2
    assert all(p.friction.sigma0 == paper.plant.friction.sigma0 for p in ps)


@pytest.mark.slow
def test_stick_slip_events_make_J_piecewise_smooth(paper):
    """Measured on the paper's 20 s run (docs/tune.md, scripts/bench_tune.py): along l1 below the
    paper's value J is smooth and the adjoint matches secants; just above it a stick-slip event
    moves J by more than 5 % within a 0.05 % change of l1, which no derivative at either end
    predicts."""
    problem = Problem(paper.source, "npd_nl_rej", "observers.nonlinear.l1")
    _, _, space, _, fgs = built(problem)
    th0 = space.theta0[0]
    smooth = [(d, *map(float, fgs[0](th0 + d))) for d in (-0.0100, -0.0095, -0.0090)]
    for (d1, J1, G1), (d2, J2, G2) in zip(smooth, smooth[1:]):
        assert (J2 - J1) / (d2 - d1) == pytest.approx(0.5 * (G1 + G2), rel=0.1)
    event = [(d, float(fgs[0](th0 + d)[0])) for d in np.arange(0.0, 0.0031, 0.0005)]
    steps = [abs(J2 - J1) / J1 for (_, J1), (_, J2) in zip(event, event[1:])]
    assert max(steps) > 0.05, event


def test_gradient_checks_relative_difference_is_the_difference_over_the_finite_difference(paper):
    """``relative`` = |adjoint − fd| / max(|fd|, 1e-3·max|fd|), recomputed from the check's own
    returned vectors (a product for the quotient reads as a tiny relative error)."""
    problem = Problem(short(paper, 0.5), "npd_nl_rej")
    _, _, space, _, _ = built(problem)
    check = gradient_check(problem, space.theta0, h=1e-4)
    G, fd = np.array(check["adjoint"]), np.array(check["finite_difference"])
    want = np.abs(G - fd) / np.maximum(np.abs(fd), 1e-3 * np.max(np.abs(fd)))
    np.testing.assert_allclose(check["relative"], want, rtol=1e-12)
    assert check["max_relative"] == pytest.approx(float(np.max(want)), rel=1e-12)


def test_ipopts_objective_callback_evaluates_the_iterates_it_is_given(paper, monkeypatch):
    """Every J the multistart's objective callback asks for is at Ipopt's own iterate (a finite
    θ of the space's size inside its box), and the start ends with an ordinary Ipopt status."""
    from frictionlab.tuning import optimise as op
    from frictionlab.tuning.objective import Evaluator

    problem = Problem(short(paper, 0.5), "npd_nl_rej")
    _, case, space, _, _ = built(problem)
    with Evaluator(problem) as ev:
        seen, real = [], ev.value

        def value(theta):
            seen.append(np.array(theta, dtype=float))
            return real(theta)

        monkeypatch.setattr(ev, "value", value)
        J0 = real(space.theta0)
        runs = op.multistart(ev, space, case, op.Options(starts=1, max_iter=3, Ts=None), scale=J0)
        assert ev.n_gradient > 0 and ev.wall_gradient > 0     # the time a gradient took is counted
    assert len(seen) >= 2 and all(t.shape == (5,) and np.all(np.isfinite(t)) for t in seen)
    assert all(np.all(t >= np.array(space.lower) - 1e-9) and np.all(t <= np.array(space.upper) + 1e-9) for t in seen)
    assert runs[0].status in ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded"), runs[0].status
