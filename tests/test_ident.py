"""Identification: log round trip, bad input, the fit model against the sampled plant step, and a
short output-error fit on noise-free synthetic data."""

import json

import numpy as np
import pytest

from frictionlab.cli import main
from frictionlab.errors import ConfigError
from frictionlab.ident import experiments as ex
from frictionlab.ident.fit import fit, interval_function
from frictionlab.ident.identify import identify
from frictionlab.ident.logs import Log, read_log, write_log
from frictionlab.ident.params import PARAM_NAMES, parse_fix, plant_vector
from frictionlab.ident.runner import run
from frictionlab.ident.uncertainty import passivity, reduced_jacobian, theta_covariance, uncertainty
from frictionlab.model.friction import LuGre
from frictionlab.model.plant import Plant

PAPER = Plant(m=0.0025, friction=LuGre(sigma2=0.005))
Q16 = 2 * np.pi / 65536


def _log(n=50, **kw):
    t = np.arange(n) * 1e-3
    return dict(t=t, y=np.sin(t), u=np.cos(t), **kw)


def test_log_round_trip_is_exact(tmp_path):
    lg = Log(**_log(kind="presliding", name="x", meta={"seed": "3"}))
    write_log(lg, tmp_path / "a.csv")
    back = read_log(tmp_path / "a.csv")
    assert back.kind == "presliding" and back.meta["seed"] == "3"
    for c in ("t", "y", "u"):
        np.testing.assert_array_equal(getattr(back, c), getattr(lg, c))


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(u=d["u"][:-1]), "unequal lengths"),
    (lambda d: d["t"].__setitem__(10, d["t"][9]), "row 11"),
    (lambda d: d["y"].__setitem__(7, np.nan), "row 8, column y"),
    (lambda d: d["t"].__setitem__(slice(20, None), d["t"][20:] + 0.5), "uniformly sampled"),
])
def test_bad_logs_name_row_and_field(edit, message):
    d = _log()
    edit(d)
    with pytest.raises(ConfigError, match=message):
        Log(**d, name="bad.csv")


def test_csv_errors_name_file_row_column(tmp_path):
    p = tmp_path / "b.csv"
    p.write_text("t,y,u\n0,0,0\n0.001,abc,0\n0.002,0,0\n")
    with pytest.raises(ConfigError, match=r"b\.csv: row 2 \(line 3\), column y = 'abc'"):
        read_log(p)
    p.write_text("t,y\n0,0\n")
    with pytest.raises(ConfigError, match=r"lacks column\(s\) \['u'\]"):
        read_log(p)
    p.write_text("t,y,u\n0,0,0\n0.001,0\n0.002,0,0\n")   # a short row: its row and column are named
    with pytest.raises(ConfigError, match=r"b\.csv: row 2 \(line 3\), column u is empty"):
        read_log(p)
    p.write_text("t,y,u\n0,0,0\n0.001,,0\n0.002,0,0\n")
    with pytest.raises(ConfigError, match=r"row 2 \(line 3\), column y is empty"):
        read_log(p)


def test_fix_names_and_values_are_checked():
    assert parse_fix(["m=0.0025", "sigma2=0"]) == {"m": 0.0025, "sigma2": 0.0}
    with pytest.raises(ConfigError, match=r"unknown parameter 'J'; allowed: \['m', 'sigma0'"):
        parse_fix(["J=0.1"])
    with pytest.raises(ConfigError, match="must be NAME=VALUE"):
        parse_fix(["m"])
    with pytest.raises(ConfigError, match="must be finite and > 0"):
        parse_fix(["Fc=-1"])


def test_fit_model_matches_the_sampled_plant_step():
    """The symbolic-parameter interval model against the sampled loop's RK4 step (20 substeps of
    50 µs): the 4-substep fit model must agree to RK4's error, far below the encoder quantum."""
    rows = ex.presliding_rows(PAPER, 1e-3)
    out = run(PAPER, 1e-3, rows, qstep=0.0)
    M, k0 = 60, 2300                 # inside the chirp: the axis oscillates in presliding
    F = interval_function(M, 4)
    x0 = [out["x"][k0], out["v"][k0], out["z"][k0]]
    _, y = F(x0, plant_vector(PAPER), rows["uff"][k0:k0 + M].reshape(1, -1), 1e-3)
    y = np.asarray(y).ravel()
    assert np.ptp(out["x"][k0:k0 + M]) > 5e-5           # the window moves: the check can fail
    err = np.max(np.abs(y - out["x"][k0:k0 + M]))
    assert err < 1e-3 * Q16, err


def test_too_still_log_is_refused():
    lg, _ = ex.make_experiment(PAPER, "presliding", ex.Setup(), seed=0)
    with pytest.raises(ConfigError, match="too short or too still to contain a breakaway"):
        identify([lg])


def test_torque_in_wrong_unit_is_refused():
    lg, _ = ex.make_experiment(PAPER, "excitation", ex.Setup(), seed=0)
    milli = Log(t=lg.t, y=lg.y, u=lg.u / 1000, kind=lg.kind, name="kNm.csv")
    with pytest.raises(ConfigError, match=r"kNm\.csv: column u .* must be in N·m"):
        identify([milli], m_ref=0.0025)


def test_torque_1000x_too_large_is_refused_before_the_fit():
    """u in mN·m logged as N·m: the accelerating windows imply an inertia 1000x the reference, and
    identify refuses before fitting (a fit would take a minute and return nonsense)."""
    logs = [ex.make_experiment(PAPER, k, ex.Setup(), seed=0)[0] for k in ("stribeck", "presliding", "excitation")]
    big = [Log(t=lg.t, y=lg.y, u=1000 * lg.u, kind=lg.kind, name=f"{lg.kind}_mNm.csv") for lg in logs]
    with pytest.raises(ConfigError, match=r"stribeck_mNm\.csv.*column u implies an inertia .*must be in N·m"):
        identify(big, m_ref=0.0025)


def _short_problem():
    lg, truth = ex.make_experiment(PAPER, "excitation", ex.Setup(), seed=0)
    n = 2000
    short = Log(t=lg.t[:n], y=lg.y[:n], u=lg.u[:n], kind="excitation", name="short")
    p_true = truth["params"]
    fixed = {k: p_true[k] for k in ("sigma2", "Fc", "Fs", "vs")}
    start = {**p_true, "m": 1.2 * p_true["m"], "sigma0": 0.8 * p_true["sigma0"], "sigma1": 1.5 * p_true["sigma1"]}
    return short, start, fixed, p_true


def test_coarse_encoder_flags_presliding_parameters_whatever_the_intervals_say():
    """2^12 counts: the quantum (1.5e-3 rad) exceeds the presliding range Fs/σ0 (1.4e-3 rad). The
    information at the truth, quantisation modelled as white noise, gives σ0 and σ1 intervals under
    ±0.1 % (±0.015 % and ±0.06 % measured); the data check overrules them (identifiable: false,
    unbounded) and leaves the rest."""
    setup = ex.Setup(encoder_counts=4096, torque_noise_std=0.005 * 0.39)
    runs = [ex.make_experiment(PAPER, k, setup, seed=0, states=True) for k in ("stribeck", "presliding", "excitation")]
    p_true = runs[0][1]["params"]
    out = identify([lg for lg, _ in runs], m_ref=PAPER.m, fit_options={"optimise": False},
                   start=(p_true, [tr["states"] for _, tr in runs]))
    assert out["status"] == "evaluated" and out["continuity"] == "exact"
    checks = {c["check"]: c for c in out["checks"]}
    assert list(checks) == ["encoder_vs_presliding", "rate_vs_resonance", "steady_vs_stribeck"]
    assert checks["encoder_vs_presliding"]["blind"] == ["sigma0", "sigma1"]
    for k in ("sigma0", "sigma1"):
        assert out["params"][k]["identifiable"] is False and out["params"][k]["ci95_high"] is None, k
        assert any(w["sentence"].startswith(f"{k} is not identifiable") for w in out["weak"])
    for k in ("m", "sigma2", "Fc", "Fs", "vs"):
        e = out["params"][k]
        assert e["identifiable"] and e["ci95_low"] <= p_true[k] <= e["ci95_high"], (k, e)


@pytest.fixture(scope="module")
def short_fit():
    """2 s of the excitation experiment (sine reversals under the paper's PD), noise-free, static
    friction fixed at the truth: m, sigma0, sigma1 from the encoder position alone."""
    short, start, fixed, p_true = _short_problem()
    return fit([short], start, fixed=fixed), p_true


def test_exact_stage_failure_is_reported_not_hidden(monkeypatch, short_fit):
    """An exact stage that does not converge (here: no iterations allowed) leaves the one-step
    estimate (the exact problem's Gauss-Newton step from the penalised solution), labelled as
    such; never an exact-looking result. The step takes m and σ0 to within a quarter of the
    penalised estimate's distance from the exact one (measured: 0.23 and 0.20); σ1, the weakest,
    it moves past it (2.5x the distance), which is why no interval is claimed for either."""
    import frictionlab.ident.fit as fit_mod

    short, start, fixed, _ = _short_problem()
    pen = fit([short], start, fixed=fixed, exact=False)
    monkeypatch.setattr(fit_mod, "EXACT_ATTEMPTS", ((0, {}), (0, {"nlp_scaling_method": "none"})))
    res = fit([short], start, fixed=fixed)
    assert res.continuity == "one-step"
    # the penalised stage, the first exact attempt, the one-step, the last attempt without
    # chattering windows (fit.chatter_runs; before the second exact attempt, because the model
    # chatters at the penalised solution), and the second exact attempt, each on the record
    st_ = res.jac["stages"]
    assert [s["W"] for s in st_] == [1.0, None, None, None, None]
    assert st_[1]["status"] == st_[4]["status"] == "Maximum_Iterations_Exceeded"
    assert st_[2]["status"] == "one-step" and 1 < st_[2]["max_factor"] < fit_mod.ONE_STEP_MAX_FACTOR
    assert st_[3]["excluded"] >= 1 and "excluded" not in res.jac
    exact, _ = short_fit
    for k in ("m", "sigma0"):
        assert abs(res.params[k] - exact.params[k]) < 0.3 * abs(pen.params[k] - exact.params[k]), k
    # the one-step's residuals and nodes are the penalised solution's, where it was linearised
    np.testing.assert_array_equal(res.residuals[0], pen.residuals[0])


def test_short_fit_recovers_inertia(short_fit):
    """Noise-free data: what remains is quantisation (2^16 counts) and the fit's coarser RK4 step.
    m is seen by every acceleration: within 1 %; the residual is at the quantisation level
    (uniform rounding: q/√12 = 2.8e-5 rad)."""
    res, p_true = short_fit
    assert res.success and res.continuity == "exact"
    assert abs(res.params["m"] / p_true["m"] - 1) < 0.01
    rms = float(np.sqrt(np.mean(res.residuals[0] ** 2)))
    assert rms < 2 * Q16 / np.sqrt(12)


def test_short_fit_intervals_are_honest(short_fit):
    """The truth lies in the 95 % interval of every identifiable parameter, or the parameter is
    flagged with an unbounded interval; the fixed ones are reported as fixed."""
    res, p_true = short_fit
    u = uncertainty(res)
    for k in ("m", "sigma0", "sigma1"):
        e = u["params"][k]
        if e["identifiable"]:
            assert e["ci95_low"] <= p_true[k] <= e["ci95_high"], (k, e, p_true[k])
        else:
            assert e["ci95_high"] is None
    assert u["params"]["Fc"]["fixed"]
    assert isinstance(passivity(u["params"]), bool)


def test_kkt_covariance_equals_single_shooting(short_fit):
    """Independent reference for the covariance: where the open-loop replay is stable (2 s of
    sine reversals), the single-shooting sensitivities exist; (J_redᵀJ_red)⁻¹, initial state
    eliminated by a Schur complement, must equal the parameter block of the KKT inverse. 1e-5
    relative: both are LU solves of matrices with condition ~1e8 (measured agreement 1e-7)."""
    res, _ = short_fit
    C_kkt, _, _ = theta_covariance(res)
    J, nf = reduced_jacobian(res)
    F = J.T @ J
    S = F[:nf, :nf] - F[:nf, nf:] @ np.linalg.solve(F[nf:, nf:], F[nf:, :nf])
    C_ss = np.linalg.inv(S)
    assert np.abs(C_kkt - C_ss).max() <= 1e-5 * np.abs(C_ss).max()


def test_param_table_shows_narrow_and_unbounded_intervals():
    """A ±1e-8 relative interval prints with ends distinct from the estimate; an unidentifiable
    parameter prints 'unbounded', never a number."""
    from frictionlab.commands.identify import param_table

    params = {k: {"estimate": 1.0, "std": 0.01, "ci95_low": 0.98, "ci95_high": 1.02, "identifiable": True}
              for k in PARAM_NAMES}
    params["Fc"] = {"estimate": 0.22, "std": 4.8e-9, "ci95_low": 0.22 - 9.4e-9, "ci95_high": 0.22 + 9.4e-9,
                    "identifiable": True}
    params["sigma1"] = {"estimate": 6e3, "std": None, "ci95_low": 0.0, "ci95_high": None, "identifiable": False}
    rows = {line.split()[0]: line.split() for line in param_table(params)[1:]}
    assert rows["Fc"][3] != rows["Fc"][1] != rows["Fc"][4]          # name, estimate, std, low, high
    assert float(rows["Fc"][3]) < 0.22 < float(rows["Fc"][4])
    assert rows["sigma1"][2:5] == ["unbounded", "0", "unbounded"] and rows["sigma1"][5] == "False"


def test_experiment_cli_writes_log_and_truth(tmp_path):
    out = tmp_path / "s.csv"
    assert main(["experiment", "paper", "--kind", "presliding", "--out", str(out), "--seed", "2"]) == 0
    lg = read_log(out)
    truth = json.loads((tmp_path / "s.truth.json").read_text())
    assert lg.kind == "presliding" and truth["params"]["sigma0"] == 280.0
    assert abs(lg.Ts - 1e-3) < 1e-12 and lg.quantum == pytest.approx(Q16, rel=1e-9)


def test_identify_cli_bad_input_writes_nothing(tmp_path, capsys):
    log = tmp_path / "e.csv"
    assert main(["experiment", "paper", "--kind", "presliding", "--out", str(log)]) == 0
    model = tmp_path / "m.toml"
    assert main(["identify", str(log), "--out", str(model), "--fix", "mass=1"]) == 2
    assert "unknown parameter 'mass'" in capsys.readouterr().err
    bad = tmp_path / "nan.csv"
    bad.write_text("t,y,u\n0,0,0\n0.001,nan,0\n0.002,0,0\n")
    assert main(["identify", str(bad), "--out", str(model)]) == 2
    assert "row 2, column y" in capsys.readouterr().err
    assert main(["identify", str(log), "--out", str(model)]) == 2
    assert "breakaway" in capsys.readouterr().err
    assert not model.exists() and not list(tmp_path.glob(".m.toml.*"))
