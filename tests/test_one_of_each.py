"""One LuGre, one RK4, one table formatter (issue 20, item 4): each shared piece checked against
an independent reference, and its users checked to be the same function."""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from frictionlab.integrate import rk4_step
from frictionlab.model.friction import FRICTION_PARAMS, LuGre, bristle_rate, friction_force, lugre
from frictionlab.tables import markdown_table


def test_rk4_step_is_the_degree_4_taylor_polynomial_on_a_linear_ode():
    """For ẋ = λx one classical RK4 step multiplies x by 1 + z + z²/2 + z³/6 + z⁴/24, z = λh: a
    closed form, exact to round-off (tolerance: 4 ulp of the result)."""
    for lam, h in ((-3.0, 0.1), (2.5, 0.05), (-300.0, 1e-3)):
        z = lam * h
        want = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
        assert rk4_step(lambda x, _: lam * x, 1.0, h) == pytest.approx(want, rel=4 * np.finfo(float).eps)


def test_rk4_step_is_fourth_order_on_a_time_dependent_ode():
    """ẋ = cos t, x(0) = 0 has x = sin t; the global error at t = 1 falls as h⁴ (fitted slope
    4 ± 0.2: the asymptotic regime is reached by h = 1/8)."""
    errs, hs = [], [1 / 8, 1 / 16, 1 / 32, 1 / 64]
    for h in hs:
        x, t = 0.0, 0.0
        for _ in range(round(1 / h)):
            x = rk4_step(lambda _x, tt: math.cos(tt), x, h, (t, t + h / 2, t + h / 2, t + h))
            t += h
        errs.append(abs(x - math.sin(1.0)))
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert slope == pytest.approx(4.0, abs=0.2)


def test_friction_parameter_lists_come_from_the_lugre_fields():
    from frictionlab.ident.params import PARAM_NAMES as IDENT
    from frictionlab.loop.parametric import PARAM_NAMES as LOOP

    assert FRICTION_PARAMS == tuple(f.name for f in dataclasses.fields(LuGre))
    assert IDENT == ("m", *FRICTION_PARAMS)
    assert [n for n in LOOP if n.startswith("friction.")] == [f"friction.{n}" for n in FRICTION_PARAMS]


def test_lugre_matches_equations_2_and_3_written_out():
    """ż = v − σ0|v|z/g(v), g(v) = Fc + (Fs − Fc)exp(−(v/vs)²), F = σ0z + σ1ż + σ2v, typed in
    independently with numpy; the OCP's smoothed |v| enters only through absv."""
    fr = LuGre(sigma0=300.0, sigma1=1.5, sigma2=0.02, Fc=0.2, Fs=0.35, vs=0.08)
    rng = np.random.default_rng(1)
    for z, v in zip(rng.normal(0, 1e-3, 20), rng.normal(0, 0.3, 20)):
        g = fr.Fc + (fr.Fs - fr.Fc) * np.exp(-(v / fr.vs) ** 2)
        zdot = v - fr.sigma0 * abs(v) * z / g
        got_zdot, got_F = (float(ca.DM(e)) for e in lugre(fr, ca.DM(z), ca.DM(v)))
        assert got_zdot == pytest.approx(zdot, rel=1e-12, abs=1e-15)
        assert got_F == pytest.approx(fr.sigma0 * z + fr.sigma1 * zdot + fr.sigma2 * v, rel=1e-12, abs=1e-15)
        smooth = math.sqrt(v**2 + 1e-4**2)
        assert float(bristle_rate(fr, ca.DM(z), ca.DM(v), smooth)) == pytest.approx(
            v - fr.sigma0 * smooth * z / g, rel=1e-12, abs=1e-15)
    assert friction_force(fr, 1e-3, 0.0, 0.0) == pytest.approx(0.3)


def test_the_plant_observer_and_ocp_share_one_lugre():
    """With k = 0 and ε_v → 0 the model-based observer and the OCP's smoothed plant give the plant's
    friction exactly (the same function), not a copy that agrees to a tolerance."""
    from frictionlab.model.plant import Plant
    from frictionlab.observers.lugre_known import LuGreObserver, lugre_observer_rhs
    from frictionlab.ocp.problem import smooth_lugre

    fr = Plant().friction
    z, v = ca.DM(4e-4), ca.DM(-0.07)
    want = [float(e) for e in lugre(fr, z, v)]
    assert [float(e) for e in lugre_observer_rhs(LuGreObserver(friction=fr, k=0.0), z, v, 0.0)] == want
    assert [float(e) for e in smooth_lugre(fr, z, v, 0.0)] == want


def test_markdown_table_formats_and_missing_cells():
    rows = [{"a": 1.23456, "b": "x", "c": float("nan")}, {"a": 2, "b": ""}]
    got = markdown_table(rows, ["a", "b", "c"], {"b": "`{}`"})
    assert got.splitlines() == ["| a | b | c |", "|---|---|---|", "| 1.235 | `x` | nan |", "| 2 |  |  |"]
    assert markdown_table(rows, ["c"], nan="-").splitlines()[2] == "| - |"
    assert markdown_table(rows[:1], ["a"], {"a": lambda v: f"{1e3 * v:.0f}"}).splitlines()[2] == "| 1235 |"


def test_markdown_table_of_a_frame_keeps_its_columns():
    pd = pytest.importorskip("pandas")
    df = pd.DataFrame({"case": ["p", "q"], "runs": [3, 4], "median": [0.5, float("nan")]})
    assert markdown_table(df, None, {"median": "{:.2f}"}, default="{}", nan="-").splitlines() == [
        "| case | runs | median |", "|---|---|---|", "| p | 3 | 0.50 |", "| q | 4 | - |"]


def test_atomic_writer_replaces_whole_or_not_at_all(tmp_path):
    from frictionlab.files import atomic_file, atomic_write

    dest = tmp_path / "model.toml"
    atomic_write(dest, "old\n")
    with pytest.raises(RuntimeError):
        with atomic_file(dest, durable=True) as fh:
            fh.write(b"half of the new")
            raise RuntimeError("killed half-way")
    assert dest.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["model.toml"]
    other = tmp_path / "tmp"
    other.mkdir()
    atomic_write(dest, b"new\n", tmp_dir=other, durable=True)
    assert dest.read_bytes() == b"new\n" and not any(other.iterdir())


def test_every_atomic_write_goes_through_the_one_writer():
    """No module renames a temporary file onto its destination by itself (one writer, issue 20)."""
    from pathlib import Path

    src = Path(__file__).resolve().parents[1] / "src" / "frictionlab"
    own = {p.relative_to(src).as_posix() for p in src.rglob("*.py") if "mkstemp(" in p.read_text()}
    assert own == {"files.py"}
