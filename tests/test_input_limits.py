"""Issue 21: nothing a user types hangs or exhausts frictionlab. Each test feeds the input that
did (a 9**9**9 reference, a 1e-12 s fixed step, ...) and asserts a clear ConfigError instead."""

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from frictionlab import scenario
from frictionlab.cli import main
from frictionlab.errors import ConfigError
from frictionlab.integrate import Horizon
from frictionlab.model import Expression
from frictionlab.model import expression as bounded
from frictionlab.model.reference import check_finite


def expression_scenario(tmp_path, text: str, t_end: str = "2.0"):
    src = scenario.preset_text("paper").replace("t_end = 20.0", f"t_end = {t_end}", 1)
    src = src.replace('kind = "paper"', f'kind = "expression"\nexpression = "{text}"', 1)
    path = tmp_path / "expr.toml"
    path.write_text(src)
    return path


# Row 1: these hung `simulate` (Python's exact integer power of 9**9**9 never returns).
@pytest.mark.parametrize("text", ["9**9**9", "t**9**9**9"])
def test_tower_of_powers_is_refused_by_the_cli_at_once(tmp_path, text):
    path = expression_scenario(tmp_path, text)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.run([sys.executable, "-m", "frictionlab.cli", "simulate", str(path), "--case", "pd_true"],
                          capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2, proc.stderr
    assert "reference.expression" in proc.stderr and "'9**9**9': the exponent 3.8742e+08 is outside" in proc.stderr
    assert "Traceback" not in proc.stderr


# Row 2: each of these raised a raw Python exception (named in the comment).
ARITHMETIC = [
    ("1/0", "'1/0' divides by zero"),                                            # ZeroDivisionError
    ("10**100000", "the exponent 100000 is outside [-100, 100]"),                 # hang, then overflow
    ("9.0**9**9", "the exponent 3.8742e+08 is outside"),                         # OverflowError
    ("-" * 100_000 + "t", "(100,001 characters): 100,001 characters long: the limit is 1,000"),     # MemoryError in ast.parse
    ("+".join(["t"] * 200_000), "399,999 characters long"),                   # RecursionError
    ("-" * 150 + "t", "nested more than 100 levels deep"),                       # within the other limits
    ("+".join(["1"] * 400), "1199 syntax-tree nodes (numbers, names, operators, calls): more than 500"),
    ("(-8)**(1/3)", "is not a finite real number"),                             # complex: TypeError
    ("exp(1000)*t", "'exp(1000)' = inf is not a finite real number"),
    ("1" + "0" * 400, "is too large for a float"),                              # OverflowError
    ("sin", "'sin' is a function: call it"),                                     # TypeError
    ("fmin(t)", "fmin takes 2 argument(s)"),                                     # TypeError
    ("True*t", "constant True is not a number"),
]


@pytest.mark.parametrize("text, expected", ARITHMETIC, ids=[t[:24] for t, _ in ARITHMETIC])
def test_arithmetic_failures_are_config_errors_naming_the_part(text, expected):
    with pytest.raises(ConfigError) as info:
        Expression(text)
    msg = str(info.value)
    assert msg.startswith("reference.expression = ") and expected in msg, msg


@pytest.mark.parametrize("text, expected", [
    ("1/t", "x_r is not finite at t = 0 s"),
    ("sqrt(t)", "its first derivative is not finite at t = 0 s"),
    ("exp(exp(t))", "x_r is not finite at t = 6.5"),
])
def test_non_finite_on_the_horizon_is_named_with_its_time(capsys, tmp_path, text, expected):
    code = main(["simulate", str(expression_scenario(tmp_path, text, t_end="10.0")), "--case", "pd_true"])
    err = capsys.readouterr().err
    assert code == 2 and "[reference] (kind = 'expression'): reference.expression" in err and expected in err, err


def test_valid_expressions_still_work():
    ref = Expression("0.3*sin(2*t)*(1-exp(-t**2)) + pi*0.01*t + fmax(t, 1)**2 - abs(-t)/2")
    check_finite(ref, 20.0)
    assert Expression("2**t").text == "2**t" and Expression("-" * 90 + "t").text.endswith("t")


# --- the property: any expression tree gives a value or a ConfigError, fast -------------------

_LEAVES = st.one_of(st.just("t"), st.just("pi"),
                    st.floats(min_value=-1e6, max_value=1e6, allow_nan=False).map(repr),
                    st.integers(min_value=0, max_value=10**6).map(str),
                    st.sampled_from(["0", "0.0", "1e308", "9"]))
_UNARY = sorted(n for n, (_, k) in bounded.FUNCS.items() if k == 1)


def _extend(children):
    return st.one_of(
        st.tuples(children, st.sampled_from(["+", "-", "*", "/", "**"]), children).map(lambda a: f"({a[0]}{a[1]}{a[2]})"),
        children.map(lambda a: f"-{a}"),
        st.tuples(st.sampled_from(_UNARY), children).map(lambda a: f"{a[0]}({a[1]})"),
        st.tuples(st.sampled_from(["fmin", "fmax"]), children, children).map(lambda a: f"{a[0]}({a[1]}, {a[2]})"),
    )


_TREES = st.one_of(st.recursive(_LEAVES, _extend, max_leaves=40),
                   st.integers(1, 3000).map(lambda n: "-" * n + "t"),               # deep unary chains
                   st.integers(1, 3000).map(lambda n: "+".join(["t"] * n)),         # long sums
                   st.integers(2, 6).map(lambda n: "**".join(["9"] * n)))           # towers of powers


@settings(max_examples=150, deadline=None, derandomize=True)
@given(_TREES)
def test_any_expression_tree_gives_a_value_or_a_config_error_within_a_second(text):
    t0 = time.perf_counter()
    try:
        check_finite(Expression(text), Horizon().t_end)
    except ConfigError as exc:
        assert str(exc).startswith("reference.expression = "), exc
    assert time.perf_counter() - t0 < 1.0, text[:80]


# --- Row 3: fixed_step and the sampled substeps have limits --------------------------------------

def _fixed_scenario(tmp_path, fixed_step: str, **horizon):
    src = scenario.preset_text("paper").replace("max_num_steps = 100000",
                                                f'max_num_steps = 100000\nmethod = "fixed"\nfixed_step = {fixed_step}')
    for key, value in horizon.items():
        src = src.replace(f"{key} = ", f"{key} = {value}\n# was: ", 1)
    path = tmp_path / "fixed.toml"
    path.write_text(src)
    return path


def test_tiny_fixed_step_is_refused_before_anything_is_built(capsys, tmp_path):
    # It took 7.3 GB in 49 s, then died with std::bad_alloc.
    code = main(["simulate", str(_fixed_scenario(tmp_path, "1e-12")), "--case", "npd_nl_rej"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err, err
    assert ("[tolerances]: Tolerances.fixed_step = 1e-12 is invalid with t_end = 20: 2e+13 RK4 steps, "
            "the limit is 1e+08 (raise fixed_step to at least 2e-07 s or shorten t_end)") in err, err


def test_fixed_step_count_per_output_interval_is_limited(paper, tmp_path):
    # 1e6 steps in one output interval of 10 ms: 9 GB in 70 s while the loop was built.
    with pytest.raises(ConfigError, match=r"fixed_step = 1e-08 is invalid with dt_out = 0\.01: 1,000,000 RK4 steps "
                                          r"per output interval and 1 intervals, the limit is 150,000 together"):
        scenario.load(_fixed_scenario(tmp_path, "1e-8", t_end="0.01", dt_out="0.01"))
    # the API path (no scenario) meets the same check in rk4_grid
    import dataclasses

    from frictionlab.loop import simulate
    tol = dataclasses.replace(paper.tolerances, method="fixed", fixed_step=1e-12)
    with pytest.raises(ConfigError, match=r"Tolerances\.fixed_step = 1e-12 is invalid with t_end = 20"):
        simulate(paper.plant, paper.reference, paper.case("npd_nl_rej"), horizon=paper.horizon, tol=tol,
                 actuator=paper.actuator)
    assert scenario.load(_fixed_scenario(tmp_path, "2.5e-4")).tolerances.fixed_step == 2.5e-4


def test_sampled_substeps_are_limited(paper, tmp_path):
    # Ts = 0.5 s was 10,000 unrolled RK4 substeps: 97 s and 0.7 GB to build a 1 s run.
    from frictionlab.sampled import simulate_sampled

    with pytest.raises(ConfigError, match=r"sampling\.Ts = 0\.5 is invalid with h_max = 5e-05 s: 10,000 RK4 substeps "
                                          r"per sample, the limit is 200 \(lower Ts to at most 0\.01 s"):
        simulate_sampled(paper.plant, paper.reference, paper.case("pd_true"), Ts=0.5, horizon=Horizon(1.0, 0.5))
    src = scenario.preset_text("paper") + "\n[sampling]\nTs = 5.0\n"
    with pytest.raises(ConfigError, match=r"\[sampling\]: sampling\.Ts = 5\.0 is invalid with h_max"):
        scenario.parse(src)
    assert scenario.parse(scenario.preset_text("paper") + "\n[sampling]\nTs = 0.01\n").sampling.Ts == 0.01


# --- Rows 18-19: the README ------------------------------------------------------------------

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_snippet_prints_the_tables_npd_nl_rej(capsys):
    # It printed 0.007083 (the API's max_step = inf), the table says 0.007111 (the preset's 1 ms).
    text = README.read_text()
    snippet = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    table = re.search(r"^\| `npd_nl_rej` \|(?:[^|]*\|){3} ([0-9.]+) \|", text, re.M).group(1)
    exec(compile(snippet, "README.md", "exec"), {})          # noqa: S102 (the README's own code)
    printed = float(capsys.readouterr().out.split()[0])
    digits = len(table.split(".")[1].lstrip("0"))            # the table's significant digits
    assert f"{printed:.{digits}g}" == table, (printed, table)


def test_readme_cites_the_paper_without_a_link_outside_the_repository():
    text = README.read_text()
    assert "*A Disturbance Observer Based Nonlinear Controller for Friction Compensation in a Servomechanism*" in text
    assert "[docs/equations.md](docs/equations.md)" in text
    for target in re.findall(r"\]\(([^)#]+)", text) + re.findall(r"`(\.\./[^`]+)`", text):
        if "://" not in target:
            path = (README.parent / target).resolve()
            assert path.is_relative_to(README.parent) and path.exists(), target
