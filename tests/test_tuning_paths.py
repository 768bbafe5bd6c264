"""Broad behaviour of src/frictionlab/tuning, function by function, on tiny problems: the space's
paths, bounds and bandwidth maps against hand computations, the constraints against polynomial
arithmetic, the search drivers on cheap objectives (their evaluation counts and outcomes), the
population's scoring and penalties, the grid, the draws and seeds, the TOML writer, the held-out
runs, the frontier and report records, the evaluator's counters, Ipopt's multi-start on a
quadratic, and the exact numbers of every message.

Tolerances: values built from the same float operations as the code are compared exactly or to
1e-12 relative (reassociation only); optimiser results to the optimiser's own tolerance.
"""

import dataclasses
import importlib
import json
import math
import re
import tomllib

import casadi as ca
import numpy as np
import pytest
from conftest import Stopped, shared_scope, stop_at

from frictionlab import scenario
from frictionlab.errors import ConfigError, IntegrationError
from frictionlab.tuning import constraints as cons
from frictionlab.tuning import draws, grid, noise, noisy, search, toml_out, validate
from frictionlab.tuning import optimise as op
from frictionlab.tuning import space as sp

CASE = "npd_nl_rej"
#: The module (the package exports ``tune``, the function, under the same name).
tune_mod = importlib.import_module("frictionlab.tuning.tune")
#: The paper preset plus a case of other kinds: the LuGre observer (tunable k) and a PID.
MIXED = ('\n[observers.mb]\nkind = "lugre"\nk = 500.0\n'
         '\n[controllers.pi]\nkind = "pid"\nkp = 0.5\nki = 0.0\nkd = 0.015\n'
         '\n[[cases]]\nname = "mb"\nobserver = "mb"\ncontroller = "pi"\n')
ALLOWED = ("['observers.nonlinear.l1', 'observers.nonlinear.l2', 'observers.nonlinear.l3', 'observers.nonlinear.a', "
           "'observers.nonlinear.eps', 'controllers.npd.kp', 'controllers.npd.kd', 'controllers.npd.a', "
           "'controllers.npd.eps']")


@pytest.fixture(scope=shared_scope("module"))   # function-scoped under mutmut, as `paper`
def raw(paper):
    return tomllib.loads(paper.source)


@pytest.fixture(scope=shared_scope("module"))   # function-scoped under mutmut, as `paper`
def mixed():
    return scenario.parse(scenario.preset_text("paper") + MIXED)


def _space(paper, params=None, *, bandwidth=False, case=CASE):
    return sp.make_space(tomllib.loads(paper.source), paper.case(case), case, params, bandwidth=bandwidth)


def _vec(dm) -> np.ndarray:
    return np.asarray(ca.DM(dm)).ravel()


# --- space: paths -----------------------------------------------------------------------------

def test_tunable_fields_are_the_bounds_keys_in_parameter_order(paper, mixed):
    case = paper.case(CASE)
    assert sp.tunable(None) == ()
    assert sp.tunable(case.observer) == ("l1", "l2", "l3", "a", "eps")
    assert sp.tunable(case.controller) == ("kp", "kd", "a", "eps")
    mb = mixed.case("mb")
    assert sp.tunable(mb.observer) == ("k",) and sp.tunable(mb.controller) == ("kp", "ki", "kd")


def test_case_keys_read_the_raw_cases(raw):
    assert sp.case_keys(raw, CASE) == ("nonlinear", "npd")
    assert sp.case_keys(raw, "pd_true") == (None, "pd")
    assert sp.case_keys({"cases": [{"name": "x", "controller": "c"}]}, "x") == (None, "c")   # no observer key
    names = ", ".join(c["name"] for c in raw["cases"])
    with pytest.raises(ConfigError, match=re.escape(f"--case = 'zz' is not in the scenario; available: {names}")):
        sp.case_keys(raw, "zz")
    with pytest.raises(ConfigError, match=r"--case = 'zz' is not in the scenario; available: $"):
        sp.case_keys({}, "zz")


def test_default_paths_per_kind(paper, mixed):
    assert sp.default_paths(paper.case(CASE)) == ["l1", "l2", "l3", "kp", "kd"]
    assert sp.default_paths(paper.case("pd_true")) == ["kp", "kd"]
    assert sp.default_paths(mixed.case("mb")) == ["k", "kp", "ki", "kd"]
    raw = tomllib.loads(mixed.source)
    assert sp.parse_paths(None, raw, mixed.case("mb"), "mb") == [
        "observers.mb.k", "controllers.pi.kp", "controllers.pi.ki", "controllers.pi.kd"]
    assert sp.parse_paths(None, raw, paper.case("pd_true"), "pd_true") == ["controllers.pd.kp", "controllers.pd.kd"]


def test_parse_paths_strips_blanks_and_keeps_the_order(paper, raw):
    got = sp.parse_paths(" controllers.npd.kd , observers.nonlinear.eps,,", raw, paper.case(CASE), CASE)
    assert got == ["controllers.npd.kd", "observers.nonlinear.eps"]


@pytest.mark.parametrize("text, message", [
    (" , ", f"--params = ' , ' is invalid: give comma-separated dotted paths, allowed: {ALLOWED}"),
    ("observers.l1", f"--params: 'observers.l1' is not a parameter path (table.key.field); allowed: {ALLOWED}"),
    ("a.b.c.d", f"--params: 'a.b.c.d' is not a parameter path (table.key.field); allowed: {ALLOWED}"),
    ("observers.nonlinear.m", "--params: 'observers.nonlinear.m' cannot be tuned (the inertia the law assumes is a "
                              f"plant property, not a gain); allowed: {ALLOWED}"),
    ("controllers.npd.feedforward", "--params: 'controllers.npd.feedforward' cannot be tuned (a structural switch "
                                    f"(true/false), not a gain); allowed: {ALLOWED}"),
    ("foo.npd.m", f"--params: unknown parameter path 'foo.npd.m'; allowed: {ALLOWED}"),
    ("observers.missing.l1", f"--params: unknown parameter path 'observers.missing.l1'; allowed: {ALLOWED}"),
    ("controllers.pd.kp", f"--params: 'controllers.pd.kp' is not used by case 'npd_nl_rej'; allowed: {ALLOWED}"),
    ("observers.linear.l1", f"--params: 'observers.linear.l1' is not used by case 'npd_nl_rej'; allowed: {ALLOWED}"),
    ("observers.nonlinear.zeta", f"--params: unknown parameter path 'observers.nonlinear.zeta'; allowed: {ALLOWED}"),
    ("controllers.npd.kp, controllers.npd.kp", "--params = 'controllers.npd.kp, controllers.npd.kp' names a "
                                               "parameter twice"),
])
def test_parse_paths_messages(paper, raw, text, message):
    with pytest.raises(ConfigError, match="^" + re.escape(message) + "$"):
        sp.parse_paths(text, raw, paper.case(CASE), CASE)


@pytest.mark.parametrize("table", ["plant", "friction", "reference", "actuator", "horizon", "tolerances", "sampling"])
def test_parse_paths_names_the_table_that_is_not_a_gain(paper, raw, table):
    with pytest.raises(ConfigError, match="^" + re.escape(
            f"--params: '{table}.x.m' cannot be tuned (a property of the {table}, not a gain); allowed: {ALLOWED}")):
        sp.parse_paths(f"{table}.x.m", raw, paper.case(CASE), CASE)


def test_parse_paths_without_an_observer_allows_only_the_controller(paper, raw):
    with pytest.raises(ConfigError, match=re.escape(
            "--params: 'observers.nonlinear.l1' is not used by case 'pd_true'; allowed: ['controllers.pd.kp', "
            "'controllers.pd.kd', 'controllers.pd.a', 'controllers.pd.eps']")):
        sp.parse_paths("observers.nonlinear.l1", raw, paper.case("pd_true"), "pd_true")


# --- space: values, bounds and the bandwidth maps -----------------------------------------------

def test_bounds_are_the_start_times_and_over_100_within_the_absolute_limits(paper, mixed):
    s = _space(paper, "observers.nonlinear.l1,observers.nonlinear.a,controllers.npd.eps")
    assert s.names == ("observers.nonlinear.l1", "observers.nonlinear.a", "controllers.npd.eps")
    assert s.start == (5.0, 1 / 3, 0.01) and (s.observer_key, s.controller_key, s.bandwidth) == ("nonlinear", "npd", False)
    assert s.lower == (np.log(0.05), np.log(0.1), np.log(1e-4))      # a: max(1/300, 0.1); eps: max(1e-4, 1e-5)
    assert s.upper == (np.log(500.0), np.log(1.0), np.log(0.5))      # a: min(100/3, 1); eps: min(1, 0.5)
    np.testing.assert_array_equal(s.theta0, np.log([5.0, 1 / 3, 0.01]))
    m = sp.make_space(tomllib.loads(mixed.source), mixed.case("mb"), "mb", "observers.mb.k,controllers.pi.kp",
                      bandwidth=False)
    assert m.lower == (np.log(5.0), np.log(0.01)) and m.upper == (np.log(1e4), np.log(50.0))   # k <= 1e4, kp >= 0.01


def test_a_gain_at_zero_cannot_be_tuned(mixed):
    with pytest.raises(ConfigError, match="^" + re.escape(
            "--params: 'controllers.pi.ki' = 0.0 cannot be tuned: the tuner works on log(value), so the scenario's "
            "value must be > 0") + "$"):
        sp.make_space(tomllib.loads(mixed.source), mixed.case("mb"), "mb", "controllers.pi.ki", bandwidth=False)


def test_current_value_reads_the_kind_of_the_table(paper):
    case = paper.case(CASE)
    assert sp.current_value(case, "observers.nonlinear.l3") == 1000.0
    assert sp.current_value(case, "controllers.npd.kd") == 0.015


def test_bandwidth_start_and_candidates_by_hand(paper):
    case = paper.case(CASE)
    kp, kd, a, eps, m = 2.0, 0.015, 1 / 3, 0.01, 0.0025
    wc_p, wc_d = math.sqrt(kp * eps ** (a - 1) / m), kd / (2 * m)
    wo_1, wo_2, wo_3 = 5.0 / 3, math.sqrt(500.0 / 3), 1000.0 ** (1 / 3)
    wo, wc = (wo_1 * wo_2 * wo_3) ** (1 / 3), math.sqrt(wc_p * wc_d)
    assert sp.bandwidth_start(case) == pytest.approx([wo, wc], rel=1e-12)
    want = [[o, c] for o in (wo_1, wo_2, wo_3, wo) for c in (wc_p, wc_d, wc)]
    np.testing.assert_allclose(sp.bandwidth_candidates(case), want, rtol=1e-12)
    pd = paper.case("pd_true")           # a = 1, no observer
    wcs = [math.sqrt(2.0 / m), 3.0, math.sqrt(math.sqrt(2.0 / m) * 3.0)]
    assert sp.bandwidth_start(pd) == pytest.approx([wcs[2]], rel=1e-12)
    np.testing.assert_allclose(sp.bandwidth_candidates(pd), [[w] for w in wcs], rtol=1e-12)
    no_kd = dataclasses.replace(pd, controller=dataclasses.replace(pd.controller, kd=0.0))
    assert sp.bandwidth_candidates(no_kd) == [[math.sqrt(2.0 / m)], [0.0]]   # kd/(2m) = 0 is no candidate
    slow = dataclasses.replace(pd, controller=dataclasses.replace(pd.controller, kd=0.004))
    assert [w[0] for w in sp.bandwidth_candidates(slow)][:2] == pytest.approx([math.sqrt(2.0 / m), 0.8], rel=1e-12)


def test_bandwidth_applies_to_the_eso_and_pd_kinds_only(paper, mixed):
    assert sp.bandwidth_applies(paper.case(CASE)) and sp.bandwidth_applies(paper.case("pd_true"))
    mb = mixed.case("mb")
    assert not sp.bandwidth_applies(mb)
    assert not sp.bandwidth_applies(dataclasses.replace(mb, observer=paper.case(CASE).observer))   # ESO + PID
    assert not sp.bandwidth_applies(dataclasses.replace(paper.case(CASE), observer=mb.observer))   # lugre + NPD


def test_bandwidth_space_and_its_refusals(paper, mixed):
    s = _space(paper, bandwidth=True)
    w = sp.bandwidth_start(paper.case(CASE))
    assert s.names == ("bandwidth.w_o", "bandwidth.w_c") and s.start == tuple(w) and s.bandwidth
    assert s.lower == (np.log(w[0] / 100), np.log(w[1] / 100)) and s.upper == (np.log(w[0] * 100), np.log(w[1] * 100))
    one = _space(paper, bandwidth=True, case="pd_true")
    assert one.names == ("bandwidth.w_c",) and one.observer_key is None and len(one.lower) == 1
    with pytest.raises(ConfigError, match=r"^--bandwidth tunes \(w_o, w_c\) and cannot be combined with --params$"):
        _space(paper, "controllers.npd.kp", bandwidth=True)
    with pytest.raises(ConfigError, match="^" + re.escape(
            "--bandwidth: case 'mb': Gao's bandwidths apply to the eso observer and the pd/npd controller kinds only; "
            "tune this case's gains with --params") + "$"):
        sp.make_space(tomllib.loads(mixed.source), mixed.case("mb"), "mb", None, bandwidth=True)


def test_loop_gains_place_gaos_poles_and_keep_the_rest(paper):
    case = paper.case(CASE)
    s = _space(paper, bandwidth=True)
    wo, wc = 40.0, 25.0
    po, pc = sp.loop_gains(s, case, ca.DM(np.log([wo, wc])))
    a, eps, m = 1 / 3, 0.01, 0.0025
    np.testing.assert_allclose(_vec(po), [3 * wo, 3 * wo**2, wo**3, a, eps, m], rtol=1e-12)
    np.testing.assert_allclose(_vec(pc), [m * wc**2 * eps ** (1 - a), 2 * m * wc, a, eps, m, 1.0, 1.0], rtol=1e-12)
    po, pc = sp.loop_gains(_space(paper, bandwidth=True, case="pd_true"), paper.case("pd_true"), ca.DM([np.log(wc)]))
    assert _vec(po).size == 0
    np.testing.assert_allclose(_vec(pc), [m * wc**2, 2 * m * wc, 1.0, 0.01, m, 0.0, 0.0], rtol=1e-12)
    g = _space(paper, "observers.nonlinear.l2,controllers.npd.a")
    po, pc = sp.loop_gains(g, case, ca.DM(np.log([7.0, 0.5])))
    np.testing.assert_allclose(_vec(po), [5.0, 7.0, 1000.0, a, eps, m], rtol=1e-12)
    np.testing.assert_allclose(_vec(pc), [2.0, 0.015, 0.5, eps, m, 1.0, 1.0], rtol=1e-12)


def test_apply_and_changed_entries(paper):
    case = paper.case(CASE)
    g = _space(paper, "controllers.npd.kp,observers.nonlinear.l1")
    new = sp.apply(case, g, np.log([2.0, 6.0]))          # kp unchanged, l1 changed
    assert new.controller.kp == pytest.approx(2.0, rel=1e-15) and new.observer.l1 == pytest.approx(6.0, rel=1e-15)
    assert new.observer.l2 == 500.0 and new.controller.feedforward is True and new.name == CASE
    got = sp.changed_entries(case, g, np.log([2.0, 6.0]))
    assert got == pytest.approx({"observers.nonlinear.l1": 6.0, "controllers.npd.kp": 2.0}, rel=1e-15)  # named: kept
    bw = _space(paper, bandwidth=True)
    got = sp.changed_entries(case, bw, np.log([10.0, 20.0]))
    want = {"observers.nonlinear.l1": 30.0, "observers.nonlinear.l2": 300.0, "observers.nonlinear.l3": 1000.0,
            "controllers.npd.kp": 0.0025 * 400 * 0.01 ** (2 / 3), "controllers.npd.kd": 0.1}
    assert list(got) == list(want) and got == pytest.approx(want, rel=1e-12)
    none = sp.apply(paper.case("pd_true"), _space(paper, bandwidth=True, case="pd_true"), [np.log(20.0)])
    assert none.observer is None and none.controller.kd == pytest.approx(0.1, rel=1e-12)
    assert sp.changed_entries(paper.case("pd_true"), _space(paper, bandwidth=True, case="pd_true"), [np.log(20.0)]) \
        == pytest.approx({"controllers.pd.kp": 1.0, "controllers.pd.kd": 0.1}, rel=1e-12)


# --- constraints against polynomial arithmetic --------------------------------------------------

def _shifted(coeffs, sigma):
    """Coefficients of p(w − σ) (numpy's polynomial composition)."""
    return np.poly1d(coeffs)(np.poly1d([1.0, -sigma])).coeffs


def _euler(coeffs, h):
    """Coefficients of h^n·p((z − 1)/h)."""
    return (np.poly1d(coeffs)(np.poly1d([1 / h, -1 / h])) * h ** (len(coeffs) - 1)).coeffs


PO = np.array([6.0, 11.0, 6.0, 0.5, 0.04, 0.0025])      # fal slope 0.04^(-1/2) = 5


def test_characteristic_scales_by_fals_slope():
    assert [float(v) for v in cons.characteristic(PO)] == pytest.approx([30.0, 55.0, 30.0], rel=1e-14)
    assert [float(v) for v in cons.characteristic(PO, slope=1.0)] == [6.0, 11.0, 6.0]
    np.testing.assert_allclose(np.sort(cons.poles(PO).real), np.sort(np.roots([1, 30.0, 55.0, 30.0]).real), rtol=1e-12)


@pytest.mark.parametrize("sigma, slope", [(1.0, None), (0.5, None), (2.0, 1.0), (1.0, 1.0)])
def test_continuous_margin_is_routh_on_the_shifted_cubic(sigma, slope):
    b = np.array([1.0, *[float(v) for v in cons.characteristic(PO, slope)]])
    _, c2, c1, c0 = _shifted(b, sigma)
    want = [c2 / b[1], c1 / b[2], c0 / b[3], (c2 * c1 - c0) / (b[1] * b[2])]
    got = _vec(cons.continuous_margin(PO, sigma, slope) if sigma != 1.0 else cons.continuous_margin(PO, slope=slope))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-13)
    # (s+1)(s+2)(s+3) at σ = 1: a pole on the margin, c0 = 0 exactly
    if slope == 1.0 and sigma == 1.0:
        np.testing.assert_allclose(got, [0.5, 2 / 11, 0.0, 6 / 66], atol=1e-15)


@pytest.mark.parametrize("Ts, factor", [(1e-3, None), (2e-2, 1.5), (0.05, 1.0)])
def test_euler_margin_is_jury_on_the_mapped_cubic(Ts, factor):
    h = Ts * (cons.TS_MARGIN if factor is None else factor)
    _, b2, b1, b0 = _euler([1.0, 30.0, 55.0, 30.0], h)
    jury = b0 * b2 - b1
    want = [1 + b2 + b1 + b0, 1 - b2 + b1 - b0, 1 - b0**2 - jury, 1 - b0**2 + jury]
    got = _vec(cons.euler_margin(PO, Ts) if factor is None else cons.euler_margin(PO, Ts, factor))
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("Ts, factor", [(1e-3, None), (4e-3, 1.0)])
def test_controller_margin_is_jury_on_the_mapped_quadratic(Ts, factor):
    kp, kd, a, eps, m = 2.0, 0.015, 1 / 3, 0.01, 0.0025
    c1, c0 = kd / m, kp * eps ** (a - 1) / m
    h = Ts * (cons.TS_MARGIN if factor is None else factor)
    _, b1, b0 = _euler([1.0, c1, c0], h)
    want = [(1 - b0) / (h * c1), 1 + b0, (1 - b1 + b0) / 4]
    pc = [kp, kd, a, eps, m, 1.0, 1.0]
    got = _vec(cons.controller_margin(pc, Ts) if factor is None else cons.controller_margin(pc, Ts, factor))
    np.testing.assert_allclose(got, want, rtol=1e-10)


def test_observer_constraints_stack_both_slopes_and_the_euler_step():
    without = _vec(cons.observer_constraints(PO, None))
    assert without.size == 8
    np.testing.assert_array_equal(without[:4], _vec(cons.continuous_margin(PO)))
    np.testing.assert_array_equal(without[4:], _vec(cons.continuous_margin(PO, slope=1.0)))
    full = _vec(cons.observer_constraints(PO, 1e-3))
    assert full.size == 12
    np.testing.assert_array_equal(full[8:], _vec(cons.euler_margin(PO, 1e-3)))
    assert (cons.DECAY_MARGIN, cons.TS_MARGIN, cons.VALIDATION_TS) == (1.0, 2.0, 1e-4)


def test_constraint_function_per_kind_and_sample_time(paper, mixed):
    case = paper.case(CASE)
    s = _space(paper)
    assert op.constraint_function(s, case, None).numel_out(0) == 8
    assert op.constraint_function(s, case, 1e-4).numel_out(0) == 15      # 12 observer + 3 controller
    g = op.constraint_function(s, case, 1e-3)
    po, pc = sp.loop_gains(s, case, ca.DM(s.theta0))
    want = np.concatenate([_vec(cons.observer_constraints(po, 1e-3)), _vec(cons.controller_margin(pc, 1e-3))])
    np.testing.assert_allclose(_vec(g(s.theta0)), want, rtol=1e-12)
    pd = paper.case("pd_true")
    assert op.constraint_function(_space(paper, case="pd_true"), pd, 1e-4).numel_out(0) == 3
    assert op.constraint_function(_space(paper, case="pd_true"), pd, None).numel_out(0) == 0
    mb = mixed.case("mb")
    ms = sp.make_space(tomllib.loads(mixed.source), mb, "mb", "observers.mb.k,controllers.pi.kp", bandwidth=False)
    assert op.constraint_function(ms, mb, 1e-4).numel_out(0) == 0         # neither an ESO nor a PD


# --- the TOML writer ----------------------------------------------------------------------------

@pytest.mark.parametrize("value, text", [
    (True, "true"), (False, "false"), (3, "3"), (-7, "-7"), (1.5, "1.5"), (1e-5, "1e-05"), (math.inf, "inf"),
    (-math.inf, "-inf"), (math.nan, "nan"), ('a"b', '"a\\"b"'), ([1, 2.5, "x", True], '[1, 2.5, "x", true]'), ([], "[]"),
])
def test_toml_values(value, text):
    assert toml_out._value(value) == text


def test_toml_value_refuses_a_table():
    with pytest.raises(TypeError, match=r"^cannot write \{'a': 1\} to TOML$"):
        toml_out._value({"a": 1})


def test_dumps_layout():
    data = {"name": "x", "t": {"a": 1, "sub": {"b": 2}}, "arr": [1, 2], "only": {"s": {"c": 3}}, "empty": {},
            "cases": [{"name": "c1"}, {"name": "c2", "k": 0.5}]}
    want = ('# h1\n# h2\nname = "x"\narr = [1, 2]\n\n[t]\na = 1\n\n[t.sub]\nb = 2\n\n[only.s]\nc = 3\n\n[empty]\n'
            '\n[[cases]]\nname = "c1"\n\n[[cases]]\nname = "c2"\nk = 0.5\n')
    assert toml_out.dumps(data, "h1\nh2") == want
    assert toml_out.dumps({"a": 1}) == "a = 1\n"
    assert tomllib.loads(want) == data


def test_tuned_toml_copies_a_shared_table_under_a_fresh_name(paper, mixed):
    text = paper.source + '\n[observers.nonlinear_tuned]\nl1 = 1.0\nl2 = 2.0\nl3 = 3.0\n'
    out = toml_out.tuned_toml(text, CASE, {"observers.nonlinear.l1": 7, "controllers.npd.kd": 0.02}, "head line")
    data = tomllib.loads(out)
    assert out.startswith("# head line\n")
    case = next(c for c in data["cases"] if c["name"] == CASE)
    assert (case["observer"], case["controller"]) == ("nonlinear_tuned2", "npd_tuned")
    assert data["observers"]["nonlinear_tuned2"] == {**data["observers"]["nonlinear"], "l1": 7.0}
    assert data["observers"]["nonlinear"]["l1"] == 5.0 and data["observers"]["nonlinear_tuned"]["l1"] == 1.0
    assert data["controllers"]["npd_tuned"]["kd"] == 0.02 and data["controllers"]["npd"]["kd"] == 0.015
    assert "l1 = 7.0" in out                                     # written as a float
    # a table only the tuned case uses is set in place
    solo = tomllib.loads(toml_out.tuned_toml(mixed.source, "mb", {"observers.mb.k": 20.0}))
    assert solo["observers"]["mb"]["k"] == 20.0 and "mb_tuned" not in solo["observers"]
    assert next(c for c in solo["cases"] if c["name"] == "mb")["observer"] == "mb"
    only_ctrl = tomllib.loads(toml_out.tuned_toml(paper.source, CASE, {"controllers.npd.kd": 0.02}))
    case = next(c for c in only_ctrl["cases"] if c["name"] == CASE)
    assert (case["observer"], case["controller"]) == ("nonlinear", "npd_tuned")
    assert only_ctrl["controllers"]["npd_tuned"]["kd"] == 0.02 and "nonlinear_tuned" not in only_ctrl["observers"]
    with pytest.raises(ConfigError):                              # parsed back: a bad value fails here
        toml_out.tuned_toml(paper.source, CASE, {"observers.nonlinear.l1": -1.0})


def test_fresh_names():
    assert toml_out._fresh({}, "x") == "x"
    assert toml_out._fresh({"x": 1}, "x") == "x2"
    assert toml_out._fresh({"x": 1, "x2": 1, "x3": 1}, "x") == "x4"


# --- draws ---------------------------------------------------------------------------------------

class _Files:
    """Stands in for ``importlib.resources.files(...)``: a text, or an exception on reading."""

    def __init__(self, text):
        self.text = text

    def joinpath(self, *_):
        return self

    def read_text(self):
        if isinstance(self.text, Exception):
            raise self.text
        return self.text


def test_check_count_messages():
    assert draws.check_count(1) == 1
    for bad in (0, -2, True, 2.0, "3"):
        with pytest.raises(ConfigError, match="^" + re.escape(
                f"--robust = {bad!r} is invalid: must be an integer >= 1 (the number of friction draws)") + "$"):
            draws.check_count(bad)
    with pytest.raises(ConfigError, match=r"^number of draws = 0 is invalid"):
        draws.plant_draws(scenario.load("paper").plant, 0, 1)


def test_distribution_reads_the_robustness_preset_and_falls_back(monkeypatch):
    ranges, why = draws.distribution()
    assert ranges == {**{f"friction.{k}": (-0.5, 0.5) for k in ("Fc", "Fs", "sigma0", "sigma1", "vs")},
                      "plant.m": (-0.2, 0.2)}
    assert why == ("the robustness preset's axes: friction.Fc -50%..+50%, friction.Fs -50%..+50%, friction.sigma0 "
                   "-50%..+50%, friction.sigma1 -50%..+50%, friction.vs -50%..+50%, plant.m -20%..+20%")
    default = {f"friction.{k}": (-0.3, 0.3) for k in ("Fc", "Fs", "sigma0", "sigma1", "vs")}
    for exc in (OSError("gone"), ModuleNotFoundError("gone")):
        monkeypatch.setattr(draws.resources, "files", lambda pkg, e=exc: _Files(e))
        assert draws.distribution() == (default, "±30 % on Fc, Fs, σ0, σ1, vs (no robustness preset)")
    text = ('[[axes]]\npath = "controllers.npd.kp"\nrelative = [-0.1, 0.1]\n'
            '[[axes]]\npath = "friction.Fc"\nvalues = [0.2, 0.3]\n')
    monkeypatch.setattr(draws.resources, "files", lambda pkg: _Files(text))
    assert draws.distribution() == (default, "±30 % on Fc, Fs, σ0, σ1, vs (the robustness preset has no friction axes)")
    monkeypatch.setattr(draws.resources, "files", lambda pkg: _Files('[[axes]]\npath = "plant.m"\nrelative = [-0.1, 0.25]\n'))
    assert draws.distribution() == ({"plant.m": (-0.1, 0.25)}, "the robustness preset's axes: plant.m -10%..+25%")


def test_plant_draws_redraw_when_fc_exceeds_fs(paper):
    """Fc × U(1.5, 1.9) against Fs × U(0.8, 1.2): about half the draws have Fc > Fs and are drawn
    again; the accepted ones are the generator's in order (dict order of the ranges)."""
    ranges = {"friction.Fc": (0.5, 0.9), "friction.Fs": (-0.2, 0.2), "plant.m": (-0.1, 0.1)}
    rng, want = np.random.default_rng(7), []
    fr0, m0 = paper.plant.friction, paper.plant.m
    while len(want) < 5:
        r = [rng.uniform(lo, hi) for lo, hi in ranges.values()]
        if fr0.Fc * (1 + r[0]) <= fr0.Fs * (1 + r[1]):
            want.append((fr0.Fc * (1 + r[0]), fr0.Fs * (1 + r[1]), m0 * (1 + r[2])))
    got = draws.plant_draws(paper.plant, 5, 7, ranges)
    assert [(p.friction.Fc, p.friction.Fs, p.m) for p in got] == want
    assert all(p.friction.sigma0 == fr0.sigma0 and p.friction.vs == fr0.vs for p in got)
    assert draws.plant_draws(paper.plant, 3, 2) == draws.plant_draws(paper.plant, 3, 2, draws.distribution()[0])
    same_m = draws.plant_draws(paper.plant, 2, 2, {"friction.Fs": (0.0, 0.1)})
    assert all(p.m == m0 and p.friction.Fc == fr0.Fc and fr0.Fs <= p.friction.Fs <= 1.1 * fr0.Fs for p in same_m)


# --- held-out validation ------------------------------------------------------------------------

def test_held_out_runs_are_the_documented_set(paper):
    from frictionlab.integrate import Horizon
    from frictionlab.model.reference import Sine, Step

    runs = validate.held_out_runs(paper, seed=3, draws=2)
    assert [r["name"] for r in runs] == ["step", "sine_0.5rad_0.2Hz", "sine_0.05rad_1Hz", "friction_draw_0",
                                         "friction_draw_1", "sampled_10kHz_2^16"]
    assert runs[0]["reference"] == Step(amplitude=0.5, t0=0.5, rise=0.2) and runs[0]["horizon"] == Horizon(3.0, 0.001)
    assert runs[1]["reference"] == Sine(amplitude=0.5, frequency=0.2) and runs[1]["horizon"] == Horizon(10.0, 0.001)
    assert runs[2]["reference"] == Sine(amplitude=0.05, frequency=1.0) and runs[2]["horizon"] == Horizon(5.0, 0.001)
    assert [r["plant"] for r in runs[3:5]] == draws.plant_draws(paper.plant, 2, 3 + 10_000)
    assert runs[3]["reference"] == paper.reference and runs[3]["horizon"] == paper.horizon
    assert runs[5] == {"name": "sampled_10kHz_2^16", "reference": paper.reference, "horizon": paper.horizon,
                       "sampled": True}
    assert len(validate.held_out_runs(paper)) == 3 + 4 + 1
    smp = scenario.parse(paper.source + "\n[sampling]\nTs = 1e-3\nseed = 5\n")
    noise_runs = validate.held_out_runs(smp)[8:]
    assert noise_runs == [{"name": f"noise_seed_{s}", "noise_seed": s} for s in range(1_000_005, 1_000_013)]


def test_run_rms_routes_each_kind_of_run(paper, monkeypatch):
    calls = []

    def fake(kind):
        def run(*a, **k):
            calls.append((kind, a, k))
            return type("R", (), {"metrics": {"rms_rad": 0.25}})()
        return run

    monkeypatch.setattr(validate, "simulate", fake("continuous"))
    monkeypatch.setattr(validate, "simulate_sampled", fake("sampled"))
    monkeypatch.setattr(validate, "simulate_scenario_case", fake("scenario"))
    case = paper.case(CASE)
    smp = scenario.parse(paper.source + "\n[sampling]\nTs = 1e-3\nseed = 5\n")
    runs = validate.held_out_runs(smp, draws=1)
    assert [validate.run_rms(smp, case, r) for r in (runs[0], runs[3], runs[4], runs[5])] == [0.25] * 4
    (k0, a0, kw0), (k1, a1, kw1), (k2, a2, kw2), (k3, a3, kw3) = calls
    assert k0 == "continuous" and a0 == (smp.plant, runs[0]["reference"], case)
    assert kw0 == {"horizon": runs[0]["horizon"], "tol": smp.tolerances, "actuator": smp.actuator}
    assert k1 == "continuous" and a1[0] == runs[3]["plant"]
    assert k2 == "sampled" and a2 == (smp.plant, smp.reference, case)
    assert kw2 == {"Ts": 1e-4, "horizon": smp.horizon, "encoder_counts": 65536, "actuator": smp.actuator}
    assert k3 == "scenario" and a3[0].sampling.seed == 1_000_005 and a3[0].sampling.Ts == 1e-3 and a3[1] is case

    def fails(*a, **k):
        raise IntegrationError("x")

    monkeypatch.setattr(validate, "simulate", fails)
    assert math.isnan(validate.run_rms(smp, case, runs[0]))
    monkeypatch.setattr(validate, "simulate_sampled", lambda *a, **k: (_ for _ in ()).throw(ConfigError("y")))
    assert math.isnan(validate.run_rms(smp, case, runs[4]))


def test_validate_pairs_before_and_after_and_passes_the_seed(paper, monkeypatch):
    monkeypatch.setattr(validate, "run_rms", lambda sc, case, run: (case, run["name"]))
    got = validate.validate(paper, "B", "A", seed=2)
    assert list(got) == [r["name"] for r in validate.held_out_runs(paper, seed=2)]
    assert got["step"] == {"before": ("B", "step"), "after": ("A", "step")}
    seen = []
    monkeypatch.setattr(validate, "held_out_runs", lambda sc, seed: seen.append(seed) or [])
    assert validate.validate(paper, "B", "A") == {} and seen == [0]


def test_overfitting_lists_rises_and_failures_but_not_unknown_starts():
    val = {"up": {"before": 1.0, "after": 2.0}, "same": {"before": 1.0, "after": 1.0},
           "down": {"before": 1.0, "after": 0.5}, "start_failed": {"before": math.nan, "after": 5.0},
           "now_fails": {"before": 1.0, "after": math.nan}}
    assert validate.overfitting(val) == ["up", "now_fails"]
    flagged = validate.flag_overfit({"noise_seed_1": {"before": 1.0, "after": 1.0}, "step": {"before": 1, "after": 9}},
                                    1.0 / 1.2 * 1.0000001)
    assert flagged["noise_seed_1"]["overfit"] is False and "overfit" not in flagged["step"]
    assert validate.flag_overfit({"noise_seed_1": {"after": 1.0}}, 1.0 / 1.2 * 0.9999999)["noise_seed_1"]["overfit"]
    assert validate.flag_overfit({"noise_seed_1": {"after": 1.2}}, 1.0)["noise_seed_1"]["overfit"] is False   # 1.2 x: not yet
    assert (validate.HELD_OUT_DRAWS, validate.HELD_OUT_NOISE_SEEDS, validate.SAMPLED_TS, validate.SAMPLED_COUNTS) == \
        (4, 8, 1e-4, 65536)


# --- the noise term -----------------------------------------------------------------------------

SAMPLED = scenario.preset_text("paper") + "\n[sampling]\nTs = 1e-3\nnoise_std = 1e-4\nseed = 3\n"


def test_noise_weight_check_messages(paper):
    smp = scenario.parse(SAMPLED)
    assert noise.check(paper, 0) == 0.0 and isinstance(noise.check(paper, 0), float)
    assert noise.check(smp, 2) == 2.0 and isinstance(noise.check(smp, 2), float)
    for bad in (-1e-9, math.nan, math.inf, True, "1"):
        with pytest.raises(ConfigError, match="^" + re.escape(
                f"--noise-weight = {bad!r} is invalid: must be a finite number >= 0") + "$"):
            noise.check(smp, bad)
    with pytest.raises(ConfigError, match="^" + re.escape(
            "--noise-weight = 0.5 needs a [sampling] section in scenario 'paper' (the sampled loop with its noise "
            "and encoder); it has none") + "$"):
        noise.check(paper, 0.5)


def test_sampled_mse_squares_the_rms_and_maps_failures_to_nan(paper, monkeypatch):
    case, s = paper.case(CASE), _space(paper, "controllers.npd.kp")
    seen = []

    def run(sc, c, rms=0.02):
        seen.append(c)
        return type("R", (), {"metrics": {"rms_rad": rms}})()

    monkeypatch.setattr(noise, "simulate_scenario_case", run)
    assert noise.sampled_mse(paper, case, s, [np.log(3.0)]) == pytest.approx(4e-4, rel=1e-15)
    assert seen[0].controller.kp == pytest.approx(3.0, rel=1e-15)
    monkeypatch.setattr(noise, "simulate_scenario_case", lambda sc, c: run(sc, c, math.inf))
    assert math.isnan(noise.sampled_mse(paper, case, s, [0.0]))
    monkeypatch.setattr(noise, "simulate_scenario_case", lambda sc, c: (_ for _ in ()).throw(IntegrationError("x")))
    assert math.isnan(noise.sampled_mse(paper, case, s, [0.0]))


def test_sampled_mse_gradient_is_a_central_difference_of_step_h(monkeypatch):
    """On J_s = Σ θ_i³ the central difference is 3θ² + h² exactly (up to rounding)."""
    monkeypatch.setattr(noise, "sampled_mse", lambda sc, case, space, th: float(np.sum(np.asarray(th) ** 3)))
    th = np.array([0.5, -1.0])
    np.testing.assert_allclose(noise.sampled_mse_gradient(None, None, None, th), 3 * th**2 + 1e-4, rtol=1e-9)
    np.testing.assert_allclose(noise.sampled_mse_gradient(None, None, None, th, h=0.1), 3 * th**2 + 0.01, rtol=1e-9)


# --- the sampled objective's bookkeeping ---------------------------------------------------------

def test_noise_seed_checks_and_seed_lists():
    smp = scenario.parse(SAMPLED)
    assert noisy.check_seeds(1) == 1 and noisy.check_seeds(1000) == 1000
    for bad in (0, 1001, True, 2.0):
        with pytest.raises(ConfigError, match="^" + re.escape(
                f"--noise-seeds = {bad!r} is invalid: must be an integer from 1 to 1000 (the number of seeded noise "
                "realisations the objective averages)") + "$"):
            noisy.check_seeds(bad)
    assert noisy.tuning_seeds(smp, 4) == (3, 4, 5, 6)
    assert noisy.held_out_seeds(smp, 2) == (1_000_003, 1_000_004)
    with pytest.raises(ConfigError, match=r"^the sampled objective needs a \[sampling\] section in scenario 'paper'$"):
        noisy.prepared(noisy.SampledProblem(scenario.preset_text("paper"), CASE))


def test_evaluate_case_pools_the_runs(monkeypatch):
    """Fake runs (ise, effort, rate_sq, t_sat per plant and seed) over T = 2 s: J is the mean of
    (ise + w·effort)/T, the RMS the root of the mean ise/T, the rate the root of the mean
    rate_sq/T, the saturated fraction the mean t_sat/T; any diverged run makes the values NaN."""
    from types import SimpleNamespace

    table = {("A", 0): (0.1, 1.0, 4.0, 0.2), ("A", 1): (0.3, 2.0, 8.0, 0.0), ("B", 0): (0.5, 0.0, 0.0, 1.0),
             ("B", 1): (0.7, 4.0, 12.0, 0.4)}
    diverged = {}

    def run_once(prep, plant, case, seed):
        ise, eff, rsq, sat = table[(plant, seed)]
        return {"ise": ise, "effort": eff, "rate_sq": rsq, "t_sat": sat, "diverged": diverged.get((plant, seed), "")}

    monkeypatch.setattr(noisy, "prepared", lambda p: SimpleNamespace(T=2.0, sc=SimpleNamespace(plant="A")))
    monkeypatch.setattr(noisy, "run_once", run_once)
    p = noisy.SampledProblem("", "c", plants=("A", "B"), seeds=(0, 1), effort_weight=0.5)
    got = noisy.evaluate_case(p, None)
    mse = [0.05, 0.15, 0.25, 0.35]
    assert got["mse_runs"] == pytest.approx(mse, rel=1e-15)
    assert got["J"] == pytest.approx(np.mean(mse) + 0.5 * 7.0 / 4 / 2, rel=1e-14)
    assert got["rms_rad"] == pytest.approx(math.sqrt(0.2), rel=1e-14)
    assert got["rate_rms_Nm_per_s"] == pytest.approx(math.sqrt(6.0 / 2), rel=1e-14)
    assert got["saturated_fraction"] == pytest.approx(1.6 / 4 / 2, rel=1e-14) and got["failed"] == ""
    nominal = noisy.evaluate_case(noisy.SampledProblem("", "c", seeds=(1,)), None)   # no plants: the scenario's
    still = noisy.evaluate_case(noisy.SampledProblem("", "c", plants=("B",), seeds=(0,)), None)
    assert still["rate_rms_Nm_per_s"] == 0.0 and still["saturated_fraction"] == 0.5
    assert nominal["mse_runs"] == pytest.approx([0.15]) and nominal["J"] == pytest.approx(0.15)
    diverged.update({("A", 1): "first", ("B", 1): "second"})
    bad = noisy.evaluate_case(p, None)
    assert bad["failed"] == "first" and all(math.isnan(bad[k]) for k in ("J", "rms_rad", "rate_rms_Nm_per_s"))
    assert bad["saturated_fraction"] == pytest.approx(0.2) and bad["mse_runs"] == pytest.approx(mse)


# --- search: options, the population, the drivers -----------------------------------------------

def test_choose_budget_and_rate_checks():
    with pytest.raises(ConfigError, match=r"^--method = 'newton' is invalid: must be one of auto, gradient, cmaes, de$"):
        search.choose("newton", sampled=True, noise_weight=0.0)
    assert search.choose("auto", sampled=True, noise_weight=0.0) == "cmaes"
    assert search.choose("auto", sampled=False, noise_weight=0.0) == "gradient"     # grid defaults to False
    assert search.check_budget(2) == 2
    for bad in (1, 0, True, 2.0, "40"):
        with pytest.raises(ConfigError, match="^" + re.escape(
                f"--max-evals = {bad!r} is invalid: must be an integer >= 2 (objective evaluations)") + "$"):
            search.check_budget(bad)
    assert search.check_rate(3) == 3.0 and isinstance(search.check_rate(3), float) and search.check_rate(1e-9) == 1e-9
    for bad in (0, -1.0, math.inf, math.nan, True, "1"):
        with pytest.raises(ConfigError, match="^" + re.escape(
                f"--max-torque-rate = {bad!r} is invalid: must be a finite number > 0 [N·m/s] (the tuned loop's RMS "
                "torque rate limit)") + "$"):
            search.check_rate(bad)


class _Executor:
    """Records the jobs; scores θ by a table (a dict keyed by the rounded θ) or a function."""

    label = "fake"

    def __init__(self, score):
        self.score, self.jobs = score, []

    def run(self, jobs):
        self.jobs.append(jobs)
        for i, (problem, thetas) in enumerate(jobs):
            yield i, [self.score(th) for th in thetas]


def _g2():
    """g(θ) = (θ0, 1 − θ1) >= 0."""
    th = ca.SX.sym("t", 2)
    return ca.Function("g", [th], [ca.vertcat(th[0], 1 - th[1])])


def test_population_scores_penalties_and_feasibility():
    rows = {0.5: {"J": 3.0, "failed": ""}, 0.25: {"J": 1.0, "failed": "diverged at t = 1 s"},
            0.125: {"J": math.nan, "failed": ""}, 0.0: {"J": 4.0, "failed": ""}}
    ex = _Executor(lambda th: rows[float(th[1])])
    pop = search.Population("P", _g2(), 2.0, None, ex, 2)
    X = [[1.0, 0.5], [-0.3, 1.2], [1.0, 0.25], [-1e-6, 0.0], [1.0, 0.125]]
    F = pop(X)
    assert F == [1.5, 1000.5, search.FAIL, 2.0, search.FAIL]
    assert [p.feasible for p in pop.points] == [True, False, False, True, False]
    assert pop.points[1].result == {"J": pytest.approx(math.nan, nan_ok=True), "failed": search.UNSTABLE}
    assert [p.result for p in pop.points[2:4]] == [rows[0.25], rows[0.0]]
    # the four runnable points (a violation of exactly FEAS_TOL counts as met) in 2 jobs, interleaved
    (jobs,) = ex.jobs
    assert [(p, [list(t) for t in ths]) for p, ths in jobs] == [("P", [[1.0, 0.5], [-1e-6, 0.0]]),
                                                                ("P", [[1.0, 0.25], [1.0, 0.125]])]
    assert all(isinstance(p.theta, np.ndarray) for p in pop.points) and pop.wall_s > 0
    assert pop.best() is pop.points[0]                          # J 3 beats J 4; infeasible ones never count
    wide = search.Population("P", _g2(), 1.0, None, _Executor(lambda th: rows[0.5]), 8)
    wide([[1.0, 0.5]] * 3)
    assert [len(j[1]) for j in wide.ex.jobs[0]] == [1, 1, 1]    # never more jobs than points
    empty = search.Population("P", _g2(), 1.0, None, _Executor(None), 1)
    assert empty([[-1.0, 0.0]]) == [1001.0] and empty.ex.jobs == [] and empty.best() is None


def test_population_wall_time_adds_up_over_generations(monkeypatch):
    import itertools

    ticks = itertools.count()
    monkeypatch.setattr(search.time, "perf_counter", lambda: float(next(ticks)) ** 2)   # 0, 1, 4, 9, ...
    pop = search.Population("P", _g2(), 1.0, None, _Executor(lambda th: {"J": 1.0, "failed": ""}), 1)
    pop([[1.0, 0.5]])
    pop([[1.0, 0.5]])
    assert pop.wall_s == (1 - 0) + (9 - 4)


def test_population_rate_limit_is_an_exact_penalty():
    rates = {0: 2.0, 1: 3.0, 2: 2.0 * (1 + 1e-7), 3: 2.0 * (1 + 1e-5)}
    ex = _Executor(lambda th: {"J": 1.0, "failed": "", "rate_rms_Nm_per_s": rates[int(th[0])]})
    nog = ca.Function("g", [ca.SX.sym("t", 1)], [ca.SX(0, 1)])
    pop = search.Population("P", nog, 4.0, 2.0, ex, 1)
    F = pop([[0.0], [1.0], [2.0], [3.0]])
    assert F == pytest.approx([0.25, 0.25 + 10 * 0.5, 0.25 + 10 * 1e-7, 0.25 + 10 * 1e-5], rel=1e-9)
    assert [p.feasible for p in pop.points] == [True, False, True, False]


def test_feasible_start_projects_inside_the_constraints():
    th = ca.SX.sym("t", 2)
    g = ca.Function("g", [th], [th[0] - 1])
    x0, lo, hi = np.array([0.0, 0.3]), -5 * np.ones(2), 5 * np.ones(2)
    np.testing.assert_allclose(search.feasible_start(g, x0, lo, hi), [1.0 + search.INSIDE_MARGIN, 0.3], atol=1e-7)
    inside = np.array([2.0, 0.0])
    assert search.feasible_start(g, inside, lo, hi) is inside
    edge = np.array([1.0, 0.0])                                        # g = 0: already met
    assert search.feasible_start(g, edge, lo, hi) is edge
    assert search.feasible_start(g, x0, lo, np.array([0.5, 5.0])) is x0   # nothing feasible in the box
    nog = ca.Function("g", [th], [ca.SX(0, 1)])
    assert search.feasible_start(nog, x0, lo, hi) is x0


class _Pop:
    """A population on a cheap objective: every θ scored at once, every point kept."""

    def __init__(self, f):
        self.f, self.points = f, []

    def __call__(self, X):
        out = []
        for x in X:
            x = np.asarray(x, dtype=float)
            v = self.f(x)
            self.points.append(search.Point(x, v, {"J": v}, True))
            out.append(v)
        return out


TARGET = np.array([0.3, -0.2])


def _quad(x):
    return float(np.sum((x - TARGET) ** 2))


def _seed_with_signs(signs):
    """A seed whose first len(signs) ``choice([-1, 1])`` draws are ``signs``."""
    for seed in range(100):
        rng = np.random.default_rng(seed)
        if [int(rng.choice([-1, 1])) for _ in signs] == list(signs):
            return seed
    raise AssertionError(signs)


def test_nelder_mead_spends_exactly_its_budget_from_a_seeded_simplex():
    seed = _seed_with_signs([1, -1])
    pop = _Pop(_quad)
    out = search.nelder_mead(pop, np.array([0.0, 0.0]), -np.ones(2), np.ones(2), budget=40, seed=seed)
    assert len(pop.points) == 40
    np.testing.assert_array_equal([p.theta for p in pop.points[:3]], [[0.0, 0.0], [0.35, 0.0], [0.0, -0.35]])
    assert (out.method, out.status, out.generations) == ("nelder-mead", "budget_exhausted", 1)
    assert out.optimiser_status == "Maximum number of function evaluations has been exceeded. (1 simplex(es))"
    pop = _Pop(_quad)
    out = search.nelder_mead(pop, np.array([5.0, 0.0]), -np.ones(2), np.ones(2), budget=400, seed=seed,
                             sigma0=0.2)
    assert len(pop.points) == 400 and out.generations > 1                 # restarted after converging
    assert out.optimiser_status.endswith(f" ({out.generations} simplex(es))")
    np.testing.assert_array_equal([p.theta for p in pop.points[:3]], [[1.0, 0.0], [1.0, 0.0], [1.0, -0.1]])
    best = min(pop.points, key=lambda p: p.f).theta
    np.testing.assert_allclose(best, TARGET, atol=2e-3)                  # xatol 1e-3
    assert all(np.all(np.abs(p.theta) <= 1.0) for p in pop.points)
    pop = _Pop(_quad)
    pop.points.append(search.Point(np.zeros(2), 9.0, {}, True))       # points before the call are not budget
    search.nelder_mead(pop, np.zeros(2), -np.ones(2), np.ones(2), budget=10, seed=0)
    assert len(pop.points) == 11


def test_cmaes_stops_on_its_budget_or_its_tolerance():
    import cma

    pop = _Pop(_quad)
    out = search.cmaes(pop, np.zeros(2), -np.ones(2), np.ones(2), budget=30, seed=0)
    assert (out.method, out.status, out.optimiser_status, out.generations) == ("cmaes", "budget_exhausted",
                                                                               "maxfevals 30", 6)
    assert len(pop.points) == 36                                      # 6 generations of 4 + 3 ln 2 -> 6
    # the first generation is cma's own with the documented options (seed + 1, σ0, bounds)
    es = cma.CMAEvolutionStrategy([0.0, 0.0], search.SIGMA0, {"bounds": [[-1, -1], [1, 1]], "seed": 1, "verbose": -9})
    np.testing.assert_allclose([p.theta for p in pop.points[:6]], np.clip(es.ask(), -1, 1), rtol=1e-12)
    pop = _Pop(_quad)
    out = search.cmaes(pop, np.zeros(2), -np.ones(2), np.ones(2), budget=3000, seed=0)
    assert out.status == "converged" and out.optimiser_status.startswith("tolx 0.001") and len(pop.points) < 3000
    np.testing.assert_allclose(min(pop.points, key=lambda p: p.f).theta, TARGET, atol=2e-3)
    out = search.cmaes(_Pop(_quad), np.zeros(2), -np.ones(2), np.ones(2), budget=30, seed=0, sigma0=0.1)
    assert out.generations == 6
    outside = _Pop(_quad)                                        # a start outside the box begins on its edge
    search.cmaes(outside, np.array([5.0, 0.0]), -np.ones(2), np.ones(2), budget=6, seed=2, sigma0=0.1)
    es = cma.CMAEvolutionStrategy([1.0, 0.0], 0.1, {"bounds": [[-1, -1], [1, 1]], "seed": 3, "verbose": -9})
    np.testing.assert_allclose([p.theta for p in outside.points[:6]], np.clip(es.ask(), -1, 1), rtol=1e-12)


def test_de_population_and_budget():
    pop = _Pop(_quad)
    x0 = np.array([0.1, 0.0])
    out = search.de(pop, x0, -np.ones(2), np.ones(2), budget=30, seed=4)
    size = 8                                        # DE_POPSIZE x 2 gains; maxiter = 30 // 8 - 1 = 2
    assert len(pop.points) == size * 3 and (out.method, out.status, out.generations) == ("de", "budget_exhausted", 2)
    init = np.clip(x0 + search.SIGMA0 * np.random.default_rng(4).standard_normal((size, 2)), -1, 1)
    init[0] = x0
    # scipy scales the population into [0, 1] and back: round-off of 1e-16
    np.testing.assert_allclose([p.theta for p in pop.points[:size]], init, atol=1e-12)
    one = _Pop(lambda x: float((x[0] - 0.2) ** 2))
    out = search.de(one, np.zeros(1), -np.ones(1), np.ones(1), budget=8, seed=0)
    assert len(one.points) == 10 and out.generations == 1           # size max(5, 4) = 5; maxiter max(1, 8 // 5 - 1)
    np.testing.assert_allclose([p.theta for p in one.points[:5]],
                               np.vstack([[0.0], np.clip(0.7 * np.random.default_rng(0).standard_normal((5, 1)), -1,
                                                         1)[1:]]), atol=1e-12)
    pop = _Pop(_quad)
    out = search.de(pop, np.zeros(2), -np.ones(2), np.ones(2), budget=4000, seed=0)
    assert out.status == "converged" and out.optimiser_status == "Optimization terminated successfully."
    np.testing.assert_allclose(min(pop.points, key=lambda p: p.f).theta, TARGET, atol=1e-3)


def test_minimise_dispatches_and_checks_the_budget():
    out = search.minimise("de", _Pop(_quad), np.zeros(2), -np.ones(2), np.ones(2), budget=30, seed=4)
    assert out.method == "de" and out.generations == 2
    assert search.minimise("cmaes", _Pop(_quad), np.zeros(2), -np.ones(2), np.ones(2), budget=30, seed=0).method == "cmaes"
    with pytest.raises(ConfigError, match=r"^--max-evals = 1 is invalid"):
        search.minimise("de", _Pop(_quad), np.zeros(2), -np.ones(2), np.ones(2), budget=1, seed=0)


def test_executor_kinds(paper):
    from frictionlab.studies.sweep import executors
    from frictionlab.tuning.objective import Problem

    serial = search.executor(Problem(paper.source, CASE), 1, None)
    assert isinstance(serial, executors.Serial) and serial.fn is search.continuous_batch
    assert search.executor(noisy.SampledProblem(SAMPLED, CASE), 0, None).fn is noisy.evaluate_batch
    pool = search.executor(noisy.SampledProblem(SAMPLED, CASE), 2, None)
    try:
        assert isinstance(pool, executors.Pool) and pool.workers == 2 and pool.keep and pool.fn is noisy.evaluate_batch
    finally:
        pool.close()


# --- the grid ------------------------------------------------------------------------------------

def test_nested_grid_levels():
    levels = grid.nested_grid([0.0, 10.0], [1.0, 12.0])
    first, second, third = next(levels), next(levels), next(levels)
    np.testing.assert_array_equal(first, [[x, y] for y in (10.0, 11.0, 12.0) for x in (0.0, 0.5, 1.0)])
    assert len(second) == 25 - 9 and len(third) == 81 - 25
    seen = {tuple(p) for p in first}
    assert not seen & {tuple(p) for p in second} and [0.25, 10.0] in [list(p) for p in second]
    one = grid.nested_grid([0.0], [4.0])
    assert [list(map(float, np.ravel(lv))) for lv in (next(one), next(one), next(one))] == \
        [[0.0, 2.0, 4.0], [1.0, 3.0], [0.5, 1.5, 2.5, 3.5]]


def test_grid_points_are_the_5x5_bandwidth_grid_then_the_candidates(paper):
    case = paper.case(CASE)
    space = _space(paper, "observers.nonlinear.l1,controllers.npd.kd")
    bw = _space(paper, bandwidth=True)
    g0, g1 = grid.points(space, case, bw)
    axes = [np.linspace(a, b, 5) for a, b in zip(bw.lower, bw.upper)]
    full = {tuple(np.round(grid.to_space(space, case, bw, np.array([x, y])), 12)) for x in axes[0] for y in axes[1]}
    assert {tuple(np.round(t, 12)) for t in g0} == full and len(g0) == len(full)
    np.testing.assert_array_equal(g0[0], space.upper)                 # the widest bandwidths first (clipped)
    cands = []
    for w in sp.bandwidth_candidates(case):
        t = tuple(np.round(grid.to_space(space, case, bw, np.clip(np.log(w), bw.lower, bw.upper)), 12))
        if t not in full and t not in cands:
            cands.append(t)
    assert [tuple(np.round(t, 12)) for t in g1] == cands and len(cands) > 0
    np.testing.assert_allclose(np.exp(grid.to_space(space, case, bw, np.log([2.0, 10.0]))), [6.0, 0.05], rtol=1e-12)


def test_scan_batches_and_best_distinct():
    sizes = []
    grid.scan(lambda X: sizes.append(len(X)), [list(range(10)), list(range(3))], 2)
    assert sizes == [8, 2, 3]
    sizes.clear()
    grid.scan(lambda X: sizes.append(len(X)), [list(range(10))], 0)
    assert sizes == [4, 4, 2]
    P = search.Point
    pts = [P(np.array([1.0]), 0, {"J": 3.0}, True), P(np.array([2.0]), 0, {"J": 1.0}, True),
           P(np.array([2.0]), 0, {"J": 1.0}, True), P(np.array([3.0]), 0, {"J": 0.5}, False),
           P(np.array([4.0]), 0, {"J": 2.0}, True)]
    pop = type("Pop", (), {"points": pts})()
    assert grid.best_distinct(pop, 2) == [pts[1], pts[4]]
    assert grid.best_distinct(pop, 9) == [pts[1], pts[4], pts[0]]
    assert (grid.GRID_POINTS, grid.BATCH, grid.LOCAL_EVALS, grid.BOUND_PUSH) == (25, 4, 60, 1e-6)


# --- Ipopt's multi-start on a quadratic ----------------------------------------------------------

class _QuadEvaluator:
    """The Evaluator's interface on J(θ) = 1 + |θ − target|² (no simulation)."""

    def __init__(self, target, fail_above=math.inf):
        self.target, self.fail_above, self.history, self.grads = np.asarray(target, float), fail_above, [], 0

    def value(self, theta):
        th = np.asarray(theta, dtype=float)
        if th[0] > self.fail_above:
            raise IntegrationError("first line\nCVODES failed here")
        J = 1.0 + float(np.sum((th - self.target) ** 2))
        self.history.append((th.copy(), J))
        return J

    def gradient(self, theta):
        self.grads += 1
        return 2 * (np.asarray(theta, dtype=float) - self.target)


def test_start_points_are_seeded_log_uniform_perturbations(paper):
    s = _space(paper, case="pd_true")
    nog = op.constraint_function(s, paper.case("pd_true"), None)
    pts = op.start_points(s, nog, op.Options(starts=3, seed=5, spread=2.0))
    rng = np.random.default_rng(5)
    want = [s.theta0] + [np.clip(s.theta0 + rng.uniform(-np.log(2.0), np.log(2.0), 2), s.lower, s.upper)
                         for _ in range(2)]
    np.testing.assert_array_equal(pts, want)
    assert len(op.start_points(s, nog, op.Options(starts=0))) == 1
    firsts = [s.theta0 + 0.1, s.theta0 - 0.1, s.theta0]
    got = op.start_points(s, nog, op.Options(starts=2), first=firsts)
    np.testing.assert_array_equal(got, firsts[:2])
    np.testing.assert_array_equal(op.start_points(s, nog, op.Options(starts=1), first=np.array([99.0, -99.0])),
                                  [[s.upper[0], s.lower[1]]])             # clipped into the box
    th = ca.SX.sym("t", 2)
    never = ca.Function("g", [th], [ca.vertcat(-1.0 + 0 * th[0])])       # no point meets it: give up after 200 tries
    pts = op.start_points(s, never, op.Options(starts=3, seed=1))
    rng = np.random.default_rng(1)
    draws_ = [np.clip(s.theta0 + rng.uniform(-np.log(3.0), np.log(3.0), 2), s.lower, s.upper) for _ in range(202)]
    np.testing.assert_array_equal(pts[1:], draws_[200:])


def test_start_points_meet_the_constraints(paper):
    s = _space(paper)
    g = op.constraint_function(s, paper.case(CASE), 1e-4)
    pts = op.start_points(s, g, op.Options(starts=4, seed=3))
    assert len(pts) == 4 and all(np.all(_vec(g(p)) >= 0) for p in pts[1:])
    assert all(np.all(np.abs(p - s.theta0) <= np.log(3.0) + 1e-12) for p in pts)


def test_multistart_on_a_quadratic_reaches_the_minimum_from_every_start(paper):
    s = _space(paper, case="pd_true")
    target = s.theta0 + np.array([0.5, -0.3])
    ev, said = _QuadEvaluator(target), []
    runs = op.multistart(ev, s, paper.case("pd_true"), op.Options(starts=2, max_iter=50, Ts=None, tol=1e-10),
                         scale=2.0, progress=said.append)
    assert [r.index for r in runs] == [0, 1] and ev.grads > 0
    np.testing.assert_array_equal(runs[0].theta_start, s.theta0)
    for r in runs:
        assert r.status == "Solve_Succeeded" and r.feasible and 0 < r.iterations < 50 and r.wall_s > 0
        np.testing.assert_allclose(r.theta, target, atol=1e-5)
        assert r.objective == pytest.approx(1.0, abs=1e-9)
    assert [re.sub(r"\d+ it|\d+\.\d s", "#", m) for m in said] == ["  start 0: Solve_Succeeded, #, rms 1 rad, #",
                                                                  "  start 1: Solve_Succeeded, #, rms 1 rad, #"]
    capped = op.multistart(_QuadEvaluator(target), s, paper.case("pd_true"), op.Options(starts=1, max_iter=1, Ts=None),
                           scale=1.0)
    assert (capped[0].status, capped[0].iterations) == ("Maximum_Iterations_Exceeded", 1)


def test_multistart_bound_push_moves_a_start_on_a_bound_less(paper):
    s = _space(paper, case="pd_true")
    case = paper.case("pd_true")
    firsts = {}
    for push in (None, 1e-6):
        ev = _QuadEvaluator(np.array(s.upper) + 1.0)          # minimum beyond the upper bounds
        op.multistart(ev, s, case, op.Options(starts=1, max_iter=3, Ts=None, bound_push=push), scale=1.0,
                      first=np.array(s.upper))
        firsts[push] = ev.history[0][0]
    up = np.array(s.upper)
    assert np.all(up - firsts[1e-6] <= 1e-5 * np.maximum(1, np.abs(up)))      # pushed in by ~1e-6
    assert np.all(up - firsts[None] >= 1e-3 * np.maximum(1, np.abs(up)))      # Ipopt's default 1e-2


def test_multistart_records_a_failed_start(paper):
    s = _space(paper, case="pd_true")
    runs = op.multistart(_QuadEvaluator(s.theta0, fail_above=s.theta0[0] - 1), s, paper.case("pd_true"),
                         op.Options(starts=1, Ts=None), scale=1.0)
    (r,) = runs
    assert (r.status, r.iterations, r.feasible) == ("error", 0, False) and math.isnan(r.objective)
    np.testing.assert_array_equal(r.theta, s.theta0)
    assert r.error and "\n" not in r.error


def test_best_seen_takes_the_lowest_feasible_point_in_the_box(paper):
    s = _space(paper, case="pd_true")
    th = ca.SX.sym("t", 2)
    g = ca.Function("g", [th], [th[0] - s.theta0[0]])       # θ0 >= the start's
    lo, hi = np.array(s.lower), np.array(s.upper)
    t0 = s.theta0
    hist = [(t0 + [0.1, 0], 5.0), (t0 + [-1.1e-6, 0], 1.0), (t0 + [-1e-6, 0], 3.0), (np.array([hi[0] + 1e-13, t0[1]]), 2.0),
            (np.array([hi[0] + 1e-9, t0[1]]), 0.5), (t0 + [0.2, 0], math.nan), (t0 + [0.3, 0], 2.0)]   # a tie: the first
    theta, J, ok = op._best_seen(hist, g, s)
    assert (J, ok) == (2.0, True) and theta[0] == hi[0] + 1e-13
    theta, J, ok = op._best_seen([(t0 - 1, 0.1), (np.array([lo[0] - 1e-9, t0[1]]), 0.2)], g, s)
    assert (J, ok) == (0.2, False)                         # none valid: the last point, infeasible


def test_best_start_and_summary(paper):
    S = op.Start
    a = S(0, np.zeros(1), np.log([2.0]), 0.04, "Solve_Succeeded", 4, 0.5, True)
    b = S(1, np.zeros(1), np.zeros(1), 0.01, "Maximum_Iterations_Exceeded", 15, 0.7, False)
    c = S(2, np.zeros(1), np.zeros(1), math.nan, "error", 0, 0.1, True, "boom")
    d = S(3, np.zeros(1), np.zeros(1), 0.09, "Solve_Succeeded", 2, 0.2, True)
    assert op.best([a, b, c, d]) is a
    with pytest.raises(IntegrationError, match="^" + re.escape(
            "tune: no start ended at a feasible point with a finite objective: start 1: Maximum_Iterations_Exceeded ; "
            "start 2: error boom") + "$"):
        op.best([b, c])
    assert a.summary(("x",)) == {"start": 0, "status": "Solve_Succeeded", "iterations": 4, "rms_rad": 0.2,
                                 "objective": 0.04, "feasible": True, "wall_s": 0.5, "from": {"x": 1.0},
                                 "to": {"x": pytest.approx(2.0, rel=1e-15)}}
    sc_ = c.summary(("x",))
    assert sc_["rms_rad"] is None and sc_["error"] == "boom"
    o = op.Options()
    assert (o.starts, o.max_iter, o.seed, o.spread, o.Ts, o.tol, o.bound_push) == (3, 15, 0, 3.0, 1e-4, 1e-4, None)


# --- the evaluator's counters --------------------------------------------------------------------

@pytest.fixture
def fake_draws(monkeypatch):
    """evaluate_draw replaced: J_k = k + Σθ, dJ_k/dθ = k + 1 per component; CVODES 'fails' for θ0 > 10."""
    from frictionlab.tuning import objective

    def evaluate_draw(problem, k, theta, gradient):
        th = np.asarray(theta, dtype=float)
        if th[0] > 10:
            raise IntegrationError("failed")
        G = np.full(th.size, k + 1.0)
        if gradient == "only":
            return 0.0, G, 0.0
        return (k + float(np.sum(th)), G if gradient else None, 0.0)

    monkeypatch.setattr(objective, "evaluate_draw", evaluate_draw)
    return objective


def test_evaluator_means_counts_and_reuses_a_repeat(paper, fake_draws):
    plants = tuple(draws.plant_draws(paper.plant, 2, 0))
    with fake_draws.Evaluator(fake_draws.Problem(paper.source, CASE, plants=plants)) as ev:
        assert (ev.n_draws, ev.workers, ev.pool) == (2, 1, None)
        th = np.array([1.0, 2.0])
        assert ev.value(th) == 3.5 and ev.value(th.copy()) == 3.5 and ev.value(th) == 3.5
        assert (ev.n_value, ev.n_cached, len(ev.history)) == (1, 2, 1)
        J, G = ev.value_and_gradient(th + 1)
        assert J == 5.5 and list(G) == [1.5, 1.5] and ev.n_gradient == 1 and len(ev.history) == 2
        assert list(ev.gradient(th)) == [1.5, 1.5] and ev.n_gradient == 2 and len(ev.history) == 2
        assert ev.value(th) == 3.5 and ev.n_value == 2            # not the last point: evaluated again
        assert math.isnan(ev.value(np.array([11.0, 0.0]))) and ev.failures == 2
        J, G = ev.value_and_gradient(np.array([12.0, 0.0]))
        assert math.isnan(J) and np.all(np.isnan(G)) and ev.failures == 4
        assert ev.wall_value > 0 and ev.wall_gradient > 0 and ev.cpu_noise == 0.0
    assert ev.pool is None


def test_evaluator_clocks_add_up(paper, fake_draws, monkeypatch):
    """The wall and CPU clocks (replaced by counters that tick by one per reading) are sums over calls."""
    import itertools

    wall, cpu = itertools.count(), itertools.count()
    monkeypatch.setattr(fake_draws.time, "perf_counter", lambda: float(next(wall)))
    monkeypatch.setattr(fake_draws.time, "process_time", lambda: float(next(cpu)) ** 2)
    monkeypatch.setattr(noise, "sampled_mse", lambda sc, case, space, th: 0.0)
    monkeypatch.setattr(noise, "sampled_mse_gradient", lambda sc, case, space, th: np.zeros(2))
    text = paper.source.replace("t_end = 20.0", "t_end = 0.2")
    with fake_draws.Evaluator(fake_draws.Problem(text, CASE, "controllers.npd.kp,controllers.npd.kd",
                                                 noise_weight=1.0)) as ev:
        ev.value(np.zeros(2))
        ev.value(np.ones(2))
        ev.gradient(np.ones(2))
        ev.gradient(np.ones(2))
        assert (ev.wall_value, ev.wall_gradient) == (2.0, 2.0)
        assert ev.cpu_noise == (1 - 0) + (9 - 4) + (25 - 16) + (49 - 36)


def test_evaluator_pool_and_worker_count(paper, fake_draws):
    plants = tuple(draws.plant_draws(paper.plant, 2, 0))
    ev = fake_draws.Evaluator(fake_draws.Problem(paper.source, CASE, plants=plants), workers=5)
    assert ev.workers == 2 and ev.pool is not None
    ev.close()
    assert ev.pool is None
    ev.close()                                                    # twice: nothing left to shut
    one = fake_draws.Evaluator(fake_draws.Problem(paper.source, CASE), workers=0)
    assert (one.n_draws, one.workers, one.pool) == (1, 1, None)
    assert fake_draws.default_workers(0) == 1 and fake_draws.default_workers(1) == 1
    import os
    assert fake_draws.default_workers(10**6) == (os.cpu_count() or 1)


def test_evaluator_adds_the_weighted_noise_term(paper, fake_draws, monkeypatch):
    text = paper.source.replace("t_end = 20.0", "t_end = 0.2")
    monkeypatch.setattr(noise, "sampled_mse", lambda sc, case, space, th: float(np.sum(th)) ** 2)
    monkeypatch.setattr(noise, "sampled_mse_gradient", lambda sc, case, space, th: 2 * float(np.sum(th)) * np.ones(2))
    with fake_draws.Evaluator(fake_draws.Problem(text, CASE, "controllers.npd.kp,controllers.npd.kd",
                                                 noise_weight=0.5)) as ev:
        th = np.array([1.0, 2.0])
        assert ev.noise_weight == 0.5
        assert ev.value(th) == 3.0 + 0.5 * 9.0
        J, G = ev.value_and_gradient(th)
        assert J == 7.5 and list(G) == [1.0 + 3.0, 1.0 + 3.0]
        assert list(ev.gradient(th)) == [4.0, 4.0]
        assert ev.cpu_noise >= 0.0


# --- the frontier --------------------------------------------------------------------------------

def _result(rms, rate, sat=0.0):
    return {"J": rms**2, "rms_rad": rms, "rate_rms_Nm_per_s": rate, "saturated_fraction": sat, "failed": ""}


def test_frontier_trace_warm_starts_each_limit_from_the_last_point(paper, monkeypatch):
    from frictionlab.tuning import frontier as fr

    s = _space(paper, "controllers.npd.kp,controllers.npd.kd")
    problem = noisy.SampledProblem("text", CASE, params="controllers.npd.kp,controllers.npd.kd")
    run = {"problem": problem, "space": s, "case": paper.case(CASE), "theta": s.theta0 + 0.25, "status": "converged",
           "max_torque_rate": {"start_Nm_per_s": 2.0, "value": 4.0}, "result_after": _result(1e-3, 3.5, 0.1)}
    calls = []

    def dfr(sc, method, case_name, **kw):
        calls.append(kw)
        if kw["max_torque_rate"] == 1.0:
            raise IntegrationError("none within 1")
        k = len(calls)
        return {"theta": s.theta0 + 0.01 * k, "result_after": _result(1e-3 / k, kw["max_torque_rate"] * 0.9),
                "status": "budget_exhausted"}

    monkeypatch.setattr(search, "derivative_free_run", dfr)
    monkeypatch.setattr(noisy, "evaluate_case", lambda p, case: _result(2e-3, 2.0))
    monkeypatch.setattr(fr, "bandwidth_rule", lambda p, case: fr._row("bandwidth_rule", None, _result(5e-3, 1.0), "", {}))
    said = []
    rows = fr.trace("SC", CASE, run, method="cmaes", plants=(), effort_weight=0.0, Ts=1e-3, noise_seeds=1,
                    max_evals=None, workers=1, scheduler=None, seed=3, say=said.append)
    limits = [f * 2.0 for f in fr.FACTORS]
    assert fr.FACTORS == (0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0)
    assert [c["max_torque_rate"] for c in calls] == limits
    assert all(c["max_evals"] == 120 and c["seed"] == 3 and c["params"] == problem.params for c in calls)
    assert calls[0]["x0"] is None and calls[1]["x0"] is None                     # the first limit found nothing
    np.testing.assert_array_equal(calls[2]["x0"], s.theta0 + 0.02)              # warm: the previous point
    np.testing.assert_array_equal(calls[7]["x0"], s.theta0 + 0.07)
    assert said[0] == "  frontier: limit 1 N·m/s (0.5 x the start's)" and said[7] == "  frontier: limit 12 N·m/s (6 x the start's)"
    assert [r["kind"] for r in rows] == ["frontier"] * 8 + ["start", "bandwidth_rule", "chosen"]
    assert rows[0]["status"] == "no feasible point: none within 1" and rows[0]["gains"] == "{}"
    assert math.isnan(rows[0]["rms_rad"]) and rows[0]["limit_Nm_per_s"] == 1.0
    assert rows[1] == {"kind": "frontier", "limit_Nm_per_s": 1.5, "rms_rad": 5e-4, "torque_rate_rms_Nm_per_s": 1.35,
                       "saturated_fraction": 0.0, "status": "budget_exhausted",
                       "gains": '{"controllers.npd.kp": %r, "controllers.npd.kd": %r}' % tuple(
                           float(v) for v in np.exp(s.theta0 + 0.02))}
    assert math.isnan(rows[8]["limit_Nm_per_s"]) and rows[8]["rms_rad"] == 2e-3 and rows[8]["status"] == ""
    assert json.loads(rows[8]["gains"]) == pytest.approx({"controllers.npd.kp": 2.0, "controllers.npd.kd": 0.015},
                                                         rel=1e-15)         # exp(log(x)): within an ulp
    assert rows[10]["limit_Nm_per_s"] == 4.0 and rows[10]["status"] == "converged" and rows[10]["saturated_fraction"] == 0.1
    for max_evals, budget in ((3, 2), (10, 5), (2, 2)):
        calls.clear()
        fr.trace("SC", CASE, run, method="de", plants=(), effort_weight=0.0, Ts=1e-3, noise_seeds=1, max_evals=max_evals,
                 workers=1, scheduler=None, seed=0, say=said.append)
        assert {c["max_evals"] for c in calls} == {budget}


def test_bandwidth_rule_row_is_the_best_finite_candidate(paper, monkeypatch):
    from frictionlab.tuning import frontier as fr

    case = paper.case(CASE)
    problem = noisy.SampledProblem(paper.source, CASE)
    cands = sp.bandwidth_candidates(case)
    best = cands[5]

    def score(p, c):
        l1, kd = c.observer.l1, c.controller.kd
        if l1 < 4.0:
            return {**_result(math.nan, math.nan), "J": math.nan}
        d = abs(l1 - 3 * best[0]) + abs(kd - 2 * case.controller.m * best[1])
        return {**_result(1e-3 + d, 1.0), "J": 1e-6 + d}

    monkeypatch.setattr(noisy, "evaluate_case", score)
    row = fr.bandwidth_rule(problem, case)
    assert row["kind"] == "bandwidth_rule" and row["status"] == "" and row["rms_rad"] == pytest.approx(1e-3)
    gains = json.loads(row["gains"])
    assert list(gains) == ["bandwidth.w_o", "bandwidth.w_c"] and list(gains.values()) == pytest.approx(best, rel=1e-12)
    monkeypatch.setattr(noisy, "evaluate_case", lambda p, c: {**_result(math.nan, math.nan), "J": math.nan})
    row = fr.bandwidth_rule(problem, case)
    assert row["status"] == "every candidate diverged" and row["gains"] == "{}" and math.isnan(row["rms_rad"])


def _rows():
    from frictionlab.tuning import frontier as fr

    rows = [fr._row("frontier", 3.0, _result(2e-3, 2.5), "converged", {"k": 1.0}),
            fr._row("frontier", 1.0, _result(4e-3, 0.9), "converged", {"k": 0.5}),
            fr._row("frontier", 0.5, fr.NO_RESULT, "no feasible point: x", {}),
            fr._row("start", None, _result(5e-3, 1.2), "", {}),
            fr._row("bandwidth_rule", None, _result(6e-3, 3.0), "", {}),
            fr._row("chosen", 2.0, _result(3e-3, 1.8), "converged", {})]
    return rows


def test_frontier_plot_draws_the_line_and_the_three_marks():
    import matplotlib.pyplot as plt

    from frictionlab.tuning import frontier as fr

    fig, ax = fr.plot(_rows())
    try:
        assert tuple(fig.get_size_inches()) == (6.4, 4.4)
        line, *marks = ax.lines
        assert list(line.get_xdata()) == [0.9, 2.5] and list(line.get_ydata()) == pytest.approx([4.0, 2.0])
        assert (line.get_marker(), line.get_linestyle(), line.get_color()) == ("o", "-", "C0")
        assert [(m.get_marker(), m.get_color(), m.get_markersize()) for m in marks] == [
            ("s", "C3", 9), ("^", "C2", 9), ("*", "C1", 12)]
        assert [(list(m.get_xdata()), list(m.get_ydata())) for m in marks] == [
            ([1.2], [pytest.approx(5.0)]), ([3.0], [pytest.approx(6.0)]), ([1.8], [pytest.approx(3.0)])]
        assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
        assert [t.get_text() for t in ax.get_legend().get_texts()] == [
            "tuned under a torque-rate limit", "starting gains", "bandwidth rule (best candidate)",
            "chosen (the tuned result)"]
        assert ax.get_legend().get_texts()[0].get_fontsize() == 8
        assert ax.xaxis.get_gridlines()[0].get_alpha() == 0.3
        from matplotlib.layout_engine import ConstrainedLayoutEngine
        assert isinstance(fig.get_layout_engine(), ConstrainedLayoutEngine)
    finally:
        plt.close(fig)
    nan_start = [r if r["kind"] != "start" else {**r, "rms_rad": math.nan} for r in _rows()]
    fig, ax = fr.plot(nan_start)
    assert len(ax.lines) == 3
    plt.close(fig)


def test_frontier_write_puts_csv_and_png_beside_out(tmp_path):
    import csv
    import struct

    from frictionlab.tuning import frontier as fr

    out = tmp_path / "sub" / "t.toml"
    out.parent.mkdir()
    assert fr.paths(out) == (out.parent / "frontier.csv", out.parent / "frontier.png")
    csv_path, png_path = fr.write(_rows(), out)
    assert (csv_path, png_path) == fr.paths(out)
    got = list(csv.DictReader(open(csv_path)))
    assert [r["kind"] for r in got] == ["frontier"] * 3 + ["start", "bandwidth_rule", "chosen"]
    assert list(got[0]) == list(fr.COLUMNS) and float(got[0]["limit_Nm_per_s"]) == 3.0
    head = png_path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", head[16:24]) == (768, 528)   # 120 dpi
    assert sorted(p.name for p in out.parent.iterdir()) == ["frontier.csv", "frontier.png"]   # no temporary left


# --- the derivative-free run end to end (1 s of a sampled loop, a handful of evaluations) ---------

DRIVE = (scenario.preset_text("paper").replace("t_end = 20.0", "t_end = 1.0")
         + "\n[sampling]\nTs = 1e-3\nencoder_counts = 4096\ndelay = true\nnoise_std = 1e-4\n\n[actuator]\nu_max = 1.0\n")


@pytest.fixture(scope=shared_scope("module"))   # function-scoped under mutmut, as `paper`
def drive():
    return scenario.parse(DRIVE)


def _capture_minimise(monkeypatch):
    seen = {}
    real = search.minimise

    def minimise(method, pop, x0, lower, upper, **kw):
        seen.update(pop=pop, x0=np.array(x0), n_before=len(pop.points), kw=kw)
        return real(method, pop, x0, lower, upper, **kw)

    monkeypatch.setattr(search, "minimise", minimise)
    return seen


def test_derivative_free_run_record_and_message(drive, monkeypatch):
    seen, said = _capture_minimise(monkeypatch), []
    r = search.derivative_free_run(drive, "de", CASE, params=None, bandwidth=False, plants=(), effort_weight=0.0,
                                   Ts=1e-3, noise_seeds=1, max_torque_rate=None, max_evals=8, workers=1, scheduler=None,
                                   seed=0, say=said.append)
    own = noisy.evaluate_case(noisy.SampledProblem(DRIVE, CASE, seeds=(0,)), drive.case(CASE))
    rate = 2.0 * own["rate_rms_Nm_per_s"]
    assert said[0] == (f"tune {CASE}: de on the sampled objective (1 noise seed(s) x 1 plant(s), Ts = 0.001 s), 5 gains, "
                       f"budget 8 evaluations; start rms {math.sqrt(own['J']):.5g} rad, torque-rate limit {rate:.4g} "
                       "N·m/s (2 x the starting gains' RMS torque rate on the objective's loop)")
    pop = seen["pop"]
    assert seen["kw"] == {"budget": 8, "seed": 0} and r["problem"].seeds == (0,)
    # the scenario's kd is unstable at 2 ms: the start and its projection inside are both candidates
    assert seen["n_before"] == 2 and pop.points[0].result["failed"] == search.UNSTABLE
    np.testing.assert_array_equal(pop.points[0].theta, r["space"].theta0)
    np.testing.assert_array_equal(pop.points[1].theta, seen["x0"])
    assert r["J_start"] == own["J"] and r["max_torque_rate"] == {
        "value": rate, "source": "2 x the starting gains' RMS torque rate on the objective's loop",
        "start_Nm_per_s": own["rate_rms_Nm_per_s"], "tuned_Nm_per_s": pop.best().result["rate_rms_Nm_per_s"]}
    assert pop.rate_limit == rate and pop.J_start == own["J"] and pop.n_jobs == 1
    assert r["evaluations"] == len(pop.points) == 2 + 20 * 2        # DE: 20 members, maxiter max(1, 8 // 20 - 1)
    np.testing.assert_array_equal(r["theta"], pop.best().theta)
    assert r["J_after"] == pop.best().result["J"] and r["objective_rms_rad"] == pop.best().result["rms_rad"]
    c = r["costs"]
    assert c["failed_evaluations"] == sum(not p.feasible for p in pop.points)
    assert c["simulated_evaluations"] == sum(p.result["failed"] != search.UNSTABLE for p in pop.points)
    assert (c["workers"], c["executor"], c["runs_per_evaluation"]) == (1, "serial", 1)
    assert c["population_wall_s"] == pop.wall_s and 0 < pop.wall_s <= c["optimiser_wall_s"]
    (st,) = r["starts"]
    assert st["from"] == pytest.approx(dict(zip(r["space"].names, np.exp(seen["x0"]))), rel=1e-15)
    assert st["to"] == pytest.approx(dict(zip(r["space"].names, np.exp(r["theta"]))), rel=1e-15)
    assert (st["start"], st["iterations"], st["feasible"], st["objective"]) == (0, r["iterations"], True, r["J_after"])
    assert r["status"] == ("not_improved" if not r["J_after"] < r["J_start"] else "budget_exhausted")
    assert (r["objective"], r["noise_seeds"], r["check"]) == ("sampled", 1, None)
    assert re.fullmatch(r"  de: .+; 42 evaluations, 1 generations, best rms [0-9.e-]+ rad, [0-9.]+ s", said[1])


def test_derivative_free_bandwidth_run_starts_from_the_best_candidate(drive, monkeypatch):
    seen, said = _capture_minimise(monkeypatch), []
    plants = tuple(draws.plant_draws(drive.plant, 2, 0))
    r = search.derivative_free_run(drive, "cmaes", CASE, params=None, bandwidth=True, plants=plants, effort_weight=0.0,
                                   Ts=1e-3, noise_seeds=None, max_torque_rate=5.0, max_evals=6, workers=1,
                                   scheduler=None, seed=0, say=said.append)
    pop = seen["pop"]
    n_start = 2 if pop.points[0].result["failed"] == search.UNSTABLE else 1
    cands = [np.clip(np.log(w), r["space"].lower, r["space"].upper) for w in sp.bandwidth_candidates(drive.case(CASE))]
    np.testing.assert_array_equal([p.theta for p in pop.points[n_start:n_start + len(cands)]], cands)
    assert seen["n_before"] == n_start + len(cands)
    best = min((p for p in pop.points[:seen["n_before"]] if p.feasible), key=lambda p: p.f)
    np.testing.assert_array_equal(seen["x0"], best.theta)
    assert r["max_torque_rate"]["value"] == 5.0 and r["max_torque_rate"]["source"] == "--max-torque-rate"
    assert r["noise_seeds"] == noisy.DEFAULT_NOISE_SEEDS and r["costs"]["runs_per_evaluation"] == 2 * 2
    assert "(2 noise seed(s) x 2 plant(s), Ts = 0.001 s), 2 gains, budget 6 evaluations" in said[0]
    assert said[0].endswith(", torque-rate limit 5 N·m/s (--max-torque-rate)")


def test_derivative_free_run_refuses_a_failing_start_and_an_empty_result(drive, monkeypatch):
    kw = dict(params=None, bandwidth=False, plants=(), effort_weight=0.0, Ts=1e-3, noise_seeds=1, max_torque_rate=None,
              max_evals=8, workers=1, scheduler=None, seed=0, say=lambda s: None)
    real = noisy.evaluate_case
    monkeypatch.setattr(noisy, "evaluate_case", lambda p, c: {**real(p, c), "J": math.nan, "failed": "diverged at 0.5 s"})
    with pytest.raises(ConfigError, match="^" + re.escape(
            f"tune: case '{CASE}' at the scenario's gains fails on the objective (diverged at 0.5 s); tuning needs a "
            "start that tracks") + "$"):
        search.derivative_free_run(drive, "de", CASE, **kw)
    monkeypatch.setattr(noisy, "evaluate_case", real)
    monkeypatch.setattr(noisy, "evaluate_batch", lambda job: [{"J": math.nan, "failed": "diverged"} for _ in job[1]])
    monkeypatch.setattr(search, "minimise", lambda *a, **k: search.Outcome("de", "converged", "", 0))
    with pytest.raises(IntegrationError, match="^" + re.escape(
            "tune: de evaluated 2 points and none met the constraints with a finite objective") + "$"):
        search.derivative_free_run(drive, "de", CASE, **kw)


# --- the report ----------------------------------------------------------------------------------

def test_report_text_helpers(paper, mixed):
    from frictionlab.tuning import report

    assert report._mrad(math.nan) == "diverged" and report._mrad(math.inf) == "diverged"
    assert report._mrad(0.00125) == "1.250" and report._mrad(0.0) == "0.000"
    assert report._gains_text(paper.case(CASE)) == "l = (5, 500, 1e+03); kp = 2, kd = 0.015"
    assert report._gains_text(paper.case("pd_true")) == "no observer; kp = 2, kd = 0.015"
    assert report._gains_text(mixed.case("mb")) == "k = 500; kp = 0.5, ki = 0, kd = 0.015"
    assert (report.SWEEP_FACTORS, report.COMPARE_DRAWS) == ((1.0, 2.0, 4.0, 8.0, 16.0, 32.0), 16)


def test_rms_of_a_failing_gain_set_is_nan_in_and_out_of_process(paper, monkeypatch):
    from frictionlab.tuning import report

    nan = pytest.approx(math.nan, nan_ok=True)
    assert report._map([(None, None, None), (None, None, "sampled")], 2) == [nan] * 2
    assert report._map([(None, None, None)], 1) == [nan] and report._rms((None, None, "sampled")) == nan
    calls = []
    monkeypatch.setattr(report, "simulate_sampled", lambda *a, **k: calls.append((a, k)) or type(
        "R", (), {"metrics": {"rms_rad": 0.5}})())
    assert report._rms((paper, paper.case(CASE), "sampled")) == 0.5
    assert calls[0][0] == (paper.plant, paper.reference, paper.case(CASE))
    assert calls[0][1] == {"Ts": 1e-4, "horizon": paper.horizon, "encoder_counts": 65536, "actuator": paper.actuator}
    monkeypatch.setattr(report, "simulate", lambda plant, *a, **k: calls.append(plant) or type(
        "R", (), {"metrics": {"rms_rad": 0.25}})())
    other = draws.plant_draws(paper.plant, 1, 0)[0]
    assert report._rms((paper, paper.case(CASE), None)) == 0.25 and report._rms((paper, paper.case(CASE), other)) == 0.25
    assert calls[1:] == [paper.plant, other]


def test_bandwidth_sweep_grid_and_feasibility(paper, monkeypatch):
    from frictionlab.tuning import report

    seen = []
    monkeypatch.setattr(report, "_map", lambda tasks, workers: seen.append((tasks, workers)) or
                        [0.001 * (i + 1) for i in range(len(tasks))])
    rows = report.bandwidth_sweep(paper, CASE, factors=(1.0, 2.0, 4.0), workers=3)
    w0 = np.array(sp.bandwidth_start(paper.case(CASE)))
    np.testing.assert_allclose([(r["w_o"], r["w_c"]) for r in rows],
                               [(w0[0] * fo, w0[1] * fc) for fo in (1.0, 2.0, 4.0) for fc in (1.0, 2.0, 4.0)], rtol=1e-12)
    assert [r["rms_rad"] for r in rows] == [0.001 * (i + 1) for i in range(9)] and seen[0][1] == 3
    s = _space(paper, bandwidth=True)
    g = op.constraint_function(s, paper.case(CASE), 1e-4)
    assert [r["feasible"] for r in rows] == [bool(np.all(_vec(g(np.log([r["w_o"], r["w_c"]]))) >= 0)) for r in rows]
    assert rows[4]["case"] == sp.apply(paper.case(CASE), s, np.log(w0 * 2.0))
    assert [t[0] for t in seen[0][0]] == [paper] * 9 and all(t[2] is None for t in seen[0][0])
    one = report.bandwidth_sweep(paper, "pd_true", factors=(1.0, 3.0))
    wc = sp.bandwidth_start(paper.case("pd_true"))[0]
    assert all(math.isnan(r["w_o"]) for r in one) and [r["w_c"] for r in one] == pytest.approx([wc, 3 * wc], rel=1e-12)
    smp = scenario.parse(SAMPLED)
    rows = report.bandwidth_sweep(smp, CASE, factors=(1.0, 8.0))
    g3 = op.constraint_function(s, smp.case(CASE), 1e-3)
    assert [r["feasible"] for r in rows] == [bool(np.all(_vec(g3(np.log([r["w_o"], r["w_c"]]))) >= 0)) for r in rows]


def test_compare_aggregates_each_gain_set(paper, monkeypatch):
    from frictionlab.tuning import report

    seen = []

    def fake_map(tasks, workers):
        seen.extend(tasks)
        return [float(i) for i in range(len(tasks))]

    monkeypatch.setattr(report, "_map", fake_map)
    rows = report.compare(paper, {"a": "CA", "b": "CB"}, draws=3, seed=2, workers=1)
    frs = draws.plant_draws(paper.plant, 3, 2 + 10_000)
    assert [t[1:] for t in seen] == [(c, fr) for c in ("CA", "CB") for fr in (None, "sampled", *frs)]
    assert rows[0] == {"gains": "a", "rms_nominal_rad": 0.0, "rms_sampled_rad": 1.0, "rms_draws_mean_rad": 3.0,
                       "rms_draws_worst_rad": 4.0, "rms_draws": [2.0, 3.0, 4.0], "case": "CA"}
    assert rows[1]["rms_nominal_rad"] == 5.0 and rows[1]["rms_draws_worst_rad"] == 9.0 and rows[1]["gains"] == "b"


def test_plot_comparison_bars_dots_and_map():
    import matplotlib.pyplot as plt

    from frictionlab.tuning import report

    rows = [{"gains": "paper", "rms_nominal_rad": 2e-3, "rms_draws_mean_rad": 3e-3, "rms_draws": [1e-3, 5e-3]},
            {"gains": "best bandwidth, unconstrained", "rms_nominal_rad": 1e-3, "rms_draws_mean_rad": 4e-3,
             "rms_draws": [4e-3, 4e-3]}]
    sweep = [{"w_o": 1.0, "w_c": 2.0, "rms_rad": 1e-3, "feasible": True},
             {"w_o": 1.0, "w_c": 4.0, "rms_rad": math.nan, "feasible": False},
             {"w_o": 3.0, "w_c": 2.0, "rms_rad": 1e-2, "feasible": False},
             {"w_o": 3.0, "w_c": 4.0, "rms_rad": 1e-1, "feasible": True}]
    fig, axes = report.plot_comparison(rows, sweep)
    try:
        assert tuple(fig.get_size_inches()) == (11, 4) and len(axes) == 2 and len(fig.axes) == 3   # + the colorbar
        ax = axes[0]
        bars = ax.patches
        assert [round(b.get_x() + b.get_width() / 2, 12) for b in bars] == [-0.15, 0.85, 0.15, 1.15]   # centres
        assert [b.get_width() for b in bars] == pytest.approx([0.3] * 4, rel=1e-12)   # matplotlib's x1 - x0
        assert [b.get_height() for b in bars] == pytest.approx([2.0, 1.0, 3.0, 4.0])
        dots = [c.get_offsets() for c in ax.collections]
        np.testing.assert_allclose(dots[0], [[0.08, 1.0], [0.08, 5.0]])
        np.testing.assert_allclose(dots[1], [[1.08, 4.0], [1.08, 4.0]])
        assert [t.get_text() for t in ax.get_xticklabels()] == ["paper", "best bandwidth\nunconstrained"]
        assert ax.get_xticklabels()[0].get_rotation() == 20 and ax.get_yscale() == "log"
        im = axes[1].images[0]
        np.testing.assert_allclose(im.get_array().filled(np.nan), np.log10([[1.0, np.nan], [10.0, 100.0]]))
        assert [t.get_text() for t in axes[1].texts] == ["1", "unstable", "10*", "1e+02"]
        assert {(t.get_fontsize(), t.get_color()) for t in axes[1].texts} == {(7, "w")}
        assert [list(c.get_sizes()) for c in ax.collections] == [[10], [10]]
        assert ax.get_legend().get_texts()[0].get_fontsize() == 8 and ax.get_xticklabels()[0].get_fontsize() == 8
        assert [t.get_text() for t in axes[1].get_xticklabels()] == ["2", "4"]
        assert [t.get_text() for t in axes[1].get_yticklabels()] == ["1", "3"]
        assert im.get_cmap().name == "viridis" and im.origin == "lower"
    finally:
        plt.close(fig)


# --- tune: its checks, its records ---------------------------------------------------------------

@pytest.mark.parametrize("kw, message", [
    ({"method": "gradient", "frontier": True},
     "--frontier needs the sampled objective (the torque rate of the scenario's own loop): a scenario with [sampling] "
     "and --method cmaes, de or auto (this run: --method gradient, scenario 'paper' has no [sampling])"),
    ({"method": "grid+gradient", "requested": "auto", "noise_seeds": 3},
     "--noise-seeds = 3 needs the sampled objective: a scenario with [sampling] and --method cmaes, de or auto (this "
     "run: --method auto, which runs grid+gradient here, scenario 'paper' has no [sampling])"),
    ({"method": "cmaes", "max_torque_rate": 2.5},
     "--max-torque-rate = 2.5 needs the sampled objective: a scenario with [sampling] and --method cmaes, de or auto "
     "(this run: --method cmaes, scenario 'paper' has no [sampling])"),
    ({"method": "gradient", "max_evals": 10},
     "--max-evals = 10 is for the derivative-free methods (--method cmaes or de); this run is --method gradient"),
    ({"method": "gradient", "scheduler": "tcp://h:1", "requested": "gradient"},
     "--scheduler = 'tcp://h:1' is for the derivative-free methods (--method cmaes or de); this run is --method gradient"),
    ({"method": "cmaes", "noise_seeds": 0}, "--noise-seeds = 0 is invalid"),
    ({"method": "cmaes", "max_torque_rate": -1.0}, "--max-torque-rate = -1.0 is invalid"),
    ({"method": "de", "max_evals": 1}, "--max-evals = 1 is invalid"),
])
def test_method_option_messages(paper, kw, message):
    args = {"noise_seeds": None, "max_torque_rate": None, "max_evals": None, "scheduler": None, **kw}
    method, requested, frontier = args.pop("method"), args.pop("requested", None), args.pop("frontier", False)
    with pytest.raises(ConfigError, match="^" + re.escape(message)):
        tune_mod._check_method_options(paper, method, args["noise_seeds"], args["max_torque_rate"], args["max_evals"],
                                       args["scheduler"], frontier, requested)


def test_method_options_the_sampled_derivative_free_path_accepts(paper):
    smp = scenario.parse(SAMPLED)
    for method in ("cmaes", "de"):
        assert tune_mod._check_method_options(smp, method, 3, 2.0, 10, "tcp://h:1", True, "auto") is None
    with pytest.raises(ConfigError, match=r"\(this run: --method gradient\)$"):
        tune_mod._check_method_options(smp, "gradient", 3, None, None, None)
    assert tune_mod._check_method_options(paper, "de", None, None, 10, "tcp://h:1") is None   # continuous DE


@pytest.mark.parametrize("kw, message", [
    ({"seed": -1}, "--seed = -1 is invalid: must be an integer >= 0"),
    ({"seed": True}, "--seed = True is invalid: must be an integer >= 0"),
    ({"seed": 1.0}, "--seed = 1.0 is invalid: must be an integer >= 0"),
    ({"robust": 0}, "--robust = 0 is invalid"),
    ({"noise_weight": -1.0}, "--noise-weight = -1.0 is invalid"),
    ({"method": "newton"}, "--method = 'newton' is invalid"),
])
def test_tune_refuses_bad_options_before_simulating(paper, kw, message):
    from frictionlab.tuning.tune import tune

    with pytest.raises(ConfigError, match="^" + re.escape(message)):
        tune(paper, CASE, **kw)


def test_tune_result_summary(paper):
    from frictionlab.tuning.tune import TuneResult, _sqrt

    val = {"step": {"before": 1.0, "after": 2.0}, "noise_seed_9": {"before": 1.0, "after": 0.5, "overfit": True}}
    r = TuneResult(case=CASE, names=("a",), before={"a": 1.0, "b": 3.0}, after={"a": 2.0, "b": 4.0}, rms_before_rad=0.2,
                   rms_after_rad=0.1, objective_before=0.04, objective_after=-1.0, validation=val, gradient_check=None,
                   gradient_detail={}, starts=[], status="converged", optimiser_status="maxfevals 6", iterations=3,
                   wall_s=1.5, robust=0, bandwidth=False, evaluations=7, method="cmaes")
    s = r.summary()
    assert s["params"] == {"a": {"before": 1.0, "after": 2.0}, "b": {"before": 3.0, "after": 4.0}}
    assert s["objective_rms_before_rad"] == 0.2 and math.isnan(s["objective_rms_after_rad"])
    assert s["overfitting"] == ["step"] and s["overfit"] is True and "frontier" not in s
    assert (s["method"], s["evaluations"], s["robust_draws"], s["objective"], s["noise_seeds"]) == ("cmaes", 7, 0,
                                                                                                     "continuous", 0)
    assert s["draw_distribution"] == draws.distribution()[1] and s["max_torque_rate"] is None
    assert math.isnan(s["torque_rate_rms_before_Nm_per_s"]) and math.isnan(s["overfit_reference_rad"])
    quiet = dataclasses.replace(r, validation={"noise_seed_1": {"before": 1, "after": 1, "overfit": False}},
                                frontier=[{"kind": "start"}])
    assert quiet.summary()["overfit"] is False and quiet.summary()["frontier"] == [{"kind": "start"}]
    assert _sqrt(4.0) == 2.0 and _sqrt(0.0) == 0.0 and math.isnan(_sqrt(-1e-300))


def test_gradient_path_records(paper):
    from types import SimpleNamespace

    ev = SimpleNamespace(n_value=4, n_cached=1, n_gradient=3, failures=2, noise_weight=0.5, cpu_noise=0.25)
    assert tune_mod._evaluator_costs(ev, 6) == {"value_evaluations": 4, "value_repeats_reused": 1,
                                                "gradient_evaluations": 3, "failed_evaluations": 2, "workers": 6,
                                                "noise_weight": 0.5, "noise_term_cpu_s": 0.25}
    s = _space(paper, case="pd_true")
    runs = [op.Start(0, s.theta0, s.theta0 + 0.1, 0.5, "Solve_Succeeded", 4, 1.0, True),
            op.Start(1, s.theta0, s.theta0, 0.7, "Maximum_Iterations_Exceeded", 15, 2.0, True)]
    rec = tune_mod._ipopt_record(s, "CASE", runs[0], 1.0, {"max_relative": 1e-3}, runs, 9, {"c": 1})
    assert rec["status"] == "converged" and rec["optimiser_status"] == "Solve_Succeeded" and rec["iterations"] == 19
    assert rec["J_start"] == 1.0 and rec["J_after"] == 0.5 and rec["evaluations"] == 9 and rec["objective"] == "continuous"
    assert rec["starts"] == [r.summary(s.names) for r in runs] and rec["case"] == "CASE" and rec["costs"] == {"c": 1}
    np.testing.assert_array_equal(rec["theta"], s.theta0 + 0.1)
    assert tune_mod._ipopt_record(s, "C", runs[1], 0.7, None, runs, 0, {})["status"] == "not_improved"
    assert (tune_mod.FD_STEP, tune_mod.GRADIENT_STARTS, tune_mod.HYBRID_STARTS) == (1e-4, 3, 1)


def test_cli_rms_is_the_rms_of_the_cli_run(monkeypatch):
    monkeypatch.setattr(tune_mod, "cli_result", lambda sc, case: type("R", (), {"metrics": {"rms_rad": 0.125}})())
    assert tune_mod.cli_rms(None, None) == 0.125


def test_tuned_gains_section_runs_the_nominal_and_the_robust_tune(paper, monkeypatch):
    from frictionlab.tuning import report

    calls = []
    monkeypatch.setattr(tune_mod, "tune", lambda sc, case, **kw: calls.append((case, kw)) or f"r{len(calls)}")
    monkeypatch.setattr(report, "report_section", lambda sc, case, tuned, **kw: (case, tuned, kw))
    say = print
    got = report.tuned_gains_section(paper, robust=4, seed=2, bound_rms=1e-5, starts=1, max_iter=3, progress=say)
    assert got == (CASE, {"nominal-tuned": "r1", "robust-tuned": "r2"}, {"bound_rms": 1e-5, "seed": 2})
    assert calls == [(CASE, {"seed": 2, "starts": 1, "max_iter": 3, "progress": say}),
                     (CASE, {"robust": 4, "seed": 2, "starts": 1, "max_iter": 3, "progress": say})]
    calls.clear()
    assert report.tuned_gains_section(paper, "pd_nl", robust=0)[1] == {"nominal-tuned": "r1"}
    assert calls == [("pd_nl", {"seed": 0, "starts": None, "max_iter": 15, "progress": None})]


def test_continuous_batch_is_the_mean_over_draws_and_names_a_failure(paper, monkeypatch):
    from frictionlab.tuning.objective import Problem

    def evaluate_draw(problem, k, theta, gradient):
        if theta[0] > 10:
            raise IntegrationError(f"draw {k} failed")
        assert gradient is False
        return k + float(np.sum(theta)), None, 0.0

    monkeypatch.setattr(search, "evaluate_draw", evaluate_draw)
    text = paper.source.replace("t_end = 20.0", "t_end = 0.2")
    plants = tuple(draws.plant_draws(paper.plant, 3, 0))
    got = search.continuous_batch((Problem(text, CASE, "controllers.npd.kp", plants=plants), [[1.0], [11.0], [2.0]]))
    assert got == [{"J": 2.0, "failed": ""}, {"J": pytest.approx(math.nan, nan_ok=True), "failed": "draw 0 failed"},
                   {"J": 3.0, "failed": ""}]


def test_hybrid_run_refuses_a_failing_start_and_an_empty_global_phase(paper, monkeypatch):
    from frictionlab.tuning.objective import Problem

    text = paper.source.replace("t_end = 20.0", "t_end = 0.2")
    problem = Problem(text, CASE)
    monkeypatch.setattr(search, "continuous_batch", lambda job: [{"J": math.inf, "failed": ""} for _ in job[1]])
    with pytest.raises(ConfigError, match="^" + re.escape(
            f"tune: case '{CASE}' at the scenario's gains fails on the objective (non-finite); tuning needs a start "
            "that tracks") + "$"):
        tune_mod._hybrid_run(problem, 1e-4, (), 1, 1, 1, 0, lambda s: None)
    calls = []

    def batch(job):
        calls.append(len(job[1]))
        return [{"J": 1e-6 if len(calls) == 1 else math.nan, "failed": ""} for _ in job[1]]

    monkeypatch.setattr(search, "continuous_batch", batch)
    case = paper.case(CASE)
    raw = tomllib.loads(text)
    groups = grid.points(sp.make_space(raw, case, CASE, None, bandwidth=False), case,
                         sp.make_space(raw, case, CASE, None, bandwidth=True))
    n = sum(map(len, groups))
    said = []
    with pytest.raises(IntegrationError, match="^" + re.escape(
            f"tune: the global phase scored {n} points and none met the constraints with a finite objective") + "$"):
        tune_mod._hybrid_run(problem, 1e-4, (), 1, 1, 1, 0, said.append)
    assert said[0].startswith(f"tune {CASE}: 5 gains, 1 draw(s), J0 rms 0.001 rad; global phase: {n} bandwidth-grid "
                              f"points, then Nelder-Mead (60 evaluations), then Ipopt (1 start(s))")
    assert sum(calls[1:]) <= n                       # the unstable points are not simulated


def test_ipopt_callbacks_divide_value_and_gradient_by_the_scale():
    ev = _QuadEvaluator(np.array([1.0, -2.0]))
    F = op._Objective(ev, 2, 4.0)
    th = ca.MX.sym("t", 2)
    value_and_jac = ca.Function("vj", [th], [F(th), ca.jacobian(F(th), th)])
    v, j = value_and_jac([3.0, 0.0])
    assert float(v) == (1.0 + 4.0 + 4.0) / 4.0
    np.testing.assert_array_equal(np.asarray(j), [[2 * 2.0 / 4.0, 2 * 2.0 / 4.0]])
    assert ev.grads == 1 and F.get_n_in() == 1 and F.get_n_out() == 1


def test_each_start_is_judged_on_its_own_iterates(paper):
    """Start 0 begins at the minimum; start 1 far away with one iteration: its best point is its
    own, not start 0's (the history is shared by the evaluator)."""
    s = _space(paper, case="pd_true")
    target = s.theta0 + np.array([0.5, -0.3])
    runs = op.multistart(_QuadEvaluator(target), s, paper.case("pd_true"), op.Options(starts=2, max_iter=1, Ts=None),
                         scale=1.0, first=[target, s.theta0 - 2.0])
    assert runs[0].objective == 1.0 and runs[1].objective > 1.5
    assert np.all(np.abs(runs[1].theta - target) > 0.5)


def _fake_validation(monkeypatch, rows):
    seen = []
    monkeypatch.setattr(tune_mod, "validate", lambda sc, before, after, seed: seen.append((sc, before, after, seed)) or
                        {k: dict(v) for k, v in rows.items()})
    return seen


def test_tune_on_the_sampled_objective_builds_its_result(drive, monkeypatch):
    """DE with the smallest budget on 1 s of the drive case, the held-out runs replaced: the
    result's gains, header, RMS, torque rates and the overfit reference, each recomputed here."""
    from frictionlab.sampled.loop import simulate_scenario_case

    seen_dfr = {}
    real = search.derivative_free_run
    def dfr(*a, **k):
        seen_dfr.update(args=(a, dict(k)), r=real(*a, **k))
        return seen_dfr["r"]

    monkeypatch.setattr(search, "derivative_free_run", dfr)
    seen, said = _fake_validation(monkeypatch, {"noise_seed_7": {"before": 1.0, "after": 1.0}}), []
    r = tune_mod.tune(drive, CASE, method="de", max_evals=2, noise_seeds=2, max_torque_rate=100.0,
                      progress=said.append)
    run = seen_dfr["r"]
    a, k = seen_dfr["args"]
    assert a == (drive, "de", CASE) and k.pop("say") is not None
    assert k == {"params": None, "bandwidth": False, "plants": (), "effort_weight": 0.0, "Ts": 1e-3, "noise_seeds": 2,
                 "max_torque_rate": 100.0, "max_evals": 2, "workers": None, "scheduler": None, "seed": 0}
    names = run["space"].names
    assert r.names == names and r.after == pytest.approx(dict(zip(names, np.exp(run["theta"]))), rel=1e-15)
    assert r.before == {n: sp.current_value(drive.case(CASE), n) for n in names}
    header = [f"# Tuned by `frictionlab tune` (de) from scenario 'paper', case '{CASE}', nominal plant."] + \
             [f"# {n}: {r.before[n]:.6g} -> {r.after[n]:.6g}" for n in names]
    assert r.toml.splitlines()[:6] == header
    tuned = scenario.parse(r.toml)
    m0 = simulate_scenario_case(drive, drive.case(CASE)).metrics
    m1 = simulate_scenario_case(tuned, tuned.case(CASE)).metrics
    assert (r.rms_before_rad, r.rms_after_rad) == (m0["rms_rad"], m1["rms_rad"])
    assert (r.torque_rate_before, r.torque_rate_after) == (m0["rms_torque_rate_Nm_per_s"], m1["rms_torque_rate_Nm_per_s"])
    assert (r.saturated_before, r.saturated_after) == (m0["saturated_fraction"], m1["saturated_fraction"])
    assert said[-1] == f"  rms {m0['rms_rad']:.5g} -> {m1['rms_rad']:.5g} rad; validating on held-out runs"
    (sc_, before, after, seed), = seen
    assert sc_ is drive and before == drive.case(CASE) and after == tuned.case(CASE) and seed == 0
    assert r.overfit_reference_rad == run["objective_rms_rad"] != r.rms_after_rad
    assert r.validation["noise_seed_7"]["overfit"] is (not 1.0 <= 1.2 * run["objective_rms_rad"])
    assert (r.objective_before, r.objective_after, r.evaluations, r.iterations) == (
        run["J_start"], run["J_after"], run["evaluations"], run["iterations"])
    assert (r.method, r.objective, r.noise_seeds, r.robust, r.bandwidth, r.gradient_check) == ("de", "sampled", 2, 0,
                                                                                               False, None)
    assert r.max_torque_rate == run["max_torque_rate"] and r.status == run["status"] and r.frontier == []
    assert r.costs["cpu_s_main_process"] > 0 and r.wall_s >= r.costs["optimiser_wall_s"]


def test_tune_on_the_gradient_path_builds_its_costs_and_messages(paper, monkeypatch):
    """Ipopt, one start, one iteration, on 0.3 s of the paper case over two friction draws in this
    process: the costs are the evaluator's counters, the messages carry the numbers."""
    seen, said = _fake_validation(monkeypatch, {}), []
    sc = scenario.parse(paper.source.replace("t_end = 20.0", "t_end = 0.3"))
    calls = _spy(monkeypatch, tune_mod, "_gradient_run")
    r = tune_mod.tune(sc, CASE, method="gradient", robust=2, seed=1, workers=1, starts=1, max_iter=1,
                      effort_weight=1, progress=said.append)
    (problem, Ts, plants, workers, starts, max_iter, seed, bandwidth, _), _, _ = calls[0]
    assert plants == tuple(draws.plant_draws(sc.plant, 2, 1)) and problem.plants == plants
    assert (Ts, workers, starts, max_iter, seed, bandwidth) == (1e-4, 1, 1, 1, 1, False)
    assert problem.effort_weight == 1.0 and isinstance(problem.effort_weight, float) and problem.noise_weight == 0.0
    c = r.costs
    assert c["gradient_over_forward"] == c["gradient_s"] / c["forward_s"]
    assert r.evaluations == c["value_evaluations"] + c["gradient_evaluations"] and c["workers"] == 1
    assert c["optimiser_wall_s"] == sum(s["wall_s"] for s in r.starts) and len(r.starts) == 1
    assert r.gradient_check == r.gradient_detail["max_relative"] and len(r.gradient_detail["adjoint"]) == 5
    assert r.robust == 2 and r.starts[0]["iterations"] == r.iterations == 1
    assert said[0].startswith(f"tune {CASE}: 5 gains, 2 draw(s), J0 rms {math.sqrt(r.objective_before):.5g} rad; "
                              "forward ")
    assert said[1] == f"  gradient check at the start: max relative difference {r.gradient_check:.3g}"
    assert r.toml.splitlines()[0] == (f"# Tuned by `frictionlab tune` (gradient) from scenario 'paper', case '{CASE}', "
                                      "robust over 2 friction draws (seed 1).")
    assert seen[0][3] == 1 and r.overfit_reference_rad == r.rms_after_rad


def test_evaluate_draw_names_the_case_the_draw_and_the_gains_when_cvodes_fails(paper, monkeypatch):
    from frictionlab.tuning import objective

    s = _space(paper, "controllers.npd.kp,controllers.npd.kd")

    def fails(theta):
        raise RuntimeError("Error in Function::call for 'J_0'\nCVODES returned flag -3")

    b = objective.Built((None, None, s, [None, fails], [None, fails]))      # draw 1 fails
    b.gs = [None, lambda theta: ca.DM([math.nan, 1.0])]
    monkeypatch.setattr(objective, "built", lambda problem: b)
    problem = objective.Problem("", CASE)
    th = np.log([2.5, 0.0125])
    head = f"case '{CASE}', friction draw 1: CVODES failed at controllers.npd.kp = 2.5, controllers.npd.kd = 0.0125: "
    for gradient, tail in ((False, "CVODES returned flag -3"), (True, "CVODES returned flag -3"),
                           ("only", "non-finite adjoint gradient")):
        with pytest.raises(IntegrationError, match="^" + re.escape(head + tail) + "$") as info:
            objective.evaluate_draw(problem, 1, th, gradient)
        assert info.value.case == CASE


def test_derivative_free_options_without_a_budget_pass(paper):
    assert tune_mod._check_method_options(scenario.parse(SAMPLED), "cmaes", None, None, None, None) is None


def test_the_solvers_print_nothing(paper, capfd):
    """Ipopt and CasADi write to the process's stdout (not Python's): the multi-start and the
    projection inside the constraints run silent (print_level 0, no timing table), and Ipopt's
    iterations on a quartic from the scenario's gains are its own count (4, measured)."""
    s = _space(paper, case="pd_true")
    target = s.theta0 + np.array([0.5, -0.3])

    class Quartic(_QuadEvaluator):
        def value(self, theta):
            d = np.asarray(theta, dtype=float) - self.target
            J = 1.0 + float(np.sum(d**2) + 0.3 * np.sum(d**4))
            self.history.append((np.array(theta, dtype=float), J))
            return J

        def gradient(self, theta):
            d = np.asarray(theta, dtype=float) - self.target
            return 2 * d + 1.2 * d**3

    capfd.readouterr()
    (run,) = op.multistart(Quartic(target), s, paper.case("pd_true"), op.Options(starts=1, max_iter=50, Ts=None),
                           scale=1.0)
    th = ca.SX.sym("t", 2)
    search.feasible_start(ca.Function("g", [th], [th[0] - 1]), np.array([0.0, 0.3]), -5 * np.ones(2), 5 * np.ones(2))
    search.cmaes(_Pop(_quad), np.zeros(2), -np.ones(2), np.ones(2), budget=6, seed=0)
    assert capfd.readouterr().out == ""
    assert (run.status, run.iterations) == ("Solve_Succeeded", 4)



# --- what each driver hands its solver -----------------------------------------------------------

def _spy(monkeypatch, owner, name, note=lambda: None):
    """Wrap owner.name: record (args, kwargs, note()) of every call, then call the real one."""
    real, calls = getattr(owner, name), []

    def spy(*a, **k):
        calls.append((a, k, note()))
        return real(*a, **k)

    monkeypatch.setattr(owner, name, spy)
    return calls


def test_nelder_mead_restarts_from_the_best_point_with_its_options(monkeypatch):
    import scipy.optimize

    pop = _Pop(_quad)
    calls = _spy(monkeypatch, scipy.optimize, "minimize", note=lambda: len(pop.points))
    seed = _seed_with_signs([-1, 1])
    search.nelder_mead(pop, np.array([0.9, 0.9]), -np.ones(2), np.ones(2), budget=150, seed=seed, sigma0=0.4)
    assert len(calls) >= 2 and len(pop.points) == 150
    rng = np.random.default_rng(seed)
    for k, (a, kw, done) in enumerate(calls):
        x = np.array([0.9, 0.9]) if k == 0 else min(pop.points[:done], key=lambda p: p.f).theta
        np.testing.assert_array_equal(a[1], x)
        signs = [rng.choice([-1, 1]) for _ in range(2)]
        simplex = np.vstack([x] + [np.clip(x + 0.2 * signs[i] * np.eye(2)[i], -1, 1) for i in range(2)])
        np.testing.assert_array_equal(kw["options"]["initial_simplex"], simplex)
        assert {o: v for o, v in kw["options"].items() if o != "initial_simplex"} == {
            "xatol": 1e-3, "fatol": 1e-6, "maxfev": 150 - done}
        assert kw["method"] == "Nelder-Mead" and kw["bounds"] == [(-1.0, 1.0), (-1.0, 1.0)]


def test_de_and_cmaes_options(monkeypatch):
    import cma
    import scipy.optimize

    de_calls = _spy(monkeypatch, scipy.optimize, "differential_evolution")
    search.de(_Pop(_quad), np.zeros(2), -np.ones(2), 2 * np.ones(2), budget=30, seed=4)
    (a, kw, _), = de_calls
    assert a[1] == [(-1.0, 2.0), (-1.0, 2.0)] and kw["init"].shape == (8, 2)
    assert {k: v for k, v in kw.items() if k != "init"} == {"maxiter": 2, "polish": False, "updating": "deferred",
                                                             "vectorized": True, "seed": 4, "tol": 1e-3}
    es_calls = _spy(monkeypatch, cma, "CMAEvolutionStrategy")
    search.cmaes(_Pop(_quad), np.array([3.0, 0.5]), -np.ones(2), 2 * np.ones(2), budget=12, seed=6, sigma0=0.3)
    (a, kw, _), = es_calls
    assert a[0] == [2.0, 0.5] and a[1] == 0.3
    assert a[2] == {"bounds": [[-1.0, -1.0], [2.0, 2.0]], "seed": 7, "maxfevals": 12, "verbose": -9, "tolx": 1e-3,
                    "tolfun": 1e-6, "tolflatfitness": 3}


def test_ipopt_options_of_the_multistart_and_of_the_projection(paper, monkeypatch):
    calls = _spy(monkeypatch, ca, "nlpsol")
    s = _space(paper, case="pd_true")
    base = {"ipopt.hessian_approximation": "limited-memory", "ipopt.max_iter": 7, "ipopt.tol": 1e-5,
            "ipopt.acceptable_tol": 1e-4, "ipopt.acceptable_iter": 3, "ipopt.print_level": 0, "print_time": False,
            "ipopt.sb": "yes", "ipopt.mu_strategy": "adaptive", "ipopt.nlp_scaling_method": "none", "ipopt.max_soc": 0,
            "ipopt.accept_after_max_steps": 2}
    for push, extra in ((None, {}), (1e-6, {"ipopt.bound_push": 1e-6, "ipopt.bound_frac": 1e-6})):
        op.multistart(_QuadEvaluator(s.theta0), s, paper.case("pd_true"),
                      op.Options(starts=1, max_iter=7, tol=1e-5, Ts=None, bound_push=push), scale=1.0)
        (name, plugin, nlp, opts), _, _ = calls.pop()
        assert (name, plugin) == ("tune", "ipopt") and opts == {**base, **extra}
    th = ca.SX.sym("t", 2)
    search.feasible_start(ca.Function("g", [th], [th[0] - 1]), np.array([0.0, 0.3]), -5 * np.ones(2), 5 * np.ones(2))
    (name, plugin, nlp, opts), _, _ = calls.pop()
    assert (name, plugin) == ("inside", "ipopt")
    assert opts == {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 200}


# --- the gradient paths' plumbing, on a cheap objective --------------------------------------------

SHORT = scenario.preset_text("paper").replace("t_end = 20.0", "t_end = 0.2")


def _hybrid(paper, monkeypatch, J_ipopt, *, feasible=True, starts=2):
    """``_hybrid_run`` with J(θ) = 1e-6·(1 + |θ − θ*|²) for every run (θ* = the start + 0.2) and
    Ipopt replaced by one start that ends at J_ipopt; returns (record, pop, multistart's call, messages)."""
    from frictionlab.tuning.objective import Problem

    problem = Problem(SHORT, CASE)
    theta0 = _space(paper).theta0
    target = theta0 + 0.2

    def J(th):
        return 1e-6 * (1 + float(np.sum((np.asarray(th) - target) ** 2)))

    monkeypatch.setattr(search, "continuous_batch", lambda job: [{"J": J(th), "failed": ""} for th in job[1]])
    pops, ms = [], {}
    real_scan = grid.scan
    monkeypatch.setattr(grid, "scan", lambda pop, groups, workers: (pops.append(pop), real_scan(pop, groups, workers)))

    def multistart(ev, space, case, opts, *, scale, progress, first):
        ms.update(opts=opts, scale=scale, first=first, n_points=len(pops[0].points))
        ev.n_value, ev.n_gradient, ev.wall_gradient = 2, 1, 0.6
        return [op.Start(0, first[0], first[0] + 0.001, J_ipopt, "Solve_Succeeded", 3, 0.1, feasible)]

    monkeypatch.setattr(op, "multistart", multistart)
    monkeypatch.setattr(tune_mod, "gradient_check", lambda problem, theta: {"max_relative": 0.5, "at": theta})
    said = []
    import time

    t0 = time.perf_counter()
    rec = tune_mod._hybrid_run(problem, 1e-4, (), None, starts, 4, 3, said.append)
    rec["elapsed"] = time.perf_counter() - t0
    return rec, pops[0], ms, said, J(theta0)


def test_hybrid_run_phases_costs_and_messages(paper, monkeypatch):
    rec, pop, ms, said, J0 = _hybrid(paper, monkeypatch, 1e-9)
    space = _space(paper)
    c = rec["costs"]
    n_global = c["global_evaluations"]
    groups = grid.points(space, paper.case(CASE), _space(paper, bandwidth=True))
    assert n_global == sum(map(len, groups)) and ms["n_points"] == len(pop.points)
    assert c["local_evaluations"] == len(pop.points) - n_global and 60 <= c["local_evaluations"] <= 66
    tops = grid.best_distinct(type("P", (), {"points": pop.points[:n_global]})(), 2)
    found = pop.best()
    assert c["global_best_rms_rad"] == math.sqrt(tops[0].result["J"]) and c["local_best_rms_rad"] == math.sqrt(
        found.result["J"])
    assert ms["scale"] == found.result["J"] and len(ms["first"]) == 2
    np.testing.assert_array_equal(ms["first"][0], found.theta)
    np.testing.assert_array_equal(ms["first"][1], tops[1].theta)
    o = ms["opts"]
    assert (o.starts, o.max_iter, o.seed, o.Ts, o.bound_push) == (2, 4, 3, 1e-4, 1e-6)
    assert c["gradient_s"] == 0.6 and c["gradient_over_forward"] == 0.6 / c["forward_s"]
    assert (c["value_evaluations"], c["gradient_evaluations"], c["workers"]) == (2, 1, 1)
    assert rec["evaluations"] == len(pop.points) + 2 + 1
    assert c["optimiser_wall_s"] == pytest.approx(c["global_wall_s"] + c["local_wall_s"] + 0.1, rel=1e-12)
    assert 0 < c["global_wall_s"] and 0 < c["local_wall_s"] and c["global_wall_s"] + c["local_wall_s"] <= rec["elapsed"]
    assert c["local_status"].endswith("simplex(es))")
    # Ipopt's end is the best: it is the result
    assert rec["J_start"] == J0 and rec["J_after"] == 1e-9 and rec["status"] == "converged" and rec["iterations"] == 3
    np.testing.assert_array_equal(rec["theta"], found.theta + 0.001)
    assert rec["check"]["max_relative"] == 0.5
    np.testing.assert_array_equal(rec["check"]["at"], space.theta0)              # at the start, not the result
    assert said[0] == (f"tune {CASE}: 5 gains, 1 draw(s), J0 rms {math.sqrt(J0):.5g} rad; global phase: {n_global} "
                       "bandwidth-grid points, then Nelder-Mead (60 evaluations), then Ipopt (2 start(s))")
    assert said[1].startswith(f"  global phase: best rms {math.sqrt(tops[0].result['J']):.5g} rad, ")
    assert said[2].startswith(f"  local phase: best rms {math.sqrt(found.result['J']):.5g} rad, ")
    assert said[3] == "  gradient check at the start: max relative difference 0.5"


def test_hybrid_run_keeps_the_derivative_free_point_when_ipopt_ends_worse(paper, monkeypatch):
    rec, pop, ms, said, J0 = _hybrid(paper, monkeypatch, 1.0)
    found = pop.best()
    np.testing.assert_array_equal(rec["theta"], found.theta)
    assert rec["J_after"] == found.result["J"] and rec["optimiser_status"] == "Solve_Succeeded"
    assert rec["status"] == ("converged" if found.result["J"] < J0 else "not_improved")
    assert rec["iterations"] == 3                                # the Ipopt start still counts its iterations
    rec, pop, ms, said, J0 = _hybrid(paper, monkeypatch, 1e-12, feasible=False, starts=1)
    found = pop.best()
    assert rec["optimiser_status"] == "no feasible Ipopt end" and rec["J_after"] == found.result["J"]
    assert rec["status"] == ("budget_exhausted" if found.result["J"] < J0 else "not_improved") and len(ms["first"]) == 1



def test_bandwidth_first_scores_the_feasible_candidates(paper, monkeypatch):
    from frictionlab.tuning.objective import Problem

    problem = Problem(SHORT, CASE, None, True, (), 0.25, 0.5)
    case, space = paper.case(CASE), _space(paper, bandwidth=True)
    g = op.constraint_function(space, case, 1e-4)
    cands = [np.clip(np.log(w), space.lower, space.upper) for w in sp.bandwidth_candidates(case)]
    ok = [c for c in cands if np.all(_vec(g(c)) >= 0)]
    assert 0 < len(ok) < len(cands)
    best = ok[-1]

    class Ev:
        def __init__(self, J):
            self.J, self.seen = J, []

        def value(self, th):
            self.seen.append(np.array(th))
            return self.J(np.asarray(th))

    plain = []

    class Own:
        def __init__(self, p, *, workers):
            plain.append((p, workers))

        def __enter__(self):
            return Ev(lambda th: 7.0)

        def __exit__(self, *exc):
            return None

    monkeypatch.setattr(tune_mod, "Evaluator", Own)
    ev = Ev(lambda th: 1.0 + float(np.sum((th - best) ** 2)))
    th, J_first, J_start = tune_mod._bandwidth_first(ev, problem, space, case, 1e-4, 3)
    np.testing.assert_array_equal(ev.seen, ok)                     # infeasible candidates are not run
    np.testing.assert_array_equal(th, best)
    assert (J_first, J_start) == (1.0, 7.0)
    assert plain == [(Problem(SHORT, CASE, None, False, (), 0.25, 0.5), 3)]
    ev = Ev(lambda th: math.nan)
    th, J_first, J_start = tune_mod._bandwidth_first(ev, problem, space, case, 1e-4, 1)
    np.testing.assert_array_equal(th, space.theta0)
    np.testing.assert_array_equal(ev.seen[-1], space.theta0)          # the fallback is evaluated, once
    assert math.isnan(J_first) and len(ev.seen) == len(ok) + 1


def test_report_section_text_and_variants(paper, mixed, monkeypatch):
    from types import SimpleNamespace

    from frictionlab.tuning import report

    case = paper.case(CASE)
    c1 = dataclasses.replace(case, controller=dataclasses.replace(case.controller, kp=3.0))
    c2 = dataclasses.replace(case, controller=dataclasses.replace(case.controller, kp=4.0))
    sweep = [{"w_o": 10.0, "w_c": 20.0, "rms_rad": 2e-3, "feasible": True, "case": c1},
             {"w_o": 40.0, "w_c": 80.0, "rms_rad": 1e-3, "feasible": False, "case": c2},
             {"w_o": 50.0, "w_c": 90.0, "rms_rad": math.nan, "feasible": True, "case": case}]
    seen = {}
    monkeypatch.setattr(report, "bandwidth_sweep", lambda sc, name, workers: seen.setdefault("sweep", workers) and sweep)

    def compare(sc, variants, *, draws, seed, workers):
        seen.update(variants=variants, draws=draws, seed=seed, workers=workers)
        return [{"gains": k, "rms_nominal_rad": 1e-3 * (i + 1), "rms_draws_mean_rad": 2e-3, "rms_draws_worst_rad": 3e-3,
                 "rms_sampled_rad": math.nan if i == 0 else 4e-3, "rms_draws": [2e-3], "case": v}
                for i, (k, v) in enumerate(variants.items())]

    monkeypatch.setattr(report, "compare", compare)
    tuned = SimpleNamespace(toml=toml_out.tuned_toml(paper.source, CASE, {"controllers.npd.kd": 0.02}))
    md, (fig, axes), rows = report.report_section(paper, CASE, {"tuned": tuned, "by hand": c1}, bound_rms=2.5e-6,
                                                  draws=3, seed=4, workers=5)
    import matplotlib.pyplot as plt
    plt.close(fig)
    assert seen["sweep"] == 5 and (seen["draws"], seen["seed"], seen["workers"]) == (3, 4, 5)
    assert list(seen["variants"]) == ["paper", "tuned", "by hand", "best bandwidth", "best bandwidth, unconstrained"]
    v = seen["variants"]
    assert v["paper"] == case and v["tuned"].controller.kd == 0.02 and v["by hand"] is c1
    assert v["best bandwidth"] is c1 and v["best bandwidth, unconstrained"] is c2
    lines = md.splitlines()
    assert lines[:2] == ["## Tuned gains", ""]
    assert lines[2] == (f"Case `{CASE}`: RMS tracking error on the nominal plant and over 3 held-out friction draws "
                        f"({draws.distribution()[1]}; seed 10004), and in the sampled loop at 10 kHz with a 2^16 "
                        "encoder. Best bandwidth: ω_o = 10, ω_c = 20 rad/s, the best of a 3-point sweep that satisfies "
                        "the tuner's stability constraints (unconstrained best: ω_o = 40, ω_c = 80 rad/s).")
    table = [ln for ln in lines if ln.startswith("| ")]
    assert [c.strip() for c in table[1].split("|")[1:-1]] == ["paper", "l = (5, 500, 1e+03); kp = 2, kd = 0.015",
                                                             "1.000", "2.000", "3.000", "diverged"]
    assert [c.strip() for c in table[2].split("|")[1:-1]][2:] == ["2.000", "2.000", "3.000", "4.000"]
    assert [c.strip() for c in table[-1].split("|")[1:3]] == ["optimal-control bound", "(any controller, friction known)"]
    assert table[-1].split("|")[3].strip() == "0.0025" and rows[0]["gains"] == "paper"
    sweep[1]["feasible"] = True                                  # the best is feasible: one bandwidth row
    md, (fig, _), _ = report.report_section(paper, CASE, {}, workers=1)
    plt.close(fig)
    assert list(seen["variants"]) == ["paper", "best bandwidth"] and seen["draws"] == 16 and seen["seed"] == 0
    assert "unconstrained" not in md and "optimal-control bound" not in md and "seed 10000)" in md


def test_bandwidth_tune_records_the_knobs_and_the_gains_they_set(paper, monkeypatch):
    _fake_validation(monkeypatch, {})
    sc = scenario.parse(paper.source.replace("t_end = 20.0", "t_end = 0.3"))
    r = tune_mod.tune(sc, CASE, bandwidth=True, starts=1, max_iter=1, workers=1)
    knobs = ("bandwidth.w_o", "bandwidth.w_c")
    assert r.names == knobs and list(r.after)[:2] == list(knobs)
    start = sp.bandwidth_start(paper.case(CASE))
    assert [r.before[k] for k in knobs] == start
    gains = [k for k in r.after if not k.startswith("bandwidth.")]
    assert gains == ["observers.nonlinear.l1", "observers.nonlinear.l2", "observers.nonlinear.l3", "controllers.npd.kp",
                     "controllers.npd.kd"]
    assert {k: r.before[k] for k in gains} == {k: sp.current_value(paper.case(CASE), k) for k in gains}
    wo, wc = r.after["bandwidth.w_o"], r.after["bandwidth.w_c"]
    assert r.after["observers.nonlinear.l2"] == pytest.approx(3 * wo**2, rel=1e-12)
    assert r.after["controllers.npd.kd"] == pytest.approx(2 * 0.0025 * wc, rel=1e-12)
    head = r.toml.splitlines()
    assert head[1:8] == [f"# {k}: {r.before[k]:.6g} -> {r.after[k]:.6g}" for k in r.after]
    tuned = tomllib.loads(r.toml)
    assert "bandwidth" not in tuned and tuned["observers"]["nonlinear_tuned"]["l2"] == r.after["observers.nonlinear.l2"]


# --- seed-3 survivors (issue 23, docs/mutation.md): mutants the tests above let live

def test_compare_without_a_seed_draws_the_held_out_plants_of_seed_zero(paper, monkeypatch):
    from frictionlab.tuning import report

    seeds = []
    monkeypatch.setattr(report, "plant_draws", lambda plant, n, seed: seeds.append((n, seed)) or ["draw"] * n)
    monkeypatch.setattr(report, "_map", lambda tasks, workers: [0.0] * len(tasks))
    report.compare(paper, {"a": "CA"}, draws=3, workers=1)
    assert seeds == [(3, 0 + draws.HELD_OUT_OFFSET)]


def test_plot_comparison_labels_the_rms_axis_in_mrad():
    import matplotlib.pyplot as plt

    from frictionlab.tuning import report

    rows = [{"gains": "paper", "rms_nominal_rad": 2e-3, "rms_draws_mean_rad": 3e-3, "rms_draws": [1e-3]}]
    fig, axes = report.plot_comparison(rows, [{"w_o": 1.0, "w_c": 2.0, "rms_rad": 1e-3, "feasible": True}])
    try:
        assert axes[0].get_ylabel() == "RMS tracking error [mrad]" and axes[1].get_ylabel() == "ω_o [rad/s]"
    finally:
        plt.close(fig)


def test_derivative_free_bandwidth_candidates_outside_the_box_are_scored_clipped_to_it(drive, monkeypatch):
    """Two candidates a million times above and below the rule's first: they are evaluated on
    the upper and the lower bound, after the start (and its projection) and the real candidates."""
    real = sp.bandwidth_candidates
    monkeypatch.setattr(sp, "bandwidth_candidates",
                        lambda case: real(case) + [[1e6 * w for w in real(case)[0]], [1e-6 * w for w in real(case)[0]]])

    class Scored(Exception):
        pass

    def minimise(method, pop, *a, **kw):
        raise Scored([p.theta for p in pop.points])

    monkeypatch.setattr(search, "minimise", minimise)
    with pytest.raises(Scored) as got:
        search.derivative_free_run(drive, "cmaes", CASE, params=None, bandwidth=True, plants=(), effort_weight=0.0,
                                   Ts=1e-3, noise_seeds=1, max_torque_rate=None, max_evals=6, workers=1,
                                   scheduler=None, seed=0, say=lambda s: None)
    space = _space(drive, bandwidth=True)
    (thetas,) = got.value.args
    np.testing.assert_array_equal(thetas[-2:], [space.upper, space.lower])


# --- seed-4 survivors (issue 23, docs/mutation.md): mutants the tests above let live

def test_multistart_with_a_sample_time_ends_inside_the_euler_constraints(paper):
    """The scenario's gains are the quadratic's minimum and meet the continuous margins, but the
    controller's Euler margin fails at Ts = 1 ms: Ipopt must leave them for the Euler boundary."""
    s, case = _space(paper), paper.case(CASE)
    euler = op.constraint_function(s, case, 1e-3)
    assert np.all(_vec(op.constraint_function(s, case, None)(s.theta0)) >= 0) and np.min(_vec(euler(s.theta0))) < -1
    (r,) = op.multistart(_QuadEvaluator(s.theta0), s, case, op.Options(starts=1, Ts=1e-3), scale=1.0)
    assert r.status == "Solve_Succeeded" and r.feasible
    assert np.min(_vec(euler(r.theta))) >= -op.FEAS_TOL


def test_compare_worst_draw_includes_the_first_draw(paper, monkeypatch):
    from frictionlab.tuning import report

    # per gain set: nominal, sampled, then the three draws, the first of them the worst
    monkeypatch.setattr(report, "_map", lambda tasks, workers: [1.0, 2.0, 9.0, 3.0, 4.0])
    (row,) = report.compare(paper, {"a": "CA"}, draws=3, seed=0, workers=1)
    assert row["rms_draws_worst_rad"] == 9.0 and row["rms_draws"] == [9.0, 3.0, 4.0]


DF_KW = dict(params=None, bandwidth=False, effort_weight=0.0, Ts=1e-3, max_torque_rate=None, max_evals=8, seed=0,
             say=lambda s: None)


def test_derivative_free_run_samples_the_robust_plant_draws(drive, monkeypatch):
    """The sampled problem (the objective every worker evaluates) carries the friction draws."""
    plants = tuple(draws.plant_draws(drive.plant, 2, 0))
    stop_at(monkeypatch, noisy, "prepared")                    # before anything is compiled or run
    with pytest.raises(Stopped) as got:
        search.derivative_free_run(drive, "de", CASE, plants=plants, noise_seeds=2, workers=1, scheduler=None, **DF_KW)
    ((problem,), _) = got.value.args
    assert problem.plants == plants and problem.seeds == noisy.tuning_seeds(drive, 2)


def test_derivative_free_run_on_a_dask_scheduler_scores_in_batches_of_64(drive, monkeypatch):
    """With a scheduler the population is split into 64 jobs (the cluster's width is unknown),
    else into one per worker; the executor is stubbed (no Dask cluster, see conftest)."""
    from types import SimpleNamespace

    monkeypatch.setattr(noisy, "prepared", lambda p: SimpleNamespace(case=drive.case(CASE), space=_space(drive)))
    monkeypatch.setattr(noisy, "evaluate_case", lambda p, c: {"J": 1.0, "failed": "", "rate_rms_Nm_per_s": 1.0})
    made = []
    monkeypatch.setattr(search, "executor", lambda problem, n, scheduler: made.append((n, scheduler)) or "EX")
    stop_at(monkeypatch, search, "Population")
    for workers, scheduler, n_jobs in ((2, "tcp://127.0.0.1:8786", 64), (3, None, 3)):
        with pytest.raises(Stopped) as got:
            search.derivative_free_run(drive, "de", CASE, plants=(), noise_seeds=1, workers=workers,
                                       scheduler=scheduler, **DF_KW)
        (problem, g, J_start, rate, ex, n), _ = got.value.args
        assert made.pop() == (workers, scheduler) and (ex, n) == ("EX", n_jobs)
