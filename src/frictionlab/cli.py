"""The ``frictionlab`` console script. Each subcommand lives in ``frictionlab.commands.<name>``
with ``register(subparsers)`` (adding its parser and setting ``func``)."""

import argparse
import functools
import importlib
import sys
import warnings
from pathlib import Path

from .errors import EXIT_ERROR, ConfigError, DataWarning, IntegrationError

_showwarning = warnings.showwarning

COMMANDS = ("simulate", "scenario", "reproduce", "codegen", "bound", "tune", "sweep", "experiment", "identify")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="frictionlab", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(f"frictionlab.commands.{name}").register(sub)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")  # the command writes figures to files; a library import leaves the backend alone
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", DataWarning)
            warnings.showwarning = functools.partial(_show_warning, args.command)
            return int(args.func(args) or 0)
    except (ConfigError, IntegrationError) as exc:
        print(f"frictionlab {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except OSError as exc:  # e.g. --out not writable: say which path, no traceback
        print(f"frictionlab {args.command}: error: {os_error_text(exc, args)}", file=sys.stderr)
        return EXIT_ERROR


def os_error_text(exc: OSError, args) -> str:
    """What failed and on which path: the error's own filename, else the paths the command was
    given (pyarrow's and some C libraries' OSErrors carry neither errno nor filename)."""
    text = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename is not None:
        return f"{text}: {exc.filename!r}" + (f" -> {exc.filename2!r}" if exc.filename2 is not None else "")
    paths = [f"{k} {str(v)!r}" for k, v in sorted(vars(args).items()) if isinstance(v, Path)]
    return text + (f" (working on {', '.join(paths)})" if paths else "")


def _show_warning(command, message, category, filename, lineno, file=None, line=None):
    """frictionlab's own warnings as one line naming the command; others as Python shows them."""
    if issubclass(category, DataWarning):
        print(f"frictionlab {command}: warning: {message}", file=sys.stderr)
    else:
        _showwarning(message, category, filename, lineno, file, line)


if __name__ == "__main__":
    sys.exit(main())
