"""The tuning objective and its gradient, per friction draw, from plain data.

J(θ) = (∫e² dt + w_u·∫u² dt) / T over the scenario's horizon T: the mean square tracking error
of eq. (8) (a CVODES quadrature, not a sum over samples), plus an optional effort weight w_u
[rad²/(N·m)²]. With N friction draws the objective is the mean of J over them.

The gradient dJ/dθ is the reverse-mode derivative of the CVODES call, i.e. an adjoint
sensitivity run: one backward integration whatever the number of gains. Forward sensitivities
cost one extra set of sensitivity equations per gain (and with three or more directions at once
returned wrong Jacobians in CasADi 3.8.2, casadi#4383); for a scalar objective and 2-9 gains
the adjoint is the right tool. scripts/bench_tune.py measures both against one forward run.

Workers rebuild everything from the plain ``Problem`` (scenario text, case, parameter list,
draws): built CasADi objects never travel between processes.
"""

import functools
import os
import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from .. import scenario as scen
from ..errors import IntegrationError
from ..integrate import Horizon
from ..loop.parametric import loop_integrator, param_names, param_vector, structure_of
from ..model.plant import Plant
from ..workers import process_pool
from . import noise
from . import space as sp

MAX_STEPS = 2_000_000


def _slots(structure) -> tuple[list, list]:
    """Where ``space.loop_gains``' observer and controller entries sit in p of ``structure``."""
    names = param_names(structure)
    obs, ctrl = structure.observer[0], structure.controller[0]
    return ([names.index(f"observer.{k}") for k in obs.param_names()],
            [names.index(f"controller.{k}") for k in ctrl.param_names()])


@dataclass(frozen=True)
class Problem:
    """Plain data of one tuning problem: the scenario TOML text, the case, the tuned gains
    (``params``: the --params text or None for the default; ``bandwidth``), the plants to
    average over (empty: the scenario's own), and the effort weight w_u."""

    scenario_text: str
    case: str
    params: str | None = None
    bandwidth: bool = False
    plants: tuple = ()
    effort_weight: float = 0.0
    noise_weight: float = 0.0

    def draws(self, sc) -> tuple[Plant, ...]:
        return self.plants or (sc.plant,)


class Built(tuple):
    """(scenario, case, space, [f_d], [fg_d]) and ``.gs``: [g_d], g_d(θ) -> dJ/dθ alone."""

    gs: list


@functools.lru_cache(maxsize=4)
def built(problem: Problem) -> Built:
    """(scenario, case, space, [f_d], [fg_d]) with f_d(θ) -> J and fg_d(θ) -> (J, dJ/dθ) per
    draw; ``.gs`` holds g_d(θ) -> dJ/dθ (one CVODES adjoint run, no separate forward run).

    J is read off the integrator's final quadratures directly, not through ``loop_function``:
    the reverse derivative of that composition re-ran the forward integration, so J + gradient
    cost 5.1 forward runs where this costs 4.1 and the gradient alone 3.1 (5 s run, CPU time,
    the same gradient to the last bit; scripts/bench_tune.py --parts costs)."""
    sc = scen.parse(problem.scenario_text)
    case = sc.case(problem.case)
    space = sp.make_space(raw_toml(problem.scenario_text), case, problem.case, problem.params,
                          bandwidth=problem.bandwidth)
    T = sc.horizon.t_end
    # One output interval over the whole horizon (metrics only): with the scenario's 1 ms grid
    # the adjoint restarts its backward run at every output time and costs 8-13 forward runs
    # instead of ~5 (measured). One interval gets max_num_steps for the whole horizon, so allow
    # up to a cap (~40x the nominal loop's steps) that lets a hopeless trial point fail fast.
    tol = replace(sc.tolerances, max_num_steps=max(sc.tolerances.max_num_steps, MAX_STEPS))
    structure = structure_of(case, sc.reference, Horizon(t_end=T, dt_out=T), tol, sc.actuator, outputs=False)
    integrator = loop_integrator(structure)
    nx = structure.nx
    theta = ca.MX.sym("theta", len(space.names))
    po, pc = sp.loop_gains(space, case, theta)
    fs, fgs, gs = [], [], []
    for k, plant in enumerate(problem.draws(sc)):
        p_num = param_vector(plant, case, sc.actuator)
        entries = [ca.MX(v) for v in p_num]
        slots_o, slots_c = _slots(structure)
        for i, j in enumerate(slots_o):
            entries[j] = po[i]
        for i, j in enumerate(slots_c):
            entries[j] = pc[i]
        xf = integrator(x0=ca.DM.zeros(nx + 2), p=ca.vertcat(*entries))["xf"]
        J = (xf[nx, -1] + problem.effort_weight * xf[nx + 1, -1]) / T
        G = ca.gradient(J, theta)
        fs.append(ca.Function(f"J_{k}", [theta], [J], ["theta"], ["J"]))
        fgs.append(ca.Function(f"JG_{k}", [theta], [J, G], ["theta"], ["J", "grad"]))
        gs.append(ca.Function(f"G_{k}", [theta], [G], ["theta"], ["grad"]))
    out = Built((sc, case, space, fs, fgs))
    out.gs = gs
    return out


def raw_toml(text: str) -> dict:
    import tomllib

    return tomllib.loads(text)


def evaluate_draw(problem: Problem, k: int, theta, gradient: bool | str) -> tuple[float, np.ndarray | None, float]:
    """J (and dJ/dθ if ``gradient``) of draw k at θ; (value, gradient or None, wall s).
    ``gradient="only"``: dJ/dθ alone (value 0, not computed), one adjoint run without the forward run for J.

    Raises IntegrationError naming the case, the draw and θ when CVODES fails."""
    b = built(problem)
    _, _, space, fs, fgs = b
    t0 = time.perf_counter()
    try:
        if gradient == "only":
            G = np.asarray(b.gs[k](np.asarray(theta, dtype=float))).ravel()
            if not np.all(np.isfinite(G)):
                raise RuntimeError("non-finite adjoint gradient")
            return 0.0, G, time.perf_counter() - t0
        if gradient:
            J, G = fgs[k](np.asarray(theta, dtype=float))
            return float(J), np.asarray(G).ravel(), time.perf_counter() - t0
        return float(fs[k](np.asarray(theta, dtype=float))), None, time.perf_counter() - t0
    except RuntimeError as exc:
        gains = ", ".join(f"{n} = {v:.4g}" for n, v in zip(space.names, np.exp(theta)))
        raise IntegrationError(f"case {problem.case!r}, friction draw {k}: CVODES failed at {gains}: "
                               f"{str(exc).splitlines()[-1]}", case=problem.case) from None


def _safe_task(args):
    try:
        return evaluate_draw(*args)
    except IntegrationError:
        n = len(args[2])
        return np.nan, np.full(n, np.nan) if args[3] else None, np.nan


class Evaluator:
    """Mean of J (and its gradient) over the problem's draws, serially or in worker processes;
    counts calls and keeps the last point so that a gradient request reuses nothing stale."""

    def __init__(self, problem: Problem, *, workers: int = 1):
        self.problem = problem
        sc = scen.parse(problem.scenario_text)
        self.n_draws = len(problem.draws(sc))
        self.workers = max(1, min(workers, self.n_draws))
        self.pool = process_pool(self.workers) if self.workers > 1 else None
        self.n_value = self.n_gradient = self.failures = self.n_cached = 0
        self.noise_weight = problem.noise_weight
        self.cpu_noise = 0.0     # CPU of the noise term's sampled runs [s]
        self.wall_value = self.wall_gradient = 0.0
        self.history = []        # (θ, J) of every evaluation, in order

    def close(self):
        if self.pool is not None:
            self.pool.shutdown()
            self.pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _map(self, theta, gradient):
        """Every draw at θ; a failed integration gives NaN, which makes Ipopt cut its step."""
        args = [(self.problem, k, np.asarray(theta, dtype=float), gradient) for k in range(self.n_draws)]
        res = [_safe_task(a) for a in args] if self.pool is None else list(self.pool.map(_safe_task, args))
        self.failures += sum(1 for r in res if not np.isfinite(r[0]))
        return res

    def value(self, theta) -> float:
        # Ipopt asks for f and then for (f, ∇f) at the same θ (CasADi's gradient function
        # evaluates f again for the Jacobian callback's input): the repeat costs nothing.
        if self.history and np.array_equal(self.history[-1][0], np.asarray(theta, dtype=float)):
            self.n_cached += 1
            return self.history[-1][1]
        t0 = time.perf_counter()
        res = self._map(theta, False)
        J = float(np.mean([r[0] for r in res])) + self._noise_value(theta)
        self.n_value += 1
        self.wall_value += time.perf_counter() - t0
        self.history.append((np.array(theta, dtype=float), J))
        return J

    def _noise_term(self, fn, theta):
        """W·fn(θ) for a ``tuning.noise`` function of the sampled loop (0 without a noise
        weight), its CPU time counted in ``cpu_noise``."""
        if not self.noise_weight:
            return 0.0
        t0 = time.process_time()
        sc, case, space, _, _ = built(self.problem)
        out = self.noise_weight * fn(sc, case, space, theta)
        self.cpu_noise += time.process_time() - t0
        return out

    def _noise_value(self, theta) -> float:
        """W·J_s(θ), the sampled loop's term."""
        return self._noise_term(noise.sampled_mse, theta)

    def _noise_gradient(self, theta) -> np.ndarray | float:
        """W·dJ_s/dθ by central differences (``tuning.noise``)."""
        return self._noise_term(noise.sampled_mse_gradient, theta)

    def gradient(self, theta) -> np.ndarray:
        """dJ/dθ alone (mean over draws): the adjoint runs without a separate forward run, for
        a caller that already has J at θ (Ipopt's gradient callback receives it)."""
        t0 = time.perf_counter()
        res = self._map(theta, "only")
        G = np.mean([r[1] for r in res], axis=0) + self._noise_gradient(theta)
        self.n_gradient += 1
        self.wall_gradient += time.perf_counter() - t0
        return G

    def value_and_gradient(self, theta) -> tuple[float, np.ndarray]:
        t0 = time.perf_counter()
        res = self._map(theta, True)
        J = float(np.mean([r[0] for r in res])) + self._noise_value(theta)
        G = np.mean([r[1] for r in res], axis=0) + self._noise_gradient(theta)
        self.n_gradient += 1
        self.wall_gradient += time.perf_counter() - t0
        self.history.append((np.array(theta, dtype=float), J))
        return J, G


def default_workers(n_draws: int) -> int:
    return max(1, min(n_draws, os.cpu_count() or 1))
