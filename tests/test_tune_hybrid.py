"""``--method auto`` on the continuous objective is ``grid+gradient`` (issue 18, the continuous
target): the bandwidth grid mapped into the gains' box first, then Ipopt from its best points, a
result never worse than the grid's best, inside the box and the stability constraints."""

import math

import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.tuning import grid, search
from frictionlab.tuning import optimise as op
from frictionlab.tuning import space as sp
from frictionlab.tuning.objective import Problem, built, raw_toml
from frictionlab.tuning.tune import tune
from test_tune import short


def test_auto_runs_the_grid_then_nelder_mead_then_ipopt_from_the_best_point(paper, monkeypatch):
    calls, pops = [], []
    real_scan, real_nm, real_multistart = grid.scan, search.nelder_mead, op.multistart

    def scan(pop, groups, workers):
        calls.append("grid")
        pops.append(pop)
        real_scan(pop, groups, workers)

    def nelder_mead(pop, x0, lower, upper, **kw):
        calls.append("local")
        best = min((p for p in pop.points if p.feasible), key=lambda p: p.result["J"])
        assert np.array_equal(x0, best.theta)               # from the grid's best point
        return real_nm(pop, x0, lower, upper, **kw)

    def multistart(ev, space, case, opts, **kw):
        calls.append("gradient")
        assert np.array_equal(kw["first"][0], pops[0].best().theta)   # Ipopt from the best point so far
        return real_multistart(ev, space, case, opts, **kw)

    monkeypatch.setattr(grid, "scan", scan)
    monkeypatch.setattr(search, "nelder_mead", nelder_mead)
    monkeypatch.setattr(op, "multistart", multistart)
    text = short(paper, 1.0)
    r = tune(scenario.parse(text), "npd_nl_rej", starts=1, max_iter=2)
    s = r.summary()
    assert calls == ["grid", "local", "gradient"] and s["method"] == "grid+gradient"
    points, c = pops[0].points, s["costs"]
    assert c["global_evaluations"] <= grid.GRID_POINTS + len(sp.bandwidth_candidates(paper.case("npd_nl_rej")))
    assert c["global_evaluations"] + c["local_evaluations"] == len(points)
    assert grid.LOCAL_EVALS <= c["local_evaluations"] <= grid.LOCAL_EVALS + 6   # scipy may finish a shrink step
    ok = [p.result["J"] for p in points if p.feasible]
    assert ok and r.objective_after <= min(ok)              # never worse than the derivative-free phases
    assert math.isfinite(s["gradient_check"]) and len(s["gradient_detail"]["adjoint"]) == 5   # checked, after the search
    # Every point scored and the result: inside the gains' box and the stability constraints.
    _, case, space, _, _ = built(Problem(text, "npd_nl_rej"))
    g = op.constraint_function(space, case, 1e-4)
    lo, hi = np.array(space.lower) - 1e-12, np.array(space.upper) + 1e-12
    theta = np.log([r.after[n] for n in space.names])
    for th in [p.theta for p in points] + [theta]:
        assert np.all(th >= lo) and np.all(th <= hi)
    assert all(np.all(np.asarray(g(p.theta)).ravel() >= -1e-6) for p in points if p.feasible)
    assert np.all(np.asarray(g(theta)).ravel() >= -1e-6)


def test_grid_points_are_the_bandwidth_rule_clipped_into_the_gains_box(paper):
    """A grid point maps through Gao's rule (l3 = ω_o³, kd = 2·m·ω_c) and is clipped to the gains'
    bounds; a tuned gain the rule does not set (eps) keeps its start value."""
    case = paper.case("npd_nl_rej")
    raw = raw_toml(paper.source)
    params = "observers.nonlinear.l3,observers.nonlinear.eps,controllers.npd.kd"
    space = sp.make_space(raw, case, "npd_nl_rej", params, bandwidth=False)
    bw = sp.make_space(raw, case, "npd_nl_rej", None, bandwidth=True)
    th = grid.to_space(space, case, bw, np.log([20.0, 100.0]))
    assert np.exp(th) == pytest.approx([20.0 ** 3, case.observer.eps, 2 * case.controller.m * 100.0], rel=1e-12)
    top = grid.to_space(space, case, bw, np.array(bw.upper))     # ω_o·100: l3 = 2e8, beyond 1000·100
    assert th.shape == top.shape and top[0] == space.upper[0]
    groups = grid.points(space, case, bw)
    flat = [tuple(t) for gr in groups for t in gr]
    assert len(flat) == len(set(flat)) and all(np.all(t >= space.lower) and np.all(t <= space.upper) for t in map(np.array, flat))
    levels = grid.nested_grid([0.0, 0.0], [1.0, 1.0])
    first, second = next(levels), next(levels)
    assert len(first) == 9 and len(second) == 16          # the 5x5 grid holds the 3x3 one


def test_method_gradient_and_bandwidth_keep_the_multistart_alone(paper, monkeypatch):
    """--method gradient (and auto with --bandwidth) run no grid: the multi-start from the
    scenario's gains (or the rule's best candidate), the gradient check first, 3 starts by default."""
    def no_grid(*a, **k):
        raise AssertionError("the grid ran")

    monkeypatch.setattr(grid, "scan", no_grid)
    sc = scenario.parse(short(paper, 0.5))
    r = tune(sc, "npd_nl_rej", method="gradient", max_iter=1)
    assert r.method == "gradient" and len(r.starts) == 3
    assert r.starts[0]["from"] == pytest.approx({n: r.before[n] for n in r.names}, rel=1e-12)
    assert tune(sc, "npd_nl_rej", bandwidth=True, starts=1, max_iter=1).method == "gradient"


def test_an_option_auto_does_not_read_names_auto_and_what_it_chose():
    from frictionlab.errors import ConfigError

    with pytest.raises(ConfigError, match=r"^--max-evals = 10 is for the derivative-free methods \(--method cmaes or "
                                          r"de\); this run is --method auto, which runs grid\+gradient here$"):
        tune("paper", "npd_nl_rej", max_evals=10)
    with pytest.raises(ConfigError, match=r"this run: --method auto, which runs grid\+gradient here, scenario "
                                          r"'paper' has no \[sampling\]\)$"):
        tune("paper", "npd_nl_rej", noise_seeds=2)
    with pytest.raises(ConfigError, match=r"this run is --method gradient$"):
        tune("paper", "npd_nl_rej", method="gradient", max_evals=10)
