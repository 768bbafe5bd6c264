"""Seeded plant draws for robust tuning and held-out validation.

The distribution is the ``robustness`` sweep preset's (``presets/sweeps/robustness.toml``: its
``friction.*`` and ``plant.m`` axes with ``relative = [lo, hi]``, drawn uniformly) where that
preset ships, else the issue's default: each of Fc, Fs, σ0, σ1, vs is the nominal value times an
independent uniform factor in [1 − SPREAD, 1 + SPREAD]. Only the plant moves: the observer's and
controller's m and gains keep their values. A draw with Fc > Fs (not a LuGre law) is redrawn, so
a seed always gives the same list.
"""

import dataclasses
import tomllib
from importlib import resources

import numpy as np

from ..errors import ConfigError
from ..model.plant import Plant

SPREAD = 0.30
DEFAULT = {f"friction.{k}": (-SPREAD, SPREAD) for k in ("Fc", "Fs", "sigma0", "sigma1", "vs")}
#: Validation draws use seed + this offset, so they never coincide with the training draws.
HELD_OUT_OFFSET = 10_000


def check_count(n, what: str = "--robust") -> int:
    if isinstance(n, bool) or not isinstance(n, int) or n <= 0:
        raise ConfigError(f"{what} = {n!r} is invalid: must be an integer >= 1 (the number of friction draws)")
    return n


def distribution() -> tuple[dict, str]:
    """({path: (lo, hi)} relative ranges, a sentence saying where they come from)."""
    try:
        text = resources.files("frictionlab.presets").joinpath("sweeps").joinpath("robustness.toml").read_text()
    except (OSError, ModuleNotFoundError):
        return DEFAULT, "±30 % on Fc, Fs, σ0, σ1, vs (no robustness preset)"
    ranges = {a["path"]: tuple(a["relative"]) for a in tomllib.loads(text).get("axes", [])
              if "relative" in a and (a["path"].startswith("friction.") or a["path"] == "plant.m")}
    if not ranges:
        return DEFAULT, "±30 % on Fc, Fs, σ0, σ1, vs (the robustness preset has no friction axes)"
    return ranges, "the robustness preset's axes: " + ", ".join(f"{p} {lo:+.0%}..{hi:+.0%}" for p, (lo, hi) in ranges.items())


def plant_draws(nominal: Plant, n: int, seed: int, ranges: dict | None = None) -> list[Plant]:
    """``n`` plants around ``nominal``, reproducible from ``seed``."""
    check_count(n, "number of draws")
    ranges = distribution()[0] if ranges is None else ranges
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        r = {p: rng.uniform(lo, hi) for p, (lo, hi) in ranges.items()}
        fr = {p.split(".", 1)[1]: getattr(nominal.friction, p.split(".", 1)[1]) * (1 + v)
              for p, v in r.items() if p.startswith("friction.")}
        if fr.get("Fc", nominal.friction.Fc) > fr.get("Fs", nominal.friction.Fs):
            continue
        m = nominal.m * (1 + r["plant.m"]) if "plant.m" in r else nominal.m
        out.append(dataclasses.replace(nominal, m=m, friction=dataclasses.replace(nominal.friction, **fr)))
    return out
