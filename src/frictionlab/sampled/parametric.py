"""The sampled loop built once per structure, with every physical parameter a symbol.

A sampled case's *structure* (its observer and controller kinds, the ESO's discretisation,
which actuator limits are active, the computation delay, the sample time Ts and the RK4
substeps) fixes the symbolic graph; its *parameters* are one numeric vector p ordered as
``sampled_param_names(structure)``: the continuous loop's ``loop.parametric.param_names`` for the
same kinds (plant, friction, observer, controller, actuator), and for the ESO its ZOH step's
discrete gains Lc, which numpy derives from the observer gains and Ts (Ackermann's formula needs
the roots of a polynomial: not a graph operation; zeros for the Euler step). For the paper's
ESO + PD that is ``SAMPLED_PARAM_NAMES``. The loop reads only the kinds' interface
(``compensators.base``): the observer's ``step``, ``estimates`` and ``SIGNALS``, the controller's
``law`` and ``step``.

The reference x_r(t) is not in the graph either: it is the same for every parameter set, so its
values at every sample and RK4 node are computed once per (reference, Ts, samples) and process
(``reference_rows``) and enter as data, like the noise row. That takes the reference's
transcendental functions (per sample at 10 kHz: 5 sin, 5 atan, 5 exp of the paper's eq. (10))
out of the per-run cost.

``step_function(structure)`` is one sample ``(c, r, n, qstep, p) -> (c_next, out)``;
``runner`` gives the chunk of ~CHUNK_SAMPLES samples folded from it, compiled with the system C
compiler and cached on disk (``frictionlab.compiled``), which ``run_chunks`` calls along the
horizon; ``loop_function`` is the same loop as one CasADi function. All are cached per process: a
new parameter set, seed, noise level, encoder resolution or horizon reuses them.
"""

import functools
import time
from dataclasses import dataclass
from types import SimpleNamespace

import casadi as ca
import numpy as np

from ..compiled import compiled
from ..controllers.pd import PD
from ..errors import ConfigError
from ..loop.parametric import FRICTION_PARAMS, _template, kind_key, names_for, observer_of
from ..model.actuator import Actuator, rate_limit_step, saturate
from ..model.friction import lugre
from ..model.reference import Reference, derivatives
from ..observers.eso import ESO, euler_step_folded  # noqa: F401  (euler_step_folded lived here: kept importable)
from .discrete import DISCRETISATIONS, check_ts, zoh_gains, zoh_step
from .plant_step import H_MAX, rk4_step, substeps

#: The ZOH current observer's discrete gains: the ESO's extra entries of p (zeros for Euler).
ZOH_GAIN_NAMES = ("observer.lc1", "observer.lc2", "observer.lc3")
#: rate_sq: ∫(du/dt)² dt of the applied torque, per-sample differences over Ts (from rest);
#: t_sat: the time [s] the command spent beyond u_max. Both accumulate like the quadratures.
CARRY_HEAD = ("x", "v", "z", "ise", "effort")
CARRY_TAIL = ("u_applied", "u_pending", "rate_sq", "t_sat")
OUTPUT_NAMES = ("xr", "vr", "x", "v", "z", "y", "xhat", "vhat", "Fhat", "u", "F", "ise", "effort", "rate_sq", "t_sat")
#: Most numbers the rows of one run may hold (reference, noise and outputs: 2·nsub + 17 per
#: sample at most), 1.6 GB: 9.5 million samples at 10 kHz (16 min), 3.5 million at 1 kHz (58 min).
MAX_ROW_NUMBERS = 200_000_000


def _is_eso(observer_cls) -> bool:
    return issubclass(observer_cls, ESO)


def sampled_names(observer_cls, controller_cls) -> tuple:
    """p's entry names for an observer and a controller kind class: the continuous loop's, and
    for the ESO the ZOH gains."""
    return names_for(observer_cls, controller_cls) + (ZOH_GAIN_NAMES if _is_eso(observer_cls) else ())


def carry_names_for(observer_cls, controller_cls) -> tuple:
    """The carried state's names: the plant (x, v, z), the quadratures, the observer's states, the
    controller's (prefixed "controller."), the applied and pending torque, rate_sq, t_sat."""
    return (CARRY_HEAD + tuple(observer_cls.STATES) + tuple(f"controller.{n}" for n in controller_cls.STATES)
            + CARRY_TAIL)


#: Order of the sampled loop's parameter vector and of its carry for the paper's ESO + PD (NPD).
SAMPLED_PARAM_NAMES = sampled_names(ESO, PD)
CARRY_NAMES = carry_names_for(ESO, PD)


@dataclass(frozen=True)
class SampledStructure:
    """Everything that fixes the symbolic sampled loop: the cache key.

    observer, controller: ``loop.parametric.kind_key`` of the case's kinds (``TrueStates`` for a
    case without an observer); discretisation: the ESO's discrete step ("euler" or "zoh"), "euler"
    for every other kind (its own ``step``, forward Euler unless it declares one);
    saturates / rate_limited: a finite u_max / rate_max; delay: one-sample computation delay;
    Ts: sample time [s]; nsub: RK4 substeps per sample.
    """

    observer: tuple
    controller: tuple
    discretisation: str
    saturates: bool
    rate_limited: bool
    delay: bool
    Ts: float
    nsub: int

    @property
    def n_ref(self) -> int:
        """Reference values per sample: x_r at the 2·nsub + 1 RK4 nodes of [t, t + Ts], ẋ_r(t), ẍ_r(t)."""
        return 2 * self.nsub + 3

    @property
    def nx_observer(self) -> int:
        return self.observer[0].nx()

    @property
    def nx_controller(self) -> int:
        return self.controller[0].nx()


def sampled_param_names(structure: SampledStructure) -> tuple:
    """The names of p's entries for ``structure``, in order."""
    return sampled_names(structure.observer[0], structure.controller[0])


def carry_names(structure: SampledStructure) -> tuple:
    """The names of the carried state c of ``structure``, in order (``CARRY_NAMES`` for ESO + PD)."""
    return carry_names_for(structure.observer[0], structure.controller[0])


def sampled_structure(case, *, Ts: float, discretisation: str = "euler", delay: bool = False,
                      actuator: Actuator = Actuator(), h_max: float = H_MAX) -> SampledStructure:
    """The structure of ``case`` (a ``loop.closed.Case``) sampled at Ts with these settings."""
    Ts = check_ts(Ts)
    if discretisation not in DISCRETISATIONS:
        raise ConfigError(f"sampling.discretisation = {discretisation!r} is invalid: must be one of {list(DISCRETISATIONS)}")
    if not isinstance(delay, bool):
        raise ConfigError(f"sampling.delay = {delay!r} is invalid: must be true or false")
    obs = observer_of(case)
    if discretisation == "zoh" and not _is_eso(type(obs)) and obs.nx():
        raise ConfigError(f"case {case.name!r}: sampling.discretisation = 'zoh' is the ESO's current observer; "
                          f"observer kind {obs.label!r} steps with its own step: use discretisation = 'euler'")
    return SampledStructure(observer=kind_key(obs), controller=kind_key(case.controller),
                            discretisation=discretisation if _is_eso(type(obs)) else "euler",
                            saturates=actuator.saturates, rate_limited=actuator.rate_limited, delay=delay,
                            Ts=Ts, nsub=substeps(Ts, h_max))


def sampled_param_vector(plant, case, actuator: Actuator, structure: SampledStructure) -> np.ndarray:
    """p of ``case`` for ``structure``, ordered as ``sampled_param_names(structure)`` (the ESO's
    ZOH gains from numpy)."""
    obs = observer_of(case)
    fr = plant.friction
    p = np.r_[plant.m, [getattr(fr, n) for n in FRICTION_PARAMS], obs.vector(), case.controller.vector(),
              actuator.u_max, actuator.rate_max]
    if not _is_eso(structure.observer[0]):
        return p
    lc = zoh_gains(obs, structure.Ts) if structure.discretisation == "zoh" else np.zeros(3)
    return np.r_[p, lc]


def quantise(x, qstep):
    """Round x to the nearest multiple of qstep (identity where qstep = 0); both if_else branches
    stay finite (the divisor is never 0), so neither poisons the other (casadi#1805)."""
    safe = ca.if_else(qstep > 0, qstep, 1.0)
    return ca.if_else(qstep > 0, safe * ca.floor(x / safe + 0.5), x)


def sample_expressions(s: SampledStructure, c, r, n, qstep, p):
    """(c_next, out) of one sample as expressions of the carry c (``carry_names(s)``), the
    reference values r (``n_ref``: x_r at t + j·h/2, j = 0..2·nsub, then ẋ_r(t), ẍ_r(t)), noise n,
    quantum qstep and parameters p (``sampled_param_names(s)``; numbers or symbols). The order of
    one sample is documented in ``sampled.loop``."""
    obs, ctrl = _template(s.observer), _template(s.controller)
    names = sampled_param_names(s)
    P = dict(zip(names, [p[i] for i in range(len(names))]))
    friction = SimpleNamespace(**{k: P[f"friction.{k}"] for k in FRICTION_PARAMS})
    plant = SimpleNamespace(m=P["plant.m"], friction=friction)
    po = ca.vertcat(*(P[f"observer.{k}"] for k in obs.param_names()))
    pc = ca.vertcat(*(P[f"controller.{k}"] for k in ctrl.param_names()))
    Ts, h = s.Ts, s.Ts / s.nsub
    no, nc = s.nx_observer, s.nx_controller
    xp, q, xo, xc = c[0:3], c[3:5], c[5:5 + no], c[5 + no:5 + no + nc]
    k = 5 + no + nc   # u_applied, u_pending, rate_sq, t_sat
    u_prev, u_pend = c[k], c[k + 1]
    nodes = [r[j] for j in range(2 * s.nsub + 1)]
    xr, vr, ar = nodes[0], r[2 * s.nsub + 1], r[2 * s.nsub + 2]
    ref = ca.vertcat(xr, vr, ar)
    y = quantise(xp[0] + n, qstep)
    # The signals at the sample (compensators.base.SIGNAL_NAMES): the plant's true x and v (an
    # ideal sensor, a tachometer) and the reference.
    sig = SimpleNamespace(x=xp[0], v=xp[1], xr=xr, vr=vr, ar=ar)
    if s.discretisation == "zoh":
        xo_new = zoh_step(xo, y, u_prev, ca.vertcat(*(P[g] for g in ZOH_GAIN_NAMES), P["observer.m"], Ts))
    elif no:
        xo_new = obs.step(xo, y, u_prev, po, Ts, sig)
    else:
        xo_new = ca.SX(0, 1)
    xh, vh, Fh = obs.estimates(xo_new, y, po, sig)
    est = ca.vertcat(xh, vh, Fh)
    u_cmd = ctrl.law(ref, est, pc, xc)
    xc_new = ctrl.step(xc, ref, est, pc, Ts) if nc else ca.SX(0, 1)
    t_sat = c[k + 3]
    if s.saturates:
        t_sat = t_sat + Ts * (ca.fabs(u_cmd) > P["actuator.u_max"])
        u_cmd = saturate(u_cmd, P["actuator.u_max"])
    target = u_pend if s.delay else u_cmd
    # The drive's output stage slews the torque it applies by at most rate_max·Ts per sample.
    u_apply = rate_limit_step(target, u_prev, P["actuator.rate_max"] * Ts) if s.rate_limited else target
    xp_next, q_next = rk4_step(plant, xp, q, u_apply, nodes, h, s.nsub)
    _, force = lugre(friction, xp[2], xp[1])
    rate_sq = c[k + 2] + (u_apply - u_prev) ** 2 / Ts
    c_next = ca.vertcat(xp_next, q_next, xo_new, xc_new, u_apply, u_cmd, rate_sq, t_sat)
    out = ca.vertcat(xr, vr, xp[0], xp[1], xp[2], y, xh, vh, Fh, u_apply, force, q[0], q[1], c[k + 2], c[k + 3])
    return c_next, out


@functools.lru_cache(maxsize=None)
def step_function(s: SampledStructure) -> ca.Function:
    """Named SX function ``sample_step(c, r, n, qstep, p) -> (c_next, out)``, once per structure."""
    c, r = ca.SX.sym("c", len(carry_names(s))), ca.SX.sym("r", s.n_ref)
    n, qstep, p = ca.SX.sym("n"), ca.SX.sym("qstep"), ca.SX.sym("p", len(sampled_param_names(s)))
    c_next, out = sample_expressions(s, c, r, n, qstep, p)
    return ca.Function("sample_step", [c, r, n, qstep, p], [c_next, out], ["c", "r", "n", "qstep", "p"],
                       ["c_next", "out"], {"cse": True})


#: Samples per compiled chunk (about): long enough that the outer loop's per-chunk overhead
#: (~1 µs) vanishes, short enough that its rows stay small (the generated C holds a zero array
#: as long as the largest input) and that padding a short run to whole chunks costs little.
CHUNK_SAMPLES = 2048


def chunk_blocks(n_blocks: int, stride: int) -> int:
    """Blocks per chunk K: CHUNK_SAMPLES/stride, or for a shorter run the power of two >= n_blocks
    (so short runs share a few compiled chunks instead of one per length)."""
    for name, v in (("n_blocks", n_blocks), ("stride", stride)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(f"{name} = {v!r} is invalid: must be an integer >= 1")
    k = max(1, CHUNK_SAMPLES // stride)
    return k if n_blocks >= k else 1 << (n_blocks - 1).bit_length()


def padded_length(n_blocks: int, stride: int = 1) -> int:
    """Samples the folded loop runs: whole chunks, >= n_blocks·stride (the extra ones are discarded)."""
    k = chunk_blocks(n_blocks, stride)
    return -(-n_blocks // k) * k * stride


def _split_inputs(step: ca.Function):
    names = step.name_in()
    per_sample = [i for i in range(1, step.n_in()) if names[i] not in ("qstep", "p")]
    const = [i for i in range(1, step.n_in()) if i not in per_sample]
    return names, per_sample, const


def chunk_function(step: ca.Function, n_blocks: int, *, stride: int = 1, name: str = "sampled",
                   blocks: int | None = None) -> ca.Function:
    """K = ``chunk_blocks(n_blocks, stride)`` (or ``blocks``) blocks of ``stride`` samples of ``step``:
    ``(c, rows..., constants...) -> (c_next, out)``, the unit that is compiled.

    ``step``'s inputs are c, then per-sample columns (every input not named "qstep" or "p",
    passed as rows of K·stride columns), then the constants "qstep", "p". out[:, j] is step's
    out at the chunk's sample j·stride. A block of ``stride`` samples is inlined into one SX
    function, so only every stride-th output leaves it; K blocks are folded by mapaccum.
    """
    K = chunk_blocks(n_blocks, stride) if blocks is None else blocks
    names, per_sample, const = _split_inputs(step)
    nc = step.size1_in(0)
    c = ca.SX.sym("c", nc)
    rows = [ca.SX.sym(names[i], step.size1_in(i), stride) for i in per_sample]
    consts = [ca.SX.sym(names[i], step.sparsity_in(i)) for i in const]
    ck, first = c, None
    for j in range(stride):
        args = [None] * step.n_in()
        args[0] = ck
        for i, R in zip(per_sample, rows):
            args[i] = R[:, j]
        for i, P in zip(const, consts):
            args[i] = P
        ck, o = step(*args)
        first = o if first is None else first
    ins = ["c"] + [names[i] for i in per_sample] + [names[i] for i in const]
    block = ca.Function(f"{name}_block", [c, *rows, *consts], [ck, first], ins, ["c_next", "out"], {"cse": True})
    acc = block.mapaccum(f"{name}_acc", K)
    cm = ca.MX.sym("c", nc)
    Rm = [ca.MX.sym(names[i], step.size1_in(i), K * stride) for i in per_sample]
    Pm = [ca.MX.sym(names[i], step.sparsity_in(i)) for i in const]
    Ch, Oh = acc(cm, *Rm, *Pm)
    # mapaccum returns the carry after every call; keep the last one.
    return ca.Function(f"{name}_chunk_{K}x{stride}", [cm, *Rm, *Pm], [Ch[:, -1], Oh], ins, ["c_next", "out"])


def fold(chunk: ca.Function, n_chunks: int, *, name: str = "sampled_loop") -> ca.Function:
    """``chunk`` folded ``n_chunks`` times (mapaccum, in CasADi's virtual machine, calling the
    chunk, compiled or not, once per ~CHUNK_SAMPLES samples): ``(c0, rows..., constants...) -> out``
    with rows of n_chunks·(chunk's columns)."""
    acc = chunk.mapaccum(f"{name}_acc", n_chunks)
    names = chunk.name_in()
    args = [ca.MX.sym(names[0], chunk.sparsity_in(0))]
    for i in range(1, chunk.n_in()):
        wide = names[i] not in ("qstep", "p")
        args.append(ca.MX.sym(names[i], chunk.size1_in(i), chunk.size2_in(i) * (n_chunks if wide else 1)))
    _, out = acc(*args)
    return ca.Function(name, args, [out], ["c0"] + names[1:], ["out"])


@functools.lru_cache(maxsize=None)
def loop_chunk(s: SampledStructure, blocks: int, stride: int) -> ca.Function:
    """The chunk of ``blocks`` blocks of ``stride`` samples of the structure's loop (see
    ``chunk_function``), built once per process."""
    return chunk_function(step_function(s), blocks, stride=stride, blocks=blocks)


def loop_function(s: SampledStructure, n_blocks: int, stride: int, *, compiled: bool = False) -> ca.Function:
    """``Function(c0, r, n, qstep, p) -> out`` of the structure over ``n_blocks`` blocks of
    ``stride`` samples as one CasADi function (r, n: rows of ``padded_length(n_blocks, stride)``
    samples; out[:, j]: the outputs at sample j·stride), on a compiled chunk with ``compiled``.
    For symbolic use (e.g. inside another function); ``simulate_sampled`` runs the chunks with
    ``run_chunks`` instead, which skips the outer mapaccum's copies (~20 % of a compiled run)."""
    chunk = runner(s, n_blocks, stride, compiled=compiled)[0]
    return fold(chunk, -(-n_blocks // chunk_blocks(n_blocks, stride)))


def evaluate(f: ca.Function, *args) -> np.ndarray:
    """Evaluate f's first output with numpy arguments through a CasADi FunctionBuffer: the
    arrays are read and written in place (column-major: an (m × n) CasADi matrix is a numpy
    (n, m) C-order array; the result is returned as the (m, n) transpose view), with no
    numpy↔DM conversion, which costs ~50-80 ns per number: more than the loop itself for the
    reference and noise rows."""
    buf, trigger = f.buffer()
    keep = []
    for i, a in enumerate(args):
        a = np.ascontiguousarray(a, dtype=float)
        if a.size != f.nnz_in(i):
            raise ValueError(f"{f.name()}: input {f.name_in(i)} needs {f.nnz_in(i)} numbers, got {a.size}")
        keep.append(a)
        buf.set_arg(i, memoryview(a.reshape(-1)))
    out = np.empty((f.size2_out(0), f.size1_out(0)))
    buf.set_res(0, memoryview(out.reshape(-1)))
    trigger()
    if buf.ret() != 0:
        raise RuntimeError(f"{f.name()}: evaluation failed (return code {buf.ret()})")
    return out.T


def run_chunks(chunk: ca.Function, n_chunks: int, c0, rows, consts) -> np.ndarray:
    """Evaluate ``chunk`` ``n_chunks`` times in a row, the carry passed on: out (m × n_chunks·K).

    rows: the per-sample inputs as numpy arrays of n_chunks·(chunk columns) rows of the input's
    height each (C order: CasADi's column-major layout of the wide row block); consts: the
    constant inputs. Each call reads its slice of the rows and writes its slice of the output
    in place through a FunctionBuffer: no numpy↔DM conversion (~50-80 ns per number, more than
    the loop itself) and no copy; the Python loop runs once per ~CHUNK_SAMPLES samples.
    """
    buf, trigger = chunk.buffer()
    c_in, c_out = np.array(c0, dtype=float), np.empty(chunk.nnz_out(0))
    if c_in.size != chunk.nnz_in(0):
        raise ValueError(f"{chunk.name()}: c0 needs {chunk.nnz_in(0)} numbers, got {c_in.size}")
    rows = [np.ascontiguousarray(r, dtype=float) for r in rows]
    consts = [np.ascontiguousarray(np.atleast_1d(k), dtype=float) for k in consts]
    for i, r in enumerate(rows, start=1):
        if r.size != n_chunks * chunk.nnz_in(i):
            raise ValueError(f"{chunk.name()}: input {chunk.name_in(i)} needs {n_chunks * chunk.nnz_in(i)} numbers, "
                             f"got {r.size}")
    for i, k in enumerate(consts, start=1 + len(rows)):
        if k.size != chunk.nnz_in(i):
            raise ValueError(f"{chunk.name()}: input {chunk.name_in(i)} needs {chunk.nnz_in(i)} numbers, got {k.size}")
        buf.set_arg(i, memoryview(k))
    K, m = chunk.size2_out(1), chunk.size1_out(1)
    out = np.empty((n_chunks * K, m))
    flat = [r.reshape(-1) for r in rows]
    per = [chunk.nnz_in(i) for i in range(1, 1 + len(rows))]
    buf.set_arg(0, memoryview(c_in))
    buf.set_res(0, memoryview(c_out))
    for j in range(n_chunks):
        for i, (r, n) in enumerate(zip(flat, per), start=1):
            buf.set_arg(i, memoryview(r[j * n:(j + 1) * n]))
        buf.set_res(1, memoryview(out[j * K:(j + 1) * K].reshape(-1)))
        trigger()
        if buf.ret() != 0:
            raise RuntimeError(f"{chunk.name()}: evaluation failed (return code {buf.ret()})")
        c_in[:] = c_out
    return out.T


@dataclass(frozen=True)
class _Key:
    structure: SampledStructure
    blocks: int
    stride: int
    compiled: bool


_RUNNERS: dict[_Key, ca.Function] = {}


def runner(s: SampledStructure, n_blocks: int, stride: int, *, compiled: bool = True) -> tuple[ca.Function, float]:
    """The chunk of the loop over ``n_blocks`` blocks of ``stride`` samples (``loop_chunk``, to
    run with ``run_chunks``) and the wall time [s] building it (and compiling, or loading from the
    disk cache) took now: 0 when this process had it. Its size does not depend on the horizon
    beyond CHUNK_SAMPLES, so one build serves every long t_end. ``compiled``: C, compiled once and
    cached on disk (``frictionlab.compiled``; the virtual machine with a one-line warning if there
    is no C compiler)."""
    K = chunk_blocks(n_blocks, stride)
    key = _Key(s, K, stride, bool(compiled))
    f = _RUNNERS.get(key)
    if f is not None:
        return f, 0.0
    t0 = time.perf_counter()
    f = loop_chunk(s, K, stride)
    if compiled:
        f = compile_function(f)
    _RUNNERS[key] = f
    return f, time.perf_counter() - t0


def _offsets(Ts: float, nsub: int) -> list[float]:
    # The same numbers the RK4 nodes had as t + offset in the symbolic plant step.
    h = Ts / nsub
    return [(j // 2) * h if j % 2 == 0 else (j // 2 + 0.5) * h for j in range(2 * nsub + 1)]


@functools.lru_cache(maxsize=8)
def reference_rows(ref: Reference, Ts: float, nsub: int, n_pad: int, compiled: bool = True) -> np.ndarray:
    """(n_pad, 2·nsub + 3) array, row k: x_r at t[k] + j·h/2 (j = 0..2·nsub), ẋ_r(t[k]), ẍ_r(t[k])
    with t[k] = k·Ts and h = Ts/nsub; computed (compiled) once per process, the 8 latest kept.
    Read-only: every run shares it."""
    t = ca.SX.sym("t")
    xr, vr, ar = derivatives(ref, t)
    col = ca.vertcat(*(ref.expr(t + o) if o else xr for o in _offsets(Ts, nsub)), vr, ar)
    f = ca.Function("reference_rows", [t], [col], {"cse": True})
    # Mapped in compiled chunks of CHUNK_SAMPLES (the key then does not depend on n_pad).
    k = min(CHUNK_SAMPLES, n_pad)
    chunk = f.map(k, "serial")
    if compiled:
        chunk = compile_function(chunk)
    tk = np.arange(-(-n_pad // k) * k) * Ts
    rows = evaluate(chunk.map(tk.size // k, "serial"), tk).T[:n_pad].copy()
    rows.flags.writeable = False
    return rows


def compile_function(f: ca.Function) -> ca.Function:
    """f compiled to C and cached on disk (``frictionlab.compiled``; f itself without a compiler)."""
    return compiled(f, derivatives=())
