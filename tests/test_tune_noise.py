"""The optional noise-sensitivity term (--noise-weight): W × the sampled loop's mean square
error with the scenario's [sampling] noise, its finite-difference gradient, and its bad input."""

import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.errors import ConfigError
from frictionlab.sampled.loop import simulate_scenario_case
from frictionlab.tuning import noise
from frictionlab.tuning.objective import Evaluator, Problem, built
from frictionlab.tuning.tune import tune

SAMPLING = "\n[sampling]\nTs = 1e-3\nnoise_std = 2e-4\nseed = 3\n"


@pytest.fixture(scope="module")
def text():
    """The paper preset over 2.5 s (smooth: the axis breaks away once, see test_tune.py), tight
    CVODES tolerances, sampled at 1 kHz with 0.2 mrad of seeded position noise."""
    paper = scenario.load("paper")
    txt = paper.source.replace("t_end = 20.0", "t_end = 2.5").replace("rtol = 1e-7", "rtol = 1e-10")
    return txt.replace("atol = 1e-9", "atol = 1e-12") + SAMPLING


def test_noise_weight_adds_the_sampled_mse(text):
    """J(W) − J(0) = W · rms² of the sampled run `frictionlab simulate` makes (computed here from
    the scenario's own case, not through the tuner's gain mapping)."""
    W = 3.0
    sc = scenario.parse(text)
    rms = simulate_scenario_case(sc, sc.case("npd_nl_rej")).metrics["rms_rad"]
    th0 = built(Problem(text, "npd_nl_rej"))[2].theta0
    with Evaluator(Problem(text, "npd_nl_rej")) as e0, Evaluator(Problem(text, "npd_nl_rej", noise_weight=W)) as e1:
        J0, J1 = e0.value(th0), e1.value(th0)
    assert J1 > J0
    # Both sides are the same sampled run (deterministic with the seed): round-off only.
    assert J1 - J0 == pytest.approx(W * rms**2, rel=1e-9)


def test_noise_weighted_gradient_is_the_adjoint_plus_the_sampled_secant(text):
    """The tuner's gradient with W > 0 = adjoint dJ/dθ + W × the central secant (step 1e-2 in
    log gain) of the sampled run's MSE, the latter recomputed here with the gains set on the
    scenario's case directly (not through the tuner's mapping). Same runs both sides: 1e-9.

    (A finite-difference check of the noise term at a second step is not possible: J_s is
    rugged below 1 % gain changes, see tuning/noise.py, whose figures this run reproduces.)"""
    import dataclasses

    W, h = 2.0, noise.FD_STEP
    problem = Problem(text, "npd_nl_rej", noise_weight=W)
    b = built(problem)
    sc, case, space = b[:3]
    th0 = space.theta0
    adjoint = np.asarray(b.gs[0](th0)).ravel()
    with Evaluator(problem) as ev:
        G = ev.gradient(th0)
    names = [n.rsplit(".", 1)[1] for n in space.names]        # l1, l2, l3, kp, kd
    base = case

    def mse(field, factor):
        obs, ctrl = base.observer, base.controller
        if hasattr(obs, field) and field.startswith("l"):
            obs = dataclasses.replace(obs, **{field: getattr(obs, field) * factor})
        else:
            ctrl = dataclasses.replace(ctrl, **{field: getattr(ctrl, field) * factor})
        c = dataclasses.replace(base, observer=obs, controller=ctrl)
        return simulate_scenario_case(sc, c).metrics["rms_rad"] ** 2

    secant = np.array([(mse(n, np.exp(h)) - mse(n, np.exp(-h))) / (2 * h) for n in names])
    assert np.max(np.abs(secant)) > 0.1 * np.max(np.abs(adjoint))      # the term matters here
    np.testing.assert_allclose(G, adjoint + W * secant, rtol=1e-9, atol=1e-9 * np.max(np.abs(G)))


def test_noise_weight_bad_input(text):
    paper = scenario.load("paper")
    with pytest.raises(ConfigError, match="noise-weight.*sampling"):
        tune(paper, "npd_nl_rej", noise_weight=1.0, starts=1, max_iter=1)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="noise-weight"):
            noise.check(scenario.parse(text), bad)


def test_value_and_gradient_is_the_value_and_the_gradient(text):
    """The combined call gives what value and gradient give apart (same runs: 1e-12), and
    records (θ, J) in the history like value does."""
    problem = Problem(text, "npd_nl_rej", noise_weight=2.0)
    th0 = built(problem)[2].theta0
    with Evaluator(problem) as ev:
        J, G = ev.value_and_gradient(th0)
        assert ev.history[-1][0].tolist() == list(th0) and ev.history[-1][1] == J
    with Evaluator(problem) as ev:
        J1, G1 = ev.value(th0), ev.gradient(th0)
    assert J == pytest.approx(J1, rel=1e-12) and G.shape == G1.shape == th0.shape
    np.testing.assert_allclose(G, G1, rtol=1e-12, atol=0)
