"""Every validation rule: each parameter dataclass field check, each scenario key and value check,
and the errors of simulate / observe / the integrator. Each error must name the field (or key),
the offending value and what is allowed."""

import math
import re
from pathlib import Path

import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.controllers import NPD, PD
from frictionlab.errors import ConfigError, IntegrationError
from frictionlab.integrate import Horizon, Tolerances
from frictionlab.loop import Case, simulate
from frictionlab.model import Expression, LuGre, PaperReference, Plant, Sine, Step
from frictionlab.model.actuator import Actuator
from frictionlab.observers import ESO, observe
from frictionlab.scenario import Sampling

NOT_NUMBERS = [("nan", math.nan), ("inf", math.inf), ("str", "1.0"), ("bool", True), ("none", None)]

# (class, field, kind): kind "positive" (> 0), "nonnegative" (>= 0), "finite" (any real number)
FIELD_RULES = [
    (LuGre, "sigma0", "positive"), (LuGre, "sigma1", "nonnegative"), (LuGre, "sigma2", "nonnegative"),
    (LuGre, "Fc", "positive"), (LuGre, "Fs", "positive"), (LuGre, "vs", "positive"),
    (Plant, "m", "positive"),
    (ESO, "l1", "positive"), (ESO, "l2", "positive"), (ESO, "l3", "positive"), (ESO, "eps", "positive"),
    (ESO, "m", "positive"),
    (PD, "kp", "positive"), (PD, "kd", "nonnegative"), (PD, "eps", "positive"), (PD, "m", "positive"),
    (Tolerances, "rtol", "positive"), (Tolerances, "atol", "positive"),
    (Horizon, "t_end", "positive"), (Horizon, "dt_out", "positive"),
    (PaperReference, "amplitude", "finite"), (PaperReference, "omega", "positive"), (PaperReference, "c", "positive"),
    (Step, "amplitude", "finite"), (Step, "t0", "nonnegative"), (Step, "rise", "positive"),
    (Sine, "amplitude", "finite"), (Sine, "frequency", "positive"),
]
BAD_BY_KIND = {"positive": [0.0, -1.0], "nonnegative": [-1e-9, -1.0], "finite": []}
GOOD_BY_KIND = {"positive": 1e-3, "nonnegative": 0.0, "finite": -2.5}


def _message_names(exc: ConfigError, owner: str, field: str, value) -> None:
    msg = str(exc)
    assert f"{owner}.{field}" in msg, msg
    assert repr(value) in msg, msg
    assert "must" in msg, msg                        # says what is allowed


def _kwargs_for(cls, field, value):
    kw = {field: value}
    if cls is Horizon and field == "dt_out":
        kw["t_end"] = 1e3                             # keep dt_out <= t_end out of the way
    if cls is Horizon and field == "t_end":
        kw["dt_out"] = 1e-9 if isinstance(value, float) and math.isfinite(value) and value > 0 else 1e-3
    if cls is LuGre and field == "Fs":
        kw["Fc"] = 1e-4                               # keep Fc <= Fs out of the way
    return kw


@pytest.mark.parametrize("cls, field, kind", FIELD_RULES, ids=[f"{c.__name__}.{f}" for c, f, _ in FIELD_RULES])
def test_field_rules(cls, field, kind):
    for value in BAD_BY_KIND[kind] + [v for _, v in NOT_NUMBERS]:
        with pytest.raises(ConfigError) as info:
            cls(**_kwargs_for(cls, field, value))
        _message_names(info.value, cls.__name__, field, value)
    cls(**_kwargs_for(cls, field, GOOD_BY_KIND[kind]))   # the boundary of the rule is allowed


@pytest.mark.parametrize("cls", [ESO, PD])
def test_exponent_a_in_half_open_unit_interval(cls):
    for bad in (0.0, -0.5, 1.0 + 1e-12, 2.0, math.nan, "1/3"):
        with pytest.raises(ConfigError) as info:
            cls(a=bad)
        _message_names(info.value, cls.__name__, "a", bad)
    for good in (1e-6, 1.0 / 3.0, 1.0):
        assert cls(a=good).a == good
    assert NPD().a == pytest.approx(1.0 / 3.0) and NPD(a=0.5).a == 0.5


def test_lugre_coulomb_not_above_static():
    with pytest.raises(ConfigError, match=r"LuGre\.Fc = 0\.5 is invalid: must be <= Fs = 0\.39"):
        LuGre(Fc=0.5)
    LuGre(Fc=0.39)                                    # Fc = Fs (no Stribeck dip) is allowed


@pytest.mark.parametrize("flag", ["feedforward", "rejection"])
def test_controller_flags_are_booleans(flag):
    for bad in (1, 0, "true", None):
        with pytest.raises(ConfigError) as info:
            PD(**{flag: bad})
        _message_names(info.value, "PD", flag, bad)
    assert "true or false" in str(info.value)


def test_tolerances_max_num_steps():
    for bad in (0, -5, 1.5, True, "100"):
        with pytest.raises(ConfigError) as info:
            Tolerances(max_num_steps=bad)
        _message_names(info.value, "Tolerances", "max_num_steps", bad)
    assert Tolerances(max_num_steps=1).max_num_steps == 1


def test_tolerances_max_step():
    for bad in (0.0, -1e-3, math.nan, True, "1e-3"):
        with pytest.raises(ConfigError) as info:
            Tolerances(max_step=bad)
        _message_names(info.value, "Tolerances", "max_step", bad)
        assert "inf for no limit" in str(info.value)
    assert Tolerances().max_step == math.inf and Tolerances(max_step=1e-3).max_step == 1e-3
    assert scenario.load("paper").tolerances.max_step == 1e-3
    text = "\n".join(line for line in _paper_text().splitlines() if not line.startswith("max_step"))
    assert scenario.parse(text).tolerances.max_step == math.inf


def test_horizon_output_step_not_longer_than_horizon():
    with pytest.raises(ConfigError, match=r"Horizon\.dt_out = 2\.0 is invalid: must be <= t_end = 1\.0"):
        Horizon(t_end=1.0, dt_out=2.0)
    assert Horizon(t_end=1.0, dt_out=1.0).grid().tolist() == [0.0, 1.0]


@pytest.mark.parametrize("field", ["u_max", "rate_max"])
def test_actuator_limits(field):
    for bad in (0.0, -1.0, math.nan, True, "10"):
        with pytest.raises(ConfigError) as info:
            Actuator(**{field: bad})
        _message_names(info.value, "Actuator", field, bad)
        assert "inf for no limit" in str(info.value)
    assert Actuator(**{field: math.inf}) and Actuator(**{field: 0.5})


SAMPLING_BAD = [("Ts", 0.0), ("Ts", -1e-4), ("Ts", math.inf), ("Ts", True), ("discretisation", "rk4"),
                ("delay", 1), ("encoder_counts", 0), ("encoder_counts", 1.5), ("encoder_counts", True),
                ("noise_std", -1e-6), ("noise_std", math.nan), ("seed", -1), ("seed", 1.0)]


@pytest.mark.parametrize("field, value", SAMPLING_BAD, ids=[f"{f}={v!r}" for f, v in SAMPLING_BAD])
def test_sampling_rules(field, value):
    with pytest.raises(ConfigError) as info:
        Sampling(**{field: value})
    msg = str(info.value)
    assert f"sampling.{field}" in msg and repr(value) in msg and "must" in msg, msg


def test_sampling_valid_values():
    s = Sampling(Ts=1e-3, discretisation="zoh", delay=True, encoder_counts=4096, noise_std=1e-5, seed=3)
    assert s.encoder_counts == 4096 and Sampling(encoder_counts=None).encoder_counts is None


EXPRESSIONS_BAD = [
    ("0.1*sin(t", "not a valid expression"),          # syntax
    ("t.real", "Attribute is not allowed"),           # attribute access
    ("(lambda: 1)()", "only calls to"),               # call of a lambda
    ("x + 1", "unknown name 'x'"),                    # unknown name
    ("__import__('os')", "only calls to"),            # call of a builtin
    ("sinh(t)", "only calls to"),                     # call of a function not on the list
    ("[t]", "List is not allowed"),
    ("'a'", "is not a number"),                       # string constant
    ("t if t else 0", "is not allowed"),              # conditional expression
]


@pytest.mark.parametrize("text, expected", EXPRESSIONS_BAD, ids=[t for t, _ in EXPRESSIONS_BAD])
def test_expression_reference_rejects(text, expected):
    with pytest.raises(ConfigError) as info:
        Expression(text)
    msg = str(info.value)
    assert "reference.expression" in msg and repr(text) in msg and expected in msg, msg


def test_case_rejection_needs_observer():
    with pytest.raises(ConfigError, match=r"case 'x': controller\.rejection = true needs an observer"):
        Case("x", PD(rejection=True), None)
    assert Case("x", PD(rejection=True), ESO()).observer_label == "linear"
    assert Case("y", PD(), ESO(a=0.5)).observer_label == "nonlinear"
    assert Case("z", PD(), None).observer_label == "none"


def test_simulate_rejects_wrong_initial_state(paper):
    with pytest.raises(ConfigError, match=r"case 'pd_true': x0 must have 3 entries"):
        simulate(paper.plant, paper.reference, paper.case("pd_true"), horizon=Horizon(0.01, 0.01), x0=[0.0] * 6)


def test_integration_failure_names_case_and_time(paper):
    # 20 steps per output interval cannot cross the breakaway of npd_nl_rej at rtol 1e-10.
    with pytest.raises(IntegrationError) as info:
        simulate(paper.plant, paper.reference, paper.case("npd_nl_rej"), horizon=Horizon(2.0, 0.5),
                 tol=Tolerances(rtol=1e-10, atol=1e-12, max_num_steps=20))
    err = info.value
    assert err.case == "npd_nl_rej" and err.time is not None and 0.0 <= err.time < 2.0
    assert re.search(r"case 'npd_nl_rej': CVODES failed near t = [0-9.e+-]+ s \(CV_TOO_MUCH_WORK\)", str(err)), str(err)


def test_observe_input_checks():
    eso = ESO()
    t = np.linspace(0, 1, 11)
    with pytest.raises(ConfigError, match="equal lengths >= 2, got 11, 10, 11"):
        observe(eso, t, t[:-1], t)
    with pytest.raises(ConfigError, match="equal lengths >= 2, got 1, 1, 1"):
        observe(eso, [0.0], [0.0], [0.0])
    with pytest.raises(ConfigError, match="strictly increasing"):
        observe(eso, t[::-1], t, t)
    with pytest.raises(ConfigError, match="finite"):
        observe(eso, t, np.r_[t[:-1], np.nan], t)


# --------------------------------------------------------------------------------------------
# Scenario files: unknown keys and invalid values, each naming the key, the value, the choices
# --------------------------------------------------------------------------------------------
def _paper_text() -> str:
    return scenario.preset_text("paper")


def _with(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


UNKNOWN_KEYS = [
    ("top level", lambda s: "colour = 'red'\n" + s, "scenario: unknown key(s) ['colour']"),
    ("plant", lambda s: _with(s, "m = 0.0025", "m = 0.0025\nJ = 1.0"), "[plant]: unknown key(s) ['J']"),
    ("friction", lambda s: _with(s, "sigma0 = 280.0", "sigma0 = 280.0\nsigma3 = 1.0"), "[friction]: unknown key(s) ['sigma3']"),
    ("reference", lambda s: _with(s, 'kind = "paper"', 'kind = "paper"\nperiod = 4.0'), "unknown key(s) ['period']"),
    ("horizon", lambda s: _with(s, "t_end = 20.0", "t_end = 20.0\ntend = 2"), "[horizon]: unknown key(s) ['tend']"),
    ("tolerances", lambda s: _with(s, "rtol = 1e-7", "rtol = 1e-7\nreltol = 1e-7"), "[tolerances]: unknown key(s) ['reltol']"),
    ("observer", lambda s: _with(s, "[observers.linear]", "[observers.linear]\nl4 = 1.0"), "[observers.linear]: unknown key(s) ['l4']"),
    ("controller", lambda s: _with(s, "[controllers.pd]", "[controllers.pd]\nki = 1.0"), "[controllers.pd]: unknown key(s) ['ki']"),
    ("controller rejection", lambda s: _with(s, "[controllers.pd]", "[controllers.pd]\nrejection = true"),
     "[controllers.pd]: unknown key(s) ['rejection']"),
    ("case", lambda s: _with(s, 'name = "pd_true"', 'name = "pd_true"\nplant = "x"'), "[[cases]] #1: unknown key(s) ['plant']"),
    ("actuator", lambda s: s + "\n[actuator]\numax = 1.0\n", "[actuator]: unknown key(s) ['umax']"),
    ("sampling", lambda s: s + "\n[sampling]\nts = 1e-4\n", "[sampling]: unknown key(s) ['ts']"),
]


@pytest.mark.parametrize("where, edit, expected", UNKNOWN_KEYS, ids=[w for w, _, _ in UNKNOWN_KEYS])
def test_scenario_unknown_keys(where, edit, expected):
    with pytest.raises(ConfigError) as info:
        scenario.parse(edit(_paper_text()))
    msg = str(info.value)
    assert expected in msg and "allowed" in msg, msg


INVALID_VALUES = [
    ("negative sigma0", ("sigma0 = 280.0", "sigma0 = -280.0"), ["[friction]", "LuGre.sigma0 = -280.0", "must be > 0"]),
    ("Fc above Fs", ("Fc = 0.22", "Fc = 0.5"), ["[friction]", "LuGre.Fc = 0.5", "must be <= Fs"]),
    ("string mass", ("m = 0.0025 ", 'm = "heavy" '), ["[plant]", "Plant.m = 'heavy'", "real number"]),
    ("reference kind", ('kind = "paper"', 'kind = "square"'), ["[reference] kind = 'square'", "must be one of", "'sine'"]),
    ("reference value", ('kind = "paper"', 'kind = "sine"\nfrequency = 0.0'),
     ["[reference] (kind = 'sine'): Sine.frequency = 0.0", "must be > 0"]),
    ("horizon", ("dt_out = 0.001", "dt_out = 30.0"), ["[horizon]", "Horizon.dt_out = 30.0", "must be <= t_end"]),
    ("tolerance", ("rtol = 1e-7", "rtol = 0.0"), ["[tolerances]", "Tolerances.rtol = 0.0", "must be > 0"]),
    ("max steps", ("max_num_steps = 100000", "max_num_steps = 1.5"), ["Tolerances.max_num_steps = 1.5", "integer >= 1"]),
    ("observer exponent", ("a = 1.0\neps = 0.01\n\n[observers.nonlinear]", "a = 1.5\neps = 0.01\n\n[observers.nonlinear]"),
     ["[observers.linear]", "ESO.a = 1.5", "must be in (0.0, 1.0]"]),
    ("controller gain", ("kp = 2.0", "kp = -2.0"), ["[controllers.pd]", "PD.kp = -2.0", "must be > 0"]),
    ("feedforward type", ("feedforward = true", 'feedforward = "yes"'), ["PD.feedforward = 'yes'", "true or false"]),
    ("case controller", ('controller = "pd"', 'controller = "pid"'), ["case 'pd_true': controller = 'pid'", "must be one of ['npd', 'pd']"]),
    ("case observer", ('observer = "none"', 'observer = "kalman"'),
     ["case 'pd_true': observer = 'kalman'", "must be \"none\" or one of ['linear', 'nonlinear']"]),
    ("case rejection type", ('rejection = false', 'rejection = "no"'), ["case 'pd_true': rejection = 'no'", "true or false"]),
    ("case rejection without observer",
     ('observer = "none"     # the controller reads the true position and velocity\nrejection = false',
      'observer = "none"\nrejection = true'), ["case 'pd_true': controller.rejection = true needs an observer"]),
    ("duplicate case", ('name = "pd_lin"\n', 'name = "pd_true"\n'), ["[[cases]] #2: name = 'pd_true'", "unique non-empty string"]),
    ("name", ('name = "paper"', "name = 3"), ["name = 3 is invalid", "non-empty string"]),
]


@pytest.mark.parametrize("label, edit, expected", INVALID_VALUES, ids=[label for label, _, _ in INVALID_VALUES])
def test_scenario_invalid_values(label, edit, expected):
    text = _with(_paper_text(), *edit)
    with pytest.raises(ConfigError) as info:
        scenario.parse(text)
    msg = str(info.value)
    for part in expected:
        assert part in msg, (part, msg)


def test_scenario_structure_errors():
    with pytest.raises(ConfigError, match="scenario TOML is malformed"):
        scenario.parse("name = ")
    with pytest.raises(ConfigError, match=r"cases: a scenario needs at least one \[\[cases\]\] entry"):
        scenario.parse('name = "x"\n')
    with pytest.raises(ConfigError, match=r"^controllers = 5 is invalid: must be a table$"):
        scenario.parse('controllers = 5\n[[cases]]\nname = "c"\ncontroller = "pd"\n')
    with pytest.raises(ConfigError, match=r"^horizon = 5 is invalid: must be a table$"):
        scenario.parse('horizon = 5\n[controllers.pd]\nkp = 1.0\n[[cases]]\nname = "c"\ncontroller = "pd"\n')
    with pytest.raises(ConfigError, match=r"\[\[cases\]\] #1 = 3 is invalid: must be a table"):
        scenario.parse('cases = [3]\n')
    with pytest.raises(ConfigError, match=r"\[\[cases\]\] #1: name = None is invalid"):
        scenario.parse('[controllers.pd]\nkp = 1.0\n[[cases]]\ncontroller = "pd"\n')
    base = '[controllers.pd]\nkp = 1.0\n[[cases]]\nname = "c"\ncontroller = "pd"\n'
    with pytest.raises(ConfigError, match="case 'c': controller.rejection = true needs an observer"):
        scenario.parse(base + "rejection = true\n")
    sc = scenario.parse(base)
    assert sc.case("c").observer is None and sc.cases[0].controller.m == sc.plant.m
    with pytest.raises(ConfigError, match=r"case = 'd' is not in scenario 'custom'; available: c"):
        sc.case("d")


def test_scenario_load_errors(tmp_path: Path):
    with pytest.raises(ConfigError, match=r"scenario = 'nosuch' is not a preset; presets: paper"):
        scenario.load("nosuch")
    missing = tmp_path / "missing.toml"
    with pytest.raises(ConfigError, match=r"scenario = '.*missing\.toml': no such file"):
        scenario.load(missing)
    copy = tmp_path / "copy.toml"
    copy.write_text(_paper_text())
    assert scenario.load(copy).cases == scenario.load("paper").cases
    sc = scenario.load(copy)
    assert sc.name == "paper" and sc.description.startswith("Section 5 of the NDOB/NPD paper") and sc.source == _paper_text()


def test_scenario_sampling_section():
    sc = scenario.parse(_paper_text() + '\n[sampling]\nTs = 1e-3\ndiscretisation = "zoh"\n')
    assert sc.sampling == Sampling(Ts=1e-3, discretisation="zoh")
    assert scenario.load("paper").sampling is None
    with pytest.raises(ConfigError, match=r"\[sampling\]: sampling\.discretisation = 'rk4' is invalid: must be one of"):
        scenario.parse(_paper_text() + '\n[sampling]\ndiscretisation = "rk4"\n')
