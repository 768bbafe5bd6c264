"""Torque measurement noise in the model (issue 19, item 4): the errors-in-variables fit of
ident/torque_noise.py on logs of the independent generator (tests/ident_generator.py), whose
logged torque is the applied one plus white sensor noise ("measured") or, the other noise model,
the applied torque itself with the noise in it ("applied")."""

import math

import pytest

import ident_generator as G
from frictionlab.errors import ConfigError
from frictionlab.ident.fit import fit
from frictionlab.ident.identify import identify
from frictionlab.ident.torque_noise import fit_measured, torque_floor
from frictionlab.ident.uncertainty import uncertainty

A = G.ISSUE_AXIS
FRAC = 0.01
#: The presliding parameters are not seen by a 0.6 s multi-sine; they are held at the truth.
HELD = ("sigma0", "sigma1", "vs")


def _short(noise, seed=1):
    lg, X, _ = G.simulate(A, "multisine", T=0.6, noise=noise, noise_frac=FRAC, seed=seed)
    return lg, X


def _fit(lg, X, measured):
    p = A.params()
    kw = dict(fixed={k: p[k] for k in HELD}, states=[X])
    return fit_measured([lg], p, **kw) if measured else fit([lg], p, **kw)


def test_torque_floor_reads_the_white_part_of_an_open_loop_log():
    """The start of s_u: the second difference's robust spread of the multi-sine's logged torque
    is its white noise's (1 % of Fs) within 10 % (the PD's rounding adds a little)."""
    lg, _ = _short("measured")
    assert abs(torque_floor([lg]) / (FRAC * A.Fs) - 1) < 0.10


def test_measured_noise_std_is_recovered_within_three_standard_errors():
    """On a log whose torque is measured with white noise of 1 % of Fs the variance components
    give s_u within 3 standard errors of the generator's, the standard error of a variance from
    r_w redundant torque errors being 1/√(2 r_w) in log s_u; the exact continuity holds."""
    lg, X = _short("measured")
    res = _fit(lg, X, True)
    vc = res.jac["vce"]
    assert res.continuity == "exact"
    assert vc["redundancy"] > 20
    tol = 3 / math.sqrt(2 * vc["redundancy"])
    assert abs(math.log(vc["s_u"] / (FRAC * A.Fs))) < tol, (vc, tol)
    # the position noise is the encoder's rounding, q/√12, within 10 %
    assert abs(vc["s_r_rad"] / res.jac["sig_r"] - 1) < 0.10


def test_measured_noise_model_removes_the_bias_the_applied_model_has():
    """Same log: the applied-torque model replays the sensor noise as a disturbance and puts σ2
    more than 3 of its own standard deviations off; the errors-in-variables model keeps every
    free parameter within 3 of its (wider) standard deviations of the truth."""
    lg, X = _short("measured")
    truth = A.params()
    eiv, plain = _fit(lg, X, True), _fit(lg, X, False)
    ue, up = uncertainty(eiv), uncertainty(plain)
    off = {k: abs(math.log(eiv.params[k] / truth[k])) / (ue["params"][k]["std"] / eiv.params[k]) for k in eiv.free}
    assert max(off.values()) < 3, off
    k = "sigma2"
    assert abs(math.log(plain.params[k] / truth[k])) / (up["params"][k]["std"] / plain.params[k]) > 3


def test_applied_noise_is_told_apart_by_the_motion():
    """Noise in the applied torque, which the log records: the floor is the same (both are white in
    the log), but the variance components put the sensor noise far below it, and the estimates
    and intervals are then the applied-torque model's (a near-zero s_u pins the torque errors; it
    once set the covariance's ridge and made every interval 1e-40 wide)."""
    lg, X = _short("applied")
    res, plain = _fit(lg, X, True), _fit(lg, X, False)
    assert res.jac["vce"]["s_u"] < 0.3 * torque_floor([lg])
    ue, up = uncertainty(res)["params"], uncertainty(plain)["params"]
    for k in res.free:
        assert abs(res.params[k] / plain.params[k] - 1) < 1e-6, k
        assert abs(ue[k]["std"] / up[k]["std"] - 1) < 0.02, k


def test_unknown_torque_noise_model_is_refused():
    lg, _ = _short("measured")
    with pytest.raises(ConfigError, match="torque_noise: 'current' is not one of applied, measured"):
        identify([lg], torque_noise="current")


def test_a_measured_fit_that_does_not_converge_returns_the_applied_estimate_saying_so(monkeypatch):
    """Where the errors-in-variables fit fails, the applied-torque model's penalised estimate comes
    back with the reason (identify adds it to its notes), never silently."""
    import frictionlab.ident.torque_noise as tn
    from frictionlab.ident.fit import FitError

    real = tn.fit

    def failing(*args, torque_noise=None, **kw):
        if torque_noise:
            raise FitError("output-error fit did not converge: stub; what might help: x", status="x", iterations=1)
        return real(*args, **kw)
    monkeypatch.setattr(tn, "fit", failing)
    lg, X = _short("measured")
    res = _fit(lg, X, True)
    assert res.continuity == "penalised" and "vce" not in res.jac
    assert res.jac["torque_noise_failed"] == "output-error fit did not converge: stub"


def test_cli_passes_the_torque_noise_model_and_reports_its_estimate(tmp_path, capsys, monkeypatch):
    import json

    import os

    import frictionlab.ident.identify as ident_mod
    from frictionlab.cli import main
    from frictionlab.errors import EXIT_ERROR
    from frictionlab.ident.logs import write_log

    a = A.params()
    est = {k: {"estimate": v, "std": 0.01 * v, "ci95_low": 0.98 * v, "ci95_high": 1.02 * v, "identifiable": True}
           for k, v in a.items()}
    seen = {}
    tnout = {"model": "measured", "std_Nm": 0.0039, "redundancy": 40.0, "fits": [], "converged": True}
    fake = {"status": "Solve_Succeeded", "continuity": "exact", "params": est, "correlation": {}, "residual_rms_rad": 1e-5,
            "validation_rms_rad": None, "passivity": True, "iterations": 3, "wall_s": 1.0, "s_rad": 1e-5,
            "notes": [], "checks": [], "weak": [], "model_params": est, "torque_noise": tnout}
    monkeypatch.setattr(ident_mod, "identify", lambda *args, **kw: seen.update(kw) or dict(fake))
    lg, _ = _short("measured")
    write_log(lg, tmp_path / "a.csv")
    argv = ["identify", str(tmp_path / "a.csv"), "--out", str(tmp_path / "m.toml"), "--torque-noise", "measured"]
    assert main(argv) == 0
    assert seen["torque_noise"] == "measured"
    assert "torque measured with white noise of std 0.0039 N·m (estimated)" in capsys.readouterr().out
    assert "torque measurement noise: white, std 0.0039 N·m" in (tmp_path / "m.toml").read_text()
    assert main([*argv, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["torque_noise"]["std_Nm"] == 0.0039
    # the fit's threads: one per core by default, else as given; 0 is refused by name, before any fit
    assert seen["fit_options"] == {"threads": os.cpu_count() or 1}
    assert main([*argv, "--threads", "2"]) == 0 and seen["fit_options"] == {"threads": 2}
    capsys.readouterr()
    seen.clear()
    assert main([*argv, "--threads", "0"]) == EXIT_ERROR and not seen
    assert capsys.readouterr().err == "frictionlab identify: error: --threads = 0 is invalid: must be an integer >= 1\n"


def test_bench_torque_noise_runs(capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "bench_torque_noise.py"
    spec = importlib.util.spec_from_file_location("bench_torque_noise", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--datasets", "1"]) == 0
    text = capsys.readouterr().out
    assert "measured-torque model: continuity exact in 1 of 1" in text and "sensor noise std estimated" in text


def test_measured_fit_goes_from_the_applied_estimate_straight_to_exact_continuity():
    """The errors-in-variables fit starts warm at the applied model's penalised estimate and
    skips the homotopy: one stage, exact (W None)."""
    lg, X = _short("measured")
    res = _fit(lg, X, True)
    assert len(res.jac["torque_noise_fits"]) == 1            # no refit: the stages are the first fit's
    assert [s["W"] for s in res.jac["stages"]] == [None]
