"""The optimal-control bound as a problem statement: options, limits and the smoothed plant.

The plant of the OCP is the paper's LuGre axis with |v| replaced by sqrt(v² + ε_v²). The
smoothing parameter ε_v [rad/s] is the only model change; the optimal torque is replayed on the
exact plant (``replay.py``) to measure what the smoothing and the discretisation cost.
"""

import math
from dataclasses import dataclass

import casadi as ca

from ..errors import ConfigError
from ..model.friction import LuGre, lugre
from ..model.plant import Plant

#: Default smoothing of |v| [rad/s]: 1e-4 rad/s is 0.1% of the Stribeck velocity of the paper
#: (vs = 0.1 rad/s); the creep it lets through at rest is ~ε_v, i.e. < 2e-3 rad over 20 s.
EPS_V = 1e-4

#: Homotopy on ε_v used by the "homotopy" start: solve with a blunt |v| first, then sharpen.
HOMOTOPY_EPS = (1e-2, 1e-3)


def _positive_int(name, value, minimum=1):
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"BoundOptions.{name} = {value!r} is invalid: must be an integer >= {minimum}")


def _positive_float(name, value, *, allow_inf=False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isnan(value) and value > 0
    if ok and not allow_inf and math.isinf(value):
        ok = False
    if not ok:
        allowed = "> 0 (inf for no limit)" if allow_inf else "a finite number > 0"
        raise ConfigError(f"BoundOptions.{name} = {value!r} is invalid: must be {allowed}")


@dataclass(frozen=True)
class BoundOptions:
    """Transcription and solver settings of the bound.

    N: collocation intervals over the horizon; degree: Radau collocation degree (>= 3);
    u_max [N·m], rate_max [N·m/s]: actuator limits (inf: none); hold [s]: torque held piecewise
    constant over this period (None: constant over each collocation interval); eps_v [rad/s]:
    smoothing of |v|; tol: Ipopt's tolerance on the scaled NLP; max_iter: Ipopt's iteration
    limit; progress: print Ipopt's iteration lines every ``print_every`` iterations; refine: the
    intervals are this many times shorter where the reference is slow, |ẋ_r| < refine_speed
    [rad/s] (None: 3·vs of the plant), keeping N in all (1: uniform; a held torque always uses
    the uniform mesh); sequence: solve first on N/2^sequence intervals, then halve every interval
    ``sequence`` times, each solve starting from the last (0: solve on N directly; not with hold);
    stop_after, stop_margin: a start is stopped once, after ``stop_after`` iterations at the target
    ε_v, its RMS is above (1 + stop_margin) times the best RMS a finished start reached
    (stop_after = 0: never stop a start; ``ipopt.StopRule``).
    """

    N: int = 2000
    degree: int = 3
    u_max: float = math.inf
    rate_max: float = math.inf
    hold: float | None = None
    eps_v: float = EPS_V
    tol: float = 1e-8
    max_iter: int = 3000
    progress: bool = False
    print_every: int = 25
    refine: float = 4.0
    refine_speed: float | None = None
    sequence: int = 1
    stop_after: int = 50
    stop_margin: float = 0.25

    def __post_init__(self):
        _positive_int("N", self.N)
        _positive_int("degree", self.degree, 3)
        if self.degree > 9:
            raise ConfigError(f"BoundOptions.degree = {self.degree!r} is invalid: must be in 3..9")
        _positive_float("u_max", self.u_max, allow_inf=True)
        _positive_float("rate_max", self.rate_max, allow_inf=True)
        if self.hold is not None:
            _positive_float("hold", self.hold)
        _positive_float("eps_v", self.eps_v)
        _positive_float("tol", self.tol)
        _positive_int("max_iter", self.max_iter)
        _positive_int("print_every", self.print_every)
        r = self.refine
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r < 1:
            raise ConfigError(f"BoundOptions.refine = {r!r} is invalid: must be a finite number >= 1 (1: uniform mesh)")
        if self.refine_speed is not None:
            _positive_float("refine_speed", self.refine_speed)
        _positive_int("sequence", self.sequence, 0)
        _positive_int("stop_after", self.stop_after, 0)
        _positive_float("stop_margin", self.stop_margin)
        if self.hold is None and self.N % 2**self.sequence:
            raise ConfigError(f"BoundOptions.sequence = {self.sequence!r} is invalid with N = {self.N!r}: N must be "
                              f"divisible by 2^sequence = {2**self.sequence}")


def control_blocks(opts: BoundOptions, t_end: float) -> tuple[int, int]:
    """(M, per): M torque values held over ``per`` collocation intervals each, M·per = intervals.

    With ``hold`` the mesh is refined (N rounded up) so each hold period spans whole intervals.
    """
    if opts.hold is None:
        return opts.N, 1
    M = t_end / opts.hold
    if abs(M - round(M)) > 1e-9 * max(1.0, M) or round(M) < 1:
        raise ConfigError(f"BoundOptions.hold = {opts.hold!r} is invalid: must divide the horizon "
                          f"t_end = {t_end!r} s into a whole number of periods")
    M = int(round(M))
    per = max(1, math.ceil(opts.N / M))
    return M, per


def smooth_lugre(fr: LuGre, z, v, eps_v):
    """LuGre ż and F (eqs. 2-3) with |v| -> sqrt(v² + ε_v²)."""
    return lugre(fr, z, v, absv=ca.sqrt(v**2 + eps_v**2))


def smooth_plant_rhs(plant: Plant, x, u, eps_v):
    """ẋ and F of the smoothed plant, state x = (position, velocity, z) in physical units."""
    zdot, force = smooth_lugre(plant.friction, x[2], x[1], eps_v)
    return ca.vertcat(x[1], (u - force) / plant.m, zdot), force


#: Torque limit used when neither the scenario's [actuator] nor --umax sets one [N·m]. The paper
#: gives no limit. 0.4 N·m is just above the static friction level Fs = 0.39 N·m, the smallest
#: round limit under which every closed loop of the paper still breaks away (below Fs the PD and
#: NPD loops stay stuck, see the frontier); the ladder of the report uses the same limit. It
#: binds for the loops whose peak torque exceeds it; for the bound it does not bind, so the bound
#: is ~0 up to discretisation, which the notes say. Limits below Fs make Ipopt exploit the
#: bristle dynamics with a torque that rocks the presliding mode, which no mesh here resolves to
#: convergence (docs/ocp.md, "What is not verified").
DEFAULT_U_MAX = 0.4


def limits_for(actuator, u_max: float | None = None, rate_max: float | None = None) -> tuple[float, float, str]:
    """(u_max, rate_max, where u_max came from): the override, the scenario's actuator, or the default."""
    if u_max is not None:
        src = "--umax"
    elif math.isfinite(actuator.u_max):
        u_max, src = actuator.u_max, "scenario [actuator]"
    else:
        u_max, src = DEFAULT_U_MAX, f"default {DEFAULT_U_MAX:g} N·m (no limit in the scenario)"
    rate = actuator.rate_max if rate_max is None else rate_max
    for name, v in (("u_max", u_max), ("rate_max", rate)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or v <= 0:
            raise ConfigError(f"bound: {name} = {v!r} is invalid: must be > 0 [N·m or N·m/s] (inf for no limit)")
    return float(u_max), float(rate), src
