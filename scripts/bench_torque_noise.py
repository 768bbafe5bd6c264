"""Consistency of the two torque-noise models where the fit converges: a Monte Carlo on short logs.

    PYTHONPATH=src:tests python scripts/bench_torque_noise.py --datasets 10 --noise-frac 0.01

Each data set is one 0.6 s multi-sine log of the tests' scipy generator (tests/ident_generator.py,
the issue's axis) whose logged torque is the applied one plus white noise (``--noise measured``)
or the applied torque itself (``--noise applied``). m, σ2, Fc, Fs are fitted from the truth and
the true states (σ0, σ1, vs held: the log does not see them), by the applied-torque model and by
the errors-in-variables one (ident/torque_noise.py). Printed: per model, the median |relative
error|, how often the 95 % interval holds the truth, and the estimated sensor noise std.
"""

import argparse
import math

import numpy as np

from frictionlab.ident.fit import fit
from frictionlab.ident.torque_noise import fit_measured
from frictionlab.ident.uncertainty import uncertainty

HELD = ("sigma0", "sigma1", "vs")


def one(G, seed, noise, frac, measured):
    a = G.ISSUE_AXIS
    lg, X, _ = G.simulate(a, "multisine", T=0.6, noise=noise, noise_frac=frac, seed=seed)
    p = a.params()
    kw = dict(fixed={k: p[k] for k in HELD}, states=[X])
    res = fit_measured([lg], p, **kw) if measured else fit([lg], p, **kw)
    u = uncertainty(res)["params"]
    row = {k: {"rel_err": res.params[k] / p[k] - 1,
               "covered": bool(u[k]["ci95_low"] <= p[k] <= (math.inf if u[k]["ci95_high"] is None else u[k]["ci95_high"]))}
           for k in res.free}
    vc = res.jac.get("vce")
    row["s_u"] = vc["s_u"] if vc else None
    row["continuity"] = res.continuity
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", type=int, default=10)
    ap.add_argument("--noise", choices=("measured", "applied"), default="measured")
    ap.add_argument("--noise-frac", type=float, default=0.01, help="torque noise std as a fraction of Fs")
    a = ap.parse_args(argv)
    try:
        import ident_generator as G
    except ImportError:
        raise SystemExit("needs tests/ on PYTHONPATH (PYTHONPATH=src:tests)") from None
    true_su = a.noise_frac * G.ISSUE_AXIS.Fs
    print(f"{a.datasets} data set(s), {a.noise} torque noise {100 * a.noise_frac:g} % of Fs ({true_su:.3g} N·m)")
    for label, measured in (("applied-torque model", False), ("measured-torque model", True)):
        rows = [one(G, seed, a.noise, a.noise_frac, measured) for seed in range(a.datasets)]
        names = [k for k in rows[0] if isinstance(rows[0][k], dict)]
        print(f"  {label}: continuity exact in {sum(r['continuity'] == 'exact' for r in rows)} of {len(rows)}")
        for k in names:
            med = np.median([abs(r[k]["rel_err"]) for r in rows])
            cov = np.mean([r[k]["covered"] for r in rows])
            print(f"    {k:<7} median |rel err| {100 * med:7.3g} %   95 % interval covers the truth {100 * cov:4.0f} %")
        su = [r["s_u"] for r in rows if r["s_u"] is not None]
        if su:
            print(f"    sensor noise std estimated: median {np.median(su):.3g} N·m ({np.median(su) / true_su:.3f}x the "
                  f"generator's), range {min(su):.3g}-{max(su):.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
