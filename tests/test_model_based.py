"""Model-based LuGre compensation with known parameters (Canudas de Wit et al. 1995)."""

import numpy as np
import pytest

from frictionlab.errors import ConfigError
from frictionlab.integrate import Horizon, Tolerances
from frictionlab.loop.closed import simulate
from frictionlab.model.actuator import Actuator
from frictionlab.observers.lugre_known import LuGreObserver, lugre_observer_function
from frictionlab.ocp.ladder import model_based_case


def test_known_model_without_injection_cancels_friction_exactly(paper):
    """k = 0 and ẑ(0) = z(0): the observer is a copy of the bristle dynamics fed by the true v,
    so ẑ ≡ z, F̂ ≡ F, and with the feedforward the error obeys m ë + kd ė + kp e = 0 from rest:
    e ≡ 0 up to the integrator's tolerance."""
    case = model_based_case("mb", paper.plant.friction, k=0.0, m=paper.plant.m)
    tol = Tolerances(rtol=1e-9, atol=1e-11)
    res = simulate(paper.plant, paper.reference, case, horizon=Horizon(5.0, 1e-3), tol=tol)
    # F̂ − F is the difference of two integrations of the same ODE: bounded by ~atol·Fs (1e-11·0.39)
    # amplified by the loop; 1e-7 N·m is 1e-6 of the friction level.
    assert np.max(np.abs(res.Fhat - res.F)) < 1e-7
    assert res.metrics["rms_rad"] < 1e-7


def test_injection_changes_the_estimate_but_stays_bounded(paper):
    # From matching initial conditions the injection −k·e can only pull ẑ away from z: with
    # k = 10 the estimate errs by up to 0.091 N·m and the RMS error is 2.57e-3 rad over 5 s
    # (measured; k = 0 gives 5e-16 N·m and 1.6e-8 rad). Bands of ±5 % (the preset-level default
    # tolerances resolve both to < 1e-4 relative): a sign error or a factor 2 in k leaves them.
    case = model_based_case("mb", paper.plant.friction, k=10.0, m=paper.plant.m)
    res = simulate(paper.plant, paper.reference, case, horizon=Horizon(5.0, 1e-3))
    assert np.all(np.isfinite(res.Fhat))
    assert np.max(np.abs(res.Fhat)) < 2 * paper.plant.friction.Fs
    assert np.max(np.abs(res.Fhat - res.F)) == pytest.approx(0.09099, rel=0.05)
    assert res.metrics["rms_rad"] == pytest.approx(2.5675e-3, rel=0.05)
    # the result's z is the plant's bristle state (not the observer's ẑ): F is its LuGre torque
    fr = paper.plant.friction
    g = fr.Fc + (fr.Fs - fr.Fc) * np.exp(-(res.v / fr.vs) ** 2)
    zdot = res.v - fr.sigma0 * np.abs(res.v) * res.z / g
    np.testing.assert_allclose(res.F, fr.sigma0 * res.z + fr.sigma1 * zdot + fr.sigma2 * res.v, rtol=1e-9, atol=1e-12)


def test_saturation_is_applied(paper):
    case = model_based_case("mb", paper.plant.friction, k=1.0, m=paper.plant.m)
    res = simulate(paper.plant, paper.reference, case, horizon=Horizon(3.0, 1e-3),
                               actuator=Actuator(u_max=0.3))
    assert np.max(np.abs(res.u)) <= 0.3 + 1e-12
    # and the limit binds (on 2389 of the 3001 samples, measured): the clip is exercised
    assert np.sum(np.abs(res.u) >= 0.3 - 1e-12) > 1000


def test_observer_function_is_named():
    f = lugre_observer_function(LuGreObserver())
    assert f.name() == "lugre_observer" and f.name_in() == ["zhat", "v", "e"]
    zdot, fhat = f(0.0, 0.0, 0.0)
    assert float(zdot) == 0.0 and float(fhat) == 0.0


@pytest.mark.parametrize("kw, field", [({"kp": 0.0}, "kp"), ({"kd": -1.0}, "kd"), ({"feedforward": 1}, "feedforward")])
def test_bad_case_parameters(kw, field):
    with pytest.raises(ConfigError, match=field):
        model_based_case("mb", LuGreObserver().friction, **kw)


def test_bad_observer_gain():
    with pytest.raises(ConfigError, match="k"):
        LuGreObserver(k=-1.0)


def test_rate_limit_is_applied(paper):
    """Under |du/dt| <= 2 N·m/s the applied torque's slope on the 1 ms grid never exceeds the limit
    and its peak never exceeds u_max (0.1 % slack, the limits' tolerance everywhere: the applied
    torque is an integrated state, 1.6e-8 N·m over u_max measured), and the loop changes."""
    case = model_based_case("mb", paper.plant.friction, k=1.0, m=paper.plant.m)
    hz = Horizon(3.0, 1e-3)
    free = simulate(paper.plant, paper.reference, case, horizon=hz, actuator=Actuator(u_max=0.4))
    lim = simulate(paper.plant, paper.reference, case, horizon=hz, actuator=Actuator(u_max=0.4, rate_max=2.0))
    slope = np.abs(np.diff(lim.u) / np.diff(lim.t))
    assert np.max(slope) <= 2.0 * (1 + 1e-3)
    assert np.max(np.abs(lim.u)) <= 0.4 * (1 + 1e-3)
    # The unlimited loop needs more than 2 N·m/s somewhere (else the test would not test the limit).
    assert np.max(np.abs(np.diff(free.u) / np.diff(free.t))) > 4.0
    assert lim.metrics["rms_rad"] != pytest.approx(free.metrics["rms_rad"], rel=1e-3)
