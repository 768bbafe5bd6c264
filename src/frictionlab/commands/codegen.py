"""``frictionlab codegen SCENARIO --out DIR``: C99 observer/controller and .casadi exports."""

from pathlib import Path

from .. import scenario as scen


def register(sub):
    p = sub.add_parser("codegen", help="write C99 code of the observer and controller, and .casadi functions")
    p.add_argument("scenario", help="preset name or path to a scenario .toml")
    p.add_argument("--out", type=Path, required=True, help="folder to write (must be empty or absent)")
    p.add_argument("--force", action="store_true", help="overwrite the files of a non-empty folder")
    p.add_argument("--case", help="case whose parameters are the C defaults (default: first with rejection); in a "
                                  "scenario mixing observer/controller kinds, also the kinds the folder is for")
    p.add_argument("--prefix", help="C symbol prefix (default: from the scenario name)")
    p.add_argument("--Ts", type=float, help="default sample time [s] (default: sampling.Ts, else 1e-4)")
    p.add_argument("--real", choices=("double", "float"), default="double",
                   help="C type of the API and its arithmetic (float: single-precision drives; default double)")
    p.add_argument("--fal", choices=("specialised", "generic"), default="specialised",
                   help="fal's gain: pow-free for a = 1/3 and a = 1 (specialised, default) or pow with the run-time a")
    p.set_defaults(func=run)


def run(args):
    sc = scen.load(args.scenario)
    from ..codegen import generate

    info = generate(sc, args.out, force=args.force, prefix=args.prefix, default_case=args.case, Ts=args.Ts,
                    real=args.real, fal=args.fal)
    spec = ", ".join("1" if a == 1 else "1/3" for a in info["specialised"]) or "none"
    what = (f"observer kind {info['observer_kind']}, controller kind {info['controller_kind']} (CasADi kernels)"
            if "observer_kind" in info else f"fal {info['fal']} (pow-free for a = {spec})")
    print(f"wrote {args.out}: prefix {info['prefix']}, default case {info['default_case']}, Ts = {info['Ts']:g} s, "
          f"{info['real']}, {what}")
    for name in info["files"]:
        print(f"  {name}")
    for name in info["casadi"]:
        print(f"  casadi/{name}")
    print(f"build: make -C {args.out}")
    return 0
