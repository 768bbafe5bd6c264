"""Identification on logs of a second, independent generator (issue 19): the scipy LuGre of
tests/ident_generator.py, in designs ``frictionlab experiment`` does not make (a PID position
loop at constant velocities, ramps and a 5 Hz sine below breakaway, a multi-sine through
breakaway), with the logged torque = applied + white measurement noise of 0.5 % of Fs."""

import functools

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import ident_generator as G
from conftest import shared_scope
from frictionlab.cli import main
from frictionlab.errors import ConfigError
from frictionlab.ident import initial as ini
from frictionlab.ident.checks import data_checks
from frictionlab.ident.fit import FitError, fit
from frictionlab.ident.identify import identify
from frictionlab.ident.logs import Log, write_log

ISSUE_DESIGNS = ("constant_velocity", "ramps_and_sine", "multisine")


@pytest.fixture(scope=shared_scope("session"))
def gen():
    """Generator logs, made once per session per (axis, design, noise, counts, seed)."""
    @functools.lru_cache(maxsize=None)
    def one(axis: str, design: str, noise: str = "measured", counts: int = 65536, seed: int = 0):
        ax = {"issue": G.ISSUE_AXIS, "olsson": G.OLSSON_AXIS}[axis]
        return G.simulate(ax, design, noise=noise, counts=counts, seed=seed)
    return one


def test_generator_integrates_to_its_tolerance_and_is_the_lugre_it_claims(gen):
    """The per-sample LSODA run against one Radau run at rtol 1e-12 (the same held torques): the
    states agree far below an encoder count (9.6e-5 rad). At the held constant velocity the mean
    applied torque is the static map Fc + (Fs − Fc)e^−(v/vs)² + σ2 v (within 1 %: the PID's
    ripple)."""
    a = G.ISSUE_AXIS
    lg, X, U = gen("issue", "multisine")
    n = 400
    s, ref = np.zeros(3), []
    for k in range(n):
        ref.append(s)
        s = solve_ivp(G.rhs, (0, lg.Ts), s, method="Radau", args=(U[k], a), rtol=1e-12, atol=1e-14).y[:, -1]
    assert np.max(np.abs(np.array(ref).T[0] - X[0, :n])) < 1e-7
    lg, X, U = gen("issue", "constant_velocity")
    for v in (1.0, -1.0, -0.3):           # on the rising branch, where the PID holds the level
        at = np.abs(X[1] - v) < 2e-3 * abs(v)
        k = np.flatnonzero(at)[len(np.flatnonzero(at)) // 2:]          # the settled half of the level
        F = np.sign(v) * (a.Fc + (a.Fs - a.Fc) * np.exp(-(v / a.vs) ** 2)) + a.sigma2 * v
        assert abs(np.mean(U[k]) - F) < 0.01 * abs(F), v


def test_generator_presliding_does_not_excite_the_resonance_and_the_chirp_does(gen):
    """The issue's presliding design stays below breakaway and puts under 1 % of its torque power
    near the 55 Hz resonance, at 15x the noise floor's density; the chirp 39 % at 6700x.
    ``identify`` reads that from the log."""
    a = G.ISSUE_AXIS
    f_r = np.sqrt(a.sigma0 / a.m) / (2 * np.pi)
    ramps, chirp = gen("issue", "ramps_and_sine")[0], gen("issue", "chirp")[0]
    assert np.max(np.abs(ramps.u)) < 0.87 * a.Fs and np.ptp(ramps.y) < 100 * ramps.quantum
    frac, over = ini.resonance_excitation(ramps, f_r)
    assert frac < 0.1 * ini.EXCITED_FRACTION and over < 0.5 * ini.EXCITED_OVER_NOISE
    frac, over = ini.resonance_excitation(chirp, f_r)
    assert frac > 10 * ini.EXCITED_FRACTION and over > 10 * ini.EXCITED_OVER_NOISE


def _issue_logs(gen, noise="measured", presliding="ramps_and_sine"):
    return [gen("issue", d, noise)[0] for d in ("constant_velocity", presliding, "multisine")]


@pytest.mark.parametrize("noise", ["measured", "applied"])
def test_issue_logs_give_physical_starts_and_data_checks(gen, noise):
    """The issue's failure: on main the presliding fit of the ramps-and-sine log returned
    m = 9e-10 kg·m² and σ1 = 66 (the static map a wrong minimum too), the data check put the
    resonance at 36 kHz and called σ0 blind, and identify stopped at the unit check. Now: m from the
    accelerating windows (within 10 %), σ0 bounded by the presliding travel, σ1 within 10x
    critical damping, the resonance from the data (58 Hz against 55 true), not excited, so σ1 is
    flagged and a chirp named."""
    a = G.ISSUE_AXIS
    p0, notes = ini.initial_estimates(_issue_logs(gen, noise))
    assert abs(p0["m"] / a.m - 1) < 0.10, p0
    ev = p0.pop("_evidence")
    p0.pop("_m_dynamic")
    for k in ("Fc", "Fs", "sigma2", "vs"):
        assert abs(p0[k] / getattr(a, k) - 1) < 0.10, (k, p0)
    assert 0.5 < p0["sigma0"] / a.sigma0 < 2, p0
    assert 0 <= p0["sigma1"] <= 10 * 2 * np.sqrt(p0["sigma0"] * p0["m"])
    assert ev["excited"] is False and 45 < ev["resonance_hz"] < 70, ev
    checks = {c["check"]: c for c in data_checks(_issue_logs(gen, noise), p0, ev)}
    assert checks["rate_vs_resonance"]["blind"] == [] and "(from the presliding travel" in \
        checks["rate_vs_resonance"]["sentence"]
    res = checks["resonance_excited"]
    assert res["blind"] == ["sigma1"] and "add a chirp through it" in res["sentence"]


def test_coarse_encoder_presliding_is_flagged_from_the_logs_travel(gen):
    """2^12 counts: the ramps-and-sine log spans 3 counts. On main the crude σ0 start Fs/(20 quanta)
    made the encoder check pass by construction ("20 counts"); now the log's own travel decides,
    σ0 and σ1 are flagged and a finer encoder or a larger presliding travel is named."""
    logs = [gen("issue", d, "measured", 4096)[0] for d in ISSUE_DESIGNS]
    p0, _ = ini.initial_estimates(logs)
    ev = p0.pop("_evidence")
    p0.pop("_m_dynamic", None)
    enc = {c["check"]: c for c in data_checks(logs, p0, ev)}["encoder_vs_presliding"]
    assert enc["ok"] is False and enc["blind"] == ["sigma0", "sigma1"]
    assert "ramps_and_sine.csv spans only 3 counts" in enc["sentence"]


def test_excited_presliding_gives_m_from_the_resonance_cross_checked(gen):
    """With a chirp as the presliding log the resonance is excited: m comes from it, agreeing with
    the accelerating windows (within 1.5x), and no σ1 flag is raised."""
    a = G.ISSUE_AXIS
    p0, notes = ini.initial_estimates(_issue_logs(gen, presliding="chirp"))
    ev = p0.pop("_evidence")
    assert ev["excited"] is True and ev["band_fraction"] > ini.EXCITED_FRACTION
    assert any("m from its resonance" in n for n in notes), notes
    assert abs(p0["m"] / a.m - 1) < 0.2 and abs(p0["sigma0"] / a.sigma0 - 1) < 0.5, p0
    checks = data_checks(_issue_logs(gen, presliding="chirp"), p0, ev)
    assert "resonance_excited" not in [c["check"] for c in checks]


def test_an_inconsistent_resonance_start_is_named_with_its_source(gen, monkeypatch):
    """A presliding fit that returns the issue's m = 1.8e-7 and σ1 = 268 from an excited log: m is
    kept from the accelerating windows and σ1 bounded at 10x critical, each named as a start out
    of bounds with the log it came from."""
    monkeypatch.setattr(ini, "presliding_fit", lambda *a, **k: (1.8e-7, 260.0, 268.0))
    p0, notes = ini.initial_estimates(_issue_logs(gen, presliding="chirp"))
    assert abs(p0["m"] / G.ISSUE_AXIS.m - 1) < 0.1
    assert p0["sigma1"] == pytest.approx(20 * np.sqrt(p0["sigma0"] * p0["m"]))
    text = "\n".join(notes)
    assert "start out of bounds: m = 1.8e-07 kg·m² from the resonance of chirp.csv" in text
    assert "start out of bounds: sigma1 = 268" in text and "critical damping" in text


def test_a_start_the_model_cannot_integrate_is_named_not_invalid_number(gen):
    """The issue's broken start (m = 1.8e-7, σ1 = 268) given to the fit directly: RK4 at any
    affordable substep diverges, so the fit refuses to start with a message naming the start and
    what might help, not Ipopt's Invalid_Number_Detected at iteration 0."""
    lg = gen("issue", "multisine")[0]
    short = Log(t=lg.t[:400], y=lg.y[:400], u=lg.u[:400], name="short")
    a = G.ISSUE_AXIS.params()
    with pytest.raises(FitError, match=r"cannot start: the model diverges at the start .*"
                       r"m=1\.8e-07.*what might help: --fix"):
        fit([short], {**a, "m": 1.8e-7, "sigma1": 268.0}, fixed={k: a[k] for k in ("Fc", "Fs", "vs", "sigma2")})


def test_a_start_at_the_damping_bound_is_integrated_stably(gen, monkeypatch):
    """A light axis (m/4) started with σ1 at the bound, 10x critical: at main's fixed 4 RK4 substeps
    per sample the model diverges within milliseconds ((2σ1 + σ2)/m·h = 3.4, past RK4's 2.78);
    the substeps adapt to the start's fastest eigenvalue and the replay stays finite, in the
    validation simulation and at the fit's start."""
    import frictionlab.ident.fit as fit_mod

    lg = gen("issue", "multisine")[0]
    a = G.ISSUE_AXIS.params()
    m = a["m"] / 4
    start = {**a, "m": m, "sigma1": 10 * 2 * np.sqrt(a["sigma0"] * m)}
    assert np.all(np.isfinite(fit_mod.simulate_log(lg, start)))
    short = Log(t=lg.t[:200], y=lg.y[:200], u=lg.u[:200], name="short")
    res = fit([short], start, fixed={k: a[k] for k in ("Fc", "Fs", "vs", "sigma2", "sigma0")}, max_iter=40,
              exact=False)
    assert all(np.all(np.isfinite(r)) for r in res.residuals)
    monkeypatch.setattr(fit_mod, "STABILITY_MARGIN", 0.0)        # main: h = 250 µs whatever the start
    with pytest.raises(FitError, match="diverged near t = 0.00"):
        fit_mod.simulate_log(lg, start)


# Bad input (issue 19): each a ConfigError naming the file or the option.

def test_flipped_torque_or_encoder_sign_is_refused_naming_the_file(gen, tmp_path, capsys):
    logs = _issue_logs(gen)
    flipped = Log(t=logs[2].t, y=-logs[2].y, u=logs[2].u, kind="excitation", name="flipped.csv")
    with pytest.raises(ConfigError, match=r"flipped\.csv: the torque does negative work .*flipped encoder or torque sign"):
        identify([logs[0], logs[1], flipped], m_ref=0.0025)
    for i, lg in enumerate(logs):
        write_log(lg, tmp_path / f"{i}.csv")
    neg = Log(t=logs[0].t, y=logs[0].y, u=-logs[0].u, kind="stribeck", name="n")
    write_log(neg, tmp_path / "neg.csv")
    assert main(["identify", str(tmp_path / "neg.csv"), str(tmp_path / "1.csv"), "--out", str(tmp_path / "m.toml")]) == 2
    err = capsys.readouterr().err
    assert "neg.csv: the torque does negative work" in err and "Traceback" not in err
    assert not (tmp_path / "m.toml").exists()


def test_logs_of_different_sample_rates_are_refused_naming_both(gen):
    logs = _issue_logs(gen)
    half = Log(t=logs[2].t[::2], y=logs[2].y[::2], u=logs[2].u[::2], kind="excitation", name="500Hz.csv")
    with pytest.raises(ConfigError, match=r"500Hz\.csv: sampled at 500 Hz .*constant_velocity\.csv at 1000 Hz.*"
                                          r"share one sample rate"):
        identify([logs[0], logs[1], half], m_ref=0.0025)


@pytest.mark.parametrize("fix, match", [
    ({"sigma1": 500.0}, r"--fix sigma1=500 is outside the physical bounds \[0, "),
    ({"m": 0.05}, r"--fix m=0.05 is outside the physical bounds \[0.000\d+, 0.0\d+\] kg m\^2: the logs' accelerating"),
    ({"Fc": 5.0}, r"--fix Fc=5 is outside the physical bounds \(0, "),
])
def test_fix_outside_the_physical_bounds_is_refused_naming_the_option(gen, fix, match):
    with pytest.raises(ConfigError, match=match):
        identify(_issue_logs(gen), fixed=fix, m_ref=fix.get("m", 0.0025) if "m" not in fix else None)


def test_cli_prints_the_starts_and_writes_rejected_ones_into_the_model(gen, tmp_path, capsys, monkeypatch):
    """The text output names every start's source, a start out of bounds included, and the model
    file keeps the out-of-bounds note (the fit itself is replaced by its result: this is the
    printing, the fit is tested above)."""
    import frictionlab.ident.identify as ident_mod

    a = G.ISSUE_AXIS.params()
    est = {k: {"estimate": v, "std": 0.01 * v, "ci95_low": 0.98 * v, "ci95_high": 1.02 * v, "identifiable": True}
           for k, v in a.items()}
    note = "start out of bounds: m = 1.8e-07 kg·m² from the resonance of ramps.csv is 7.5e-05x the m = 0.0024"
    fake = {"status": "Solve_Succeeded", "continuity": "exact", "params": est, "correlation": {}, "residual_rms_rad": 1e-5,
            "validation_rms_rad": None, "passivity": True, "iterations": 3, "wall_s": 1.0, "s_rad": 1e-5,
            "notes": ["m from 64 accelerating windows", note], "checks": [], "weak": [], "model_params": est}
    monkeypatch.setattr(ident_mod, "identify", lambda *args, **kw: dict(fake))
    logs = _issue_logs(gen)
    for i, lg in enumerate(logs):
        write_log(lg, tmp_path / f"{i}.csv")
    assert main(["identify", *(str(tmp_path / f"{i}.csv") for i in range(3)), "--out", str(tmp_path / "m.toml")]) == 0
    text = capsys.readouterr().out
    assert "  start: m from 64 accelerating windows" in text and f"  start: {note}" in text
    assert f"# note: {note}" in (tmp_path / "m.toml").read_text()


@pytest.mark.parametrize("noise", ["measured", "applied"])
def test_chatter_runs_are_the_pid_log_slow_levels_not_the_reversals(gen, noise):
    """Why the exact stage did not converge on these logs (docs/calibrate.md): at the PID's
    levels of 0.005 and 0.002 rad/s (and the final stop) the velocity ripple of the encoder-driven
    loop exceeds the level, so the velocity crosses zero hundreds of times with the bristle
    loaded. ``chatter_runs`` finds exactly those windows on the true states, and none among the
    multi-sine's clean reversals or in the fast levels."""
    from frictionlab.ident.fit import chatter_runs

    p = G.ISSUE_AXIS.params()
    log, X, _ = gen("issue", "constant_velocity", noise)
    runs = chatter_runs(X, p, 20)
    spans = [(log.t[a * 20], log.t[min(len(log.t), b * 20) - 1]) for a, b, _ in runs]
    # the slow holds: +0.005 and +0.002 at 2.62-4.75 s, -0.005, -0.002 and the stop at 7.37-10.0 s
    assert len(spans) == 2 and 2.5 < spans[0][0] < 2.7 and 4.7 < spans[0][1] < 4.85, spans
    assert 7.25 < spans[1][0] < 7.4 and spans[1][1] > 9.5, spans
    assert all(c > 100 for _, _, c in runs)
    _, Xm, _ = gen("issue", "multisine", noise)
    assert chatter_runs(Xm, p, 20) == []


@pytest.mark.slow
def test_exact_stage_converges_without_the_chattering_windows_and_says_so(gen, capfd):
    """The fault: on these logs (applied noise, seed 1) both exact attempts fail and the estimate
    was the penalised one, σ0 −8.5 %, σ2 +2.6 %, Fs +0.93 %, its intervals missing the truth. The
    one-step estimate (σ0 −0.8 %) starts the last fit, which leaves out the PID log's chattering
    slow levels: a penalised stage, then exact continuity on the rest, named in a note, every estimate within
    0.01 % (measured: 0.008 % at most) and inside its 95 % interval. (From the penalised
    parameters instead, that attempt failed on this seed; on seed 0 it converged to a local
    minimum whose intervals all missed: docs/calibrate.md.)"""
    logs = [G.simulate(G.ISSUE_AXIS, d, noise="applied", seed=1)[0] for d in ISSUE_DESIGNS]
    out = identify(logs, m_ref=G.ISSUE_AXIS.m)
    # a trial point where the model diverges (one on this seed) is a rejected step, said nowhere
    assert "NaN detected" not in capfd.readouterr().err
    assert out["continuity"] == "exact"
    assert any(n.startswith("exact continuity only with these chattering windows left out") for n in out["notes"])
    # the one-step, then on the logs without the chatter a penalised stage and the exact one
    assert [s["status"] for s in out["stages"]][-3] == "one-step"
    assert out["stages"][-2]["W"] == 1.0 and out["stages"][-1]["W"] is None
    assert {s["status"] for s in out["stages"][-2:]} <= {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
    truth = G.ISSUE_AXIS.params()
    for k in ("m", "sigma0", "sigma2", "Fc", "Fs", "vs"):
        e = out["params"][k]
        assert abs(e["estimate"] / truth[k] - 1) < 1e-4, k
        assert e["identifiable"] and e["ci95_low"] <= truth[k] <= e["ci95_high"], (k, e)
