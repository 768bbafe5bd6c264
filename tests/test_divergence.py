"""Divergence is a status, and the exit status says what a command's result is worth: a case
that runs away in ``simulate`` is named with the bound and exits 4; in a sweep it is a
``diverged`` row, counted; a sweep whose every run failed exits 3 with its summary written."""

import json
import re

import numpy as np
import pytest
from sweep_support import short_scenario

from frictionlab import scenario
from frictionlab.cli import main
from frictionlab.errors import EXIT_ALL_FAILED, EXIT_DIVERGED
from frictionlab.loop.result import divergence, divergence_bound, travel
from frictionlab.studies.sweep import read


def test_the_criterion():
    assert travel(np.array([0.5, 1.0, -0.2])) == pytest.approx(1.2)
    assert travel(np.array([3.0, 3.0])) == 3.0  # from the initial position 0 to the reference
    assert divergence_bound(0.0) == 100.0 and divergence_bound(2.0) == 200.0
    assert divergence(199.0, 2.0) == ""
    assert divergence(201.0, 2.0).startswith("diverged: max|e| = 201 rad exceeds the bound 200 rad")
    assert divergence(0.1, 2.0, finite=False) == divergence(float("nan"), 2.0) == (
        "diverged: a state or the error is not finite")


def _unstable_observer(tmp_path):
    """The paper with the linear observer's l1 = l2 = 1 (l3 = 1000): s^3 + s^2 + s + 1000 has
    roots with real part +4.5, so pd_lin runs away."""
    text = scenario.preset_text("paper")
    text, n = re.subn(r"(?m)^(\[observers\.linear\][^\n]*\n)l1 = 5\.0\nl2 = 500\.0", r"\1l1 = 1.0\nl2 = 1.0", text)
    assert n == 1
    path = tmp_path / "unstable.toml"
    path.write_text(text)
    return path


def test_simulate_names_a_diverged_case_and_exits_4(tmp_path, capsys):
    path = _unstable_observer(tmp_path)
    assert main(["simulate", str(path), "--case", "pd_lin", "--case", "pd_true"]) == EXIT_DIVERGED == 4
    out, err = capsys.readouterr()
    assert "pd_lin " in out and "pd_true " in out  # both lines printed, the other case ran
    assert re.fullmatch(r"frictionlab simulate: case 'pd_lin' diverged: max\|e\| = \S+ rad exceeds the bound 265 rad "
                        r"\(100 x the reference's travel of 2\.65 rad, at least 1 rad\)\n", err), err
    assert main(["simulate", str(path), "--case", "pd_lin", "--json"]) == 4
    row = json.loads(capsys.readouterr().out)
    assert row["status"] == "diverged" and row["rms_rad"] > 1e5 and row["divergence"].startswith("diverged: max|e|")


def test_the_paper_cases_do_not_diverge(capsys):
    assert main(["simulate", "paper", "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(rows) == 7 and all(r["status"] == "ok" and r["divergence"] == "" for r in rows)


def _grid_spec(tmp_path, axes: str, cases=("pd_lin",), t_end: float = 5.0):
    short_scenario(tmp_path, t_end)
    path = tmp_path / "spec.toml"
    path.write_text(f'scenario = "short.toml"\ncases = {json.dumps(list(cases))}\n[design]\nkind = "grid"\n{axes}')
    return path


def test_sweep_stores_a_diverged_run_as_diverged_and_exits_0(tmp_path, capsys):
    spec = _grid_spec(tmp_path, '[[axes]]\npath = "observers.linear.l1"\nvalues = [1.0]\n'
                                '[[axes]]\npath = "observers.linear.l2"\nvalues = [500.0, 1.0]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 0
    last = capsys.readouterr().out.splitlines()[-1]
    assert last.startswith("sweep: 2 runs (2 done now, 0 already in") and ", 0 failed, 1 diverged," in last
    table = read(out).set_index("observers.linear.l2")
    assert table.loc[500.0, "status"] == "ok" and table.loc[1.0, "status"] == "diverged"
    assert table.loc[1.0, "max_abs_error_rad"] > 100 and table.loc[1.0, "error"].startswith("diverged: max|e|")
    summary = (out / "summary.md").read_text()
    assert "2 runs stored, 0 failed, 1 diverged" in summary and "## Diverged runs" in summary
    assert "| `pd_lin` | 2 | 1 | 0 |" in summary and summary.count("| 1 |") >= 1
    assert main(["sweep", str(spec), "--out", str(out), "--json"]) == 0
    counts = json.loads(capsys.readouterr().out)
    assert counts["diverged"] == 1 and counts["failed"] == 0 and counts["skipped"] == 2


def test_sweep_whose_every_run_failed_exits_3_with_the_summary(tmp_path, capsys):
    spec = _grid_spec(tmp_path, '[[axes]]\npath = "friction.Fc"\nabsolute = [-0.5, -0.1]\nlevels = 3\n',
                      cases=("pd_true",), t_end=0.5)
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--json"]) == EXIT_ALL_FAILED == 3
    captured = capsys.readouterr()
    assert json.loads(captured.out)["failed"] == 3
    assert captured.err.startswith("frictionlab sweep: error: every one of the 3 runs failed (the first: invalid "
                                   "draw: [friction]: LuGre.Fc = -0.5 is invalid")
    assert "## Failed runs" in (out / "summary.md").read_text()
    # some runs failed, not all: a result, exit 0, counted on the last line
    spec = _grid_spec(tmp_path, '[[axes]]\npath = "friction.Fc"\nvalues = [-0.1, 0.2]\n', cases=("pd_true",),
                      t_end=0.5)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "some")]) == 0
    assert ", 1 failed, 0 diverged," in capsys.readouterr().out.splitlines()[-1]


def test_help_documents_the_exit_statuses(capsys):
    for command, code in (("sweep", "3 when every run failed"), ("simulate", "exit status is 4")):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert code in " ".join(capsys.readouterr().out.split())
