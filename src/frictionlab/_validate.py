"""Small checks shared by the parameter dataclasses; each raises ConfigError naming the field."""

import math

from .errors import ConfigError


def _num(owner: str, name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{owner}.{name} = {value!r} is invalid: must be a real number")
    if not math.isfinite(value):
        raise ConfigError(f"{owner}.{name} = {value!r} is invalid: must be finite")
    return float(value)


def positive(owner: str, name: str, value) -> None:
    if _num(owner, name, value) <= 0:
        raise ConfigError(f"{owner}.{name} = {value!r} is invalid: must be > 0")


def nonnegative(owner: str, name: str, value) -> None:
    if _num(owner, name, value) < 0:
        raise ConfigError(f"{owner}.{name} = {value!r} is invalid: must be >= 0")


def finite(owner: str, name: str, value) -> None:
    _num(owner, name, value)


def flag(owner: str, name: str, value) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{owner}.{name} = {value!r} is invalid: must be true or false")


def in_range(owner: str, name: str, value, lo: float, hi: float, *, lo_open=True) -> None:
    v = _num(owner, name, value)
    ok = (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        bracket = "(" if lo_open else "["
        raise ConfigError(f"{owner}.{name} = {value!r} is invalid: must be in {bracket}{lo}, {hi}]")


def check_fields(obj, rules: dict) -> None:
    """Apply ``rules = {field: checker}`` to a dataclass instance."""
    owner = type(obj).__name__
    for name, rule in rules.items():
        rule(owner, name, getattr(obj, name))


def check_table(where: str, value, allowed, *, what: str = "a table") -> dict:
    """``value`` as a TOML table with only ``allowed`` keys; else ConfigError naming ``where``."""
    if not isinstance(value, dict):
        raise ConfigError(f"{where} = {value!r} is invalid: must be {what}")
    unknown = sorted(set(value) - set(allowed))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {list(allowed)}")
    return value
