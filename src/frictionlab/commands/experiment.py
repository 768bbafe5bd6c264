"""``frictionlab experiment SCENARIO --kind stribeck|presliding|excitation --out LOG.csv``:
a synthetic identification experiment on the scenario's plant, and its truth sidecar."""

from pathlib import Path

from .. import scenario as scen
from ..errors import ConfigError


def register(sub):
    p = sub.add_parser("experiment", help="write a synthetic identification log (t, y, u) from a scenario's plant")
    p.add_argument("scenario", help="preset name or path to a scenario .toml (its [sampling] sets Ts, encoder, noise)")
    p.add_argument("--kind", required=True, help="stribeck | presliding | excitation")
    p.add_argument("--out", type=Path, required=True, help="log CSV to write; LOG.truth.json is written beside it")
    p.add_argument("--seed", type=int, default=0, help="seed of the position and torque noise (default 0)")
    p.add_argument("--torque-noise", type=float, default=None,
                   help="torque noise std as a fraction of Fs (default 0.005: 0.5 %% of Fs)")
    p.set_defaults(func=run)


def run(args):
    from ..ident.experiments import TORQUE_NOISE_FRACTION, Setup, make_experiment, truth_path, write_truth
    from ..ident.logs import KINDS, write_log

    if args.kind not in KINDS:
        raise ConfigError(f"--kind = {args.kind!r} is invalid: must be one of {list(KINDS)}")
    sc = scen.load(args.scenario)
    frac = TORQUE_NOISE_FRACTION if args.torque_noise is None else args.torque_noise
    if not (frac >= 0 and frac < 1):
        raise ConfigError(f"--torque-noise = {frac!r} is invalid: must be a fraction of Fs in [0, 1)")
    s = sc.sampling
    # Without [sampling]: the accuracy targets' setting, 1 kHz and a 2^16-count encoder.
    setup = Setup(Ts=s.Ts if s else 1e-3, encoder_counts=s.encoder_counts if s else 65536,
                  noise_std=s.noise_std if s else 0.0, torque_noise_std=frac * sc.plant.friction.Fs)
    log, truth = make_experiment(sc.plant, args.kind, setup, seed=args.seed, name=str(args.out))
    truth["scenario"] = sc.name
    write_log(log, args.out)
    write_truth(truth, args.out)
    print(f"wrote {args.out}: {args.kind}, {len(log.t)} samples at Ts = {setup.Ts:g} s, "
          f"encoder {setup.encoder_counts} counts, torque noise {setup.torque_noise_std:.3g} N·m; "
          f"truth in {truth_path(args.out)}")
    return 0
