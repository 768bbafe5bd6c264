"""The fixed-step path (``[tolerances] method = "fixed"``: RK4, the horizon one compiled loop)
against tight CVODES runs: its error per case, its order, its failure when unstable."""

import dataclasses

import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.errors import ConfigError, IntegrationError
from frictionlab.integrate import Horizon, Tolerances
from frictionlab.loop import simulate

TIGHT = Tolerances(rtol=1e-11, atol=1e-13, max_num_steps=1_000_000)


def _fixed(paper, h):
    return dataclasses.replace(paper.tolerances, method="fixed", fixed_step=h)


def test_fixed_step_against_tight_cvodes_on_paper_npd(paper):
    # 20 s of npd_nl_rej (stick-slip at the plateaus of eq. (10): the hardest paper case) at the
    # default step, 250 µs. Measured against CVODES at rtol 1e-11: RMS 1.1e-4 relative, position
    # 2.0e-4 rad at worst (the preset CVODES run: 2.6e-4 relative). Bounds 3e-4 and 1e-3 rad.
    case = paper.case("npd_nl_rej")
    assert Tolerances(method="fixed").fixed_step == 2.5e-4
    ref = simulate(paper.plant, paper.reference, case, horizon=paper.horizon, tol=TIGHT, actuator=paper.actuator)
    fx = simulate(paper.plant, paper.reference, case, horizon=paper.horizon,
                  tol=dataclasses.replace(paper.tolerances, method="fixed"), actuator=paper.actuator)
    assert fx.metrics["rms_rad"] == pytest.approx(ref.metrics["rms_rad"], rel=3e-4)
    assert np.max(np.abs(fx.x - ref.x)) < 1e-3
    assert fx.stats == {"nsteps": 80_000, "nfevals": 320_000}
    np.testing.assert_array_equal(fx.t, ref.t)


def test_fixed_step_order_four_where_the_loop_is_smooth(paper):
    # Over the first second of npd_nl_rej the right-hand side is smooth along the solution (no
    # velocity reversal, fal in its linear zone; see test_accuracy), so RK4 shows order 4.
    # The virtual-machine loop (compiled=False) is the same scheme, built without a compile.
    case = paper.case("npd_nl_rej")
    hz = Horizon(t_end=1.0, dt_out=0.1)
    ref = simulate(paper.plant, paper.reference, case, horizon=hz, tol=TIGHT, actuator=paper.actuator)
    hs = np.array([4e-3, 2e-3, 1e-3, 5e-4])
    errs = []
    for h in hs:
        r = simulate(paper.plant, paper.reference, case, horizon=hz, tol=_fixed(paper, h), actuator=paper.actuator,
                     compiled=False)
        errs.append(max(np.max(np.abs(r.x - ref.x)), np.max(np.abs(r.v - ref.v))))
    order = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert abs(order - 4.0) < 0.4, (order, errs)


def test_fixed_step_compiled_equals_virtual_machine(paper):
    case = paper.case("pd_nl_rej")
    hz = Horizon(t_end=0.5, dt_out=1e-3)
    a, b = (simulate(paper.plant, paper.reference, case, horizon=hz, tol=_fixed(paper, 2.5e-4),
                     actuator=paper.actuator, compiled=c) for c in (False, True))
    for k in ("x", "v", "z", "u", "Fhat"):
        np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=0, atol=1e-13, err_msg=k)


def test_unstable_fixed_step_raises_with_time(paper):
    # 5 ms is twice RK4's stability limit for the bristle relaxation (rate ~2,500 1/s in slip)
    case = paper.case("npd_nl_rej")
    with pytest.raises(IntegrationError, match=r"npd_nl_rej.*diverged near t = .*fixed_step") as exc:
        simulate(paper.plant, paper.reference, case, horizon=Horizon(t_end=20.0, dt_out=1e-2),
                 tol=_fixed(paper, 5e-3), actuator=paper.actuator, compiled=False)
    assert 0 < exc.value.time <= 20.0


@pytest.mark.parametrize("edit, message", [("method = \"euler\"", "Tolerances.method = 'euler'"),
                                           ("fixed_step = 0.0", "Tolerances.fixed_step = 0.0")])
def test_fixed_step_options_are_validated(edit, message):
    text = scenario.preset_text("paper").replace("max_num_steps = 100000", f"max_num_steps = 100000\n{edit}")
    with pytest.raises(ConfigError, match=message):
        scenario.parse(text)


def test_scenario_selects_the_fixed_step_path():
    text = scenario.preset_text("paper").replace("max_num_steps = 100000",
                                                 "max_num_steps = 100000\nmethod = \"fixed\"\nfixed_step = 2.5e-4")
    sc = scenario.parse(text)
    assert sc.tolerances.method == "fixed" and sc.tolerances.fixed_step == 2.5e-4
