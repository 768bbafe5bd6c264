"""The sampling study (rows, table, figure) and the sampled-loop benchmark script."""

import dataclasses
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.errors import ConfigError
from frictionlab.loop.closed import simulate
from frictionlab.model.actuator import Actuator
from frictionlab.sampled import simulate_sampled
from frictionlab.sampled.study import format_table, plot_sampling_study, run_sampling_study

SC = scenario.load("paper")
ROOT = Path(__file__).resolve().parents[1]


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def rows():
    return run_sampling_study(SC, rates_hz=(1000, 5000), counts=(2**12, None), cases=("pd_lin_rej", "npd_nl_rej"),
                              t_end=2.0)


def test_study_rows(rows):
    assert len(rows) == 2 * 2 * 2
    keys = {"case", "observer", "controller", "rate_hz", "encoder_counts", "rms_rad", "rms_continuous_rad", "status"}
    assert all(keys <= set(r) for r in rows)
    assert all(r["status"] == "ok" and np.isfinite(r["rms_rad"]) for r in rows)
    # Each row is the sampled loop run with those settings (no caching across rows).
    r = next(r for r in rows if r["case"] == "npd_nl_rej" and r["rate_hz"] == 1000 and r["encoder_counts"] == 2**12)
    direct = simulate_sampled(SC.plant, SC.reference, SC.case("npd_nl_rej"), Ts=1e-3,
                              horizon=type(SC.horizon)(t_end=2.0, dt_out=1e-3), encoder_counts=2**12)
    assert r["rms_rad"] == direct.metrics["rms_rad"]
    # At 5 kHz with an ideal sensor the sampled loop is within 5 % of the continuous loop (the
    # difference is O(Ts): measured ~1 % here).
    for r in rows:
        if r["rate_hz"] == 5000 and r["encoder_counts"] is None:
            assert r["rms_rad"] == pytest.approx(r["rms_continuous_rad"], rel=0.05)


def test_study_table_and_figure(rows):
    table = format_table(rows)
    assert table.count("\n") == 2 + 4 - 1 and "2^12" in table and "ideal" in table
    fig, axes = plot_sampling_study(rows)
    assert len(axes) == 2 and axes[0].get_xscale() == "log"
    assert len(axes[0].lines) >= 2
    # rate in kHz; one colour per case in every panel, its continuous RMS dashed in that colour
    assert [ax.get_title() for ax in axes] == ["4096 counts/rev (2^12)", "ideal encoder"]
    for ax in axes:
        solid = [ln for ln in ax.lines if ln.get_linestyle() == "-"]
        dashed = [ln for ln in ax.lines if ln.get_linestyle() == "--"]
        assert [ln.get_label() for ln in solid] == ["pd_lin_rej", "npd_nl_rej"]
        assert [list(ln.get_xdata()) for ln in solid] == [[1.0, 5.0]] * 2
        assert [ln.get_color() for ln in solid] == [ln.get_color() for ln in dashed] == ["C0", "C1"]
        assert ax.xaxis.get_gridlines()[0].get_alpha() == 0.3
        assert [ln.get_linewidth() for ln in dashed] == [0.8, 0.8]
        # the log axes' minor ticks are gridded too (which="both")
        assert all(t.gridline.get_visible() for t in ax.xaxis.get_minor_ticks()[:3])
    assert axes[0].get_ylabel() == "RMS tracking error [rad]"


def test_continuous_reference_sees_the_actuator_limits():
    """rms_continuous_rad is the continuous loop of the same scenario, its torque limit included."""
    sc = dataclasses.replace(SC, actuator=Actuator(u_max=0.008))    # the free loop peaks at 0.012 N·m
    rows = run_sampling_study(sc, rates_hz=(5000,), counts=(None,), cases=("pd_lin_rej",), t_end=1.0)
    h = type(SC.horizon)(t_end=1.0, dt_out=SC.horizon.dt_out)
    want = simulate(sc.plant, sc.reference, sc.case("pd_lin_rej"), horizon=h, tol=sc.tolerances, actuator=sc.actuator)
    free = simulate(sc.plant, sc.reference, sc.case("pd_lin_rej"), horizon=h, tol=sc.tolerances)
    assert abs(want.metrics["rms_rad"] / free.metrics["rms_rad"] - 1) > 1e-4    # the limit binds (4.5e-4), far above the tolerance
    assert rows[0]["rms_continuous_rad"] == want.metrics["rms_rad"]


def test_unstable_rate_gives_a_row_not_an_exception():
    import dataclasses

    obs = dataclasses.replace(SC.observers["nonlinear"], l1=500.0, l2=1e5, l3=1e6)
    case = dataclasses.replace(SC.case("npd_nl_rej"), observer=obs)
    sc = dataclasses.replace(SC, cases=(case,))
    rows = run_sampling_study(sc, rates_hz=(20000, 1000), counts=(2**16, None), cases=("npd_nl_rej",), t_end=0.1,
                              continuous=False)
    # the stable rate's rows first, then one unstable row per encoder resolution
    assert [(r["rate_hz"], r["encoder_counts"]) for r in rows] == [(20000, 2**16), (20000, None), (1000, 2**16), (1000, None)]
    assert [r["status"] for r in rows[:2]] == ["ok", "ok"]
    assert all(r["status"].startswith("unstable") and math.isnan(r["rms_rad"]) for r in rows[2:])


def test_study_bad_input():
    with pytest.raises(ConfigError, match="rates_hz"):
        run_sampling_study(SC, rates_hz=(0,), t_end=0.1)
    with pytest.raises(ConfigError, match="no observer"):
        run_sampling_study(SC, cases=("pd_true",), t_end=0.1)


def test_bench_sampled_script_runs(capsys):
    assert _script("bench_sampled").main(["--t-end", "0.05", "--baseline-t-end", "0.005", "--repeat", "1"]) == 0
    out = capsys.readouterr().out
    for label in ("CasADi VM, cached", "compiled, cold (compile)", "compiled, cached in process",
                  "compiled, second process (disk)"):
        assert f"ratio Python loop / {label}" in out
    assert "compile time" in out
    # Every variant runs the same loop: the same RMS to round-off.
    rms = [float(line.rsplit("rms ", 1)[1]) for line in out.splitlines() if line.startswith("  ") and "rms " in line]
    assert len(rms) == 5 and max(rms) - min(rms) <= 1e-12 * max(rms)


def test_a_diverged_run_is_a_row_with_its_encoder_and_why(monkeypatch):
    """An IntegrationError in one run gives that (rate, counts) row with its status, not an
    exception; continuous=False leaves the continuous column NaN without running CVODES."""
    from frictionlab.errors import IntegrationError
    from frictionlab.sampled import study

    real = study.simulate_sampled

    def blow_up(*a, encoder_counts=None, **kw):
        if encoder_counts == 2**12:
            raise IntegrationError("case 'x': non-finite state at t = 0.01 s")
        return real(*a, encoder_counts=encoder_counts, **kw)

    monkeypatch.setattr(study, "simulate_sampled", blow_up)
    monkeypatch.setattr(study, "simulate", lambda *a, **k: pytest.fail("continuous=False ran the continuous loop"))
    rows = run_sampling_study(SC, rates_hz=(1000,), counts=(2**12, None), cases=("pd_lin_rej",), t_end=0.05,
                              continuous=False)
    assert [(r["encoder_counts"], r["status"]) for r in rows] == \
        [(2**12, "diverged: case 'x': non-finite state at t = 0.01 s"), (None, "ok")]
    assert rows[0]["encoder_step_rad"] == 2 * math.pi / 2**12 and math.isnan(rows[0]["rms_rad"])
    assert all(math.isnan(r["rms_continuous_rad"]) for r in rows)


def test_a_shorter_t_end_keeps_the_scenarios_output_step_in_the_continuous_reference():
    from frictionlab.integrate import Horizon

    sc = dataclasses.replace(SC, horizon=Horizon(t_end=20.0, dt_out=4e-3))   # not Horizon's default 1e-3
    rows = run_sampling_study(sc, rates_hz=(1000,), counts=(None,), cases=("pd_lin_rej",), t_end=0.5)
    ref = simulate(sc.plant, sc.reference, sc.case("pd_lin_rej"), horizon=Horizon(t_end=0.5, dt_out=4e-3),
                   tol=sc.tolerances, actuator=sc.actuator).metrics["rms_rad"]
    coarse = simulate(sc.plant, sc.reference, sc.case("pd_lin_rej"), horizon=Horizon(t_end=0.5),
                      tol=sc.tolerances, actuator=sc.actuator).metrics["rms_rad"]
    assert rows[0]["rms_continuous_rad"] == ref != coarse
