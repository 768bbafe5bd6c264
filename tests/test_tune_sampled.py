"""Tuning on the scenario's own sampled loop (issue 18): the objective as the mean over seeded
noise realisations, the derivative-free methods and their selection, the torque-rate limit, the
held-out noise seeds with their overfit flag, and the bad input."""

import dataclasses
import json
import math

import numpy as np
import pytest
from conftest import skip_in_mutmut_worker

from frictionlab import cli, scenario
from frictionlab.sampled.loop import simulate_sampled, simulate_scenario_case
from frictionlab.studies.sweep import executors
from frictionlab.tuning import noisy, search
from frictionlab.tuning.optimise import constraint_function
from frictionlab.tuning.tune import tune
from frictionlab.tuning.validate import OVERFIT_FACTOR, flag_overfit, validate

#: The issue's drive case: 1 kHz, a 2^12 encoder, a one-sample delay, 0.1 mrad of seeded noise, u_max 1 N·m.
DRIVE = ("\n[sampling]\nTs = 1e-3\nencoder_counts = 4096\ndelay = true\nnoise_std = 1e-4\n\n"
         "[actuator]\nu_max = 1.0\n")
CASE = "npd_nl_rej"


def drive(t_end: float = 20.0, noise_std: float = 1e-4) -> str:
    text = scenario.load("paper").source + DRIVE.replace("noise_std = 1e-4", f"noise_std = {noise_std!r}")
    return text.replace("t_end = 20.0", f"t_end = {t_end!r}")


@pytest.fixture(scope="module")
def short():
    """The drive case over 1 s (the sampled loop: ~3 ms a run)."""
    return drive(1.0)


def _with_gains(case, theta, space):
    """The case with θ's gains set by hand from the dotted names (not through ``space.apply``)."""
    vals = dict(zip(space.names, np.exp(theta)))
    obs = {n.rsplit(".", 1)[1]: v for n, v in vals.items() if n.startswith("observers.")}
    ctrl = {n.rsplit(".", 1)[1]: v for n, v in vals.items() if n.startswith("controllers.")}
    return dataclasses.replace(case, observer=dataclasses.replace(case.observer, **obs),
                               controller=dataclasses.replace(case.controller, **ctrl))


def test_sampled_objective_is_the_mean_over_seeds_of_simulate(short):
    """J_s = mean over the K seeds of simulate_sampled's rms² (each seed its own run, the gains set
    by hand); the pooled torque rate is the root of the mean of the runs' squared rates. Same
    compiled loop both sides, the metrics only reassociate: 1e-9."""
    sc = scenario.parse(short)
    smp = sc.sampling
    problem = noisy.SampledProblem(short, CASE, seeds=noisy.tuning_seeds(sc, 3))
    space = noisy.prepared(problem).space
    for theta in (space.theta0, space.theta0 + np.array([0.3, -0.2, 0.1, -0.4, 0.2])):
        got = noisy.evaluate_theta(problem, theta)
        case = _with_gains(sc.case(CASE), theta, space)
        runs = [simulate_sampled(sc.plant, sc.reference, case, Ts=smp.Ts, horizon=sc.horizon, delay=smp.delay,
                                 encoder_counts=smp.encoder_counts, noise_std=smp.noise_std, seed=s,
                                 actuator=sc.actuator).metrics for s in (0, 1, 2)]
        assert got["J"] == pytest.approx(np.mean([m["rms_rad"] ** 2 for m in runs]), rel=1e-9)
        assert got["mse_runs"] == pytest.approx([m["rms_rad"] ** 2 for m in runs], rel=1e-9)
        assert got["rate_rms_Nm_per_s"] == pytest.approx(
            math.sqrt(np.mean([m["rms_torque_rate_Nm_per_s"] ** 2 for m in runs])), rel=1e-9)
        # the seeds differ: a mean over one seed would not be this number
        assert len(set(np.round(got["mse_runs"], 15))) == 3


def test_robust_adds_friction_draws_to_the_expectation(short):
    from frictionlab.tuning.draws import plant_draws

    sc = scenario.parse(short)
    plants = tuple(plant_draws(sc.plant, 2, 0))
    problem = noisy.SampledProblem(short, CASE, plants=plants, seeds=(0, 1))
    got = noisy.evaluate_case(problem, sc.case(CASE))
    smp = sc.sampling
    want = [simulate_sampled(pl, sc.reference, sc.case(CASE), Ts=smp.Ts, horizon=sc.horizon, delay=True,
                             encoder_counts=4096, noise_std=1e-4, seed=s, actuator=sc.actuator).metrics["rms_rad"] ** 2
            for pl in plants for s in (0, 1)]
    assert got["J"] == pytest.approx(np.mean(want), rel=1e-9)


def test_tuning_and_held_out_seeds_are_disjoint(short):
    sc = scenario.parse(short)
    train = set(noisy.tuning_seeds(sc, noisy.MAX_NOISE_SEEDS))
    assert not train & set(noisy.held_out_seeds(sc, 100))
    assert noisy.tuning_seeds(sc, 1) == (sc.sampling.seed,)     # K = 1 is the run `simulate` makes


def test_overfit_flag_fires_on_a_held_out_seed_at_the_scenarios_rate():
    """Constructed: the paper's gains judged against the noise-free loop's RMS (what a tuner
    that ignored the noise would report) on a scenario with 20 mrad of position noise. The
    held-out seeds run the scenario's own loop (1 kHz, delay, encoder, noise: equal to simulate
    with that seed, not the 10 kHz loop) and each is more than 20 % worse: all are flagged."""
    sc = scenario.parse(drive(1.0, noise_std=2e-2))
    case = sc.case(CASE)
    val = validate(sc, case, case)
    seeds = [k for k in val if k.startswith("noise_seed_")]
    assert len(seeds) == 8
    s0 = int(seeds[0].rsplit("_", 1)[1])
    at_rate = simulate_scenario_case(dataclasses.replace(sc, sampling=dataclasses.replace(sc.sampling, seed=s0)), case)
    assert val[seeds[0]]["after"] == at_rate.metrics["rms_rad"]
    quiet = scenario.parse(drive(1.0, noise_std=0.0))
    noise_free = noisy.evaluate_case(noisy.SampledProblem(quiet.source, CASE), quiet.case(CASE))["rms_rad"]
    assert all(val[k]["after"] > OVERFIT_FACTOR * noise_free for k in seeds)
    assert all(v["overfit"] for k, v in flag_overfit(val, noise_free).items() if k in seeds)
    assert "overfit" not in val["step"]      # only the noise seeds are judged against the objective


def test_overfit_threshold_is_twenty_percent_and_a_failed_run_is_flagged():
    val = {"noise_seed_1": {"before": 1.0, "after": 1.2}, "noise_seed_2": {"before": 1.0, "after": 1.2 + 1e-9},
           "noise_seed_3": {"before": 1.0, "after": math.nan}}
    got = flag_overfit(val, 1.0)
    assert [got[k]["overfit"] for k in sorted(got)] == [False, True, True]


@pytest.mark.parametrize("method, sampled, weight, grid, want", [
    ("auto", True, 0.0, True, "cmaes"), ("auto", False, 0.0, False, "gradient"), ("auto", True, 1.0, True, "gradient"),
    ("auto", False, 0.0, True, "grid+gradient"), ("auto", False, 1.0, True, "gradient"),
    ("de", True, 0.0, False, "de"), ("cmaes", False, 0.0, True, "cmaes"), ("gradient", True, 0.0, True, "gradient"),
    ("gradient", False, 0.0, True, "gradient")])
def test_method_selection(method, sampled, weight, grid, want):
    assert search.choose(method, sampled=sampled, noise_weight=weight, grid=grid) == want


@pytest.mark.parametrize("method", ["cmaes", "de"])
def test_derivative_free_drivers_find_a_known_optimum(method):
    """A quadratic in θ with its minimum inside the box at (0.5, −1, 2): both drivers reach it."""
    target = np.array([0.5, -1.0, 2.0])

    def pop(X):
        return [float(np.sum((np.asarray(x) - target) ** 2)) for x in X]

    seen = []

    def record(X):
        f = pop(X)
        seen.extend(zip(map(tuple, X), f))
        return f

    out = {"cmaes": search.cmaes, "de": search.de}[method](record, np.zeros(3), -3 * np.ones(3), 3 * np.ones(3),
                                                             budget=1500, seed=0)
    best = min(seen, key=lambda s: s[1])
    assert np.allclose(best[0], target, atol=0.05), (out, best)
    assert len(seen) <= 1500 + 20


def test_population_on_a_kept_pool_equals_serial(short):
    """The population on two kept pool workers scores the same as in this process, over two
    generations on the same pool; a point outside the stability constraints is not simulated."""
    sc = scenario.parse(short)
    problem = noisy.SampledProblem(short, CASE, seeds=(0, 1))
    prep = noisy.prepared(problem)
    g = constraint_function(prep.space, prep.case, sc.sampling.Ts)
    th = prep.space.theta0
    X = [th + d for d in (np.zeros(5), np.array([0.2, 0.0, 0.0, -1.5, 1.0]), np.array([0.1] * 5))]
    serial = search.Population(problem, g, 1.0, None, executors.Serial(fn=noisy.evaluate_batch), 1)
    pool = executors.Pool(2, fn=noisy.evaluate_batch, keep=True)
    par = search.Population(problem, g, 1.0, None, pool, 2)
    try:
        a = serial(X)
        assert par(X) == a and par(X[::-1]) == a[::-1]
    finally:
        pool.close()
    assert serial.points[0].result["failed"] == search.UNSTABLE   # the paper's kd at 2 ms
    assert serial.points[0].f >= search.FAIL


def test_tune_on_the_sampled_loop_obeys_the_torque_rate_limit_and_says_what_ran():
    """CMA-ES over 3 s of the drive case with the limit at the start's own RMS torque rate (half
    the default): the result is below the start on the objective, obeys the limit (rechecked on
    the written scenario's own loop with the tuning seeds), and the summary names the method, the
    objective, K and the limit. (Over 1 s the reference hardly moves and nothing beats the start.)"""
    text = drive(3.0)
    sc = scenario.parse(text)
    K = 2
    problem = noisy.SampledProblem(text, CASE, seeds=noisy.tuning_seeds(sc, K))
    start = noisy.evaluate_case(problem, sc.case(CASE))
    R = start["rate_rms_Nm_per_s"]
    r = tune(sc, CASE, method="cmaes", noise_seeds=K, max_torque_rate=R, max_evals=120)
    s = r.summary()
    assert (s["method"], s["objective"], s["noise_seeds"]) == ("cmaes", "sampled", K)
    assert s["max_torque_rate"]["value"] == R and s["max_torque_rate"]["source"] == "--max-torque-rate"
    assert s["gradient_check"] is None and s["status"] in ("converged", "budget_exhausted")
    tuned = scenario.parse(r.toml)
    again = noisy.evaluate_case(noisy.SampledProblem(r.toml, CASE, seeds=problem.seeds), tuned.case(CASE))
    assert again["rate_rms_Nm_per_s"] <= R * (1 + 1e-6)
    assert again["J"] == pytest.approx(r.objective_after, rel=1e-9) and again["J"] < start["J"]
    assert s["torque_rate_rms_after_Nm_per_s"] == simulate_scenario_case(tuned, tuned.case(CASE)).metrics[
        "rms_torque_rate_Nm_per_s"]
    assert {"saturated_fraction_after", "torque_rate_rms_before_Nm_per_s", "evaluations", "optimiser_status"} <= set(s)
    assert all("overfit" in v for k, v in s["validation"].items() if k.startswith("noise_seed_"))


def test_cli_json_says_which_method_ran(tmp_path, capsys, short):
    path = tmp_path / "drive.toml"
    path.write_text(short)
    out = tmp_path / "tuned.toml"
    code = cli.main(["tune", str(path), "--case", CASE, "--method", "de", "--max-evals", "12", "--noise-seeds", "1",
                     "--json", "--out", str(out), "--force"])
    s = json.loads(capsys.readouterr().out)
    assert code in (0, 5) and s["method"] == "de" and s["noise_seeds"] == 1 and out.exists()
    assert s["max_torque_rate"]["source"].startswith("2 x")


@pytest.mark.parametrize("extra, words", [
    (["--noise-seeds", "0"], ["--noise-seeds = 0", "1 to 1000"]),
    (["--noise-seeds", "many"], ["--noise-seeds", "'many'", "integer"]),
    (["--method", "newton"], ["--method", "'newton'", "auto, gradient, cmaes, de"]),
    (["--max-torque-rate", "0"], ["--max-torque-rate", "> 0"]),
    (["--max-torque-rate", "-3"], ["--max-torque-rate", "> 0"]),
    (["--max-torque-rate", "fast"], ["--max-torque-rate", "'fast'", "finite number"]),
    (["--max-torque-rate", "nan"], ["--max-torque-rate", "finite number"]),
    (["--method", "gradient", "--noise-seeds", "4"], ["--noise-seeds", "[sampling]", "gradient"]),
    (["--method", "gradient", "--max-evals", "40"], ["--max-evals", "derivative-free"]),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, short, extra, words):
    path = tmp_path / "drive.toml"
    path.write_text(short)
    out = tmp_path / "tuned.toml"
    code = cli.main(["tune", str(path), "--case", CASE, "--out", str(out), *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and not out.exists()
    assert all(w in err for w in words), err


def test_noise_seeds_without_sampling_is_refused(tmp_path, capsys):
    code = cli.main(["tune", "paper", "--case", CASE, "--noise-seeds", "4", "--out", str(tmp_path / "t.toml")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "no [sampling]" in err and "--noise-seeds" in err and not (tmp_path / "t.toml").exists()


def test_frontier_files_hold_eight_tuned_points_and_the_three_marks(tmp_path, capsys):
    """--frontier over 3 s of the drive case at a tiny budget: frontier.csv beside --out has a row
    per limit (8), each found point within its limit, then the start, the bandwidth rule and the
    chosen point; frontier.png is a PNG."""
    import csv

    path = tmp_path / "drive.toml"
    path.write_text(drive(3.0))
    out = tmp_path / "tuned" / "t.toml"
    out.parent.mkdir()
    code = cli.main(["tune", str(path), "--case", CASE, "--noise-seeds", "1", "--max-evals", "24", "--frontier",
                     "--out", str(out), "--force", "--json"])
    assert code == 0
    rows = list(csv.DictReader(open(out.parent / "frontier.csv")))
    kinds = [r["kind"] for r in rows]
    assert kinds == ["frontier"] * 8 + ["start", "bandwidth_rule", "chosen"]
    found = [r for r in rows[:8] if not r["status"].startswith("no feasible")]
    assert len(found) >= 6
    assert all(float(r["torque_rate_rms_Nm_per_s"]) <= float(r["limit_Nm_per_s"]) * (1 + 1e-5) for r in found)
    assert (out.parent / "frontier.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    s = json.loads(capsys.readouterr().out)
    assert len(s["frontier"]) == 11 and out.exists()


def test_frontier_without_out_is_refused(capsys, short, tmp_path):
    path = tmp_path / "drive.toml"
    path.write_text(short)
    code = cli.main(["tune", str(path), "--case", CASE, "--frontier"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--frontier needs --out" in err


def test_bench_noise_seeds_runs_tiny(tmp_path, capsys):
    """scripts/bench_noise_seeds.py end to end on 1 s of the drive case, K = 1, 2 fresh seeds."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "scripts" / "bench_noise_seeds.py"
    spec = importlib.util.spec_from_file_location("bench_noise_seeds", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "k.json"
    assert mod.main(["--t-end", "1.0", "--seeds", "1", "--fresh", "2", "--max-evals", "8", "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())
    assert row["noise_seeds"] == 1 and len(row["fresh_rms_rad"]) == 2
    dev = max(abs(r / row["objective_rms_rad"] - 1) for r in row["fresh_rms_rad"])
    assert row["fresh_max_deviation"] == pytest.approx(dev)
    assert "fresh mean" in capsys.readouterr().out


def test_derivative_free_on_the_continuous_objective_is_judged_on_cvodes_J():
    """--method de without [sampling]: DE on the continuous J (CVODES), no noise seeds, no
    torque-rate limit; the result's J is the continuous objective of the written gains."""
    from frictionlab.tuning.objective import Evaluator, Problem, built

    text = scenario.load("paper").source.replace("t_end = 20.0", "t_end = 1.5")
    r = tune(scenario.parse(text), CASE, method="de", max_evals=10)
    s = r.summary()
    assert (s["method"], s["objective"], s["noise_seeds"], s["max_torque_rate"]) == ("de", "continuous", 0, None)
    with Evaluator(Problem(r.toml, CASE)) as ev:
        assert ev.value(built(Problem(r.toml, CASE))[2].theta0) == pytest.approx(r.objective_after, rel=1e-6)


def test_scheduler_runs_the_population_on_dask_as_serial(short):
    """--scheduler: the generations go to a Dask cluster (in-process here) through the sweep's
    Dask executor, and the tune ends where the serial one does, bit for bit."""
    skip_in_mutmut_worker("tune on an in-process Dask cluster")
    distributed = pytest.importorskip("distributed")
    sc = scenario.parse(short)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cl:
        on_dask = tune(sc, CASE, noise_seeds=1, max_evals=12, scheduler=cl.scheduler_address)
    serial = tune(sc, CASE, noise_seeds=1, max_evals=12)
    assert on_dask.costs["executor"].startswith("dask") and serial.costs["executor"] == "serial"
    assert on_dask.after == serial.after and on_dask.objective_after == serial.objective_after
