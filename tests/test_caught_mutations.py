"""Tests for mutations that survived the suite (issue 23): the hand mutations, each against a
reference computed here independently of the code under test (numpy/scipy closed forms, a
simulated signal of known frequency, the tuner's own training draws, a store written twice;
scripts/mutation.py --table applies each and expects these tests to fail), then mutmut
survivors of the packages added after the core (docs/mutation.md)."""

import math
import re

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import Stopped, stop_at
import scipy.integrate as si
import scipy.linalg as sla
import scipy.stats as st

from frictionlab.ident.checks import data_checks
from frictionlab.ident.fit import FitResult
from frictionlab.ident.logs import Log
from frictionlab.ident.uncertainty import uncertainty
from frictionlab.studies.sweep.store import Store


def _linear_fit(J, G, sig_r, noise, seed):
    """A FitResult for the linear least squares y = J·δ + e [rad] (δ: log-parameters, then one
    log's initial state), subject to G·δ = 0, with its residuals at the constrained optimum; the
    fit's Jacobian is that of the residuals in units of sig_r."""
    rng = np.random.default_rng(seed)
    n, q = J.shape
    y = J @ rng.normal(size=q) + noise * rng.normal(size=n)
    N = sla.null_space(G) if G.shape[0] else np.eye(q)
    delta = N @ np.linalg.lstsq(J @ N, y, rcond=None)[0]
    r = y - J @ delta
    free = ("m", "sigma0", "sigma1")
    params = {"m": 0.0025, "sigma0": 280.0, "sigma1": 1.0, "sigma2": 0.005, "Fc": 0.22, "Fs": 0.39, "vs": 0.01}
    jac = {"nf": len(free), "K": 1, "first": [0], "Jr": J / sig_r, "Jg": G, "W": None, "sig_r": sig_r}
    res = FitResult(params=params, free=free, status="evaluated", continuity="exact", iterations=0, success=True,
                    wall_s=0.0, residuals=[r], x0=[np.zeros(3)], jac=jac)
    return res, N, r


@pytest.mark.parametrize("constrained", [False, True], ids=["unconstrained", "kkt_with_continuity"])
def test_interval_width_is_t_times_s_times_sqrt_of_inverse_information(constrained):
    """Closed form of the linear problem: cov = s²·N(NᵀJᵀJN)⁻¹Nᵀ (N: null space of the continuity
    G, the identity without one), s² = |r|²/(n − p) with p the parameters and initial states,
    interval = estimate ± t(0.975, n − p)·estimate·√cov_ii (log form). Noise 30x the residual
    scale sig_r makes s²/sig_r² ~ 900: a covariance not scaled by s² is 30x too narrow."""
    rng = np.random.default_rng(5)
    n, nf = 40, 3
    J = rng.normal(size=(n, nf + 3)) * [1.0, 3.0, 0.2, 1.0, 1.0, 1.0]
    G = rng.normal(size=(1, nf + 3)) if constrained else np.zeros((0, nf + 3))
    sig_r = 1e-3
    res, N, r = _linear_fit(J, G, sig_r, noise=30 * sig_r, seed=6)
    u = uncertainty(res)

    dof = n - (nf + 3)
    s2 = float(r @ r) / dof                                      # [rad²]
    assert s2 > 100 * sig_r**2                                   # the scaling matters here
    cov = s2 * (N @ np.linalg.inv(N.T @ J.T @ J @ N) @ N.T)[:nf, :nf]
    t = st.t.ppf(0.975, dof)
    assert u["dof"] == dof and u["t"] == pytest.approx(t, rel=1e-12)
    assert u["s_rad"] == pytest.approx(math.sqrt(s2), rel=1e-9)
    for i, k in enumerate(res.free):
        est, e = res.params[k], u["params"][k]
        half = t * est * math.sqrt(cov[i, i])
        if e["identifiable"]:
            assert e["std"] == pytest.approx(est * math.sqrt(cov[i, i]), rel=1e-6), k
            assert (e["ci95_high"] - e["ci95_low"]) / 2 == pytest.approx(half, rel=1e-6), k
        else:                                                    # flagged exactly when wider than ±100 %
            assert half > est and e["ci95_high"] is None, k
    assert any(u["params"][k]["identifiable"] for k in res.free)
    d = np.sqrt(np.diag(cov))
    R = np.array(u["correlation"]["matrix"])
    np.testing.assert_allclose(R, cov / np.outer(d, d), atol=2e-6)
    assert (R == R.round(6)).all()                               # reported to 6 decimals


def _free_response_peak_hz(p: dict) -> float:
    """Frequency [Hz] of the spectral peak of the presliding free response m·x'' = −σ0·x − σ1·x'
    (bristles stuck), simulated with scipy and located by a zero-padded FFT."""
    fs, T = 20_000.0, 2.0
    sol = si.solve_ivp(lambda t, x: [x[1], -(p["sigma0"] * x[0] + p["sigma1"] * x[1]) / p["m"]], (0, T), [1e-5, 0.0],
                       t_eval=np.arange(0, T, 1 / fs), rtol=1e-10, atol=1e-16)
    spec = np.abs(np.fft.rfft(sol.y[0] * np.hanning(sol.t.size), n=2**22))
    return float(np.fft.rfftfreq(2**22, 1 / fs)[np.argmax(spec)])


def test_rate_check_uses_the_resonance_in_hz_of_a_simulated_free_response():
    """Light bristle damping (σ1 = 0.01: ζ ≈ 0.006) puts the spectral peak at the undamped
    √(σ0/m)/2π ≈ 53.3 Hz to 0.01 %. The check must quote that frequency (1 %) and judge a log
    sampled at 1.5, 5 and 20 samples per period as below Nyquist, under 10, and fine; a resonance
    taken in rad/s (6.28x) would call the 5x log below Nyquist."""
    p = {"m": 0.0025, "sigma0": 280.0, "sigma1": 0.01, "sigma2": 0.0, "Fc": 0.22, "Fs": 0.39, "vs": 0.01}
    f_peak = _free_response_peak_hz(p)
    assert 40 < f_peak < 70
    verdicts = {}
    for per_period in (1.5, 5.0, 20.0):
        t = np.arange(200) / (per_period * f_peak)
        log = Log(t=t, y=1e-5 * np.cos(2 * np.pi * f_peak * t), u=np.zeros_like(t), name=f"x{per_period}")
        c = next(c for c in data_checks([log], p) if c["check"] == "rate_vs_resonance")
        fr = float(re.search(r"sqrt\(sigma0/m\)/2pi = ([0-9.e+-]+) Hz", c["sentence"]).group(1))
        assert fr == pytest.approx(f_peak, rel=0.01), c["sentence"]
        verdicts[per_period] = (c["ok"], c["blind"])
    assert verdicts == {1.5: (False, ["sigma0", "sigma1"]), 5.0: (False, []), 20.0: (True, [])}


def test_held_out_friction_draws_are_disjoint_from_the_robust_tuners_draws(paper, monkeypatch):
    """The draws the robust tuner trains on (captured from ``tune`` itself) and those ``validate``
    and ``report.compare`` hold out must share no plant: "held-out" on training draws would
    re-measure the training set."""
    import importlib

    from frictionlab.tuning import report
    from frictionlab.tuning.validate import held_out_runs

    tune_mod = importlib.import_module("frictionlab.tuning.tune")     # the package exports tune, the function

    class Captured(Exception):
        pass

    def capture(*args):
        raise Captured(args[4])                                 # Problem(source, case, params, bandwidth, plants, ...)

    monkeypatch.setattr(tune_mod, "Problem", capture)
    for seed in (0, 7):
        with pytest.raises(Captured) as got:
            tune_mod.tune(paper, "npd_nl_rej", robust=8, seed=seed)
        training = list(got.value.args[0])
        assert len(training) == 8
        held = [r["plant"] for r in held_out_runs(paper, seed=seed, draws=8) if "plant" in r]
        assert len(held) == 8
        assert not [p for p in held if p in training], seed
        assert len({p.friction.Fc for p in held + training}) == 16    # not even one coordinate repeats

        tasks = []
        monkeypatch.setattr(report, "_map", lambda ts, workers: (tasks.extend(ts), [0.0] * len(ts))[1])
        report.compare(paper, {"x": paper.case("npd_nl_rej")}, draws=8, seed=seed)
        compared = [fr for _, _, fr in tasks if fr not in (None, "sampled")]
        assert len(compared) == 8 and not [p for p in compared if p in training], seed


def test_store_writes_a_requeued_run_once(tmp_path):
    """A batch that finished twice (requeued after its worker was presumed dead) and a resumed
    writer that meets stored rows again: each run_id is stored once, and write returns only
    the rows it stored."""
    schema = pa.schema([("run_id", pa.string()), ("rms_rad", pa.float64())])
    spec = {"hash": "0" * 64}
    rows = lambda *ids: [{"run_id": i, "rms_rad": float(len(i))} for i in ids]   # noqa: E731
    with Store(tmp_path, spec) as s:
        s.write_plan(rows("a", "b", "c", "d"), schema)
        assert [r["run_id"] for r in s.write(rows("a", "b"))] == ["a", "b"]
        assert [r["run_id"] for r in s.write(rows("b", "c"))] == ["c"]
        assert s.write(rows("a")) == []
    with Store(tmp_path, spec) as s:                               # resumed: the stored ids are done
        s.write_plan(rows("a", "b", "c", "d"), schema)
        assert [r["run_id"] for r in s.write(rows("c", "d"))] == ["d"]
    ids = pq.read_table(tmp_path / "runs").column("run_id").to_pylist()
    assert sorted(ids) == ["a", "b", "c", "d"]


def test_robustness_figure_limits_show_the_loops_not_the_oracle():
    """The figures span an eighth of the best loop's median to twice the worst loop's p99 (capped
    at the runaway level); the oracle's near-zero runs lie below and are said to."""
    import pandas as pd

    from frictionlab.studies.sweep.summaries.robustness import _limits

    stats = pd.DataFrame({"case": ["mb_true", "pd_true", "npd_nl_rej"], "median": [1e-7, 4e-3, 2e-3],
                          "p99": [2e-7, 9e-3, 5e-3], "worst": [3e-7, 1e-2, 6e-3]})
    (lo, hi), note = _limits(stats, "mb_true", runaway=1.0)
    assert (lo, hi) == pytest.approx((2e-3 / 8, 2 * 9e-3))
    assert note == "The figures show 0.00025 to 0.018; `mb_true` lies below; the tables cover every run."
    assert _limits(stats, "mb_true", runaway=0.01)[0] == pytest.approx((2e-3 / 8, 0.01))


PAPER_AXIS = {"m": 0.0025, "sigma0": 280.0, "sigma1": 1.0, "sigma2": 0.005, "Fc": 0.22, "Fs": 0.39, "vs": 0.01}


def test_identified_model_text_is_the_base_scenario_with_the_estimates():
    """The written model parses to the paper preset's cases, reference and gains with [plant] and
    [friction] replaced by the estimates; its intervals are comments."""
    import dataclasses

    from frictionlab import scenario
    from frictionlab.ident.model_toml import model_text
    from frictionlab.ident.params import plant_vector, vector_plant

    est = {k: {"estimate": 1.1 * v, "identifiable": True, "ci95_low": v, "ci95_high": 1.2 * v}
           for k, v in PAPER_AXIS.items()}
    est["sigma1"] = {"estimate": 2.0, "identifiable": False, "ci95_low": 0.0, "ci95_high": None}
    est["sigma2"] = {"estimate": 0.005, "fixed": True, "identifiable": True}
    text = model_text(est, source="a.csv")
    sc, paper = scenario.parse(text), scenario.load("paper")
    assert plant_vector(sc.plant).tolist() == [est[k]["estimate"] for k in PAPER_AXIS]
    assert vector_plant(plant_vector(sc.plant)) == sc.plant
    assert sc.name == "identified" and sc.description == "LuGre axis identified from a.csv"
    assert [c.name for c in sc.cases] == [c.name for c in paper.cases] and sc.reference == paper.reference
    # the gains are the preset's; the observer's m defaults to the (identified) plant's
    assert sc.case("npd_nl_rej").observer == dataclasses.replace(paper.case("npd_nl_rej").observer, m=sc.plant.m)
    assert f"Fc = {1.1 * 0.22!r}    # [N m] 95 % CI [0.22, 0.264]" in text
    assert "sigma1 = 2.0    # [N m s/rad] not identifiable" in text and "sigma2 = 0.005    # [N m s/rad] fixed" in text


def test_untagged_still_log_is_taken_as_the_presliding_log():
    """A log without a kind comment that moves under 100 quanta is a presliding log: the starting
    σ0, σ1 are the same as with the log tagged."""
    import dataclasses

    from frictionlab.ident import experiments as ex
    from frictionlab.ident.initial import initial_estimates
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant

    plant = Plant(m=0.0025, friction=LuGre(sigma2=0.005))
    logs = [ex.make_experiment(plant, k, seed=0)[0] for k in ("stribeck", "presliding")]
    assert logs[1].kind == "presliding" and np.ptp(logs[1].y) < 100 * logs[1].quantum
    tagged, notes = initial_estimates(logs)
    untagged, notes_u = initial_estimates([logs[0], dataclasses.replace(logs[1], kind="")])
    assert untagged == tagged and any("presliding response" in n for n in notes_u)


def test_validation_replay_reproduces_a_noise_free_log_and_flags_divergence():
    """``simulate_log`` with the true parameters replays an ideal-sensor excitation log to the
    fit's RK4 accuracy; a model that blows up is a FitError naming the log, not NaNs."""
    from frictionlab.ident import experiments as ex
    from frictionlab.ident.fit import FitError, simulate_log
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant

    plant = Plant(m=0.0025, friction=LuGre(sigma2=0.005))
    log, truth = ex.make_experiment(plant, "excitation", ex.Setup(encoder_counts=None), seed=0)
    y = simulate_log(log, truth["params"])
    err = np.sqrt(np.mean((y - log.y) ** 2))
    assert err < 1e-3 * np.ptp(log.y), err
    with pytest.raises(FitError, match=f"{log.name}: the identified model diverged"):
        simulate_log(log, {**truth["params"], "m": -1e-9})


def test_synthetic_experiment_truth_levels_and_windows():
    """The experiment starts at rest (its truth says so), the Stribeck levels span vs/2 to
    max(2, 20 vs) rad/s, a non-integer seed is refused, and a 0.1 s window at 1 kHz is 100 samples."""
    from frictionlab.errors import ConfigError
    from frictionlab.ident import experiments as ex
    from frictionlab.ident.initial import windows
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant

    plant = Plant(m=0.0025, friction=LuGre(sigma2=0.005))
    log, truth = ex.make_experiment(plant, "presliding", seed=0, states=True)
    assert truth["x0"] == [0.0, 0.0, 0.0] == truth["states"][:, 0].tolist()
    lv = ex.stribeck_levels(plant)
    assert (lv[0], lv[-1]) == pytest.approx((0.5 * plant.friction.vs, 2.0)) and np.all(np.diff(lv) > 0)
    with pytest.raises(ConfigError, match=r"--seed = 1\.5 is invalid"):
        ex.make_experiment(plant, "presliding", seed=1.5)
    n = len(log.t)
    assert len(windows(log, 0.1)) == (n - 100) // 50 + 1


def test_starting_values_without_steady_runs_or_a_resolved_presliding_log():
    """Too few steady windows: the start is sigma2 = 0 (not a guess of 1 N·m·s/rad, 200x the
    paper's); a presliding log under 10 quanta (2^12 counts) is said to be too coarse."""
    from frictionlab.ident import experiments as ex
    from frictionlab.ident.initial import initial_estimates
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant

    plant = Plant(m=0.0025, friction=LuGre(sigma2=0.005))
    logs = [ex.make_experiment(plant, k, ex.Setup(encoder_counts=4096), seed=0)[0] for k in ("excitation", "presliding")]
    est, notes = initial_estimates(logs)
    assert any(n.startswith("only ") and "steady windows" in n for n in notes), notes
    assert est["sigma2"] == 0.0
    assert any(n.startswith("the presliding log spans ") and "encoder quanta" in n for n in notes), notes


def test_observer_poles_are_the_eigenvalues_of_the_linearised_error_dynamics():
    """The ESO error e' = A e linearised at fal's slope k: A = [[−k l1, 1, 0], [−k l2, 0, 1],
    [−k l3, 0, 0]]; its numpy eigenvalues are the tuner's poles, and the decay-margin
    inequalities hold exactly when every eigenvalue has Re s < −σ (σ = 2.5, off the default 1)."""
    from frictionlab.tuning import constraints as cons

    rng = np.random.default_rng(3)
    for _ in range(30):
        l1, l2, l3 = 10 ** rng.uniform([0, 0.5, 0.5], [2, 3.5, 4.5])
        a, eps = rng.uniform(0.3, 1.0), 10 ** rng.uniform(-3, -1)
        po = np.array([l1, l2, l3, a, eps, 0.0025])
        k = eps ** (a - 1)
        eig = np.linalg.eigvals(np.array([[-k * l1, 1, 0], [-k * l2, 0, 1], [-k * l3, 0, 0]]))
        np.testing.assert_allclose(np.sort_complex(cons.poles(po)), np.sort_complex(eig), rtol=1e-6, atol=1e-9)
        margin = -np.max(eig.real)
        if abs(margin - 2.5) > 1e-6 * max(1.0, np.max(np.abs(eig))):
            assert np.all(np.asarray(cons.continuous_margin(po, sigma=2.5)).ravel() > 0) == (margin > 2.5)


def test_bandwidth_start_recovers_the_bandwidths_the_gains_were_placed_at(paper):
    """Gains placed at ω_o (l1, l2, l3 = 3ω_o, 3ω_o², ω_o³) and ω_c (kp·ε^(a−1)/m = ω_c², kd/(2m) = ω_c)
    give back (ω_o, ω_c)."""
    import dataclasses

    from frictionlab.tuning.space import bandwidth_start

    case = paper.case("npd_nl_rej")
    wo, wc = 40.0, 7.0
    c = case.controller
    ctl = dataclasses.replace(c, kp=wc**2 * c.m / c.eps ** (c.a - 1), kd=2 * c.m * wc)
    obs = dataclasses.replace(case.observer, l1=3 * wo, l2=3 * wo**2, l3=wo**3)
    assert bandwidth_start(dataclasses.replace(case, controller=ctl, observer=obs)) == pytest.approx([wo, wc])


def test_tuning_helpers_edge_cases(paper):
    """Draw ranges without Fc keep the nominal Fc; infeasible constraints still give the asked
    number of starts (after 200 tries each, a bound on what would otherwise hang); a taken table
    name gets the next free number; every held-out run keeps the scenario's output step."""
    import tomllib

    import casadi as ca

    from frictionlab import scenario
    from frictionlab.tuning.draws import plant_draws
    from frictionlab.tuning.optimise import Options, start_points
    from frictionlab.tuning.space import make_space
    from frictionlab.tuning.toml_out import _fresh
    from frictionlab.tuning.validate import held_out_runs

    ps = plant_draws(paper.plant, 5, 1, {"friction.Fs": (0.0, 0.3)})
    assert all(p.friction.Fc == paper.plant.friction.Fc and p.friction.Fs >= paper.plant.friction.Fs for p in ps)
    case = paper.case("npd_nl_rej")
    space = make_space(tomllib.loads(paper.source), case, "npd_nl_rej", None, bandwidth=False)
    th = ca.MX.sym("th", len(space.names))
    never = ca.Function("g", [th], [-1 - ca.sumsqr(th)])
    pts = start_points(space, never, Options(starts=3, seed=0))
    assert len(pts) == 3 and all(np.all((p >= space.lower) & (p <= space.upper)) for p in pts)
    assert _fresh({"npd": 1, "npd2": 1}, "npd") == "npd3" and _fresh({}, "npd") == "npd"
    coarse = scenario.parse(paper.source.replace("dt_out = 0.001", "dt_out = 0.002"))
    assert {r["horizon"].dt_out for r in held_out_runs(coarse)} == {0.002}


def test_tune_refuses_a_non_integer_seed_before_building_anything(paper, monkeypatch):
    import importlib

    from frictionlab.errors import ConfigError

    tune_mod = importlib.import_module("frictionlab.tuning.tune")

    def built_anyway(*a, **k):
        raise AssertionError("tune went on with seed = 1.5")

    monkeypatch.setattr(tune_mod, "Problem", built_anyway)
    with pytest.raises(ConfigError, match=r"--seed = 1\.5 is invalid"):
        tune_mod.tune(paper, "npd_nl_rej", seed=1.5)


def test_comparison_figure_draws_the_rows_in_mrad():
    """Bars at x ∓ 0.15: nominal and mean over draws, in mrad; the map's axes list ω_o and ω_c."""
    from frictionlab.tuning.report import plot_comparison

    rows = [{"gains": "paper", "rms_nominal_rad": 2e-3, "rms_draws_mean_rad": 3e-3, "rms_draws": [2.5e-3, 3.5e-3]},
            {"gains": "tuned", "rms_nominal_rad": 1e-3, "rms_draws_mean_rad": 1.5e-3, "rms_draws": [1e-3, 2e-3]}]
    sweep = [{"w_o": wo, "w_c": wc, "rms_rad": 1e-3 * wo * wc, "feasible": True} for wo in (10.0, 20.0) for wc in (1.0, 2.0, 4.0)]
    fig, axes = plot_comparison(rows, sweep)
    bars = np.array([(p.get_x() + p.get_width() / 2, p.get_height()) for p in axes[0].patches])
    np.testing.assert_allclose(bars, [(-0.15, 2.0), (0.85, 1.0), (0.15, 3.0), (1.15, 1.5)], atol=1e-12)
    assert [t.get_text() for t in axes[1].get_yticklabels()] == ["10", "20"]
    assert [t.get_text() for t in axes[1].get_xticklabels()] == ["1", "2", "4"]

    # a bandwidth point whose loop failed (NaN) is labelled, not printed as a number
    sweep[1] = {**sweep[1], "rms_rad": float("nan")}
    fig, axes = plot_comparison(rows, sweep)
    labels = [t.get_text() for t in axes[1].texts]
    assert labels.count("unstable") == 1 and "nan" not in " ".join(labels)


@pytest.mark.parametrize("fal, note", [("specialised", "pow-free fal for a = 1, 1/3, pow otherwise"),
                                       ("generic", "generic pow")])
def test_generated_code_names_its_fal_and_prefixes_the_exported_kernels(paper, tmp_path, fal, note):
    """The header and Makefile say which fal gain the code uses (the paper's cases have a = 1
    and a = 1/3); the CasADi files of the kernels carry the C prefix in their function names."""
    import casadi as ca

    from frictionlab.codegen import generate

    info = generate(paper, tmp_path / "c", Ts=1e-3, fal=fal, prefix="axis")
    assert f"fal: {note}." in (tmp_path / "c" / "axis.h").read_text()
    assert f"(axis.c, double, {note})" in (tmp_path / "c" / "Makefile").read_text()
    for kernel in ("observer_kernel", "control_kernel"):
        assert ca.Function.load(str(tmp_path / "c" / "casadi" / f"{kernel}.casadi")).name() == f"axis_{kernel}"
    assert info["prefix"] == "axis"


def test_float_literal_at_the_largest_float_is_written():
    """FLT_MAX itself is a float; only larger values overflow."""
    from frictionlab.codegen.falc import lit
    from frictionlab.errors import ConfigError

    big = float(np.finfo(np.float32).max)
    assert float(lit(big, "float").rstrip("fF")) == big
    with pytest.raises(ConfigError, match="overflows float"):
        lit(big * (1 + 1e-6), "float")


def test_report_section_prints_the_bound_and_passes_progress_to_both_tunes(paper, monkeypatch):
    """The section's table ends with the optimal-control bound in mrad; ``tuned_gains_section``
    hands its progress callback to the nominal and the robust tune (the runs are stubbed: this
    is the wiring, the runs have their own tests)."""
    import importlib

    from frictionlab.tuning import report

    case = paper.case("npd_nl_rej")
    sweep = [{"w_o": 10.0, "w_c": 1.0, "rms_rad": 2e-3, "feasible": True, "case": case}]
    monkeypatch.setattr(report, "bandwidth_sweep", lambda sc, name, workers: sweep)
    row = {"case": case, "rms_nominal_rad": 1e-3, "rms_draws_mean_rad": 1e-3, "rms_draws_worst_rad": 1e-3,
           "rms_sampled_rad": 1e-3, "rms_draws": [1e-3]}
    monkeypatch.setattr(report, "compare", lambda sc, variants, **kw: [{**row, "gains": g} for g in variants])
    text, _, _ = report.report_section(paper, "npd_nl_rej", {}, bound_rms=1.234e-3)
    assert text.splitlines()[-1] == "| optimal-control bound | (any controller, friction known) | 1.23 |  |  |  |"

    calls = []
    tune_mod = importlib.import_module("frictionlab.tuning.tune")
    monkeypatch.setattr(tune_mod, "tune", lambda sc, name, **kw: calls.append(kw["progress"]) or case)
    monkeypatch.setattr(report, "report_section", lambda *a, **kw: "section")
    say = print
    assert report.tuned_gains_section(paper, robust=4, progress=say) == "section"
    assert calls == [say, say]


def _bound_stub(**kw):
    """The fields of ocp.result.BoundResult that ``notes_for`` reads, at a verified optimum with
    nothing to remark."""
    from types import SimpleNamespace

    ok = {"within_10pct": True, "agrees_within_tolerance": True}
    base = dict(inverse_dynamics={}, binding=["u_max"], replay_stabilised=dict(ok), replay_open=dict(ok), mesh={},
                replay_backoff=None, rms_achievable_rad=1e-3, achievable_reason="", verified=True, u_max=0.3,
                rate_max=float("inf"), rms_bound_rad=1e-3)
    return SimpleNamespace(**(base | kw))


def test_bound_notes_name_each_remark_and_only_those():
    """Each condition of a bound result adds its sentence: a binding rate limit (with a
    stabilised replay that has no correction recorded: nan, not a crash), a mesh change over 5 %,
    an open-loop replay off by more than 10 %; a clean result gets the one caveat alone."""
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant
    from frictionlab.ocp.solve import notes_for

    plant = Plant(m=0.0025, friction=LuGre(sigma2=0.005))
    clean = notes_for(_bound_stub(), plant)
    assert len(clean) == 1 and clean[0].startswith("rms_bound_rad (= rms_best_found_rad) is the best local optimum")
    rate = notes_for(_bound_stub(binding=["rate_max"], rate_max=5.0,
                                 replay_stabilised={"within_10pct": True, "peak_rate_Nm_per_s": 4.9}), plant)
    assert rate[1] == ("the rate limit binds: |du/dt| <= 5 N·m/s holds for the optimal torque; every replay applies "
                       "its torque through the rate-limited actuator (stabilised replay: peak 4.9 N·m/s, correction "
                       "rms nan N·m)") and len(rate) == 2
    mesh = notes_for(_bound_stub(mesh={"within_5pct": False, "N2": 200, "rel_change": 0.08, "abs_change_rad": 2e-5,
                                       "floor_rad": 1e-4, "agrees_within_tolerance": True}), plant)
    assert mesh[1:] == ["mesh check: N = 200 changes the bound by 0.08 relative, 2e-05 rad absolute, within the "
                        "replay's resolution 0.0001 rad"]
    open_loop = notes_for(_bound_stub(replay_open={"within_10pct": False}), plant)
    assert len(open_loop) == 2 and open_loop[1].startswith("open-loop replay differs by more than 10%")


def test_replay_record_of_a_zero_optimum_has_an_infinite_ratio():
    from frictionlab.ocp.verify import _replay_record

    rp = {"rms_rad": 1e-6, "rms_correction_Nm": 0.0, "peak_torque_Nm": 0.1, "peak_rate_Nm_per_s": 1.0,
          "within_limits": True, "wall_s": 0.1}
    rec = _replay_record(rp, 0.0, 1e-5, (1.0, 2.0))
    assert rec["ratio"] == float("inf") and not rec["within_10pct"] and rec["agrees_within_tolerance"]
    assert (rec["kp"], rec["kd"]) == (1.0, 2.0)


def test_ipopt_monitor_stops_only_a_start_that_cannot_win():
    """After ``after`` iterations a start stops when its f exceeds (1 + margin)² × the best
    finished start's; within that, or while no start has finished (best = inf), it goes on."""
    from types import SimpleNamespace

    import casadi as ca

    from frictionlab.ocp.ipopt import StopRule, _Monitor

    def step(mon, f):
        arg = [ca.DM.zeros(mon.get_sparsity_in(i)) for i in range(mon.get_n_in())]
        arg[ca.nlpsol_out().index("f")] = ca.DM(f)
        return mon.eval(arg)[0]

    mon = _Monitor(2, 1)
    rule = StopRule(best=SimpleNamespace(value=1.0), after=2, margin=0.1)
    mon.rule = rule
    assert [step(mon, 5.0), step(mon, 1.2), step(mon, 1.0)] == [0, 0, 0]      # too early, then within 1.21
    assert step(mon, 1.3) == 1 and rule.stopped_at == (4, pytest.approx(math.sqrt(1.3e-6)), pytest.approx(1e-3))
    mon.rule = StopRule(best=SimpleNamespace(value=math.inf), after=0, margin=0.1)
    assert step(mon, 1e9) == 0


def test_tune_hands_its_progress_callback_to_the_multistart(paper, monkeypatch):
    """The per-start lines of ``tune --progress`` come from the multistart: it gets the caller's
    callback (the run is stopped there; the multistart has its own tests)."""
    import importlib

    from frictionlab import scenario

    tune_mod = importlib.import_module("frictionlab.tuning.tune")

    class Captured(Exception):
        pass

    def multistart(*args, progress=None, **kw):
        raise Captured(progress)

    monkeypatch.setattr(tune_mod.op, "multistart", multistart)
    sc = scenario.parse(paper.source.replace("t_end = 20.0", "t_end = 0.5"))
    lines = []
    with pytest.raises(Captured) as got:
        tune_mod.tune(sc, "npd_nl_rej", progress=lines.append)
    assert got.value.args[0] == lines.append and lines[0].startswith("tune npd_nl_rej: ")


def test_a_log_of_exactly_the_minimum_length_can_hold_a_breakaway():
    """check_breakaway asks for 0.2 s of log: a log of exactly 0.2 s that slides is enough, a
    shorter one is refused."""
    from frictionlab.errors import ConfigError
    from frictionlab.ident.checks import check_breakaway

    n = 200
    t = np.arange(n) * (0.2 / n)
    log = Log(t=t, y=(t / 0.2) ** 2, u=np.zeros(n), name="ramp")
    assert len(log.t) * log.Ts == 0.2 and np.ptp(log.y) > 200 * max(log.quantum, 1e-9)
    check_breakaway([log])
    with pytest.raises(ConfigError, match="ramp: too short or too still"):
        check_breakaway([Log(t=t[:-1], y=log.y[:-1], u=log.u[:-1], name="ramp")])


def _sweep_table(runs, axis="friction.Fc"):
    """A results table as the sweep stores it, from (sample_id, case, status, rms_rad) tuples."""
    import pandas as pd

    return pd.DataFrame([{"run_id": f"{c}-{s}", "sample_id": s, "case": c, "status": st,
                          "rms_rad": v if st == "ok" else np.nan, "error": "" if st == "ok" else "boom",
                          "adjusted": False, axis: 0.1 + 0.01 * s} for s, c, st, v in runs])


def _sweep_spec(cases, axis="friction.Fc"):
    return {"name": "t", "description": "d", "scenario": "s.toml", "design": "lhs", "draws": 4, "seed": 0,
            "axes": [{"path": axis}], "hash": "0" * 64, "cases": list(cases), "on_invariant": "clip"}


def test_generic_summary_lists_each_case_and_one_whose_runs_all_failed(tmp_path):
    """The default summary: the per-case table (a case without an ok run: NaN statistics, shown
    as "-", its runs counted as failed), the ECDF figure, and the failed runs listed."""
    from frictionlab.studies.sweep.summaries.generic import case_stats, summarise

    table = _sweep_table([(0, "a", "ok", 1e-3), (1, "a", "ok", 3e-3), (0, "b", "failed", 0), (1, "b", "failed", 0)])
    st = case_stats(table, ["a", "b"]).set_index("case")
    assert st.loc["a", "median"] == pytest.approx(2e-3) and st.loc["a", "worst"] == 3e-3
    assert st.loc["b", ["runs", "ok", "failed", "diverged"]].tolist() == [2, 0, 2, 0]
    assert st.loc["b", ["median", "p90", "p99", "worst"]].isna().all()
    text = summarise(table, _sweep_spec(["a", "b"]), tmp_path, {"metric": "rms_rad"}).read_text()
    assert "## `rms_rad` per case" in text and "| `a` | 2 | 2 | 0 | 2 |" in text
    assert "| `b` | 2 | 0 | 2 | - | - | - | - | 0 |" in text
    assert "![ECDF](ecdf.png)" in text and (tmp_path / "ecdf.png").stat().st_size > 0
    assert "- sample 0, `b` (`b-0`): boom" in text


def test_robustness_summary_without_baseline_runs_losing_cases_and_runaways(tmp_path):
    """beats() with no baseline run left (every one failed): no pairs, NaN ratio, not a KeyError;
    a case beating the baseline in a quarter of the draws "loses"; runaway runs are listed
    by their sample ids."""
    import pandas as pd

    from frictionlab.studies.sweep.summaries.robustness import beats, findings, summarise

    wide = pd.DataFrame({"pd_true": [1.0, 2.0], "mb_true": [0.5, 0.5]})
    row = beats(wide, ["pd_true", "mb_nominal", "mb_true"], "mb_nominal", "mb_true").iloc[0]
    assert row["n (mb_nominal)"] == 0 and np.isnan(row["median ratio to mb_nominal"])
    assert row["beats mb_true"] == 0.0 and row["n (mb_true)"] == 2
    stats = pd.DataFrame({"case": ["mb_nominal"], "median": [np.nan]})
    beat = pd.DataFrame({"case": ["pd_true"], "beats mb_nominal": [0.25], "median ratio to mb_nominal": [1.5]})
    assert findings(stats, beat, "mb_nominal", "rms_rad") == [
        "- `pd_true` has a lower rms_rad than `mb_nominal` in 25.0 % of the draws: it loses in most draws "
        "(median ratio 1.5)."]
    runs = [(s, "mb_nominal", "ok", 1e-2) for s in range(6)] + [(s, "mb_true", "ok", 1e-7) for s in range(6)]
    runs += [(s, "pd_true", "ok", 2.0 if s in (3, 5) else 1e-3) for s in range(6)]
    text = summarise(_sweep_table(runs), _sweep_spec(["pd_true", "mb_nominal", "mb_true"]), tmp_path,
                     {"metric": "rms_rad", "baseline": "mb_nominal", "oracle": "mb_true", "runaway": 1.0}).read_text()
    assert "- `pd_true`: 2 run(s) finished with rms_rad > 1 (the loop ran away; samples 3, 5)." in text


def test_summary_header_gives_the_specs_description_under_its_title():
    from frictionlab.studies.sweep.summaries.generic import header

    spec = {**_sweep_spec(["a"]), "description": "Fc drift on the short loop"}
    assert header(_sweep_table([(0, "a", "ok", 1e-3)]), spec)[:4] == ["# Sweep `t`", "", "Fc drift on the short loop", ""]


def test_findings_give_the_baselines_median_p90_and_worst_in_milli_units():
    import pandas as pd

    from frictionlab.studies.sweep.summaries.robustness import findings

    stats = pd.DataFrame([{"case": "mb", "median": 1e-3, "p90": 2e-3, "worst": 3e-3}])
    assert findings(stats, pd.DataFrame(), "mb", "rms_rad") == [
        "- `mb` (model-based, nominal parameters): median 1, p90 2, worst 3 mrad."]


def test_robustness_figures_are_written_at_the_summaries_110_dpi(tmp_path):
    """Like every summary figure (ecdf.png, the Sobol panels): 110 pixels per inch of the figure,
    so the ECDF is 880 x 528 and the box plot of three cases 880 x 330."""
    from matplotlib.image import imread

    from frictionlab.studies.sweep.summaries.robustness import OPTIONS, summarise

    cases = ["pd_true", "mb_nominal", "mb_true"]
    runs = [(s, c, "ok", 1e-3 * (1 + s + i)) for s in range(4) for i, c in enumerate(cases)]
    summarise(_sweep_table(runs), _sweep_spec(cases), tmp_path, OPTIONS)
    assert imread(tmp_path / "robustness_ecdf.png").shape[:2] == (528, 880)
    assert imread(tmp_path / "robustness_box.png").shape[:2] == (330, 880)


def test_sobol_figure_size_and_bars():
    """plot_indices: one 4.2 x 4 in panel per case, S1 and ST bars 0.4 wide either side of each input."""
    from frictionlab.plotting import plt
    from frictionlab.studies.sweep.summaries.sensitivity import plot_indices

    rows = [{"case": c, "input": f"plant.{i}", "S1": 0.3, "S1_conf": 0.01, "ST": 0.4, "ST_conf": 0.02}
            for c in ("a", "b") for i in ("m", "k")]
    fig, axes = plot_indices(rows, conf_level=0.9)
    try:
        assert tuple(fig.get_size_inches()) == pytest.approx((8.4, 4.0))
        bars = axes[0][0].patches
        assert [b.get_width() for b in bars] == pytest.approx([0.4] * 4)
        assert [b.get_x() for b in bars] == pytest.approx([-0.4, 0.6, 0.0, 1.0])
        assert axes[0][0].get_ylabel() == "Sobol index (90 % CI)"
    finally:
        plt.close(fig)


def test_sobol_bars_carry_error_bar_caps_3_points_wide():
    """The confidence intervals end in caps (capsize 3: cap markers 6 points wide), not bare lines."""
    from matplotlib.container import BarContainer

    from frictionlab.plotting import plt
    from frictionlab.studies.sweep.summaries.sensitivity import plot_indices

    rows = [{"case": "a", "input": f"plant.{i}", "S1": 0.3, "S1_conf": 0.01, "ST": 0.4, "ST_conf": 0.02}
            for i in ("m", "k")]
    fig, axes = plot_indices(rows)
    try:
        bars = [c for c in axes[0][0].containers if isinstance(c, BarContainer)]
        assert len(bars) == 2  # S1 and ST
        for b in bars:
            assert [cap.get_markersize() for cap in b.errorbar.lines[1]] == [6.0, 6.0]  # the low and the high caps
    finally:
        plt.close(fig)


def _saltelli(draws=4, d=2):
    """A stored saltelli sweep of one case "a" (positive rms_rad spanning decades) and its spec."""
    import pandas as pd

    n = draws * (d + 2)
    y = np.exp(np.sin(np.arange(n) * 1.7) * 3)
    table = pd.DataFrame({"sample_id": range(n), "case": "a", "status": "ok", "rms_rad": y, "error": ""})
    spec = {"design": "saltelli", "draws": draws, "seed": 5, "cases": ["a"],
            "axes": [{"path": f"friction.p{j}"} for j in range(d)]}
    return table, spec, y


def test_sobol_indices_are_of_the_metric_itself_unless_log_is_asked():
    from frictionlab.studies.sweep.sobol import analyse, analyse_matrix

    table, spec, y = _saltelli()
    names = [a["path"] for a in spec["axes"]]
    assert analyse(table, spec, "a", num_resamples=20, seed=5) == analyse_matrix(names, y, num_resamples=20, seed=5)


def test_sensitivity_log_indices_are_the_indices_of_the_log_of_the_metric():
    from frictionlab.studies.sweep.sobol import analyse_matrix
    from frictionlab.studies.sweep.summaries.sensitivity import indices

    table, spec, y = _saltelli()
    rows = indices(table, spec, {"metric": "rms_rad", "num_resamples": 20, "conf_level": 0.95}, log=True)
    expect = analyse_matrix([a["path"] for a in spec["axes"]], np.log(y), num_resamples=20, conf_level=0.95,
                            seed=5)  # SALib draws unseeded bootstraps for seed 0
    assert rows == [{"case": "a", "metric": "log rms_rad", **r} for r in expect]


def test_unknown_preset_error_lists_the_presets():
    from frictionlab.errors import ConfigError
    from frictionlab.studies.sweep import preset_names, preset_text

    with pytest.raises(ConfigError, match=re.escape(f"presets: {', '.join(preset_names())} (or give the path")):
        preset_text("no_such_preset")


def test_summary_header_counts_an_adjusted_sample_once_whatever_its_cases():
    from frictionlab.studies.sweep.summaries.generic import header

    table = _sweep_table([(s, c, "ok", 1e-3) for s in range(3) for c in ("a", "b")])
    table["adjusted"] = table["sample_id"] == 1
    assert header(table, _sweep_spec(["a", "b"]))[-1] == (
        '1 samples drew Fc > Fs; rule `on_invariant = "clip"` set Fc = Fs for them (column `adjusted`).')


def test_generic_summary_tabulates_and_draws_the_metric_asked_for(tmp_path, monkeypatch):
    """metric = "max_err_rad": the per-case table and the ECDF are of that column, not rms_rad."""
    from frictionlab import plotting
    from frictionlab.studies.sweep.summaries.generic import stats_section, summarise

    table = _sweep_table([(s, "a", "ok", 1e-3) for s in range(3)])
    table["max_err_rad"] = [2e-3, 4e-3, 6e-3]
    assert "| `a` | 3 | 3 | 0 | 4 | " in stats_section(table, ["a"], "max_err_rad")[0]
    drawn = []
    real = plotting.plot_sweep

    def spy(*a, **k):
        fig, ax = real(*a, **k)
        drawn.append(ax)
        return fig, ax

    monkeypatch.setattr(plotting, "plot_sweep", spy)
    summarise(table, _sweep_spec(["a"]), tmp_path, {"metric": "max_err_rad"})
    (ax,) = drawn
    assert ax.get_xlabel() == "max_err_rad" and list(ax.lines[0].get_xdata()) == [2e-3, 4e-3, 6e-3]


def test_findings_say_a_case_beating_the_baseline_in_most_draws_wins():
    import pandas as pd

    from frictionlab.studies.sweep.summaries.robustness import findings

    beat = pd.DataFrame({"case": ["pd_true"], "beats mb": [0.75], "median ratio to mb": [0.5]})
    assert findings(pd.DataFrame({"case": [], "median": []}), beat, "mb", "rms_rad") == [
        "- `pd_true` has a lower rms_rad than `mb` in 75.0 % of the draws: it wins in most draws (median ratio 0.5)."]


def test_codegen_defaults_without_a_rejection_case_float_header_and_casadi_list(paper, tmp_path):
    """Without a case that rejects the disturbance the default case is the first observer case;
    a float API's header names HUGE_VALF as "no limit"; the README lists each CasADi file with
    what it computes; export_casadi makes its folder with the parents; --out naming a file is
    refused with that path."""
    import dataclasses

    from frictionlab.codegen import export_casadi, generate
    from frictionlab.errors import ConfigError

    sc = dataclasses.replace(paper, cases=tuple(paper.case(n) for n in ("pd_true", "pd_lin", "pd_nl")))
    info = generate(sc, tmp_path / "c", Ts=1e-3, real="float", prefix="axis")
    assert info["default_case"] == "pd_lin"
    assert "(HUGE_VALF: no limit)" in (tmp_path / "c" / "axis.h").read_text()
    readme = (tmp_path / "c" / "README.md").read_text()
    for line in ("- `casadi/plant.casadi`: plant(t, x, u) -> (xdot, F), x = (x, v, z)",
                 "- `casadi/control.casadi`: control(ref, est, p) -> u (unsaturated)",
                 "- `casadi/closed_loop_pd_lin.casadi`: case pd_lin: continuous closed loop (t, X) -> "
                 "(Xdot, quad = (e^2, u^2), outputs)"):
        assert line in readme
    made = export_casadi(dataclasses.replace(sc, cases=(sc.case("pd_lin"),)), tmp_path / "new" / "casadi", "axis", 1e-3)
    assert sorted(p.name for p in (tmp_path / "new" / "casadi").iterdir()) == sorted(made)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match=re.escape(f"codegen --out = {str(tmp_path / 'file')!r} is a file")):
        generate(sc, tmp_path / "file")


def test_report_section_names_an_unconstrained_best_only_when_it_differs(paper, monkeypatch):
    """The section names the sweep's unconstrained best beside the best feasible point only when
    the two differ (an infeasible point with a lower RMS)."""
    from frictionlab.tuning import report

    case = paper.case("npd_nl_rej")
    row = {"case": case, "rms_nominal_rad": 1e-3, "rms_draws_mean_rad": 1e-3, "rms_draws_worst_rad": 1e-3,
           "rms_sampled_rad": 1e-3, "rms_draws": [1e-3]}
    monkeypatch.setattr(report, "compare", lambda sc, variants, **kw: [{**row, "gains": g} for g in variants])
    feasible = {"w_o": 10.0, "w_c": 1.0, "rms_rad": 2e-3, "feasible": True, "case": case}
    for sweep, named in (([feasible], False), ([feasible, {**feasible, "w_o": 20.0, "rms_rad": 1e-3, "feasible": False}], True)):
        monkeypatch.setattr(report, "bandwidth_sweep", lambda sc, name, workers: sweep)
        text, _, _ = report.report_section(paper, "npd_nl_rej", {})
        assert ("(unconstrained best: ω_o = 20, ω_c = 1 rad/s)" in text) is named, text
        assert "Best bandwidth: ω_o = 10, ω_c = 1 rad/s" in text


def test_comparison_map_is_viridis_whatever_the_style():
    """The bandwidth map's colour map is viridis also under a style whose default is another."""
    import matplotlib

    from frictionlab.tuning.report import plot_comparison

    rows = [{"gains": "paper", "rms_nominal_rad": 2e-3, "rms_draws_mean_rad": 3e-3, "rms_draws": [2.5e-3, 3.5e-3]}]
    sweep = [{"w_o": wo, "w_c": wc, "rms_rad": 1e-3 * wo * wc, "feasible": wc < 2} for wo in (10.0, 20.0)
             for wc in (1.0, 2.0)]
    with matplotlib.rc_context({"image.cmap": "gray"}):
        fig, axes = plot_comparison(rows, sweep)
    assert axes[1].images[0].get_cmap().name == "viridis"
    assert sorted(t.get_text() for t in axes[1].texts) == ["10", "20", "20*", "40*"]    # mrad, * infeasible


def test_loop_gains_of_a_case_without_observer_have_no_observer_entries(paper):
    """Without an observer the observer vector is empty (the loop's p has no observer entries
    since issue 20; it held placeholders 1.0 before); the controller's gains are exp(θ)."""
    import tomllib

    from frictionlab.tuning.space import loop_gains, make_space

    case = paper.case("pd_true")
    space = make_space(tomllib.loads(paper.source), case, "pd_true", None, bandwidth=False)
    import casadi as ca

    assert list(space.names) == ["controllers.pd.kp", "controllers.pd.kd"]
    obs, ctrl = (np.array(ca.DM(v)).ravel().tolist() for v in loop_gains(space, case, np.log([3.0, 0.5])))
    assert obs == []
    assert ctrl[:2] == pytest.approx([3.0, 0.5], rel=1e-15)


def test_held_out_sampled_rms_is_at_10_khz_with_a_2_16_encoder(paper):
    """The comparison's sampled column: the sampled loop at 10 kHz with a 2^16-count encoder."""
    from frictionlab import scenario
    from frictionlab.sampled import simulate_sampled
    from frictionlab.tuning.report import _rms

    sc = scenario.parse(paper.source.replace("t_end = 20.0", "t_end = 0.3"))
    case = sc.case("npd_nl_rej")
    want = simulate_sampled(sc.plant, sc.reference, case, Ts=1e-4, horizon=sc.horizon, encoder_counts=2**16,
                            actuator=sc.actuator).metrics["rms_rad"]
    ideal = simulate_sampled(sc.plant, sc.reference, case, Ts=1e-4, horizon=sc.horizon,
                             actuator=sc.actuator).metrics["rms_rad"]
    assert _rms((sc, case, "sampled")) == want and abs(want / ideal - 1) > 1e-6


def test_bandwidth_sweep_feasibility_follows_the_sample_time(paper, monkeypatch):
    """The sweep's feasible flags are the tuner's constraints at the scenario's sampling.Ts (the
    validation Ts without one): a longer sample time leaves a subset of the points feasible
    (the Euler margins shrink), here 30 -> 24 -> 12 of 36 (the runs are stubbed)."""
    from frictionlab import scenario
    from frictionlab.tuning import report

    monkeypatch.setattr(report, "_map", lambda tasks, workers: [1.0] * len(tasks))
    feasible = []
    for extra in ("", "\n[sampling]\nTs = 2e-4\n", "\n[sampling]\nTs = 1e-3\n"):
        rows = report.bandwidth_sweep(scenario.parse(paper.source + extra), "npd_nl_rej", workers=1)
        feasible.append({(r["w_o"], r["w_c"]) for r in rows if r["feasible"]})
    assert [len(f) for f in feasible] == [30, 24, 12]
    assert feasible[0] > feasible[1] > feasible[2]


def test_bandwidth_tune_starts_from_the_best_feasible_candidate(paper, monkeypatch):
    """tune(bandwidth=True) hands the multistart the best feasible candidate of the bandwidth
    rule, not the geometric-mean match θ0: on the paper preset over 1 s a candidate whose loop
    (simulated here) tracks better than θ0's (the optimisation itself is stubbed)."""
    import importlib

    from frictionlab import scenario
    from frictionlab.loop import simulate
    from frictionlab.tuning import space as sp

    tune_mod = importlib.import_module("frictionlab.tuning.tune")

    class Captured(Exception):
        pass

    def multistart(ev, space, *args, first=None, **kw):
        raise Captured(first, space)

    monkeypatch.setattr(tune_mod.op, "multistart", multistart)
    sc = scenario.parse(paper.source.replace("t_end = 20.0", "t_end = 1.0"))
    case = sc.case("npd_nl_rej")
    lines = []
    with pytest.raises(Captured) as got:
        tune_mod.tune(sc, "npd_nl_rej", bandwidth=True, progress=lines.append)
    first, space = got.value.args
    candidates = [np.clip(np.log(w), space.lower, space.upper) for w in sp.bandwidth_candidates(case)]
    assert any(np.array_equal(first, c) for c in candidates) and not np.array_equal(first, space.theta0)

    def rms(th):
        return simulate(sc.plant, sc.reference, sp.apply(case, space, th), horizon=sc.horizon, tol=sc.tolerances,
                        actuator=sc.actuator).metrics["rms_rad"]

    said = float(re.search(r"bandwidth start: .*rms ([0-9.e-]+) rad", "\n".join(lines)).group(1))
    assert rms(first) == pytest.approx(said, rel=1e-4) and rms(first) < rms(space.theta0)


def test_a_failing_friction_draw_names_the_case_the_draw_the_gains_and_cvodes_flag(paper):
    """Gains e^80 times the scenario's make CVODES fail on the draw: the IntegrationError names
    the case, the draw, every gain and CVODES' own line (its flag)."""
    from frictionlab.errors import IntegrationError
    from frictionlab.tuning.objective import Problem, built, evaluate_draw

    problem = Problem(paper.source.replace("t_end = 20.0", "t_end = 0.05"), "npd_nl_rej")
    space = built(problem)[2]
    with pytest.raises(IntegrationError) as got:
        evaluate_draw(problem, 0, np.asarray(space.theta0) + 80, False)
    text = str(got.value)
    assert text.startswith("case 'npd_nl_rej', friction draw 0: CVODES failed at observers.nonlinear.l1 = ")
    assert all(f"{n} = " in text for n in space.names) and re.search(r'CVode returned "CV_\w+"', text)
    assert got.value.case == "npd_nl_rej"


def test_bound_notes_back_off_sentence_only_with_a_replay():
    """The back-off sentence appears when the back-off check has a replay, and not when it only
    says why it did not run (no rms_replay_rad)."""
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant
    from frictionlab.ocp.solve import notes_for

    plant = Plant(m=0.0025, friction=LuGre(sigma2=0.005))
    bo = {"margin": 0.05, "limits_backed_off": ["u_max"], "rms_optimiser_rad": 1e-3, "rms_replay_rad": 1.1e-3,
          "ratio": 1.1, "peak_torque_Nm": 0.3, "peak_rate_Nm_per_s": 12.0}
    notes = notes_for(_bound_stub(replay_backoff=bo), plant)
    assert notes[1:] == ["back-off check (u_max x 0.95): the optimiser reaches 0.001 rad and its stabilised replay on "
                         "the exact plant under the full limits 0.0011 rad (ratio 1.1; peak 0.3 N·m, 12 N·m/s)"]
    assert len(notes_for(_bound_stub(replay_backoff={"skipped": "no binding limit"}), plant)) == 1


def test_replay_limits_hold_to_the_slack_and_no_further():
    """within_limits: both peaks at most 0.1 % over their limits; a rate 1.5 times its limit fails."""
    from frictionlab.ocp.replay import within_limits

    assert within_limits(0.3, 5.0, 0.3, 5.0) and within_limits(0.3 * 1.0009, 5.0 * 1.0009, 0.3, 5.0)
    assert not within_limits(0.3, 7.5, 0.3, 5.0) and not within_limits(0.3 * 1.0011, 5.0, 0.3, 5.0)
    assert not within_limits(0.3, 5.0 * 1.0011, 0.3, 5.0) and within_limits(1e9, 1e9, math.inf, math.inf)


def test_frontier_and_ladder_share_the_collocation_degree(paper, monkeypatch):
    """The frontier's bounds are comparable with the ladder's: by default both are solved at
    collocation degree 3 (the frontier's BoundOptions captured; the loops and solves stubbed)."""
    import inspect

    from frictionlab.ocp import ladder

    class Captured(Exception):
        pass

    def options(**kw):
        raise Captured(kw["degree"])

    monkeypatch.setattr(ladder, "closed_loop_rows", lambda *a, **kw: [])
    monkeypatch.setattr(ladder, "_best_loop", lambda loops: None)
    monkeypatch.setattr(ladder, "BoundOptions", options)
    with pytest.raises(Captured) as got:
        ladder.run_frontier(paper, [0.5])
    assert got.value.args[0] == 3 == inspect.signature(ladder.run_ladder).parameters["degree"].default


def test_loop_start_without_a_loop_case_is_recorded_as_skipped(paper):
    """The "loop" start with neither a loop case nor a loop result is skipped with its record
    (named, on the mesh's N, no solution), not an error."""
    from frictionlab.ocp import BoundOptions
    from frictionlab.ocp.collocation import transcribe
    from frictionlab.ocp.starts import run_starts

    opts = BoundOptions(N=20, u_max=1.0)
    records, sols = run_starts(transcribe(paper.plant, paper.reference, opts, 0.2), paper.plant, paper.reference, opts,
                               starts=("loop",), tol=paper.tolerances)
    assert sols == [] and records == [{"name": "loop", "N": 20, "status": "skipped: no loop case", "success": False,
                                       "rms_rad": None, "iterations": 0, "wall_s": 0.0, "build_wall_s": 0.0,
                                       "stopped": None}]


def test_homotopy_start_is_stopped_at_the_target_eps_only(paper):
    """The early-stop rule applies to the homotopy's solve at the target ε_v, not to its blunt
    solves: against an unbeatable best (1e-30) the blunt solves run to their end and the target
    solve stops after its first iteration; without a best nothing stops."""
    from types import SimpleNamespace

    from frictionlab.ocp import BoundOptions
    from frictionlab.ocp.collocation import transcribe
    from frictionlab.ocp.starts import solve_start

    opts = BoundOptions(N=20, u_max=1.0, stop_after=1, stop_margin=0.01)
    tr = transcribe(paper.plant, paper.reference, opts, 0.2)
    task = _start_task(paper, "homotopy", opts, tr)
    stopped = solve_start(task, SimpleNamespace(value=1e-30))["record"]
    assert stopped["status"] == "User_Requested_Stop" and stopped["stopped"]["iteration"] == 1
    assert stopped["iterations"] > 1                        # the blunt solves were not stopped
    free = solve_start(task, None)["record"]
    assert free["success"] and free["stopped"] is None


def test_fix_of_a_coulomb_level_above_one_and_a_half_times_the_largest_torque_is_refused():
    """The axis slid, so some logged torque exceeded Fc: the bound is 1.5x max|u| (a factor 2 of
    it is refused, 1.4x accepted); the message names the option and the bound."""
    from frictionlab.errors import ConfigError
    from frictionlab.ident.params import check_fix_physical

    p = {"m": 0.0025, "sigma0": 280.0, "sigma1": 1.0, "sigma2": 0.0, "Fc": 0.22, "Fs": 0.39, "vs": 0.1}
    check_fix_physical({"Fc": 1.4}, p, m_data=0.0025, u_max=1.0)
    with pytest.raises(ConfigError, match=r"--fix Fc=2 is outside the physical bounds \(0, 1.5\]"):
        check_fix_physical({"Fc": 2.0}, p, m_data=0.0025, u_max=1.0)



# ident: the survivors of the seeded sample on the final code (docs/mutation.md, issue 23).

def _paper_experiment(kind: str, n: int | None = None):
    """The paper axis's synthetic ``kind`` experiment (2^16 counts, seed 0): the log, cut to its
    first ``n`` samples, and the truth with the true states."""
    from frictionlab.ident import experiments as ex
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant

    log, truth = ex.make_experiment(Plant(m=0.0025, friction=LuGre(sigma2=0.005)), kind, seed=0, states=True)
    n = n or len(log.t)
    return Log(t=log.t[:n], y=log.y[:n], u=log.u[:n], kind=kind, name=f"{kind}{n}"), truth


def test_encoder_check_calls_two_to_ten_counts_coarse_and_under_two_blind():
    """Presliding range Fs/σ0 of 12, 2.5 and 1.5 encoder quanta: fine; coarse (resolved by few
    counts, still fitted); too coarse (σ0 and σ1 blind)."""
    q = 1e-4
    t = np.arange(400) * 1e-3
    log = Log(t=t, y=q * np.floor(np.arange(400) / 4), u=np.zeros(400), name="grid")
    assert log.quantum == pytest.approx(q, rel=1e-9)
    seen = {}
    for counts in (12.0, 2.5, 1.5):
        p = {**PAPER_AXIS, "sigma0": PAPER_AXIS["Fs"] / (counts * q)}
        c = next(c for c in data_checks([log], p) if c["check"] == "encoder_vs_presliding")
        assert f"{counts:.3g} counts" in c["sentence"], c["sentence"]
        seen[counts] = (c["ok"], c["blind"], "too coarse to see presliding" in c["sentence"],
                        "resolved by few counts" in c["sentence"])
    assert seen == {12.0: (True, [], False, False), 2.5: (False, [], False, True),
                    1.5: (False, ["sigma0", "sigma1"], True, False)}


def test_exact_stage_with_a_free_coulomb_level_converges_to_the_truth():
    """Fc free (so the constraint Fs >= Fc is in the NLP next to the continuity defects), the
    rest fixed at the truth, from 1.1x the true Fc on 0.4 s of the noise-free excitation log: the
    exact-continuity stage converges and recovers Fc to 0.01 %."""
    from frictionlab.ident.fit import fit

    log, truth = _paper_experiment("excitation", 400)
    p = truth["params"]
    res = fit([log], {**p, "Fc": 1.1 * p["Fc"]}, fixed={k: v for k, v in p.items() if k != "Fc"})
    assert res.free == ("Fc",) and res.continuity == "exact"
    assert [s["W"] for s in res.jac["stages"]] == [1.0, None]
    assert res.params["Fc"] == pytest.approx(p["Fc"], rel=1e-4)


def test_identify_reports_the_rms_of_the_position_residuals():
    """Evaluated at the true parameters and states of a noise-free log, the residual is the
    encoder's rounding: identify's residual_rms_rad is the RMS of true position minus logged
    position (to the fit model's RK4 error, 1 %), about q/√12."""
    from frictionlab.ident.identify import identify

    log, truth = _paper_experiment("excitation", 2000)
    X = truth["states"][:, :2000]
    out = identify([log], fit_options={"optimise": False}, start=(truth["params"], [X]))
    ref = float(np.sqrt(np.mean((X[0] - log.y) ** 2)))
    assert ref == pytest.approx(log.quantum / math.sqrt(12), rel=0.1)
    assert out["residual_rms_rad"] == pytest.approx(ref, rel=0.01)


def test_presliding_starts_say_where_m_came_from_and_damp_a_slow_log_at_half_critical():
    """The chirp log drives the resonance: m is taken from it, and the note of the presliding
    response (not another) says so. Its first 2.2 s (the triangle alone) do not: m stays the
    windows' and σ1 starts at a damping ratio of 0.5, σ1 = 2·0.5·√(σ0·m), within the bounds."""
    from frictionlab.ident.initial import initial_estimates

    logs = [_paper_experiment(k)[0] for k in ("stribeck", "presliding", "excitation")]
    p0, notes = initial_estimates(logs)
    assert p0["_evidence"]["excited"] is True
    assert [n for n in notes if "m from its resonance" in n] == [
        "sigma0, sigma1 from the presliding response of presliding4400, m from its resonance"]
    slow = Log(t=logs[1].t[:2200], y=logs[1].y[:2200], u=logs[1].u[:2200], kind="presliding", name="triangle")
    p1, notes = initial_estimates([logs[0], slow, logs[2]])
    assert p1["_evidence"]["excited"] is False and p1["m"] == p1["_m_dynamic"]
    assert p1["sigma1"] / (2 * math.sqrt(p1["sigma0"] * p1["m"])) == pytest.approx(0.5, rel=1e-12)
    assert not [n for n in notes if n.startswith("start out of bounds")], notes


def test_logs_without_acceleration_or_presliding_cannot_start_m():
    """One log at a constant 0.5 rad/s under a constant torque: no accelerating window, no
    presliding response; the error says m cannot be started and what to give."""
    from frictionlab.errors import ConfigError
    from frictionlab.ident.initial import initial_estimates

    t = np.arange(1000) * 1e-3
    log = Log(t=t, y=0.5 * t, u=np.full(1000, 0.3), kind="stribeck", name="steady")
    with pytest.raises(ConfigError, match=r"neither accelerating motion nor a presliding response: m cannot be "
                                          r"started; give --fix m=VALUE or add an excitation log"):
        initial_estimates([log])


def test_presliding_travel_counts_the_rise_up_to_and_including_half_Fs():
    """A torque ramp of Fs/100 per sample reaches 0.5·Fs exactly at sample 50, where the encoder
    reads its 10th count (one count per 5 samples): the rise to 0.5·Fs spans 10 counts, the
    samples after it are not part of it."""
    from frictionlab.ident.initial import presliding_travel

    q, k = 1e-4, np.arange(200)
    log = Log(t=k * 1e-3, y=q * (k // 5), u=k / 100, kind="presliding", name="ramp")
    assert log.u[50] - log.u[0] == 0.5
    k_sec, counts = presliding_travel(log, 1.0)
    assert counts == pytest.approx(10.0, rel=1e-9)
    # 0.01 N·m per 0.2 count; 10 % for the rounding down's lag of half a count over 10
    assert k_sec == pytest.approx(1 / (100 * q / 5), rel=0.1)


def test_a_read_error_after_the_open_names_the_log(tmp_path):
    """/proc/self/mem opens but its first read fails (EIO): the error names the file and the
    system's reason, as for a file that cannot be opened."""
    from frictionlab.errors import ConfigError
    from frictionlab.ident.logs import read_log

    try:
        fh = open("/proc/self/mem", "rb")
    except OSError:
        pytest.skip("no /proc/self/mem to open here")
    with fh:
        try:
            fh.read(1)
        except OSError as exc:
            reason = exc.strerror
        else:
            pytest.skip("/proc/self/mem reads here")
    with pytest.raises(ConfigError, match=rf"^/proc/self/mem: cannot read the log \({re.escape(reason)}\)$"):
        read_log("/proc/self/mem")


def test_jacobians_with_empty_trailing_columns_keep_their_shape():
    """A last log of one shooting interval (15 samples) has no continuity link: the columns of its
    initial state are empty in the continuity Jacobian, which must still span every decision
    variable; the uncertainty then counts that log's initial state (dof = n − 7 − 2·3)."""
    import casadi as ca

    from frictionlab.ident.fit import fit
    from frictionlab.ident.uncertainty import _sparse

    M = ca.DM(ca.Sparsity.triplet(3, 5, [0, 1], [0, 2]), [1.0, 2.0])
    S = _sparse(M)
    assert S.shape == (3, 5)
    np.testing.assert_array_equal(S.toarray(), np.array(M))
    log, truth = _paper_experiment("excitation")
    X = truth["states"]
    logs = [Log(t=log.t[:400], y=log.y[:400], u=log.u[:400], name="a"),
            Log(t=log.t[400:415], y=log.y[400:415], u=log.u[400:415], name="b")]
    res = fit(logs, truth["params"], optimise=False, states=[X[:, :400], X[:, 400:415]])
    assert res.jac["Jg"].shape == (3 * 19, 7 + 3 * 21)
    u = uncertainty(res)
    assert u["dof"] == 415 - 7 - 6
    assert all(math.isfinite(u["params"][k]["estimate"]) for k in res.free)


def test_weak_direction_names_the_parameters_it_mixes_and_its_spread():
    """A linear problem whose m and σ0 columns are nearly the same: the covariance (closed form,
    numpy) has one direction of large variance, along (1, −1)/√2 in (m, σ0). It is reported as
    the one weak direction: its components (>= 0.3), its log std √λ and a sentence naming both
    parameters, the 95 % spread e^(t·√λ) and what would pin each."""
    rng = np.random.default_rng(11)
    n, nf = 40, 3
    J = rng.normal(size=(n, nf + 3))
    J[:, 1] = J[:, 0] + 0.01 * rng.normal(size=n)
    sig_r = 1e-3
    res, N, r = _linear_fit(J, np.zeros((0, nf + 3)), sig_r, noise=30 * sig_r, seed=12)
    u = uncertainty(res)
    dof = n - (nf + 3)
    cov = float(r @ r) / dof * np.linalg.inv(J.T @ J)[:nf, :nf]
    lam, V = np.linalg.eigh(cov)
    t = st.t.ppf(0.975, dof)
    assert t * math.sqrt(lam[-1]) > 1 > t * math.sqrt(lam[-2])          # one weak direction
    assert len(u["weak"]) == 1
    w = u["weak"][0]
    v = V[:, -1] * np.sign(V[0, -1])
    assert set(w["direction"]) == {"m", "sigma0"} and abs(v[2]) < 0.3
    sign = math.copysign(1.0, w["direction"]["m"])
    assert [sign * w["direction"][k] for k in ("m", "sigma0")] == pytest.approx(v[:2], rel=1e-6)
    assert v[:2] == pytest.approx([1 / math.sqrt(2), -1 / math.sqrt(2)], abs=0.01)
    assert w["log_std"] == pytest.approx(math.sqrt(lam[-1]), rel=1e-6)
    first, second = sorted(("m", "sigma0"), key=lambda k: -abs(w["direction"][k]))
    assert w["sentence"].startswith(f"the data barely see {first} and {second} (95 % spread a factor "
                                    f"{math.exp(t * math.sqrt(lam[-1])):.3g} along this direction")
    assert "m: an excitation log" in w["sentence"] and "sigma0: a presliding log" in w["sentence"]


def test_static_map_fit_starts_on_the_line_through_the_fast_points(monkeypatch):
    """Exact points of the paper axis's static map at the stribeck levels, both directions: every
    grid start of the robust fit has Fc and σ2 from the line through the faster half of the
    points (numpy's polyfit of |F| on |v|; the Stribeck term is under 1e-4 of Fc there, so it is
    the truth's Fc + σ2·v) and Fs the largest torque of the slowest quarter. A start elsewhere
    (Fc at 1/|F|, say) still converges on exact points but, on noisy ones with stick-slip
    outliers, can end in another minimum (docs/mutation.md). The fit returns the truth."""
    from frictionlab.ident import initial as ini

    Fc, Fs, vs, s2 = 0.22, 0.39, 0.1, 0.005
    lv = np.geomspace(0.5 * vs, 2.0, 10)
    v = np.r_[lv, -lv]
    F = np.sign(v) * (Fc + (Fs - Fc) * np.exp(-(v / vs) ** 2)) + s2 * v
    starts, least_squares = [], ini.so.least_squares
    monkeypatch.setattr(ini.so, "least_squares", lambda f, x0, **kw: (starts.append(x0), least_squares(f, x0, **kw))[1])
    got = ini.fit_static_map(v, F)
    fast = np.abs(v) >= np.median(np.abs(v))
    slope, icpt = np.polyfit(np.abs(v[fast]), np.abs(F[fast]), 1)
    assert (icpt, slope) == pytest.approx((Fc, s2), rel=1e-3)
    assert len(starts) == 12
    for th in starts:
        assert (math.exp(th[0]), th[3]) == pytest.approx((icpt, slope), rel=1e-9)
        assert math.exp(th[0]) + math.exp(th[1]) == pytest.approx(np.max(np.abs(F)[np.abs(v) <= np.percentile(np.abs(v), 25)]),
                                                                   rel=1e-9)
    assert got == pytest.approx((Fc, Fs, vs, s2), rel=1e-6)


# ident, its sample on the code with the measured-torque model (issue 23, docs/mutation.md).

def test_penalised_interval_is_the_inverse_of_the_weighted_normal_matrix():
    """A fit left with continuity as a penalty (weight W): cov = s²·[(J_rᵀJ_r + W·J_gᵀJ_g)⁻¹]_θθ
    with s² = |r/sig_r|²/(n − p), by numpy; the continuity rows must carry their weight (W = 1e6, the scale of J_rᵀJ_r)."""
    rng = np.random.default_rng(11)
    n, nf, W = 40, 3, 1e6
    J = rng.normal(size=(n, nf + 3)) * [1.0, 3.0, 0.2, 1.0, 1.0, 1.0]
    G = rng.normal(size=(2, nf + 3))
    sig_r = 1e-3
    res, _, r = _linear_fit(J, G, sig_r, noise=30 * sig_r, seed=12)
    res.jac["W"] = W
    res.continuity = "penalised"
    u = uncertainty(res)
    Jr = J / sig_r
    s2 = float((r / sig_r) @ (r / sig_r)) / (n - nf - 3)
    cov = s2 * np.linalg.inv(Jr.T @ Jr + W * G.T @ G)[:nf, :nf]
    unweighted = s2 * np.linalg.inv(Jr.T @ Jr)[:nf, :nf]
    assert not np.allclose(np.diag(cov), np.diag(unweighted), rtol=1e-2)   # the weight matters here
    for i, k in enumerate(res.free):
        if u["params"][k]["identifiable"]:
            assert u["params"][k]["std"] == pytest.approx(res.params[k] * math.sqrt(cov[i, i]), rel=1e-6), k
    assert any(u["params"][k]["identifiable"] for k in res.free)


def test_a_negative_round_off_variance_is_unbounded_not_an_error():
    """A diagonal of the covariance that round-off leaves below zero is an unbounded interval
    (std None, flagged), as an infinite one is; not a math domain error."""
    from frictionlab.ident.uncertainty import _summary

    res, _, _ = _linear_fit(np.eye(6), np.zeros((0, 6)), 1e-3, noise=1e-3, seed=0)
    C = np.diag([-1e-30, 1e-6, np.inf])
    out = _summary(res, C, 1.0, 2.0, np.zeros(3), np.eye(3), 10)
    for k in ("m", "sigma1"):
        assert out["params"][k]["std"] is None and out["params"][k]["identifiable"] is False, k
        assert out["params"][k]["ci95_high"] is None, k
    assert out["params"]["sigma0"]["identifiable"] is True


def test_a_log_starting_with_a_utf8_byte_order_mark_reads_as_without(tmp_path):
    """Spreadsheet exports start with a BOM: the header is read after it, the rows as without."""
    from frictionlab.ident.logs import read_log

    t = np.arange(50) * 1e-3
    plain = tmp_path / "plain.csv"
    plain.write_text("t,y,u\n" + "".join(f"{a:.6g},{1e-4 * i:.6g},{0.1:.6g}\n" for i, a in enumerate(t)))
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    a, b = read_log(plain), read_log(bom)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.u, b.u)


def test_torque_unit_check_runs_on_a_log_of_five_windows():
    """Five 10 ms windows (three window accelerations, the fewest the check uses): a torque 1000x
    too small for m·a (a = 100 rad/s², m = 1e-3: m·a = 0.1 N·m, u = 1e-5 N·m) is refused."""
    from frictionlab.errors import ConfigError
    from frictionlab.ident.logs import check_torque_unit

    t = np.arange(50) * 1e-3                                      # w = 10 samples: 5 windows
    log = Log(t=t, y=0.5 * 100.0 * t**2, u=np.full(50, 1e-5), name="five")
    with pytest.raises(ConfigError, match="five: column u"):
        check_torque_unit(log, 1e-3)
    check_torque_unit(Log(t=t, y=0.5 * 100.0 * t**2, u=np.full(50, 0.1), name="ok"), 1e-3)


def test_experiment_run_names_the_sample_where_it_diverged():
    """A non-finite feedforward torque at sample 73 (in the second 50-sample block) makes the
    logged torque non-finite there first: IntegrationError at t = 73·Ts."""
    from frictionlab.errors import IntegrationError
    from frictionlab.ident.runner import run
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant

    uff = np.full(120, 0.1)
    uff[73] = np.nan
    with pytest.raises(IntegrationError, match=r"diverged near t = 0\.073 s") as exc:
        run(Plant(m=0.0025, friction=LuGre(sigma2=0.005)), 1e-3, {"uff": uff}, qstep=1e-4, name="nan")
    assert exc.value.time == pytest.approx(0.073)


def test_torque_floor_of_a_noise_free_ramp_is_a_thousandth_of_its_peak():
    """A torque without white part (a ramp: zero second difference) has no robust floor; the
    floor falls back to 1e-3 of the largest |u| over the logs."""
    from frictionlab.ident.torque_noise import torque_floor

    t = np.arange(100) * 1e-3
    logs = [Log(t=t, y=np.zeros(100), u=0.2 * t, name="a"), Log(t=t, y=np.zeros(100), u=-3.0 * t, name="b")]
    assert torque_floor(logs) == pytest.approx(1e-3 * 3.0 * t[-1], rel=1e-12)


def test_presliding_fit_with_m_held_returns_m0_and_the_stiffness():
    """A presliding response far below its resonance (0.5 Hz torque sine, resonance ~53 Hz),
    simulated with scipy: with m held (fit_m=False) the fit returns m0 itself and σ0 within 1 %."""
    from frictionlab.ident.initial import presliding_fit

    m, k, c = 0.0025, 280.0, 1.0
    t = np.arange(2000) * 1e-3
    u = 0.1 * np.sin(2 * np.pi * 0.5 * t)
    sol = si.solve_ivp(lambda s, x: [x[1], (0.1 * np.sin(2 * np.pi * 0.5 * s) - k * x[0] - c * x[1]) / m],
                       (0, t[-1]), [0.0, 0.1 * 2 * np.pi * 0.5 / k * 0], t_eval=t, rtol=1e-10, atol=1e-14, max_step=1e-4)
    log = Log(t=t, y=sol.y[0], u=u, name="pre")
    m_fit, k_fit, _ = presliding_fit(log, 0.004, 0.005, 0.39, fit_m=False)
    assert m_fit == 0.004
    assert k_fit == pytest.approx(k, rel=0.01)


def test_data_check_leaves_a_fixed_blind_parameter_as_given():
    """The coarse encoder's check calls σ0 and σ1 blind; with σ1 fixed (--fix) it stays the given
    value, fixed, identifiable, with no weak-direction sentence; σ0 (free) is overruled."""
    from frictionlab.ident import experiments as ex
    from frictionlab.ident.identify import identify
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant

    plant = Plant(m=0.0025, friction=LuGre(sigma2=0.005))
    setup = ex.Setup(encoder_counts=4096, torque_noise_std=0.005 * 0.39)
    runs = [ex.make_experiment(plant, k, setup, seed=0, states=True) for k in ("stribeck", "presliding", "excitation")]
    p_true = runs[0][1]["params"]
    out = identify([lg for lg, _ in runs], fixed={"sigma1": p_true["sigma1"]}, m_ref=plant.m,
                   fit_options={"optimise": False}, start=(p_true, [tr["states"] for _, tr in runs]))
    enc = next(c for c in out["checks"] if c["check"] == "encoder_vs_presliding")
    assert enc["blind"] == ["sigma0", "sigma1"]
    assert out["params"]["sigma1"]["identifiable"] is True and out["params"]["sigma1"]["std"] == 0.0
    assert out["params"]["sigma0"]["identifiable"] is False
    assert not any("sigma1 is not identifiable" in w["sentence"] for w in out["weak"])
    assert any("sigma0 is not identifiable" in w["sentence"] for w in out["weak"])


def test_write_model_writes_and_returns_the_model_text(tmp_path):
    from frictionlab.ident.model_toml import model_text, write_model

    est = {k: {"estimate": v, "identifiable": True, "ci95_low": 0.9 * v, "ci95_high": 1.1 * v}
           for k, v in PAPER_AXIS.items()}
    path = tmp_path / "axis.toml"
    text = write_model(path, est, source="a.csv")
    assert text == model_text(est, source="a.csv") and path.read_text() == text


def test_static_map_start_counts_the_steady_windows_by_the_sign_of_their_velocity():
    """The Stribeck log's steady windows (both window lengths), split by the sign of their
    velocity, as the note reports them; their accelerations split otherwise (noise)."""
    from frictionlab.ident.initial import WINDOW_S, initial_estimates, windows

    log = _paper_experiment("stribeck")[0]
    W = np.vstack([windows(log, ws) for ws in (WINDOW_S, 4 * WINDOW_S)])
    steady = W[W[:, 3] > 0]
    n_pos, n_neg = int(np.sum(steady[:, 0] > 0)), int(np.sum(steady[:, 0] < 0))
    assert n_pos >= 2 and n_neg >= 2 and int(np.sum(steady[:, 1] > 0)) != n_pos
    _, notes = initial_estimates([log, _paper_experiment("presliding")[0]])
    assert f"static map from {n_pos + n_neg} steady windows ({n_pos} positive, {n_neg} negative velocities)" in notes


def test_crude_coulomb_start_is_the_median_torque_of_the_moving_windows():
    """The presliding log alone has too few steady windows for a static map: Fc starts at the
    median |mean torque| of its moving windows (both lengths), not of its samples."""
    from frictionlab.ident.initial import WINDOW_S, initial_estimates, windows

    log = _paper_experiment("presliding")[0]
    W = np.vstack([windows(log, ws) for ws in (WINDOW_S, 4 * WINDOW_S)])
    Fc = float(np.median(np.abs(W[np.abs(W[:, 0]) > 0][:, 2])))
    assert Fc != pytest.approx(float(np.median(np.abs(log.u))), rel=0.05)
    p0, notes = initial_estimates([log])
    assert any(n.startswith("only ") and "Fc from the median moving torque" in n for n in notes), notes
    assert p0["Fc"] == pytest.approx(Fc, rel=1e-12)


def test_a_presliding_log_of_four_quanta_is_too_few_whatever_the_quantum():
    """A presliding log on a grid of exactly 1 (a position logged in counts) spanning 4 quanta
    is quantisation, not a response: crude σ0, σ1 starts, with the count in the note."""
    from frictionlab.ident.initial import initial_estimates

    t = np.arange(2000) * 1e-3
    pre = Log(t=t, y=np.round(2 * np.sin(2 * np.pi * t)), u=0.1 * np.sin(2 * np.pi * t), kind="presliding", name="counts")
    assert pre.quantum == 1.0 and np.ptp(pre.y) == 4.0
    _, notes = initial_estimates([_paper_experiment("stribeck")[0], pre], {"m": PAPER_AXIS["m"]})
    assert "the presliding log spans 4 encoder quanta: too few to fit; crude starts for sigma0, sigma1" in notes


# tuning, its sample on the code with the sampled objective and the frontier (issue 23).

def test_frontier_plot_draws_the_rms_in_mrad():
    """Each point of the frontier figure at (RMS torque rate, 1000 x tracking RMS): the frontier
    line sorted by torque rate, the three marks at their rows."""
    import matplotlib.pyplot as plt

    from frictionlab.tuning.frontier import plot

    rows = [{"kind": "frontier", "torque_rate_rms_Nm_per_s": 40.0, "rms_rad": 2e-4},
            {"kind": "frontier", "torque_rate_rms_Nm_per_s": 10.0, "rms_rad": 5e-4},
            {"kind": "start", "torque_rate_rms_Nm_per_s": 30.0, "rms_rad": 7e-4},
            {"kind": "bandwidth_rule", "torque_rate_rms_Nm_per_s": 20.0, "rms_rad": 3e-4},
            {"kind": "chosen", "torque_rate_rms_Nm_per_s": 15.0, "rms_rad": 4e-4}]
    fig, ax = plot(rows)
    got = [(ln.get_xdata().tolist(), ln.get_ydata().tolist()) for ln in ax.get_lines()]
    plt.close(fig)
    assert got == [([10.0, 40.0], [0.5, 0.2]), ([30.0], [0.7]), ([20.0], [0.3]), ([15.0], [0.4])]


@pytest.mark.parametrize("budget", [30, 3000])
def test_differential_evolution_outcome_keeps_scipys_message(budget):
    """The outcome carries scipy's own termination words: "Maximum number of iterations" when the
    budget ran out, its success message when the population converged (a 2-D sphere)."""
    from frictionlab.tuning.search import de

    out = de(lambda X: np.sum(np.asarray(X) ** 2, axis=1), [0.5, -0.5], [-1.0, -1.0], [1.0, 1.0], budget=budget, seed=0)
    assert isinstance(out.optimiser_status, str)
    if out.status == "budget_exhausted":
        assert budget == 30 and "Maximum number of iterations" in out.optimiser_status
    else:
        assert budget == 3000 and "successfully" in out.optimiser_status


def test_multistart_times_each_start_within_the_call(paper):
    """A start's wall_s is the time its Ipopt run took: positive and within the tune call."""
    import time

    from frictionlab import scenario
    from frictionlab.tuning.tune import tune

    sc = scenario.parse(paper.source.replace("t_end = 20.0", "t_end = 0.5"))
    t0 = time.perf_counter()
    res = tune(sc, "npd_nl_rej", starts=1, max_iter=1)
    elapsed = time.perf_counter() - t0
    assert res.starts and all(0 < s["wall_s"] <= elapsed for s in res.starts)


# ocp, its seed-1 sample on main's code (issue 23, docs/mutation.md): the paper axis over 0.2 s
# on 20 intervals, u_max = 1 N·m (loose), solves in a few Ipopt iterations.

def _small_ocp(paper, N=20, t_end=0.2, u_max=1.0, **kw):
    """(opts, transcription, the clipped inverse-dynamics start) of a small paper problem."""
    from frictionlab.ocp import BoundOptions, guess
    from frictionlab.ocp.collocation import transcribe

    opts = BoundOptions(N=N, u_max=u_max, **kw)
    tr = transcribe(paper.plant, paper.reference, opts, t_end)
    X, u = guess.inverse_dynamics_torque(tr, paper.plant, paper.reference, paper.tolerances)
    return opts, tr, guess.clipped(tr, X, u, opts.u_max)


def _start_task(paper, name, opts, tr, **kw):
    """The task dict ``starts.solve_start`` takes, on ``tr``'s mesh."""
    return {"name": name, "plant": paper.plant, "ref": paper.reference, "opts": opts, "t_end": tr.mesh.t_end,
            "mesh": tr.mesh, "tol": paper.tolerances, "loop_case": None, "loop_result": None} | kw


def test_warm_resolve_of_a_converged_optimum_returns_at_once(paper):
    """Warm from an optimum and its multipliers Ipopt has nothing left to do (measured 0
    iterations): the warm options keep the multipliers where they are, not pushed up to a
    bound-push of order one (7 iterations then)."""
    from frictionlab.ocp.starts import solve_limits

    opts, tr, w0 = _small_ocp(paper)
    sol = solve_limits(tr, w0, opts, opts.eps_v, "cold")
    again = solve_limits(tr, sol["w"], opts, opts.eps_v, "warm", lam_x0=sol["lam_x"], lam_g0=sol["lam_g"])
    assert sol["success"] and again["success"]
    assert again["iterations"] <= 1 and again["f"] == pytest.approx(sol["f"], rel=1e-6)


def test_homotopy_passes_each_smoothings_multipliers_to_the_next(paper):
    """Each ε_v of the homotopy starts warm from the last solution's multipliers: fewer
    iterations in all (measured 8) than the same chain solved cold from each solution (13)."""
    from frictionlab.ocp.problem import HOMOTOPY_EPS
    from frictionlab.ocp.starts import _homotopy, solve_limits

    opts, tr, w = _small_ocp(paper)
    warm = _homotopy(tr, w, opts, "homotopy")
    cold = 0
    for eps in [e for e in HOMOTOPY_EPS if e > opts.eps_v] + [opts.eps_v]:
        sol = solve_limits(tr, w, opts, eps, f"cold, eps_v = {eps:g}")
        assert sol["success"]
        cold, w = cold + sol["iterations"], sol["w"]
    assert warm["success"] and warm["iterations"] < cold


def test_mesh_check_warm_starts_the_2N_solve_with_the_N_multipliers(paper):
    """The 2N re-solve of the mesh check takes the N solution's multipliers (refined onto the
    bisected mesh): fewer iterations (measured 2) than the same solve from the same point cold (4),
    to the same optimum."""
    import dataclasses

    from frictionlab.ocp import guess
    from frictionlab.ocp.collocation import bisect, transcribe
    from frictionlab.ocp.starts import rms_of, solve_limits
    from frictionlab.ocp.verify import check_mesh

    opts, tr, w0 = _small_ocp(paper)
    best = solve_limits(tr, w0, opts, opts.eps_v, "N")
    mesh = check_mesh(tr, best, paper.plant, paper.reference, opts, tr.mesh.t_end)
    opts2 = dataclasses.replace(opts, N=2 * opts.N)
    tr2 = transcribe(paper.plant, paper.reference, opts2, tr.mesh.t_end, mesh=bisect(tr.mesh))
    cold = solve_limits(tr2, guess.refine(tr2, tr, best["w"]), opts2, opts.eps_v, "2N cold")
    assert mesh["status"] == cold["status"] == "Solve_Succeeded"
    assert mesh["iterations"] < cold["iterations"]
    assert mesh["rms_2N_rad"] == pytest.approx(rms_of(cold), rel=1e-6)


def test_loop_start_simulates_its_loop_under_the_rate_limit(paper, monkeypatch):
    """The "loop" start's closed loop runs through the bound's actuator, rate limit included: over
    2 s at rate_max = 3 N·m/s the NPD loop's applied torque slews at most 3 N·m/s (0.1 %), where
    without the limit it slews at 18 N·m/s."""
    from frictionlab.ocp import starts

    runs = []

    def simulate(*args, **kw):
        runs.append(starts_simulate(*args, **kw))
        return runs[-1]

    starts_simulate = starts.simulate
    monkeypatch.setattr(starts, "simulate", simulate)
    opts, tr, _ = _small_ocp(paper, t_end=2.0, u_max=0.4, rate_max=3.0)
    out = starts.solve_start(_start_task(paper, "loop", opts, tr, loop_case=paper.case("npd_nl_rej")))
    assert out["name"] == "loop:npd_nl_rej" and len(runs) == 1
    res = runs[0]
    assert np.max(np.abs(np.diff(res.u) / np.diff(res.t))) <= 3.0 * 1.001
    assert np.max(np.abs(res.u)) <= 0.4 * 1.001


def test_refine_speed_sets_where_the_mesh_is_fine(paper):
    """refine_speed = 0.05 rad/s (not the default 3·vs = 0.3 rad/s) moves the mesh's nodes: the
    intervals are 4 times shorter where |ẋ_r| < 0.05 rad/s than elsewhere (the default's mesh,
    fine up to 0.3 rad/s, has a ratio of 1 between those two sets)."""
    from frictionlab.ocp import BoundOptions
    from frictionlab.ocp.collocation import make_mesh, sample_reference

    mesh = make_mesh(BoundOptions(N=400, refine=4.0, refine_speed=0.05), 20.0, paper.reference, paper.plant)
    default = make_mesh(BoundOptions(N=400, refine=4.0), 20.0, paper.reference, paper.plant)
    w, g = mesh.widths(), mesh.grid()
    slow = np.abs(sample_reference(paper.reference, 0.5 * (g[1:] + g[:-1]))["vr"]) < 0.05
    assert 0 < slow.sum() < mesh.N and not np.allclose(g, default.grid())
    assert np.median(w[~slow]) / np.median(w[slow]) == pytest.approx(4.0, rel=1e-3)


def test_sequence_error_names_two_to_the_sequence():
    """N = 100 with sequence = 3: the message gives the divisor 2^3 = 8 (not 2·3 = 6, which 100 is
    not divisible by either, nor 2^1 = 2 · 1, where the two coincide)."""
    from frictionlab.errors import ConfigError
    from frictionlab.ocp import BoundOptions

    with pytest.raises(ConfigError) as got:
        BoundOptions(N=100, sequence=3)
    assert str(got.value) == ("BoundOptions.sequence = 3 is invalid with N = 100: N must be divisible by "
                              "2^sequence = 8")


def test_ladder_bound_note_gives_the_mesh_change_in_percent():
    """The bound rung's note ends with the N->2N change of the RMS in percent (rel_change 9e-4:
    0.09 %), and says nothing of the mesh when its check has no change (the 2N solve failed)."""
    from types import SimpleNamespace

    from frictionlab.ocp.ladder import _bound_row

    s = {"status": "Solve_Succeeded", "iterations": 12, "solve_wall_s": 1.3, "total_iterations": 40,
         "total_wall_s": 3.5, "N": 100, "best_start": "homotopy", "starts_spread_rad": 1.5e-5, "replay_ratio": 1.0004,
         "verified": True, "rms_achievable_rad": 2.02e-4, "achievable_from": "stabilised",
         "mesh_check": {"rel_change": 9e-4}, "inverse_dynamics": {}, "max_abs_torque_Nm": 0.4}
    row = _bound_row(SimpleNamespace(summary=lambda: s, rms_bound_rad=2.0e-4))
    assert row["notes"] == ("Solve_Succeeded, 12 it, 1.3 s (40 it, 3.5 s in all), N=100, best start homotopy, "
                            "spread 1.5e-05 rad, stabilised replay ratio 1, verified, achievable 0.000202 rad "
                            "(stabilised replay), mesh N->2N change 0.09%")
    failed = _bound_row(SimpleNamespace(summary=lambda: s | {"mesh_check": {"status": "Restoration_Failed"}},
                                        rms_bound_rad=2.0e-4))
    assert "mesh" not in failed["notes"]


def test_frontier_figure_fills_its_canvas_with_every_label_inside():
    """The frontier as saved (savefig, no tight bbox): its axes with their labels and the "no limit"
    mark fill the 8 x 5 in figure to within 2 % on every side (measured 0.5 %; matplotlib's default
    margins leave 4.7 % on the left and 10 % on the right) and nothing is cut off."""
    from frictionlab.ocp.ladder import BOUND, MODEL_BASED, plot_frontier
    from frictionlab.plotting import plt

    rows = [{"u_max_Nm": u, "rung": r, "rms_rad": v} for u in (0.3, 0.4, math.inf)
            for r, v in ((MODEL_BASED, 1e-3), (BOUND, 1e-4))]
    fig, ax = plot_frontier(rows)
    fig.canvas.draw()
    box, (W, H) = ax.get_tightbbox(fig.canvas.get_renderer()), fig.canvas.get_width_height()
    plt.close(fig)
    assert 0 <= box.x0 < 0.02 * W and 0.98 * W < box.x1 <= W
    assert 0 <= box.y0 < 0.02 * H and 0.98 * H < box.y1 <= H


def test_excitation_design_is_two_sine_periods_then_a_three_second_ramp():
    """The excitation rows: 4 s of the 0.5 Hz sine (two whole periods, so the ramp starts from
    the sine's end position, 0, moving the same way, forward) at kp 2,
    then 3 s of the 0.1 rad/s ramp at kp 5: 7 s in all."""
    from frictionlab.ident.experiments import excitation_rows
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant

    Ts = 0.01
    rows = excitation_rows(Plant(m=0.0025, friction=LuGre(sigma2=0.005)), Ts)
    assert all(len(v) == 700 for v in rows.values())
    assert np.all(rows["kp"][:400] == 2.0) and np.all(rows["kp"][400:] == 5.0)
    w = 2 * np.pi * 0.5
    assert rows["xr"][400] == pytest.approx(0.0, abs=1e-4)        # 0.4·sin(2·2π), extrapolated one step
    assert rows["vr"][399] == pytest.approx(0.4 * w * math.cos(w * 3.99)) and rows["vr"][399] > 0


def test_synthetic_log_is_named_as_asked_or_after_its_kind():
    """make_experiment's log carries ``name`` (the messages name it), or the kind without one."""
    from frictionlab.ident import experiments as ex
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant

    plant = Plant(m=0.0025, friction=LuGre(sigma2=0.005))
    assert ex.make_experiment(plant, "presliding", name="axis 1")[0].name == "axis 1"
    assert ex.make_experiment(plant, "presliding")[0].name == "presliding"


def test_fastest_rate_damping_term_is_two_sigma1_plus_sigma2_over_m():
    """With σ0 = 0 the fastest rate is the damping of v, (2σ1 + σ2)/m: 2·1 + 2 = 4 1/s at m = 1."""
    from frictionlab.ident.fit import fastest_rate

    p = {"m": 1.0, "sigma0": 0.0, "sigma1": 1.0, "sigma2": 2.0, "Fc": 0.2, "Fs": 0.3, "vs": 0.01}
    assert fastest_rate(p, 1.0) == pytest.approx(4.0)


def _identify_at_the_truth(**kw):
    """identify, not optimised, at the true parameters and states of 2000 samples of the paper
    axis's excitation log: (out, log, true states)."""
    from frictionlab.ident.identify import identify

    log, truth = _paper_experiment("excitation", 2000)
    X = truth["states"][:, :2000]
    return identify([log], fit_options={"optimise": False}, start=(truth["params"], [X]), **kw), log, X


def test_identify_reports_the_rms_of_the_validation_replay():
    """Validated on the fitted log itself at the truth, the replay's error is the encoder's
    rounding: validation_rms_rad is the RMS of true minus logged position (to RK4's 1 %)."""
    out, log, X = _identify_at_the_truth(validate=[log := _paper_experiment("excitation", 2000)[0]])
    assert out["validation_rms_rad"] == pytest.approx(float(np.sqrt(np.mean((X[0] - log.y) ** 2))), rel=0.01)


def test_inertia_of_exactly_the_unit_factor_times_the_reference_is_accepted():
    """The inertia check's band 1/UNIT_FACTOR..UNIT_FACTOR x the reference is closed: m at exactly
    100x m_ref (0.0025 against 2.5e-5) is fitted; just above it is the unit error."""
    from frictionlab.errors import ConfigError
    from frictionlab.ident.logs import UNIT_FACTOR

    assert 0.0025 / 2.5e-5 == UNIT_FACTOR
    assert _identify_at_the_truth(m_ref=2.5e-5)[0]["status"] == "evaluated"
    with pytest.raises(ConfigError, match="column u implies an inertia"):
        _identify_at_the_truth(m_ref=2.4e-5)


def test_identify_reports_the_fits_stages():
    """identify's "stages" is the fit's record of its stages: Fc free from 1.1x the truth on
    0.4 s of the excitation log, the penalised stage (W = 1) then the exact one, whose iterations
    add up to the reported count."""
    from frictionlab.ident.identify import identify

    log, truth = _paper_experiment("excitation", 400)
    p = truth["params"]
    out = identify([log], fixed={k: v for k, v in p.items() if k != "Fc"},
                   start=({**p, "Fc": 1.1 * p["Fc"]}, [truth["states"][:, :400]]))
    assert [s["W"] for s in out["stages"]] == [1.0, None]
    assert sum(s["iterations"] for s in out["stages"]) == out["iterations"]


def _eiv_result(J, r, n_e):
    """A FitResult of an errors-in-variables fit (unit σ_r and s_u, exact continuity, one log,
    one free parameter) whose residuals r have the Jacobian J, its last n_e columns the torque
    errors' (at 0)."""
    params = {"m": 0.0025, "sigma0": 280.0, "sigma1": 1.0, "sigma2": 0.005, "Fc": 0.22, "Fs": 0.39, "vs": 0.01}
    jac = {"nf": 1, "K": 1, "first": [0], "Jr": J, "Jg": np.zeros((0, J.shape[1])), "W": None, "sig_r": 1.0,
           "n_eps": n_e, "eps": np.zeros(n_e), "g": np.zeros(0), "s_u": 1.0}
    return FitResult(params=params, free=("m",), status="evaluated", continuity="exact", iterations=0, success=True,
                     wall_s=0.0, residuals=[r], x0=[np.zeros(3)], jac=jac)


def test_torque_error_redundancy_leaves_the_positions_one_degree_of_freedom():
    """A torque error per residual (10 residuals, p = 1 parameter + 3 initial states): the
    positions determine the torque errors, whose redundancy would take every residual degree of
    freedom; it is capped at n − p − 1 = 5, so σ_r keeps one and both variances stay finite."""
    from frictionlab.ident.torque_noise import variance_components

    rng = np.random.default_rng(0)
    n = 10
    vc = variance_components(_eiv_result(np.hstack([rng.normal(size=(n, 4)), np.eye(n)]), 1e-3 * rng.normal(size=n), n))
    assert vc["redundancy"] == n - 4 - 1
    assert vc["s_r_rad"] > 0 and math.isfinite(vc["s_r_rad"]) and vc["s_u"] > 0 and math.isfinite(vc["s_u"])


def test_reduced_jacobian_of_two_logs_takes_each_logs_own_initial_state():
    """Two logs, three nodes (log 1: nodes 0 and 1, continuity x1 = M·x0 + B·θ; log 2: node 2):
    the single-shooting Jacobian over (θ, x0, x2) is the chain rule by hand,
    [Jθ + J1·B, J0 + J1·M, J2]."""
    from frictionlab.ident.uncertainty import reduced_jacobian

    rng = np.random.default_rng(3)
    n, nf, K = 12, 1, 3
    Jr = rng.normal(size=(n, nf + 3 * K))
    B, M = rng.normal(size=(3, 1)), rng.normal(size=(3, 3))
    Jg = np.hstack([B, M, -np.eye(3), np.zeros((3, 3))])
    res = FitResult(params={}, free=("m",), status="evaluated", continuity="exact", iterations=0, success=True,
                    wall_s=0.0, residuals=[np.zeros(n)], x0=[np.zeros(3)] * 2,
                    jac={"nf": nf, "K": K, "first": [0, 2], "Jr": Jr, "Jg": Jg})
    J1 = Jr[:, 4:7]
    ref = np.hstack([Jr[:, :1] + J1 @ B, Jr[:, 1:4] + J1 @ M, Jr[:, 7:10]])
    J, got_nf = reduced_jacobian(res)
    assert got_nf == nf
    np.testing.assert_allclose(J, ref, rtol=1e-12, atol=1e-12)


# ocp, its seed-2 sample on main's code (issue 23, docs/mutation.md).

def test_a_refine_of_two_makes_the_low_speed_intervals_half_as_long(paper):
    """refine = 2 is a refinement, not the uniform mesh of refine = 1: where |ẋ_r| < 3·vs the
    intervals are half as long as elsewhere."""
    from frictionlab.ocp import BoundOptions
    from frictionlab.ocp.collocation import make_mesh, sample_reference

    mesh = make_mesh(BoundOptions(N=400, refine=2.0), 20.0, paper.reference, paper.plant)
    w, g = mesh.widths(), mesh.grid()
    slow = np.abs(sample_reference(paper.reference, 0.5 * (g[1:] + g[:-1]))["vr"]) < 3 * paper.plant.friction.vs
    assert 0 < slow.sum() < mesh.N
    assert np.median(w[~slow]) / np.median(w[slow]) == pytest.approx(2.0, rel=1e-3)


def test_a_failed_ipopt_solve_raises_naming_label_status_and_what_to_change(paper):
    """ipopt.solve, stopped by max_iter = 1, raises a SolveError whose message gives the label,
    Ipopt's status, the iterations, N, u_max and eps_v (not an empty message)."""
    from frictionlab.ocp import SolveError, ipopt

    opts, tr, w0 = _small_ocp(paper)
    with pytest.raises(SolveError) as got:
        ipopt.solve(tr, w0, u_max=opts.u_max, rate_max=opts.rate_max, eps_v=opts.eps_v, max_iter=1, label="tiny")
    assert got.value.status == "Maximum_Iterations_Exceeded"
    assert re.match(r"tiny: Ipopt returned 'Maximum_Iterations_Exceeded' after 1 iterations \(N = 20, "
                    r"u_max = 1 N·m, eps_v = [0-9.e-]+ rad/s\); \S", str(got.value))


def test_ladder_figure_labels_its_axis_and_keeps_its_labels_inside():
    """The ladder's bars: the x axis says "RMS tracking error [rad]" and, saved as is, the rung
    names and the axis label lie inside the figure (constrained layout)."""
    from frictionlab.ocp.ladder import plot_ladder
    from frictionlab.plotting import plt

    rows = [{"rung": name, "rms_rad": v} for name, v in
            (("a rather long closed-loop rung name", 1e-3), ("another rung", 5e-4), ("bound", 1e-4))]
    fig, ax = plot_ladder(rows)
    fig.canvas.draw()
    box, (W, H) = ax.get_tightbbox(fig.canvas.get_renderer()), fig.canvas.get_width_height()
    label = ax.get_xlabel()
    plt.close(fig)
    assert label == "RMS tracking error [rad]"
    assert 0 <= box.x0 < 0.05 * W and box.x1 <= W and 0 <= box.y0 < 0.05 * H and box.y1 <= H


def _bound_kwargs(monkeypatch, run):
    """The keyword arguments the ladder's ``bound`` is called with by ``run()`` (stopped there)."""
    from frictionlab.ocp import ladder

    stop_at(monkeypatch, ladder, "bound")
    with pytest.raises(Stopped) as got:
        run(ladder)
    return got.value.args[1]


def test_ladder_and_frontier_bounds_skip_the_mesh_check_unless_asked(paper, monkeypatch):
    """run_ladder's bound runs without the N vs 2N check by default (it doubles the cost) and
    run_frontier's never (the closed loop's start is feasible on N only)."""
    assert _bound_kwargs(monkeypatch, lambda m: m.run_ladder(paper, u_max=0.4, N=20, t_end=0.2))["mesh_check"] is False
    assert _bound_kwargs(monkeypatch, lambda m: m.run_frontier(paper, [0.4], N=20, t_end=0.2))["mesh_check"] is False


def test_bound_sequence_refines_its_meshes_at_low_speed_and_warm_starts_the_multipliers(paper):
    """With sequence = 1 the bound's final mesh is the bisected N/2 mesh refined where
    |ẋ_r| < refine_speed (here 1e-4 rad/s, the first 0.13 s), not a uniform one, and its N solve
    starts from the N/2 multipliers: fewer iterations (measured 2) than the same solve cold (4)."""
    from frictionlab.ocp import BoundOptions, bound, guess
    from frictionlab.ocp.collocation import bisect, make_mesh, transcribe
    from frictionlab.ocp.starts import rms_of, solve_limits

    opts = BoundOptions(N=40, u_max=1.0, sequence=1, refine_speed=1e-4)
    res = bound(paper.plant, paper.reference, t_end=0.2, opts=opts, starts=("inverse_dynamics",),
                tol=paper.tolerances)
    coarse = make_mesh(BoundOptions(N=20, u_max=1.0, refine_speed=1e-4), 0.2, paper.reference, paper.plant)
    assert not np.allclose(np.diff(coarse.grid()), 0.01)
    assert np.allclose(res.t, bisect(coarse).grid())
    opts1, tr1, w0 = _small_ocp(paper, refine_speed=1e-4)
    first = solve_limits(tr1, w0, opts1, opts1.eps_v, "N/2")
    tr2 = transcribe(paper.plant, paper.reference, opts, 0.2, mesh=bisect(tr1.mesh))
    cold = solve_limits(tr2, guess.refine(tr2, tr1, first["w"]), opts, opts.eps_v, "N cold")
    assert rms_of(first) == pytest.approx(res.sequence[0]["rms_rad"], rel=1e-6)  # the bound's N/2 optimum
    assert cold["success"] and res.sequence[1]["iterations"] < cold["iterations"]
