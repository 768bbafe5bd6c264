"""The optional extras, and the one-line error a command gives when the one it needs is missing.

The core install (``pip install frictionlab``) runs the main job and every everyday command;
an extra holds what few users need. A path that needs an extra checks for it before any work
starts, so a missing package is a one-line message (exit 2), never a traceback half-way through.
"""

import importlib.util

from .errors import ConfigError

#: extra -> the top-level modules it provides (checked without importing them)
EXTRAS = {"dask": ("dask", "distributed"), "sobol": ("SALib",)}


class MissingExtra(ConfigError):
    """A command or option needs an extra that is not installed."""


def require(extra: str, what: str) -> None:
    """Raise MissingExtra naming ``what`` (the option or design that needs it), the extra and the
    install command, if any module of ``extra`` cannot be found."""
    missing = [m for m in EXTRAS[extra] if importlib.util.find_spec(m) is None]
    if missing:
        raise MissingExtra(f"{what} needs the {extra!r} extra (module {missing[0]!r} is not installed): "
                           f"pip install 'frictionlab[{extra}]'")
