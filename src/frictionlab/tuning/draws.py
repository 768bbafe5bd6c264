"""Seeded friction draws for robust tuning and held-out validation.

No robustness-sweep preset ships with frictionlab, so the distribution is the issue's default:
each of Fc, Fs, σ0, σ1, vs is the nominal value times an independent uniform factor in
[1 − SPREAD, 1 + SPREAD]. A draw with Fc > Fs (not a LuGre law) is redrawn, so a seed always
gives the same list.
"""

import dataclasses

import numpy as np

from ..errors import ConfigError
from ..model.friction import LuGre

SPREAD = 0.30
DRAWN = ("Fc", "Fs", "sigma0", "sigma1", "vs")
#: Validation draws use seed + this offset, so they never coincide with the training draws.
HELD_OUT_OFFSET = 10_000


def check_count(n, what: str = "--robust") -> int:
    if isinstance(n, bool) or not isinstance(n, int) or n <= 0:
        raise ConfigError(f"{what} = {n!r} is invalid: must be an integer >= 1 (the number of friction draws)")
    return n


def friction_draws(nominal: LuGre, n: int, seed: int) -> list[LuGre]:
    """``n`` friction laws around ``nominal``, reproducible from ``seed``."""
    check_count(n, "number of draws")
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        f = rng.uniform(1 - SPREAD, 1 + SPREAD, size=len(DRAWN))
        vals = {k: getattr(nominal, k) * fk for k, fk in zip(DRAWN, f)}
        if vals["Fc"] <= vals["Fs"]:
            out.append(dataclasses.replace(nominal, **vals))
    return out
