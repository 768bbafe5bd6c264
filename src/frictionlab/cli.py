"""The ``frictionlab`` console script. Each subcommand lives in ``frictionlab.commands.<name>``
with ``register(subparsers)`` (adding its parser and setting ``func``)."""

import argparse
import importlib
import sys

from .errors import ConfigError, IntegrationError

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
        return int(args.func(args) or 0)
    except (ConfigError, IntegrationError) as exc:
        print(f"frictionlab {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. --out not writable: say which path, no traceback
        print(f"frictionlab {args.command}: error: {exc.strerror}: {exc.filename!r}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
