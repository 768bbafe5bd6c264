"""The sweep engine in one process: spec validation, the plan and its seeds, the draws applied to
the scenario, failed runs, the store (manifest, resume, refusal) and the summaries."""

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
from sweep_support import cli, env, short_scenario, write_spec

from frictionlab import scenario
from frictionlab.cli import main
from frictionlab.errors import ConfigError
from frictionlab.loop.closed import Case, simulate
from frictionlab.ocp.ladder import model_based_case
from frictionlab.studies.sweep import load, parse, plan, preset_names, preset_text, read, summarise, sweep

METRICS = ["rms_rad", "max_abs_error_rad", "rms_torque_Nm"]


def _spec_text(tmp_path, axes='[[axes]]\npath = "friction.Fc"\nrelative = [-0.5, 0.5]\n', design="kind = \"lhs\"\ndraws = 4"):
    short_scenario(tmp_path)
    return f'scenario = "short.toml"\ncases = ["pd_true"]\n[design]\n{design}\n{axes}'


@pytest.mark.parametrize("axes, design, field", [
    ('[[axes]]\npath = "friction.Fx"\nrelative = [-0.5, 0.5]\n', 'kind = "lhs"\ndraws = 4', "friction.Fx"),
    ('[[axes]]\npath = "observers.nosuch.l1"\nvalues = [1.0]\n', 'kind = "lhs"\ndraws = 4', "observers.nosuch"),
    ('[[axes]]\npath = "friction.Fc"\nabsolute = [0.3, 0.3]\n', 'kind = "lhs"\ndraws = 4', "absolute"),
    ('[[axes]]\npath = "friction.Fc"\nrelative = [0.2, -0.2]\n', 'kind = "lhs"\ndraws = 4', "relative"),
    ('[[axes]]\npath = "friction.Fc"\nvalues = []\n', 'kind = "lhs"\ndraws = 4', "values"),
    ('[[axes]]\npath = "friction.Fc"\nrelative = [-0.5, 0.5]\n', 'kind = "lhs"\ndraws = -3', "design.draws"),
    ('[[axes]]\npath = "friction.Fc"\nrelative = [-0.5, 0.5]\n', 'kind = "lhs"\ndraws = 0', "design.draws"),
    ('[[axes]]\npath = "friction.Fc"\nrelative = [-0.5, 0.5]\ndistribution = "gaussian"\n', 'kind = "lhs"\ndraws = 4',
     "distribution"),
    ('[[axes]]\npath = "friction.Fc"\nrelative = [-0.5, 0.5]\n', 'kind = "montecarlo"\ndraws = 4', "design.kind"),
    ('[[axes]]\npath = "friction.Fc"\nrelative = [-0.5, 0.5]\n', 'kind = "sobol"\ndraws = 100', "power of 2"),
    ('[[axes]]\npath = "friction.Fc"\nrelative = [-0.5, 0.5]\n', 'kind = "grid"', "levels"),
    ('[[axes]]\npath = "friction.Fc"\nabsolute = [-1.0, 1.0]\ndistribution = "loguniform"\n', 'kind = "lhs"\ndraws = 4',
     "loguniform"),
    ('[[axes]]\npath = "friction.Fc"\nrelative = [-0.5, 0.5]\nspread = 2\n', 'kind = "lhs"\ndraws = 4', "spread"),
])
def test_bad_spec_names_the_field(tmp_path, axes, design, field):
    with pytest.raises(ConfigError, match=field.replace("(", r"\(").replace(".", r"\.")):
        parse(_spec_text(tmp_path, axes, design), base_dir=tmp_path)


def test_bad_spec_top_level_and_cases(tmp_path):
    ok = _spec_text(tmp_path)
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['axis'\]"):
        parse(ok + "\n[[axis]]\npath = 'plant.m'\n", base_dir=tmp_path)
    with pytest.raises(ConfigError, match=r"cases: \['nope'\] not defined"):
        parse(ok, base_dir=tmp_path, cases=["nope"])
    with pytest.raises(ConfigError, match="design.draws = -1"):
        parse(ok, base_dir=tmp_path, draws=-1)
    with pytest.raises(ConfigError, match="scenario = 'missing.toml': no such file"):
        parse(ok.replace("short.toml", "missing.toml"), base_dir=tmp_path)


def test_plan_is_reproducible_and_seeds_come_from_sample_ids(tmp_path):
    spec = load(write_spec(tmp_path, draws=8, seed=11))
    a, b = plan(spec), plan(load(write_spec(tmp_path, draws=8, seed=11)))
    assert a == b
    assert len({r["run_id"] for r in a}) == len(a) == 8 * 3
    # the seed of a run depends on the sweep seed and its sample id only: equal across cases
    by_sample = {}
    for r in a:
        by_sample.setdefault(r["sample_id"], set()).add(r["seed"])
    assert all(len(s) == 1 for s in by_sample.values()) and len({s.pop() for s in by_sample.values()}) == 8
    c = plan(load(write_spec(tmp_path, draws=8, seed=12)))
    assert {r["run_id"] for r in a}.isdisjoint(r["run_id"] for r in c)
    # a subset of the cases plans the same run ids for those cases
    sub = plan(load(write_spec(tmp_path, draws=8, seed=11)), ["npd_nl_rej"])
    assert [r["run_id"] for r in sub] == [r["run_id"] for r in a if r["case"] == "npd_nl_rej"]


def test_lhs_draws_are_stratified_within_the_ranges(tmp_path):
    """Latin hypercube: on each axis, every one of the n equal strata holds exactly one draw."""
    spec = load(write_spec(tmp_path, draws=50, cases=("pd_true",), extra='on_invariant = "fail"'))
    rows = plan(spec)
    for axis in spec.axes:
        x = np.array([r[axis.path] for r in rows])
        assert axis.lo <= x.min() and x.max() <= axis.hi
        strata = np.floor((x - axis.lo) / (axis.hi - axis.lo) * 50).astype(int)
        assert sorted(strata) == list(range(50))
    nominal = scenario.load("paper").plant.friction.Fc
    fc = spec.axes[0]
    assert (fc.lo, fc.hi) == pytest.approx((0.5 * nominal, 1.5 * nominal), rel=1e-12)


def test_grid_design_is_the_full_factorial(tmp_path):
    axes = ('[[axes]]\npath = "controllers.npd.kp"\nvalues = [1.0, 2.0, 4.0]\n'
            '[[axes]]\npath = "observers.nonlinear.eps"\nabsolute = [0.001, 0.1]\ndistribution = "loguniform"\nlevels = 3\n')
    spec = parse(_spec_text(tmp_path, axes, 'kind = "grid"'), base_dir=tmp_path)
    points = {(r["controllers.npd.kp"], r["observers.nonlinear.eps"]) for r in plan(spec)}
    assert len(points) == 9 and {p[0] for p in points} == {1.0, 2.0, 4.0}
    eps = sorted({p[1] for p in points})
    assert eps == pytest.approx([1e-3, 1e-2, 1e-1], rel=1e-12)


def test_invariant_rule_clips_and_records(tmp_path):
    spec = load(write_spec(tmp_path, draws=40, cases=("pd_true",)))
    rows = plan(spec)
    clipped = [r for r in rows if r["adjusted"]]
    assert clipped, "40 draws of Fc, Fs +-50 % should include some with Fc > Fs"
    for r in rows:
        assert r["friction.Fc"] <= r["friction.Fs"]
    for r in clipped:
        assert "Fc <= Fs" in r["adjusted"] and r["friction.Fc"] == r["friction.Fs"]


def test_draw_is_applied_like_a_hand_built_scenario(tmp_path):
    """A run equals a simulate() call on the scenario built by hand with the drawn parameters;
    the observers and controllers keep the nominal m (pin_nominal), and the model-based cases
    know the nominal (mb_nominal) or the drawn (mb_true) friction."""
    spec = load(write_spec(tmp_path, draws=2, cases=("npd_nl_rej", "mb_nominal", "mb_true")))
    table = sweep(spec, tmp_path / "out")
    base = scenario.load(tmp_path / "short.toml")
    row = table[(table["sample_id"] == 1)].set_index("case")
    fr = dataclasses.replace(base.plant.friction, Fc=row.loc["npd_nl_rej", "friction.Fc"],
                             Fs=row.loc["npd_nl_rej", "friction.Fs"])
    plant = dataclasses.replace(base.plant, m=row.loc["npd_nl_rej", "plant.m"], friction=fr)
    assert plant.m != base.plant.m
    kw = {"horizon": base.horizon, "tol": base.tolerances, "actuator": base.actuator}
    ref = simulate(plant, base.reference, base.case("npd_nl_rej"), **kw)  # case carries the nominal m
    assert base.case("npd_nl_rej").observer.m == base.plant.m
    for k in METRICS:
        assert row.loc["npd_nl_rej", k] == ref.metrics[k]
    pd_ = base.controllers["pd"]
    for name, known, m in (("mb_nominal", base.plant.friction, base.plant.m), ("mb_true", fr, plant.m)):
        res = simulate(plant, base.reference, model_based_case(name, known, k=1.0, kp=pd_.kp, kd=pd_.kd, m=m), **kw)
        assert row.loc[name, "rms_rad"] == res.metrics["rms_rad"]


def test_failed_runs_are_rows_with_the_error(tmp_path):
    """An integration that fails and a draw that breaks Fc <= Fs (rule "fail") are failed rows with
    the error text, counted, kept, and not run again."""
    axes = ('[[axes]]\npath = "tolerances.max_num_steps"\nvalues = [1, 100000]\n'
            '[[axes]]\npath = "friction.Fc"\nvalues = [0.2, 0.5]\n')
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(_spec_text(tmp_path, axes, 'kind = "grid"').replace('cases = ["pd_true"]',
                                                                              'cases = ["pd_true"]\non_invariant = "fail"'))
    table = sweep(spec_path, tmp_path / "out")
    assert table.attrs["sweep"]["runs"] == 4 and table.attrs["sweep"]["failed"] == 3
    ok = table[table["status"] == "ok"]
    assert len(ok) == 1 and ok["tolerances.max_num_steps"].item() == 100000 and ok["friction.Fc"].item() == 0.2
    bad = table[table["status"] == "failed"].set_index(["tolerances.max_num_steps", "friction.Fc"])
    assert "CVODES failed near t" in bad.loc[(1, 0.2), "error"]
    assert bad.loc[(100000, 0.5), "error"].startswith("invalid draw: [friction]: LuGre.Fc = 0.5 is invalid")
    assert bad["rms_rad"].isna().all()
    again = sweep(spec_path, tmp_path / "out")
    assert again.attrs["sweep"]["done"] == 0 and again.attrs["sweep"]["skipped"] == 4


def test_same_dir_other_spec_is_refused_and_leftovers_cleaned(tmp_path):
    out = tmp_path / "out"
    sweep(write_spec(tmp_path, draws=3, cases=("pd_true",)), out)
    with pytest.raises(ConfigError, match=r"holds a sweep of another spec .* differ in \['draws'\]"):
        sweep(write_spec(tmp_path, draws=4, cases=("pd_true",)), out)
    with pytest.raises(ConfigError, match=r"differ in \['seed'\]"):
        sweep(write_spec(tmp_path, draws=3, seed=4, cases=("pd_true",)), out)
    (out / ".tmp" / "deadbeef.parquet").write_bytes(b"half a file")
    # another case selection is the same spec: its runs join the table
    t = sweep(write_spec(tmp_path, draws=3, cases=("pd_true", "mb_true")), out)
    assert t.attrs["sweep"]["skipped"] == 3 and t.attrs["sweep"]["done"] == 3
    assert not any((out / ".tmp").iterdir())
    assert len(pd.read_parquet(out / "runs")) == 6
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not empty and holds no sweep manifest"):
        sweep(write_spec(tmp_path, draws=3, cases=("pd_true",)), tmp_path / "junk")


def test_resume_after_sigkill_of_a_real_sweep(tmp_path):
    """SIGKILL a running ``frictionlab sweep`` once some batches are stored: the table reads
    cleanly, and the same command then runs exactly the missing runs."""
    spec = write_spec(tmp_path, draws=20, cases=("npd_nl_rej", "pd_nl_rej"), t_end=1.0)
    out = tmp_path / "out"
    cmd = cli("sweep", str(spec), "--out", str(out), "--json")
    proc = subprocess.Popen(cmd, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not list((out / "runs").glob("part-*.parquet")) if (out / "runs").is_dir() else True:
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    before = pd.read_parquet(out / "runs")
    assert 0 < len(before) < 40, "the kill should land mid-sweep"
    assert before["run_id"].is_unique and (before["status"] == "ok").all()
    r = subprocess.run(cmd, env=env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    counts = json.loads(r.stdout)
    assert counts["runs"] == 40 and counts["skipped"] == len(before) and counts["done"] == 40 - len(before)
    after = pd.read_parquet(out / "runs")
    assert len(after) == 40 and after["run_id"].is_unique and (after["status"] == "ok").all()
    assert set(after["run_id"]) == {row["run_id"] for row in plan(load(spec))}
    r = subprocess.run(cmd, env=env(), capture_output=True, text=True, timeout=300)
    assert json.loads(r.stdout)["done"] == 0 and json.loads(r.stdout)["skipped"] == 40


def test_cli_print_spec_errors_and_presets(tmp_path, capsys):
    assert "robustness" in preset_names()
    r = subprocess.run(cli("sweep", "robustness", "--print-spec"), env=env(), capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout == preset_text("robustness")
    (tmp_path / "rob.toml").write_text(r.stdout)
    spec = load(tmp_path / "rob.toml")
    assert spec.draws == 1000 and spec.design == "lhs" and len(spec.cases) == 9
    assert len(plan(spec, ["mb_nominal"])) == 1000
    assert main(["sweep", "robustness"]) == 2
    assert "--out DIR is required" in capsys.readouterr().err
    assert main(["sweep", "robustness", "--out", str(tmp_path / "o"), "--draws", "-5"]) == 2
    assert "design.draws = -5 is invalid" in capsys.readouterr().err
    # the scenario command's preset listing is unaffected by the sweeps folder
    assert "paper" in scenario.preset_names() and "sweeps" not in scenario.preset_names()


def test_summary_and_table_views(tmp_path):
    spec = write_spec(tmp_path, draws=5, cases=("pd_true", "npd_nl_rej", "mb_nominal", "mb_true"),
                      extra='trajectories = [2]\n[summary]\nkind = "robustness"')
    table = sweep(spec, tmp_path / "out")
    path = summarise(tmp_path / "out")
    text = path.read_text()
    wide = table.pivot(index="sample_id", columns="case", values="rms_rad")
    share = float((wide["npd_nl_rej"] < wide["mb_nominal"]).mean())
    assert f"| `npd_nl_rej` | {share:.1%} |" in text
    assert (tmp_path / "out" / "robustness_ecdf.png").stat().st_size > 0
    assert re.search(r"\nThe figures show \S+ to \S+(; `\w+` lies below)?; the tables cover every run\.\n", text)
    median = np.median(table.loc[table["case"] == "pd_true", "rms_rad"]) * 1e3
    assert f"| `pd_true` | 5 | 5 | 0 | {median:.4g} |" in text
    fig, ax = table.plot()
    assert len(ax.get_lines()) == 4
    assert type(table.to_frame()) is pd.DataFrame and table.to_frame().equals(pd.DataFrame(table))
    run = table[(table["sample_id"] == 2) & (table["case"] == "npd_nl_rej")]["run_id"].item()
    traj = pd.read_parquet(tmp_path / "out" / "trajectories" / f"{run}.parquet")
    assert np.sqrt(np.trapezoid(traj["e"] ** 2, traj["t"]) / traj["t"].iloc[-1]) == pytest.approx(
        table.set_index("run_id").loc[run, "rms_rad"], rel=1e-2)
    assert len(list((tmp_path / "out" / "trajectories").iterdir())) == 4
    assert read(tmp_path / "out").shape == table.shape


def test_importing_frictionlab_leaves_the_backend_alone():
    code = ("import matplotlib; matplotlib.use('svg'); import frictionlab, frictionlab.plotting, "
            "frictionlab.studies.report, frictionlab.studies.sweep.table; import matplotlib.pyplot as plt; "
            "print(matplotlib.get_backend())")
    e = env()
    e.pop("MPLBACKEND")
    r = subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "svg"


def test_simresult_frame_and_plot(paper):
    from frictionlab.integrate import Horizon

    res = simulate(paper.plant, paper.reference, paper.case("pd_true"), horizon=Horizon(0.5, 0.01))
    df = res.to_frame()
    assert list(df.columns) == [*res.SERIES, "e"] and len(df) == 51
    assert np.array_equal(df["e"].to_numpy(), res.xr - res.x)
    fig, axes = res.plot()
    assert len(axes) == 4


@pytest.mark.parametrize("pin, expected_m", [(True, 0.0025), (False, 0.003)])
def test_pin_nominal_keeps_the_models_m(tmp_path, pin, expected_m):
    from frictionlab.studies.sweep.execute import scenario_data
    from frictionlab.studies.sweep.planning import context

    extra = "" if pin else "pin_nominal = false"
    ctx = context(load(write_spec(tmp_path, extra=extra)))
    sc = scenario.parse_data(scenario_data(ctx, {"plant.m": 0.003}, seed=0))
    assert sc.plant.m == 0.003
    own = lambda tables: [v for k, v in tables.items() if not k.startswith("_")]   # "_<case>": spec-level cases
    assert {o.m for o in own(sc.observers)} == {c.m for c in own(sc.controllers)} == {expected_m}
    # the model_based aliases: "nominal" knows the base plant whatever pin_nominal says, "true" the run's
    assert sc.case("mb_nominal").controller.m == 0.0025 and sc.case("mb_true").controller.m == 0.003


def test_box_plot_of_a_sweep_whose_runs_all_failed_says_so():
    """A case with no ok run (all failed) gives a figure that says so, not a matplotlib error."""
    import pandas as pd

    from frictionlab.plotting import plot_sweep

    table = pd.DataFrame({"case": ["a", "a"], "status": ["failed", "failed"], "rms_rad": [float("nan")] * 2})
    for kind in ("box", "ecdf"):
        fig, ax = plot_sweep(table, kind=kind)
        if kind == "box":
            assert "no successful runs" in ax.texts[0].get_text()


def test_sweep_size_has_a_limit_named_in_the_error(tmp_path, capsys):
    """Samples x cases is capped (spec.MAX_RUNS) before the plan is built: the error names the
    field, the value and the limit, at once."""
    from frictionlab.studies.sweep.spec import MAX_RUNS

    t0 = time.monotonic()
    assert main(["sweep", "robustness", "--out", str(tmp_path / "o"), "--draws", "200000"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("frictionlab sweep: error: design.draws = 200000: 200000 samples x 9 cases = 1800000 runs "
                          f"exceeds the limit of {MAX_RUNS} runs per sweep") and err.count("\n") == 1
    assert time.monotonic() - t0 < 30 and not (tmp_path / "o").exists()
    axes = ('[[axes]]\npath = "friction.Fc"\nrelative = [-0.5, 0.5]\nlevels = 1001\n'
            '[[axes]]\npath = "friction.Fs"\nrelative = [-0.5, 0.5]\nlevels = 1000\n')
    with pytest.raises(ConfigError, match=r"axes \(levels/values per axis \[1001, 1000\]\): 1001000 samples x 7 cases"):
        parse(_spec_text(tmp_path, axes, 'kind = "grid"'), base_dir=tmp_path)
    text = _spec_text(tmp_path, axes.replace("1001", "100").replace("1000", "100"), 'kind = "grid"')
    assert len(plan(parse(text, base_dir=tmp_path))) == 100 * 100


DEFINE = """
[define.lugre_k10]   # the mb_true alias spelled as an ordinary case, with its own k
observer = {kind = "lugre", k = 10.0}
controller = {kind = "pd", kp = 2.0, kd = 0.015, a = 1.0, feedforward = true}
rejection = true
knows = "true"
[define.dob]
observer = {kind = "dob", g = 50.0}
controller = "npd"
rejection = true
"""


def test_define_runs_ordinary_observer_kinds_as_spec_cases(tmp_path):
    """[define.NAME] names any observer and controller kind; its runs are the ordinary case built by
    hand (the drawn plant, the kinds knowing the run's friction under knows = "true" and the
    nominal m under the default "nominal"), and a spec without [define] keeps its hash."""
    from frictionlab.compensators.dob import DOB
    from frictionlab.controllers.pd import PD
    from frictionlab.loop.closed import Case
    from frictionlab.observers.lugre_known import LuGreKnown

    plain = load(write_spec(tmp_path, draws=2))
    spec = load(write_spec(tmp_path, draws=2, cases=("lugre_k10", "dob"), extra=DEFINE))
    assert "define" not in plain.content() and "define" in spec.content() and spec.hash != plain.hash
    table = sweep(spec, tmp_path / "out").set_index(["sample_id", "case"])
    base = scenario.load(tmp_path / "short.toml")
    row = table.loc[1, "lugre_k10"]
    fr = dataclasses.replace(base.plant.friction, Fc=row["friction.Fc"], Fs=row["friction.Fs"])
    plant = dataclasses.replace(base.plant, m=row["plant.m"], friction=fr)
    kw = {"horizon": base.horizon, "tol": base.tolerances, "actuator": base.actuator}
    lugre = Case("x", PD(kp=2.0, kd=0.015, a=1.0, m=plant.m, feedforward=True, rejection=True), LuGreKnown.known(fr, k=10.0))
    dob = Case("y", dataclasses.replace(base.controllers["npd"], rejection=True), DOB(g=50.0, m=base.plant.m))
    for name, case in (("lugre_k10", lugre), ("dob", dob)):
        assert table.loc[1, name]["rms_rad"] == simulate(plant, base.reference, case, **kw).metrics["rms_rad"], name


@pytest.mark.parametrize("body, message", [
    ('observer = {kind = "dobb"}\ncontroller = "pd"', "define.bad: [observers._bad]: kind = 'dobb' is not a known observer kind"),
    ('observer = "linear"', "define.bad.controller: required"),
    ('observer = "nope"\ncontroller = "pd"', "define.bad.observer = 'nope' is invalid"),
    ('controller = "pd"\nknows = "both"', "define.bad.knows = 'both' is invalid"),
    ('observer = {kind = "dob", g = -1.0}\ncontroller = "pd"', "DOB.g = -1.0 is invalid"),
    ('controller = "pd"\nrejection = true', "needs an observer"),
    ('controller = "pd"\nwhat = 1', "define.bad: unknown key"),
    ('controller = {kind = "pd"}\ngains_of = "npdd"', "define.bad.gains_of = 'npdd' is invalid: must be one of ['npd', 'pd']"),
])
def test_define_bad_input_names_the_table(tmp_path, body, message):
    with pytest.raises(ConfigError) as exc:
        load(write_spec(tmp_path, draws=2, extra=f"[define.bad]\n{body}\n"))
    assert message in str(exc.value)


def test_define_gains_of_a_controller_of_the_base_scenario_is_accepted(tmp_path):
    """gains_of naming one of the base scenario's controllers loads, and the case keeps it (a name
    the scenario lacks is refused above: it must not run with the kind's default kp, kd)."""
    spec = load(write_spec(tmp_path, draws=1, cases=("mine",),
                           extra='[define.mine]\ncontroller = {kind = "pd", a = 1.0}\ngains_of = "npd"\n'))
    assert dict(spec.defined)["mine"]["gains_of"] == "npd"


def test_adding_define_to_a_stored_spec_is_refused_naming_it(tmp_path):
    """A store written without [define] is not resumed with it (the hash changes; nothing mixed)."""
    sweep(load(write_spec(tmp_path, draws=1, cases=("pd_true",))), tmp_path / "out")
    spec = load(write_spec(tmp_path, draws=1, cases=("pd_true",), extra=DEFINE))
    with pytest.raises(ConfigError, match=r"another spec .*differ in \['define'\]"):
        sweep(spec, tmp_path / "out")


def test_robustness_drive_preset_draws_robustness_on_the_sampled_drive(tmp_path):
    """robustness_drive: robustness's axes, design and draws on the paper_drive scenario (the
    sampled loop); one draw of npd_nl_rej is the sampled run of that drawn plant with its seed."""
    from frictionlab.sampled.loop import simulate_scenario_case

    drive, cont = load("robustness_drive"), load("robustness")
    assert "robustness_drive" in preset_names() and drive.scenario == "paper_drive"
    assert drive.axes == cont.axes and (drive.design, drive.draws, drive.seed) == (cont.design, cont.draws, cont.seed)
    assert list(drive.cases) == list(cont.cases) and drive.model_based == cont.model_based
    a, b = plan(load("robustness_drive", draws=3)), plan(load("robustness", draws=3))
    key = lambda rows: sorted((r["sample_id"], r["overrides"]) for r in rows)   # noqa: E731
    assert key([r for r in a if r["case"] == "npd_nl_rej"]) == key([r for r in b if r["case"] == "npd_nl_rej"])
    table = sweep(load("robustness_drive", draws=1, cases=["pd_true", "pd_nl_rej", "npd_nl_rej"]), tmp_path / "o")
    row = table[table["case"] == "npd_nl_rej"].iloc[0]
    assert row["status"] == "ok"
    # its baseline is one of the paper's loops: the summary does not call it model-based
    summary = summarise(tmp_path / "o").read_text()
    assert "## Against `npd_nl_rej` (the baseline)" in summary and "model-based" not in summary
    sc = scenario.load("paper_drive")
    fr = dataclasses.replace(sc.plant.friction, **{k: float(row[f"friction.{k}"]) for k in ("Fc", "Fs", "sigma0", "sigma1", "vs")})
    sc = dataclasses.replace(sc, plant=dataclasses.replace(sc.plant, m=float(row["plant.m"]), friction=fr),
                             sampling=dataclasses.replace(sc.sampling, seed=int(row["seed"])))
    assert np.isclose(simulate_scenario_case(sc, sc.case("npd_nl_rej")).metrics["rms_rad"], row["rms_rad"], rtol=1e-9)


def test_robustness_drives_model_based_case_is_the_sampled_lugre_loop_of_the_draw(tmp_path):
    """mb_nominal on the drive: the sampled loop of the LuGre copy knowing the nominal friction
    (k = 0) and the linear PD with feedforward and rejection, on the drawn plant, built by hand;
    it is not the continuous run of the same draw."""
    from frictionlab.observers.lugre_known import LuGreKnown
    from frictionlab.sampled.loop import simulate_scenario_case

    table = sweep(load("robustness_drive", draws=1, cases=["mb_nominal"]), tmp_path / "o")
    row = table.iloc[0]
    assert row["status"] == "ok"
    sc = scenario.load("paper_drive")
    nominal = sc.plant
    fr = dataclasses.replace(nominal.friction, **{k: float(row[f"friction.{k}"]) for k in ("Fc", "Fs", "sigma0", "sigma1", "vs")})
    pd_ = dataclasses.replace(sc.controllers["pd"], a=1.0, feedforward=True, rejection=True, m=nominal.m)
    case = Case("mb", pd_, LuGreKnown.known(nominal.friction, k=0.0))
    sc = dataclasses.replace(sc, plant=dataclasses.replace(nominal, m=float(row["plant.m"]), friction=fr),
                             sampling=dataclasses.replace(sc.sampling, seed=int(row["seed"])), cases=(case,))
    assert np.isclose(simulate_scenario_case(sc, case).metrics["rms_rad"], row["rms_rad"], rtol=1e-9)
    cont = sweep(load("robustness", draws=1, cases=["mb_nominal"]), tmp_path / "c").iloc[0]
    assert abs(cont["rms_rad"] / row["rms_rad"] - 1) > 0.05


def test_summary_lists_failed_runs_in_the_order_the_spec_defines_its_cases(tmp_path):
    """summarise() reads the table in the spec's case order within each sample, the order of its
    tables and figures: pd_true's failed run before npd_nl_rej's (not alphabetically). Every draw
    breaks Fc <= Fs under on_invariant = "fail", so nothing is simulated."""
    spec = write_spec(tmp_path, draws=2, cases=("npd_nl_rej", "pd_true"), extra='on_invariant = "fail"',
                      axes='[[axes]]\npath = "friction.Fc"\nabsolute = [0.5, 0.6]\n')
    sweep(spec, tmp_path / "out")
    text = summarise(tmp_path / "out").read_text()
    listed = re.findall(r"(?m)^- sample (\d+), `(\w+)`", text)
    assert listed == [("0", "pd_true"), ("0", "npd_nl_rej"), ("1", "pd_true"), ("1", "npd_nl_rej")]


def test_summarise_a_sweep_before_its_first_batch_is_stored(tmp_path):
    """summarise(out) reads the table at any moment: with the plan written and no run stored yet
    it writes a summary of 0 runs (an empty per-case table), not a KeyError."""
    from frictionlab.studies.sweep.store import Store, schema

    spec = load(write_spec(tmp_path, draws=2, cases=("pd_true",)))
    rows = plan(spec, spec.available)
    with Store(tmp_path / "out", spec.to_dict()) as store:
        store.write_plan(rows, schema([a.path for a in spec.axes], rows))
    text = summarise(tmp_path / "out").read_text()
    assert "0 runs stored, 0 failed, 0 diverged" in text
    assert "| case | runs | ok | failed | median [mrad] | p90 [mrad] | p99 [mrad] | worst [mrad] | diverged |" in text
