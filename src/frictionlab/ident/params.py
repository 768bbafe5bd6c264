"""The identified parameter vector: names, units, conversion to and from a Plant, ``--fix``."""

import math

import numpy as np

from ..errors import ConfigError
from ..model.friction import FRICTION_PARAMS, LuGre
from ..model.plant import Plant

#: Order of every parameter vector in ``frictionlab.ident``.
PARAM_NAMES = ("m",) + FRICTION_PARAMS
UNITS = {"m": "kg m^2", "sigma0": "N m/rad", "sigma1": "N m s/rad", "sigma2": "N m s/rad",
         "Fc": "N m", "Fs": "N m", "vs": "rad/s"}


def plant_vector(plant: Plant) -> np.ndarray:
    """Parameters of ``plant`` ordered as PARAM_NAMES."""
    return np.array([plant.m, *(getattr(plant.friction, n) for n in FRICTION_PARAMS)], dtype=float)


def vector_plant(p) -> Plant:
    """The Plant with parameters ``p`` ordered as PARAM_NAMES."""
    d = dict(zip(PARAM_NAMES, (float(v) for v in p)))
    m = d.pop("m")
    return Plant(m=m, friction=LuGre(**d))


def parse_fix(items) -> dict:
    """``["m=0.0025", "sigma2=0"]`` → ``{"m": 0.0025, "sigma2": 0.0}``; ConfigError naming the
    entry and what is allowed."""
    out = {}
    for item in items or ():
        name, sep, value = str(item).partition("=")
        name = name.strip()
        if not sep:
            raise ConfigError(f"--fix {item!r} is invalid: must be NAME=VALUE with NAME one of {list(PARAM_NAMES)}")
        if name not in PARAM_NAMES:
            raise ConfigError(f"--fix {item!r}: unknown parameter {name!r}; allowed: {list(PARAM_NAMES)}")
        try:
            v = float(value)
        except ValueError:
            raise ConfigError(f"--fix {item!r}: value {value!r} is not a number") from None
        if not math.isfinite(v) or v < 0 or (v == 0 and name not in ("sigma1", "sigma2")):
            allowed = ">= 0" if name in ("sigma1", "sigma2") else "> 0"
            raise ConfigError(f"--fix {item!r}: {name} = {value} is invalid: must be finite and {allowed} [{UNITS[name]}]")
        if name in out:
            raise ConfigError(f"--fix {item!r}: {name} is fixed twice")
        out[name] = v
    if "Fc" in out and "Fs" in out and out["Fc"] > out["Fs"]:
        raise ConfigError(f"--fix Fc = {out['Fc']} > Fs = {out['Fs']} is invalid: the Coulomb level must be <= the static one")
    return out


#: How far a fixed inertia may be from the one the logs' accelerating windows imply.
M_FIX_FACTOR = 10.0


def check_fix_physical(fixed: dict, p: dict, *, m_data: float | None, u_max: float) -> None:
    """ConfigError naming the ``--fix`` option whose value is outside the physical bounds the logs
    set: σ1 above 10x critical damping 2√(σ0·m); m more than M_FIX_FACTOR from the accelerating
    windows' inertia; a Coulomb level above 1.5x the largest torque logged (the axis slid, so
    some torque exceeded Fc). ``p``: the starts, fixed values included."""
    if "sigma1" in fixed:
        hi = 10 * 2 * math.sqrt(p["sigma0"] * p["m"])
        if fixed["sigma1"] > hi:
            raise ConfigError(f"--fix sigma1={fixed['sigma1']:g} is outside the physical bounds [0, {hi:.3g}] "
                              f"{UNITS['sigma1']}: above 10x the critical damping 2·sqrt(sigma0·m) of sigma0 = "
                              f"{p['sigma0']:.3g}, m = {p['m']:.3g}")
    if "m" in fixed and m_data is not None and not 1 / M_FIX_FACTOR <= fixed["m"] / m_data <= M_FIX_FACTOR:
        raise ConfigError(f"--fix m={fixed['m']:g} is outside the physical bounds [{m_data / M_FIX_FACTOR:.3g}, "
                          f"{m_data * M_FIX_FACTOR:.3g}] {UNITS['m']}: the logs' accelerating windows imply "
                          f"m = {m_data:.3g} (within {M_FIX_FACTOR:g}x)")
    if "Fc" in fixed and fixed["Fc"] > 1.5 * u_max:
        raise ConfigError(f"--fix Fc={fixed['Fc']:g} is outside the physical bounds (0, {1.5 * u_max:.3g}] "
                          f"{UNITS['Fc']}: above 1.5x the largest torque logged ({u_max:.3g} N·m), yet the axis slid")
