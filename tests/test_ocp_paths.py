"""The optimal-control bound's behaviour path by path (issue 23): option validation and its
messages, the mesh and its transcription against closed forms, the starts' and guesses'
plumbing, the result's properties and notes, the verification records, the ladder and frontier
logic and their figures. Full solves only on small fast instances (0.2 s horizons, 10-40
intervals, a few Ipopt iterations); the solver's neighbours are stubbed where only what is
passed to them is pinned."""

import dataclasses
import math
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest
from conftest import Stopped, stop_at

from frictionlab.errors import ConfigError
from frictionlab.integrate import Horizon, Tolerances
from frictionlab.model import LuGre, Plant
from frictionlab.model.actuator import Actuator
from frictionlab.model.reference import Expression, Sine
from frictionlab.ocp import BoundOptions, SolveError, bound, guess, ipopt, ladder, starts, verify
from frictionlab.ocp import solve as solve_mod
from frictionlab.ocp.collocation import (Mesh, bisect, low_speed_nodes, make_mesh, mesh_sequence,
                                         radau_coefficients, sample_reference, state_scale, transcribe)
from frictionlab.ocp.problem import (DEFAULT_U_MAX, EPS_V, HOMOTOPY_EPS, control_blocks, limits_for,
                                     smooth_lugre, smooth_plant_rhs)
from frictionlab.ocp.result import BoundResult

M = 0.0025
# Friction-free within round-off (as in test_ocp.py): |F| <= 1e-8 N·m.
FRICTIONLESS = LuGre(sigma0=1e-8, sigma1=0.0, sigma2=0.0, Fc=1e-8, Fs=1e-8, vs=0.1)
TIGHT = Tolerances(rtol=1e-10, atol=1e-12)


def _msg(exc_info) -> str:
    return str(exc_info.value)


# --- problem.py: options, limits, the smoothed plant ----------------------------------------

def test_bound_options_defaults_are_the_documented_ones():
    o = BoundOptions()
    assert (o.N, o.degree, o.u_max, o.rate_max, o.hold, o.eps_v, o.tol, o.max_iter) == \
        (2000, 3, math.inf, math.inf, None, 1e-4, 1e-8, 3000)
    assert (o.progress, o.print_every, o.refine, o.refine_speed, o.sequence, o.stop_after, o.stop_margin) == \
        (False, 25, 4.0, None, 1, 50, 0.25)
    assert EPS_V == 1e-4 and HOMOTOPY_EPS == (1e-2, 1e-3) and DEFAULT_U_MAX == 0.4


@pytest.mark.parametrize("kw, message", [
    ({"N": 0}, "BoundOptions.N = 0 is invalid: must be an integer >= 1"),
    ({"N": True}, "BoundOptions.N = True is invalid: must be an integer >= 1"),
    ({"N": 2.0}, "BoundOptions.N = 2.0 is invalid: must be an integer >= 1"),
    ({"degree": 2}, "BoundOptions.degree = 2 is invalid: must be an integer >= 3"),
    ({"degree": 10}, "BoundOptions.degree = 10 is invalid: must be in 3..9"),
    ({"u_max": 0.0}, "BoundOptions.u_max = 0.0 is invalid: must be > 0 (inf for no limit)"),
    ({"u_max": float("nan")}, "BoundOptions.u_max = nan is invalid: must be > 0 (inf for no limit)"),
    ({"u_max": True}, "BoundOptions.u_max = True is invalid: must be > 0 (inf for no limit)"),
    ({"rate_max": -1.0}, "BoundOptions.rate_max = -1.0 is invalid: must be > 0 (inf for no limit)"),
    ({"hold": math.inf}, "BoundOptions.hold = inf is invalid: must be a finite number > 0"),
    ({"eps_v": math.inf}, "BoundOptions.eps_v = inf is invalid: must be a finite number > 0"),
    ({"eps_v": 0}, "BoundOptions.eps_v = 0 is invalid: must be a finite number > 0"),
    ({"tol": -1e-8}, "BoundOptions.tol = -1e-08 is invalid: must be a finite number > 0"),
    ({"max_iter": 0}, "BoundOptions.max_iter = 0 is invalid: must be an integer >= 1"),
    ({"print_every": 0}, "BoundOptions.print_every = 0 is invalid: must be an integer >= 1"),
    ({"refine": 0.99}, "BoundOptions.refine = 0.99 is invalid: must be a finite number >= 1 (1: uniform mesh)"),
    ({"refine": True}, "BoundOptions.refine = True is invalid: must be a finite number >= 1 (1: uniform mesh)"),
    ({"refine": math.inf}, "BoundOptions.refine = inf is invalid: must be a finite number >= 1 (1: uniform mesh)"),
    ({"refine": "4"}, "BoundOptions.refine = '4' is invalid: must be a finite number >= 1 (1: uniform mesh)"),
    ({"refine_speed": 0.0}, "BoundOptions.refine_speed = 0.0 is invalid: must be a finite number > 0"),
    ({"sequence": -1}, "BoundOptions.sequence = -1 is invalid: must be an integer >= 0"),
    ({"stop_after": -1}, "BoundOptions.stop_after = -1 is invalid: must be an integer >= 0"),
    ({"stop_margin": 0.0}, "BoundOptions.stop_margin = 0.0 is invalid: must be a finite number > 0"),
    ({"N": 6, "sequence": 2}, "BoundOptions.sequence = 2 is invalid with N = 6: N must be divisible by "
                              "2^sequence = 4"),
])
def test_bad_bound_options_name_field_value_and_what_is_allowed(kw, message):
    with pytest.raises(ConfigError) as got:
        BoundOptions(**kw)
    assert _msg(got) == message


def test_bound_options_accept_every_boundary_value():
    """The smallest allowed values and the limits' inf pass; a held torque frees N from the
    divisibility by 2^sequence (the sequence does not apply to it)."""
    o = BoundOptions(N=1, degree=3, sequence=0, stop_after=0, max_iter=1, print_every=1, refine=1,
                     u_max=math.inf, rate_max=math.inf, refine_speed=1e-9)
    assert o.N == 1 and o.refine == 1
    assert BoundOptions(degree=9).degree == 9
    assert BoundOptions(N=7, hold=0.1, sequence=3).N == 7
    assert BoundOptions(N=8, sequence=3).sequence == 3
    assert BoundOptions(u_max=1, rate_max=2, eps_v=1, tol=1).u_max == 1  # integers are numbers


def test_control_blocks_of_a_linear_and_of_a_held_torque():
    assert control_blocks(BoundOptions(N=10), 1.0) == (10, 1)
    # 1 s held 0.25 s: 4 periods; 10 intervals rounded up to 3 per period.
    assert control_blocks(BoundOptions(N=10, hold=0.25), 1.0) == (4, 3)
    assert control_blocks(BoundOptions(N=8, hold=0.25), 1.0) == (4, 2)
    # Fewer intervals than periods: one interval each.
    assert control_blocks(BoundOptions(N=2, hold=0.25), 1.0) == (4, 1)
    # A hold equal to the horizon is one period; 0.1 s into 0.3 s is 3 up to round-off (2.9999999999999996).
    assert control_blocks(BoundOptions(N=3, hold=1.0), 1.0) == (1, 3)
    assert control_blocks(BoundOptions(N=3, hold=0.1), 0.3) == (3, 1)


@pytest.mark.parametrize("hold, t_end", [(0.3, 1.0), (2.0, 1.0), (0.4, 1.0)])
def test_a_hold_that_does_not_divide_the_horizon_is_refused_naming_both(hold, t_end):
    with pytest.raises(ConfigError) as got:
        control_blocks(BoundOptions(N=10, hold=hold), t_end)
    assert _msg(got) == (f"BoundOptions.hold = {hold!r} is invalid: must divide the horizon t_end = {t_end!r} s "
                         "into a whole number of periods")


def test_smoothed_lugre_is_lugre_with_a_rounded_absolute_velocity():
    """ż = v − σ0·sqrt(v² + ε²)/g(v)·z and F = σ0 z + σ1 ż + σ2 v (closed form, the paper's
    parameters with σ2 ≠ 0 so every term counts), and the plant's ẋ = (v, (u − F)/m, ż)."""
    fr = LuGre(sigma2=0.005)
    z, v, eps, u = 1e-4, -0.05, 0.02, 0.3
    g = fr.Fc + (fr.Fs - fr.Fc) * math.exp(-(v / fr.vs) ** 2)
    zdot = v - fr.sigma0 * math.sqrt(v**2 + eps**2) / g * z
    F = fr.sigma0 * z + fr.sigma1 * zdot + fr.sigma2 * v
    zd, f = smooth_lugre(fr, z, v, eps)
    assert float(zd) == pytest.approx(zdot, rel=1e-14) and float(f) == pytest.approx(F, rel=1e-14)
    xdot, force = smooth_plant_rhs(Plant(m=M, friction=fr), ca.DM([0.7, v, z]), u, eps)
    assert np.allclose(np.asarray(xdot).ravel(), [v, (u - F) / M, zdot], rtol=1e-14, atol=0)
    assert float(force) == pytest.approx(F, rel=1e-14)


def test_limits_come_from_the_override_the_scenario_or_the_default():
    assert limits_for(Actuator(u_max=0.5, rate_max=3.0)) == (0.5, 3.0, "scenario [actuator]")
    assert limits_for(Actuator(u_max=0.5, rate_max=3.0), 0.2, 7.0) == (0.2, 7.0, "--umax")
    assert limits_for(Actuator(), None, 4.0) == (0.4, 4.0, "default 0.4 N·m (no limit in the scenario)")
    u, r, src = limits_for(Actuator(), math.inf)
    assert (u, r, src) == (math.inf, math.inf, "--umax") and isinstance(u, float)
    assert isinstance(limits_for(Actuator(), 1, 2)[1], float)


@pytest.mark.parametrize("u_max, rate, name, shown", [(0.0, None, "u_max", "0.0"), (None, -2.0, "rate_max", "-2.0"),
                                                     (float("nan"), None, "u_max", "nan"), (True, None, "u_max", "True"),
                                                     (None, 0, "rate_max", "0")])
def test_bad_limits_are_refused_naming_the_limit_and_its_value(u_max, rate, name, shown):
    with pytest.raises(ConfigError) as got:
        limits_for(Actuator(u_max=0.5), u_max, rate)
    assert _msg(got) == f"bound: {name} = {shown} is invalid: must be > 0 [N·m or N·m/s] (inf for no limit)"


# --- collocation.py: Radau points, the mesh, the transcription -------------------------------

def test_radau_points_and_weights_of_degree_three_are_radau_iia():
    """Radau IIA, 3 stages: τ = (4 − √6)/10, (4 + √6)/10, 1; weights (16 − √6)/36, (16 + √6)/36, 1/9."""
    tau, C, B = radau_coefficients(3)
    s6 = math.sqrt(6)
    assert np.allclose(tau, [0.0, (4 - s6) / 10, (4 + s6) / 10, 1.0], rtol=0, atol=1e-14)
    assert np.allclose(B, [(16 - s6) / 36, (16 + s6) / 36, 1 / 9], rtol=0, atol=1e-14)
    assert C.shape == (4, 4) and B.shape == (3,)
    # The derivative of the constant 1 is 0 at every node; of τ, 1.
    assert np.allclose(C.sum(axis=0), 0, atol=1e-12) and np.allclose(C.T @ tau, 1, atol=1e-12)


def test_uniform_mesh_geometry_of_a_linear_and_of_a_held_torque():
    lin = Mesh(t_end=1.0, N=4, d=3, per=1, linear=True)
    tau = radau_coefficients(3)[0]
    assert lin.h == 0.25 and lin.M == 5
    assert np.array_equal(lin.grid(), [0.0, 0.25, 0.5, 0.75, 1.0]) and np.allclose(lin.widths(), 0.25)
    assert np.allclose(lin.rate_steps(), [0.25] * 4)
    assert np.allclose(lin.points(), (np.arange(4)[:, None] * 0.25 + 0.25 * tau[None, 1:]).ravel(), atol=1e-15)
    assert np.array_equal(lin.control_grid(), lin.grid())
    held = Mesh(t_end=1.0, N=4, d=3, per=2)
    assert held.M == 2 and np.allclose(held.rate_steps(), [0.5])
    assert np.allclose(held.control_grid(), [0.0, 0.5, 1.0])
    nodes = Mesh(t_end=1.0, N=2, d=3, per=1, linear=True, nodes=(0.0, 0.2, 1.0))
    assert np.allclose(nodes.widths(), [0.2, 0.8]) and nodes.h == 0.5
    assert np.allclose(nodes.rate_steps(), [0.2, 0.8])
    assert np.allclose(nodes.points()[3:], 0.2 + 0.8 * tau[1:])


def test_make_mesh_is_uniform_without_refinement_reference_or_linear_torque(paper):
    ref, plant = paper.reference, paper.plant
    uniform = Mesh(t_end=20.0, N=40, d=3, per=1, linear=True)
    assert make_mesh(BoundOptions(N=40, refine=1), 20.0, ref, plant) == uniform
    assert make_mesh(BoundOptions(N=40), 20.0) == uniform                           # no reference
    assert make_mesh(BoundOptions(N=40, degree=4, refine=1), 20, ref, plant).d == 4
    held = make_mesh(BoundOptions(N=40, hold=1.0), 20.0, ref, plant)
    assert held == Mesh(t_end=20.0, N=40, d=3, per=2, linear=False)
    refined = make_mesh(BoundOptions(N=40), 20.0, ref, plant)
    want = low_speed_nodes(ref, 20.0, 40, 4.0, 3 * plant.friction.vs)
    assert refined.nodes is not None and np.array_equal(refined.grid(), want)
    assert isinstance(refined.t_end, float)


def test_low_speed_nodes_equidistribute_the_density():
    """x_r = t² on [0, 1]: |ẋ_r| = 2t < 1 for t < 0.5. Density 3 there, 1 after: of 8 intervals,
    3/(3 + 1) = 6 lie in [0, 0.5] (each 1/12 s long) and 2 in [0.5, 1] (0.25 s). The density
    jumps between two samples of the 401-point grid, smoothing the switch over 1/400 s."""
    g = low_speed_nodes(Expression("t**2"), 1.0, 8, 3.0, 1.0)
    assert g[0] == 0.0 and g[-1] == 1.0 and g.size == 9
    want = np.r_[np.arange(7) / 12, 0.75, 1.0]
    assert np.allclose(g, want, atol=3e-3)
    # The density is that factor, not a uniform grid, nor reversed (faster intervals fine).
    assert np.allclose(low_speed_nodes(Expression("t**2"), 1.0, 8, 1.0, 1.0), np.linspace(0, 1, 9), atol=1e-12)
    slow_only = low_speed_nodes(Expression("t**2"), 1.0, 8, 3.0, 10.0)       # slow everywhere: uniform again
    assert np.allclose(slow_only, np.linspace(0, 1, 9), atol=1e-12)


def test_mesh_sequence_halves_up_to_N_and_keeps_one_held_mesh(paper):
    ref, plant = paper.reference, paper.plant
    seq = mesh_sequence(BoundOptions(N=40, sequence=2, refine=1), 2.0, ref, plant)
    assert [m.N for m in seq] == [10, 20, 40]
    assert np.allclose(seq[-1].grid(), np.linspace(0, 2, 41))
    assert [m.N for m in mesh_sequence(BoundOptions(N=40, sequence=0), 2.0, ref, plant)] == [40]
    held = mesh_sequence(BoundOptions(N=40, sequence=1, hold=0.5), 2.0, ref, plant)
    assert held == [Mesh(t_end=2.0, N=40, d=3, per=10, linear=False)]
    refined = mesh_sequence(BoundOptions(N=40, sequence=1), 20.0, ref, plant)
    assert [m.N for m in refined] == [20, 40] and np.array_equal(refined[1].grid()[::2], refined[0].grid())


def test_bisect_halves_every_interval_keeping_uniform_meshes_uniform():
    m = Mesh(t_end=1.0, N=2, d=3, per=1, linear=True, nodes=(0.0, 0.2, 1.0))
    b = bisect(m)
    assert b.N == 4 and b.per == 1 and b.nodes == (0.0, 0.1, 0.2, 0.6, 1.0)
    u = bisect(Mesh(t_end=1.0, N=2, d=3, per=1, linear=True))
    assert u.nodes is None and u.N == 4
    h = bisect(Mesh(t_end=1.0, N=4, d=3, per=2))
    assert (h.N, h.per, h.M, h.nodes) == (8, 4, 2, None)


def test_state_scale_takes_each_floor_where_the_reference_is_smaller():
    plant = Plant()
    fr = plant.friction
    big = {"xr": np.array([0.0, -0.5, 0.2]), "vr": np.array([0.1, -2.0]), "ar": np.array([300.0, -400.0])}
    assert np.allclose(state_scale(plant, big, 1.0), [0.5, 2.0, fr.z_max, plant.m * 400.0], rtol=1e-15)
    small = {"xr": np.array([1e-5]), "vr": np.array([1e-6]), "ar": np.array([1.0])}
    # Positions floored at 1e-3 rad, speeds at x_s/t_end, torque at Fs.
    assert np.allclose(state_scale(plant, small, 0.5), [1e-3, 2e-3, fr.z_max, fr.Fs], rtol=1e-15)
    massless = Plant(m=1e-9, friction=LuGre(Fc=1e-15, Fs=1e-15, sigma0=1.0))
    assert state_scale(massless, small | {"ar": np.array([1e-6])}, 1.0)[3] == 1e-12


def test_sample_reference_is_the_exact_derivatives():
    t = np.array([0.0, 0.3, 1.1])
    s = sample_reference(Sine(amplitude=0.2, frequency=0.5), t)
    w = math.pi
    assert np.allclose(s["xr"], 0.2 * np.sin(w * t), rtol=0, atol=1e-15)
    assert np.allclose(s["vr"], 0.2 * w * np.cos(w * t), rtol=0, atol=1e-14)
    assert np.allclose(s["ar"], -0.2 * w**2 * np.sin(w * t), rtol=0, atol=1e-14)


def _tr(plant=None, ref=None, t_end=1.0, **kw):
    kw.setdefault("N", 4)
    kw.setdefault("refine", 1)
    kw.setdefault("sequence", 0)
    return transcribe(plant or Plant(m=M, friction=FRICTIONLESS), ref or Expression("t"), BoundOptions(**kw), t_end)


def test_transcription_sizes_bounds_and_parameters():
    tr = _tr(u_max=0.5, rate_max=2.0)
    nxs = 3 * 3 * 4
    assert tr.nw == nxs + 5 and tr.n_rate == 4 and tr.nlp["g"].numel() == nxs + 4
    assert tr.nlp["x"].numel() == tr.nw and tr.nlp["p"].numel() == 4 * 3 + 1
    b = tr.bounds(0.5, 2.0)
    us = tr.scale[3]
    assert np.all(np.isinf(b["lbx"][:nxs])) and np.all(b["lbx"][:nxs] < 0) and np.all(b["ubx"][:nxs] > 0)
    assert np.allclose(b["lbx"][nxs:], -0.5 / us) and np.allclose(b["ubx"][nxs:], 0.5 / us)
    assert np.all(b["lbg"][:nxs] == 0) and np.all(b["ubg"][:nxs] == 0)
    assert np.allclose(b["ubg"][nxs:], 2.0 * 0.25 / us) and np.allclose(b["lbg"][nxs:], -2.0 * 0.25 / us)
    p = tr.params(3e-3)
    assert p[-1] == 3e-3 and np.allclose(p[:-1], tr.mesh.points())      # x_r = t
    free = _tr()
    assert free.n_rate == 0 and free.nlp["g"].numel() == nxs
    assert free.bounds(0.5, math.inf)["lbg"].size == nxs
    forced = transcribe(Plant(m=M, friction=FRICTIONLESS), Expression("t"), BoundOptions(N=4, refine=1, sequence=0),
                        1.0, rate_limited=True)
    assert forced.n_rate == 4
    off = transcribe(Plant(m=M, friction=FRICTIONLESS), Expression("t"),
                     BoundOptions(N=4, refine=1, sequence=0, rate_max=1.0), 1.0, rate_limited=False)
    assert off.n_rate == 0
    one = transcribe(Plant(m=M, friction=FRICTIONLESS), Expression("t"), BoundOptions(N=2, hold=1.0, rate_max=1.0), 1.0)
    assert one.mesh.M == 1 and one.n_rate == 0                      # a single held value has no rate


def test_pack_unpack_nodes_and_torque_ends_round_trip():
    tr = _tr()
    rng = np.random.default_rng(0)
    X, U = rng.normal(size=(3, 12)), rng.normal(size=5)
    w = tr.pack(X, U)
    X2, U2 = tr.unpack(w)
    assert np.allclose(X2, X, rtol=1e-15) and np.allclose(U2, U, rtol=1e-15)
    assert np.allclose(w[:3], X[:, 0] / tr.scale[:3])          # column-major: the first point's 3 states first
    E = tr.ends(X)
    assert E.shape == (3, 5) and np.array_equal(E[:, 0], [0, 0, 0]) and np.array_equal(E[:, 1:], X[:, 2::3])
    nodes = tr.nodes(X)
    assert nodes.shape == (3, 4, 4) and np.array_equal(nodes[:, :, 0], E[:, :-1])
    assert np.array_equal(nodes[:, 1, 1:], X[:, 3:6])
    a, b = tr.torque_ends(U)
    assert np.array_equal(a, U[:-1]) and np.array_equal(b, U[1:])
    assert np.allclose(tr.interval_torque(U), 0.5 * (U[:-1] + U[1:]))
    held = transcribe(Plant(m=M, friction=FRICTIONLESS), Expression("t"), BoundOptions(N=4, hold=0.5), 1.0)
    a, b = held.torque_ends(np.array([1.0, 2.0]))
    assert np.array_equal(a, [1, 1, 2, 2]) and np.array_equal(b, a)
    assert np.array_equal(held.interval_torque(np.array([1.0, 2.0])), [1, 1, 2, 2])


def test_objective_is_the_mean_square_error_in_square_millirad():
    """x = 0 against x_r = t over 1 s: (1/T)∫t² dt = 1/3 rad², i.e. 1e6/3 in mrad² (Radau is exact
    for this quadratic); x_r = 0.5 + t over 2 s: (1/2)∫(0.5 + t)² = 2.1666... rad²."""
    for ref, T, want in ((Expression("t"), 1.0, 1 / 3), (Expression("0.5+t"), 2.0, ((2.5**3 - 0.5**3) / 3) / 2)):
        tr = _tr(ref=ref, t_end=T)
        f = ca.Function("f", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["f"]])
        assert float(f(np.zeros(tr.nw), tr.params(1e-4))) == pytest.approx(want / 1e-6, rel=1e-12)


@pytest.mark.parametrize("N, degree", [(1, 3), (2, 3), (4, 3), (2, 4)])
def test_collocation_residuals_vanish_on_an_exact_polynomial_trajectory(N, degree):
    """Frictionless plant (F ≈ 1e-8 z), torque ramp u = a + b t: x = (a t²/2 + b t³/6)/m is a cubic,
    which Radau of degree >= 3 reproduces exactly; z is the one state off its polynomial, so only
    the x and v rows are checked (to the 1e-8 N·m of residual friction). N = 1 and 2: the first
    interval starts at x_init, the others at their predecessor's end."""
    plant = Plant(m=M, friction=FRICTIONLESS)
    tr = _tr(plant=plant, N=N, degree=degree)
    assert tr.mesh.d == degree and tr.nw == 3 * degree * N + N + 1
    a, b = 1e-3, 2e-3
    t = tr.mesh.points()
    X = np.vstack([(a * t**2 / 2 + b * t**3 / 6) / M, (a * t + b * t**2 / 2) / M, np.zeros_like(t)])
    U = a + b * tr.mesh.grid()
    g = ca.Function("g", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["g"]])
    res = np.asarray(g(tr.pack(X, U), tr.params(1e-4))).reshape(3, -1, order="F")
    assert res.shape == (3, degree * N) and np.max(np.abs(res[:2])) < 1e-9
    # A wrong torque (its ramp 10 % steeper) leaves a residual in v of the order h·Δu/(m v_s).
    bad = np.asarray(g(tr.pack(X, a + 1.1 * b * tr.mesh.grid()), tr.params(1e-4))).reshape(3, -1, order="F")
    assert np.max(np.abs(bad[1])) > 1e-4


def test_collocation_of_a_held_torque_applies_each_value_over_its_own_block():
    """Held over 0.5 s (4 intervals, 2 per block), torques U1 then U2: x is quadratic on each block
    (exact for Radau); swapping the two values, or spreading them interval by interval, breaks it."""
    plant = Plant(m=M, friction=FRICTIONLESS)
    tr = transcribe(plant, Expression("t"), BoundOptions(N=4, hold=0.5), 1.0)
    U1, U2 = 1e-3, -2e-3
    t = tr.mesh.points()
    u = np.where(t <= 0.5, U1, U2)
    v1 = U1 * 0.5 / M
    x = np.where(t <= 0.5, U1 * t**2 / (2 * M), U1 * 0.125 / M + v1 * (t - 0.5) + U2 * (t - 0.5) ** 2 / (2 * M))
    v = np.where(t <= 0.5, U1 * t / M, v1 + U2 * (t - 0.5) / M)
    X = np.vstack([x, v, 0 * t])
    g = ca.Function("g", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["g"]])
    res = np.asarray(g(tr.pack(X, [U1, U2]), tr.params(1e-4))).reshape(3, -1, order="F")
    assert np.max(np.abs(res[:2])) < 1e-9 and np.allclose(u[:6], U1)
    swapped = np.asarray(g(tr.pack(X, [U2, U1]), tr.params(1e-4))).reshape(3, -1, order="F")
    assert np.max(np.abs(swapped[1])) > 1e-3


def test_objective_weighs_the_optimisers_position_in_physical_units():
    """x = 2t at every point against x_r = 2t + 0.1 over 2 s: the error is 0.1 rad throughout,
    f = 1e4 mrad² (the position scale, max|x_r| = 4.1 rad, must be undone; the speed scale is
    x_s/t_end = 2.05 rad/s, another number)."""
    tr = _tr(ref=Expression("2*t+0.1"), t_end=2.0)
    t = tr.mesh.points()
    f = ca.Function("f", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["f"]])
    w = tr.pack(np.vstack([2 * t, np.full_like(t, 2.0), 0 * t]), np.zeros(5))
    assert tuple(tr.scale[:2]) == pytest.approx((4.1, 2.05))
    assert float(f(w, tr.params(1e-4))) == pytest.approx(1e4, rel=1e-12)


def test_collocation_residual_of_a_frozen_state_is_minus_h_times_the_smoothed_dynamics():
    """All points equal to x_init (a constant polynomial, derivative 0) under a constant torque:
    each point's residual is −h·f(x, u, ε_v)/S, f the smoothed LuGre plant in closed form (the
    paper's friction with σ2 ≠ 0, ε_v = 0.02 rad/s passed as the NLP's parameter)."""
    fr = LuGre(sigma2=0.005)
    plant = Plant(m=M, friction=fr)
    x0, u0, eps = np.array([0.1, 0.05, 1e-4]), 0.3, 0.02
    tr = transcribe(plant, Sine(amplitude=0.2, frequency=0.5), BoundOptions(N=4, refine=1, sequence=0), 1.0,
                    x_init=tuple(x0))
    X = np.repeat(x0[:, None], 12, axis=1)
    g = ca.Function("g", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["g"]])
    res = np.asarray(g(tr.pack(X, np.full(5, u0)), tr.params(eps))).reshape(3, -1, order="F")
    z, v = x0[2], x0[1]
    gv = fr.Fc + (fr.Fs - fr.Fc) * math.exp(-(v / fr.vs) ** 2)
    zdot = v - fr.sigma0 * math.sqrt(v**2 + eps**2) / gv * z
    F = fr.sigma0 * z + fr.sigma1 * zdot + fr.sigma2 * v
    want = -0.25 * np.array([v, (u0 - F) / M, zdot]) / tr.scale[:3]
    assert np.allclose(res, want[:, None], rtol=1e-12, atol=0)


def test_transcription_starts_from_x_init():
    """A nonzero initial state enters the first interval's start and the replay's ends."""
    tr = transcribe(Plant(m=M, friction=FRICTIONLESS), Expression("t"), BoundOptions(N=4, refine=1, sequence=0), 1.0,
                    x_init=(0.1, 0.2, 0.0))
    X = np.zeros((3, 12))
    assert np.array_equal(tr.ends(X)[:, 0], [0.1, 0.2, 0.0])
    g = ca.Function("g", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["g"]])
    res = np.asarray(g(tr.pack(X, np.zeros(5)), tr.params(1e-4))).reshape(3, -1, order="F")
    # Σ_r C_r1 ξ_r with ξ_0 = x_init/S and the rest 0: C[0, 1]·x_init/S in the first point's row.
    C = radau_coefficients(3)[1]
    assert res[0, 0] == pytest.approx(C[0, 1] * 0.1 / tr.scale[0], rel=1e-12)
    assert np.all(res[0, 3:] == 0)


# --- guess.py: the starts' initial points ----------------------------------------------------

def test_block_mean_interpolates_a_linear_torque_and_averages_a_held_one():
    """u(t) = 1 + 2t + 3t² at the collocation points: a linear torque takes its values at the
    interior nodes (np.interp; at t = 0, before the first point, the first point's value); a held
    one its exact mean over each block (Radau is exact for the quadratic)."""
    lin = _tr(N=4)
    t = lin.mesh.points()
    u = 1 + 2 * t + 3 * t**2
    nodes = guess._block_mean(lin, u)
    g = lin.mesh.grid()
    assert nodes.size == 5 and nodes[0] == u[0] and nodes[-1] == pytest.approx(6.0, rel=1e-14)
    # interior nodes lie between the last point of one interval (the node itself) and the next
    assert np.allclose(nodes[1:], 1 + 2 * g[1:] + 3 * g[1:] ** 2, rtol=1e-14)
    held = transcribe(Plant(m=M, friction=FRICTIONLESS), Expression("t"), BoundOptions(N=4, hold=0.5), 1.0)
    th = held.mesh.points()
    means = guess._block_mean(held, 1 + 2 * th + 3 * th**2)

    def prim(s):
        return s + s**2 + s**3
    assert np.allclose(means, [(prim(0.5) - prim(0)) / 0.5, (prim(1) - prim(0.5)) / 0.5], rtol=1e-13)


def test_clipped_start_keeps_the_states_and_clips_the_torque_both_ways():
    tr = _tr(N=4)
    t = tr.mesh.points()
    X = np.vstack([t, 2 * t, 0 * t])
    w = guess.clipped(tr, X, 4 * t - 2, 1.0)              # -2 .. 2 N·m, clipped to ±1
    X2, U = tr.unpack(w)
    assert np.allclose(X2, X, rtol=1e-15)
    assert U.min() == -1.0 and U.max() == 1.0 and np.allclose(U[1:4], np.clip(4 * tr.mesh.grid()[1:4] - 2, -1, 1))


def test_inverse_dynamics_torque_is_m_times_acceleration_plus_the_lugre_force():
    """Along x_r the bristle state solves ż = ẋ_r − σ0|ẋ_r| z/g(ẋ_r) (checked against scipy's
    LSODA at 1e-12, CVODES at rtol 1e-10) and the torque is m ẍ_r + σ0 z + σ1 ż + σ2 ẋ_r at every point."""
    from scipy.integrate import solve_ivp

    fr = LuGre(sigma2=0.005)
    plant, ref = Plant(m=M, friction=fr), Sine(amplitude=0.2, frequency=1.0)
    tr = transcribe(plant, ref, BoundOptions(N=10, refine=1, sequence=0), 0.5)
    X, u = guess.inverse_dynamics_torque(tr, plant, ref, TIGHT)
    t = tr.mesh.points()
    w = 2 * math.pi
    vr, ar = 0.2 * w * np.cos(w * t), -0.2 * w**2 * np.sin(w * t)

    def g(v):
        return fr.Fc + (fr.Fs - fr.Fc) * np.exp(-(v / fr.vs) ** 2)

    def zdot(s, z):
        v = 0.2 * w * np.cos(w * s)
        return v - fr.sigma0 * abs(v) / g(v) * z
    z = solve_ivp(zdot, (0, 0.5), [0.0], t_eval=t, method="LSODA", rtol=1e-12, atol=1e-14).y[0]
    assert np.allclose(X[0], 0.2 * np.sin(w * t), atol=1e-15) and np.allclose(X[1], vr, rtol=1e-12)
    # Measured 1.1e-9 z_max at these tolerances (8.6e-7 at the default ones, so ``tol`` is used).
    assert np.allclose(X[2], z, rtol=0, atol=1e-8 * fr.z_max)
    F = fr.sigma0 * X[2] + fr.sigma1 * np.array([zdot(s, zz) for s, zz in zip(t, X[2])]) + fr.sigma2 * vr
    assert np.allclose(u, M * ar + F, rtol=1e-12, atol=1e-14)


def test_inverse_dynamics_starts_the_bristles_at_x_init():
    """At rest (x_r = 0) the bristles relax from z(0) only through σ0|v|: with v = 0 they stay put,
    and the torque that holds them is σ0 z(0)."""
    plant, ref = Plant(), Expression("0*t")
    tr = transcribe(plant, ref, BoundOptions(N=2, refine=1, sequence=0), 0.2, x_init=(0.0, 0.0, 1e-4))
    X, u = guess.inverse_dynamics_torque(tr, plant, ref)
    assert np.allclose(X[2], 1e-4, rtol=1e-9) and np.allclose(u, plant.friction.sigma0 * 1e-4, rtol=1e-9)


def test_from_trajectory_samples_a_simulated_loop_at_the_points():
    tr = _tr(N=4)
    ts = np.linspace(0, 1, 101)
    res = SimpleNamespace(t=ts, x=ts**2, v=2 * ts, z=1e-5 * ts, u=3 * ts - 1)
    X, U = tr.unpack(guess.from_trajectory(tr, res, 1.5))
    t = tr.mesh.points()
    assert np.allclose(X[0], t**2, atol=3e-5) and np.allclose(X[1], 2 * t, rtol=1e-12)
    assert np.allclose(X[2], 1e-5 * t, rtol=1e-12)
    g = tr.mesh.grid()
    assert np.allclose(U[1:], np.clip(3 * g[1:] - 1, -1.5, 1.5), rtol=1e-12) and U.max() == 1.5


def test_refine_carries_a_coarse_solution_onto_the_bisected_mesh():
    """States linear in time are interpolated exactly (the start from x_init included); a linear
    torque on the fine nodes is exactly the coarse one; a held one is sampled per fine block."""
    coarse = _tr(N=2)
    fine = transcribe(coarse.plant, Expression("t"), BoundOptions(N=4, refine=1, sequence=0), 1.0,
                      mesh=bisect(coarse.mesh))
    t = coarse.mesh.points()
    Xc = np.vstack([0.3 * t, -t, 1e-5 * t])
    wc = coarse.pack(Xc, np.array([0.0, 1.0, -1.0]))
    X, U = fine.unpack(guess.refine(fine, coarse, wc))
    tf = fine.mesh.points()
    assert np.allclose(X, np.vstack([0.3 * tf, -tf, 1e-5 * tf]), rtol=1e-12, atol=1e-18)
    assert np.allclose(U, [0.0, 0.5, 1.0, 0.0, -1.0], atol=1e-14)
    hc = transcribe(coarse.plant, Expression("t"), BoundOptions(N=2, hold=0.5), 1.0)
    hf = transcribe(coarse.plant, Expression("t"), BoundOptions(N=4, hold=0.25), 1.0)
    _, Uh = hf.unpack(guess.refine(hf, hc, hc.pack(np.zeros((3, 6)), np.array([2.0, -3.0]))))
    assert np.allclose(Uh, [2.0, 2.0, -3.0, -3.0])
    # A linear torque onto a held mesh: each block takes the value of the last coarse node
    # before its middle (nodes 0, 0.5, 1 s; middles 0.125 ... 0.875 s).
    _, Ulh = hf.unpack(guess.refine(hf, coarse, wc))
    assert np.array_equal(Ulh, [0.0, 0.0, 1.0, 1.0])


def test_refine_multipliers_interpolate_halve_and_repeat():
    coarse = _tr(N=2, rate_max=1.0)
    fine = transcribe(coarse.plant, Expression("t"), BoundOptions(N=4, refine=1, sequence=0, rate_max=1.0), 1.0,
                      mesh=bisect(coarse.mesh))
    nc = 3 * 3 * 2
    lam_x = np.r_[np.full(nc, 7.0), [1.0, 3.0, 5.0]]
    tc = coarse.mesh.points()
    lam_g = np.r_[np.vstack([tc, 2 * tc, 3 * tc]).ravel(order="F"), [4.0, -6.0]]
    lx, lg = guess.refine_multipliers(fine, coarse, lam_x, lam_g)
    nf = 3 * 3 * 4
    assert lx.size == fine.nw and np.all(lx[:nf] == 0) and np.allclose(lx[nf:], [1, 2, 3, 4, 5])
    tf = fine.mesh.points()
    want = 0.5 * np.vstack([np.interp(tf, tc, k * tc) for k in (1, 2, 3)]).ravel(order="F")
    assert lg.size == nf + 4 and np.allclose(lg[:nf], want) and np.array_equal(lg[nf:], [4, 4, -6, -6])
    # Without a rate constraint on the fine mesh, no rate multipliers; on the coarse only, zeros.
    free = transcribe(coarse.plant, Expression("t"), BoundOptions(N=4, refine=1, sequence=0), 1.0,
                      mesh=bisect(coarse.mesh))
    assert guess.refine_multipliers(free, coarse, lam_x, lam_g)[1].size == nf
    nofree = _tr(N=2)
    lx2, lg2 = guess.refine_multipliers(fine, nofree, lam_x, lam_g[:nc])
    assert np.all(lg2[nf:] == 0)
    # Not a bisection, or a held torque: no multipliers.
    same = _tr(N=2, rate_max=1.0)
    assert guess.refine_multipliers(same, coarse, lam_x, lam_g) is None
    held = transcribe(coarse.plant, Expression("t"), BoundOptions(N=4, hold=0.25), 1.0)
    assert guess.refine_multipliers(held, coarse, lam_x, lam_g) is None


# --- ipopt.py: options, solver cache, the monitor --------------------------------------------

def test_ipopt_options_cold_and_warm():
    tr = _tr()
    cold = ipopt._options(tr, tol=1e-4, max_iter=7, progress=False, print_every=3, warm=False)
    assert cold == {"ipopt": {"tol": 1e-4, "acceptable_tol": 1e-2, "max_iter": 7, "linear_solver": "mumps",
                              "hessian_approximation": "exact", "print_level": 0, "print_frequency_iter": 3,
                              "sb": "yes", "mu_strategy": "adaptive"}, "print_time": False, "expand": True}
    warm = ipopt._options(tr, tol=1e-6, max_iter=7, progress=True, print_every=3, warm=True)["ipopt"]
    assert warm["print_level"] == 5
    assert {k: warm[k] for k in ("warm_start_init_point", "warm_start_bound_push", "warm_start_slack_bound_push",
                                 "warm_start_mult_bound_push", "mu_init")} == \
        {"warm_start_init_point": "yes", "warm_start_bound_push": 1e-9, "warm_start_slack_bound_push": 1e-9,
         "warm_start_mult_bound_push": 1e-9, "mu_init": 1e-7}


def test_solvers_are_built_once_per_setting_and_named_by_warmth():
    tr = _tr()
    a = ipopt.solver(tr)
    assert ipopt.solver(tr, tol=1e-8, max_iter=3000, progress=False, print_every=25, warm=False) is a
    w = ipopt.solver(tr, warm=True)
    assert w is not a and a[0].name() == "bound" and w[0].name() == "bound_warm"
    assert ipopt.solver(tr, tol=1e-6) is not a and ipopt.solver(tr, max_iter=5) is not a
    assert len(tr._solvers) == 4
    mon = a[1]
    assert (mon.nx, mon.ng) == (tr.nw, tr.nlp["g"].numel())


def test_monitor_declares_ipopts_outputs_with_their_sizes():
    mon = ipopt._Monitor(5, 3)
    names = [mon.get_name_in(i) for i in range(mon.get_n_in())]
    assert names == list(ca.nlpsol_out()) and mon.get_n_out() == 1 and mon.get_name_out(0) == "ret"
    sizes = {n: mon.get_sparsity_in(i).shape for i, n in enumerate(names)}
    assert sizes == {"x": (5, 1), "f": (1, 1), "g": (3, 1), "lam_x": (5, 1), "lam_g": (3, 1), "lam_p": (0, 1)}
    assert mon.rule is None and mon.iteration == 0


def test_monitor_at_exactly_after_iterations_and_at_exactly_the_margin():
    """The rule is judged from iteration ``after`` on (not after it), and a start exactly at
    (1 + margin)² × best goes on; f below 0 reports an RMS of 0."""
    mon = ipopt._Monitor(1, 1)

    def step(f):
        arg = [ca.DM.zeros(mon.get_sparsity_in(i)) for i in range(mon.get_n_in())]
        arg[ca.nlpsol_out().index("f")] = ca.DM(f)
        return mon.eval(arg)[0]

    mon.rule = ipopt.StopRule(best=SimpleNamespace(value=4.0), after=2, margin=0.5)
    assert step(100.0) == 0 and step(9.0) == 0 and step(9.0 + 1e-9) == 1     # (1.5)² × 4 = 9
    assert mon.rule.stopped_at == (3, pytest.approx(math.sqrt(9e-6)), pytest.approx(2e-3))
    mon.iteration, mon.rule = 0, ipopt.StopRule(best=SimpleNamespace(value=-1.0), after=1, margin=0.5)
    assert step(1.0) == 1 and mon.rule.stopped_at[1:] == (pytest.approx(1e-3), 0.0)


class _FakeNlp:
    """An nlpsol stand-in: records its arguments, returns a fixed solution and status."""

    def __init__(self, status, iters=3, f=4e-6):
        self.status, self.iters, self.f, self.args = status, iters, f, None

    def __call__(self, **args):
        self.args = args
        n = args["x0"].size
        return {"x": ca.DM(args["x0"] + 1.0), "lam_x": ca.DM.ones(n), "lam_g": ca.DM.zeros(args["lbg"].size),
                "f": ca.DM(self.f)}

    def stats(self):
        return {"return_status": self.status, "iter_count": self.iters}


def test_ipopt_solve_passes_start_parameters_bounds_and_multipliers(monkeypatch):
    tr = _tr(u_max=0.5, rate_max=2.0)
    fake, mon = _FakeNlp("Solve_Succeeded", iters=3, f=4e-6), ipopt._Monitor(tr.nw, tr.nlp["g"].numel())
    seen = {}

    def solver(tr_, **kw):
        seen.update(kw)
        return fake, mon
    monkeypatch.setattr(ipopt, "solver", solver)
    w0 = np.arange(tr.nw, dtype=float)
    rule = ipopt.StopRule(best=SimpleNamespace(value=1.0), after=1, margin=0.1, stopped_at=(5, 1e-3, 1e-4))
    out = ipopt.solve(tr, w0, u_max=0.5, rate_max=2.0, eps_v=3e-3, tol=1e-5, max_iter=9, progress=True, print_every=4,
                      lam_x0=np.zeros(tr.nw), lam_g0=np.zeros(tr.nlp["g"].numel()), stop=rule)
    assert seen == {"tol": 1e-5, "max_iter": 9, "progress": True, "print_every": 4, "warm": True}
    a = fake.args
    assert np.array_equal(a["x0"], w0) and np.array_equal(a["p"], tr.params(3e-3))
    for k, v in tr.bounds(0.5, 2.0).items():
        assert np.array_equal(a[k], v)
    assert np.array_equal(a["lam_x0"], np.zeros(tr.nw)) and a["lam_g0"].size == tr.nlp["g"].numel()
    assert mon.rule is None                                        # the rule is removed after the solve
    assert out["success"] and out["status"] == "Solve_Succeeded" and out["iterations"] == 3
    assert out["f"] == 4e-6 and np.array_equal(out["w"], w0 + 1) and out["stopped"] == (5, 1e-3, 1e-4)
    assert out["wall_s"] >= 0 and out["build_wall_s"] >= 0 and np.all(out["lam_x"] == 1)
    ipopt.solve(tr, w0, u_max=0.5, rate_max=2.0, eps_v=3e-3)
    assert seen["warm"] is False and "lam_x0" not in fake.args


def test_ipopt_failure_is_returned_when_asked_and_its_advice_defaults(monkeypatch):
    tr = _tr()
    monkeypatch.setattr(ipopt, "solver", lambda tr_, **kw: (_FakeNlp("Some_New_Status", iters=11), ipopt._Monitor(1, 1)))
    out = ipopt.solve(tr, np.zeros(tr.nw), u_max=0.25, rate_max=math.inf, eps_v=1e-4, raise_on_failure=False)
    assert out["success"] is False and out["status"] == "Some_New_Status" and out["stopped"] is None
    with pytest.raises(SolveError) as got:
        ipopt.solve(tr, np.zeros(tr.nw), u_max=0.25, rate_max=math.inf, eps_v=2e-4, label="here")
    assert _msg(got) == ("here: Ipopt returned 'Some_New_Status' after 11 iterations (N = 4, u_max = 0.25 N·m, "
                         "eps_v = 0.0002 rad/s); check the limits (u_max, rate_max), eps_v and N")
    with pytest.raises(SolveError) as got:
        ipopt.solve(tr, np.zeros(tr.nw), u_max=0.25, rate_max=math.inf, eps_v=2e-4)
    assert _msg(got).startswith("bound: Ipopt returned 'Some_New_Status'")
    assert got.value.status == "Some_New_Status" and got.value.iterations == 11
    monkeypatch.setattr(ipopt, "solver", lambda tr_, **kw: (_FakeNlp("Solved_To_Acceptable_Level"), ipopt._Monitor(1, 1)))
    assert ipopt.solve(tr, np.zeros(tr.nw), u_max=0.25, rate_max=math.inf, eps_v=1e-4)["success"] is True


def test_ipopt_solves_a_small_bound_and_counts_its_iterations():
    """The real solver on a 4-interval frictionless problem (x_r = t from rest, u_max loose)."""
    tr = _tr(u_max=1.0)
    sol = ipopt.solve(tr, np.zeros(tr.nw), u_max=1.0, rate_max=math.inf, eps_v=1e-4)
    assert sol["success"] and sol["status"] == "Solve_Succeeded" and sol["iterations"] >= 1
    assert sol["w"].size == tr.nw and sol["lam_g"].size == tr.nlp["g"].numel() and sol["stopped"] is None
    _, U = tr.unpack(sol["w"])
    assert np.max(np.abs(U)) <= 1.0 * (1 + 1e-8)


# --- starts.py: the starts and their plumbing -------------------------------------------------

def test_rms_of_is_the_root_of_the_objective_in_rad():
    assert starts.rms_of({"f": 4.0}) == pytest.approx(2e-3, rel=1e-15)
    assert starts.rms_of({"f": -1e-9}) == 0.0 and isinstance(starts.rms_of({"f": 1}), float)
    assert starts._Best().value == math.inf
    assert starts.STARTS == ("inverse_dynamics", "loop", "homotopy")
    assert starts.LAUNCH_ORDER == ("homotopy", "inverse_dynamics", "loop") and starts.START_METHOD == "spawn"


def test_solve_limits_solves_at_the_options_limits_and_settings(monkeypatch):
    seen = []
    monkeypatch.setattr(starts.ipopt, "solve", lambda tr, w0, **kw: seen.append((tr, w0, kw)) or "sol")
    opts = BoundOptions(N=4, u_max=0.3, rate_max=2.0, tol=1e-6, max_iter=11, progress=True, print_every=2)
    assert starts.solve_limits("tr", "w0", opts, 5e-3, "lbl", lam_x0=1) == "sol"
    assert seen == [("tr", "w0", {"u_max": 0.3, "rate_max": 2.0, "eps_v": 5e-3, "tol": 1e-6, "max_iter": 11,
                                  "progress": True, "print_every": 2, "label": "lbl", "raise_on_failure": False,
                                  "lam_x0": 1})]


def _scripted(monkeypatch, module, statuses):
    """Replace ``module.solve_limits`` by a script: the k-th call returns statuses[k] with
    iterations k + 1, wall 0.5 and build 0.25 s; returns the list of calls (eps, label, kw)."""
    calls = []

    def fake(tr, w0, opts, eps, label, **kw):
        k = len(calls)
        calls.append({"w0": w0, "opts": opts, "eps": eps, "label": label, **kw})
        st = statuses[min(k, len(statuses) - 1)]
        return {"w": np.full(3, float(k)), "lam_x": np.full(3, 10.0 + k), "lam_g": np.full(2, 20.0 + k), "f": 1.0 + k,
                "status": st, "success": st in ipopt.SUCCESS, "iterations": k + 1, "wall_s": 0.5,
                "build_wall_s": 0.25, "stopped": None}
    monkeypatch.setattr(module, "solve_limits", fake)
    return calls


def test_homotopy_goes_through_every_blunter_smoothing_warm(monkeypatch):
    calls = _scripted(monkeypatch, starts, ["Solve_Succeeded"])
    opts = BoundOptions(N=4, eps_v=1e-4)
    out = starts._homotopy("tr", "w0", opts, "hom", stop="rule")
    assert [c["eps"] for c in calls] == [1e-2, 1e-3, 1e-4]
    assert [c["label"] for c in calls] == ["hom, eps_v = 0.01)", "hom, eps_v = 0.001)", "hom, eps_v = 0.0001)"]
    assert [c["stop"] for c in calls] == [None, None, "rule"]
    assert calls[0]["w0"] == "w0" and "lam_x0" not in calls[0]
    assert np.array_equal(calls[1]["w0"], np.zeros(3)) and np.array_equal(calls[2]["lam_x0"], np.full(3, 11.0))
    assert np.array_equal(calls[2]["lam_g0"], np.full(2, 21.0))
    assert (out["iterations"], out["wall_s"], out["build_wall_s"], out["f"]) == (6, 1.5, 0.75, 3.0)
    # ε_v between the two blunt ones: only 1e-2 is blunter; at 1e-3 exactly, 1e-3 is not repeated.
    calls.clear()
    starts._homotopy("tr", "w0", BoundOptions(N=4, eps_v=5e-3), "hom")
    assert [c["eps"] for c in calls] == [1e-2, 5e-3]
    calls.clear()
    starts._homotopy("tr", "w0", BoundOptions(N=4, eps_v=1e-3), "hom")
    assert [c["eps"] for c in calls] == [1e-2, 1e-3]
    calls.clear()
    starts._homotopy("tr", "w0", BoundOptions(N=4, eps_v=0.1), "hom")
    assert [c["eps"] for c in calls] == [0.1]


def test_homotopy_stops_at_its_first_failure(monkeypatch):
    calls = _scripted(monkeypatch, starts, ["Solve_Succeeded", "Restoration_Failed", "Solve_Succeeded"])
    out = starts._homotopy("tr", "w0", BoundOptions(N=4), "hom")
    assert len(calls) == 2 and out["status"] == "Restoration_Failed" and not out["success"]
    assert out["iterations"] == 3 and out["wall_s"] == 1.0


def test_solve_start_of_each_kind_with_its_rule(paper, monkeypatch):
    calls = _scripted(monkeypatch, starts, ["Solve_Succeeded"])
    opts = BoundOptions(N=4, u_max=0.5, stop_after=7, stop_margin=0.3)
    tr = transcribe(paper.plant, paper.reference, opts, 0.2)
    task = {"name": "inverse_dynamics", "plant": paper.plant, "ref": paper.reference, "opts": opts, "t_end": 0.2,
            "mesh": tr.mesh, "tol": paper.tolerances, "loop_case": None, "loop_result": None}
    best = SimpleNamespace(value=2.0)
    out = starts.solve_start(task, best)
    rule = calls[0]["stop"]
    assert isinstance(rule, ipopt.StopRule) and (rule.best, rule.after, rule.margin) == (best, 7, 0.3)
    assert calls[0]["label"] == "bound (inverse-dynamics start)" and calls[0]["eps"] == opts.eps_v
    X, u = guess.inverse_dynamics_torque(tr, paper.plant, paper.reference, paper.tolerances)
    assert np.array_equal(calls[0]["w0"], guess.clipped(tr, X, u, 0.5))
    rec = out["record"]
    assert out["name"] == "inverse_dynamics" and rec["N"] == 4 and rec["iterations"] == 1
    assert rec["rms_rad"] == pytest.approx(1e-3) and rec["task_wall_s"] > 0 and rec["stopped"] is None
    calls.clear()
    starts.solve_start(task, None)
    assert calls[0]["stop"] is None                                  # no best: nothing to stop against
    calls.clear()
    starts.solve_start(task | {"opts": BoundOptions(N=4, u_max=0.5, stop_after=0)}, best)
    assert calls[0]["stop"] is None                                  # stop_after = 0: never stop
    calls.clear()
    ts = np.linspace(0, 0.2, 21)
    res = SimpleNamespace(case="pd_true", t=ts, x=ts, v=ts, z=ts * 0, u=ts * 10)
    out = starts.solve_start(task | {"name": "loop", "loop_result": res}, best)
    assert out["name"] == out["record"]["name"] == "loop:pd_true" and calls[0]["label"] == "bound (pd_true start)"
    assert np.array_equal(calls[0]["w0"], guess.from_trajectory(tr, res, 0.5)) and calls[0]["stop"].after == 7
    calls.clear()
    out = starts.solve_start(task | {"name": "homotopy"}, best)
    assert [c["label"] for c in calls] == [f"bound (homotopy start, eps_v = {e:g})" for e in (1e-2, 1e-3, 1e-4)]
    assert out["record"]["iterations"] == 1 + 2 + 3
    with pytest.raises(ValueError) as got:
        starts.solve_start(task | {"name": "nope"})
    assert _msg(got) == "bound: unknown start 'nope'; allowed: ('inverse_dynamics', 'loop', 'homotopy')"


def test_loop_start_simulates_on_a_grid_finer_than_its_shortest_interval(paper, monkeypatch):
    """The loop is simulated over the mesh's horizon at dt = min(1 ms, shortest interval / 4),
    under the bound's own actuator."""
    _scripted(monkeypatch, starts, ["Solve_Succeeded"])
    seen = []
    ts = np.linspace(0, 0.02, 5)

    def simulate(plant, ref, case, **kw):
        seen.append(kw)
        return SimpleNamespace(case=case.name, t=ts, x=ts, v=ts, z=ts, u=ts)
    monkeypatch.setattr(starts, "simulate", simulate)
    opts = BoundOptions(N=8, u_max=0.5, rate_max=4.0)
    tr = transcribe(paper.plant, paper.reference, opts, 0.02)
    task = {"name": "loop", "plant": paper.plant, "ref": paper.reference, "opts": opts, "t_end": 0.02, "mesh": tr.mesh,
            "tol": paper.tolerances, "loop_case": paper.case("pd_true"), "loop_result": None}
    starts.solve_start(task)
    hz, act = seen[0]["horizon"], seen[0]["actuator"]
    assert hz.t_end == 0.02 and hz.dt_out == pytest.approx(np.min(tr.mesh.widths()) / 4, rel=1e-12)
    assert (act.u_max, act.rate_max) == (0.5, 4.0) and seen[0]["tol"] is paper.tolerances
    long = transcribe(paper.plant, paper.reference, BoundOptions(N=4, u_max=0.5, refine=1), 0.2)
    starts.solve_start(task | {"mesh": long.mesh, "t_end": 0.2})
    assert seen[1]["horizon"].dt_out == 1e-3


def test_a_start_record_says_when_and_why_it_was_stopped():
    sol = {"status": "User_Requested_Stop", "success": False, "f": 9.0, "iterations": 4, "wall_s": 1.5,
           "build_wall_s": 0.5, "stopped": (4, 3e-3, 1e-3)}
    assert starts._record("loop", sol, 20) == {"name": "loop", "N": 20, "status": "User_Requested_Stop",
                                                "success": False, "rms_rad": pytest.approx(3e-3), "iterations": 4,
                                                "wall_s": 1.5, "build_wall_s": 0.5,
                                                "stopped": {"iteration": 4, "rms_rad": 3e-3, "best_rms_rad": 1e-3}}


def test_default_workers_is_one_per_start_at_most_one_per_core(monkeypatch):
    monkeypatch.setattr(starts.os, "cpu_count", lambda: 2)
    assert [starts.default_workers(n) for n in (0, 1, 2, 3)] == [1, 1, 2, 2]
    monkeypatch.setattr(starts.os, "cpu_count", lambda: None)
    assert starts.default_workers(3) == 1


def test_run_starts_launches_in_order_shares_the_best_and_records_in_the_callers_order(monkeypatch):
    launched = []
    f = {"homotopy": 5.0, "inverse_dynamics": 3.0, "loop": 4.0}

    def solve_start(task, best):
        launched.append((task["name"], best.value, task["t_end"], task["mesh"]))
        ok = task["name"] != "loop"
        sol = {"f": f[task["name"]], "success": ok}
        return {"name": task["name"] + "!", "sol": sol, "record": {"name": task["name"]}}
    monkeypatch.setattr(starts, "solve_start", solve_start)
    tr = SimpleNamespace(mesh=SimpleNamespace(t_end=0.2))
    opts = BoundOptions(N=4)
    records, sols = starts.run_starts(tr, "plant", "ref", opts, starts=("loop", "inverse_dynamics", "homotopy"),
                                      workers=1)
    assert [n for n, *_ in launched] == ["homotopy", "inverse_dynamics", "loop"]
    assert [b for _, b, *_ in launched] == [math.inf, 5.0, 3.0]     # a failed start does not count as best
    assert launched[0][2] == 0.2 and launched[0][3] is tr.mesh
    assert [r["name"] for r in records] == ["loop", "inverse_dynamics", "homotopy"]
    assert [n for n, _ in sols] == ["loop!", "inverse_dynamics!", "homotopy!"]
    launched.clear()
    starts.run_starts(tr, "plant", "ref", opts, starts=("homotopy",), workers=3, t_end=0.5)
    assert launched[0][2] == 0.5                                     # one task runs in this process
    with pytest.raises(ValueError) as got:
        starts.run_starts(tr, "plant", "ref", opts, starts=("homotopy", "other"))
    assert _msg(got) == "bound: unknown start 'other'; allowed: ('inverse_dynamics', 'loop', 'homotopy')"


def test_run_starts_leaves_out_the_solutions_of_skipped_starts(monkeypatch):
    monkeypatch.setattr(starts, "solve_start", lambda task, best: {"name": task["name"], "sol": None,
                                                                   "record": {"name": task["name"]}})
    records, sols = starts.run_starts(SimpleNamespace(mesh=SimpleNamespace(t_end=1.0)), "p", "r", BoundOptions(N=4),
                                      starts=("loop",))
    assert records == [{"name": "loop"}] and sols == []
    best = starts._Best()
    starts._update(best, {"sol": None})
    starts._update(best, {"sol": {"success": True, "f": 2.0}})
    starts._update(best, {"sol": {"success": True, "f": 3.0}})
    assert best.value == 2.0


# --- result.py: the result's derived numbers ---------------------------------------------------

def _result(**kw):
    t = np.array([0.0, 0.1, 0.3, 0.6])
    base = dict(status="Solve_Succeeded", success=True, rms_bound_rad=1e-3, iterations=5, solve_wall_s=0.5,
                best_start="homotopy", u_max=0.4, rate_max=5.0, hold=None, N=3, degree=3, eps_v=1e-4, t_end=0.6,
                t=t, x=t, v=t, z=t, u=np.zeros(3), xr=t, u_ends=np.array([[0.0, 0.2, -0.1], [0.2, -0.1, 0.3]]))
    return BoundResult(**(base | kw))


def test_result_peaks_widths_and_spread():
    r = _result()
    assert np.allclose(r.widths, [0.1, 0.2, 0.3])
    assert r.peak_torque == 0.3
    assert r.peak_rate == pytest.approx(2.0)                  # |0.2 − 0| / 0.1 s; 0.3/0.2 = 1.5; 0.4/0.3
    held = _result(hold=0.2, u_ends=np.array([[0.1, -0.3, 0.2], [0.1, -0.3, 0.2]]))
    assert held.peak_rate == pytest.approx(0.5 / 0.2)        # the largest jump, 0.5, over the hold period
    assert _result(hold=0.2, u_ends=np.array([[0.1], [0.1]])).peak_rate == 0.0
    r.starts = [{"success": True, "rms_rad": 2e-3}, {"success": False, "rms_rad": 9.0}, {"success": True, "rms_rad": 5e-4}]
    assert r.spread_rad == pytest.approx(1.5e-3)
    r.starts = [{"success": True, "rms_rad": 2e-3}]
    assert r.spread_rad == 0.0
    r.starts = [{"success": False, "rms_rad": 1.0}]
    assert math.isnan(r.spread_rad)
    assert BoundResult.certified is False


def test_result_binding_limits_at_their_tenth_of_a_percent():
    ends = np.array([[0.0, 0.3996], [0.3996, 0.0]])            # peak 0.3996 = 0.999·0.4; rate 0.3996/0.1 s
    t = np.array([0.0, 0.1, 0.2])
    r = _result(t=t, u_ends=ends, u_max=0.4, rate_max=3.996)
    assert r.binding == ["u_max", "rate_max"]
    below = _result(t=t, u_ends=ends * 0.9989, u_max=0.4, rate_max=3.996)
    assert below.binding == []
    assert _result(t=t, u_ends=ends, u_max=math.inf, rate_max=math.inf).binding == []
    assert _result(t=t, u_ends=ends, u_max=0.4, rate_max=100.0).binding == ["u_max"]


def test_result_summary_is_json_ready_and_counts_every_stage():
    import json

    r = _result(u_max=math.inf, rate_max=math.inf)
    r.stages = [{"iterations": 4}, {"iterations": 0}, {"iterations": 7}]
    r.replay_stabilised = {"rms_rad": 1.1e-3, "ratio": 1.1, "peak_torque_Nm": 0.2, "peak_rate_Nm_per_s": 3.0,
                           "within_limits": True, "within_10pct": True, "agrees_within_tolerance": True,
                           "rms_correction_Nm": 0.01}
    r.replay_open = {"rms_rad": 2e-3, "ratio": 2.0}
    r.starts = [{"success": False, "rms_rad": None}]
    s = r.summary()
    json.dumps(s)
    assert r.total_iterations == 11 == s["total_iterations"] and isinstance(r.total_iterations, int)
    assert s["u_max_Nm"] is None and s["rate_max_Nm_per_s"] is None and s["starts_spread_rad"] is None
    assert s["backoff_check"] is None and s["inverse_dynamics"] is None and s["mesh_check"] is None
    assert (s["rms_replay_rad"], s["replay_ratio"], s["rms_replay_open_loop_rad"], s["replay_open_loop_ratio"]) == \
        (1.1e-3, 1.1, 2e-3, 2.0)
    assert s["interval_s"] == [pytest.approx(0.1), pytest.approx(0.3)]
    assert s["max_abs_torque_Nm"] == 0.3 and s["max_abs_rate_Nm_per_s"] == pytest.approx(2.0)
    assert s["rms_best_found_rad"] == s["rms_bound_rad"] == 1e-3 and s["certified"] is False
    assert (s["N"], s["degree"], s["eps_v_rad_per_s"], s["t_end_s"], s["hold_s"]) == (3, 3, 1e-4, 0.6, None)
    assert _result(u_max=0.4).summary()["u_max_Nm"] == 0.4


def test_result_summary_carries_every_field_under_its_key():
    r = _result(rate_max=4.0, hold=None)
    r.stages, r.starts = [{"iterations": 2}], [{"success": True, "rms_rad": 1e-3}, {"success": True, "rms_rad": 3e-3}]
    r.replay_stabilised = {"rms_rad": 1.1e-3, "ratio": 1.1, "peak_torque_Nm": 0.2, "peak_rate_Nm_per_s": 3.0,
                           "within_limits": False, "within_10pct": True, "agrees_within_tolerance": False,
                           "rms_correction_Nm": 0.01}
    r.replay_open, r.replay_backoff = {"rms_rad": 2e-3, "ratio": 2.0}, {"status": "x"}
    r.mesh, r.inverse_dynamics, r.sequence, r.notes = {"N2": 6}, {"peak_torque_Nm": 1.0}, [{"N": 3}], ["n"]
    r.rms_achievable_rad, r.achievable_from, r.achievable_reason = 1.2e-3, "backoff", "why"
    r.verified, r.verification, r.total_wall_s, r.starts_wall_s, r.workers = True, "ok", 9.5, 4.5, 2
    s = r.summary()
    assert s == {
        "status": "Solve_Succeeded", "success": True, "rms_bound_rad": 1e-3, "rms_best_found_rad": 1e-3,
        "certified": False, "verified": True, "verification": "ok", "rms_replay_rad": 1.1e-3, "replay_ratio": 1.1,
        "replay_peak_torque_Nm": 0.2, "replay_peak_rate_Nm_per_s": 3.0, "replay_within_limits": False,
        "replay_within_10pct": True, "replay_agrees_within_tolerance": False, "replay_correction_rms_Nm": 0.01,
        "rms_replay_open_loop_rad": 2e-3, "replay_open_loop_ratio": 2.0, "backoff_check": {"status": "x"},
        "rms_achievable_rad": 1.2e-3, "achievable_from": "backoff", "achievable_reason": "why", "iterations": 5,
        "solve_wall_s": 0.5, "best_start": "homotopy", "total_wall_s": 9.5, "total_iterations": 2,
        "stages": [{"iterations": 2}], "starts_wall_s": 4.5, "workers": 2, "starts": r.starts,
        "starts_spread_rad": pytest.approx(2e-3), "mesh_check": {"N2": 6}, "inverse_dynamics": {"peak_torque_Nm": 1.0},
        "u_max_Nm": 0.4, "rate_max_Nm_per_s": 4.0, "hold_s": None, "N": 3, "degree": 3, "eps_v_rad_per_s": 1e-4,
        "t_end_s": 0.6, "max_abs_torque_Nm": 0.3, "max_abs_rate_Nm_per_s": pytest.approx(2.0),
        "binding_limits": [], "mesh_sequence": [{"N": 3}], "interval_s": [pytest.approx(0.1), pytest.approx(0.3)],
        "notes": ["n"]}


# --- verify.py: the replays' records, back-off, mesh check and the achievable value ----------

def test_stabilised_gains_are_critically_damped_at_400_rad_per_s():
    assert verify.stabilised_gains(Plant(m=0.0025)) == (pytest.approx(400.0), pytest.approx(2.0))
    assert verify.REPLAY_OMEGA == 400.0 and verify.REPLAY_MARGIN == 0.1


def _rp(rms, **kw):
    return {"rms_rad": rms, "rms_correction_Nm": 0.02, "peak_torque_Nm": 0.3, "peak_rate_Nm_per_s": 4.0,
            "within_limits": True, "wall_s": 0.1} | kw


def test_replay_record_ratio_and_its_two_agreements():
    rec = verify._replay_record(_rp(1.05e-3), 1e-3, 0.0, (1.0, 2.0))
    assert rec == {"rms_rad": 1.05e-3, "ratio": pytest.approx(1.05), "within_10pct": True, "floor_rad": 0.0,
                   "agrees_within_tolerance": True, "rms_correction_Nm": 0.02, "kp": 1.0, "kd": 2.0,
                   "peak_torque_Nm": 0.3, "peak_rate_Nm_per_s": 4.0, "within_limits": True, "wall_s": 0.1}
    far = verify._replay_record(_rp(1.5e-3), 1e-3, 0.0, (0, 0))
    assert not far["within_10pct"] and not far["agrees_within_tolerance"]
    low = verify._replay_record(_rp(0.85e-3), 1e-3, 0.0, (0, 0))
    assert not low["within_10pct"] and low["ratio"] == pytest.approx(0.85)
    # Within the floor: 1.5e-3 against 1e-3 agrees when the floor is at least 0.4e-3.
    assert verify._replay_record(_rp(1.5e-3), 1e-3, 4.01e-4, (0, 0))["agrees_within_tolerance"]
    assert not verify._replay_record(_rp(1.5e-3), 1e-3, 3.99e-4, (0, 0))["agrees_within_tolerance"]


def test_achievable_is_the_smaller_replay_inside_the_limits():
    stab = {"rms_rad": 2e-3, "within_limits": True}
    bo = {"rms_replay_rad": 1e-3, "within_limits": True}
    assert verify.achievable(stab, None) == (2e-3, "stabilised", "the stabilised replay: a trajectory of the exact "
                                                                 "plant inside every limit (to 0.1 %)")
    assert verify.achievable(stab, bo)[:2] == (1e-3, "backoff")
    assert verify.achievable(stab | {"rms_rad": 5e-4}, bo)[:2] == (5e-4, "stabilised")
    out = {"rms_rad": 2e-3, "within_limits": False, "peak_torque_Nm": 0.41234, "peak_rate_Nm_per_s": 5.5}
    assert verify.achievable(out, bo)[:2] == (1e-3, "backoff")
    assert verify.achievable(out, None) == (None, None, "the stabilised replay left the limits (peak 0.4123 N·m, "
                                                        "5.5 N·m/s)")
    failed = {"status": "Restoration_Failed"}
    assert verify.achievable(out, failed)[2] == ("the stabilised replay left the limits (peak 0.4123 N·m, 5.5 N·m/s); "
                                                 "the back-off re-solve ended 'Restoration_Failed'")
    bo_out = {"rms_replay_rad": 1e-3, "within_limits": False, "peak_torque_Nm": 0.5, "peak_rate_Nm_per_s": 1.0}
    assert verify.achievable(out, bo_out)[2].endswith("; the backoff replay left the limits (peak 0.5 N·m, 1 N·m/s)")
    assert verify.achievable({}, None) == (None, None, "no replay was run")
    assert verify.achievable({}, {}) == (None, None, "no replay was run")


def test_backoff_scales_only_the_binding_limits_and_retries_cold(monkeypatch):
    calls = _scripted(monkeypatch, verify, ["Restoration_Failed", "Infeasible_Problem_Detected"])
    best = {"w": np.zeros(3), "lam_x": np.ones(3), "lam_g": np.ones(2)}
    opts = BoundOptions(N=4, u_max=0.4, rate_max=5.0, eps_v=2e-4)
    out = verify.backoff_replay("tr", best, ["u_max"], "plant", "ref", opts, "tol")
    assert [c["label"] for c in calls] == ["bound (replay back-off)", "bound (replay back-off, cold)"]
    assert calls[0]["opts"].u_max == pytest.approx(0.36) and calls[0]["opts"].rate_max == 5.0
    assert calls[0]["eps"] == 2e-4 and calls[0]["lam_x0"] is best["lam_x"] and calls[0]["lam_g0"] is best["lam_g"]
    assert "lam_x0" not in calls[1]
    assert out == {"margin": 0.1, "limits_backed_off": ["u_max"], "u_max_Nm": pytest.approx(0.36),
                   "rate_max_Nm_per_s": 5.0, "status": "Infeasible_Problem_Detected", "iterations": 3, "wall_s": 1.5}
    calls.clear()
    out = verify.backoff_replay("tr", best, ["rate_max"], "plant", "ref",
                                BoundOptions(N=4, u_max=0.4, rate_max=math.inf), "tol")
    assert calls[0]["opts"].u_max == 0.4 and out["rate_max_Nm_per_s"] is None
    calls.clear()
    verify.backoff_replay("tr", best, ["rate_max", "u_max"], "plant", "ref", opts, "tol")
    assert (calls[0]["opts"].u_max, calls[0]["opts"].rate_max) == (pytest.approx(0.36), pytest.approx(4.5))


# --- solve.py: verification, exact tracking, notes, warm re-solve -----------------------------

def test_verification_names_what_failed():
    ok = {"within_limits": True, "within_10pct": True}
    r = SimpleNamespace(replay_stabilised=ok, mesh=None)
    assert solve_mod.verification(r) == (True, "stabilised replay inside every limit and within 10 % (or the "
                                               "replay's resolution); mesh check not run (--mesh-check)")
    r.mesh = {"within_5pct": True}
    assert solve_mod.verification(r)[1].endswith("; mesh check within 5 %")
    r.mesh = {"within_5pct": False, "agrees_within_tolerance": True}
    assert solve_mod.verification(r)[0] is True
    r.replay_stabilised = {"within_limits": True, "within_10pct": False, "agrees_within_tolerance": True}
    assert solve_mod.verification(r)[0] is True
    r.replay_stabilised = {"within_limits": True, "within_10pct": False, "ratio": 1.23456}
    r.mesh = {"within_5pct": False, "N2": 80, "rel_change": 0.0712}
    assert solve_mod.verification(r) == (False, "its stabilised replay differs (ratio 1.23); the mesh check N = 80 "
                                                "changes it by 7.12 %")
    r.replay_stabilised, r.mesh = {"within_limits": False}, {"N2": 80, "status": "Restoration_Failed"}
    assert solve_mod.verification(r) == (False, "its stabilised replay left the limits; the mesh check N = 80 ended "
                                                "'Restoration_Failed'")
    r.replay_stabilised, r.mesh = {}, {}
    assert solve_mod.verification(r) == (False, "its stabilised replay left the limits")


def test_exact_tracking_check_compares_peak_and_rate_with_the_limits():
    """Binary-exact numbers, so a limit equal to the peak (or the rate) is met exactly."""
    tr = SimpleNamespace(mesh=SimpleNamespace(points=lambda: np.array([0.0, 0.25, 0.75])))
    u = np.array([0.125, -0.625, 0.375])                  # peak 0.625; rates 3 and 2 N·m/s
    got = solve_mod.exact_tracking_check(tr, u, BoundOptions(u_max=0.625, rate_max=3.0))
    assert got == {"peak_torque_Nm": 0.625, "peak_rate_Nm_per_s": 3.0, "exact_tracking_feasible": True}
    assert not solve_mod.exact_tracking_check(tr, u, BoundOptions(u_max=0.6249))["exact_tracking_feasible"]
    assert not solve_mod.exact_tracking_check(tr, u, BoundOptions(rate_max=2.999))["exact_tracking_feasible"]
    held = BoundOptions(N=4, hold=0.1)
    assert not solve_mod.exact_tracking_check(tr, u, held)["exact_tracking_feasible"]
    one = SimpleNamespace(mesh=SimpleNamespace(points=lambda: np.array([0.1])))
    assert solve_mod.exact_tracking_check(one, np.array([-0.5]), BoundOptions()) == \
        {"peak_torque_Nm": 0.5, "peak_rate_Nm_per_s": 0.0, "exact_tracking_feasible": True}


def _stub(**kw):
    ok = {"within_10pct": True, "agrees_within_tolerance": True}
    base = dict(inverse_dynamics={}, binding=["u_max"], replay_stabilised=dict(ok), replay_open=dict(ok), mesh={},
                replay_backoff=None, rms_achievable_rad=1e-3, achievable_reason="", verified=True, u_max=0.3,
                rate_max=float("inf"), rms_bound_rad=1e-3, achievable_from="stabilised", verification="",
                t=np.linspace(0, 1, 11))
    r = SimpleNamespace(**(base | kw))
    r.widths = np.diff(r.t)
    return r


PAPER_FRICTION = Plant(m=0.0025, friction=LuGre(sigma2=0.005))


def test_notes_say_when_exact_tracking_is_feasible_with_the_mesh_widths():
    idyn = {"exact_tracking_feasible": True, "peak_torque_Nm": 0.31234}
    notes = solve_mod.notes_for(_stub(inverse_dynamics=idyn, rms_bound_rad=2.5e-9), PAPER_FRICTION)
    assert notes[1] == ("the reference's inverse-dynamics torque (peak 0.3123 N·m) satisfies the limits: with full "
                        "knowledge exact tracking is feasible, the bound in continuous time is 0, and 2.5e-09 rad is the "
                        "residue of a piecewise-linear torque on 0.1 s intervals (it falls as h^4)")
    graded = solve_mod.notes_for(_stub(inverse_dynamics=idyn, t=np.array([0.0, 0.05, 0.2, 1.0])), PAPER_FRICTION)
    assert "on 0.05-0.8 s intervals" in graded[1]
    assert solve_mod._widths(_stub(t=np.array([0.0, 0.3, 0.6 + 1e-12]))) == "0.3 s"


def test_notes_for_limits_at_or_below_coulomb_and_an_unverified_optimum():
    fr = PAPER_FRICTION.friction
    at_fc = solve_mod.notes_for(_stub(u_max=fr.Fc), PAPER_FRICTION)
    assert at_fc[1] == ("u_max = 0.22 N·m <= Fc = 0.22 N·m: the axis cannot slide, only deflect the bristles "
                        "(|x| <~ u_max/sigma0); the bound is close to the reference's own RMS")
    assert len(solve_mod.notes_for(_stub(u_max=fr.Fc * 1.001), PAPER_FRICTION)) == 1
    nv = solve_mod.notes_for(_stub(verified=False, u_max=0.3, verification="why", rms_bound_rad=1.2345e-4,
                                   rms_achievable_rad=2.5e-4, achievable_from="backoff"), PAPER_FRICTION)
    assert nv[1] == ("u_max = 0.3 N·m < Fs = 0.39 N·m: the optimiser's 0.000123 rad is NOT verified (why) and is not "
                     "called achievable; the achievable value is rms_achievable_rad = 0.00025 rad (backoff replay)")
    above = solve_mod.notes_for(_stub(verified=False, u_max=0.39, verification="why", rms_achievable_rad=None,
                                      achievable_reason="no replay was run"), PAPER_FRICTION)
    assert above[1:] == ["no achievable value: no replay was run",
                         "the optimiser's 0.001 rad is NOT verified (why) and is not called achievable"]


def test_notes_for_a_stabilised_replay_off_by_more_than_ten_percent():
    rs = {"within_10pct": False, "agrees_within_tolerance": True, "rms_rad": 1.5e-9, "floor_rad": 2e-9}
    notes = solve_mod.notes_for(_stub(rms_bound_rad=1e-9, replay_stabilised=rs), PAPER_FRICTION)
    assert notes[1] == ("the bound (1e-09 rad) and its stabilised replay (1.5e-09 rad) differ by less than the replay's "
                        "resolution (CVODES rtol x max|x_r| = 2e-09 rad): they agree to that tolerance and their ratio "
                        "is not meaningful")
    off = {"within_10pct": False}
    riding = solve_mod.notes_for(_stub(replay_stabilised=off), PAPER_FRICTION)
    assert riding[1] == ("stabilised replay of the optimal torque differs from the optimiser's RMS by more than 10% "
                         "(the optimum rides a limit: the correction has no authority left)")
    free = solve_mod.notes_for(_stub(replay_stabilised=off, binding=[]), PAPER_FRICTION)
    assert free[1:] == ["no actuator limit binds: the bound is (near) zero up to discretisation, a valid answer",
                        "stabilised replay of the optimal torque differs from the optimiser's RMS by more than 10%"]
    assert len(solve_mod.notes_for(_stub(mesh={"within_5pct": True}), PAPER_FRICTION)) == 1
    mesh = {"within_5pct": False, "N2": 40, "rel_change": 0.25, "abs_change_rad": 3e-5}
    assert solve_mod.notes_for(_stub(mesh=mesh), PAPER_FRICTION)[1] == ("mesh check: N = 40 changes the bound by 0.25 "
                                                                        "relative, 3e-05 rad absolute")


def test_warm_resolve_solves_the_same_mesh_from_the_result(monkeypatch):
    calls = _scripted(monkeypatch, solve_mod, ["Solve_Succeeded"])
    res = SimpleNamespace(transcription="tr", w="w", lam_x="lx", lam_g="lg")
    opts = BoundOptions(N=4, u_max=0.35, eps_v=3e-4)
    out = solve_mod.warm_resolve(res, opts)
    assert calls == [{"w0": "w", "opts": opts, "eps": 3e-4, "label": "bound (warm start, u_max = 0.35)",
                      "lam_x0": "lx", "lam_g0": "lg"}]
    assert out["status"] == "Solve_Succeeded"


# --- solve.bound end to end on a double integrator with a closed-form optimum ------------------
# x_r = A t²/2 from rest on a frictionless axis whose limit allows b = u_max/m < A: u = u_max is
# optimal and RMS = (A − b) T²/√20 (test_ocp.py::test_double_integrator_closed_form). Radau is
# exact for it on any mesh, so every stage's optimum is known: the N/2 and N solves, the 2N mesh
# check, the back-off optimum at 0.9 u_max. About 0.2 s per bound.

A, B, T_DI = 4.0, 1.0, 1.0
DI_PLANT = Plant(m=M, friction=FRICTIONLESS)
DI_REF = Expression(f"0.5*{A}*t**2")


def _di_rms(b):
    return (A - b) * T_DI**2 / math.sqrt(20)


def _di_bound(**kw):
    opts = kw.pop("opts", BoundOptions(N=20, u_max=M * B))
    return bound(DI_PLANT, DI_REF, t_end=T_DI, opts=opts, **({"starts": ("inverse_dynamics",)} | kw))


def test_bound_carries_the_best_start_up_the_sequence_and_through_every_check():
    res = _di_bound(starts=("inverse_dynamics", "homotopy"), mesh_check=True)
    # Ipopt at tol 1e-8 and the 1e-8 N·m of residual friction: 6e-8 relative measured.
    assert res.rms_bound_rad == pytest.approx(_di_rms(B), rel=1e-6)
    assert [s["stage"] for s in res.stages] == ["start inverse_dynamics", "start homotopy", "sequence", "replay_open",
                                                "replay_stabilised", "backoff", "mesh_check"]
    assert [s["N"] for s in res.stages] == [10, 10, 20, 20, 20, 20, 40]
    assert [s["name"] for s in res.starts] == ["inverse_dynamics", "homotopy"]
    assert res.best_start == min(res.starts, key=lambda s: s["rms_rad"])["name"]
    best = next(s for s in res.starts if s["name"] == res.best_start)
    seq = res.sequence
    assert [lv["N"] for lv in seq] == [10, 20] and seq[0]["iterations"] == best["iterations"]
    assert seq[0]["rms_rad"] == best["rms_rad"] and seq[1]["rms_rad"] == res.rms_bound_rad
    assert res.iterations == seq[0]["iterations"] + seq[1]["iterations"]
    assert res.solve_wall_s == pytest.approx(seq[0]["solve_wall_s"] + seq[1]["solve_wall_s"], rel=1e-12)
    assert res.stages[2]["iterations"] == seq[1]["iterations"] and res.stages[2]["rms_rad"] == seq[1]["rms_rad"]
    assert res.total_iterations == sum(s["iterations"] for s in res.stages)
    # The result's own fields.
    assert (res.status, res.success, res.N, res.degree, res.eps_v, res.hold) == ("Solve_Succeeded", True, 20, 3, 1e-4, None)
    assert (res.u_max, res.rate_max, res.t_end) == (M * B, math.inf, 1.0) and isinstance(res.t_end, float)
    tr = res.transcription
    assert tr.mesh.N == 20 and np.array_equal(res.t, tr.mesh.grid()) and res.w.size == tr.nw
    assert res.lam_x.size == tr.nw and res.lam_g.size == tr.nlp["g"].numel()
    X, U = tr.unpack(res.w)
    assert np.array_equal(np.vstack([res.x, res.v, res.z]), tr.ends(X))
    assert np.allclose(res.u, M * B, rtol=1e-6) and res.u_ends.shape == (2, 20)
    assert np.allclose(res.xr, 0.5 * A * res.t**2, rtol=1e-14)
    assert res.binding == ["u_max"]
    idyn = res.inverse_dynamics
    assert idyn["peak_torque_Nm"] == pytest.approx(M * A, rel=1e-6) and idyn["exact_tracking_feasible"] is False
    # Replays: the floor is CVODES' rtol times the largest position (1e-7 × 2 rad).
    for key, gains in (("replay_open", (0.0, 0.0)), ("replay_stabilised", (400.0, 2.0))):
        rp = res.replay_open if key == "replay_open" else res.replay_stabilised
        assert rp["floor_rad"] == pytest.approx(2e-7, rel=1e-12) and (rp["kp"], rp["kd"]) == pytest.approx(gains)
        # Measured 1.5e-5 (the replay's quadrature is not error-controlled).
        assert rp["ratio"] == pytest.approx(1.0, abs=1e-4) and rp["within_limits"] and rp["within_10pct"]
        assert rp["peak_torque_Nm"] == pytest.approx(M * B, rel=1e-6)
    assert res.replay_open["peak_rate_Nm_per_s"] == 0.0
    bo = res.replay_backoff
    assert (bo["margin"], bo["limits_backed_off"], bo["rate_max_Nm_per_s"], bo["status"]) == \
        (0.1, ["u_max"], None, "Solve_Succeeded")
    assert bo["u_max_Nm"] == pytest.approx(0.9 * M * B, rel=1e-15)
    assert bo["rms_optimiser_rad"] == pytest.approx(_di_rms(0.9 * B), rel=1e-6)
    assert bo["ratio"] == pytest.approx(1.0, abs=1e-4) and bo["within_limits"] and bo["within_10pct"]
    assert bo["peak_torque_Nm"] == pytest.approx(0.9 * M * B, rel=1e-3)
    mesh = res.mesh
    assert (mesh["N2"], mesh["status"], mesh["within_5pct"], mesh["agrees_within_tolerance"]) == \
        (40, "Solve_Succeeded", True, True)
    assert mesh["rms_2N_rad"] == pytest.approx(_di_rms(B), rel=1e-6) and mesh["rel_change"] < 1e-9
    assert mesh["floor_rad"] == pytest.approx(2e-7) and mesh["abs_change_rad"] < 1e-9
    assert res.rms_achievable_rad == res.replay_stabilised["rms_rad"] and res.achievable_from == "stabilised"
    assert res.verified and res.verification == ("stabilised replay inside every limit and within 10 % (or the "
                                                 "replay's resolution); mesh check within 5 %")
    assert len(res.notes) == 2 and res.notes[1].startswith("back-off check (u_max x 0.9): the optimiser reaches 0.693 rad")
    assert res.workers == 1 and 0 < res.starts_wall_s <= res.total_wall_s


def test_bound_without_backoff_or_mesh_check_runs_neither():
    res = _di_bound(backoff=False)
    assert [s["stage"] for s in res.stages] == ["start inverse_dynamics", "sequence", "replay_open", "replay_stabilised"]
    assert res.replay_backoff == {} and res.mesh is None and res.achievable_from == "stabilised"
    assert res.verification.endswith("; mesh check not run (--mesh-check)")


def test_bound_with_a_held_torque_solves_one_mesh():
    """Held over 0.1 s (20 intervals, 2 per period): no mesh sequence, the same optimum; the
    exact inverse dynamics never counts as feasible for a staircase torque."""
    res = _di_bound(opts=BoundOptions(N=20, hold=0.1, u_max=M * B), mesh_check=True)
    assert res.rms_bound_rad == pytest.approx(_di_rms(B), rel=1e-6)
    assert [s["stage"] for s in res.stages][:2] == ["start inverse_dynamics", "replay_open"]
    assert res.hold == 0.1 and res.N == 20 and res.transcription.mesh.per == 2 and res.transcription.mesh.M == 10
    assert res.peak_rate == pytest.approx(0.0, abs=1e-9) and res.mesh["N2"] == 40 and res.mesh["within_5pct"]
    assert res.inverse_dynamics["exact_tracking_feasible"] is False


def test_bound_where_no_start_converges_names_each_starts_status():
    with pytest.raises(SolveError) as got:
        _di_bound(opts=BoundOptions(N=20, u_max=M * B, max_iter=1), starts=("inverse_dynamics", "loop"))
    assert _msg(got) == ("bound: no start converged (inverse_dynamics: Maximum_Iterations_Exceeded after 1 iterations; "
                         "loop: skipped: no loop case after 0 iterations); raise max_iter, start from a better guess "
                         "(warm start from a neighbouring u_max or a coarser mesh) or use fewer intervals N")
    assert got.value.status == "Maximum_Iterations_Exceeded" and got.value.iterations == 1
    with pytest.raises(SolveError) as got:
        _di_bound(starts=("loop",))
    assert _msg(got) == "bound: no start converged (loop: skipped: no loop case after 0 iterations); check the limits and N"
    assert got.value.status == "no start run" and got.value.iterations == 0


def _failing_first(monkeypatch, n_fail):
    """solve.solve_limits failing its first ``n_fail`` calls (Restoration_Failed, 5 iterations),
    then the real one; returns the labels and keyword arguments of every call."""
    real, calls = solve_mod.solve_limits, []

    def fake(tr, w0, opts, eps, label, **kw):
        calls.append((label, sorted(kw)))
        sol = real(tr, w0, opts, eps, label, **kw)
        if len(calls) <= n_fail:
            sol = {**sol, "status": "Restoration_Failed", "success": False, "iterations": 5}
        return sol
    monkeypatch.setattr(solve_mod, "solve_limits", fake)
    return calls


def test_a_failed_warm_sequence_solve_is_retried_cold_and_both_counted(monkeypatch):
    calls = _failing_first(monkeypatch, 1)
    res = _di_bound(backoff=False)
    assert calls == [("bound (mesh sequence, N = 20)", ["lam_g0", "lam_x0"]),
                     ("bound (mesh sequence, N = 20, cold)", [])]
    cold_its = res.sequence[1]["iterations"] - 5
    assert cold_its >= 1 and res.stages[1]["iterations"] == res.sequence[1]["iterations"]
    assert res.rms_bound_rad == pytest.approx(_di_rms(B), rel=1e-6)


def test_a_sequence_that_fails_cold_too_raises_naming_the_level(monkeypatch):
    _failing_first(monkeypatch, 2)
    with pytest.raises(SolveError) as got:
        _di_bound(backoff=False)
    assert _msg(got) == ("bound: the mesh sequence failed at N = 20: Ipopt returned 'Restoration_Failed' after 10 "
                         "iterations (N = 10 had converged); the problem is badly conditioned near this point: raise "
                         "eps_v (smoother |v|), raise u_max above the Coulomb level Fc so the axis can slide, or change N")
    assert got.value.status == "Restoration_Failed" and got.value.iterations == 10


def test_a_failed_mesh_check_is_recorded_and_unverifies_the_bound(monkeypatch):
    monkeypatch.setattr(solve_mod, "check_mesh", lambda *a: {"N2": 40, "status": "Restoration_Failed", "iterations": 3,
                                                               "wall_s": 0.25})
    res = _di_bound(backoff=False, mesh_check=True)
    assert res.mesh == {"N2": 40, "status": "Restoration_Failed", "iterations": 3, "wall_s": 0.25}
    assert res.stages[-1] == {"stage": "mesh_check", "N": 40, "status": "Restoration_Failed", "iterations": 3,
                              "wall_s": 0.25, "rms_rad": None}
    assert not res.verified and res.verification == "the mesh check N = 40 ended 'Restoration_Failed'"


def test_check_mesh_of_a_held_torque_solves_cold_and_reports_the_change():
    """A held torque has no multipliers to carry (refine_multipliers is None): the 2N solve starts
    cold from the refined point, to the same closed-form optimum."""
    opts = BoundOptions(N=10, hold=0.1, u_max=M * B)
    tr = transcribe(DI_PLANT, DI_REF, opts, T_DI)
    X, u = guess.inverse_dynamics_torque(tr, DI_PLANT, DI_REF)
    best = starts.solve_limits(tr, guess.clipped(tr, X, u, opts.u_max), opts, opts.eps_v, "N")
    out = verify.check_mesh(tr, best, DI_PLANT, DI_REF, opts, T_DI)
    assert out["N2"] == 20 and out["status"] == "Solve_Succeeded" and out["within_5pct"]
    assert out["rms_2N_rad"] == pytest.approx(_di_rms(B), rel=1e-6)
    assert out["rel_change"] == pytest.approx(abs(out["rms_2N_rad"] - starts.rms_of(best)) / out["rms_2N_rad"], rel=1e-9)
    assert out["wall_s"] >= out["solve_wall_s"] > 0


# --- replay.py: the exact plant through the actuator ------------------------------------------

def _flat_mesh(N=10, T=0.2):
    return Mesh(t_end=T, N=N, d=3, per=1, linear=True)


def test_lagrange_basis_is_one_at_its_node_and_zero_at_the_others():
    from frictionlab.ocp.replay import _lagrange

    tau = radau_coefficients(3)[0]
    s = ca.SX.sym("s")
    L = ca.Function("L", [s], [_lagrange(tau, s)])
    for k, tk in enumerate(tau):
        assert np.allclose(np.asarray(L(tk)).ravel(), np.eye(4)[k], atol=1e-13)
    assert float(ca.sum1(L(0.37))) == pytest.approx(1.0, rel=1e-14)


def test_open_replay_of_a_constant_torque_is_the_double_integral():
    """Frictionless axis from rest, u = U0 against x_r = 0: x = U0 t²/(2m), so the RMS over T is
    U0 T²/(2m √5); the applied torque is U0 throughout (no rate: constant)."""
    from frictionlab.ocp.replay import replay

    mesh, U0, T = _flat_mesh(), 0.01, 0.2
    u = np.full(10, U0)
    rp = replay(DI_PLANT, Expression("0*t"), mesh, np.zeros((3, 10, 4)), (u, u), u_max=1.0, tol=TIGHT)
    assert rp["rms_rad"] == pytest.approx(U0 * T**2 / (2 * M * math.sqrt(5)), rel=1e-6)
    # States on the grid: measured 1.2e-8 (x) and 2.6e-8 (v) relative at these tolerances.
    assert np.allclose(rp["x"], U0 * mesh.grid() ** 2 / (2 * M), rtol=1e-7, atol=1e-14)
    assert np.allclose(rp["v"], U0 * mesh.grid() / M, rtol=1e-7, atol=1e-14)
    assert rp["peak_torque_Nm"] == pytest.approx(U0, rel=1e-12) and rp["peak_rate_Nm_per_s"] == 0.0
    assert rp["rms_correction_Nm"] < 1e-9 and rp["within_limits"] and np.array_equal(rp["t"], mesh.grid())
    # Saturated at 0.004 N·m: the same closed form at the limit, reported at the limit.
    sat = replay(DI_PLANT, Expression("0*t"), mesh, np.zeros((3, 10, 4)), (u, u), u_max=0.004, tol=TIGHT)
    assert sat["rms_rad"] == pytest.approx(0.004 * T**2 / (2 * M * math.sqrt(5)), rel=1e-6)
    assert sat["peak_torque_Nm"] == pytest.approx(0.004, rel=1e-12)
    assert sat["rms_correction_Nm"] == pytest.approx(0.006, rel=1e-6)      # u − u* = −0.006 throughout


def test_replay_tracks_against_the_reference_and_reports_a_ramps_rate():
    """u* = r t ramps linearly (the interval ends given): x = r t³/(6m); against x_r = x exactly the
    RMS vanishes (to the tolerance), and the applied torque's rate is r."""
    from frictionlab.ocp.replay import replay

    mesh, r = _flat_mesh(), 0.05
    g = mesh.grid()
    rp = replay(DI_PLANT, Expression(f"{r}*t**3/(6*{M})"), mesh, np.zeros((3, 10, 4)), (r * g[:-1], r * g[1:]),
                u_max=1.0, tol=TIGHT)
    assert rp["rms_rad"] < 1e-7 * (r * 0.2**3 / (6 * M))          # measured 2e-9 of x(T)
    assert rp["peak_rate_Nm_per_s"] == pytest.approx(r, rel=1e-9) and rp["peak_torque_Nm"] == pytest.approx(r * 0.2)
    # Under rate_max = 0.9 r the applied torque ramps at (about) 0.9 r from 0: the position falls
    # behind by 0.1 r t³/(6m), RMS 0.1 r T³/(6m √7); the limiter's tanh needs a short transient to
    # reach its full rate, which adds 2.2 % (measured).
    lim = replay(DI_PLANT, Expression(f"{r}*t**3/(6*{M})"), mesh, np.zeros((3, 10, 4)), (r * g[:-1], r * g[1:]),
                 u_max=1.0, rate_max=0.9 * r, tol=TIGHT)
    assert lim["rms_rad"] == pytest.approx(0.1 * r * 0.2**3 / (6 * M * math.sqrt(7)), rel=0.05)
    assert lim["peak_rate_Nm_per_s"] <= 0.9 * r * (1 + 1e-9) and lim["within_limits"]
    assert lim["peak_rate_Nm_per_s"] == pytest.approx(0.9 * r, rel=1e-3)


def test_stabilised_replay_rate_includes_the_corrections_own_derivative():
    """u = U0 − kp x − kd v around x* = 0 on a frictionless axis: du/dt = −kp v − kd a, largest at
    t = 0 where v = 0 and a = U0/m (checked against the closed loop integrated by scipy at the
    same 8 samples per interval)."""
    from scipy.integrate import solve_ivp

    from frictionlab.ocp.replay import SAMPLES, replay

    mesh, U0, kp, kd = _flat_mesh(), 0.01, 0.5, 0.05
    u = np.full(10, U0)
    rp = replay(DI_PLANT, Expression("0*t"), mesh, np.zeros((3, 10, 4)), (u, u), u_max=1.0, kp=kp, kd=kd, tol=TIGHT)
    ts = np.r_[0.0, (mesh.grid()[:-1, None] + 0.02 * np.arange(1, SAMPLES + 1)[None, :] / SAMPLES).ravel()]
    sol = solve_ivp(lambda t, y: [y[1], (U0 - kp * y[0] - kd * y[1]) / M], (0, 0.2), [0, 0], t_eval=ts, rtol=1e-12,
                    atol=1e-15)
    x, v = sol.y
    a = (U0 - kp * x - kd * v) / M
    assert rp["peak_rate_Nm_per_s"] == pytest.approx(np.max(np.abs(-kp * v - kd * a)), rel=1e-6)
    assert rp["peak_torque_Nm"] == pytest.approx(np.max(np.abs(U0 - kp * x - kd * v)), rel=1e-6)
    assert np.allclose(rp["x"], np.interp(mesh.grid(), ts, x), rtol=1e-7, atol=1e-12)


def test_replay_under_a_step_limit_and_its_failure_message():
    """A finite max_step is passed to CVODES in units of the longest interval (the answer is the
    same); with one step allowed per output CVODES fails and the message says what to change."""
    from frictionlab.errors import IntegrationError
    from frictionlab.ocp.replay import replay

    mesh, u = _flat_mesh(), np.full(10, 0.01)
    base = replay(DI_PLANT, Expression("0*t"), mesh, np.zeros((3, 10, 4)), (u, u), u_max=1.0, tol=TIGHT)
    stepped = replay(DI_PLANT, Expression("0*t"), mesh, np.zeros((3, 10, 4)), (u, u), u_max=1.0,
                     tol=Tolerances(rtol=1e-10, atol=1e-12, max_step=1e-3))
    assert stepped["rms_rad"] == pytest.approx(base["rms_rad"], rel=1e-7)
    with pytest.raises(IntegrationError) as got:
        replay(Plant(), Expression("0*t"), mesh, np.zeros((3, 10, 4)), (u, u), u_max=1.0,
               tol=Tolerances(max_num_steps=1))
    assert _msg(got).startswith("bound replay: CVODES failed (") and 'CV_TOO_MUCH_WORK' in _msg(got)
    assert _msg(got).endswith("); try looser tolerances or a larger max_num_steps") and got.value.case == "bound replay"


def test_rate_limited_replay_starts_the_applied_torque_at_the_first_command():
    """Under a rate limit the applied torque is a state that starts at u*(0): a constant command
    is applied at once (no ramp from 0), so the double integral holds as without the limit."""
    from frictionlab.ocp.replay import replay

    mesh, U0, T = _flat_mesh(), 0.01, 0.2
    u = np.full(10, U0)
    rp = replay(DI_PLANT, Expression("0*t"), mesh, np.zeros((3, 10, 4)), (u, u), u_max=1.0, rate_max=0.1, tol=TIGHT)
    assert rp["rms_rad"] == pytest.approx(U0 * T**2 / (2 * M * math.sqrt(5)), rel=1e-6)
    assert rp["peak_rate_Nm_per_s"] < 1e-9 and rp["peak_torque_Nm"] == pytest.approx(U0, rel=1e-9)


# --- ladder.py: the rungs, the bound's row, the frontier's warm/cold logic, the figures --------

def test_model_based_case_is_a_pd_with_rejection_fed_by_the_known_lugre_observer():
    from frictionlab.observers.lugre_known import LuGreKnown

    fr = LuGre(sigma2=0.005)
    case = ladder.model_based_case("mb", fr, k=10.0, kp=3.0, kd=0.02, m=0.004, feedforward=False)
    c = case.controller
    assert case.name == "mb" and (c.kp, c.kd, c.a, c.m, c.feedforward, c.rejection) == (3.0, 0.02, 1.0, 0.004, False, True)
    assert case.observer == LuGreKnown.known(fr, k=10.0)
    d = ladder.model_based_case("mb", fr).controller
    assert (d.kp, d.kd, d.m, d.feedforward) == (2.0, 0.015, 0.0025, True) and ladder.model_based_case("x", fr).observer.k == 1.0
    assert ladder.OBSERVER_K == (0.0, 1.0, 10.0, 100.0)


def test_ladder_horizon_and_rate_default_to_the_scenarios(paper):
    assert ladder._horizon(paper, None) is paper.horizon
    assert ladder._horizon(paper, 0.5) == Horizon(0.5, min(paper.horizon.dt_out, 0.05))
    assert ladder._horizon(paper, 0.005) == Horizon(0.005, 0.0005)        # dt_out capped at a tenth of t_end
    sc = SimpleNamespace(actuator=Actuator(rate_max=7.0))
    assert ladder._rate(sc, None) == 7.0 and ladder._rate(sc, 2.0) == 2.0


def _fake_scenario(paper, names=("pd_true", "npd_nl_rej")):
    """The paper's cases ``names``, its pd_true retuned to kp = 3.5, kd = 0.02 (not the defaults)."""
    cases = [c for c in paper.cases if c.name in names]
    cases = [dataclasses.replace(c, controller=dataclasses.replace(c.controller, kp=3.5, kd=0.02))
             if c.name == "pd_true" else c for c in cases]
    return SimpleNamespace(plant=paper.plant, reference=paper.reference, cases=cases, tolerances=paper.tolerances,
                           horizon=Horizon(20.0, 1e-3), actuator=Actuator(rate_max=7.0),
                           case=lambda n: next(c for c in cases if c.name == n))


def _fake_simulate(monkeypatch, rms_of_case):
    """ladder.simulate replaced: rms from ``rms_of_case(case)``; returns the list of calls."""
    calls = []

    def simulate(plant, ref, case, **kw):
        calls.append((case, kw))
        rms = rms_of_case(case)
        return SimpleNamespace(case=case.name, metrics={"rms_rad": rms, "max_abs_torque_Nm": 10 * rms})
    monkeypatch.setattr(ladder, "simulate", simulate)
    return calls


def test_closed_loop_rows_run_each_present_rung_and_the_best_model_based_gain(paper, monkeypatch):
    rms = {"pd_true": 3e-3, "npd_nl_rej": 1e-3}
    calls = _fake_simulate(monkeypatch, lambda c: rms.get(c.name) or {0.0: 5e-4, 1.0: 2e-4, 10.0: 2e-4, 100.0: 9e-4}[c.observer.k])
    sc = _fake_scenario(paper)
    rows = ladder.closed_loop_rows(sc, u_max=0.3, t_end=0.5, observer_k=(0.0, 1.0, 10.0))
    assert [r["case"] for r in rows] == ["pd_true", "npd_nl_rej", "model_based"]
    assert [r["rung"] for r in rows] == ["PD, true states", "NPD + nonlinear ESO + rejection", ladder.MODEL_BASED]
    assert [r["rms_rad"] for r in rows] == [3e-3, 1e-3, 2e-4] and rows[0]["max_abs_torque_Nm"] == 3e-2
    assert rows[-1]["notes"] == "PD kp=3.5, kd=0.02 + observer k=1 1/s (best of [0.0, 1.0, 10.0])"
    assert rows[0]["notes"] == "" and rows[0]["result"].case == "pd_true"
    for case, kw in calls:
        assert kw["horizon"] == Horizon(0.5, 1e-3) and kw["tol"] is paper.tolerances
        assert (kw["actuator"].u_max, kw["actuator"].rate_max) == (0.3, 7.0)
    mb = [c for c, _ in calls if c.name == "model_based"]
    assert [c.observer.k for c in mb] == [0.0, 1.0, 10.0] and mb[0].controller.m == paper.plant.m
    assert (mb[0].controller.kp, mb[0].controller.kd) == (3.5, 0.02)
    calls.clear()
    ladder.closed_loop_rows(sc, u_max=0.3, rate_max=2.0)
    assert calls[0][1]["horizon"] is sc.horizon and calls[0][1]["actuator"].rate_max == 2.0
    assert [c.observer.k for c, _ in calls if c.name == "model_based"] == [0.0, 1.0, 10.0, 100.0]


def test_closed_loop_rows_without_a_pd_case_use_the_default_gains(paper, monkeypatch):
    _fake_simulate(monkeypatch, lambda c: 1e-3)
    rows = ladder.closed_loop_rows(_fake_scenario(paper, ("npd_nl_rej",)), u_max=0.3, observer_k=(100.0,))
    assert [r["case"] for r in rows] == ["npd_nl_rej", "model_based"]
    assert rows[-1]["notes"] == "PD kp=2, kd=0.015 + observer k=100 1/s (best of [100.0])"


def _summary(**kw):
    return {"status": "Solve_Succeeded", "iterations": 12, "solve_wall_s": 1.25, "total_iterations": 40,
            "total_wall_s": 3.5, "N": 100, "best_start": "homotopy", "starts_spread_rad": 1.5e-5, "replay_ratio": 1.0004,
            "verified": False, "rms_achievable_rad": None, "achievable_from": None, "mesh_check": None,
            "inverse_dynamics": None, "max_abs_torque_Nm": 0.4} | kw


def test_bound_row_says_unverified_no_achievable_value_and_exact_tracking():
    row = ladder._bound_row(SimpleNamespace(summary=lambda: _summary(), rms_bound_rad=2e-4))
    assert row == {"rung": ladder.BOUND, "case": "bound", "rms_rad": 2e-4, "max_abs_torque_Nm": 0.4,
                   "notes": "Solve_Succeeded, 12 it, 1.2 s (40 it, 3.5 s in all), N=100, best start homotopy, spread "
                            "1.5e-05 rad, stabilised replay ratio 1, not verified, achievable none",
                   "summary": _summary()}
    idyn = {"exact_tracking_feasible": True, "peak_torque_Nm": 0.1234}
    row = ladder._bound_row(SimpleNamespace(summary=lambda: _summary(inverse_dynamics=idyn), rms_bound_rad=2e-4))
    assert row["notes"].endswith("achievable none; the exact inverse-dynamics torque (peak 0.123 N·m) is within the "
                                 "limit, so exact tracking is feasible: the continuous-time bound is 0")
    off = {"exact_tracking_feasible": False, "peak_torque_Nm": 0.5}
    assert "inverse" not in ladder._bound_row(SimpleNamespace(summary=lambda: _summary(inverse_dynamics=off),
                                                              rms_bound_rad=1.0))["notes"]


def test_run_ladder_hands_its_settings_and_the_best_rung_to_the_bound(paper, monkeypatch):
    seen = {}
    best_res = SimpleNamespace(metrics={"rms_rad": 1e-4})
    rows = [{"rung": "a", "rms_rad": 3e-4, "result": SimpleNamespace(metrics={"rms_rad": 3e-4})},
            {"rung": "b", "rms_rad": 1e-4, "result": best_res}]
    monkeypatch.setattr(ladder, "closed_loop_rows", lambda sc, **kw: seen.setdefault("rows", kw) and [dict(r) for r in rows])

    def fake_bound(plant, ref, **kw):
        seen["bound"] = kw
        return SimpleNamespace(summary=lambda: _summary(), rms_bound_rad=5e-5)
    monkeypatch.setattr(ladder, "bound", fake_bound)
    out = ladder.run_ladder(paper, u_max=0.3, rate_max=2.0, N=40, t_end=0.5, starts=("homotopy",), mesh_check=True,
                            degree=4, observer_k=(1.0,), progress=True)
    assert seen["rows"] == {"u_max": 0.3, "rate_max": 2.0, "t_end": 0.5, "observer_k": (1.0,)}
    kw = seen["bound"]
    assert kw["opts"] == BoundOptions(N=40, u_max=0.3, rate_max=2.0, degree=4, progress=True)
    assert kw["t_end"] == 0.5 and kw["starts"] == ("homotopy", "loop") and kw["loop_result"] is best_res
    assert kw["mesh_check"] is True and kw["tol"] is paper.tolerances
    assert [r["rung"] for r in out] == ["a", "b", ladder.BOUND] and all("result" not in r for r in out)
    ladder.run_ladder(paper, u_max=0.3, starts=("loop", "inverse_dynamics"))
    kw = seen["bound"]
    assert kw["starts"] == ("loop", "inverse_dynamics") and kw["t_end"] == paper.horizon.t_end
    assert kw["opts"] == BoundOptions(N=1000, u_max=0.3, rate_max=paper.actuator.rate_max, degree=3, progress=False)
    seen.clear()
    ladder.run_ladder(paper, u_max=0.3)
    assert seen["bound"]["starts"] == ("inverse_dynamics", "homotopy", "loop")
    assert seen["rows"]["observer_k"] == ladder.OBSERVER_K and seen["rows"]["t_end"] is None


def _frontier(paper, monkeypatch, warm, cold, loop_rms=1e-3):
    """run_frontier with its loops, bound and warm re-solve scripted: ``warm(u_max)`` and
    ``cold(u_max)`` give the warm solution (None: as the bound's own) and the cold result or an
    exception. Returns (rows, calls)."""
    calls = []
    monkeypatch.setattr(ladder, "closed_loop_rows", lambda sc, *, u_max, **kw: [
        {"rung": "loop", "rms_rad": loop_rms, "notes": "", "result": SimpleNamespace(metrics={"rms_rad": loop_rms})}])

    def fake_bound(plant, ref, *, opts, **kw):
        calls.append(("cold", opts, kw))
        out = cold(opts.u_max)
        if isinstance(out, Exception):
            raise out
        return out

    def fake_warm(prev, opts):
        calls.append(("warm", opts, prev))
        return warm(opts.u_max)
    monkeypatch.setattr(ladder, "bound", fake_bound)
    monkeypatch.setattr(ladder, "warm_resolve", fake_warm)
    rows = ladder.run_frontier(paper, [0.3, 0.5, 0.4, 0.5], N=20, t_end=0.2, observer_k=(1.0,))
    return [r for r in rows if r["rung"] == ladder.BOUND], calls


@dataclasses.dataclass
class _ColdRes:
    """What run_frontier reads of a bound result (a dataclass: it replaces w and the multipliers)."""

    rms_bound_rad: float
    w: object = None
    lam_x: object = None
    lam_g: object = None
    status: str = "Solve_Succeeded"
    best_start: str = "loop"
    iterations: int = 7
    solve_wall_s: float = 0.25
    replay_stabilised: dict = dataclasses.field(default_factory=lambda: {"ratio": 1.0})


def _cold(rms, w=None):
    return _ColdRes(rms, w=w)


def _sol(f, ok=True, status="Solve_Succeeded"):
    return {"success": ok, "status": status, "f": f, "iterations": 3, "wall_s": 0.5, "w": np.ones(2),
            "lam_x": np.ones(2), "lam_g": np.ones(1)}


def test_frontier_solves_cold_at_the_largest_limit_then_warm_down(paper, monkeypatch):
    rows, calls = _frontier(paper, monkeypatch, warm=lambda u: _sol(0.25), cold=lambda u: _cold(2e-4))
    assert [r["u_max_Nm"] for r in rows] == [0.5, 0.4, 0.3]               # sorted down, duplicates once
    assert [(c[0], c[1].u_max) for c in calls] == [("cold", 0.5), ("warm", 0.4), ("warm", 0.3)]
    opts = calls[0][1]
    assert (opts.N, opts.sequence, opts.degree, opts.rate_max) == (20, 0, 3, paper.actuator.rate_max)
    kw = calls[0][2]
    assert kw["t_end"] == 0.2 and kw["starts"] == ("loop", "inverse_dynamics") and kw["mesh_check"] is False
    assert kw["loop_result"].metrics["rms_rad"] == 1e-3 and kw["tol"] is paper.tolerances
    assert rows[0]["rms_rad"] == 2e-4 and rows[0]["notes"] == ("Solve_Succeeded, cold (best start loop), 7 it, 0.2 s, "
                                                               "stabilised replay ratio 1")
    assert rows[1]["rms_rad"] == pytest.approx(5e-4) and rows[1]["notes"] == "Solve_Succeeded, warm start, 3 it, 0.5 s"
    # 0.4 starts warm from the cold 0.5 result itself, 0.3 from it with the 0.4 solution (w = 1) in place.
    assert calls[1][2].w is None and calls[1][2].rms_bound_rad == 2e-4
    assert np.array_equal(calls[2][2].w, np.ones(2)) and np.array_equal(calls[2][2].lam_g, np.ones(1))


def test_frontier_solves_cold_where_the_warm_start_loses_to_a_closed_loop(paper, monkeypatch):
    """Warm ends at 2e-3 rad, above the best loop's 1e-3: the cold solve is taken; where the warm
    one is better than the cold one after all it is kept and said so."""
    cold = {0.5: _cold(2e-4), 0.4: _cold(5e-4), 0.3: _cold(3e-3)}
    warm = {0.4: _sol(4.0), 0.3: _sol(1.0)}
    rows, calls = _frontier(paper, monkeypatch, warm=warm.get, cold=cold.get)
    assert [c[0] for c in calls] == ["cold", "warm", "cold", "warm"]
    assert rows[1]["rms_rad"] == 5e-4 and rows[1]["notes"].endswith("; warm start gave Solve_Succeeded at 0.002 rad")
    assert rows[2]["rms_rad"] == pytest.approx(1e-3) and rows[2]["notes"] == "Solve_Succeeded, warm start, 3 it, 0.5 s"
    # Equal to the best loop (1e-3 rad): still accepted (a closed loop's trajectory is feasible).


def test_frontier_keeps_a_failed_warm_start_out_and_reports_a_failed_cold_one(paper, monkeypatch):
    cold = {0.5: _cold(2e-4), 0.4: SolveError("bound: no start converged (x)", status="s", iterations=1),
            0.3: _cold(3e-3)}
    warm = {0.4: _sol(1.0, ok=False, status="Restoration_Failed"), 0.3: _sol(1.0)}
    rows, calls = _frontier(paper, monkeypatch, warm=warm.get, cold=cold.get, loop_rms=2e-3)
    assert math.isnan(rows[1]["rms_rad"]) and rows[1]["notes"] == "bound: no start converged (x)"
    # After the failed limit the last good result (0.5) is the warm start of 0.3.
    assert calls[-1][0] == "warm" and calls[-1][2].rms_bound_rad == 2e-4
    assert rows[2]["rms_rad"] == pytest.approx(1e-3)
    calls.clear()
    warm = {0.4: _sol(1.0, ok=False, status="Restoration_Failed"), 0.3: _sol(1.0)}
    rows, _ = _frontier(paper, monkeypatch, warm=warm.get, cold={0.5: _cold(2e-4), 0.4: _cold(5e-4), 0.3: _cold(1e-4)}.get)
    assert rows[1]["notes"].endswith("; warm start gave Restoration_Failed")


def test_frontier_keeps_the_better_warm_optimum_with_its_solution(paper, monkeypatch):
    cold = {0.5: _cold(2e-4, w="w5"), 0.4: _cold(8e-4, w="w4"), 0.3: _cold(3e-3, w="w3")}
    # At 0.4 the warm optimum (1.5e-3 rad) is above the loop (1e-3) and the cold one (8e-4) wins;
    # at 0.3 the warm one (1.2e-3) is above the loop but below the cold one (3e-3): kept.
    warm = {0.4: _sol(2.25), 0.3: _sol(1.44)}
    rows, calls = _frontier(paper, monkeypatch, warm=warm.get, cold=cold.get)
    assert rows[2]["rms_rad"] == pytest.approx(1.2e-3) and rows[2]["notes"].endswith(" at 0.0012 rad (kept)")
    assert rows[1]["rms_rad"] == 8e-4 and "(kept)" not in rows[1]["notes"]
    # The 0.3 warm start came from the 0.4 cold result; keeping the warm optimum stores its solution there.
    assert calls[-1][0] == "cold" and calls[-2][2].w == "w4"


def test_ladder_figure_sizes_bars_scale_and_labels():
    from frictionlab.plotting import plt

    rows = [{"rung": "a", "rms_rad": 1e-3}, {"rung": "b", "rms_rad": 0.0}, {"rung": "bound", "rms_rad": 2e-5}]
    fig, ax = ladder.plot_ladder(rows)
    try:
        assert tuple(fig.get_size_inches()) == pytest.approx((8.0, 0.5 * 3 + 1.5))
        assert [p.get_width() for p in ax.patches] == [1e-3, 1e-12, 2e-5]     # zero drawn at the 1e-12 floor
        assert [p.get_y() + p.get_height() / 2 for p in ax.patches] == pytest.approx([0, 1, 2])
        assert [t.get_text() for t in ax.get_yticklabels()] == ["a", "b", "bound"] and ax.yaxis_inverted()
        assert ax.get_xscale() == "log"
        assert [t.get_text() for t in ax.texts] == [" 0.001", " 1e-12", " 2e-05"]
        assert [t.get_position() for t in ax.texts] == [(1e-3, 0), (1e-12, 1), (2e-5, 2)]
        assert all(t.get_va() == "center" for t in ax.texts)
    finally:
        plt.close(fig)


def test_frontier_figure_draws_no_limit_a_quarter_beyond_the_largest_limit():
    from frictionlab.plotting import plt

    rows = [{"u_max_Nm": u, "rung": r, "rms_rad": v} for u, r, v in
            ((0.4, ladder.BOUND, 1e-4), (math.inf, ladder.BOUND, 0.0), (0.2, ladder.BOUND, 3e-4),
             (0.2, "loop", 2e-3), (0.4, "loop", 1e-3))]
    fig, ax = ladder.plot_frontier(rows)
    try:
        assert tuple(fig.get_size_inches()) == pytest.approx((8.0, 5.0))
        lines = [ln for ln in ax.lines if not ln.get_label().startswith("_")]
        assert [ln.get_label() for ln in lines] == [ladder.BOUND, "loop"]
        b, loop = lines
        assert list(b.get_xdata()) == [0.2, 0.4, 0.5] and list(b.get_ydata()) == [3e-4, 1e-4, 1e-12]
        assert b.get_color() == "k" and b.get_linestyle() == "-" and b.get_marker() == "o"
        assert list(loop.get_xdata()) == [0.2, 0.4] and loop.get_color() != "k"
        vline = [ln for ln in ax.lines if ln.get_label().startswith("_")]
        assert len(vline) == 1 and list(vline[0].get_xdata()) == [0.5, 0.5] and vline[0].get_linewidth() == 0.8
        ann = [t for t in ax.texts if t.get_text() == "no limit"]
        assert len(ann) == 1 and ann[0].xy == (0.5, 1) and ann[0].get_fontsize() == 8
        assert ax.get_xlabel() == "torque limit $u_{max}$ [N·m]" and ax.get_legend() is not None
        assert ax.get_legend().get_texts()[0].get_fontsize() == 8
    finally:
        plt.close(fig)
    finite = [{"u_max_Nm": u, "rung": ladder.BOUND, "rms_rad": 1e-4} for u in (0.2, 0.3)]
    fig, ax = ladder.plot_frontier(finite)
    try:
        assert len(ax.lines) == 1 and not [t for t in ax.texts if t.get_text() == "no limit"]
    finally:
        plt.close(fig)
    fig, ax = ladder.plot_frontier([{"u_max_Nm": math.inf, "rung": "x", "rms_rad": 1.0}])
    try:
        assert list(ax.lines[0].get_xdata()) == [1.0]                   # no finite limit: "no limit" at 1
    finally:
        plt.close(fig)


def test_check_mesh_solves_2N_warm_and_reports_the_relative_change(monkeypatch):
    calls = []
    fs = iter([1.0816, 1.1236, 0.0, 4.0])                # rms 1.04e-3, 1.06e-3, 0, then a failure

    def fake(tr, w0, opts, eps, label, **kw):
        calls.append((tr.mesh.N, opts.N, eps, label, sorted(kw)))
        f = next(fs)
        ok = f != 4.0
        return {"f": f, "success": ok, "status": "Solve_Succeeded" if ok else "Restoration_Failed", "iterations": 2,
                "wall_s": 0.125}
    monkeypatch.setattr(verify, "solve_limits", fake)
    opts = BoundOptions(N=4, refine=1, sequence=0, eps_v=2e-4)
    tr = transcribe(DI_PLANT, DI_REF, opts, T_DI)
    best = {"w": np.zeros(tr.nw), "lam_x": np.zeros(tr.nw), "lam_g": np.zeros(tr.nlp["g"].numel()), "f": 1.0}
    out = verify.check_mesh(tr, best, DI_PLANT, DI_REF, opts, T_DI)
    assert calls[0] == (8, 8, 2e-4, "bound (mesh check, 2N)", ["lam_g0", "lam_x0"])
    assert out["N2"] == 8 and out["iterations"] == 2 and out["solve_wall_s"] == 0.125
    assert out["rms_2N_rad"] == pytest.approx(1.04e-3) and out["abs_change_rad"] == pytest.approx(4e-5)
    assert out["rel_change"] == pytest.approx(4e-5 / 1.04e-3) and out["within_5pct"] is True
    assert verify.check_mesh(tr, best, DI_PLANT, DI_REF, opts, T_DI)["within_5pct"] is False      # 5.7 %
    zero = verify.check_mesh(tr, best, DI_PLANT, DI_REF, opts, T_DI)
    assert zero["rel_change"] == pytest.approx(1e-3 / 1e-300)       # a zero 2N optimum: the change is all of it
    failed = verify.check_mesh(tr, best, DI_PLANT, DI_REF, opts, T_DI)
    assert set(failed) == {"N2", "status", "iterations", "solve_wall_s", "wall_s"}
    assert failed["status"] == "Restoration_Failed"


def test_bound_ledger_times_each_stage_from_its_own_record():
    res = _di_bound(mesh_check=True, starts=("inverse_dynamics", "loop"))
    st = {s["stage"]: s for s in res.stages}
    ident = res.starts[0]
    assert st["start inverse_dynamics"]["wall_s"] == ident["task_wall_s"] > ident["wall_s"]
    assert st["start loop"] == {"stage": "start loop", "N": 10, "status": "skipped: no loop case", "iterations": 0,
                                "wall_s": 0.0, "rms_rad": None}
    assert res.sequence[0]["wall_s"] == res.sequence[0]["solve_wall_s"] == ident["wall_s"]
    assert st["sequence"]["wall_s"] == res.sequence[1]["wall_s"] >= res.sequence[1]["solve_wall_s"]
    for key in ("replay_open", "replay_stabilised"):
        rp = getattr(res, key)
        assert st[key] == {"stage": key, "N": 20, "status": "ok", "iterations": 0, "wall_s": rp["wall_s"],
                           "rms_rad": rp["rms_rad"]}
    bo = res.replay_backoff
    assert st["backoff"] == {"stage": "backoff", "N": 20, "status": "Solve_Succeeded", "iterations": bo["iterations"],
                             "wall_s": bo["wall_s"] + bo["replay_wall_s"], "rms_rad": bo["rms_replay_rad"]}
    assert st["mesh_check"] == {"stage": "mesh_check", "N": 40, "status": "Solve_Succeeded",
                                "iterations": res.mesh["iterations"], "wall_s": res.mesh["wall_s"],
                                "rms_rad": res.mesh["rms_2N_rad"]}
    assert res.mesh["agrees_within_tolerance"] is True


def test_bound_under_a_loose_limit_is_zero_and_verified_within_the_replays_resolution():
    """x_r = 2t² under u_max = 1 N·m (the inverse dynamics needs 0.01): exact tracking is feasible,
    u = m ẍ_r is constant so the optimum is 0 up to Ipopt (measured 6e-14 rad); no limit binds, so
    no back-off; the replays (1.4e-8 rad, CVODES) and the 2N check agree only within the replay's
    resolution rtol·max|x_r| = 2e-7 rad, which the notes say."""
    res = _di_bound(opts=BoundOptions(N=20, u_max=1.0), mesh_check=True)
    assert res.rms_bound_rad < 1e-10 and res.binding == [] and res.replay_backoff == {}
    assert "backoff" not in [s["stage"] for s in res.stages]
    assert res.inverse_dynamics["exact_tracking_feasible"] is True
    rs, mesh = res.replay_stabilised, res.mesh
    assert not rs["within_10pct"] and rs["agrees_within_tolerance"] and rs["floor_rad"] == pytest.approx(2e-7)
    assert not mesh["within_5pct"] and mesh["agrees_within_tolerance"] and mesh["floor_rad"] == pytest.approx(2e-7)
    assert res.verified and res.rms_achievable_rad == rs["rms_rad"]
    n = res.notes
    assert len(n) == 6
    assert n[1].startswith("the reference's inverse-dynamics torque (peak 0.01 N·m) satisfies the limits")
    assert n[2] == "no actuator limit binds: the bound is (near) zero up to discretisation, a valid answer"
    assert n[3].startswith("the bound (") and "(CVODES rtol x max|x_r| = 2e-07 rad)" in n[3]
    assert n[4].startswith("mesh check: N = 40 changes the bound by ")
    assert n[4].endswith(", within the replay's resolution 2e-07 rad")
    assert n[5].startswith("open-loop replay differs by more than 10%")


def test_replay_integrator_options_follow_the_tolerances(monkeypatch):
    """CVODES gets the tolerances, the step limit in units of the longest interval, and 8
    outputs per interval (s = 1/8 ... 1)."""
    from frictionlab.ocp.replay import replay

    real, seen = ca.integrator, []

    def integrator(name, kind, dae, t0, grid, opts):
        seen.append((name, kind, t0, grid, dict(opts)))
        return real(name, kind, dae, t0, grid, opts)
    monkeypatch.setattr(ca, "integrator", integrator)
    mesh = Mesh(t_end=0.2, N=2, d=3, per=1, linear=True, nodes=(0.0, 0.05, 0.2))
    u = np.full(2, 0.01)
    tol = Tolerances(rtol=1e-9, atol=1e-11, max_num_steps=5000, max_step=3e-3)
    replay(DI_PLANT, Expression("0*t"), mesh, np.zeros((3, 2, 4)), (u, u), u_max=1.0, tol=tol)
    replay(DI_PLANT, Expression("0*t"), mesh, np.zeros((3, 2, 4)), (u, u), u_max=1.0, tol=TIGHT)
    (name, kind, t0, grid, opts), second = seen
    assert (name, kind, t0) == ("bound_replay_step", "cvodes", 0.0) and grid == pytest.approx(np.arange(1, 9) / 8)
    assert opts == {"abstol": 1e-11, "reltol": 1e-9, "max_num_steps": 5000, "show_eval_warnings": False,
                    "max_step_size": pytest.approx(3e-3 / 0.15)}
    assert "max_step_size" not in second[4]


def test_parallel_starts_use_a_spawned_pool_sharing_the_best_objective(monkeypatch):
    """workers > 1: one pool of min(workers, starts) processes started by spawn, each worker
    initialised with the shared best (a multiprocessing Value) that the finished starts lower.
    The pool runs inline here (the spawned one is test_ocp.py's parallel-vs-serial test)."""
    from concurrent.futures import Future

    made, seen = [], []

    class InlinePool:
        def __init__(self, n, mp_context, initializer, initargs):
            made.append((n, mp_context, initializer, initargs))
            initializer(*initargs)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def submit(self, fn, task):
            fut = Future()
            fut.set_result(fn(task))
            return fut

    f = {"homotopy": 5.0, "inverse_dynamics": 3.0, "loop": 4.0}

    def solve_start(task, best):
        seen.append((task["name"], best, best.value))
        return {"name": task["name"], "sol": {"f": f[task["name"]], "success": True}, "record": {"name": task["name"]}}
    monkeypatch.setattr(starts, "process_pool", lambda n, **kw: InlinePool(n, **kw))
    monkeypatch.setattr(starts, "solve_start", solve_start)
    monkeypatch.setattr(starts, "_SHARED_BEST", None)
    tr = SimpleNamespace(mesh=SimpleNamespace(t_end=0.2))
    records, sols = starts.run_starts(tr, "p", "r", BoundOptions(N=4), starts=("loop", "inverse_dynamics", "homotopy"),
                                      workers=5)
    (n, ctx, init, initargs), = made
    assert n == 3 and ctx.get_start_method() == "spawn" and init is starts._init_worker
    shared = initargs[0]
    # Inline, every start is submitted (and so solved) before the first result is collected.
    assert all(b is shared for _, b, _ in seen) and [v for *_, v in seen] == [math.inf] * 3
    assert [name for name, *_ in seen] == ["homotopy", "inverse_dynamics", "loop"]
    assert shared.value == 3.0 and [r["name"] for r in records] == ["loop", "inverse_dynamics", "homotopy"]
    made.clear()
    starts.run_starts(tr, "p", "r", BoundOptions(N=4), starts=("loop", "homotopy"), workers=4)
    assert made[0][0] == 2


def test_every_reported_wall_time_lies_within_the_call_that_measured_it():
    """Not a speed test: each duration the bound reports is that of a part of the call, so it is
    positive and at most the call's own elapsed time (a start time added instead of subtracted,
    or a clock read in the wrong place, breaks that)."""
    import time

    from frictionlab.ocp.replay import replay

    t0 = time.perf_counter()
    res = _di_bound(starts=("inverse_dynamics", "homotopy"), mesh_check=True)
    elapsed = time.perf_counter() - t0
    assert 0 < res.starts_wall_s <= res.total_wall_s <= elapsed
    for s in res.starts:
        assert 0 < s["wall_s"] <= s["task_wall_s"] <= res.starts_wall_s and 0 <= s["build_wall_s"] <= s["task_wall_s"]
    for st in res.stages:
        assert 0 <= st["wall_s"] <= res.total_wall_s, st
    for lv in res.sequence:
        assert 0 < lv["solve_wall_s"] <= lv["wall_s"] <= res.total_wall_s
    assert 0 < res.solve_wall_s <= res.total_wall_s
    bo = res.replay_backoff
    assert 0 < bo["wall_s"] and 0 < bo["replay_wall_s"] and bo["wall_s"] + bo["replay_wall_s"] <= res.total_wall_s
    assert 0 < res.mesh["solve_wall_s"] <= res.mesh["wall_s"] <= res.total_wall_s
    tr = res.transcription
    t0 = time.perf_counter()
    sol = ipopt.solve(tr, res.w, u_max=res.u_max, rate_max=math.inf, eps_v=res.eps_v)
    elapsed = time.perf_counter() - t0
    assert 0 < sol["wall_s"] <= elapsed and 0 <= sol["build_wall_s"] <= elapsed - sol["wall_s"]
    X, U = tr.unpack(res.w)
    t0 = time.perf_counter()
    rp = replay(DI_PLANT, DI_REF, tr.mesh, tr.nodes(X), tr.torque_ends(U), u_max=res.u_max)
    assert 0 < rp["wall_s"] <= time.perf_counter() - t0


def test_bound_hands_its_tolerances_to_every_replay():
    """tol = rtol 1e-10: the floor is 1e-10 × max|x_r| = 2e-10 rad and every replay (open,
    stabilised, back-off) reproduces its optimum to 2e-7 (measured; 1.5e-5 at the default
    tolerances, so a replay run at those fails this)."""
    res = _di_bound(tol=TIGHT)
    assert res.replay_open["floor_rad"] == pytest.approx(2e-10, rel=1e-12)
    for ratio in (res.replay_open["ratio"], res.replay_stabilised["ratio"], res.replay_backoff["ratio"]):
        assert ratio == pytest.approx(1.0, abs=1e-6)


def test_stabilised_replay_pulls_the_plant_onto_the_optimisers_polynomials():
    """u* = 0 but the optimiser's trajectory x* = a t²/2 (given at each interval's start and
    Radau points, a quadratic its cubic interpolant reproduces): the correction alone drives the
    axis, and the lag e = x* − x solves m ë + kd ė + kp e = m a from rest (scipy, 1e-12). The RMS
    against x_r = x* is that of e."""
    from scipy.integrate import solve_ivp

    from frictionlab.ocp.replay import replay

    mesh, a, kp, kd = _flat_mesh(), 2.0, 0.5, 0.05
    tau = mesh.tau
    tn = mesh.grid()[:-1, None] + mesh.widths()[:, None] * tau[None, :]      # (N, d + 1)
    X_nodes = np.stack([a * tn**2 / 2, a * tn, 0 * tn])
    zero = np.zeros(10)
    rp = replay(DI_PLANT, Expression(f"{a}*t**2/2"), mesh, X_nodes, (zero, zero), u_max=1.0, kp=kp, kd=kd, tol=TIGHT)
    g = mesh.grid()
    ts = np.linspace(0, 0.2, 2001)
    sol = solve_ivp(lambda t, y: [y[1], (M * a - kd * y[1] - kp * y[0]) / M], (0, 0.2), [0, 0], t_eval=ts,
                    rtol=1e-12, atol=1e-15)
    e = sol.y[0]
    # Measured: states within 9e-11 rad of a lag up to 9e-3 rad; both RMS within 3e-8 relative
    # (the trapezoid on 2001 points included), asserted at 1e-9 rad and 1e-5.
    assert np.allclose(rp["x"], a * g**2 / 2 - np.interp(g, ts, e), rtol=0, atol=1e-9)
    assert rp["rms_rad"] == pytest.approx(math.sqrt(np.trapezoid(e**2, ts) / 0.2), rel=1e-5)
    # The correction is the whole torque: its RMS is that of kp e + kd ė.
    corr = kp * e + kd * sol.y[1]
    assert rp["rms_correction_Nm"] == pytest.approx(math.sqrt(np.trapezoid(corr**2, ts) / 0.2), rel=1e-5)


# --- seed-3 survivors -------------------------------------------------------------------------

def test_low_speed_nodes_do_not_refine_where_the_speed_equals_the_threshold():
    """x_r = t/2 + max(t − 1/2, 0)²: |ẋ_r| = 1/2 exactly on [0, 1/2], faster after. At v_low = 1/2
    nothing is below the threshold, so the grid is uniform; counting |ẋ_r| = v_low as slow would
    pack 3/4 of the intervals into [0, 1/2]."""
    g = low_speed_nodes(Expression("0.5*t + fmax(t - 0.5, 0)**2"), 1.0, 8, 3.0, 0.5)
    assert np.allclose(g, np.linspace(0, 1, 9), atol=1e-12)
    # Just above that speed the stretch is slow: 6 of the 8 intervals in it (as for x_r = t²).
    slow = low_speed_nodes(Expression("0.5*t + fmax(t - 0.5, 0)**2"), 1.0, 8, 3.0, 0.5 + 1e-9)
    assert slow[6] == pytest.approx(0.5, abs=3e-3)


def test_ipopt_solver_built_with_progress_gets_ipopts_print_level(monkeypatch):
    """progress=True reaches Ipopt's options: print level 5 at the given frequency (0 without)."""
    real, seen = ca.nlpsol, []

    def nlpsol(name, kind, nlp, opts):
        seen.append(opts)
        return real(name, kind, nlp, opts)
    monkeypatch.setattr(ca, "nlpsol", nlpsol)
    tr = _tr()
    ipopt.solver(tr, progress=True, print_every=7)
    ipopt.solver(tr, progress=False, print_every=7)
    assert [(o["ipopt"]["print_level"], o["ipopt"]["print_frequency_iter"]) for o in seen] == [(5, 7), (0, 7)]
    assert isinstance(seen[0]["iteration_callback"], ipopt._Monitor)


def test_stabilised_replay_rate_adds_the_corrections_derivative_to_the_ramps():
    """u = r t − kp x − kd v around x* = 0 on a frictionless axis: du/dt = r − kp v − kd a, which
    starts at r and falls as the correction opposes the ramp (r + kp v + kd a would grow to
    about 2r). Checked against the closed loop integrated by scipy, its torque differenced."""
    from scipy.integrate import solve_ivp

    from frictionlab.ocp.replay import SAMPLES, replay

    mesh, r, kp, kd = _flat_mesh(), 0.05, 0.5, 0.05
    g = mesh.grid()
    rp = replay(DI_PLANT, Expression("0*t"), mesh, np.zeros((3, 10, 4)), (r * g[:-1], r * g[1:]), u_max=1.0,
                kp=kp, kd=kd, tol=TIGHT)
    sol = solve_ivp(lambda t, y: [y[1], (r * t - kp * y[0] - kd * y[1]) / M], (0, 0.2), [0, 0], dense_output=True,
                    rtol=1e-12, atol=1e-15)

    def torque(t):
        x, v = sol.sol(t)
        return r * t - kp * x - kd * v
    ts = np.linspace(0, 0.2, 20001)
    du = np.diff(torque(ts)) / np.diff(ts)
    assert du[-1] < 0.5 * r                      # the correction's derivative matters at the end
    assert rp["peak_rate_Nm_per_s"] == pytest.approx(np.max(np.abs(du)), rel=1e-3)
    # The torque's peak over the replay's samples (8 per interval).
    samples = (g[:-1, None] + 0.02 * np.arange(1, SAMPLES + 1)[None, :] / SAMPLES).ravel()
    assert rp["peak_torque_Nm"] == pytest.approx(np.max(np.abs(torque(samples))), rel=1e-6)


def test_failed_backoff_stage_takes_the_resolves_wall_time_alone(monkeypatch):
    """A back-off re-solve that fails (warm, then cold) has no replay: its ledger stage is the two
    solves' 0.75 s each, nothing added for the replay that did not run."""
    _scripted(monkeypatch, verify, ["Restoration_Failed"])
    res = _di_bound()
    bo = res.replay_backoff
    assert bo["status"] == "Restoration_Failed" and "replay_wall_s" not in bo
    assert res.stages[-1] == {"stage": "backoff", "N": 20, "status": "Restoration_Failed", "iterations": 3,
                              "wall_s": 1.5, "rms_rad": None}


def test_bound_hands_its_workers_to_the_starts(monkeypatch):
    """The caller's workers reach run_starts (stopped there, so no pool is spawned)."""
    stop_at(monkeypatch, solve_mod, "run_starts")
    with pytest.raises(Stopped) as got:
        _di_bound(workers=3)
    _, seen = got.value.args
    assert seen.get("workers") == 3 and seen["t_end"] == T_DI


# --- seed-4 survivors -------------------------------------------------------------------------

def test_frontier_no_limit_label_sits_on_the_top_edge_of_the_axes():
    """x in data, y in axes fraction: the label stays on the top edge whatever the RMS range
    (y = 1 in data coordinates would be far above these 1e-4 rad)."""
    from frictionlab.plotting import plt

    rows = [{"u_max_Nm": u, "rung": ladder.BOUND, "rms_rad": v} for u, v in ((0.4, 1e-4), (math.inf, 2e-4))]
    fig, ax = ladder.plot_frontier(rows)
    try:
        (ann,) = [t for t in ax.texts if t.get_text() == "no limit"]
        assert ann.xycoords == ("data", "axes fraction") and ann.xy == (0.5, 1)
        fig.canvas.draw()
        box, axes = ann.get_window_extent(), ax.get_window_extent()
        assert box.y0 == pytest.approx(axes.y1, abs=1.0) and (box.x0 + box.x1) / 2 == pytest.approx(
            ax.transData.transform((0.5, 1e-4))[0], abs=1.0)
    finally:
        plt.close(fig)
