"""The paper reproduction: the files it writes, determinism, and the paper's scientific claims."""

import csv
import json
import dataclasses

import pytest

from frictionlab import scenario
from frictionlab.cli import main
from frictionlab.studies import reproduce
from frictionlab.studies.sweep.execute import run_batch

FILES = ["fig2.png", "fig4.png", "fig5.png", "fig6.png", "fig7.png", "fig8.png", "fig9.png",
         "rms_table.csv", "sensitivity.csv", "report.md", "sampling.csv", "sampling.png",
         "ladder.csv", "ladder.png", "frontier.csv", "frontier.png", "sampling_explained.csv",
         "robustness/summary.md", "robustness/robustness_box.png", "compensators.csv"]


@pytest.fixture(scope="module")
def paper_results():
    sc = scenario.load("paper")
    return {n: r.metrics["rms_rad"] for n, r in reproduce.run_cases(sc).items()}


@pytest.mark.slow
def test_reduced_reproduce_writes_report(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--t-end", "4"]) == 0
    for name in FILES:
        assert (tmp_path / name).stat().st_size > 0, name
    rows = list(csv.DictReader(open(tmp_path / "rms_table.csv")))
    assert tuple(rows[0]) == reproduce.TABLE_COLUMNS
    assert {r["case"] for r in rows} >= {"pd_true", "pd_lin", "pd_lin_rej", "pd_nl", "pd_nl_rej",
                                         "npd_nl_rej", "npd_lin_rej"}
    for r in rows:
        assert float(r["rms_rad"]) > 0
        assert (r["paper_rms_rad"] == "") == (r["case"] not in reproduce.PAPER_RMS)
    sens = list(csv.DictReader(open(tmp_path / "sensitivity.csv")))
    eps = {float(r["value"]) for r in sens if r["parameter"] == "eps"}
    assert len(eps) >= 4 and min(eps) <= 1e-4 and max(eps) >= 1e-1
    assert len({float(r["value"]) for r in sens if r["parameter"] == "horizon"}) >= 3
    report = (tmp_path / "report.md").read_text()
    for section in ("What the paper does not say", "## Sensitivity", "## The digital servo loop",
                    "optimal-control ladder", "### Frontier", "### The two odd rows", "## Robustness",
                    "frictionlab sweep robustness", "Time: ",
                    "## Compensators on the paper's axis"):
        assert section in report, section
    ladder = list(csv.DictReader(open(tmp_path / "ladder.csv")))
    assert len(ladder) == 6 and "bound" in ladder[-1]["rung"].lower()
    out = capsys.readouterr().out
    assert out.count(" rms ") == len(rows)  # one progress line per case


def test_rerun_gives_identical_numbers():
    sc = scenario.load("paper")
    sc = dataclasses.replace(sc, horizon=dataclasses.replace(sc.horizon, t_end=3.0))
    a = {n: r.metrics for n, r in reproduce.run_cases(sc).items()}
    b = {n: r.metrics for n, r in reproduce.run_cases(sc).items()}
    assert a == b


def test_nonlinear_observer_beats_linear_with_rejection(paper_results):
    # The paper reports a 1.6x reduction (0.0769 -> 0.0479 rad). We require at least that factor,
    # far outside the integration error of the preset (< 3e-4 relative on the RMS, see
    # tests/test_accuracy.py and scripts/bench_simulate.py).
    assert paper_results["pd_lin_rej"] / paper_results["pd_nl_rej"] > 1.6


def test_npd_beats_pd(paper_results):
    # The paper reports 17x (0.0479 -> 0.0028 rad). Its claim is "NPD gives much better tracking";
    # we require a factor of 3, below what we measure (6.5x) but far above any numerical noise.
    assert paper_results["pd_nl_rej"] / paper_results["npd_nl_rej"] > 3.0


def test_rejection_helps_nonlinear_observer(paper_results):
    assert paper_results["pd_nl"] / paper_results["pd_nl_rej"] > 1.5


def test_readme_table_matches_a_fresh_run(paper_results):
    """The README's results table is what the code computes now (to the 4 digits it prints)."""
    from pathlib import Path

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    seen = 0
    for line in readme.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0].strip("`") in paper_results and len(cells) >= 5:
            assert float(cells[4]) == pytest.approx(paper_results[cells[0].strip("`")], rel=1e-3), cells[0]
            seen += 1
    assert seen == len(paper_results)


def _short(t_end):
    sc = scenario.load("paper")
    return dataclasses.replace(sc, horizon=dataclasses.replace(sc.horizon, t_end=t_end))


def test_pool_gives_the_serial_numbers():
    """The report's plans on a 2-process pool give exactly the numbers of the serial executor
    (every run's inputs are in its row; nothing depends on the worker or the order)."""
    from frictionlab.studies import sections, tasks

    sc = _short(1.0)
    ctx_s = tasks.context(tasks.sampled_text(sc))
    sens = tasks.sensitivity_plan(sc)
    jobs = (tasks.jobs_of(tasks.context(sc.source), sens[::5], "sensitivity")
            + tasks.jobs_of(ctx_s, tasks.sampling_plan(sc, sections.explanation_points()[::3]), "explain"))
    spec, ctx_r, rows_r = tasks.robustness_plan(sc, 2)
    jobs += tasks.jobs_of(ctx_r, [r for r in rows_r if r["case"] in ("pd_true", "mb_nominal")], "robustness")
    serial, pool = tasks.Running(jobs, 1).wait(), tasks.Running(jobs, 2).wait()
    keys = ("run_id", "status", "rms_rad", "max_abs_error_rad", "rms_torque_Nm")
    for tag in ("sensitivity", "explain", "robustness"):
        a, b = tasks.collect(jobs, serial, tag), tasks.collect(jobs, pool, tag)
        assert a and [{k: r[k] for k in keys} for r in a] == [{k: r[k] for k in keys} for r in b], tag
        assert all(r["status"] == "ok" for r in a), tag


def test_engine_variants_equal_the_direct_simulation():
    """A sensitivity variant run as an engine row (overrides on the scenario text) is the same run as
    the case changed in Python (reproduce._variant + simulate): same RMS to the integrator's
    tolerance (rtol 1e-7 on the states; the metrics-only path reduces the same quadrature)."""
    from frictionlab.studies import tasks
    from frictionlab.studies.sweep.execute import run_batch

    sc = _short(1.0)
    rows = tasks.sensitivity_plan(sc)
    picked = [r for r in rows if (r["parameter"], r["case"]) in
              {("eps", "npd_nl_rej"), ("bandwidth", "pd_lin_rej"), ("feedforward", "pd_nl_rej"), ("horizon", "pd_nl_rej")}]
    got = run_batch({"context": tasks.context(sc.source), "rows": picked})
    for r in got:
        ref = reproduce._run_variant((sc, r["parameter"], r["value"], sc.case(r["case"])))
        assert r["rms_rad"] == pytest.approx(ref["rms_rad"], rel=1e-5), (r["parameter"], r["value"], r["case"])


def test_a_failed_run_stops_the_report():
    from frictionlab.errors import IntegrationError
    from frictionlab.studies import tasks

    bad = {"case": "pd_nl_rej", "status": "failed", "error": "CVODES flag -3 at t = 0.4", "overrides": "{}",
           "parameter": "eps", "value": 1e-4, "rms_rad": float("nan")}
    with pytest.raises(IntegrationError, match="pd_nl_rej.*CVODES flag -3"):
        tasks.sensitivity_rows([bad])


@pytest.mark.parametrize("opt", ["--workers", "--robustness-draws"])
def test_bad_counts_are_clear_errors(tmp_path, capsys, opt):
    assert main(["reproduce", "--out", str(tmp_path), opt, "0"]) == 2
    assert f"{opt} = 0 is invalid" in capsys.readouterr().err


def test_tuned_gains_section_is_wired_in(tmp_path, monkeypatch):
    """--tuned-gains calls the tuning package's section with the ladder's bound and puts its text
    and figure in the report (the tune itself is tested in tests/test_tune*.py)."""
    import frictionlab.tuning as tuning
    from frictionlab.plotting import plt

    seen = {}

    def fake(sc, case_name, **kw):
        seen.update(case=case_name, **kw)
        return "## Tuned gains\n\nfrom the tuner\n", plt.subplots(), []

    monkeypatch.setattr(tuning, "tuned_gains_section", fake)
    assert main(["reproduce", "--out", str(tmp_path), "--t-end", "1", "--no-sensitivity", "--no-sampled",
                 "--no-bound", "--no-robustness", "--tuned-gains", "--workers", "1"]) == 0
    assert seen == {"case": "npd_nl_rej", "robust": 0, "bound_rms": None}
    report = (tmp_path / "report.md").read_text()
    assert "## Tuned gains" in report and "from the tuner" in report and (tmp_path / "tuned_gains.png").exists()


def test_compensator_cases_are_one_per_built_in_kind_by_the_stated_rule():
    """The comparison's cases (fast: no run): every observer and controller kind the registry
    resolves, each at its defaults with the nominal plant's m, the observers feeding the paper's
    PD gains with m·ẍ_r and rejection."""
    from frictionlab.compensators.dob import DOB
    from frictionlab.compensators.ladrc import LADRC, LADRCController
    from frictionlab.compensators.registry import kind_name, known
    from frictionlab.controllers.pd import PD

    sc = scenario.load("paper")
    ext = reproduce.compensator_scenario(sc)
    cases = [ext.case(n) for n, *_ in reproduce.COMPENSATOR_CASES]
    assert {kind_name(c.observer) for c in cases if c.observer} | {"none"} == set(known("observer"))
    assert {kind_name(c.controller) for c in cases} == set(known("controller"))
    m = sc.plant.m
    assert ext.case("cmp_dob_pd").observer == DOB(m=m)
    assert ext.case("cmp_dob_pd").controller == PD(kp=2.0, kd=0.015, a=1.0, m=m, feedforward=True, rejection=True)
    assert ext.case("cmp_ladrc_ladrc").observer == LADRC(m=m) and ext.case("cmp_ladrc_ladrc").controller == LADRCController(m=m)
    npd, paper_npd = ext.case("cmp_eso_npd"), sc.case("npd_nl_rej")   # the npd kind, the paper's numbers
    assert kind_name(npd.controller) == "npd" and npd.observer == paper_npd.observer
    assert dataclasses.asdict(npd.controller) == dataclasses.asdict(paper_npd.controller)
    note = reproduce.compensator_defaults(sc)   # the table's note states the gains it ran
    assert "`dob` g = 100 rad/s, gv = 500 rad/s" in note and "`ladrc` controller wc = 30 rad/s" in note
    assert ext.horizon == sc.horizon and [c.name for c in ext.cases[:len(sc.cases)]] == [c.name for c in sc.cases]


@pytest.mark.slow
def test_compensator_table_has_every_built_in_kind_and_runs_the_ordinary_loop(tmp_path):
    """The table "Compensators on the paper's axis": a row per built-in observer and controller kind
    (named by kind), finite numbers, the draws those of the robustness preview, and a row's nominal
    RMS that of ``simulate`` on the case built in Python by the stated rule (defaults, the paper's
    PD with m·ẍ_r and rejection)."""
    import math

    from frictionlab.compensators.dob import DOB
    from frictionlab.compensators.registry import known
    from frictionlab.controllers.pd import PD
    from frictionlab.loop.closed import Case, simulate
    from frictionlab.model.actuator import Actuator
    from frictionlab.studies import sections, tasks

    sc = _short(1.0)
    _, _, rob_rows = tasks.robustness_plan(sc, 2)
    ctx, rows = tasks.compensator_plan(sc, rob_rows)
    assert {json.loads(r["overrides"])["friction.Fc"] for r in rows} == {
        json.loads(r["overrides"])["friction.Fc"] for r in rob_rows}
    draws = run_batch({"context": ctx, "rows": rows})
    nominal = reproduce.run_compensators(sc, {"free": sc.actuator, "limited": Actuator(u_max=0.4)})
    table = sections.compensator_rows(sc, nominal, draws, bound_rms=1e-3)
    md = sections.compensators_section(sc, tmp_path, lambda s: None, table, 0.4, 1e-3)
    assert "## Compensators on the paper's axis" in md and (tmp_path / "compensators.csv").exists()
    kinds = " ".join(r["kind"] for r in table)
    for name in known("observer") + known("controller"):
        assert f"`{name}`" in kinds, name
    for r in table:
        assert r["source"] and r["ok_draws"] == "2/2", r["case"]
        for k in ("nominal_rms_rad", "median_rms_rad", "worst_rms_rad", "limited_rms_rad", "limited_over_bound"):
            assert math.isfinite(r[k]) and r[k] > 0, (r["case"], k)
    m = sc.plant.m
    case = Case("dob", PD(kp=2.0, kd=0.015, a=1.0, m=m, feedforward=True, rejection=True), DOB(m=m))
    want = simulate(sc.plant, sc.reference, case, horizon=sc.horizon, tol=sc.tolerances).metrics["rms_rad"]
    assert next(r for r in table if r["case"] == "cmp_dob_pd")["nominal_rms_rad"] == want
