"""The sensitivity preset: Saltelli designs through the engine's plan, derived (scale) axes, the
Sobol analysis against analytic indices, and the refusal of an incomplete matrix."""

import json
import math
import re

import numpy as np
import pandas as pd
import pytest
from sweep_support import short_scenario

from frictionlab.cli import main
from frictionlab.errors import ConfigError
from frictionlab.studies.sweep import load, parse, plan, preset_text, summarise, sweep
from frictionlab.studies.sweep.planning import unit_samples
from frictionlab.studies.sweep.sobol import SobolError, analyse, analyse_matrix


def _ishigami(x, a=7.0, b=0.1):
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


def test_ishigami_indices_match_the_analytic_values():
    # Ishigami (a = 7, b = 0.1) on [-pi, pi]^3: closed-form variance decomposition
    # (Ishigami & Homma 1990; Saltelli et al. 2010 Table): V = a^2/8 + b pi^4/5 + b^2 pi^8/18 + 1/2.
    a, b = 7.0, 0.1
    V = a**2 / 8 + b * math.pi**4 / 5 + b**2 * math.pi**8 / 18 + 0.5
    V1 = 0.5 * (1 + b * math.pi**4 / 5) ** 2
    V2 = a**2 / 8
    V13 = b**2 * math.pi**8 * (1 / 18 - 1 / 50)
    S1 = [V1 / V, V2 / V, 0.0]
    ST = [(V1 + V13) / V, V2 / V, V13 / V]
    u = unit_samples("saltelli", 4096, 3, seed=1)   # the engine's design, the matrix SALib analyses
    assert u.shape == (4096 * 5, 3)
    rows = analyse_matrix(["x1", "x2", "x3"], _ishigami(-math.pi + 2 * math.pi * u), num_resamples=200, seed=2)
    for j, r in enumerate(rows):
        # Saltelli/Jansen estimators at N = 4096 have a standard error ~0.01-0.02 on these
        # indices; 0.04 is ~3 of them, and the 95 % interval must cover the true value at 3x its width.
        assert r["S1"] == pytest.approx(S1[j], abs=0.04), r
        assert r["ST"] == pytest.approx(ST[j], abs=0.04), r
        assert abs(r["S1"] - S1[j]) < 3 * r["S1_conf"] + 0.01
        assert abs(r["ST"] - ST[j]) < 3 * r["ST_conf"] + 0.01


def _linear_spec(tmp_path, draws=256):
    short_scenario(tmp_path)
    text = f"""name = "lin"
scenario = "short.toml"
cases = ["pd_true"]
[design]
kind = "saltelli"
draws = {draws}
seed = 5
[[axes]]
path = "plant.m"
absolute = [1.0, 2.0]
[[axes]]
path = "scale.kp"
absolute = [1.0, 2.0]
scales = {{ "controllers.pd.kp" = 1, "controllers.npd.kp" = 2 }}
[[axes]]
path = "controllers.pd.kd"
absolute = [1.0, 2.0]
[summary]
kind = "sensitivity"
num_resamples = 100
"""
    return parse(text, base_dir=tmp_path)


def _table(spec, metric):
    rows = plan(spec)
    for r in rows:
        r.update(status="ok", error="", rms_rad=metric(r))
    return pd.DataFrame(rows)


def test_saltelli_plan_scale_axis_and_additive_indices(tmp_path):
    spec = _linear_spec(tmp_path)
    rows = plan(spec)
    assert len(rows) == 256 * (3 + 2) and [r["sample_id"] for r in rows] == list(range(len(rows)))
    # the derived axis writes nominal * k^power into its fields; its column holds k
    over = json.loads(rows[7]["overrides"])
    k = rows[7]["scale.kp"]
    assert "scale.kp" not in over and over["controllers.pd.kp"] == pytest.approx(2.0 * k)
    assert over["controllers.npd.kp"] == pytest.approx(2.0 * k**2)
    # Y = 4 m + 2 k + 0 kd with uniform inputs of equal variance: S1 = ST = 16/20, 4/20, 0
    d = spec.to_dict()
    ind = analyse(_table(spec, lambda r: 4 * r["plant.m"] + 2 * r["scale.kp"]), d, "pd_true", num_resamples=100)
    for r, want in zip(ind, (0.8, 0.2, 0.0)):
        assert r["S1"] == pytest.approx(want, abs=0.03) and r["ST"] == pytest.approx(want, abs=0.03), r


def test_failed_or_missing_runs_stop_the_analysis(tmp_path):
    spec = _linear_spec(tmp_path, draws=4)
    d = spec.to_dict()
    table = _table(spec, lambda r: r["plant.m"])
    bad = table.copy()
    bad.loc[bad["sample_id"].isin([3, 11]), ["status", "error", "rms_rad"]] = ["failed", "CVODES flag -4 at t = 1", np.nan]
    with pytest.raises(SobolError, match=r"sample ids \[3, 11\].*CVODES flag -4.*No indices"):
        analyse(bad, d, "pd_true")
    with pytest.raises(SobolError, match=r"missing run\(s\), sample ids \[0-1, 5\]"):
        analyse(table[~table["sample_id"].isin([0, 1, 5])], d, "pd_true")
    lhs = dict(d, design="lhs")
    with pytest.raises(SobolError, match="saltelli"):
        analyse(table, lhs, "pd_true")


@pytest.mark.parametrize("axis, field", [
    ('path = "scale.bw"\nabsolute = [0.5, 2.0]\n', "scales"),
    ('path = "scale.bw"\nabsolute = [0.5, 2.0]\nscales = { "observers.nosuch.l1" = 1 }\n', "observers.nosuch"),
    ('path = "scale.bw"\nabsolute = [-1.0, 2.0]\nscales = { "observers.linear.l1" = 1 }\n', "k must be a number > 0"),
    ('path = "scale.bw"\nabsolute = [0.5, 2.0]\nscales = { "observers.linear.l1" = "two" }\n', "power"),
    ('path = "friction.Fc"\nabsolute = [0.1, 0.2]\nscales = { "observers.linear.l1" = 1 }\n', "scale.<name>"),
])
def test_bad_scale_axes_name_the_field(tmp_path, axis, field):
    short_scenario(tmp_path)
    text = f'scenario = "short.toml"\ncases = ["pd_true"]\n[design]\nkind = "saltelli"\ndraws = 4\n[[axes]]\n{axis}'
    with pytest.raises(ConfigError, match=re.escape(field)):
        parse(text, base_dir=tmp_path)


def test_saltelli_draws_must_be_a_power_of_two(tmp_path):
    with pytest.raises(ConfigError, match="power of 2"):
        load("sensitivity", draws=6)


@pytest.mark.slow
def test_sensitivity_preset_end_to_end_and_refusal(tmp_path):
    """The preset on a 1-2 s horizon, N = 2: the engine runs the Saltelli matrix, the summary writes
    the indices table and the figure; a failed run makes the summary refuse."""
    short_scenario(tmp_path)
    text = preset_text("sensitivity").replace('scenario = "paper"', 'scenario = "short.toml"')
    text = text.replace("values = [10.0, 20.0, 30.0, 40.0]", "values = [1.0, 1.5]")
    (tmp_path / "s.toml").write_text(text)
    out = tmp_path / "out"
    assert main(["sweep", str(tmp_path / "s.toml"), "--out", str(out), "--draws", "2", "--json"]) == 0
    both = pd.read_csv(out / "sobol.csv")
    assert len(both) == 2 * 3 * 5 and both[["S1", "ST"]].notna().all().all()
    sobol = both[both["metric"] == "rms_rad"]
    # eps does not enter pd_lin_rej (linear observer, PD): its indices are exactly 0
    lin = sobol[(sobol["case"] == "pd_lin_rej") & (sobol["input"] == "scale.eps")].iloc[0]
    assert lin["S1"] == 0 and lin["ST"] == 0
    assert (out / "sobol.png").stat().st_size > 0 and "## Sobol indices" in (out / "summary.md").read_text()
    # a failed run: rewrite one stored row as failed, the summary stops with its sample id
    part = sorted((out / "runs").glob("*.parquet"))[0]
    df = pd.read_parquet(part)
    df.loc[df.index[0], "status"] = "failed"
    df.to_parquet(part)
    with pytest.raises(SobolError, match=rf"sample ids \[{int(df['sample_id'].iloc[0])}\]"):
        summarise(out)


def test_findings_call_first_order_sums_above_one_unconverged():
    """S1 of independent inputs sums to at most 1; an estimate above 1 is sampling error and is
    said so, not called additive."""
    from frictionlab.studies.sweep.summaries.sensitivity import findings

    def rows(s1s):
        return [{"case": "c", "input": f"x{i}", "S1": s, "ST": s, "ST_conf": 0.01} for i, s in enumerate(s1s)]

    assert "nearly additive" in findings(rows([0.6, 0.35]))[0]
    assert "interactions carry the rest" in findings(rows([0.3, 0.2]))[0]
    over = findings(rows([1.5, 0.52]))[0]
    assert "not converged" in over and "additive" not in over


def test_summary_of_an_additive_metric_reports_its_indices(tmp_path):
    """The sensitivity summary of Y = 4 m + 2 k (kd unused, inputs uniform on [1, 2]): sobol.csv
    holds S1 = ST = 0.8, 0.2, 0 per input (±0.03 at N = 256, as above) for Y and for log Y, the
    two figures are written, and summary.md states the design size and the ranking (the slow
    end-to-end test is the only other caller of this summary)."""
    from frictionlab.studies.sweep.summaries import options
    from frictionlab.studies.sweep.summaries.sensitivity import summarise as summarise_sobol

    spec = _linear_spec(tmp_path)
    d = spec.to_dict()
    table = _table(spec, lambda r: 4 * r["plant.m"] + 2 * r["scale.kp"])
    out = tmp_path / "out"
    out.mkdir()
    path = summarise_sobol(table, d, out, options(d["summary"]))
    csv = pd.read_csv(out / "sobol.csv")
    assert list(csv["metric"].unique()) == ["rms_rad", "log rms_rad"] and len(csv) == 2 * 3
    for metric, sub in csv.groupby("metric"):
        got = dict(zip(sub["input"], zip(sub["S1"], sub["ST"])))
        assert got["controllers.pd.kd"] == pytest.approx((0.0, 0.0), abs=0.03), metric
        if metric == "rms_rad":               # log Y is not additive: only its ranking is pinned
            assert got["plant.m"] == pytest.approx((0.8, 0.8), abs=0.03)
            assert got["scale.kp"] == pytest.approx((0.2, 0.2), abs=0.03)
        assert got["plant.m"][1] > got["scale.kp"][1] > got["controllers.pd.kd"][1] + 0.1, metric
        assert (sub.loc[sub["input"] != "controllers.pd.kd", ["S1_conf", "ST_conf"]] > 0).all().all()
    for fig in ("sobol.png", "sobol_log.png"):
        assert (out / fig).stat().st_size > 0
    text = path.read_text()
    assert "N = 256 base points, 3 inputs, N·(D + 2) = 1280 samples per case" in text
    assert "100 bootstrap resamples, 95 % confidence intervals" in text
    assert "- `scale.kp`: [1, 2] uniform; writes `controllers.pd.kp` = 2·k^1, `controllers.npd.kp` = 2·k^2" in text
    assert re.search(r"- `pd_true`: driven by `plant.m` \(ST 0\.8\d.*\(nearly additive\)", text)
    assert "negligible (ST + CI < 0.05): `controllers.pd.kd`" in text


def test_scale_axis_on_a_grid_takes_levels(tmp_path):
    """A derived axis is a range like any other: on a grid design it needs levels and takes them."""
    short_scenario(tmp_path)
    text = ('scenario = "short.toml"\ncases = ["pd_true"]\n[design]\nkind = "grid"\n[[axes]]\npath = "scale.kp"\n'
            'absolute = [1.0, 2.0]\nlevels = 3\nscales = { "controllers.pd.kp" = 1 }\n')
    rows = plan(parse(text, base_dir=tmp_path))
    assert [r["scale.kp"] for r in rows] == pytest.approx([1.0, 1.5, 2.0])
    with pytest.raises(ConfigError, match=r"levels: a grid design needs levels"):
        parse(text.replace("levels = 3\n", ""), base_dir=tmp_path)


def test_summary_confidence_level_reaches_the_intervals(tmp_path):
    """[summary] conf_level is SALib's: a 50 % interval of the same bootstrap is narrower than
    the 95 % one (by ~0.67/1.96 for a normal spread)."""
    from frictionlab.studies.sweep.summaries import options
    from frictionlab.studies.sweep.summaries.sensitivity import indices

    spec = _linear_spec(tmp_path)
    d = spec.to_dict()
    table = _table(spec, lambda r: 4 * r["plant.m"] + 2 * r["scale.kp"])
    wide = indices(table, d, options(d["summary"]))
    narrow = indices(table, d, {**options(d["summary"]), "conf_level": 0.5})
    for w, n in zip(wide, narrow):
        if w["input"] != "controllers.pd.kd":
            assert 0.2 < n["ST_conf"] / w["ST_conf"] < 0.5, (w, n)


def test_summary_figures_label_the_configured_confidence_level(tmp_path, monkeypatch):
    """[summary] conf_level reaches the figures' axis label, not only SALib (90 %, not 95 %)."""
    from frictionlab.studies.sweep.summaries import options
    from frictionlab.studies.sweep.summaries import sensitivity

    labels = []

    def plot(rows, **kw):
        fig, axes = plot_indices(rows, **kw)
        labels.append(axes[0][0].get_ylabel())
        return fig, axes

    plot_indices = sensitivity.plot_indices
    monkeypatch.setattr(sensitivity, "plot_indices", plot)
    spec = _linear_spec(tmp_path)
    d = spec.to_dict()
    table = _table(spec, lambda r: 4 * r["plant.m"] + 2 * r["scale.kp"])
    out = tmp_path / "out"
    out.mkdir()
    text = sensitivity.summarise(table, d, out, {**options(d["summary"]), "conf_level": 0.9}).read_text()
    assert labels == ["Sobol index (90 % CI)"] * 2 and "90 % confidence intervals" in text


def test_a_matrix_of_the_wrong_size_names_the_rows_a_saltelli_matrix_has():
    """Y whose length is not a multiple of D + 2 (or empty): the error says what it must be and
    what it got, not a bare SobolError."""
    with pytest.raises(SobolError, match=r"^a Saltelli matrix for 2 inputs has N·4 rows; got 7$"):
        analyse_matrix(["a", "b"], np.ones(7))
    with pytest.raises(SobolError, match=r"^a Saltelli matrix for 3 inputs has N·5 rows; got 0$"):
        analyse_matrix(["a", "b", "c"], [])
