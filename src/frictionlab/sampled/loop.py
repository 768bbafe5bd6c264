"""The sampled-data servo loop as one CasADi function: a one-sample step folded with mapaccum.

Per sample k at t[k] = k·Ts, in this order (the order a drive's interrupt runs):

1. sample: y[k] = Q(x(t[k]) + n[k]), Q rounding to the encoder's 2π/counts grid, n seeded
   Gaussian noise;
2. observer update x̂[k] from x̂[k−1], y[k] and the torque actually applied over the last
   sample u_a[k−1] (saturated, and delayed if ``delay``), see ``discrete``;
3. control u_c[k] = sat(control(ref(t[k]), x̂[k]));
4. apply: u_a[k] = u_c[k], or u_c[k−1] with a one-sample computation delay; the plant integrates
   over [t[k], t[k+1]] with u_a[k] held (``plant_step``).

The carried state is c = (x, v, z, ∫e², ∫u², x̂, v̂, δ̂, u_a[k−1], u_c[k−1]). No Python runs per
sample: numpy only prepares the time and noise rows and reads the outputs.
"""

import math
import shutil
import tempfile
import time

import casadi as ca
import numpy as np

from ..controllers.pd import control_law
from ..errors import ConfigError, IntegrationError
from ..integrate import Horizon
from ..loop.closed import Case
from ..loop.result import SimResult, tracking_metrics
from ..model.actuator import Actuator
from ..model.friction import lugre
from ..model.plant import Plant
from ..model.reference import Reference, derivatives
from ..observers.eso import estimates
from .discrete import check_discrete_stability, check_ts, euler_step, observer_vector, zoh_step
from .plant_step import H_MAX, plant_step_function, substeps

CARRY_NAMES = ("x", "v", "z", "ise", "effort", "xhat", "vhat", "dhat", "u_applied", "u_pending")
OUTPUT_NAMES = ("xr", "vr", "x", "v", "z", "y", "xhat", "vhat", "Fhat", "u", "F", "ise", "effort")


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


def quantise(x, qstep):
    """Round x to the nearest multiple of qstep (identity where qstep = 0); both if_else branches
    stay finite (the divisor is never 0), so neither poisons the other (casadi#1805)."""
    safe = ca.if_else(qstep > 0, qstep, 1.0)
    return ca.if_else(qstep > 0, safe * ca.floor(x / safe + 0.5), x)


def sample_step_function(plant: Plant, ref: Reference, case: Case, *, Ts: float, discretisation: str = "euler",
                         delay: bool = False, actuator: Actuator = Actuator(), h_max: float = H_MAX) -> ca.Function:
    """Named function ``sample_step(c, t, n, qstep) -> (c_next, out)``: one sample of the loop.

    c: carried state (CARRY_NAMES); t: sample time [s]; n: measurement noise [rad];
    qstep: encoder quantum [rad] (0: ideal). out is ordered as OUTPUT_NAMES at t[k]
    (out's u is the torque applied over [t[k], t[k+1]]; ise, effort the quadratures up to t[k]).
    """
    Ts = check_ts(Ts)
    if case.observer is not None:
        check_discrete_stability(case.observer, Ts, discretisation)
    nsub = substeps(Ts, h_max)
    pstep = plant_step_function(plant, ref, Ts, nsub)
    c, t, n, qstep = ca.SX.sym("c", len(CARRY_NAMES)), ca.SX.sym("t"), ca.SX.sym("n"), ca.SX.sym("qstep")
    xp, q, xo, u_prev, u_pend = c[0:3], c[3:5], c[5:8], c[8], c[9]
    y = quantise(xp[0] + n, qstep)
    if case.observer is not None:
        po = ca.DM(observer_vector(case.observer, Ts, discretisation))
        step = euler_step if discretisation == "euler" else zoh_step
        xo_new = step(xo, y, u_prev, po)
        est = xo_new
        xh, vh, Fh = estimates(xo_new, ca.DM(case.observer.vector()))
    else:
        # No observer: the idealised baseline reads the sampled true position and velocity.
        xo_new = xo
        est = ca.vertcat(xp[0], xp[1], 0)
        xh, vh, Fh = xp[0], xp[1], ca.SX(0)
    xr, vr, ar = derivatives(ref, t)
    u_cmd = actuator.apply(control_law(ca.vertcat(xr, vr, ar), est, ca.DM(case.controller.vector())))
    u_apply = u_pend if delay else u_cmd
    xp_next, q_next = pstep(t, xp, q, u_apply)
    _, force = lugre(plant.friction, xp[2], xp[1])
    c_next = ca.vertcat(xp_next, q_next, xo_new, u_apply, u_cmd)
    out = ca.vertcat(xr, vr, xp[0], xp[1], xp[2], y, xh, vh, Fh, u_apply, force, q[0], q[1])
    return ca.Function("sample_step", [c, t, n, qstep], [c_next, out], ["c", "t", "n", "qstep"], ["c_next", "out"],
                       {"cse": True})


def sampled_loop_function(step: ca.Function, n_blocks: int, *, stride: int = 1, jit: bool = False,
                          name: str = "sampled_loop") -> ca.Function:
    """The step folded over ``n_blocks`` blocks of ``stride`` samples: ``(c0, t, n, qstep) -> out``.

    t and n are rows of ``padded_length(n_blocks, stride)`` samples (pad them; the extra samples
    are discarded); out[:, j] is ``step``'s out at sample j·stride. A block of ``stride``
    samples is inlined into one SX function (so only every stride-th output reaches numpy, whose
    conversion costs ~100 ns per number), blocks are folded by two nested mapaccum levels and a
    short unrolled top level of about equal sizes: one 200,000-call mapaccum takes seconds to
    build. ``jit`` compiles the block with the system C compiler (-O2).
    """
    a, b, c_top = _level_sizes(n_blocks)
    if not isinstance(stride, int) or isinstance(stride, bool) or stride < 1:
        raise ConfigError(f"stride = {stride!r} is invalid: must be an integer >= 1")
    c, q = ca.SX.sym("c", step.size1_in(0)), ca.SX.sym("qstep")
    T, Nn = ca.SX.sym("t", 1, stride), ca.SX.sym("n", 1, stride)
    ck, first = c, None
    for j in range(stride):
        ck, o = step(ck, T[j], Nn[j], q)
        first = o if first is None else first
    opts = {"cse": True}
    jit_dir = None
    if jit:
        jit_dir = tempfile.mkdtemp(prefix="frictionlab_jit_")
        opts = {**opts, "jit": True, "compiler": "shell", "jit_cleanup": False,
                "jit_options": {"flags": ["-O2"], "verbose": False, "cleanup": False, "directory": jit_dir + "/"}}
    f = ca.Function(f"{name}_block", [c, T, Nn, q], [ck, first], ["c", "t", "n", "qstep"], ["c_next", "out"], opts)
    if jit_dir is not None:
        shutil.rmtree(jit_dir, ignore_errors=True)   # the library is loaded; its files are not needed
    for level, size in enumerate((a, b)):
        inner = f.mapaccum(f"{name}_level{level}", size)
        cm, qm = ca.MX.sym("c", c.numel()), ca.MX.sym("qstep")
        Tm, Nm = ca.MX.sym("t", 1, inner.size2_in(1)), ca.MX.sym("n", 1, inner.size2_in(2))
        Ch, Oh = inner(cm, Tm, Nm, qm)
        # mapaccum returns the carry after every call; pass only the last one up a level.
        f = ca.Function(f"{name}_{level}", [cm, Tm, Nm, qm], [Ch[:, -1], Oh], ["c", "t", "n", "qstep"],
                        ["c_next", "out"])
    w = f.size2_in(1)
    cm, qm = ca.MX.sym("c0", c.numel()), ca.MX.sym("qstep")
    Tm, Nm = ca.MX.sym("t", 1, w * c_top), ca.MX.sym("n", 1, w * c_top)
    ck, outs = cm, []
    for i in range(c_top):
        ck, o = f(ck, Tm[:, i * w:(i + 1) * w], Nm[:, i * w:(i + 1) * w], qm)
        outs.append(o)
    return ca.Function(name, [cm, Tm, Nm, qm], [ca.horzcat(*outs)], ["c0", "t", "n", "qstep"], ["out"])


def padded_length(n_blocks: int, stride: int = 1) -> int:
    """Samples the function of ``sampled_loop_function`` runs (>= n_blocks·stride)."""
    return stride * int(np.prod(_level_sizes(n_blocks)))


def _level_sizes(n_blocks: int) -> tuple[int, int, int]:
    if isinstance(n_blocks, bool) or not isinstance(n_blocks, int) or n_blocks < 1:
        raise ConfigError(f"n_blocks = {n_blocks!r} is invalid: must be an integer >= 1")
    a = max(1, int(np.ceil(n_blocks ** (1 / 3) - 1e-9)))
    b = max(1, int(np.ceil((n_blocks / a) ** 0.5 - 1e-9)))
    return a, b, -(-n_blocks // (a * b))


def simulate_sampled(plant: Plant, ref: Reference, case: Case, *, Ts: float, horizon: Horizon = Horizon(),
                     discretisation: str = "euler", delay: bool = False, encoder_counts: int | None = None,
                     noise_std: float = 0.0, seed: int = 0, actuator: Actuator = Actuator(),
                     h_max: float = H_MAX, x0=None, step: ca.Function | None = None, jit: bool = False,
                     every_sample: bool = False) -> SimResult:
    """Simulate the sampled-data loop over ``horizon.t_end`` with sample time ``Ts`` [s].

    Returns a SimResult on the samples t[k] = k·Ts, k = 0, s, 2s, ..., N (N = round(t_end/Ts)),
    every s-th sample with s = dt_out/Ts (every sample with ``every_sample``); u is the torque
    held from t[k] (at t[N] the one before, repeated). Metrics: RMS from the RK4 quadrature
    of e² over [0, N·Ts].
    ``step`` reuses a function from ``sample_step_function`` built with the same settings;
    ``jit`` compiles the loop's block with the system C compiler. ``res.y`` holds the samples.
    """
    Ts = check_ts(Ts)
    qstep = encoder_step(encoder_counts)
    noise_std = check_noise_std(noise_std)
    N = int(round(horizon.t_end / Ts))
    if N < 1:
        raise ConfigError(f"sampling.Ts = {Ts!r} is invalid: must be <= horizon.t_end = {horizon.t_end!r}")
    if step is None:
        step = sample_step_function(plant, ref, case, Ts=Ts, discretisation=discretisation, delay=delay,
                                    actuator=actuator, h_max=h_max)
    c0 = np.zeros(len(CARRY_NAMES))
    if x0 is not None:
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (3,):
            raise ConfigError(f"case {case.name!r}: x0 must have 3 entries (x, v, z), got {x0.shape}")
        c0[:3] = x0
    # Outputs every `stride` samples (the horizon's dt_out when it is a multiple of Ts), and one
    # block past the horizon so that the last column holds the plant state and quadratures at t[N].
    stride = math.gcd(N, max(1, int(round(horizon.dt_out / Ts)))) if every_sample is False else 1
    n_blocks = N // stride + 1
    n_pad = padded_length(n_blocks, stride)
    tk = np.arange(n_pad) * Ts
    noise = np.zeros(n_pad)
    if noise_std > 0:
        noise[:N + 1] = np.random.default_rng(seed).standard_normal(N + 1) * noise_std
    loop = sampled_loop_function(step, n_blocks, stride=stride, jit=jit)
    t_wall = time.perf_counter()
    OUT = loop(c0, tk[None, :], noise[None, :], qstep)
    wall = time.perf_counter() - t_wall
    OUT = OUT.full()[:, :n_blocks]
    if not np.all(np.isfinite(OUT)):
        k = int(np.argmax(~np.all(np.isfinite(OUT), axis=0)))
        raise IntegrationError(f"case {case.name!r}: sampled loop diverged near t = {k * Ts:.6g} s "
                               f"(Ts = {Ts:g} s); try a smaller Ts or h_max", case=case.name, time=k * Ts)
    o = dict(zip(OUTPUT_NAMES, OUT))
    tg = tk[:N + 1:stride]
    # The last column is sample N's output; its torque acts after the horizon: keep the one before.
    if n_blocks > 1:
        o["u"][-1] = o["u"][-2]
    metrics = tracking_metrics(tg, o["xr"] - o["x"], o["u"], np.array([o["ise"][-1], o["effort"][-1]]))
    stats = {"samples": N, "substeps": substeps(Ts, h_max), "stride": stride, "padded_samples": n_pad,
             "us_per_sample": 1e6 * wall / n_pad}
    res = SimResult(case=case.name, t=tg, x=o["x"], v=o["v"], z=o["z"], xhat=o["xhat"], vhat=o["vhat"],
                    Fhat=o["Fhat"], u=o["u"], F=o["F"], xr=o["xr"], vr=o["vr"], metrics=metrics,
                    stats=stats, sim_wall_s=wall)
    res.y = o["y"]
    return res


def simulate_scenario_case(sc, case: Case, **kw) -> SimResult:
    """``simulate_sampled`` with the settings of a scenario's ``[sampling]`` and ``[actuator]``."""
    s = sc.sampling
    if s is None:
        raise ConfigError(f"scenario {sc.name!r} has no [sampling] section (set sampling.Ts to run the sampled loop)")
    return simulate_sampled(sc.plant, sc.reference, case, Ts=s.Ts, horizon=sc.horizon, discretisation=s.discretisation,
                            delay=s.delay, encoder_counts=s.encoder_counts, noise_std=s.noise_std, seed=s.seed,
                            actuator=sc.actuator, **kw)
