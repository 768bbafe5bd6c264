"""Ladder, frontier, their plots, the ``bound`` CLI and the benchmark script on short horizons."""

import json
import subprocess
import sys

import numpy as np
from matplotlib.colors import to_rgba

from frictionlab.ocp.problem import DEFAULT_U_MAX
from frictionlab.cli import main
from frictionlab.ocp.ladder import BOUND, MODEL_BASED, plot_frontier, plot_ladder, run_frontier, run_ladder


def test_ladder_rows_and_bound_below_every_rung(paper):
    rows = run_ladder(paper, u_max=0.3, N=100, t_end=1.0, starts=("inverse_dynamics",))
    assert [r["rung"] for r in rows][-2:] == [MODEL_BASED, BOUND]
    assert len(rows) == 6
    bound_rms = rows[-1]["rms_rad"]
    assert all(bound_rms <= r["rms_rad"] for r in rows[:-1])
    fig, ax = plot_ladder(rows)
    assert len(ax.patches) == 6
    # the closed-loop rungs in one colour, the bound in another
    assert [p.get_facecolor() for p in ax.patches] == [to_rgba("C0")] * 5 + [to_rgba("C3")]


def test_frontier_rows_cover_every_limit(paper):
    limits = [0.2, 0.25, 0.3, 0.35, 0.45, float("inf")]
    rows = run_frontier(paper, limits, N=50, t_end=0.5)
    for um in limits:
        rungs = [r["rung"] for r in rows if r["u_max_Nm"] == um]
        assert BOUND in rungs and MODEL_BASED in rungs and len(rungs) == 6
    b = {r["u_max_Nm"]: r["rms_rad"] for r in rows if r["rung"] == BOUND}
    # A looser limit can only help (same mesh; 1e-7 rad absolute slack for solver tolerance).
    vals = [b[u] for u in sorted(limits)]
    assert all(x >= y - 1e-7 for x, y in zip(vals, vals[1:]))
    fig, ax = plot_frontier(rows)
    assert len([ln for ln in ax.lines if not ln.get_label().startswith("_")]) == 6  # plus the "no limit" marker
    assert ax.get_ylabel() == "RMS tracking error [rad]" and ax.get_yscale() == "log"
    assert {ln.get_markersize() for ln in ax.lines if not ln.get_label().startswith("_")} == {4}


def test_cli_bound_json(capsys):
    rc = main(["bound", "paper", "--json", "--t-end", "1", "--N", "100", "--starts", "inverse_dynamics",
               "--no-mesh-check"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("status", "rms_bound_rad", "rms_replay_rad", "iterations", "solve_wall_s"):
        assert key in out
    assert out["status"] == "Solve_Succeeded" and out["u_max_Nm"] == DEFAULT_U_MAX
    assert np.isfinite(out["rms_bound_rad"])


def test_cli_bound_bad_start(capsys):
    assert main(["bound", "paper", "--starts", "nonsense"]) == 2
    assert "--starts" in capsys.readouterr().err


def test_bench_script_runs():
    out = subprocess.run([sys.executable, "scripts/bench_ocp.py", "--N", "50", "--t-end", "1", "--rate", "5",
                          "--starts", "inverse_dynamics", "--neighbour", "0.01"],
                         capture_output=True, text=True, timeout=300, check=True).stdout
    assert "cmd_s" in out and "solve_s" in out and "warm_it" in out
    row = out.splitlines()[-2].split()
    assert row[0] == "50" and float(row[1]) >= float(row[5]) > 0  # the command includes its solve


def test_report_names_limits_where_the_optimum_is_no_bound():
    from frictionlab.studies.sections import _frontier_violations

    rows = [{"u_max_Nm": 0.25, "rung": MODEL_BASED, "rms_rad": 1.4e-3}, {"u_max_Nm": 0.25, "rung": BOUND, "rms_rad": 2.2e-3},
            {"u_max_Nm": 0.3, "rung": MODEL_BASED, "rms_rad": 1.1e-3}, {"u_max_Nm": 0.3, "rung": BOUND, "rms_rad": 1.6e-4},
            # Where no limit binds the model-based loop beats the discretisation floor: not a violation.
            {"u_max_Nm": 0.45, "rung": MODEL_BASED, "rms_rad": 1e-11}, {"u_max_Nm": 0.45, "rung": BOUND, "rms_rad": 3e-8}]
    text = _frontier_violations(rows)
    assert "0.25 N·m" in text and "0.00223" not in text and "0.0022 rad" in text
    assert "0.3 N·m" not in text and "0.45" not in text


def test_cli_bound_json_reports_sequence_and_binding(capsys):
    rc = main(["bound", "paper", "--json", "--t-end", "2", "--N", "100", "--rate", "5", "--starts", "homotopy",
               "--no-mesh-check"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert [lv["N"] for lv in out["mesh_sequence"]] == [50, 100]
    assert out["iterations"] == sum(lv["iterations"] for lv in out["mesh_sequence"])
    assert out["max_abs_rate_Nm_per_s"] <= 5.0 * (1 + 1e-6)
    # Honest naming and full accounting.
    assert out["certified"] is False and out["rms_best_found_rad"] == out["rms_bound_rad"]
    assert out["total_iterations"] == sum(st["iterations"] for st in out["stages"]) >= out["iterations"]
    assert out["total_wall_s"] >= out["bound_wall_s"] > 0
    assert [st["N"] for st in out["stages"] if st["stage"].startswith("start")] == [50]
    assert {"sequence", "replay_open", "replay_stabilised"} <= {st["stage"] for st in out["stages"]}
    assert out["mesh_check"] is None  # off unless --mesh-check
    assert out["replay_peak_rate_Nm_per_s"] <= 5.0 * 1.001 and out["replay_peak_torque_Nm"] <= 0.4 * 1.001
    if out["rms_achievable_rad"] is None:
        assert out["achievable_reason"]


def test_cli_bound_help_says_what_the_number_is(capsys):
    import pytest

    with pytest.raises(SystemExit):
        main(["bound", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "not a certified lower bound" in text and "rms_best_found_rad" in text and "--mesh-check" in text


def test_cli_bound_odd_N_with_sequence_is_a_config_error(capsys):
    assert main(["bound", "paper", "--N", "101"]) == 2
    err = capsys.readouterr().err
    assert "sequence" in err and "101" in err


def test_every_closed_loop_rung_runs_under_the_same_rate_limit(paper):
    """Under rate_max = 3 N·m/s every rung's applied torque (differenced on the 1 ms output grid)
    stays within the limit (0.1 %, the limits' tolerance), and the unlimited NPD loop would exceed it
    (so the limit is exercised, not vacuous)."""
    from frictionlab.ocp.ladder import closed_loop_rows

    rows = closed_loop_rows(paper, u_max=0.4, rate_max=3.0, t_end=2.0, observer_k=(1.0,))
    assert len(rows) == 5
    for r in rows:
        res = r["result"]
        assert np.max(np.abs(np.diff(res.u) / np.diff(res.t))) <= 3.0 * 1.001, r["rung"]
        assert np.max(np.abs(res.u)) <= 0.4 * 1.001
    free = {r["case"]: r["result"] for r in closed_loop_rows(paper, u_max=0.4, rate_max=float("inf"), t_end=2.0,
                                                            observer_k=(1.0,))}
    assert np.max(np.abs(np.diff(free["npd_nl_rej"].u) / np.diff(free["npd_nl_rej"].t))) > 3.0 * 1.5


def test_ladder_rungs_run_under_the_ladders_rate_limit(paper):
    """run_ladder's closed-loop rungs are those of closed_loop_rows under the same u_max and
    rate_max (3 N·m/s binds the NPD loop, see above), not under the scenario's unlimited rate."""
    from frictionlab.ocp.ladder import closed_loop_rows

    rows = run_ladder(paper, u_max=0.4, rate_max=3.0, N=50, t_end=1.0, starts=("inverse_dynamics",),
                      observer_k=(1.0,))
    want = closed_loop_rows(paper, u_max=0.4, rate_max=3.0, t_end=1.0, observer_k=(1.0,))
    assert [r["rms_rad"] for r in rows[:-1]] == [r["rms_rad"] for r in want]
