"""Error paths, each provoked: the open-loop observer's per-interval integration failure, the
sampled loop's divergence, and the CLI's OSError path."""

import math
import re

import numpy as np
import pytest

from frictionlab.cli import main
from frictionlab.errors import IntegrationError
from frictionlab.integrate import Horizon, Tolerances
from frictionlab.observers import ESO, observe
from frictionlab.sampled.loop import simulate_sampled


def test_observe_names_the_sample_interval_where_cvodes_failed():
    # Zero input up to t = 0.49 s (the observer stays exactly at rest: a few steps per interval),
    # then y jumps to sin(15) over the interval [0.49, 0.5]: at rtol 1e-12 five steps cannot cross
    # it. The batch call fails; the replay must name that interval and its start time.
    t = np.linspace(0.0, 1.0, 101)
    y = np.where(t < 0.5, 0.0, np.sin(30 * t))
    u = np.where(t < 0.5, 0.0, np.cos(40 * t))
    with pytest.raises(IntegrationError) as info:
        observe(ESO(), t, y, u, tol=Tolerances(rtol=1e-12, atol=1e-14, max_num_steps=5))
    err = info.value
    assert err.case == "observe" and err.time == pytest.approx(0.49, abs=1e-12)
    assert re.search(r"case 'observe': CVODES failed on the sample interval \[0\.49, 0\.5\] s \(CV_TOO_MUCH_WORK\)",
                     str(err)), str(err)
    # the same record integrates with the default step budget
    est = observe(ESO(), t, y, u, tol=Tolerances(rtol=1e-12, atol=1e-14))
    assert np.all(np.isfinite(est["xhat"])) and est["xhat"][49] == 0.0


def test_sampled_loop_divergence_names_case_and_first_bad_sample(paper):
    # RK4 inside the sample with h = Ts = 5 ms is unstable on the bristle mode once the axis
    # slides (relaxation rate σ0|v|/g(v) ~ 1e3 1/s, RK4's limit ~2.8/h = 560 1/s).
    case = paper.case("pd_true")
    Ts = 5e-3
    with pytest.raises(IntegrationError) as info:
        simulate_sampled(paper.plant, paper.reference, case, Ts=Ts, h_max=Ts, horizon=Horizon(3.0, 1e-2))
    err = info.value
    assert err.case == "pd_true" and 0.0 < err.time < 3.0
    k = round(err.time / Ts)
    assert err.time == pytest.approx(k * Ts, abs=1e-12)
    assert f"case 'pd_true': sampled loop diverged near t = {err.time:.6g} s (Ts = 0.005 s)" in str(err)
    # the time is the first non-finite sample: the loop up to the sample before it is finite
    res = simulate_sampled(paper.plant, paper.reference, case, Ts=Ts, h_max=Ts, horizon=Horizon((k - 1) * Ts, Ts))
    assert np.all(np.isfinite(res.x)) and res.t[-1] == pytest.approx((k - 1) * Ts)
    # and the same loop with RK4 steps inside its stability limit stays finite
    ok = simulate_sampled(paper.plant, paper.reference, case, Ts=Ts, horizon=Horizon(3.0, 1e-2))
    assert math.isfinite(ok.metrics["rms_rad"])


def test_cli_oserror_returns_2_and_names_the_path(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    target = blocker / "results"
    code = main(["simulate", "paper", "--case", "pd_true", "--out", str(target)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("frictionlab simulate: error: Not a directory: "), err
    assert repr(str(target)) in err and "Traceback" not in err


def test_open_loop_integration_failure_names_its_case(paper):
    import casadi as ca

    from frictionlab.loop.open_loop import simulate_open_loop

    with pytest.raises(IntegrationError) as info:
        simulate_open_loop(paper.plant, lambda t, x: ca.sin(3 * t) - x[0], {"lin": paper.case("pd_lin").observer},
                           horizon=Horizon(1.0, 0.5), tol=Tolerances(rtol=1e-12, atol=1e-14, max_num_steps=5),
                           name="fig4_test")
    assert info.value.case == "fig4_test" and "case 'fig4_test': CVODES failed near t = " in str(info.value)


def test_observe_accepts_two_samples_and_rejects_repeated_times():
    from frictionlab.errors import ConfigError

    est = observe(ESO(a=1.0), [0.0, 1e-3], [0.0, 1e-4], [0.0, 0.0])
    # one interval from rest towards y(h) = 1e-4 rad: x̂ moves towards it without reaching it
    assert est["xhat"].size == 2 and 0 < est["xhat"][1] < 1e-4
    with pytest.raises(ConfigError, match="strictly increasing"):
        observe(ESO(), [0.0, 1e-3, 1e-3, 2e-3], [0.0] * 4, [0.0] * 4)
