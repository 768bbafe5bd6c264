"""The sweep package as a whole, pinned to exact results: every validation path of the spec with
the numbers its message names, the design against scipy and SALib called directly, the plan's
rows and ids recomputed by hand, the store's checks, the executors' plumbing, and the summaries'
tables, sentences and figures against numpy, pandas, scipy and SALib on the same rows."""

import dataclasses
import hashlib
import json
import math
import os
import re
import warnings

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import Stopped, skip_in_mutmut_worker, stop_at
from sweep_support import short_scenario

from frictionlab.errors import ConfigError, DataWarning
from frictionlab.studies.sweep import engine, executors, load, parse, plan, read, summarise, sweep
from frictionlab.studies.sweep import planning, sobol, spec as spec_mod, store as store_mod
from frictionlab.studies.sweep.execute import METRICS, run_row, scenario_data, simulate_row
from frictionlab.studies.sweep.spec import Axis
from frictionlab.studies.sweep.summaries import generic, robustness, sensitivity

FC_AXIS = '[[axes]]\npath = "friction.Fc"\nrelative = [-0.5, 0.5]\n'
LHS4 = 'kind = "lhs"\ndraws = 4'


def _text(top: str = "", design: str = LHS4, axes: str = FC_AXIS, tail: str = "") -> str:
    """A sweep spec on short.toml: top-level keys, the [design] table, the axes, further tables."""
    return f'scenario = "short.toml"\ncases = ["pd_true"]\n{top}\n[design]\n{design}\n{axes}\n{tail}'


def _parse(tmp_path, **kw):
    short_scenario(tmp_path)
    return parse(_text(**kw), base_dir=tmp_path)


def _refused(tmp_path, message: str, **kw):
    """parse refuses the spec with a ConfigError containing ``message`` verbatim."""
    with pytest.raises(ConfigError, match=re.escape(message)):
        _parse(tmp_path, **kw)


# ---------------------------------------------------------------- spec: every refusal, verbatim


@pytest.mark.parametrize("kw, message", [
    ({"top": 'pin_nominal = 1'}, "pin_nominal = 1 is invalid: must be true or false"),
    ({"top": 'on_invariant = "drop"'}, "on_invariant = 'drop' is invalid: must be one of ['clip', 'fail']"),
    ({"top": 'trajectories = [-1]'}, "trajectories = [-1] is invalid: must be a list of sample ids (integers >= 0)"),
    ({"top": 'trajectories = [true]'}, "trajectories = [True] is invalid"),
    ({"top": 'trajectories = 2'}, "trajectories = 2 is invalid"),
    ({"top": 'summary = 3'}, "summary = 3 is invalid: must be a table with kind = \"<summariser>\""),
    ({"top": 'summary = {kind = 3}'}, "summary = {'kind': 3} is invalid"),
    ({"top": 'summary = "nope"'}, "summary.kind = 'nope' is invalid: must be one of ['robustness', 'sensitivity', 'table']"),
    ({"top": 'summary = {kind = "table", bins = 3}'},
     "summary: unknown key(s) ['bins'] for kind = 'table'; allowed: ['metric']"),
    ({"top": 'summary = {kind = "robustness", baseline = "pd_nl"}'},
     "summary.oracle = 'mb_true' is invalid: must be one of the spec's cases ['pd_true', 'pd_lin'"),
    ({"top": 'name = ""'}, "name = '' is invalid: must be a non-empty string"),
    ({"top": 'name = 3'}, "name = 3 is invalid: must be a non-empty string"),
    ({"top": 'model_based = 3'}, "model_based = 3 is invalid: must be a table of [model_based.<name>] tables"),
    ({"top": 'define = 3'}, "define = 3 is invalid: must be a table of [define.<name>] tables"),
    ({"design": 'kind = "lhs"\ndraw = 4'}, "design: unknown key(s) ['draw']; allowed: ['kind', 'draws', 'seed']"),
    ({"design": 'kind = "grid"\ndraws = 4', "axes": '[[axes]]\npath = "friction.Fc"\nvalues = [0.2]\n'},
     "design.draws = 4: a grid design takes its size from the axes' levels/values, not draws"),
    ({"design": 'kind = "lhs"'}, "design.draws: design.kind = 'lhs' needs draws = N (an integer >= 1)"),
    ({"design": 'kind = "sobol"\ndraws = 100'}, "design.draws = 100 is invalid for kind = \"sobol\": must be a power "
                                                "of 2 (Sobol points are balanced only then), e.g. 128"),
    ({"design": 'kind = "saltelli"\ndraws = 3'}, "must be a power of 2 (Sobol points are balanced only then), e.g. 4"),
    ({"design": 'kind = "lhs"\ndraws = 4\nseed = -1'}, "design.seed = -1 is invalid: must be an integer >= 0"),
    ({"design": 'kind = "lhs"\ndraws = true'}, "design.draws = True is invalid: must be an integer >= 1"),
    ({"axes": ""}, "axes: a sweep needs at least one [[axes]] entry"),
    ({"axes": FC_AXIS + FC_AXIS}, "axes: each path may appear once; got ['friction.Fc', 'friction.Fc']"),
])
def test_spec_top_level_refusals_name_the_key_and_the_value(tmp_path, kw, message):
    _refused(tmp_path, message, **kw)


ROOTS2 = "['plant', 'friction', 'reference', 'horizon', 'tolerances', 'actuator', 'sampling']"


@pytest.mark.parametrize("axis, message", [
    ('path = "plant"\nvalues = [1.0]', f"axes[0].path = 'plant' is invalid: must be a scenario field by dotted "
                                       f"path, <table>.<field> for {ROOTS2} or observers.<name>.<field>"),
    ('path = 5\nvalues = [1.0]', "axes[0].path = 5 is invalid: must be a scenario field by dotted path"),
    ('path = "observers.linear"\nvalues = [1.0]', "axes[0].path = 'observers.linear' is invalid"),
    ('path = "friction.Fc.x"\nvalues = [1.0]', "axes[0].path = 'friction.Fc.x' is invalid"),
    ('path = "controllers.nosuch.kp"\nvalues = [1.0]',
     "axes[0].path = 'controllers.nosuch.kp' is invalid: the base scenario has no controllers.nosuch; it has ['npd', 'pd']"),
    ('path = "sampling.Ts"\nvalues = [1e-3]', "axes[0].path = 'sampling.Ts' is invalid: the base scenario has no [sampling] table"),
    ('path = "plant.friction"\nvalues = [1.0]', "axes[0].path = 'plant.friction' is invalid: [plant] has no field 'friction'; fields: ['m']"),
    ('path = "controllers.pd.rejection"\nvalues = [1.0]', "[controllers.pd] has no field 'rejection'"),
    ('path = "friction.Fc"\nrelative = [0.1]', "axes[0] (friction.Fc).relative = [0.1] is invalid: must be [low, high], two finite numbers"),
    ('path = "friction.Fc"\nrelative = [true, 0.5]', "axes[0] (friction.Fc).relative = [True, 0.5] is invalid"),
    ('path = "friction.Fc"\nabsolute = [nan, 0.5]', "axes[0] (friction.Fc).absolute = [nan, 0.5] is invalid"),
    ('path = "friction.Fc"\nabsolute = [0.3, 0.2]', "axes[0] (friction.Fc).absolute = [0.3, 0.2] is invalid: empty range, low must be < high"),
    ('path = "friction.Fc"\nvalues = [0.2]\nrelative = [-0.1, 0.1]',
     "axes[0] (friction.Fc): give exactly one of values, relative, absolute (got ['values', 'relative'])"),
    ('path = "friction.Fc"', "axes[0] (friction.Fc): give exactly one of values, relative, absolute (got none)"),
    ('path = "friction.Fc"\nvalues = 0.2', "axes[0] (friction.Fc).values = 0.2 is invalid: must be a non-empty list"),
    ('path = "friction.Fc"\nvalues = [0.2]\ndistribution = "uniform"',
     "axes[0] (friction.Fc).distribution: applies to a range (relative or absolute), not to values"),
    ('path = "friction.Fc"\nvalues = [0.2]\nlevels = 2', "axes[0] (friction.Fc).levels: applies to a range"),
    ('path = "controllers.pd.feedforward"\nrelative = [-0.1, 0.1]',
     "axes[0] (controllers.pd.feedforward).relative: the nominal value False is not a finite number; give absolute"),
    ('path = "friction.Fc"\nrelative = [-1.0, 0.5]',
     "axes[0] (friction.Fc).relative = [-1.0, 0.5] is invalid: low must be > -1 (a factor 1 + r > 0)"),
    ('path = "friction.sigma2"\nrelative = [-0.5, 0.5]', "axes[0] (friction.sigma2).relative: empty range, the nominal value is 0.0"),
    ('path = "friction.Fc"\nabsolute = [0.0, 0.5]\ndistribution = "loguniform"',
     "axes[0] (friction.Fc).distribution = 'loguniform' needs low > 0 (got 0.0)"),
    ('path = "friction.Fc"\nabsolute = [0.1, 0.5]\nlevels = 3',
     "axes[0] (friction.Fc).levels: applies to design.kind = \"grid\" only (this design is 'lhs')"),
    ('path = "friction.Fc"\nabsolute = [0.1, 0.5]\nscales = {"plant.m" = 1}',
     "axes[0].scales: applies to a derived axis path = \"scale.<name>\" only (got 'friction.Fc')"),
    ('path = "friction.Fc"\nabsolute = [0.1, 0.5]\nspread = 1', "axes[0]: unknown key(s) ['spread']"),
    ('path = "scale."\nabsolute = [0.5, 2.0]\nscales = {"plant.m" = 1}',
     "axes[0].path = 'scale.' is invalid: a derived axis is named scale.<name>"),
    ('path = "scale.a.b"\nabsolute = [0.5, 2.0]\nscales = {"plant.m" = 1}', "axes[0].path = 'scale.a.b' is invalid"),
    ('path = "scale.k"\nabsolute = [0.5, 2.0]', "axes[0] (scale.k).scales = None is invalid: must be a table"),
    ('path = "scale.k"\nabsolute = [0.5, 2.0]\nscales = {}', "axes[0] (scale.k).scales = {} is invalid"),
    ('path = "scale.k"\nabsolute = [0.5, 2.0]\nscales = {"plant.x" = 1}', "axes[0] (scale.k).scales key = 'plant.x' is invalid"),
    ('path = "scale.k"\nabsolute = [0.5, 2.0]\nscales = {"plant.m" = true}',
     "axes[0] (scale.k).scales['plant.m'] = True is invalid: must be a finite number (the power of k)"),
    ('path = "scale.k"\nabsolute = [0.5, 2.0]\nscales = {"plant.m" = inf}', "axes[0] (scale.k).scales['plant.m'] = inf is invalid"),
    ('path = "scale.k"\nabsolute = [0.5, 2.0]\nscales = {"controllers.pd.feedforward" = 1}',
     "axes[0] (scale.k).scales['controllers.pd.feedforward']: the nominal value False is not a number"),
    ('path = "scale.k"\nrelative = [-1.0, 0.5]\nscales = {"plant.m" = 1}',
     "axes[0] (scale.k).relative = [-1.0, 0.5] is invalid: low must be > -1 (a factor 1 + r > 0)"),
    ('path = "scale.k"\nabsolute = [-1.0, 2.0]\nscales = {"plant.m" = 1}',
     "axes[0] (scale.k): the factor k must be a number > 0 (got [-1.0])"),
    ('path = "scale.k"\nvalues = [0.5, 0]\nscales = {"plant.m" = 1}', "axes[0] (scale.k): the factor k must be a number > 0 (got [0.5, 0])"),
    ('path = "scale.k"\nvalues = [0.5, true]\nscales = {"plant.m" = 1}', "the factor k must be a number > 0 (got [0.5, True])"),
])
def test_axis_refusals_name_the_axis_the_key_and_the_value(tmp_path, axis, message):
    _refused(tmp_path, message, axes=f"[[axes]]\n{axis}\n")


@pytest.mark.parametrize("table, message", [
    ('[model_based.mb]\nparameters = "guess"', "model_based.mb.parameters = 'guess' is invalid: must be one of ['nominal', 'true']"),
    ('[model_based.mb]\ncontroller = "nosuch"', "model_based.mb.controller = 'nosuch' is invalid: must be one of ['npd', 'pd']"),
    ('[model_based.mb]\nk = -1.0', "model_based.mb.k = -1.0 is invalid: must be a number >= 0 [1/s]"),
    ('[model_based.mb]\nk = true', "model_based.mb.k = True is invalid"),
    ('[model_based.mb]\nfeedforward = 1', "model_based.mb.feedforward = 1 is invalid: must be true or false"),
    ('[model_based.pd_true]\nk = 1.0', "model_based.pd_true: the name is already a case of the base scenario"),
    ('[model_based.mb]\nk = 1.0\n[define.mb]\ncontroller = "pd"',
     "define.mb: the name is already a case of the base scenario or of [model_based]"),
    ('[define.pd_lin]\ncontroller = "pd"', "define.pd_lin: the name is already a case of the base scenario"),
    ('[define.d]\ncontroller = "pd"\nknows = "all"', "define.d.knows = 'all' is invalid: must be one of ['nominal', 'true']"),
])
def test_model_based_and_define_refusals_name_the_table(tmp_path, table, message):
    _refused(tmp_path, message, tail=table)


def test_grid_levels_must_be_at_least_two(tmp_path):
    axis = '[[axes]]\npath = "friction.Fc"\nabsolute = [0.1, 0.5]\nlevels = {}\n'
    _refused(tmp_path, "axes[0] (friction.Fc).levels = 1 is invalid: must be an integer >= 2", design='kind = "grid"',
             axes=axis.format(1))
    _refused(tmp_path, "axes[0] (friction.Fc).levels: a grid design needs levels = N (>= 2) for a range, or values",
             design='kind = "grid"', axes='[[axes]]\npath = "friction.Fc"\nabsolute = [0.1, 0.5]\n')
    assert _parse(tmp_path, design='kind = "grid"', axes=axis.format(2)).axes[0].levels == 2


def test_spec_defaults_all_cases_a_kindless_summary_and_a_scale_axis_from_relative(tmp_path):
    short_scenario(tmp_path)
    text = _text(top='summary = {metric = "max_abs_error_rad"}',
                 axes='[[axes]]\npath = "scale.k"\nrelative = [-0.5, 1.0]\nscales = {"plant.m" = 1}\n')
    spec = parse(text.replace('cases = ["pd_true"]\n', ""), base_dir=tmp_path)
    assert spec.cases == spec.available and len(spec.cases) == 7
    assert spec.summary == {"kind": "table", "metric": "max_abs_error_rad"}
    (k,) = spec.axes
    assert (k.lo, k.hi, k.nominal, k.scales) == (0.5, 2.0, 1.0, (("plant.m", 1.0, 0.0025),))
    from frictionlab.studies.sweep.summaries import options

    assert options({"kind": "robustness", "baseline": "x"}) == {**robustness.OPTIONS, "baseline": "x"}
    assert options({"kind": "sensitivity"}) == {"metric": "rms_rad", "num_resamples": 1000, "conf_level": 0.95}


def test_plan_clips_at_the_base_scenarios_own_fs(tmp_path):
    """The clip reads Fs from the base scenario's [friction] table (0.3 here, LuGre's default is 0.39)."""
    path = short_scenario(tmp_path)
    path.write_text(path.read_text().replace("Fs = 0.39", "Fs = 0.3"))
    spec = parse(_text(design='kind = "grid"', axes='[[axes]]\npath = "friction.Fc"\nvalues = [0.35]\n'),
                 base_dir=tmp_path)
    (row,) = plan(spec)
    assert row["friction.Fc"] == 0.3 and row["adjusted"] == "friction.Fc 0.35 -> 0.3 (Fc <= Fs)"


def test_model_based_k_zero_and_the_boundaries_just_inside_are_accepted(tmp_path):
    """k = 0 (>= 0), relative low -0.999 (> -1), trajectories [0], draws 1 (a power of 2): accepted."""
    spec = _parse(tmp_path, top='trajectories = [0, 2]', design='kind = "sobol"\ndraws = 1',
                  axes='[[axes]]\npath = "friction.Fc"\nrelative = [-0.999, 0.5]\n', tail='[model_based.mb]\nk = 0.0')
    assert spec.model_based[0].k == 0.0 and spec.trajectories == (0, 2) and spec.draws == 1
    assert spec.axes[0].lo == pytest.approx(0.22 * 0.001, rel=1e-12) and spec.axes[0].hi == pytest.approx(0.33, rel=1e-12)


def test_spec_source_errors_name_the_file_or_the_preset(tmp_path):
    with pytest.raises(ConfigError, match=re.escape(f"sweep spec = {str(tmp_path / 'x.toml')!r}: no such file")):
        load(tmp_path / "x.toml")
    with pytest.raises(ConfigError, match=re.escape(f"sweep spec = {str(tmp_path)!r}: no such file")):
        load(tmp_path)  # exists, but a directory
    with pytest.raises(ConfigError, match=r"sweep spec TOML is malformed: "):
        parse("[design\n")
    for ref, message in ((3, "scenario = 3 is invalid: must be a preset name or the path of a scenario .toml"),
                         ("", "scenario = '' is invalid")):
        with pytest.raises(ConfigError, match=re.escape(message)):
            parse(f"scenario = {json.dumps(ref)}\n" + _text().split("\n", 1)[1])
    with pytest.raises(ConfigError, match=r"^scenario: .*nosuch"):
        parse(_text().replace('"short.toml"', '"nosuch"'))
    (tmp_path / "bad.toml").write_text("[plant]\nm = -1.0\n")
    with pytest.raises(ConfigError, match=r"^scenario = 'bad.toml': .*m = -1.0"):
        parse(_text().replace("short.toml", "bad.toml"), base_dir=tmp_path)
    short_scenario(tmp_path)
    with pytest.raises(ConfigError, match=re.escape("design = 3 is invalid: must be a table (kind, draws, seed)")):
        parse('scenario = "short.toml"\ndesign = 3\n' + FC_AXIS, base_dir=tmp_path)
    (tmp_path / "spec").write_text(_text())  # an existing file without the .toml suffix is a spec too
    assert load(tmp_path / "spec", draws=2, seed=9).draws == 2


def test_cases_as_a_comma_list_deduplicated_and_bad_cases(tmp_path):
    short_scenario(tmp_path)
    assert parse(_text(), base_dir=tmp_path, cases="pd_lin,,pd_true,pd_lin").cases == ("pd_lin", "pd_true")
    for bad in ([], [1], 3):
        with pytest.raises(ConfigError, match=re.escape(f"cases = {bad!r} is invalid: must be a non-empty list of case "
                                                        f"names from ['pd_true', 'pd_lin'")):
            parse(_text(), base_dir=tmp_path, cases=bad)


def test_summary_given_as_a_name_is_that_kind_with_its_defaults(tmp_path):
    spec = _parse(tmp_path, top='summary = "sensitivity"')
    assert spec.summary == {"kind": "sensitivity"} and spec.to_dict()["summary"] == {"kind": "sensitivity"}
    assert _parse(tmp_path).summary == {"kind": "table"}


def test_plan_size_limit_is_exactly_max_runs(tmp_path):
    """8 cases (7 of the paper scenario + one model_based): 125000 draws are 10^6 runs, the limit
    itself (accepted); 125001 draws exceed it by 8 runs; grid and saltelli count their samples."""
    mb = "[model_based.mb]\nk = 1.0"
    assert spec_mod.MAX_RUNS == 1_000_000
    assert len(_parse(tmp_path, design='kind = "lhs"\ndraws = 125000', tail=mb).available) == 8
    _refused(tmp_path, "design.draws = 125001: 125001 samples x 8 cases = 1000008 runs exceeds the limit of 1000000 runs",
             design='kind = "lhs"\ndraws = 125001', tail=mb)
    _refused(tmp_path, "design.draws = 65536 (x 3 for saltelli): 196608 samples x 7 cases = 1376256 runs exceeds",
             design='kind = "saltelli"\ndraws = 65536')
    grid = ('[[axes]]\npath = "friction.Fc"\nabsolute = [0.1, 0.2]\nlevels = 400\n'
            '[[axes]]\npath = "plant.m"\nvalues = [1, 2, 3]\n')
    assert spec_mod._check_size("grid", None, _parse(tmp_path, design='kind = "grid"', axes=grid).axes, ["a"]) is None
    with pytest.raises(ConfigError, match=re.escape("axes (levels/values per axis [400, 3]): 1200 samples x 834 cases "
                                                    "= 1000800 runs exceeds")):
        spec_mod._check_size("grid", None, _parse(tmp_path, design='kind = "grid"', axes=grid).axes, ["c"] * 834)
    assert spec_mod._check_size("grid", None, _parse(tmp_path, design='kind = "grid"', axes=grid).axes, ["c"] * 833) is None


def test_spec_hash_is_the_sha256_of_its_content_and_to_dict_carries_the_rest(tmp_path):
    spec = _parse(tmp_path, top='name = "n"\ndescription = "d"\ntrajectories = [1]',
                  axes=FC_AXIS + '[[axes]]\npath = "scale.k"\nvalues = [1.0, 2.0]\nscales = {"controllers.pd.kp" = 2}\n')
    content = spec.content()
    assert spec.hash == hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()
    assert set(content) == {"scenario_text", "design", "draws", "seed", "axes", "model_based", "pin_nominal", "on_invariant"}
    fc, k = content["axes"]
    assert "scales" not in fc and fc["lo"] == pytest.approx(0.11) and fc["values"] is None
    assert k["scales"] == [["controllers.pd.kp", 2.0, 2.0]] and k["values"] == [1.0, 2.0]
    d = spec.to_dict()
    assert (d["name"], d["description"], d["cases"], d["trajectories"], d["hash"]) == ("n", "d", ["pd_true"], [1], spec.hash)
    assert d["available"] == ["pd_true", "pd_lin", "pd_lin_rej", "pd_nl", "pd_nl_rej", "npd_nl_rej", "npd_lin_rej"]
    defined = _parse(tmp_path, tail='[define.d]\ncontroller = "pd"')
    assert defined.content()["define"] == [["d", {"controller": "pd", "knows": "nominal"}]]
    assert _parse(tmp_path, top="pin_nominal = false", tail='[define.d]\ncontroller = "pd"').defined[0][1]["knows"] == "true"
    # the case selection, the kept trajectories and the summary do not change the hash
    assert spec.hash == dataclasses.replace(spec, cases=("pd_lin",), trajectories=(), summary={"kind": "x"}).hash
    assert spec.hash != dataclasses.replace(spec, seed=spec.seed + 1).hash


# ---------------------------------------------------------------- planning: the design and the rows


@pytest.mark.parametrize("kind", ["random", "lhs", "sobol", "saltelli"])
def test_unit_samples_are_scipys_and_salibs_designs_for_the_same_seed(kind):
    from scipy.stats import qmc

    n, d, seed = 8, 3, 17
    got = planning.unit_samples(kind, n, d, seed)
    if kind == "saltelli":
        from SALib.sample import sobol as saltelli

        problem = {"num_vars": d, "names": ["a", "b", "c"], "bounds": [[0.0, 1.0]] * d}
        expect = saltelli.sample(problem, n, calc_second_order=False, scramble=True, seed=seed)
        assert got.shape == (n * (d + 2), d)
    else:
        rng = np.random.default_rng(seed)
        expect = {"random": lambda: rng.random((n, d)), "lhs": lambda: qmc.LatinHypercube(d, rng=rng).random(n),
                  "sobol": lambda: qmc.Sobol(d, scramble=True, rng=rng).random(n)}[kind]()
    np.testing.assert_array_equal(got, expect)
    with pytest.raises(ValueError, match="^grid$"):
        planning.unit_samples("grid", n, d, seed)


def test_unit_values_map_onto_categories_ranges_and_integers():
    u = np.array([0.0, 0.2499, 0.25, 0.5, 0.9999, 1.0])
    cat = Axis("p", 0, values=("a", "b", "c", "d"))
    assert planning._from_unit(cat, u) == ["a", "a", "b", "c", "d", "d"]  # u = 1 clamps to the last
    lin = Axis("p", 0.0, lo=2.0, hi=6.0)
    assert planning._from_unit(lin, np.array([0.0, 0.25, 1.0])) == [2.0, 3.0, 6.0]
    log = Axis("p", 0.0, lo=1e-3, hi=1e-1, distribution="loguniform")
    assert planning._from_unit(log, np.array([0.0, 0.5, 1.0])) == pytest.approx([1e-3, 1e-2, 1e-1], rel=1e-12)
    whole = Axis("p", 1, lo=1.0, hi=10.0, integer=True)
    got = planning._from_unit(whole, np.array([0.0, 0.3, 1.0]))
    assert got == [1, 4, 10] and all(type(v) is int for v in got)
    assert planning._levels(Axis("p", 1, lo=1.0, hi=9.0, levels=3, integer=True)) == [1, 5, 9]
    assert planning._levels(Axis("p", 0.0, lo=1.0, hi=3.0, levels=3)) == [1.0, 2.0, 3.0]
    assert planning._levels(Axis("p", 0.0, lo=1.0, hi=100.0, levels=3, distribution="loguniform")) == pytest.approx(
        [1.0, 10.0, 100.0], rel=1e-12)
    assert planning._levels(cat) == ["a", "b", "c", "d"]


def test_grid_samples_vary_the_last_axis_fastest_and_random_designs_map_the_unit_matrix(tmp_path):
    grid = _parse(tmp_path, design='kind = "grid"',
                  axes='[[axes]]\npath = "friction.Fc"\nvalues = [0.1, 0.2]\n[[axes]]\npath = "plant.m"\n'
                       'absolute = [1.0, 3.0]\nlevels = 3\n')
    assert planning.samples(grid) == [{"friction.Fc": fc, "plant.m": m} for fc in (0.1, 0.2) for m in (1.0, 2.0, 3.0)]
    lhs = _parse(tmp_path, design='kind = "random"\ndraws = 5\nseed = 4',
                 axes='[[axes]]\npath = "friction.Fc"\nabsolute = [0.1, 0.3]\n[[axes]]\npath = "plant.m"\nvalues = [1, 2]\n')
    u = np.random.default_rng(4).random((5, 2))
    assert planning.samples(lhs) == [{"friction.Fc": pytest.approx(0.1 + 0.2 * a, rel=1e-12), "plant.m": [1, 2][int(b * 2)]}
                                     for a, b in u]


def test_run_seed_is_the_seed_sequence_of_the_sweep_seed_and_the_sample():
    for seed, sample in ((0, 0), (3, 7), (2**31, 1)):
        expect = int(np.random.SeedSequence(seed, spawn_key=(sample,)).generate_state(1, np.uint32)[0])
        assert planning.run_seed(seed, sample) == expect
    assert planning.run_seed(3, 7) != planning.run_seed(3, 8) != planning.run_seed(4, 7)


def test_invariant_rule_clips_only_fc_above_fs_and_reads_the_scenarios_friction(tmp_path):
    spec = _parse(tmp_path)
    assert planning._invariants(spec, {}, {"friction.Fc": 0.5, "friction.Fs": 0.4}) == (
        {"friction.Fc": 0.4, "friction.Fs": 0.4}, "friction.Fc 0.5 -> 0.4 (Fc <= Fs)")
    assert planning._invariants(spec, {}, {"friction.Fc": 0.4, "friction.Fs": 0.4}) == (
        {"friction.Fc": 0.4, "friction.Fs": 0.4}, "")  # equal is allowed
    # Fs from the scenario's [friction] table, else LuGre's default
    assert planning._invariants(spec, {"Fs": 0.3}, {"friction.Fc": 0.3123456789}) == (
        {"friction.Fc": 0.3}, "friction.Fc 0.312346 -> 0.3 (Fc <= Fs)")
    from frictionlab.model.friction import LuGre

    assert planning._invariants(spec, {}, {"friction.Fc": LuGre.Fs * 2})[1] == (
        f"friction.Fc {LuGre.Fs * 2:.6g} -> {LuGre.Fs:.6g} (Fc <= Fs)")
    assert planning._invariants(spec, {"Fc": 0.9}, {"friction.Fs": 0.5})[0] == {"friction.Fc": 0.5, "friction.Fs": 0.5}
    fail = dataclasses.replace(spec, on_invariant="fail")
    assert planning._invariants(fail, {}, {"friction.Fc": 0.5, "friction.Fs": 0.4}) == (
        {"friction.Fc": 0.5, "friction.Fs": 0.4}, "")


def test_plan_rows_are_recomputed_by_hand(tmp_path):
    """Sample-major rows: run_id the sha256 of (scenario, case definition, applied overrides,
    seed, pin), the axis values as drawn (clipped), the derived axis expanded in the overrides."""
    spec = _parse(tmp_path, design='kind = "grid"',
                  axes='[[axes]]\npath = "friction.Fc"\nvalues = [0.2, 0.5]\n[[axes]]\npath = "scale.k"\n'
                       'values = [2.0]\nscales = {"controllers.pd.kp" = 1, "controllers.pd.kd" = 2}\n',
                  tail='[model_based.mb]\nk = 3.0\n[define.d]\ncontroller = "pd"\nobserver = "linear"')
    spec = dataclasses.replace(spec, cases=("pd_true", "mb", "d"))
    rows = plan(spec)
    sha = hashlib.sha256(spec.scenario_text.encode()).hexdigest()
    case_defs = {"pd_true": {"kind": "scenario", "name": "pd_true"},
                 "mb": {"kind": "model_based", "name": "mb", "parameters": "nominal", "controller": "pd", "k": 3.0,
                        "feedforward": True},
                 "d": {"kind": "defined", "name": "d", "controller": "pd", "observer": "linear", "knows": "nominal"}}
    expect = []
    for sample_id, fc in enumerate((0.2, 0.5)):
        seed = planning.run_seed(spec.seed, sample_id)
        clipped = min(fc, 0.39)
        applied = {"friction.Fc": clipped, "controllers.pd.kp": 2.0 * 2.0, "controllers.pd.kd": 0.015 * 4.0}
        for case in ("pd_true", "mb", "d"):
            key = json.dumps({"scenario": sha, "case": case_defs[case], "overrides": applied, "seed": seed, "pin": True},
                             sort_keys=True)
            expect.append({"run_id": hashlib.sha256(key.encode()).hexdigest()[:20], "sample_id": sample_id, "case": case,
                           "seed": seed, "friction.Fc": clipped, "scale.k": 2.0,
                           "adjusted": "" if fc < 0.39 else "friction.Fc 0.5 -> 0.39 (Fc <= Fs)",
                           "overrides": json.dumps(applied, sort_keys=True)})
    assert rows == expect
    assert [r["case"] for r in plan(spec, ["d"])] == ["d", "d"]
    unpinned = dataclasses.replace(spec, pin_nominal=False)
    assert {r["run_id"] for r in plan(unpinned)}.isdisjoint(r["run_id"] for r in rows)
    assert planning.context(dataclasses.replace(spec, trajectories=(1,))) == {
        "scenario_text": spec.scenario_text, "pin_nominal": True,
        "model_based": {"mb": {"name": "mb", "parameters": "nominal", "controller": "pd", "k": 3.0, "feedforward": True}},
        "defined": {"d": {"controller": "pd", "observer": "linear", "knows": "nominal"}}, "trajectories": [1]}


# ---------------------------------------------------------------- execute: a run's scenario and its row


def test_scenario_data_writes_overrides_and_seeds_the_sampled_loop_per_run(tmp_path):
    spec = _parse(tmp_path)
    ctx = planning.context(spec)
    data = scenario_data(ctx, {"observers.linear.l1": 7.0, "newtab.x": 1}, seed=5)
    assert data["observers"]["linear"]["l1"] == 7.0 and data["newtab"] == {"x": 1} and "sampling" not in data
    # pin_nominal: the kinds' m (and a model-knowing kind's friction) fixed at the nominal plant's
    assert data["observers"]["linear"]["m"] == 0.0025 and data["controllers"]["npd"]["m"] == 0.0025
    unpinned = scenario_data({**ctx, "pin_nominal": False}, {}, seed=5)
    assert "m" not in unpinned["observers"]["linear"] and "m" not in unpinned["controllers"]["npd"]
    assert scenario_data(ctx, {"sampling.Ts": 1e-3}, seed=5)["sampling"] == {"Ts": 1e-3, "seed": 5}
    assert scenario_data(ctx, {"sampling.Ts": 1e-3, "sampling.seed": 2}, seed=5)["sampling"] == {"Ts": 1e-3, "seed": 2}
    # a model_based alias becomes an ordinary case: lugre observer with k and the nominal friction
    mb = scenario_data({**ctx, "model_based": {"mb": {"name": "mb", "parameters": "nominal", "controller": "pd",
                                                       "k": 3.0, "feedforward": True}}}, {"friction.Fc": 0.3}, seed=5)
    assert mb["cases"][-1] == {"name": "mb", "rejection": True, "observer": "_mb", "controller": "_mb"}
    assert mb["observers"]["_mb"]["kind"] == "lugre" and mb["observers"]["_mb"]["k"] == 3.0
    assert mb["observers"]["_mb"]["Fc"] == 0.22 and mb["friction"]["Fc"] == 0.3
    assert (mb["controllers"]["_mb"]["kp"], mb["controllers"]["_mb"]["kd"]) == (2.0, 0.015)


def test_metrics_only_run_equals_the_time_series_run(tmp_path):
    """The parametric (metrics-only) path and simulate() give the same rms, max error and torque
    rms (to 1e-9 relative: the same CVODES run, one read from its quadratures, one from its
    output grid); the kept trajectory is the run's time series."""
    short_scenario(tmp_path, t_end=0.3)
    spec = parse(_text(top="trajectories = [0]").replace('cases = ["pd_true"]', 'cases = ["pd_true", "npd_nl_rej"]'),
                 base_dir=tmp_path)
    ctx = planning.context(spec)
    for row in plan(spec):
        fast, none, why = simulate_row(ctx, row)
        full, res, why_full = simulate_row(ctx, row, series=True)
        assert none is None and why == why_full == ""
        for k in METRICS[:-1]:
            assert fast[k] == pytest.approx(full[k], rel=1e-9), (row["case"], k)
            assert fast[k] == pytest.approx(res.metrics[k], rel=1e-9)
        assert full["sim_wall_s"] == res.sim_wall_s and fast["sim_wall_s"] > 0
        e = res.to_frame()
        t, err = np.asarray(e["t"]), np.asarray(e["x"]) - np.asarray(e["xr"])
        assert fast["max_abs_error_rad"] == pytest.approx(np.abs(err).max(), rel=1e-6)
        assert fast["rms_rad"] == pytest.approx(math.sqrt(np.trapezoid(err**2, t) / t[-1]), rel=1e-3)
    out = run_row(ctx, plan(spec)[0])
    assert out["status"] == "ok" and out["error"] == "" and set(out["_trajectory"]) == set(res.to_frame())
    assert "_trajectory" not in run_row({**ctx, "trajectories": []}, plan(spec)[0])


def test_invalid_draw_and_failed_integration_are_failed_rows_with_nan_metrics(tmp_path):
    spec = _parse(tmp_path, top='on_invariant = "fail"',
                  axes='[[axes]]\npath = "friction.Fc"\nvalues = [0.5]\n[[axes]]\npath = "tolerances.max_num_steps"\n'
                       'values = [1]\n')
    ctx = planning.context(spec)
    row = plan(spec)[0]
    bad = run_row(ctx, row)
    assert bad["status"] == "failed" and bad["error"].startswith("invalid draw: [friction]: LuGre.Fc = 0.5 is invalid")
    assert all(math.isnan(bad[k]) for k in METRICS) and {k: bad[k] for k in row} == row
    ok_fc = {**row, "overrides": json.dumps({"friction.Fc": 0.2, "tolerances.max_num_steps": 1})}
    failed = run_row(ctx, ok_fc)
    assert failed["status"] == "failed" and "CVODES" in failed["error"] and not failed["error"].startswith("invalid")
    assert all(math.isnan(failed[k]) for k in METRICS)


# ---------------------------------------------------------------- engine and executors


@pytest.mark.parametrize("n_runs, n_workers, target, size", [
    (0, 1, 20, 1), (1, 1, 20, 1), (4, 1, 20, 1), (5, 1, 20, 2), (40, 1, 20, 10), (41, 1, 20, 11),
    (80, 1, 20, 20), (81, 1, 20, 20), (1000, 1, 20, 20), (16, 2, 20, 2), (17, 2, 20, 3), (10, 0, 20, 3),
    (1000, 2, 7, 7), (3, 4, 20, 1)])
def test_batch_size_is_a_quarter_of_the_runs_per_worker_at_most_the_target(n_runs, n_workers, target, size):
    assert engine.batch_size(n_runs, n_workers, target) == size
    assert engine.batch_size(n_runs, n_workers, target) == max(1, min(target, math.ceil(n_runs / (4 * max(1, n_workers)))))


def test_sweep_argument_refusals(tmp_path):
    spec = _parse(tmp_path)
    for kw in ({"draws": 2}, {"seed": 1}, {"cases": ["pd_true"]}):
        with pytest.raises(ConfigError, match=re.escape("sweep: draws, seed and cases override a spec loaded by name or "
                                                        "path; pass them to spec.load instead")):
            sweep(spec, tmp_path / "o", **kw)
    for w in (True, 0, -1, 1.0, "2"):
        with pytest.raises(ConfigError, match=re.escape(f"--workers = {w!r} is invalid: must be an integer >= 1")):
            sweep(spec, tmp_path / "o", workers=w)
    with pytest.raises(ConfigError, match=re.escape("--workers applies to the local process pool; a Dask cluster")):
        sweep(spec, tmp_path / "o", workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ConfigError, match=re.escape("--scheduler 'nonsense://x': cannot connect to a dask scheduler")):
        sweep(spec, tmp_path / "o", scheduler="nonsense://x")
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o" / "runs").iterdir())


def test_sweep_requires_dask_for_a_scheduler_and_salib_for_sobol_designs_or_summaries(tmp_path, monkeypatch):
    calls = []
    stop_at(monkeypatch, engine, "require")
    salt = _parse(tmp_path, top='name = "s"', design='kind = "saltelli"\ndraws = 2')
    summ = _parse(tmp_path, top='name = "t"\nsummary = "sensitivity"')
    for spec, out, kw in ((_parse(tmp_path), "a", {"scheduler": "tcp://127.0.0.1:1"}), (salt, "b", {}), (summ, "c", {})):
        with pytest.raises(Stopped) as got:
            sweep(spec, tmp_path / out, **kw)
        calls.append(got.value.args[0])
    assert calls == [("dask", "--scheduler (a Dask cluster)"),
                     ("sobol", "sweep 's' (design.kind = 'saltelli', summary 'table')"),
                     ("sobol", "sweep 't' (design.kind = 'lhs', summary 'sensitivity')")]
    calls.clear()
    monkeypatch.setattr(engine, "require", lambda extra, what: calls.append(extra))
    short_scenario(tmp_path, t_end=0.3)
    sweep(parse(_text(design='kind = "lhs"\ndraws = 1'), base_dir=tmp_path), tmp_path / "d")
    assert calls == []  # neither a cluster nor Sobol: no optional extra needed


def test_sweep_batches_counts_progress_and_resume(tmp_path, capsys):
    """6 runs: default batches of batch_size(6, 1) = 2 runs (3 files), batch=4 gives 2 files; the
    progress bar (asked for) names the sweep and counts the failed runs; a rerun skips all."""
    short_scenario(tmp_path, t_end=0.3)
    text = _text(top='name = "bars"\non_invariant = "fail"', design='kind = "grid"',
                 axes='[[axes]]\npath = "friction.Fc"\nvalues = [0.1, 0.2, 0.5]\n').replace(
        'cases = ["pd_true"]', 'cases = ["pd_true", "pd_lin"]')
    spec = parse(text, base_dir=tmp_path)
    table = sweep(spec, tmp_path / "a", progress=True)
    err = capsys.readouterr().err
    assert "sweep bars" in err and "6/6" in err and "failed=2" in err
    info = table.attrs["sweep"]
    assert {k: info[k] for k in ("runs", "done", "skipped", "failed", "diverged", "out", "executor", "requeued")} == {
        "runs": 6, "done": 6, "skipped": 0, "failed": 2, "diverged": 0, "out": str(tmp_path / "a"),
        "executor": "serial", "requeued": 0}
    assert 0 < info["wall_s"] < 600 and len(list((tmp_path / "a" / "runs").iterdir())) == 3
    assert all(re.fullmatch(r"part-\d{20}-[0-9a-f]{8}\.parquet", p.name) for p in (tmp_path / "a" / "runs").iterdir())
    assert len(store_mod.plan_ids(tmp_path / "a")) == 7 * 3  # the plan holds every case the spec defines
    assert list(table["case"]) == ["pd_true", "pd_lin"] * 3 and list(table["sample_id"]) == [0, 0, 1, 1, 2, 2]
    sweep(spec, tmp_path / "b", batch=4, progress=False)
    assert len(list((tmp_path / "b" / "runs").iterdir())) == 2 and capsys.readouterr().err == ""
    again = sweep(spec, tmp_path / "b")  # progress None: stdout is not a terminal under pytest
    assert capsys.readouterr().err == ""
    assert {k: again.attrs["sweep"][k] for k in ("runs", "done", "skipped", "failed")} == {
        "runs": 6, "done": 0, "skipped": 6, "failed": 2}
    one = sweep(dataclasses.replace(spec, cases=("pd_lin",)), tmp_path / "b")
    assert (len(one), one.attrs["sweep"]["runs"], one.attrs["sweep"]["skipped"]) == (3, 3, 3)
    assert set(one["case"]) == {"pd_lin"}
    # 3 workers (in this process: pool=False) get batches of batch_size(6, 3) = 1 run
    sweep(spec, tmp_path / "c", workers=3, pool=False)
    assert len(list((tmp_path / "c" / "runs").iterdir())) == 6


def test_sweep_hands_its_executor_options_to_make(tmp_path, monkeypatch):
    seen = []

    def make(workers, scheduler, **kw):
        seen.append((workers, scheduler, kw))
        return executors.Serial()

    monkeypatch.setattr(executors, "make", make)
    short_scenario(tmp_path, t_end=0.3)
    spec = parse(_text(design='kind = "lhs"\ndraws = 1'), base_dir=tmp_path)
    table = sweep(spec, tmp_path / "o", workers=2, start_method="spawn", pool=True)
    assert seen == [(2, None, {"start_method": "spawn", "pool": True})] and len(table) == 1


def test_make_picks_the_executor_and_labels_it():
    assert isinstance(executors.make(), executors.Serial) and executors.make(1).label == "serial"
    assert isinstance(executors.make(1, pool=False), executors.Serial)
    assert isinstance(executors.make(3, pool=False), executors.Serial)
    assert isinstance(executors.make(2), executors.Pool)  # more than one worker: a pool
    p = executors.make(3)
    assert isinstance(p, executors.Pool) and p.label == f"process pool (3 workers, {executors.DEFAULT_START_METHOD})"
    assert (p.workers, p.max_restarts, p.restarts, p.requeued, p.keep) == (3, 3, 0, 0, False)
    s = executors.make(1, start_method="spawn", pool=True)
    assert isinstance(s, executors.Pool) and s.label == "process pool (1 workers, spawn)"
    d = executors.make(4, "tcp://h:1")
    assert isinstance(d, executors.Dask) and d.label == "dask (tcp://h:1)" and (d.max_resubmits, d.requeued) == (3, 0)
    assert executors.DEFAULT_START_METHOD == "forkserver"
    assert list(executors.Serial(fn=len).run([[1, 2], [], [3]])) == [(0, 2), (1, 0), (2, 1)]


def test_a_kept_pool_serves_every_run_until_closed():
    pool = executors.Pool(1, fn=len, keep=True)
    try:
        assert sorted(pool.run([[1, 2], [3]])) == [(0, 2), (1, 1)]
        ex = pool._ex
        assert ex is not None
        assert list(pool.run([[4, 5, 6]])) == [(0, 3)] and pool._ex is ex
    finally:
        pool.close()
    assert pool._ex is None
    pool.close()  # twice is harmless


def test_a_pool_whose_workers_keep_dying_gives_up_after_max_restarts():
    """os._exit(3) kills the worker: the pool is rebuilt once (max_restarts = 1), then refused with
    the counts; every restart requeues the batch."""
    pool = executors.Pool(1, fn=os._exit, max_restarts=1)
    with pytest.raises(RuntimeError, match=re.escape("sweep: pool workers died 2 times; 1 batches not run (rerun")):
        list(pool.run([3]))
    assert (pool.restarts, pool.requeued) == (2, 2)


# ---------------------------------------------------------------- the store and the table


def test_column_types_from_the_planned_values():
    assert store_mod._type_of([True, False]) == pa.bool_()
    assert store_mod._type_of([1, 2]) == pa.int64()
    assert store_mod._type_of([1, 2.5]) == pa.float64() and store_mod._type_of([0.5]) == pa.float64()
    assert store_mod._type_of([1, True]) == pa.string() and store_mod._type_of(["a", 1]) == pa.string()
    sch = store_mod.schema(["b", "i"], [{"b": True, "i": 1}])
    assert sch.names == ["run_id", "sample_id", "case", "status", "error", "b", "i", "seed", "adjusted", "overrides",
                         *METRICS]
    assert [sch.field(n).type for n in ("b", "i", "sample_id", "rms_rad")] == [pa.bool_(), pa.int64(), pa.int64(), pa.float64()]


def test_an_os_error_without_a_file_name_gets_the_destination():
    with pytest.raises(OSError) as exc:
        with store_mod._naming(__import__("pathlib").Path("/x/y.parquet")):
            raise OSError(28, "No space left on device")
    assert (exc.value.errno, exc.value.strerror, exc.value.filename) == (28, "No space left on device", "/x/y.parquet")
    with pytest.raises(OSError) as exc:
        with store_mod._naming(__import__("pathlib").Path("/x/y.parquet")):
            raise FileNotFoundError(2, "gone", "/other")
    assert exc.value.filename == "/other"


def test_read_manifest_refuses_missing_damaged_and_non_object(tmp_path):
    with pytest.raises(ConfigError, match=re.escape(f"--out {str(tmp_path)!r} holds no sweep (no manifest.json)")):
        store_mod.read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("{")
    with pytest.raises(ConfigError, match=re.escape(f"{str(tmp_path / 'manifest.json')!r} is damaged (")):
        store_mod.read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("[1]")
    with pytest.raises(ConfigError, match=re.escape("is damaged (not a JSON object): delete the directory")):
        store_mod.read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text('{"a": 1}')
    assert store_mod.read_manifest(tmp_path) == {"a": 1}


def _batch(path, ids, **cols):
    pq.write_table(pa.table({"run_id": ids, **cols}), path)
    return path


def test_check_batch_says_why_a_batch_is_not_sound(tmp_path):
    sch = pa.schema([("run_id", pa.string()), ("x", pa.int64())])
    good = _batch(tmp_path / "g.parquet", ["a", "b"], x=[1, 2])
    table, why = store_mod.check_batch(good, rows=2, plan_ids={"a", "b"}, schema=sch)
    assert why == "" and table.column("run_id").to_pylist() == ["a", "b"]
    assert store_mod.check_batch(good, rows=3)[1] == "2 rows, its manifest entry says 3"
    assert store_mod.check_batch(good, plan_ids={"a"}) == (None, "1 run_id(s) not in this sweep's plan (e.g. 'b')")
    other = pa.schema([("run_id", pa.string()), ("y", pa.int64())])
    assert store_mod.check_batch(good, schema=other) == (None, "its columns are not this sweep's")
    strs = _batch(tmp_path / "s.parquet", ["a"], x=["z"])
    assert store_mod.check_batch(strs, schema=sch) == (None, "its column types are not this sweep's")
    pq.write_table(pa.table({"x": [1]}), tmp_path / "r.parquet")
    assert store_mod.check_batch(tmp_path / "r.parquet") == (None, "no run_id column")
    dup = _batch(tmp_path / "d.parquet", ["a", "a"])
    assert store_mod.check_batch(dup) == (None, "a run_id appears twice (or is missing)")
    assert store_mod.check_batch(_batch(tmp_path / "m.parquet", ["a", None]))[1] == "a run_id appears twice (or is missing)"
    (tmp_path / "u.parquet").write_bytes(b"not parquet")
    assert store_mod.check_batch(tmp_path / "u.parquet")[1].startswith("unreadable (")
    # scan: sorted by name; a batch the manifest does not list, and a run stored twice, are bad
    runs = tmp_path / "runs"
    runs.mkdir()
    for name, ids in (("part-1.parquet", ["a", "b"]), ("part-2.parquet", ["b", "c"]), ("part-3.parquet", ["d"])):
        _batch(runs / name, ids)
    sound, bad = store_mod.scan(runs, entries={"part-1.parquet": 2, "part-2.parquet": 2})
    assert [p.name for p, _ in sound] == ["part-1.parquet"]
    assert [(p.name, w) for p, w in bad] == [("part-2.parquet", "1 run(s) already stored in an earlier batch"),
                                             ("part-3.parquet", "not listed in manifest.json")]


def test_store_refuses_a_second_writer_a_foreign_directory_and_writes_a_done_batch_once(tmp_path):
    spec = _parse(tmp_path)
    d = spec.to_dict()
    rows = plan(spec)
    with store_mod.Store(tmp_path / "o", d) as st:
        with pytest.raises(ConfigError, match=re.escape(f"--out {str(tmp_path / 'o')!r} is in use by another running "
                                                        f"sweep (one writer per directory)")):
            store_mod.Store(tmp_path / "o", d).__enter__()
        st.write_plan(rows, store_mod.schema(["friction.Fc"], rows))
        done = [{**r, "status": "ok", "error": "", **{k: 1.0 for k in METRICS}} for r in rows[:2]]
        assert st.write(done) == done and st.write(done) == [] and st.is_done(rows[0]["run_id"])
        assert not st.is_done(rows[2]["run_id"])
        traj = {**done[0], "run_id": rows[2]["run_id"], "_trajectory": {"t": np.array([0.0, 1.0]), "x": np.array([2.0, 3.0])}}
        assert st.write([traj]) == [{k: v for k, v in traj.items() if k != "_trajectory"}]
    kept = pq.read_table(tmp_path / "o" / "trajectories" / f"{rows[2]['run_id']}.parquet").to_pydict()
    assert kept == {"t": [0.0, 1.0], "x": [2.0, 3.0]}
    with store_mod.Store(tmp_path / "one", d) as st:  # a plan of one run
        st.write_plan(rows[:1], store_mod.schema(["friction.Fc"], rows[:1]))
    assert store_mod.plan_ids(tmp_path / "one") == {rows[0]["run_id"]}
    manifest = store_mod.read_manifest(tmp_path / "o")
    assert list(manifest["batches"].values()) == [2, 1] and manifest["format"] == 2
    assert manifest["spec_hash"] == spec.hash and manifest["spec"] == d
    other = dataclasses.replace(spec, seed=1, draws=5).to_dict()
    with pytest.raises(ConfigError, match=re.escape("they differ in ['draws', 'seed']): use another --out")):
        store_mod.Store(tmp_path / "o", other).__enter__()
    (tmp_path / "f").mkdir()
    for n in ("z", "a", "b", "c"):
        (tmp_path / "f" / n).write_text("")
    with pytest.raises(ConfigError, match=r"is not empty and holds no sweep manifest \(\['\w', '\w', '\w'\]\)"):
        store_mod.Store(tmp_path / "f", d).__enter__()
    assert store_mod.plan_ids(tmp_path / "f") is None
    assert store_mod.plan_ids(tmp_path / "o") == {r["run_id"] for r in rows}


def test_read_orders_by_sample_then_case_and_leaves_out_a_damaged_batch(tmp_path):
    with pytest.raises(ConfigError, match=re.escape(f"--out {str(tmp_path)!r} holds no sweep results (no runs/ directory)")):
        read(tmp_path)
    runs = tmp_path / "runs"
    runs.mkdir()
    empty = read(tmp_path)
    assert len(empty) == 0 and type(empty).__name__ == "SweepTable"
    _batch(runs / "part-1.parquet", ["b1", "a0"], sample_id=[1, 0], case=["b", "a"])
    _batch(runs / "part-2.parquet", ["a1", "b0"], sample_id=[1, 0], case=["a", "b"])
    (runs / "part-3.parquet").write_bytes(b"junk")
    with pytest.warns(DataWarning, match=re.escape("batch part-3.parquet is damaged or foreign (unreadable")):
        t = read(tmp_path)
    assert list(t["run_id"]) == ["a0", "b0", "a1", "b1"] and list(t.index) == [0, 1, 2, 3]
    (runs / "part-3.parquet").unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = read(tmp_path, cases=["b", "a"])
    assert list(t["run_id"]) == ["b0", "a0", "b1", "a1"] and list(t.index) == [0, 1, 2, 3]
    assert list(read(tmp_path, cases=["a"])["run_id"]) == ["a0", "a1"]
    frame = t.to_frame()
    assert type(frame) is pd.DataFrame and type(t.head(1)) is pd.DataFrame
    frame.loc[0, "case"] = "changed"
    assert t.loc[0, "case"] == "b"  # a copy


# ---------------------------------------------------------------- summaries: generic


def _runs(rows, axes=("friction.Fc",)):
    """A stored table from (sample_id, case, status, rms_rad) tuples; axis j of sample s is 0.1·(s+1)^(j+1)
    (monotone in s, so the Spearman correlations below are known); the error names the sample."""
    return pd.DataFrame([{"run_id": f"{c}-{s}", "sample_id": s, "case": c, "status": st, "error": "" if st == "ok"
                          else f"err{s}", "adjusted": "", "rms_rad": v, "max_abs_error_rad": 2 * v,
                          **{a: 0.1 * (s + 1) ** (j + 1) for j, a in enumerate(axes)}}
                         for s, c, st, v in rows])


def _sspec(cases, **kw):
    return {"name": "n", "description": "what", "scenario": "s.toml", "design": "lhs", "draws": 4, "seed": 0,
            "axes": [{"path": "friction.Fc"}, {"path": "plant.m"}], "hash": "0123456789abcdef" + "0" * 48,
            "cases": list(cases), "on_invariant": "clip", **kw}


def _mixed(n=12, seed=1):
    """Three cases over n samples, values spanning decades; some failed and diverged runs."""
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(n):
        for i, c in enumerate(("a", "b", "c")):
            st = "failed" if (c == "b" and s % 5 == 0) else "diverged" if (c == "c" and s % 4 == 1) else "ok"
            rows.append((s, c, st, float(10 ** rng.uniform(-4, -1)) * (i + 1) if st != "failed" else np.nan))
    return _runs(rows, axes=("friction.Fc", "plant.m"))


def test_case_stats_are_numpys_quantiles_of_the_ok_runs():
    table = _mixed()
    for metric in ("rms_rad", "max_abs_error_rad"):
        st = generic.case_stats(table, ["c", "a", "b", "z"], metric)
        assert list(st["case"]) == ["c", "a", "b", "z"]
        for _, r in st.iterrows():
            sub = table[table["case"] == r["case"]]
            ok = sub.loc[sub["status"] == "ok", metric].to_numpy()
            assert (r["runs"], r["ok"], r["diverged"]) == (len(sub), len(ok), (sub["status"] == "diverged").sum())
            assert r["failed"] == (sub["status"] == "failed").sum()
            if len(ok):
                assert [r["median"], r["p90"], r["p99"], r["worst"]] == pytest.approx(
                    [*np.quantile(ok, [0.5, 0.9, 0.99]), ok.max()], rel=1e-15)
            else:
                assert r[["median", "p90", "p99", "worst"]].isna().all()
    st = generic.case_stats(table, ["b", "c"]).set_index("case")
    assert st.loc["b", ["runs", "ok", "failed", "diverged"]].tolist() == [12, 9, 3, 0]
    assert st.loc["c", ["runs", "ok", "failed", "diverged"]].tolist() == [12, 9, 0, 3]


def test_stats_section_is_the_table_in_milli_units_of_the_metric():
    table = _mixed()
    (text,) = generic.stats_section(table, ["a", "c"], "rms_rad")
    lines = text.split("\n")
    assert lines[0] == "| case | runs | ok | failed | median [mrad] | p90 [mrad] | p99 [mrad] | worst [mrad] | diverged |"
    assert lines[1] == "|" + "---|" * 9 and len(lines) == 4
    for line, case in zip(lines[2:], ("a", "c")):
        sub = table[(table["case"] == case) & (table["status"] == "ok")]["rms_rad"].to_numpy()
        q = [*np.quantile(sub, [0.5, 0.9, 0.99]), sub.max()]
        n = (table["case"] == case).sum()
        div = ((table["case"] == case) & (table["status"] == "diverged")).sum()
        assert line == (f"| `{case}` | {n} | {len(sub)} | 0 | " + " | ".join(f"{1e3 * v:.4g}" for v in q) + f" | {div} |")
    torque = generic.stats_section(table.assign(rms_torque_Nm=table["rms_rad"]), ["a"], "rms_torque_Nm")[0]
    assert torque.split("\n")[0].startswith("| case | runs | ok | failed | median [mNm] | p90 [mNm]")


def test_failure_lists_stop_at_the_limit_and_count_the_rest():
    table = _runs([(s, "a", "failed", np.nan) for s in range(3)] + [(9, "b", "diverged", 1.0)])
    assert generic.failures(table, limit=3) == [f"- sample {s}, `a` (`a-{s}`): err{s}" for s in range(3)]
    assert generic.failures(table, limit=2) == ["- sample 0, `a` (`a-0`): err0", "- sample 1, `a` (`a-1`): err1",
                                                "- ... and 1 more (`status == 'failed'` in the table)"]
    assert generic.failures(table, 0, status="diverged") == ["- ... and 1 more (`status == 'diverged'` in the table)"]
    assert generic.failures(table, status="diverged") == ["- sample 9, `b` (`b-9`): err9"]
    assert len(generic.failures(_runs([(s, "a", "failed", 0.0) for s in range(11)]))) == 11  # 10 and the rest


def test_header_counts_and_names_the_spec():
    table = _mixed(4)
    head = generic.header(table, _sspec(["a", "b", "c"]))
    assert head == ["# Sweep `n`", "", "what", "",
                    "Base scenario `s.toml`; design lhs, 4 draws, seed 0; axes `friction.Fc`, `plant.m`; 12 runs stored, "
                    "1 failed, 1 diverged. Spec hash `0123456789ab`."]
    grid = generic.header(table.iloc[:0], _sspec([], design="grid", draws=None, description=""))
    assert grid[2] == "" and grid[4] == ("Base scenario `s.toml`; design grid, seed 0; axes `friction.Fc`, `plant.m`; "
                                         "0 runs stored, 0 failed, 0 diverged. Spec hash `0123456789ab`.")
    adjusted = table.assign(adjusted=np.where(table["sample_id"] < 2, "friction.Fc 1 -> 0.5 (Fc <= Fs)", ""))
    assert generic.header(adjusted, _sspec(["a"], on_invariant="fail"))[5:] == [
        "", '2 samples drew Fc > Fs; rule `on_invariant = "fail"`.']
    assert len(generic.header(table, _sspec(["a"]))) == 5


def test_write_summary_lists_failed_then_diverged_runs(tmp_path):
    table = _runs([(0, "a", "diverged", 1.0), (1, "a", "failed", np.nan), (2, "a", "ok", 1e-3)])
    path = generic.write_summary(tmp_path, ["# t"], table)
    assert path == tmp_path / "summary.md"
    assert path.read_text() == ("# t\n\n## Failed runs\n\n- sample 1, `a` (`a-1`): err1\n\n## Diverged runs\n\n"
                                "- sample 0, `a` (`a-0`): err0\n")
    assert generic.write_summary(tmp_path, ["# t", "x"]).read_text() == "# t\nx\n"
    assert generic.write_summary(tmp_path, ["# t"], table.iloc[:0]).read_text() == "# t\n"


def test_generic_summary_figure_at_110_dpi_and_none_without_runs(tmp_path):
    from matplotlib.image import imread

    table = _mixed(4)
    text = generic.summarise(table, _sspec(["a", "b", "c"]), tmp_path, generic.OPTIONS).read_text()
    assert imread(tmp_path / "ecdf.png").shape[:2] == (528, 880)  # 8 x 4.8 in at 110 dpi
    assert text.split("\n")[5:8] == ["", "## `rms_rad` per case", ""] and "\n\n![ECDF](ecdf.png)\n" in text
    empty = tmp_path / "e"
    empty.mkdir()
    text = generic.summarise(table.iloc[:0], _sspec([]), empty, generic.OPTIONS).read_text()
    assert not (empty / "ecdf.png").exists() and "ECDF" not in text and "0 runs stored" in text


# ---------------------------------------------------------------- summaries: robustness


def test_robustness_check_names_the_missing_baseline():
    with pytest.raises(ConfigError, match=re.escape("summary.baseline = 'x' is invalid: must be one of the spec's cases "
                                                    "['a', 'mb_true']")):
        robustness.check({**robustness.OPTIONS, "baseline": "x"}, ["a", "mb_true"])
    robustness.check({**robustness.OPTIONS, "baseline": "a"}, ["a", "mb_true"])


def test_beats_are_pandas_paired_shares_with_ties_not_counted():
    wide = pd.DataFrame({"a": [1.0, 2.0, 3.0, np.nan, 5.0], "base": [2.0, 2.0, 1.0, 1.0, 6.0],
                         "orc": [0.5, 0.5, 0.5, 0.5, np.nan], "b": [0.1] * 5})
    got = robustness.beats(wide, ["a", "base", "orc", "b", "gone"], "base", "orc")
    assert list(got["case"]) == ["a", "b"]
    a = got.iloc[0]
    # a vs base on the 4 samples both ran: 1 < 2 yes, 2 < 2 no (a tie), 3 < 1 no, 5 < 6 yes
    assert (a["beats base"], a["n (base)"], a["beats orc"], a["n (orc)"]) == (0.5, 4, 0.0, 3)
    assert a["median ratio to base"] == pytest.approx(np.median([0.5, 1.0, 3.0, 5 / 6]), rel=1e-15)
    b = got.iloc[1]
    assert (b["beats base"], b["n (base)"], b["beats orc"], b["n (orc)"]) == (1.0, 5, 1.0, 4)
    none = robustness.beats(wide[["a"]], ["a"], "base", "orc").iloc[0]
    assert none["n (base)"] == 0 and np.isnan(none["beats base"]) and np.isnan(none["median ratio to base"])
    pivot = robustness.paired(_runs([(0, "a", "ok", 1.0), (0, "b", "failed", np.nan), (1, "b", "ok", 2.0)]), "rms_rad")
    assert list(pivot.index) == [0, 1] and list(pivot.columns) == ["a", "b"]
    assert pivot.loc[0, "a"] == 1.0 and pivot.loc[1, "b"] == 2.0 and pivot.isna().to_numpy().tolist() == [[False, True],
                                                                                                        [True, False]]


def test_drivers_are_scipys_spearman_correlations_from_three_ok_runs_on():
    from scipy.stats import spearmanr

    table = _mixed(12)
    table.loc[table["case"] == "b", "rms_rad"] = 1.0 / table.loc[table["case"] == "b", "sample_id"].add(1)
    two = _runs([(s, "d", "ok", 1.0) for s in range(2)], axes=("friction.Fc", "plant.m"))
    three = _runs([(s, "e", "ok", float(3 - s)) for s in range(3)], axes=("friction.Fc", "plant.m"))
    both = pd.concat([table, two, three, _runs([(5, "e", "failed", np.nan)], axes=("friction.Fc", "plant.m"))])
    got = robustness.drivers(both, ["friction.Fc", "plant.m"], ["a", "b", "d", "e"], "rms_rad")
    assert list(got["case"]) == ["a", "b", "e"]  # d has 2 ok runs
    ok = table[table["status"] == "ok"]
    for _, r in got.iterrows():
        sub = ok[ok["case"] == r["case"]] if r["case"] != "e" else three
        for a in ("friction.Fc", "plant.m"):
            assert r[a] == pytest.approx(spearmanr(sub[a], sub["rms_rad"]).statistic, abs=1e-12)
    assert got.set_index("case").loc["b", "friction.Fc"] == pytest.approx(-1.0) and got.iloc[2]["plant.m"] == pytest.approx(-1.0)


def test_findings_verdict_at_exactly_half_and_the_baseline_line():
    stats = pd.DataFrame([{"case": "mb", "median": 1.234e-3, "p90": 2.5e-3, "worst": 1.0e-2}])
    beat = pd.DataFrame({"case": ["x", "y", "z"], "beats mb": [0.5, 0.5001, np.nan], "median ratio to mb": [1.23456, 0.9, 1.0]})
    assert robustness.findings(stats, beat, "mb", "rms_torque_Nm", label="the baseline") == [
        "- `mb` (the baseline): median 1.23, p90 2.5, worst 10 mNm.",
        "- `x` has a lower rms_torque_Nm than `mb` in 50.0 % of the draws: it loses in most draws (median ratio 1.23).",
        "- `y` has a lower rms_torque_Nm than `mb` in 50.0 % of the draws: it wins in most draws (median ratio 0.9)."]
    assert robustness.findings(stats.assign(median=np.nan), beat.iloc[:0], "mb", "rms_rad") == []


def test_limits_frame_the_loops_and_say_when_the_oracle_lies_below():
    stats = pd.DataFrame({"case": ["a", "b", "orc", "gone"], "median": [4e-3, 8e-3, 1e-9, np.nan],
                          "p99": [1e-2, 3e-2, 1e-9, np.nan], "worst": [2e-2, 4e-2, 1e-9, np.nan]})
    lims, note = robustness._limits(stats, "orc", runaway=1.0)
    assert lims == pytest.approx((0.5 * 4e-3 / 4, 2 * 3e-2), rel=1e-15)
    assert note == "The figures show 0.0005 to 0.06; `orc` lies below; the tables cover every run."
    lims, note = robustness._limits(stats, "orc", runaway=0.05)  # the high end capped at the runaway bound
    assert lims[1] == 0.05 and note == "The figures show 0.0005 to 0.05; `orc` lies below; the tables cover every run."
    above = stats.assign(worst=[2e-2, 4e-2, 5e-4, np.nan])  # the oracle's worst at exactly lo: not below
    assert robustness._limits(above, "orc", 1.0)[1] == "The figures show 0.0005 to 0.06; the tables cover every run."
    assert robustness._limits(stats[stats["case"].isin(["orc", "gone"])], "orc", 1.0) == (None, "")


def _robust(n=8):
    """Four cases over n samples: loop a beats the baseline mb_nominal in 6 of 8, loop b in none;
    mb_true is the oracle; a runs away (rms > 1) in samples 6 and 7."""
    rows = []
    for s in range(n):
        base = 1e-2 * (1 + s)
        rows += [(s, "a", "ok", (0.5 * base) if s < 6 else 2.0 + s), (s, "b", "ok", 2 * base),
                 (s, "mb_nominal", "ok", base), (s, "mb_true", "ok", 1e-9 * (1 + s))]
    return _runs(rows, axes=("friction.Fc", "plant.m"))


def test_robustness_summary_sections_figures_and_numbers(tmp_path, monkeypatch):
    from matplotlib.image import imread

    from frictionlab import plotting

    drawn = []
    real = plotting.plot_sweep

    def spy(*a, **k):
        drawn.append(k)
        return real(*a, **k)

    monkeypatch.setattr(plotting, "plot_sweep", spy)
    table, cases = _robust(), ["a", "b", "mb_nominal", "mb_true"]
    spec = _sspec(cases, model_based={"mb_nominal": {}, "mb_true": {}})
    text = robustness.summarise(table, spec, tmp_path, robustness.OPTIONS).read_text()
    stats = generic.case_stats(table, cases)
    lims, note = robustness._limits(stats, "mb_true", 1.0)
    assert [(k["kind"], k["metric"], k["cases"], k["limits"]) for k in drawn] == [
        ("ecdf", "rms_rad", cases, lims), ("box", "rms_rad", cases, lims)]
    assert imread(tmp_path / "robustness_ecdf.png").shape[:2] == (528, 880)
    assert imread(tmp_path / "robustness_box.png").shape[:2] == (385, 880)  # 8 x (0.5 * 4 + 1.5) in
    assert f"\n\n![ECDF](robustness_ecdf.png)\n\n![box](robustness_box.png)\n\n{note}\n" in text
    assert ("## Against model-based compensation (`mb_nominal`: nominal parameters, `mb_true`: the true ones)\n\n"
            "Paired by sample: the share of draws in which the case's `rms_rad` is lower.\n\n"
            "| case | beats mb_nominal | n (mb_nominal) | beats mb_true | n (mb_true) | median ratio to mb_nominal |\n"
            "|---|---|---|---|---|---|\n| `a` | 75.0% | 8 | 0.0% | 8 | 0.5 |\n| `b` | 0.0% | 8 | 0.0% | 8 | 2 |\n") in text
    ratio_a = float(np.median([0.5] * 6 + [(2.0 + s) / (1e-2 * (1 + s)) for s in (6, 7)]))
    assert ratio_a == 0.5
    b = stats.set_index("case").loc["mb_nominal"]
    assert ("## What the numbers say\n\n"
            f"- `mb_nominal` (model-based, nominal parameters): median {1e3 * b['median']:.3g}, p90 {1e3 * b['p90']:.3g}, "
            f"worst {1e3 * b['worst']:.3g} mrad.\n"
            "- `a` has a lower rms_rad than `mb_nominal` in 75.0 % of the draws: it wins in most draws (median ratio 0.5).\n"
            "- `b` has a lower rms_rad than `mb_nominal` in 0.0 % of the draws: it loses in most draws (median ratio 2).\n"
            "- `a`: 2 run(s) finished with rms_rad > 1 (the loop ran away; samples 6, 7).\n") in text
    drv = robustness.drivers(table, ["friction.Fc", "plant.m"], cases, "rms_rad").set_index("case")
    assert "## Which drift moves `rms_rad` (Spearman rank correlation)\n\n| case | friction.Fc | plant.m |\n|---|---|---|\n" in text
    for c in cases:
        assert f"| `{c}` | {drv.loc[c, 'friction.Fc']:+.2f} | {drv.loc[c, 'plant.m']:+.2f} |" in text
    assert "| `b` | +1.00 | +1.00 |" in text


def test_robustness_summary_against_a_loop_baseline_and_without_pairs(tmp_path):
    table, cases = _robust(), ["a", "b", "mb_nominal", "mb_true"]
    opts = {**robustness.OPTIONS, "baseline": "b", "runaway": 8.0}
    text = robustness.summarise(table, _sspec(cases), tmp_path, opts).read_text()
    assert "## Against `b` (the baseline) and `mb_true`\n" in text and "- `b` (the baseline): median" in text
    # a's runaways are 2 + 6 = 8 (not above 8: strictly greater) and 2 + 7 = 9
    assert "- `a`: 1 run(s) finished with rms_rad > 8 (the loop ran away; samples 7)." in text
    low = robustness.summarise(table, _sspec(cases), tmp_path, {**opts, "runaway": 0.011}).read_text()
    assert "- `b`: 8 run(s) finished with rms_rad > 0.011 (the loop ran away; samples 0, 1, 2, 3, 4)." in low
    only = robustness.summarise(table[table["case"].isin(["mb_nominal", "mb_true"])], _sspec(["mb_nominal", "mb_true"]),
                                tmp_path, robustness.OPTIONS).read_text()
    assert "## Against" not in only and "## What the numbers say" not in only and "## Which drift moves" in only
    empty = robustness.summarise(table.iloc[:0], _sspec(cases), tmp_path, robustness.OPTIONS).read_text()
    assert "![" not in empty and "## Which drift" not in empty and "0 runs stored" in empty


# ---------------------------------------------------------------- Sobol analysis and its summary


def _salib(y, d, **kw):
    from SALib.analyze import sobol as salib

    prob = {"num_vars": d, "names": [f"x{j}" for j in range(d)], "bounds": [[0.0, 1.0]] * d}
    return salib.analyze(prob, np.asarray(y, dtype=float), calc_second_order=False, **kw)


def _saltelli_table(draws=8, d=2, cases=("a",), seed=3):
    """A stored saltelli sweep: y = x0 + 0.3·x1² (+ per-case scale) on SALib's own matrix, rows shuffled."""
    from SALib.sample import sobol as saltelli

    x = saltelli.sample({"num_vars": d, "names": [f"x{j}" for j in range(d)], "bounds": [[0.0, 1.0]] * d}, draws,
                        calc_second_order=False, scramble=True, seed=seed)
    y = 0.1 + x[:, 0] + 0.3 * x[:, 1] ** 2
    frames = [pd.DataFrame({"sample_id": range(len(y)), "case": c, "status": "ok", "error": "", "adjusted": "",
                            "run_id": [f"{c}{i}" for i in range(len(y))], "rms_rad": y * (i + 1),
                            "max_abs_error_rad": y ** 2}) for i, c in enumerate(cases)]
    table = pd.concat(frames).sample(frac=1.0, random_state=0).reset_index(drop=True)
    spec = _sspec(cases, design="saltelli", draws=draws, seed=seed,
                  axes=[{"path": "plant.m", "values": None, "lo": 1.0, "hi": 2.0, "distribution": "uniform"},
                        {"path": "scale.k", "values": [1.0, 2.0], "scales": [["controllers.pd.kp", 1.0, 2.0],
                                                                             ["controllers.pd.kd", 2.0, 0.015]]}][:d])
    return table, spec, y


def test_problem_and_ranges():
    assert sobol.problem([{"path": "a.b"}, {"path": "c.d"}]) == {"num_vars": 2, "names": ["a.b", "c.d"],
                                                                 "bounds": [[0.0, 1.0], [0.0, 1.0]]}
    assert [sobol._ranges(x) for x in ([], [4], [1, 3], [5, 6], [0, 1, 2, 3, 7, 9, 10, 11, 12])] == [
        "[]", "[4]", "[1, 3]", "[5-6]", "[0-3, 7, 9-12]"]


def test_analyse_matrix_is_salibs_analysis_and_refuses_bad_matrices():
    _, _, y = _saltelli_table()
    got = sobol.analyse_matrix(["p", "q"], y, num_resamples=30, conf_level=0.9, seed=4)
    ref = _salib(y, 2, num_resamples=30, conf_level=0.9, seed=4)
    assert got == [{"input": n, "S1": float(ref["S1"][j]), "S1_conf": float(ref["S1_conf"][j]), "ST": float(ref["ST"][j]),
                    "ST_conf": float(ref["ST_conf"][j])} for j, n in enumerate(["p", "q"])]
    assert sobol.analyse_matrix(["p", "q"], y, num_resamples=30, seed=4) != got  # conf_level passed through
    assert sobol.analyse_matrix(["p", "q"], y, num_resamples=30, seed=4) == sobol.analyse_matrix(
        ["p", "q"], y, num_resamples=30, conf_level=0.95, seed=4)
    for bad, size in ((y.reshape(2, -1), 32), (y[:-1], 31), (y[:0], 0), (y[:30], 30)):
        with pytest.raises(sobol.SobolError, match=re.escape(f"a Saltelli matrix for 2 inputs has N·4 rows; got {size}")):
            sobol.analyse_matrix(["p", "q"], bad)
    y2 = y.copy()
    y2[[3, 17]] = [np.nan, np.inf]
    with pytest.raises(sobol.SobolError, match=re.escape("non-finite outputs at rows [3, 17]")):
        sobol.analyse_matrix(["p", "q"], y2)


def test_analyse_sorts_by_sample_and_names_failed_and_missing_runs():
    table, spec, y = _saltelli_table(cases=("a", "b"))
    kw = {"num_resamples": 25, "conf_level": 0.8, "seed": 2}
    assert sobol.analyse(table, spec, "b", **kw) == sobol.analyse_matrix(["plant.m", "scale.k"], 2 * y, **kw)
    assert sobol.analyse(table, spec, "a", metric="max_abs_error_rad", log=True, **kw) == sobol.analyse_matrix(
        ["plant.m", "scale.k"], np.log(y ** 2), **kw)
    with pytest.raises(sobol.SobolError, match=re.escape("Sobol indices need design.kind = \"saltelli\" (this sweep's "
                                                         "design is 'lhs')")):
        sobol.analyse(table, {**spec, "design": "lhs"}, "a")
    with pytest.raises(sobol.SobolError, match=re.escape("(this sweep's design is None)")):
        sobol.analyse(table, {k: v for k, v in spec.items() if k != "design"}, "a")
    broken = table[~((table["case"] == "a") & table["sample_id"].isin([0, 1, 9, 31]))].copy()
    for s in (5, 3):
        broken.loc[(broken["case"] == "a") & (broken["sample_id"] == s), ["status", "error"]] = ["failed", f"boom{s}"]
    broken = broken.sort_values(["case", "sample_id"])
    with pytest.raises(sobol.SobolError) as exc:
        sobol.analyse(broken, spec, "a")
    assert str(exc.value) == ("case 'a': SALib needs the complete Saltelli matrix of 32 runs; 2 failed run(s), sample ids "
                              "[3, 5] (first error: boom3); 4 missing run(s), sample ids [0-1, 9, 31] (rerun the sweep to "
                              "fill them). No indices computed.")
    assert exc.value.case == "a"
    only_missing = table[~((table["case"] == "a") & (table["sample_id"] == 7))]
    with pytest.raises(sobol.SobolError, match=re.escape("32 runs; 1 missing run(s), sample ids [7] (rerun")):
        sobol.analyse(only_missing, spec, "a")
    diverged = table.copy()
    diverged.loc[(diverged["case"] == "a") & (diverged["sample_id"] == 2), ["status", "error"]] = ["diverged", "far"]
    with pytest.raises(sobol.SobolError, match=re.escape("32 runs; 1 failed run(s), sample ids [2] (first error: far)."
                                                         " No indices computed.")):
        sobol.analyse(diverged, spec, "a")
    zero = table.copy()
    zero.loc[zero["sample_id"] == 4, "rms_rad"] = 0.0
    with pytest.raises(sobol.SobolError, match=re.escape("case 'a': log of rms_rad needs positive values")):
        sobol.analyse(zero, spec, "a", log=True)
    assert sobol.analyse(zero, spec, "a", num_resamples=10, seed=1)  # the metric itself may be 0


def test_sensitivity_indices_per_case_from_the_options_and_the_specs_seed():
    table, spec, y = _saltelli_table(cases=("a", "b"))
    opts = {"metric": "rms_rad", "num_resamples": 40, "conf_level": 0.9}
    rows = sensitivity.indices(table, spec, opts)
    expect = [{"case": c, "metric": "rms_rad", **r} for c, k in (("a", 1), ("b", 2))
              for r in sobol.analyse_matrix(["plant.m", "scale.k"], k * y, num_resamples=40, conf_level=0.9, seed=3)]
    assert rows == expect
    logs = sensitivity.indices(table, spec, {**opts, "metric": "max_abs_error_rad"}, log=True)
    assert [r["metric"] for r in logs] == ["log max_abs_error_rad"] * 4
    assert logs[0] == {"case": "a", "metric": "log max_abs_error_rad", **sobol.analyse_matrix(
        ["plant.m", "scale.k"], np.log(y ** 2), num_resamples=40, conf_level=0.9, seed=3)[0]}


def _rows(case="a", vals=((0.3, 0.01, 0.4, 0.02), (0.5, 0.03, 0.6, 0.04))):
    return [{"case": case, "metric": "m", "input": f"tab.{n}", "S1": s1, "S1_conf": c1, "ST": st, "ST_conf": c2}
            for n, (s1, c1, st, c2) in zip("xyz", vals)]


def test_sobol_plot_panels_bars_error_bars_ticks_and_zero_line():
    from matplotlib.colors import to_rgba

    from frictionlab.plotting import plt

    rows = _rows("a") + _rows("b", ((0.1, 0.05, 0.2, 0.06), (0.7, 0.07, 0.8, 0.08)))
    fig, axes = sensitivity.plot_indices(rows, conf_level=0.8)
    try:
        assert axes.shape == (1, 2) and tuple(fig.get_size_inches()) == pytest.approx((8.4, 4.0))
        assert axes[0][1].get_shared_y_axes().joined(axes[0][0], axes[0][1]) and fig.get_constrained_layout()
        for ax, case, src in zip(axes[0], ("a", "b"), (rows[:2], rows[2:])):
            assert ax.get_title() == case
            bars = ax.patches
            assert [b.get_height() for b in bars] == pytest.approx([r["S1"] for r in src] + [r["ST"] for r in src])
            assert [b.get_width() for b in bars] == pytest.approx([0.4] * 4)
            assert [b.get_x() + b.get_width() / 2 for b in bars] == pytest.approx([-0.2, 0.8, 0.2, 1.2])
            errs = [c.errorbar.lines[2][0].get_segments() for c in ax.containers if hasattr(c, "errorbar")]
            half = [(seg[1][1] - seg[0][1]) / 2 for e in errs for seg in e]
            assert half == pytest.approx([r["S1_conf"] for r in src] + [r["ST_conf"] for r in src])
            assert [t.get_text() for t in ax.get_xticklabels()] == ["x", "y"]
            assert [t.get_rotation() for t in ax.get_xticklabels()] == [30.0, 30.0]
            assert {t.get_horizontalalignment() for t in ax.get_xticklabels()} == {"right"}
            (zero,) = [ln for ln in ax.lines if list(ln.get_ydata()) == [0, 0]]
            assert to_rgba(zero.get_color()) == to_rgba("0.5") and zero.get_linewidth() == 0.6
        assert axes[0][0].get_ylabel() == "Sobol index (80 % CI)" and axes[0][1].get_ylabel() == ""
        leg = axes[0][0].get_legend()
        assert [t.get_text() for t in leg.get_texts()] == ["first order S1", "total ST"]
        assert leg.get_texts()[0].get_fontsize() == 8 and axes[0][1].get_legend() is None
    finally:
        plt.close(fig)
    fig, axes = sensitivity.plot_indices(_rows())
    try:
        assert axes.shape == (1, 1) and axes[0][0].get_ylabel() == "Sobol index (95 % CI)"
        assert tuple(fig.get_size_inches()) == pytest.approx((4.2, 4.0))
    finally:
        plt.close(fig)


@pytest.mark.parametrize("vals, tail", [
    (((0.44, 0.01, 0.5, 0.02), (0.45, 0.01, 0.5, 0.02)), " (interactions carry the rest)"),   # sum 0.89
    (((0.45, 0.01, 0.5, 0.02), (0.45, 0.01, 0.5, 0.02)), " (nearly additive)"),              # 0.9
    (((0.55, 0.01, 0.6, 0.02), (0.55, 0.01, 0.6, 0.02)), " (nearly additive)"),              # 1.1
    (((0.56, 0.01, 0.6, 0.02), (0.55, 0.01, 0.6, 0.02)), " (above 1: not converged at this sample size; increase design.draws)"),
])
def test_sobol_findings_classify_the_sum_of_first_order_indices(vals, tail):
    (line,) = sensitivity.findings(_rows(vals=vals))
    assert line.startswith("- `a`: driven by `tab.") and line.endswith(f"{tail}.")
    assert f"sum of S1 = {sum(v[0] for v in vals):.2f}{tail}." in line


def test_sobol_findings_rank_by_st_and_name_the_negligible_inputs():
    rows = _rows(vals=((0.01, 0.02, 0.03, 0.01), (0.6, 0.05, 0.7, 0.06), (0.2, 0.01, 0.025, 0.025)))
    rows += _rows("b", ((0.5, 0.1, 0.6, 0.1),))
    assert sensitivity.findings(rows) == [
        "- `a`: driven by `tab.y` (ST 0.70 ± 0.06, S1 0.60), `tab.x` (ST 0.03 ± 0.01, S1 0.01); sum of S1 = 0.81 "
        "(interactions carry the rest); negligible (ST + CI < 0.05): `tab.x`.",  # z: 0.025 + 0.025 is not < 0.05
        "- `b`: driven by `tab.x` (ST 0.60 ± 0.10, S1 0.50); sum of S1 = 0.50 (interactions carry the rest)."]


def test_sensitivity_summary_csv_figures_and_text_against_salib(tmp_path, monkeypatch):
    import csv

    from matplotlib.image import imread

    table, spec, y = _saltelli_table()
    opts = {"metric": "rms_rad", "num_resamples": 50, "conf_level": 0.9}
    figs = []
    real = sensitivity.plot_indices

    def spy(rows, **kw):
        fig, axes = real(rows, **kw)
        figs.append((fig, kw))
        return fig, axes

    monkeypatch.setattr(sensitivity, "plot_indices", spy)
    text = sensitivity.summarise(table, spec, tmp_path, opts).read_text()
    raw = sobol.analyse_matrix(["plant.m", "scale.k"], y, num_resamples=50, conf_level=0.9, seed=3)
    logs = sobol.analyse_matrix(["plant.m", "scale.k"], np.log(y), num_resamples=50, conf_level=0.9, seed=3)
    with open(tmp_path / "sobol.csv") as fh:
        got = list(csv.DictReader(fh))
    assert [(r["case"], r["metric"], r["input"]) for r in got] == [
        ("a", "rms_rad", "plant.m"), ("a", "rms_rad", "scale.k"), ("a", "log rms_rad", "plant.m"), ("a", "log rms_rad", "scale.k")]
    for r, ref in zip(got, raw + logs):
        for k in ("S1", "S1_conf", "ST", "ST_conf"):
            assert float(r[k]) == pytest.approx(ref[k], rel=1e-5, abs=1e-9), k  # write_csv: 6 significant digits
    assert [f._suptitle.get_text() for f, _ in figs] == ["Sobol indices of rms_rad", "Sobol indices of log rms_rad"]
    assert [kw for _, kw in figs] == [{"conf_level": 0.9}] * 2
    for name in ("sobol.png", "sobol_log.png"):
        assert imread(tmp_path / name).shape[:2] == (440, 462)  # 4.2 x 4 in at 110 dpi
    assert ("Saltelli design: N = 8 base points, 2 inputs, N·(D + 2) = 32 samples per case (second order not computed). "
            "Indices of `rms_rad` from `SALib.analyze.sobol` with 50 bootstrap resamples, 90 % confidence intervals (±)."
            "\n\n## Inputs\n\n- `plant.m`: [1, 2] uniform\n"
            "- `scale.k`: values [1.0, 2.0]; writes `controllers.pd.kp` = 2·k^1, `controllers.pd.kd` = 0.015·k^2\n") in text
    table_lines = [f"| `a` | `{r['input']}` | {r['S1']:.3f} | ± {r['S1_conf']:.3f} | {r['ST']:.3f} | ± {r['ST_conf']:.3f} |"
                   for r in raw]
    assert "## Sobol indices\n\n| case | input | S1 | S1_conf | ST | ST_conf |\n|---|---|---|---|---|---|\n" + "\n".join(
        table_lines) + "\n\n![Sobol indices](sobol.png)\n\n## What the indices say\n\n" + "\n".join(
        sensitivity.findings([{"case": "a", **r} for r in raw])) + "\n" in text
    log_lines = "\n".join(f"| `a` | `{r['input']}` | {r['S1']:.3f} | ± {r['S1_conf']:.3f} | {r['ST']:.3f} | ± "
                          f"{r['ST_conf']:.3f} |" for r in logs)
    assert "## Sobol indices of log rms_rad\n\n" in text and log_lines + "\n\n![Sobol indices of the log](sobol_log.png)\n\n" in text
    assert text.endswith("## `rms_rad` per case over the samples\n\n" + generic.stats_section(table, ["a"], "rms_rad")[0] + "\n")
    assert "## Failed runs" not in text and "\n\n- `a`: driven by" in text


def test_summarise_reads_the_stored_sweep_and_orders_its_cases_as_the_spec_defines_them(tmp_path):
    """Cases in the order the spec defines them (pd_true before pd_lin, not alphabetical) in the
    table and in the failed-run list; the output directory made with its parents."""
    short_scenario(tmp_path, t_end=0.3)
    text = _text(top='name = "ord"\non_invariant = "fail"', design='kind = "grid"',
                 axes='[[axes]]\npath = "friction.Fc"\nvalues = [0.2, 0.5]\n').replace(
        'cases = ["pd_true"]', 'cases = ["pd_lin", "pd_true"]')
    (tmp_path / "spec.toml").write_text(text)
    out = tmp_path / "a" / "b" / "out"
    sweep(tmp_path / "spec.toml", out)
    summary = summarise(out)
    assert summary == out / "summary.md"
    body = summary.read_text()
    assert body.startswith("# Sweep `ord`\n") and "4 runs stored, 2 failed, 0 diverged" in body
    assert body.index("| `pd_true` | 2 | 1 | 1 |") < body.index("| `pd_lin` | 2 | 1 | 1 |")  # the scenario's order
    assert body.index("- sample 1, `pd_true` (") < body.index("- sample 1, `pd_lin` (")
    assert (out / "ecdf.png").is_file()


def test_a_sampled_run_is_the_sampled_loop_of_its_scenario_with_the_run_seed(tmp_path):
    """A scenario with [sampling] (here through the draw) runs simulate_scenario_case, its noise
    seeded with the run's seed: the same metrics as a hand-built scenario with sampling.seed = seed."""
    from frictionlab import scenario as scen
    from frictionlab.sampled.loop import simulate_scenario_case

    short_scenario(tmp_path, t_end=0.2)
    spec = parse(_text(axes='[[axes]]\npath = "friction.Fc"\nvalues = [0.22]\n').replace('"pd_true"', '"pd_lin"'),
                 base_dir=tmp_path)  # pd_lin: the observer reads the noisy position (pd_true the true one)
    ctx = planning.context(spec)
    row = {**plan(spec)[0], "overrides": json.dumps({"sampling.noise_std": 1e-4, "sampling.Ts": 1e-3})}
    metrics, res, why = simulate_row(ctx, row)
    assert why == "" and res is not None
    sc = scen.parse_data(scenario_data(ctx, json.loads(row["overrides"]), row["seed"]))
    assert sc.sampling.seed == row["seed"] and sc.sampling.Ts == 1e-3
    ref = simulate_scenario_case(sc, sc.case("pd_lin"))
    assert {k: metrics[k] for k in METRICS[:-1]} == {k: ref.metrics[k] for k in METRICS[:-1]}
    other = simulate_row(ctx, {**row, "seed": row["seed"] + 1})[0]
    assert other["rms_rad"] != metrics["rms_rad"]  # the noise follows the run's seed


def test_a_run_beyond_the_divergence_bound_is_a_diverged_row_on_either_path(tmp_path):
    """The linear observer with l1 = l2 = 1 runs away (s^3 + s^2 + s + 1000 has roots with real
    part +4.5): the metrics-only path names the same divergence as the time-series run."""
    short_scenario(tmp_path, t_end=5.0)
    spec = parse(_text(design='kind = "grid"', axes='[[axes]]\npath = "observers.linear.l1"\nvalues = [1.0]\n'
                       '[[axes]]\npath = "observers.linear.l2"\nvalues = [1.0]\n').replace('"pd_true"', '"pd_lin"'),
                 base_dir=tmp_path)
    ctx, (row,) = planning.context(spec), plan(spec)
    fast, _, why = simulate_row(ctx, row)
    full, res, why_full = simulate_row(ctx, row, series=True)
    assert why.startswith("diverged: max|e| = ") and why == why_full == res.divergence()
    out = run_row(ctx, row)
    assert (out["status"], out["error"]) == ("diverged", why) and out["max_abs_error_rad"] == fast["max_abs_error_rad"] > 100


def test_an_absolute_scenario_path_is_read_as_given(tmp_path):
    (tmp_path / "elsewhere").mkdir()
    base = short_scenario(tmp_path / "elsewhere")
    spec = parse(_text().replace('"short.toml"', json.dumps(str(base))), base_dir=tmp_path / "nowhere")
    assert spec.scenario == str(base) and spec.scenario_text == base.read_text()


def test_a_damaged_batch_is_quarantined_under_a_new_name_when_its_name_is_taken(tmp_path):
    spec = _parse(tmp_path)
    rows = plan(spec)
    out = tmp_path / "o"
    with store_mod.Store(out, spec.to_dict()) as st:
        st.write_plan(rows, store_mod.schema(["friction.Fc"], rows))
    (out / "quarantine").mkdir()
    (out / "quarantine" / "part-9.parquet").write_text("older")
    (out / "runs" / "part-9.parquet").write_bytes(b"junk")
    with pytest.warns(DataWarning, match=r"batch part-9\.parquet is damaged or foreign \(not listed in manifest\.json\): "
                                         r"moved to '.*/quarantine/part-9-[0-9a-f]{8}\.parquet'; its runs run again"):
        with store_mod.Store(out, spec.to_dict()) as st:
            st.write_plan(rows, store_mod.schema(["friction.Fc"], rows))
    assert (out / "quarantine" / "part-9.parquet").read_text() == "older"
    assert len(list((out / "quarantine").iterdir())) == 2 and not list((out / "runs").iterdir())
    executors.Dask("tcp://h:1").close()  # nothing to release: the client lives inside run()


def test_spec_level_cases_become_the_exact_tables_of_a_runs_scenario(tmp_path):
    """[model_based] (the lugre observer with k, a linear PD with feedforward and rejection, the
    nominal friction and m), [define] by name (no observer: "none"), an inline controller taking
    kp, kd from the run's (overridden) npd table and knowing the true plant (no m pinned), and
    inline observer and controller tables knowing the nominal m."""
    short_scenario(tmp_path)
    spec = parse('scenario = "short.toml"\n[design]\ndraws = 2\n' + FC_AXIS + "[model_based.mb]\nk = 3.0\n"
                 '[define.d]\ncontroller = "pd"\n[define.g]\ncontroller = {kind = "pd"}\ngains_of = "npd"\nknows = "true"\n'
                 '[define.h]\ncontroller = {kind = "pd"}\nobserver = {kind = "eso", l1 = 1.0, l2 = 2.0, l3 = 3.0}\n'
                 'rejection = true\n', base_dir=tmp_path)
    data = scenario_data(planning.context(spec), {"controllers.npd.kp": 3.0}, seed=1)
    assert data["cases"][-4:] == [{"name": "mb", "rejection": True, "observer": "_mb", "controller": "_mb"},
                                  {"name": "d", "rejection": False, "observer": "none", "controller": "pd"},
                                  {"name": "g", "rejection": False, "observer": "none", "controller": "_g"},
                                  {"name": "h", "rejection": True, "observer": "_h", "controller": "_h"}]
    assert data["observers"]["_mb"] == {"sigma0": 280.0, "sigma1": 1.0, "sigma2": 0.0, "Fc": 0.22, "Fs": 0.39,
                                        "vs": 0.1, "kind": "lugre", "k": 3.0}
    assert data["observers"]["_h"] == {"m": 0.0025, "kind": "eso", "l1": 1.0, "l2": 2.0, "l3": 3.0}
    assert data["controllers"]["_mb"] == {"m": 0.0025, "kind": "pd", "a": 1.0, "feedforward": True, "kp": 2.0, "kd": 0.015}
    assert data["controllers"]["_g"] == {"kind": "pd", "kp": 3.0, "kd": 0.015}
    assert data["controllers"]["_h"] == {"m": 0.0025, "kind": "pd"}
    assert spec.model_based[0] == spec_mod.ModelBased("mb", k=3.0)
    assert dataclasses.asdict(spec_mod.ModelBased("x")) == {"name": "x", "parameters": "nominal", "controller": "pd",
                                                            "k": 1.0, "feedforward": True}


def test_spec_defaults_when_keys_are_left_out(tmp_path):
    short_scenario(tmp_path)
    spec = parse('scenario = "short.toml"\n[design]\ndraws = 2\n' + FC_AXIS, base_dir=tmp_path)
    assert (spec.name, spec.description, spec.design, spec.seed, spec.pin_nominal, spec.on_invariant) == (
        "sweep", "", "lhs", 0, True, "clip")
    assert (spec.trajectories, spec.model_based, spec.defined, spec.summary) == ((), (), (), {"kind": "table"})
    assert parse(FC_AXIS.join(["[design]\ndraws = 2\n", ""])).scenario == "paper"
    over = parse('scenario = "short.toml"\n[design]\ndraws = 2\nseed = 4\n' + FC_AXIS, base_dir=tmp_path, draws=8, seed=6)
    assert (over.draws, over.seed) == (8, 6)
    bare = spec_mod.SweepSpec(name="n", description="", scenario="s", scenario_text="", cases=("a",), available=("a",),
                              axes=(), design="lhs", draws=1, seed=0)
    assert (bare.pin_nominal, bare.on_invariant, bare.summary, bare.model_based, bare.defined, bare.trajectories,
            bare.source) == (True, "clip", {"kind": "table"}, (), (), (), "")
    ax = Axis("p", 1.0)
    assert (ax.values, ax.lo, ax.hi, ax.distribution, ax.levels, ax.integer, ax.scales) == (
        None, None, None, "uniform", None, False, ())
    ints = _parse(tmp_path, axes='[[axes]]\npath = "tolerances.max_num_steps"\nabsolute = [1000, 5000]\n' + FC_AXIS)
    assert [a.integer for a in ints.axes] == [True, False]
    assert all(type(r["tolerances.max_num_steps"]) is int and 1000 <= r["tolerances.max_num_steps"] <= 5000
               for r in plan(ints))


def test_manifest_records_versions_format_and_creation_time_and_plan_columns(tmp_path):
    import casadi
    import scipy

    import frictionlab

    spec = _parse(tmp_path)
    rows = plan(spec)
    out = tmp_path / "o"
    out.mkdir()
    (out / ".lock").write_text("")
    (out / ".tmp").mkdir()  # what a writer killed before its manifest leaves: not "foreign"
    with store_mod.Store(out, spec.to_dict()) as st:
        st.write_plan(rows, store_mod.schema(["friction.Fc"], rows))
    m = store_mod.read_manifest(out)
    assert m["versions"] == {"frictionlab": frictionlab.__version__, "python": __import__("platform").python_version(),
                             "casadi": casadi.__version__, "numpy": np.__version__, "scipy": scipy.__version__,
                             "pyarrow": pa.__version__, "pandas": pd.__version__}
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", m["created_utc"]) and m["batches"] == {}
    plan_table = pq.read_table(out / "plan.parquet")
    assert plan_table.schema.names == ["run_id", "sample_id", "case", "friction.Fc", "seed", "adjusted", "overrides"]
    assert [plan_table.schema.field(n).type for n in ("seed", "adjusted", "overrides")] == [pa.int64(), pa.string(),
                                                                                          pa.string()]
    pq.write_table(pa.table({"x": [1]}), out / "plan.parquet")  # not this spec's plan
    with pytest.warns(DataWarning, match=re.escape(f"{str(out / 'plan.parquet')!r} is damaged or not this spec's plan: "
                                                   f"written again")) as record:
        with store_mod.Store(out, spec.to_dict()) as st:
            st.write_plan(rows, store_mod.schema(["friction.Fc"], rows))
    assert len(record) == 1
    # attributed to write_plan's caller; in mutmut's tree each function is wrapped in a
    # trampoline whose frames sit between the two, so the stack level cannot be checked there
    if not hasattr(store_mod, "_mutmut_mutated"):
        assert record[0].filename == __file__
    assert store_mod.plan_ids(out) == {r["run_id"] for r in rows}
    # the manifest as written: indented JSON with sorted keys
    assert (out / "manifest.json").read_text() == json.dumps(m, indent=1, sort_keys=True)


def test_scan_without_a_schema_holds_later_batches_to_the_first_sound_ones():
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        runs = Path(d)
        _batch(runs / "part-1.parquet", ["a"], x=[1])
        _batch(runs / "part-2.parquet", ["b"], y=[1])
        _batch(runs / "part-3.parquet", ["c"], x=[2])
        sound, bad = store_mod.scan(runs)
        assert [p.name for p, _ in sound] == ["part-1.parquet", "part-3.parquet"]
        assert [(p.name, w) for p, w in bad] == [("part-2.parquet", "its columns are not this sweep's")]


def test_an_unkept_pool_shuts_its_workers_down_after_each_run():
    pool = executors.Pool(1, fn=len)
    assert list(pool.run([[1, 2, 3]])) == [(0, 3)] and pool._ex is None and pool.restarts == 0


def test_sweep_table_plot_draws_the_metric_and_kind_asked_for_on_the_given_axes(tmp_path):
    from frictionlab.plotting import plt

    runs = tmp_path / "runs"
    runs.mkdir()
    _batch(runs / "part-1.parquet", ["a0", "a1", "b0"], sample_id=[0, 1, 0], case=["a", "a", "b"],
           status=["ok", "ok", "ok"], rms_rad=[1.0, 2.0, 3.0], max_abs_error_rad=[4.0, 5.0, 6.0])
    t = read(tmp_path)
    fig, ax = t.plot()
    try:
        assert ax.get_xlabel() == "rms_rad" and [list(ln.get_xdata()) for ln in ax.lines] == [[1.0, 2.0], [3.0]]
    finally:
        plt.close(fig)
    fig, given = plt.subplots()
    try:
        assert t.plot("max_abs_error_rad", kind="box", ax=given) == (fig, given)
        assert given.get_xlabel() == "max_abs_error_rad (whiskers: p1-p99)"
    finally:
        plt.close(fig)


# ---------------------------------------------------------------- the Dask executor's resubmits


@pytest.fixture(scope="module")
def inproc_cluster():
    """A dask scheduler and one single-threaded worker in this process (inproc transport, ~1 s; its
    HTTP server on a free port)."""
    skip_in_mutmut_worker("the Dask executor on an in-process cluster")
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as cl:
        yield cl.scheduler_address


def _flaky(folder):
    """A batch function that loses its worker (an OSError, as a dropped connection) on its first
    ``job`` attempts and then returns [job, attempt]; the attempts are counted in files."""
    def flaky(job):
        from distributed import get_worker

        with open(folder / "keys", "a") as fh:
            fh.write(get_worker().get_current_task() + "\n")
        path = folder / str(job)
        n = int(path.read_text()) if path.exists() else 0
        path.write_text(str(n + 1))
        if n < job:
            raise OSError(f"lost {job}")
        return [job, n]
    return flaky


def test_dask_resubmits_a_lost_batch_up_to_max_resubmits_times(inproc_cluster, tmp_path):
    (tmp_path / "a").mkdir()
    ex = executors.Dask(inproc_cluster, fn=_flaky(tmp_path / "a"))
    assert sorted(ex.run([0, 1, 2, 3])) == [(0, [0, 0]), (1, [1, 1]), (2, [2, 2]), (3, [3, 3])]
    assert ex.requeued == 0 + 1 + 2 + 3
    keys = (tmp_path / "a" / "keys").read_text().split()
    assert sorted(re.fullmatch(r"frictionlab-sweep-[0-9a-f]{12}-(\d)-try(\d)", k).groups() for k in keys) == [
        (str(i), str(t)) for i in range(4) for t in range(i + 1)]  # a new key per try
    (tmp_path / "b").mkdir()
    two = executors.Dask(inproc_cluster, fn=_flaky(tmp_path / "b"), max_resubmits=2)
    assert list(two.run([2])) == [(0, [2, 2])] and two.requeued == 2  # the second resubmit is the last allowed
    with pytest.raises(OSError, match="^lost 3$"):
        list(two.run([3]))
    assert two.requeued == 2 + 2


def _cancel_self(job):
    """Cancel this task's future for every client (as a cluster that drops a batch): the future
    ends "cancelled", with no exception to raise."""
    import time

    from distributed import Future, get_client, get_worker

    client = get_client()  # the worker's client: the process default only while the in-process cluster lives
    client.cancel([Future(get_worker().get_current_task(), client=client)], force=True)
    time.sleep(0.2)
    return [job]


@pytest.mark.parametrize("max_resubmits", [0, 1])
def test_dask_names_a_batch_the_cluster_dropped_on_every_try(inproc_cluster, max_resubmits):
    ex = executors.Dask(inproc_cluster, fn=_cancel_self, max_resubmits=max_resubmits)
    with pytest.raises(RuntimeError, match=re.escape(f"sweep: batch 0 ended 'cancelled' on the cluster "
                                                     f"{max_resubmits + 1} times")):
        list(ex.run([7]))
    assert ex.requeued == max_resubmits


def test_defaults_of_the_batch_size_the_analysis_and_the_robustness_options():
    assert engine.batch_size(1000, 1) == 20 and engine.batch_size(10**6, 64) == 20
    _, _, y = _saltelli_table()
    assert sobol.analyse_matrix(["p", "q"], y, seed=4) == sobol.analyse_matrix(["p", "q"], y, num_resamples=1000, seed=4)
    assert robustness.OPTIONS == {"metric": "rms_rad", "baseline": "mb_nominal", "oracle": "mb_true", "runaway": 1.0}
    assert generic.OPTIONS == {"metric": "rms_rad"}


def test_robustness_summary_of_the_oracle_alone_has_no_figure_limits_or_note(tmp_path, monkeypatch):
    from frictionlab import plotting

    limits = []
    real = plotting.plot_sweep
    monkeypatch.setattr(plotting, "plot_sweep", lambda *a, **k: limits.append(k["limits"]) or real(*a, **k))
    table = _robust()
    text = robustness.summarise(table[table["case"] == "mb_true"], _sspec(["mb_true"]), tmp_path,
                                robustness.OPTIONS).read_text()
    assert limits == [None, None] and "The figures show" not in text
    assert "\n\n![ECDF](robustness_ecdf.png)\n\n![box](robustness_box.png)\n\n## Which drift" in text


def test_pinning_gives_a_model_knowing_observer_the_nominal_friction_not_the_draw(tmp_path):
    path = short_scenario(tmp_path)
    path.write_text(path.read_text() + '\n[observers.lg]\nkind = "lugre"\nk = 2.0\n')
    spec = parse(_text(), base_dir=tmp_path)
    ctx = planning.context(spec)
    data = scenario_data(ctx, {"friction.Fc": 0.3}, seed=0)
    assert data["observers"]["lg"] == {"kind": "lugre", "k": 2.0, "sigma0": 280.0, "sigma1": 1.0, "sigma2": 0.0,
                                       "Fc": 0.22, "Fs": 0.39, "vs": 0.1}
    assert scenario_data({**ctx, "pin_nominal": False}, {"friction.Fc": 0.3}, seed=0)["observers"]["lg"] == {
        "kind": "lugre", "k": 2.0}


def test_sweep_by_path_passes_draws_seed_and_cases_to_the_spec(tmp_path):
    short_scenario(tmp_path, t_end=0.3)
    (tmp_path / "spec.toml").write_text(_text().replace('cases = ["pd_true"]', 'cases = ["pd_true", "pd_lin"]'))
    table = sweep(tmp_path / "spec.toml", tmp_path / "o", draws=1, seed=5, cases=["pd_lin"])
    assert list(table["case"]) == ["pd_lin"] and list(table["seed"]) == [planning.run_seed(5, 0)]
    assert store_mod.read_manifest(tmp_path / "o")["spec"]["draws"] == 1


def test_a_sweep_on_a_cluster_sizes_its_batches_for_two_workers(inproc_cluster, tmp_path):
    """9 runs on a scheduler: batches of batch_size(9, 2) = 2 runs (5 files), the same rows as serial."""
    short_scenario(tmp_path, t_end=0.3)
    spec = parse(_text(design='kind = "grid"', axes='[[axes]]\npath = "friction.Fc"\nabsolute = [0.1, 0.3]\n'
                                                    'levels = 9\n'), base_dir=tmp_path)
    table = sweep(spec, tmp_path / "d", scheduler=inproc_cluster)
    assert table.attrs["sweep"]["executor"] == f"dask ({inproc_cluster})"
    assert len(list((tmp_path / "d" / "runs").iterdir())) == 5
    serial = sweep(spec, tmp_path / "s")
    cols = ["run_id", "status", *METRICS[:-1]]
    pd.testing.assert_frame_equal(table[cols], serial[cols])
