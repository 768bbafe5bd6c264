"""Honest tuning results (issue 18, item 4): a status of its own (converged, budget_exhausted,
not_improved) beside the optimiser's, a result no better than the scenario's gains never written
without --force, --bandwidth judged against the scenario's gains from the best of the rule's
candidates, and a start that already diverges refused."""

import dataclasses
import json
import math

import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.cli import main
from frictionlab.errors import EXIT_NOT_IMPROVED, ConfigError
from frictionlab.tuning import optimise as op
from frictionlab.tuning import space as sp
from frictionlab.tuning.tune import tune
from test_tune import short


def _start(objective, status):
    return op.Start(0, np.zeros(2), np.zeros(2), objective, status, 3, 0.1, True)


@pytest.mark.parametrize("objective, status, want", [
    (0.5, "Solve_Succeeded", "converged"),
    (0.5, "Solved_To_Acceptable_Level", "converged"),
    (0.5, "Maximum_Iterations_Exceeded", "budget_exhausted"),
    (0.5, "Restoration_Failed", "budget_exhausted"),
    (1.0, "Solve_Succeeded", "not_improved"),          # equal to the start: no better
    (1.5, "Maximum_Iterations_Exceeded", "not_improved"),
    (math.nan, "Solve_Succeeded", "not_improved"),
])
def test_outcome_is_judged_on_the_objective_not_on_the_optimiser(objective, status, want):
    assert op.outcome(_start(objective, status), 1.0) == want


def test_bandwidth_candidates_hold_each_single_coefficient_match(paper):
    case = paper.case("npd_nl_rej")
    o, c = case.observer, case.controller
    cands = sp.bandwidth_candidates(case)
    wos, wcs = {w[0] for w in cands}, {w[1] for w in cands}
    for w in (o.l1 / 3, math.sqrt(o.l2 / 3), o.l3 ** (1 / 3)):
        assert any(math.isclose(w, x, rel_tol=1e-12) for x in wos)
    assert any(math.isclose(c.kd / (2 * c.m), x, rel_tol=1e-12) for x in wcs)
    assert sp.bandwidth_start(case) in [list(w) for w in cands]


def test_not_improved_is_never_written_without_force(tmp_path, capsys, paper, monkeypatch):
    """A result no better than the start: exit 5, --out absent; --force writes it, exit 0."""
    import frictionlab.commands.tune as cmd

    real = cmd.tune

    def no_better(*a, **k):
        r = real(*a, **k)
        return dataclasses.replace(r, status="not_improved", objective_after=r.objective_before)

    monkeypatch.setattr(cmd, "tune", no_better)
    src = tmp_path / "short.toml"
    src.write_text(short(paper, 1.0))
    out = tmp_path / "tuned.toml"
    argv = ["tune", str(src), "--case", "npd_nl_rej", "--starts", "1", "--max-iter", "1", "--out", str(out), "--json"]
    assert main(argv) == EXIT_NOT_IMPROVED
    captured = capsys.readouterr()
    assert json.loads(captured.out)["status"] == "not_improved" and not out.exists()
    assert "not written" in captured.err and "--force" in captured.err
    assert main(argv + ["--force"]) == 0 and out.exists()


def test_bandwidth_result_is_judged_against_the_scenarios_gains(tmp_path, capsys, paper):
    """--bandwidth: the status compares the tuned objective with the scenario's own gains on the
    same objective (not with the rule's start), and a TOML exists only when it is better."""
    src = tmp_path / "short.toml"
    src.write_text(short(paper, 1.5))
    out = tmp_path / "tuned.toml"
    rc = main(["tune", str(src), "--case", "npd_nl_rej", "--bandwidth", "--starts", "1", "--max-iter", "2",
               "--out", str(out), "--json"])
    s = json.loads(capsys.readouterr().out)
    own = tune(scenario.parse(short(paper, 1.5)), "npd_nl_rej", starts=1, max_iter=1)
    assert s["objective_rms_before_rad"] == pytest.approx(own.summary()["objective_rms_before_rad"], rel=1e-12)
    better = s["objective_rms_after_rad"] < s["objective_rms_before_rad"]
    assert (rc, out.exists(), s["status"] != "not_improved") == ((0, True, True) if better else (EXIT_NOT_IMPROVED, False, False))
    assert s["method"] == "gradient" and s["evaluations"] > 0 and s["optimiser_status"]


def test_a_start_that_already_diverges_is_refused(paper):
    """issue 21's unstable observer (l1 = l2 = 1, l3 = 1000): one 20 s run, then a clear error."""
    head = "[observers.nonlinear] # same gains, Han's fal with a = 1/3\n"
    text = paper.source.replace(head + "l1 = 5.0\nl2 = 500.0\n", head + "l1 = 1.0\nl2 = 1.0\n")
    sc = scenario.parse(text)
    assert sc.case("npd_nl_rej").observer.l1 == 1.0
    with pytest.raises(ConfigError, match="npd_nl_rej.*diverged.*tuning needs a start that tracks"):
        tune(sc, "npd_nl_rej", starts=1, max_iter=1)
