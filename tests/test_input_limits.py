"""Issue 21: nothing a user types hangs or exhausts frictionlab. Each test feeds the input that
did (a 9**9**9 reference, a 1e-12 s fixed step, ...) and asserts a clear ConfigError instead."""

import os
import subprocess
import sys
import time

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
