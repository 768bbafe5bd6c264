"""``frictionlab scenario NAME``: print a preset as TOML to copy and edit."""

from .. import scenario


def register(sub):
    p = sub.add_parser("scenario", help="print a preset scenario as TOML")
    p.add_argument("name", help=f"preset name ({', '.join(scenario.preset_names())})")
    p.set_defaults(func=run)


def run(args):
    print(scenario.preset_text(args.name), end="")
    return 0
