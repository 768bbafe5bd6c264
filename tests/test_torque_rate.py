"""The torque-rate and saturation metrics of the sampled loop (issue 18, item 5): accumulated
inside the compiled loop per sample, checked against the per-sample torque series that
``every_sample`` returns, recomputed here with numpy."""

import math

import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.integrate import Horizon
from frictionlab.model.actuator import Actuator
from frictionlab.sampled.loop import simulate_sampled

SC = scenario.load("paper")


@pytest.mark.parametrize("case, actuator, delay", [("npd_nl_rej", Actuator(u_max=0.3), True),
                                                    ("pd_lin_rej", Actuator(), False)])
def test_sampled_torque_rate_and_saturation_from_the_samples(case, actuator, delay):
    Ts, T = 1e-3, 2.0
    kw = dict(Ts=Ts, horizon=Horizon(T, 1e-2), delay=delay, encoder_counts=4096, noise_std=1e-4, seed=3,
              actuator=actuator)
    res = simulate_sampled(SC.plant, SC.reference, SC.case(case), **kw)
    full = simulate_sampled(SC.plant, SC.reference, SC.case(case), every_sample=True, **kw)
    assert res.stats["stride"] == 10                      # the metric does not come from the coarse grid
    N = round(T / Ts)
    u = full.u[:N]                                        # the torque applied over each sample
    du = np.diff(np.r_[0.0, u])                           # from rest: the drive starts at zero torque
    want = math.sqrt(np.sum((du / Ts) ** 2) * Ts / (N * Ts))
    assert res.metrics["rms_torque_rate_Nm_per_s"] == pytest.approx(want, rel=1e-9)
    if actuator.saturates:   # no rate limit: the applied torque sits at ±u_max exactly when clipped
        frac = np.mean(np.abs(u) == actuator.u_max)
        assert 0.05 < frac < 0.95
        assert res.metrics["saturated_fraction"] == pytest.approx(frac, abs=1.5 / N)
    else:
        assert res.metrics["saturated_fraction"] == 0.0


def test_simulate_json_reports_the_torque_rate_and_saturation(capsys, tmp_path):
    from frictionlab.cli import main

    path = tmp_path / "drive.toml"
    path.write_text(SC.source.replace("t_end = 20.0", "t_end = 1.0") + "\n[sampling]\nTs = 1e-3\nencoder_counts = 4096\n")
    assert main(["simulate", str(path), "--case", "npd_nl_rej", "--json"]) == 0
    import json

    row = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert row["rms_torque_rate_Nm_per_s"] > 0 and row["saturated_fraction"] == 0.0
