"""The ``frictionlab`` console script: each error path returns 2 with the message on stderr,
``simulate --json`` fields, ``--out`` files, and the ``scenario`` round trip."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.cli import main
from frictionlab.integrate import Horizon
from frictionlab.loop import simulate


def short_paper(tmp_path, t_end="2.0", extra=None):
    """The paper preset with a shorter horizon (and optional edits), written to a file."""
    text = scenario.preset_text("paper").replace("t_end = 20.0", f"t_end = {t_end}", 1)
    for old, new in (extra or {}).items():
        assert old in text, old
        text = text.replace(old, new, 1)
    path = tmp_path / "short.toml"
    path.write_text(text)
    return path


def run_cli(capsys, *argv):
    code = main(list(map(str, argv)))
    out, err = capsys.readouterr()
    return code, out, err


ERROR_PATHS = [
    (("simulate", "nosuch"), "frictionlab simulate: error: scenario = 'nosuch' is not a preset; presets: paper"),
    (("simulate", "paper", "--case", "nosuch"), "case = 'nosuch' is not in scenario 'paper'; available: pd_true"),
    (("scenario", "nosuch"), "frictionlab scenario: error: scenario = 'nosuch' is not a preset"),
    (("simulate", "missing/dir/x.toml"), "scenario = 'missing/dir/x.toml': no such file"),
]


@pytest.mark.parametrize("argv, expected", ERROR_PATHS, ids=[" ".join(a) for a, _ in ERROR_PATHS])
def test_error_paths_return_2_and_print_message(capsys, argv, expected):
    code, out, err = run_cli(capsys, *argv)
    assert code == 2
    assert expected in err, err
    assert "Traceback" not in err


@pytest.mark.parametrize("edit, expected", [
    ({"sigma0 = 280.0": "sigma0 = -1.0"}, "[friction]: LuGre.sigma0 = -1.0 is invalid: must be > 0"),
    ({"[plant]": "[plant]\nmass = 1.0"}, "[plant]: unknown key(s) ['mass']; allowed: ['m']"),
    ({'kind = "paper"': 'kind = "chirp"'}, "[reference] kind = 'chirp' is invalid: must be one of"),
    ({"t_end = 2.0": "t_end = 2.0 x"}, "scenario TOML is malformed"),
])
def test_bad_scenario_file_returns_2(capsys, tmp_path, edit, expected):
    path = short_paper(tmp_path, extra=edit)
    code, _, err = run_cli(capsys, "simulate", path)
    assert code == 2 and expected in err, err


def test_integration_failure_returns_2_with_case_and_time(capsys, tmp_path):
    path = short_paper(tmp_path, extra={"rtol = 1e-7": "rtol = 1e-10", "atol = 1e-9": "atol = 1e-12",
                                        "max_num_steps = 100000": "max_num_steps = 20",
                                        "dt_out = 0.001": "dt_out = 0.5"})
    code, _, err = run_cli(capsys, "simulate", path, "--case", "npd_nl_rej")
    assert code == 2
    assert "frictionlab simulate: error: case 'npd_nl_rej': CVODES failed near t = " in err, err
    assert "CV_TOO_MUCH_WORK" in err


def test_argparse_errors_exit_2(capsys):
    for argv in ([], ["simulate"], ["nosuchcommand"], ["simulate", "paper", "--bogus"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        assert "usage: frictionlab" in capsys.readouterr().err


def test_simulate_json_fields(capsys, tmp_path, paper):
    path = short_paper(tmp_path)
    code, out, err = run_cli(capsys, "simulate", path, "--json", "--case", "pd_true", "--case", "npd_nl_rej")
    assert code == 0, err
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["case"] for r in rows] == ["pd_true", "npd_nl_rej"]
    for row in rows:
        for key in ("case", "rms_rad", "max_abs_error_rad", "sim_wall_s"):
            assert key in row, (key, row)
        assert row["rms_rad"] > 0 and row["max_abs_error_rad"] >= row["rms_rad"] and row["sim_wall_s"] > 0
        # the same numbers as the library call (deterministic: same model, same tolerances)
        res = simulate(paper.plant, paper.reference, paper.case(row["case"]), horizon=Horizon(2.0, 1e-3),
                       tol=paper.tolerances, actuator=paper.actuator)
        assert row["rms_rad"] == pytest.approx(res.metrics["rms_rad"], rel=1e-12)
        assert row["max_abs_error_rad"] == pytest.approx(res.metrics["max_abs_error_rad"], rel=1e-12)
    assert rows[1]["observer"] == "nonlinear" and rows[1]["controller"] == "npd" and rows[1]["rejection"] is True


def test_simulate_table_prints_every_case(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "simulate", short_paper(tmp_path, t_end="0.5"))
    assert code == 0
    lines = out.splitlines()
    assert lines[0].startswith("scenario paper: 0.5 s")
    for name in ("pd_true", "pd_lin", "pd_lin_rej", "pd_nl", "pd_nl_rej", "npd_nl_rej", "npd_lin_rej"):
        row = next(line for line in lines if line.startswith(name + " "))
        float(row.split()[4])                                   # the RMS column is a number


def test_simulate_out_writes_csv_and_png(capsys, tmp_path):
    out_dir = tmp_path / "results"
    code, _, err = run_cli(capsys, "simulate", short_paper(tmp_path, t_end="1.0"), "--case", "pd_nl_rej",
                           "--out", out_dir)
    assert code == 0, err
    with open(out_dir / "pd_nl_rej.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t", "xr", "vr", "x", "v", "z", "xhat", "vhat", "F", "Fhat", "u", "e"]
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (1001, 12)                            # 1 s on a 1 ms grid
    np.testing.assert_allclose(data[:, 0], np.linspace(0, 1, 1001), atol=1e-12)
    np.testing.assert_allclose(data[:, -1], data[:, 1] - data[:, 3], atol=1e-11)   # e = xr − x
    png = (out_dir / "pd_nl_rej.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_scenario_paper_round_trips(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "scenario", "paper")
    assert code == 0
    printed = scenario.parse(out)
    preset = scenario.load("paper")
    for attr in ("name", "plant", "reference", "horizon", "tolerances", "actuator", "observers", "controllers",
                 "cases", "sampling"):
        assert getattr(printed, attr) == getattr(preset, attr), attr
    # the documented workflow: print, save, edit, run the copy
    path = tmp_path / "my.toml"
    path.write_text(out.replace("t_end = 20.0", "t_end = 0.2"))
    code, out2, err = run_cli(capsys, "simulate", path, "--case", "pd_true", "--json")
    assert code == 0, err
    assert json.loads(out2)["case"] == "pd_true"


def test_console_entry_point_runs():
    proc = subprocess.run([sys.executable, "-m", "frictionlab.cli", "scenario", "nosuch"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "is not a preset" in proc.stderr
