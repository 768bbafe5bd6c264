"""The parametric sampled loop: built once per structure, the same numbers as the step with the
parameters baked in, the per-sample rate limit, the sample-count limit and the disk cache."""

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from frictionlab import compiled, scenario
from frictionlab.controllers.pd import control_function
from frictionlab.errors import ConfigError
from frictionlab.integrate import Horizon
from frictionlab.model.actuator import Actuator
from frictionlab.model.reference import reference_function
from frictionlab.sampled import (SAMPLED_PARAM_NAMES, observer_step_function, observer_vector, sample_step_function,
                                 simulate_sampled)
from frictionlab.sampled import parametric
from frictionlab.sampled.plant_step import plant_step_function, substeps

SC = scenario.load("paper")
ROOT = Path(__file__).resolve().parents[1]
needs_cc = pytest.mark.skipif(shutil.which(os.environ.get("CC", "cc")) is None, reason="no C compiler")


def test_param_names_extend_the_loop_parameters():
    from frictionlab.loop.parametric import PARAM_NAMES

    assert SAMPLED_PARAM_NAMES[:len(PARAM_NAMES)] == PARAM_NAMES
    assert SAMPLED_PARAM_NAMES[len(PARAM_NAMES):] == ("observer.lc1", "observer.lc2", "observer.lc3")


@pytest.mark.parametrize("compiled_", [False, pytest.param(True, marks=needs_cc)])
def test_new_parameters_reuse_the_built_loop_and_match_the_baked_step(compiled_):
    """Three parameter sets of one structure: one build; each run equals the loop on the step
    with that set's numbers baked in as constants (sample_step_function, built independently of
    the parameter vector) to round-off."""
    case = SC.case("npd_nl_rej")
    variants = [case,
                dataclasses.replace(case, controller=dataclasses.replace(case.controller, kp=3.0, kd=0.02)),
                dataclasses.replace(case, observer=dataclasses.replace(case.observer, l1=8.0, a=0.5))]
    plant2 = dataclasses.replace(SC.plant, m=0.003, friction=dataclasses.replace(SC.plant.friction, Fc=0.2))
    kw = dict(Ts=2e-4, horizon=Horizon(t_end=0.4, dt_out=2e-3), encoder_counts=2**16, noise_std=2e-6, seed=5,
              actuator=Actuator(u_max=0.3), compiled=compiled_)
    first = simulate_sampled(SC.plant, SC.reference, variants[0], **kw)
    n_runners = len(parametric._RUNNERS)
    for plant, c in [(SC.plant, variants[1]), (plant2, variants[2]), (plant2, variants[0])]:
        res = simulate_sampled(plant, SC.reference, c, **kw)
        assert len(parametric._RUNNERS) == n_runners      # no new loop for a new parameter set
        assert res.build_wall_s < first.build_wall_s or first.build_wall_s == 0
        step = sample_step_function(plant, SC.reference, c, Ts=kw["Ts"], actuator=kw["actuator"])
        ref = simulate_sampled(plant, SC.reference, c, step=step, **{**kw, "compiled": False})
        # The same operations in the same order on the same numbers (the Euler step groups
        # Ts·l3 as CasADi's constant folding does), compiled without contraction or not: equal
        # bit for bit. With quantisation, any rounding difference would grow to ~1e-3 here.
        for name in ("x", "v", "z", "xhat", "vhat", "Fhat", "u"):
            np.testing.assert_array_equal(getattr(res, name), getattr(ref, name), err_msg=name)
        assert res.metrics == ref.metrics


# ---------------------------------------------------------------- rate limit

def _python_reference(case, Ts, t_end, act, delay, x0):
    """The loop sample by sample in Python: sample, observer update with the applied torque,
    saturated control, the delay, then u_a = u_a[k−1] + clip(target − u_a[k−1], ±rate·Ts), plant."""
    obs, ctl = observer_step_function("euler"), control_function()
    po, pc = observer_vector(case.observer, Ts, "euler"), case.controller.vector()
    ref = reference_function(SC.reference)
    pstep = plant_step_function(SC.plant, SC.reference, Ts, substeps(Ts))
    N = int(round(t_end / Ts))
    x, q = np.array(x0, dtype=float), np.zeros(2)
    xh, ua, uc_prev = np.zeros(3), 0.0, 0.0
    X, U = [x.copy()], []
    for k in range(N):
        t = k * Ts
        xh = np.asarray(obs(xh, x[0], ua, po)).ravel()
        uc = float(np.clip(float(ctl(np.array([float(v) for v in ref(t)]), xh, pc)), -act.u_max, act.u_max))
        target = uc_prev if delay else uc
        ua = ua + float(np.clip(target - ua, -act.rate_max * Ts, act.rate_max * Ts))
        xn, qn = pstep(t, x, q, ua)
        x, q = np.asarray(xn).ravel(), np.asarray(qn).ravel()
        X.append(x.copy())
        U.append(ua)
        uc_prev = uc
    return np.array(X), np.array(U), q


@pytest.mark.parametrize("delay", [False, True])
def test_rate_limit_bounds_the_applied_torque_per_sample_and_matches_a_python_loop(delay):
    case, Ts, t_end = SC.case("npd_nl_rej"), 5e-4, 0.3
    act = Actuator(u_max=0.3, rate_max=3.0)      # the 0.05 rad initial offset asks for far faster slews
    res = simulate_sampled(SC.plant, SC.reference, case, Ts=Ts, horizon=Horizon(t_end=t_end, dt_out=Ts), delay=delay,
                           actuator=act, every_sample=True, x0=[0.05, 0.0, 0.0])
    du = np.diff(res.u[:-1])                     # the last entry repeats the one before (see simulate_sampled)
    step = act.rate_max * Ts
    assert np.max(np.abs(du)) <= step * (1 + 1e-12)
    assert np.sum(np.abs(du) >= step * (1 - 1e-9)) >= 10   # the limit binds
    X, U, q = _python_reference(case, Ts, t_end, act, delay, [0.05, 0.0, 0.0])
    # The same arithmetic, one function call at a time instead of one graph: round-off only.
    np.testing.assert_allclose(res.u[:-1], U, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.c_[res.x, res.v, res.z], X, rtol=1e-11, atol=1e-14)
    assert res.metrics["effort_N2m2s"] == pytest.approx(q[1], rel=1e-11)


def test_infinite_rate_is_the_unlimited_loop():
    kw = dict(Ts=1e-4, horizon=Horizon(t_end=0.2), actuator=Actuator(u_max=0.3), compiled=False)
    a = simulate_sampled(SC.plant, SC.reference, SC.case("pd_lin_rej"), **kw)
    b = simulate_sampled(SC.plant, SC.reference, SC.case("pd_lin_rej"),
                         **{**kw, "actuator": Actuator(u_max=0.3, rate_max=1e12)})
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-15)


# ---------------------------------------------------------------- sizes

@pytest.mark.parametrize("every_sample", [False, True])
def test_huge_sample_count_is_a_config_error_before_allocating(every_sample):
    hz = Horizon(t_end=1e9, dt_out=1e3)          # 1e6 output points: a valid horizon
    with pytest.raises(ConfigError, match=r"horizon.t_end = 1000000000.0 s at sampling.Ts = 0.0001 s is 1e\+13 "
                                          r"samples: too many \(the limit is 9,523,809 samples at this Ts"):
        simulate_sampled(SC.plant, SC.reference, SC.case("pd_true"), Ts=1e-4, horizon=hz, every_sample=every_sample)


def test_padding_runs_whole_chunks():
    for n_blocks, stride in [(1, 1), (3, 7), (101, 1), (20001, 10), (2049, 1)]:
        n = parametric.padded_length(n_blocks, stride)
        k = parametric.chunk_blocks(n_blocks, stride)
        assert n >= n_blocks * stride and n % (k * stride) == 0 and n - n_blocks * stride < k * stride


# ---------------------------------------------------------------- disk cache

_CHILD = """
import json, sys
from frictionlab import compiled, scenario
from frictionlab.integrate import Horizon
from frictionlab.sampled import simulate_sampled
sc = scenario.load("paper")
r = simulate_sampled(sc.plant, sc.reference, sc.case("pd_lin_rej"), Ts=1e-4, horizon=Horizon(t_end=0.01, dt_out=1e-4))
print(json.dumps({"counts": compiled.COUNTS, "rms": r.metrics["rms_rad"], "compiled": r.stats["compiled"]}))
"""


@needs_cc
def test_second_process_loads_the_compiled_loop_from_disk(tmp_path):
    env = {**os.environ, "FRICTIONLAB_CACHE_DIR": str(tmp_path / "cache"),
           "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    runs = [json.loads(subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True,
                                      check=True).stdout.strip().splitlines()[-1]) for _ in range(2)]
    assert runs[0]["counts"]["built"] >= 1 and runs[0]["compiled"] == 1
    assert runs[1]["counts"]["built"] == 0 and runs[1]["counts"]["disk"] >= 1
    assert runs[0]["rms"] == runs[1]["rms"]


def test_simulate_command_names_the_huge_sample_count(tmp_path, capsys):
    from frictionlab.cli import main

    path = tmp_path / "huge.toml"
    path.write_text(SC.source.replace("t_end = 20.0", "t_end = 1e9").replace("dt_out = 0.001", "dt_out = 1000.0")
                    + "\n[sampling]\nTs = 1e-4\n")
    assert main(["simulate", str(path), "--case", "pd_true"]) == 2
    err = capsys.readouterr().err
    assert "horizon.t_end = 1000000000.0" in err and "limit is" in err


def test_without_a_compiler_the_loop_runs_in_the_virtual_machine(monkeypatch, caplog):
    monkeypatch.setenv("CC", "/nonexistent/frictionlab-cc")
    monkeypatch.setattr(compiled, "_warned", False)
    kw = dict(Ts=3e-4, horizon=Horizon(t_end=0.03, dt_out=3e-4), encoder_counts=2**14)
    with caplog.at_level("WARNING", logger="frictionlab"):
        a = simulate_sampled(SC.plant, SC.reference, SC.case("pd_nl_rej"), **kw)
    b = simulate_sampled(SC.plant, SC.reference, SC.case("pd_nl_rej"), compiled=False, **kw)
    assert a.stats["compiled"] == 0
    assert sum("virtual machine" in r.getMessage() for r in caplog.records) == 1
    np.testing.assert_array_equal(a.x, b.x)
