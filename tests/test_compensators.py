"""The compensator interface (issue 20): the registry, bad input, the built-in kinds through the
loop, a user's kind by import path, and the conformance every registered kind must pass."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.compensators import registry
from frictionlab.compensators.base import SIGNAL_NAMES, ControllerKind, ObserverKind
from frictionlab.controllers.pd import NPD, PD, control_law
from frictionlab.errors import ConfigError
from frictionlab.integrate import Horizon
from frictionlab.loop.closed import Case, simulate
from frictionlab.loop.parametric import PARAM_NAMES, param_names, param_vector, structure_of
from frictionlab.observers.eso import ESO
from frictionlab.observers.lugre_known import LuGreKnown
from frictionlab.observers.true_states import TrueStates

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "user_observer"
PAPER = scenario.load("paper")


def _env(extra: Path | None = None) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src")] + ([str(extra)] if extra else []))
    return env


def _cli() -> list[str]:
    return [sys.executable, "-m", "frictionlab.cli"]


# ---------------------------------------------------------------------------------------------
# The registry: names, import paths, and each kind of bad input a ConfigError naming the table
# ---------------------------------------------------------------------------------------------
def test_names_resolve_to_the_built_in_kinds():
    assert registry.observer_kind("eso") is ESO and registry.observer_kind("none") is TrueStates
    assert registry.observer_kind("lugre") is LuGreKnown
    assert registry.controller_kind("pd") is PD and registry.controller_kind("npd") is NPD
    assert registry.observer_kind("frictionlab.observers.eso:ESO") is ESO
    assert {"eso", "none", "lugre"} <= set(registry.known("observer"))
    assert NPD().a == pytest.approx(1 / 3) and NPD().kind == "npd" and PD().kind == "pd"
    assert registry.kind_name(ESO()) == "eso" and registry.kind_name(NPD) == "npd"


def test_the_baseline_table_names_its_modules_and_a_missing_module_is_an_unknown_kind(monkeypatch):
    for name in ("dob", "ladrc", "smo", "feedforward"):
        assert registry.OBSERVER_TABLE[name].startswith(f"frictionlab.compensators.{name}:")
    assert registry.CONTROLLER_TABLE["pid"] == "frictionlab.compensators.feedforward:PID"
    monkeypatch.setitem(registry.OBSERVER_TABLE, "ghost", "frictionlab.compensators.ghost:Ghost")
    with pytest.raises(ConfigError, match=r"\[observers.g\]: kind = 'ghost' is not a known observer kind; known: \[.*'eso'"):
        registry.observer_kind("ghost", "[observers.g]")
    assert "ghost" not in registry.known("observer")


@pytest.mark.parametrize("kind, message", [
    ("nope", r"kind = 'nope' is not a known observer kind; known: \[.*'eso', .*'lugre', 'none'"),
    ("no_such_module_x:Obs", r"kind = 'no_such_module_x:Obs' does not import: ModuleNotFoundError"),
    ("frictionlab.observers.eso:Nope", r"does not import: module 'frictionlab.observers.eso' has no 'Nope'"),
    ("frictionlab.observers.eso:", r"an import path is \"package.module:Class\""),
    ("frictionlab.errors:ConfigError", r"is not an observer kind: it lacks STATES, SIGNALS, rhs"),
])
def test_bad_observer_kind_is_named_in_the_scenario(kind, message):
    text = scenario.preset_text("paper") + f'\n[observers.bad]\nkind = "{kind}"\n'
    with pytest.raises(ConfigError, match=r"\[observers.bad\]") as info:
        scenario.parse(text)
    assert info.match(message)


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """Write a module ``name`` with ``source`` into a folder on sys.path (removed afterwards)."""
    def write(name: str, source: str):
        (tmp_path / f"{name}.py").write_text(source)
        monkeypatch.syspath_prepend(str(tmp_path))
        monkeypatch.delitem(sys.modules, name, raising=False)
    return write


def test_a_class_missing_a_member_is_named(user_module):
    user_module("halfdone", "from dataclasses import dataclass\n"
                "@dataclass(frozen=True)\nclass Half:\n    STATES = ()\n    def param_names(self): return ()\n")
    with pytest.raises(ConfigError, match=r"\[observers.h\] \(kind = 'halfdone:Half'\): class halfdone.Half is not "
                                          r"an observer kind: it lacks SIGNALS, rhs, step, estimates"):
        registry.observer_kind("halfdone:Half", "[observers.h]")
    with pytest.raises(ConfigError, match=r"is not a controller kind: it lacks law"):
        registry.controller_kind("halfdone:Half", "[controllers.h]")


@pytest.mark.parametrize("table, message", [
    ('[observers.o]\nkind = "eso"\nl1 = -5.0', r"\[observers.o\]: ESO.l1 = -5.0 is invalid: must be > 0"),
    ('[observers.o]\nkind = "lugre"\nk = -1.0', r"\[observers.o\]: LuGreKnown.k = -1.0 is invalid: must be >= 0"),
    ('[observers.o]\nkind = "lugre"\nl1 = 3.0', r"\[observers.o\]: unknown key\(s\) \['l1'\]; allowed: \['kind', 'k', 'sigma0',"),
    ('[controllers.c]\nkind = "npd"\nkp = 0.0', r"\[controllers.c\]: NPD.kp = 0.0 is invalid: must be > 0"),
    ('[controllers.c]\nkind = "pdq"', r"\[controllers.c\]: kind = 'pdq' is not a known controller kind; known: \[.*'npd', 'pd'"),
])
def test_bad_parameters_are_refused_before_any_run(table, message):
    with pytest.raises(ConfigError, match=message):
        scenario.parse(scenario.preset_text("paper") + "\n" + table + "\n")


def test_a_parameter_vector_of_the_wrong_length_is_refused():
    assert registry.from_vector(ESO, ESO().vector()) == ESO()
    assert registry.from_vector(PD, PD(rejection=True).vector()) == PD(rejection=True)
    with pytest.raises(ConfigError, match=r"observers.x: 5 parameters given, ESO takes 6: \['l1', 'l2', 'l3', 'a', 'eps', 'm'\]"):
        registry.from_vector(ESO, [1.0] * 5, "observers.x")
    with pytest.raises(ConfigError, match=r"p must have 22 entries \(param_names of its structure\)"):
        from frictionlab.loop.parametric import evaluate

        case = PAPER.case("pd_lin_rej")
        evaluate(structure_of(case, PAPER.reference, Horizon(0.1, 0.1), PAPER.tolerances), np.ones(21), case="c")


def test_register_a_kind_through_the_python_api(monkeypatch):
    @dataclasses.dataclass(frozen=True)
    class Slow(ESO):
        kind = "slow_eso"

    monkeypatch.delitem(registry.OBSERVER_KINDS, "slow_eso", raising=False)
    registry.register_observer(Slow)
    try:
        assert registry.observer_kind("slow_eso") is Slow and "slow_eso" in registry.known("observer")
    finally:
        registry.OBSERVER_KINDS.pop("slow_eso")
    with pytest.raises(ConfigError, match="is not an observer kind: it lacks"):
        registry.register_observer(int)


# ---------------------------------------------------------------------------------------------
# The loop reads only the interface; the paper's numbers are unchanged (tests/test_reproduce.py,
# test_study_values.py... hold the stored values); these pin the layout and the rejection term
# ---------------------------------------------------------------------------------------------
def test_param_names_per_structure():
    hz, tol = Horizon(1.0, 0.1), PAPER.tolerances
    eso = structure_of(PAPER.case("npd_nl_rej"), PAPER.reference, hz, tol)
    none = structure_of(PAPER.case("pd_true"), PAPER.reference, hz, tol)
    assert param_names(eso) == PARAM_NAMES and len(PARAM_NAMES) == 22 and eso.nx == 6
    assert param_names(none) == tuple(n for n in PARAM_NAMES if not n.startswith("observer.")) and none.nx == 3
    mb = Case("mb", PD(rejection=True), LuGreKnown())
    st = structure_of(mb, PAPER.reference, hz, tol)
    assert param_names(st)[7:14] == ("observer.k", "observer.sigma0", "observer.sigma1", "observer.sigma2",
                                     "observer.Fc", "observer.Fs", "observer.vs") and st.nx == 4
    assert param_vector(PAPER.plant, mb).size == len(param_names(st))
    assert Case("t", PD(), TrueStates()).observer is None   # one spelling of "no observer"


def test_rejection_of_f_hat_is_bit_identical_to_minus_m_delta_hat():
    # law(.., (x̂, v̂, F̂ = −m·δ̂)) against the ESO-era control_law(.., (x̂, v̂, δ̂)): rej ∈ {0, 1}
    # makes +rej·(−m·δ̂) and −rej·m·δ̂ the same IEEE number, so the seven cases stay bit for bit.
    rng = np.random.default_rng(4)
    for rej in (False, True):
        for a in (1.0, 1 / 3):
            pd = PD(kp=2.0, kd=0.015, a=a, m=0.0025, feedforward=True, rejection=rej)
            for _ in range(50):
                ref, (x, v, d) = rng.normal(0, 1, 3), rng.normal(0, [0.5, 1.0, 80.0])
                old = float(control_law(ca.DM(ref), ca.DM([x, v, d]), ca.DM(pd.vector())))
                new = float(pd.law(ca.DM(ref), ca.DM([x, v, -(pd.m * d)]), ca.DM(pd.vector()), ca.DM(0, 1)))
                assert new == old


def test_model_based_is_an_ordinary_case_from_the_scenario():
    """A [observers] kind = "lugre" case is the model-based rung: the same numbers as
    ladder's spelling of it (k = 10: 2.5675e-3 rad over 5 s, test_model_based.py)."""
    from frictionlab.ocp.ladder import model_based_case

    text = scenario.preset_text("paper") + ('\n[observers.mb]\nkind = "lugre"\nk = 10.0\n'
                                           '[controllers.mbpd]\nfeedforward = true\n'
                                           '[[cases]]\nname = "mb"\nobserver = "mb"\ncontroller = "mbpd"\nrejection = true\n')
    sc = scenario.parse(text)
    case = sc.case("mb")
    assert case.observer == LuGreKnown.known(sc.plant.friction, k=10.0) and case.observer_label == "lugre"
    hz = Horizon(5.0, 1e-3)
    res = simulate(sc.plant, sc.reference, case, horizon=hz, tol=sc.tolerances)
    old = simulate(sc.plant, sc.reference, model_based_case("mb", sc.plant.friction, k=10.0, m=sc.plant.m),
                   horizon=hz, tol=sc.tolerances)
    assert res.metrics["rms_rad"] == old.metrics["rms_rad"]
    assert res.metrics["rms_rad"] == pytest.approx(2.5675e-3, rel=0.05)
    np.testing.assert_array_equal(res.vhat, res.v)
    # the sampled loop runs it too (tests/test_sampled_kinds.py: its order as Ts -> 0)
    from frictionlab.sampled.loop import simulate_sampled

    # (over 2 s: the first 0.5 s is 30x apart between rtol 1e-7 and 1e-10, a near-stiction start)
    hz2, tight = Horizon(2.0, 1e-3), dataclasses.replace(sc.tolerances, rtol=1e-10, atol=1e-12)
    sampled = simulate_sampled(sc.plant, sc.reference, case, Ts=2.5e-5, horizon=hz2, compiled=False)
    cont = simulate(sc.plant, sc.reference, case, horizon=hz2, tol=tight)
    assert sampled.metrics["rms_rad"] == pytest.approx(cont.metrics["rms_rad"], rel=0.05)   # measured 3.6 %


MB_TEXT = scenario.preset_text("paper") + ('\n[observers.mb]\nkind = "lugre"\nk = 10.0\n'
                                           '[[cases]]\nname = "mb"\nobserver = "mb"\ncontroller = "pd"\nrejection = true\n')


def test_codegen_of_mixed_kinds_needs_a_case(tmp_path):
    """Codegen used to refuse every kind but the ESO (and PD/NPD); now one folder holds one kind
    pair: the paper's ESO cases beside a lugre case need --case, which picks the kinds."""
    from frictionlab.codegen.generate import generate

    with pytest.raises(ConfigError, match=r"one observer kind and one controller kind per folder.*"
                                          r"\(lugre, pd\): mb\); pass --case NAME"):
        generate(scenario.parse(MB_TEXT), tmp_path / "c")
    assert not (tmp_path / "c").exists()
    info = generate(scenario.parse(MB_TEXT), tmp_path / "c", default_case="mb")
    assert info["observer_kind"] == "lugre" and "double zhat;" in (tmp_path / "c" / "paper.h").read_text()


def test_a_sweep_pins_a_model_knowing_kind_to_the_nominal_friction():
    """pin_nominal: a draw moves the plant only; the lugre kind's friction fields (defaulting to
    [friction]) and the ESO's m stay at the nominal plant's, as the model_based "nominal" case."""
    from frictionlab.studies.sweep import execute

    ctx = {"scenario_text": MB_TEXT, "pin_nominal": True, "model_based": {}, "trajectories": []}
    sc = scenario.parse_data(execute.scenario_data(ctx, {"friction.Fc": 0.3, "plant.m": 0.003}, 0))
    assert sc.plant.friction.Fc == 0.3 and sc.plant.m == 0.003
    assert sc.case("mb").observer == LuGreKnown.known(PAPER.plant.friction, k=10.0)
    assert sc.case("pd_lin_rej").observer.m == PAPER.plant.m and sc.case("mb").controller.m == PAPER.plant.m
    free = scenario.parse_data(execute.scenario_data({**ctx, "pin_nominal": False}, {"friction.Fc": 0.3}, 0))
    assert free.case("mb").observer.Fc == 0.3


def test_presets_parse_unchanged_with_the_default_kinds():
    text = scenario.preset_text("paper")
    explicit = text.replace("[observers.linear]", '[observers.linear]\nkind = "eso"').replace(
        "[controllers.pd]", '[controllers.pd]\nkind = "pd"')
    assert explicit != text
    a, b = scenario.parse(text), scenario.parse(explicit)
    assert a.cases == b.cases and all(type(c.controller) is PD for c in a.cases)
    for name in scenario.preset_names():
        scenario.load(name)


def test_rejection_needs_a_controller_that_has_it(user_module):
    text = scenario.preset_text("paper") + ('\n[controllers.u]\nkind = "tests_kinds:Bare"\n'
                                           '[[cases]]\nname = "u"\nobserver = "linear"\ncontroller = "u"\nrejection = true\n')
    user_module("tests_kinds", "from dataclasses import dataclass\nfrom frictionlab.compensators.base import ControllerKind\n"
                "@dataclass(frozen=True)\nclass Bare(ControllerKind):\n    kp: float = 1.0\n"
                "    def law(self, ref, est, p, xc): return p[0] * (ref[0] - est[0])\n")
    with pytest.raises(ConfigError, match=r"case 'u': rejection = true is invalid: controller 'u' "
                                          r"\(kind 'tests_kinds:Bare'\) has no rejection term"):
        scenario.parse(text)


# ---------------------------------------------------------------------------------------------
# The worked example: a user's observer kind in one file, used by import path
# ---------------------------------------------------------------------------------------------
def test_user_observer_without_its_folder_on_the_path_is_one_line_exit_2():
    out = subprocess.run([*_cli(), "simulate", str(EXAMPLE / "scenario.toml"), "--case", "user"],
                         env=_env(), capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "[observers.gm]: kind = 'observer:GaussMarkov' does not import: ModuleNotFoundError" in out.stderr


# ---------------------------------------------------------------------------------------------
# Conformance: every kind the registry resolves (the baselines too, once their modules exist)
# ---------------------------------------------------------------------------------------------
OBSERVERS = registry.known("observer")
CONTROLLERS = registry.known("controller")
#: Conformance horizon and bound: the paper's plant and reference over 5 s with the paper's PD
#: (rejection on where the observer estimates F). The uncompensated loop (true states) measures
#: 0.104 rad, the linear ESO 0.113, the LuGre kind 1.8e-3; every kind must stay below 0.15 rad:
#: bounded, and no worse than 1.5x the loop without any compensation.
HORIZON = Horizon(5.0, 1e-2)
RMS_BOUND = 0.15


def _default(cls, plant):
    """The kind's default instance with the scenario's plant defaults (m, friction), as a TOML
    table without values gets them."""
    fields = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in scenario.plant_defaults(plant).items() if k in fields})


def _declared(cls):
    names = cls.param_names()
    kind = cls()
    assert isinstance(names, tuple) and len(set(names)) == len(names)
    assert kind.vector().shape == (len(names),) and np.all(np.isfinite(kind.vector()))
    assert set(cls.UNITS) == set(names), f"UNITS must give every parameter's unit: {names}"
    assert set(cls.BOUNDS) <= set(names)
    for n, (lo, hi) in cls.BOUNDS.items():
        assert lo < hi and lo <= getattr(kind, n) <= hi, n
    assert registry.from_vector(cls, kind.vector()) == kind
    assert cls.REFERENCE, "a kind names its method's source"


@pytest.mark.parametrize("name", OBSERVERS)
def test_observer_kind_conformance(name):
    cls = registry.observer_kind(name)
    assert issubclass(cls, ObserverKind) or all(hasattr(cls, m) for m in registry.OBSERVER_MEMBERS)
    _declared(cls)
    assert set(cls.SIGNALS) <= set(SIGNAL_NAMES)
    obs = _default(cls, PAPER.plant)
    assert obs.stability(0.0) is None
    assert len(obs.state_scale(PAPER.plant)) == obs.nx()
    rej = name != "none"
    case = Case(name, dataclasses.replace(PAPER.controllers["pd"], rejection=rej), obs)
    res = simulate(PAPER.plant, PAPER.reference, case, horizon=HORIZON, tol=PAPER.tolerances)
    assert res.metrics["rms_rad"] < RMS_BOUND and np.all(np.isfinite(res.Fhat))


def _signals(t):
    """Smooth test signals: y = 0.5 sin t, v its derivative, u = 0.1 sin 2t, a reference near y."""
    y, v = 0.5 * ca.sin(t), 0.5 * ca.cos(t)
    return y, 0.1 * ca.sin(2 * t), SimpleNamespace(v=v, xr=y + 0.01 * ca.cos(3 * t), vr=v, ar=-y)


def _step_errors(obs, steps, T=1.0) -> np.ndarray:
    """Relative error of the estimates (x̂, v̂, F̂) at T after iterating ``obs.step`` at each Ts
    (inputs held from the sample's start) against CVODES on ``obs.rhs`` at rtol 1e-11."""
    n, p = obs.nx(), ca.DM(obs.vector())
    t, xh, k = ca.SX.sym("t"), ca.SX.sym("xh", n), ca.SX.sym("k")
    y, u, sig = _signals(t)
    est = ca.Function("est", [t, xh], [ca.vertcat(*obs.estimates(xh, y, p, sig))])
    ref = ca.integrator("ref", "cvodes", {"t": t, "x": xh, "ode": obs.rhs(xh, y, u, p, sig)}, 0, T,
                        {"abstol": 1e-12, "reltol": 1e-11, "max_num_steps": 10**6})
    e_ref = np.asarray(est(T, ref(x0=ca.DM.zeros(n))["xf"])).ravel()
    errs = []
    for Ts in steps:
        N = int(round(T / Ts))
        yk, uk, sk = _signals(k * Ts)
        step = ca.Function("step", [xh, k], [obs.step(xh, yk, uk, p, Ts, sk)]).mapaccum(N)
        xs = step(ca.DM.zeros(n), ca.DM(np.arange(N)).T)
        e = np.asarray(est(T, xs[:, -1])).ravel()
        errs.append(float(np.max(np.abs(e - e_ref) / np.maximum(1.0, np.abs(e_ref)))))
    return np.array(errs)


#: The step's convergence test starts at the largest of these sample times at which the kind's
#: own stability(Ts) passes and halves it twice; the least order it must show: forward Euler
#: (the default step) is order 1, measured 1.00-1.03 for eso, lugre and the user example; 0.5
#: leaves room for a non-smooth (sliding-mode) injection.
TS_LADDER, MIN_ORDER = (4e-4, 2e-4, 1e-4, 5e-5, 2.5e-5), 0.5


def _check_step_converges(obs):
    if obs.nx() == 0:
        return
    Ts0 = next((Ts for Ts in TS_LADDER if obs.stability(Ts) is None), None)
    assert Ts0 is not None, f"{obs!r}: unstable at every Ts in {TS_LADDER}"
    steps = (Ts0, Ts0 / 2, Ts0 / 4)
    errs = _step_errors(obs, steps)
    assert np.all(np.isfinite(errs)) and np.all(np.diff(errs) < 0), errs
    assert np.polyfit(np.log(steps), np.log(errs), 1)[0] >= MIN_ORDER, errs


@pytest.mark.parametrize("name", OBSERVERS)
def test_observer_step_converges_to_the_continuous_observer(name):
    _check_step_converges(_default(registry.observer_kind(name), PAPER.plant))


@pytest.mark.parametrize("name", CONTROLLERS)
def test_controller_kind_conformance(name):
    cls = registry.controller_kind(name)
    assert issubclass(cls, ControllerKind) or all(hasattr(cls, m) for m in registry.CONTROLLER_MEMBERS)
    _declared(cls)
    ctrl = _default(cls, PAPER.plant)
    if "rejection" in {f.name for f in dataclasses.fields(cls)}:
        ctrl = dataclasses.replace(ctrl, rejection=True)
    case = Case(name, ctrl, PAPER.observers["linear"])
    res = simulate(PAPER.plant, PAPER.reference, case, horizon=HORIZON, tol=PAPER.tolerances)
    assert res.metrics["rms_rad"] < RMS_BOUND


def test_the_user_example_passes_the_observer_conformance(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE))
    cls = registry.observer_kind("observer:GaussMarkov")
    _declared(cls)
    obs = _default(cls, PAPER.plant)
    assert obs.stability(0.0) is None
    # its gains place every error pole at −w: the stability check's eigenvalues are −w, thrice
    l1, l2, l3 = cls.gains(obs.w, obs.tau)
    A = np.array([[-l1, 1, 0], [-l2, 0, 1], [-l3, 0, -1 / obs.tau]])
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(A).real), [-obs.w] * 3, rtol=1e-3)
    case = Case("user", dataclasses.replace(PAPER.controllers["pd"], rejection=True), obs)
    res = simulate(PAPER.plant, PAPER.reference, case, horizon=HORIZON, tol=PAPER.tolerances)
    assert res.metrics["rms_rad"] < RMS_BOUND
    _check_step_converges(obs)
    with pytest.raises(ConfigError, match=r"GaussMarkov.w = -1.0 is invalid: must be a finite number > 0"):
        cls(w=-1.0)


def _doc_blocks(lang: str) -> list[str]:
    import re

    text = (ROOT / "docs" / "compensators.md").read_text()
    return re.findall(r"```%s\n(.*?)```" % lang, text, re.S)


def test_the_docs_worked_example_quotes_the_files():
    """docs/compensators.md quotes examples/user_observer/{observer.py, scenario.toml} whole."""
    assert (EXAMPLE / "observer.py").read_text() in _doc_blocks("python")
    assert (EXAMPLE / "scenario.toml").read_text() in _doc_blocks("toml")


@pytest.mark.parametrize("command", ["simulate", "tune", pytest.param("sweep", marks=pytest.mark.slow)])
def test_the_docs_worked_example_runs_as_written(command, tmp_path):
    """Each command of the worked example runs from the repository's root as printed (the
    sweep's --out in tmp_path): simulate ~1 s, tune ~5 s, sweep ~10 s."""
    lines = [c for block in _doc_blocks("bash") for c in block.splitlines() if "examples/user_observer" in c]
    assert [c.split()[2] for c in lines] == ["simulate", "tune", "sweep"]
    line = lines[["simulate", "tune", "sweep"].index(command)]
    env_part, _, rest = line.partition(" frictionlab ")
    assert env_part == "PYTHONPATH=examples/user_observer"
    args = rest.split()
    if "--out" in args:
        args[args.index("--out") + 1] = str(tmp_path / "sweep")
    out = subprocess.run([*_cli(), *args], cwd=ROOT, env=_env(ROOT / env_part.split("=", 1)[1]),
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, (line, out.stderr)
    row = json.loads(out.stdout.strip().splitlines()[-1])
    # the numbers the page states: 0.028 rad at the start (the same PD on the true states:
    # 0.106), about 3e-3 after two iterations (measured 2.7e-3)
    if command == "simulate":
        assert row["case"] == "user" and row["observer"] == "markov" and row["status"] == "ok"
        assert row["rms_rad"] == pytest.approx(0.028, abs=5e-4)
    elif command == "sweep":   # 10 draws x 2 cases, every run ok
        assert row["runs"] == row["done"] == 20 and row["failed"] == row["diverged"] == 0
        assert "| `user` | 10 | 10 | 0 |" in (tmp_path / "sweep" / "summary.md").read_text()
    else:   # tune moves the kind's BOUNDS (w, tau) and the PD's kp, kd
        assert list(row["params"]) == ["observers.gm.w", "observers.gm.tau", "controllers.pd.kp", "controllers.pd.kd"]
        assert row["rms_before_rad"] == pytest.approx(0.028, abs=5e-4) and row["rms_after_rad"] < 4e-3
        # the held-out sampled run of the user's kind (null before the sampled loop read the interface)
        assert row["validation"]["sampled_10kHz_2^16"]["before"] == pytest.approx(row["rms_before_rad"], rel=0.02)
        assert row["validation"]["sampled_10kHz_2^16"]["after"] < 4e-3
