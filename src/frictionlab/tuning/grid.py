"""The global phase of ``--method auto`` on the continuous objective (method ``grid+gradient``).

J is only piecewise smooth in the gains (stick-slip events appear and vanish), so Ipopt from the
scenario's gains stalls at a kink (0.34 mrad on the paper preset) while a coarse grid over Gao's
two bandwidths finds points 4x lower in a few dozen runs (docs/tune.md, "Peers"). The global
phase scores such a grid, mapped to the tuned gains; Nelder-Mead (``search.nelder_mead``) goes on
from its best point, over the kinks; Ipopt polishes the result (``tune._hybrid_run``).

The grid lives in the ``--bandwidth`` box (the start ω's ×/÷ 100) but every point is scored in
the tuned gains' own box: a gain the rule puts outside it is clipped to the bound (the rule's
ω_o = 600 rad/s gives l3 = 2e8, clipped to the paper's 1e5), a gain the rule does not set keeps
its start value, and a point that then violates the stability constraints is dropped unsimulated
(``search.Population``). The box and constraints are those of every other method.
"""

import numpy as np

from . import space as sp

#: The global phase's budget: the first 25 points of ``nested_grid`` over log(ω_o, ω_c) (the
#: 3x3 and 5x5 grids), then the rule's own candidates (``space.bandwidth_candidates``: 12 with an
#: observer), each distinct point once: at most 37 runs.
GRID_POINTS = 25
#: Points per batch (times the workers): the phase is an anytime scan, scored as it goes.
BATCH = 4
#: The local phase's budget: Nelder-Mead evaluations from the grid's best point (60 took the paper
#: preset from 0.214 to 0.0777 mrad; docs/tune.md).
LOCAL_EVALS = 60
#: Ipopt's bound_push and bound_frac for the polish: the local phase ends on bounds (l2, l3, kp on
#: the paper preset), and Ipopt's default push (1e-2 of |θ|) moved that start 11 % in l3 and ended
#: 8 % worse than it; at 1e-6 it improved on it (measured).
BOUND_PUSH = 1e-6


def nested_grid(lower, upper):
    """Levels of nested n×…×n grids over the box [lower, upper], n = 3, 5, 9, 17, ... (each holds
    the previous one), coarsest first; each level is the list of its points not in the previous
    ones: a scan that can stop anywhere."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    seen, n = set(), 3
    while True:
        axes = [np.linspace(a, b, n) for a, b in zip(lower, upper)]
        level = [p for p in np.array(np.meshgrid(*axes)).reshape(len(axes), -1).T if tuple(np.round(p, 12)) not in seen]
        seen.update(tuple(np.round(p, 12)) for p in level)
        yield level
        n = 2 * n - 1


def to_space(space: sp.Space, case, bw: sp.Space, theta_bw) -> np.ndarray:
    """θ in ``space`` of the gains that Gao's (ω_o, ω_c) = exp(θ_bw) give, clipped into
    ``space``'s box; a tuned gain the rule does not set keeps its start value."""
    entries = sp.changed_entries(case, bw, theta_bw)
    th = np.log([entries.get(n, s) for n, s in zip(space.names, space.start)])
    return np.clip(th, space.lower, space.upper)


def points(space: sp.Space, case, bw: sp.Space) -> list[list[np.ndarray]]:
    """The global phase's points in ``space``'s θ, in two groups: the first GRID_POINTS of
    ``nested_grid`` over the bandwidth box, widest bandwidth first (descending log ω_o + log ω_c:
    Gao's own advice is to raise the bandwidths until a limit stops them, so the scan meets the
    good points early; the set scored is the same in any order), then the rule's candidates;
    each point once after clipping."""
    grid = []
    for level in nested_grid(bw.lower, bw.upper):
        if len(grid) >= GRID_POINTS:
            break
        grid += level[:GRID_POINTS - len(grid)]
    grid.sort(key=lambda t: -float(np.sum(t)))
    cands = [np.clip(np.log(w), bw.lower, bw.upper) for w in sp.bandwidth_candidates(case)]
    out, seen = [], set()
    for level in (grid, cands):
        group = []
        for th in (to_space(space, case, bw, t) for t in level):
            if tuple(np.round(th, 12)) not in seen:
                seen.add(tuple(np.round(th, 12)))
                group.append(th)
        out.append(group)
    return out


def scan(pop, groups, workers: int) -> None:
    """Score the groups of θ's on ``pop`` (a ``search.Population``), each in batches of BATCH × workers."""
    step = BATCH * max(1, workers)
    for group in groups:
        for k in range(0, len(group), step):
            pop(group[k:k + step])


def best_distinct(pop, k: int) -> list:
    """The k lowest-J feasible points of ``pop`` (distinct θ), best first."""
    out = []
    for p in sorted((p for p in pop.points if p.feasible), key=lambda p: p.result["J"]):
        if not any(np.array_equal(p.theta, q.theta) for q in out):
            out.append(p)
        if len(out) == k:
            break
    return out
