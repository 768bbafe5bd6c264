"""The sampled-data servo loop as one CasADi function: a one-sample step folded with mapaccum.

Per sample k at t[k] = k·Ts, in this order (the order a drive's interrupt runs):

1. sample: y[k] = Q(x(t[k]) + n[k]), Q rounding to the encoder's 2π/counts grid, n seeded
   Gaussian noise;
2. observer update x̂[k] from x̂[k−1], y[k] and the torque actually applied over the last
   sample u_a[k−1] (saturated, rate limited, and delayed if ``delay``), see ``discrete``;
3. control u_c[k] = sat(law(ref(t[k]), estimates(x̂[k]), xc[k])), and the controller's own
   state (a PID's integral) steps to xc[k+1];
4. apply: the torque the actuator is asked for is u_c[k], or u_c[k−1] with a one-sample
   computation delay; with a finite rate_max the actuator slews towards it by at most
   rate_max·Ts per sample, u_a[k] = u_a[k−1] + clip(target − u_a[k−1], ±rate_max·Ts)
   (``model.actuator.rate_limit_step``; the delay acts before the limiter: the command that
   arrives late is then slewed); the plant integrates over [t[k], t[k+1]] with u_a[k] held
   (``plant_step``).

The observer kind's ``step`` (the ESO's Euler or ZOH step of ``discrete``) gives x̂[k]; the
controller kind's ``law`` reads its estimates and its own state xc[k], which its ``step``
(forward Euler of its ``rhs`` by default) advances to xc[k+1] from the same estimates.
The observer reads y[k] and the signals it declares (``compensators.base.SIGNALS``) at t[k]:
``v`` the plant's velocity (a tachometer), ``x`` its true position (the "none" kind's ideal
sensor), ``xr, vr, ar`` the reference.

The carried state is c = (x, v, z, ∫e², ∫u², the observer's states (x̂, v̂, δ̂ for the ESO), the
controller's, u_a[k−1], u_c[k−1], ∫u̇² dt, t_sat) (``parametric.carry_names``). No Python runs per
sample: numpy only prepares the noise row and reads the outputs. The loop is built once per
structure with the parameters as an input (``sampled.parametric``) and compiled by default.
"""

import math
import time

import casadi as ca
import numpy as np

from ..errors import ConfigError, IntegrationError
from ..integrate import Horizon
from ..loop.closed import Case
from ..loop.result import SimResult, tracking_metrics
from ..model.actuator import Actuator
from ..model.plant import Plant
from ..model.reference import Reference, derivatives
from .discrete import check_step_stability, check_ts
from .parametric import (CARRY_NAMES, MAX_ROW_NUMBERS, OUTPUT_NAMES, carry_names, chunk_blocks, chunk_function,
                         compile_function, fold, run_chunks, padded_length, quantise, reference_rows,
                         runner, sample_expressions, sampled_param_vector, sampled_structure)
from .plant_step import H_MAX, substeps

__all__ = ["CARRY_NAMES", "OUTPUT_NAMES", "encoder_step", "check_noise_std", "quantise", "sample_step_function",
           "sampled_loop_function", "padded_length", "simulate_sampled", "simulate_scenario_case"]


def encoder_step(counts: int | None) -> float:
    """Position quantum 2π/counts [rad]; 0 for an ideal sensor (counts None)."""
    if counts is None:
        return 0.0
    if isinstance(counts, bool) or not isinstance(counts, int) or counts < 1:
        raise ConfigError(f"sampling.encoder_counts = {counts!r} is invalid: must be an integer >= 1 "
                          f"(counts per revolution), or omitted for an ideal sensor")
    return 2 * np.pi / counts


def check_noise_std(noise_std) -> float:
    if isinstance(noise_std, bool) or not isinstance(noise_std, (int, float)) or not np.isfinite(noise_std) or noise_std < 0:
        raise ConfigError(f"sampling.noise_std = {noise_std!r} is invalid: must be a finite number >= 0 [rad]")
    return float(noise_std)


def sample_step_function(plant: Plant, ref: Reference, case: Case, *, Ts: float, discretisation: str = "euler",
                         delay: bool = False, actuator: Actuator = Actuator(), h_max: float = H_MAX) -> ca.Function:
    """Named function ``sample_step(c, t, n, qstep) -> (c_next, out)``: one sample of the loop
    with this case's parameters as constants and the reference inside (for export and replay;
    the simulation runs the parametric step of ``sampled.parametric``, the same expressions).

    c: carried state (``parametric.carry_names`` of the case's structure); t: sample time [s]; n: measurement noise [rad];
    qstep: encoder quantum [rad] (0: ideal). out is ordered as OUTPUT_NAMES at t[k]
    (out's u is the torque applied over [t[k], t[k+1]]; ise, effort the quadratures up to t[k]).
    """
    s = sampled_structure(case, Ts=Ts, discretisation=discretisation, delay=delay, actuator=actuator, h_max=h_max)
    check_step_stability(case.observer, s.Ts, discretisation)
    p = sampled_param_vector(plant, case, actuator, s)
    c, t, n, qstep = ca.SX.sym("c", len(carry_names(s))), ca.SX.sym("t"), ca.SX.sym("n"), ca.SX.sym("qstep")
    xr, vr, ar = derivatives(ref, t)
    h = s.Ts / s.nsub
    nodes = [xr] + [ref.expr(t + (j // 2) * h) if j % 2 == 0 else ref.expr(t + (j // 2 + 0.5) * h)
                    for j in range(1, 2 * s.nsub + 1)]
    c_next, out = sample_expressions(s, c, ca.vertcat(*nodes, vr, ar), n, qstep, p)
    return ca.Function("sample_step", [c, t, n, qstep], [c_next, out], ["c", "t", "n", "qstep"], ["c_next", "out"],
                       {"cse": True})


def sampled_loop_function(step: ca.Function, n_blocks: int, *, stride: int = 1, jit: bool = False,
                          name: str = "sampled_loop") -> ca.Function:
    """``step`` (from ``sample_step_function``) folded over ``n_blocks`` blocks of ``stride``
    samples: ``(c0, t, n, qstep) -> out``; t and n are rows of ``padded_length(n_blocks, stride)``
    samples, out[:, j] is step's out at sample j·stride (see ``parametric.chunk_function``).
    ``jit`` compiles the chunk with the system C compiler, cached on disk (``frictionlab.compiled``)."""
    chunk = chunk_function(step, n_blocks, stride=stride, name=name)
    if jit:
        chunk = compile_function(chunk)
    return fold(chunk, -(-n_blocks // chunk_blocks(n_blocks, stride)), name=name)


def check_samples(t_end: float, Ts: float, nsub: int) -> int:
    """N = round(t_end / Ts), checked before anything is allocated: the run's rows (2·nsub + 3
    reference values, the noise and at most 13 outputs per sample) must fit in MAX_ROW_NUMBERS."""
    per_sample = 2 * nsub + 17
    limit = MAX_ROW_NUMBERS // per_sample
    N = t_end / Ts
    if not N <= limit:
        raise ConfigError(f"horizon.t_end = {t_end!r} s at sampling.Ts = {Ts!r} s is {N:.4g} samples: too many "
                          f"(the limit is {limit:,} samples at this Ts, {per_sample} numbers each in memory); "
                          f"shorten t_end or raise Ts")
    N = int(round(N))
    if N < 1:
        raise ConfigError(f"sampling.Ts = {Ts!r} is invalid: must be <= horizon.t_end = {t_end!r}")
    return N


def simulate_sampled(plant: Plant, ref: Reference, case: Case, *, Ts: float, horizon: Horizon = Horizon(),
                     discretisation: str = "euler", delay: bool = False, encoder_counts: int | None = None,
                     noise_std: float = 0.0, seed: int = 0, actuator: Actuator = Actuator(),
                     h_max: float = H_MAX, x0=None, step: ca.Function | None = None, jit: bool | None = None,
                     every_sample: bool = False, compiled: bool = True) -> SimResult:
    """Simulate the sampled-data loop over ``horizon.t_end`` with sample time ``Ts`` [s].

    Returns a SimResult on the samples t[k] = k·Ts, k = 0, s, 2s, ..., N (N = round(t_end/Ts)),
    every s-th sample with s = dt_out/Ts (every sample with ``every_sample``); u is the torque
    held from t[k] (at t[N] the one before, repeated). Metrics: RMS from the RK4 quadrature
    of e² over [0, N·Ts]. ``res.y`` holds the samples.

    The loop of this case's structure (observer or not, discretisation, active actuator limits,
    delay, Ts, substeps, horizon, stride) is built once per process with the parameters as an
    input, and with ``compiled`` (the default) compiled with the system C compiler and cached on
    disk; a new parameter set, seed or encoder reuses it. ``sim_wall_s`` is the evaluation,
    ``build_wall_s`` the building, compiling (or loading) and the reference rows (also in
    ``stats["build_reference_s"]``), ~0 when all were cached in this process; ``stats["sim_cpu_s"]``
    is the evaluation's CPU time (on a shared machine the wall time also counts waiting). ``jit`` is the former name of ``compiled``. ``step`` runs a
    function from ``sample_step_function`` instead (the constant-parameter step, built here).
    """
    if jit is not None:
        compiled = bool(jit)
    Ts = check_ts(Ts)
    qstep = encoder_step(encoder_counts)
    noise_std = check_noise_std(noise_std)
    N = check_samples(horizon.t_end, Ts, substeps(Ts, h_max))
    s = sampled_structure(case, Ts=Ts, discretisation=discretisation, delay=delay, actuator=actuator, h_max=h_max)
    c0 = np.zeros(len(carry_names(s)))
    if x0 is not None:
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (3,):
            raise ConfigError(f"case {case.name!r}: x0 must have 3 entries (x, v, z), got {x0.shape}")
        c0[:3] = x0
    check_step_stability(case.observer, Ts, discretisation)   # per parameter set: cheap numpy
    # Outputs every `stride` samples (the horizon's dt_out when it is a multiple of Ts), and one
    # block past the horizon so that the last column holds the plant state and quadratures at t[N].
    stride = math.gcd(N, max(1, int(round(horizon.dt_out / Ts)))) if every_sample is False else 1
    n_blocks = N // stride + 1
    n_pad = padded_length(n_blocks, stride)
    noise = np.zeros(n_pad)
    if noise_std > 0:
        noise[:N + 1] = np.random.default_rng(seed).standard_normal(N + 1) * noise_std
    t_build = time.perf_counter()
    if step is None:
        chunk, _ = runner(s, n_blocks, stride, compiled=compiled)
        t_ref = time.perf_counter()
        rows = (reference_rows(ref, Ts, s.nsub, n_pad, compiled), noise)
        t_ref = time.perf_counter() - t_ref
        consts = (qstep, sampled_param_vector(plant, case, actuator, s))
    else:
        chunk = chunk_function(step, n_blocks, stride=stride)
        chunk = compile_function(chunk) if compiled else chunk
        rows, consts, t_ref = (np.arange(n_pad) * Ts, noise), (qstep,), 0.0
    build = time.perf_counter() - t_build
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    OUT = run_chunks(chunk, n_pad // (stride * chunk_blocks(n_blocks, stride)), c0, rows, consts)
    wall, cpu = time.perf_counter() - t_wall, time.process_time() - t_cpu
    OUT = np.ascontiguousarray(OUT[:, :n_blocks])
    if not np.all(np.isfinite(OUT)):
        k = int(np.argmax(~np.all(np.isfinite(OUT), axis=0)))
        raise IntegrationError(f"case {case.name!r}: sampled loop diverged near t = {k * stride * Ts:.6g} s "
                               f"(Ts = {Ts:g} s); try a smaller Ts or h_max", case=case.name, time=k * stride * Ts)
    o = dict(zip(OUTPUT_NAMES, OUT))
    tg = (np.arange(n_pad) * Ts)[:N + 1:stride]
    # The last column is sample N's output; its torque acts after the horizon: keep the one before.
    if n_blocks > 1:
        o["u"][-1] = o["u"][-2]
    metrics = tracking_metrics(tg, o["xr"] - o["x"], o["u"], np.array([o["ise"][-1], o["effort"][-1]]),
                               rate_integral=o["rate_sq"][-1], saturated_time=o["t_sat"][-1])
    stats = {"samples": N, "substeps": s.nsub, "stride": stride, "padded_samples": n_pad,
             "us_per_sample": 1e6 * wall / n_pad, "sim_cpu_s": cpu, "build_reference_s": t_ref,
             "compiled": int(_is_compiled(chunk))}
    res = SimResult(case=case.name, t=tg, x=o["x"], v=o["v"], z=o["z"], xhat=o["xhat"], vhat=o["vhat"],
                    Fhat=o["Fhat"], u=o["u"], F=o["F"], xr=o["xr"], vr=o["vr"], metrics=metrics,
                    stats=stats, sim_wall_s=wall, build_wall_s=build)
    res.y = o["y"]
    return res


def _is_compiled(f: ca.Function) -> bool:
    return f.class_name() not in ("MXFunction", "SXFunction")


def simulate_scenario_case(sc, case: Case, **kw) -> SimResult:
    """``simulate_sampled`` with the settings of a scenario's ``[sampling]`` and ``[actuator]``."""
    s = sc.sampling
    if s is None:
        raise ConfigError(f"scenario {sc.name!r} has no [sampling] section (set sampling.Ts to run the sampled loop)")
    return simulate_sampled(sc.plant, sc.reference, case, Ts=s.Ts, horizon=sc.horizon, discretisation=s.discretisation,
                            delay=s.delay, encoder_counts=s.encoder_counts, noise_std=s.noise_std, seed=s.seed,
                            actuator=sc.actuator, **kw)
