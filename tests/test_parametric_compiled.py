"""The compiled continuous loop (CVODES on generated C, the default of ``simulate``) against the
virtual-machine loop; build times in the result; the horizon's size limit."""

import logging

import numpy as np
import pytest

from frictionlab import compiled as C
from frictionlab.errors import ConfigError
from frictionlab.integrate import MAX_OUTPUT_POINTS, Horizon, Tolerances
from frictionlab.loop import simulate
from frictionlab.loop.parametric import _built, loop_function, param_vector, structure_of

SERIES = ("x", "v", "z", "xhat", "vhat", "Fhat", "u", "F", "xr", "vr")


@pytest.mark.parametrize("name", ["npd_nl_rej", "pd_true"])
def test_compiled_loop_equals_virtual_machine(paper, name):
    # The same expressions, the Jacobian formed block by block as CVODES forms it, no FMA
    # contraction: CVODES takes the same steps on both (equal statistics) and the trajectories
    # agree to round-off (measured: bit for bit). 2 s covers the breakaway and a velocity reversal.
    case = paper.case(name)
    hz = Horizon(t_end=2.0, dt_out=1e-3)
    vm, cc = (simulate(paper.plant, paper.reference, case, horizon=hz, tol=paper.tolerances,
                       actuator=paper.actuator, compiled=c) for c in (False, True))
    assert _built(structure_of(case, paper.reference, hz, paper.tolerances, paper.actuator), True) \
        .integrator.oracle().is_a("External") or C.COUNTS["fallback"]
    assert vm.stats == cc.stats
    for k in SERIES:
        np.testing.assert_allclose(getattr(cc, k), getattr(vm, k), rtol=0, atol=1e-12, err_msg=k)
    assert cc.metrics == pytest.approx(vm.metrics, rel=1e-12, abs=0)


def test_build_time_is_reported_and_near_zero_when_cached(paper):
    case = paper.case("npd_nl_rej")
    hz = Horizon(t_end=0.5, dt_out=1e-2)
    tol = Tolerances(rtol=1e-6, atol=1e-8)   # a structure no other test builds
    first = simulate(paper.plant, paper.reference, case, horizon=hz, tol=tol, actuator=paper.actuator)
    second = simulate(paper.plant, paper.reference, case, horizon=hz, tol=tol, actuator=paper.actuator)
    assert first.build_wall_s > 0 and second.build_wall_s >= 0
    # in-process: a cache look-up, not a build (a build is >= tens of ms: symbolic loop + CVODES)
    assert second.build_wall_s < 0.2 * first.build_wall_s
    s = second.summary()
    assert s["build_wall_s"] == second.build_wall_s and s["sim_wall_s"] == second.sim_wall_s


def test_no_compiler_runs_the_virtual_machine_with_one_warning(paper, monkeypatch, caplog, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setattr(C, "_warned", False)
    monkeypatch.setattr(C, "_loaded", {})
    _built.cache_clear()
    try:
        case = paper.case("pd_nl")
        hz = Horizon(t_end=0.5, dt_out=1e-3)
        with caplog.at_level(logging.WARNING, logger="frictionlab"):
            res = simulate(paper.plant, paper.reference, case, horizon=hz, tol=paper.tolerances, actuator=paper.actuator)
        assert len(caplog.records) == 1
        vm = simulate(paper.plant, paper.reference, case, horizon=hz, tol=paper.tolerances, actuator=paper.actuator,
                      compiled=False)
        np.testing.assert_array_equal(res.x, vm.x)
    finally:
        _built.cache_clear()   # later tests get compiled loops again


def test_default_loop_function_stays_differentiable(paper):
    # The tuning work takes ca.gradient of "ise" through loop_function: the default is the VM loop.
    import casadi as ca

    case = paper.case("npd_nl_rej")
    st = structure_of(case, paper.reference, Horizon(t_end=0.2, dt_out=0.2), paper.tolerances, paper.actuator,
                      outputs=False)
    f = loop_function(st)
    x0, p = ca.MX.sym("x0", st.nx), ca.MX.sym("p", 22)
    g = ca.Function("g", [x0, p], [ca.gradient(f(x0=x0, p=p)["ise"], p)])
    pv = param_vector(paper.plant, case, paper.actuator)
    grad = np.asarray(g(np.zeros(st.nx), pv)).ravel()
    i = 13   # controller.kp: central difference as the independent reference
    h = 1e-4 * pv[i]
    ise = lambda q: float(f(x0=np.zeros(st.nx), p=q)["ise"])  # noqa: E731
    fd = (ise(pv + h * np.eye(22)[i]) - ise(pv - h * np.eye(22)[i])) / (2 * h)
    assert grad[i] == pytest.approx(fd, rel=1e-3)


@pytest.mark.parametrize("t_end, dt_out", [(1e9, 1e-3), (1e4, 1e-6)])
def test_huge_output_grid_is_a_config_error(t_end, dt_out):
    with pytest.raises(ConfigError, match=r"dt_out = .*t_end = .*limit is 1e\+07") as exc:
        Horizon(t_end=t_end, dt_out=dt_out)
    assert repr(dt_out) in str(exc.value)
    Horizon(t_end=MAX_OUTPUT_POINTS * 1e-3, dt_out=1e-3)   # the limit itself is allowed


def test_simulate_command_json_has_both_wall_times(capsys, tmp_path):
    import json

    from frictionlab import scenario
    from frictionlab.cli import main

    path = tmp_path / "short.toml"
    path.write_text(scenario.preset_text("paper").replace("t_end = 20.0", "t_end = 1.0"))
    assert main(["simulate", str(path), "--json", "--case", "pd_nl"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["sim_wall_s"] > 0 and row["build_wall_s"] >= 0
    assert main(["simulate", str(path), "--case", "pd_nl"]) == 0
    assert "build_s" in capsys.readouterr().out
