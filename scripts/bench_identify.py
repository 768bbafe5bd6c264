"""Benchmark and Monte Carlo of ``frictionlab identify`` on synthetic three-experiment data.

    python scripts/bench_identify.py                       # one fit per truth: wall time, iterations
    python scripts/bench_identify.py --datasets 50         # Monte Carlo: median errors, coverage
    python scripts/bench_identify.py --counts 4096 --datasets 5 --start-at-truth   # what a 2^12 encoder can see
    python scripts/bench_identify.py --summarise rows.json more.json   # re-read stored rows, no fit
    python scripts/bench_identify.py --truth paper --threads 1,2,1,2   # fit threads side by side, each data set
    PYTHONPATH=src:tests python scripts/bench_identify.py --generator scipy --noise measured --datasets 3
        # logs of the tests' independent generator (tests/ident_generator.py; its axis m = 0.0023)

Truths: the paper's axis with sigma2 = 0.005, and Olsson et al. 1998, Table 2. 1 kHz, torque noise
0.5 % of Fs (in the applied, logged torque), data sets differ by the noise seed.
"""

import argparse
import json
import time

import numpy as np

from frictionlab.errors import ConfigError
from frictionlab.ident.experiments import TORQUE_NOISE_FRACTION, Setup, make_experiment
from frictionlab.ident.identify import TORQUE_NOISE, identify
from frictionlab.ident.params import PARAM_NAMES, parse_fix, plant_vector
from frictionlab.model.friction import LuGre
from frictionlab.model.plant import Plant

TRUTHS = {
    "paper": Plant(m=0.0025, friction=LuGre(sigma0=280.0, sigma1=1.0, sigma2=0.005, Fc=0.22, Fs=0.39, vs=0.1)),
    "olsson": Plant(m=0.0023, friction=LuGre(sigma0=260.0, sigma1=0.6, sigma2=0.0176, Fc=0.28, Fs=0.33, vs=0.01)),
}
KINDS = ("stribeck", "presliding", "excitation")
TARGET = {"m": 0.02, "Fc": 0.02, "Fs": 0.02, "sigma2": 0.02, "sigma0": 0.10, "vs": 0.10, "sigma1": None}


def scipy_truth(name):
    """The tests' second generator (tests/ident_generator.py, on PYTHONPATH) and its axis for
    ``name``: the issue's (m = 0.0023, the paper's LuGre with sigma2 = 0.005) or Olsson's."""
    try:
        import ident_generator as G
    except ImportError:
        raise SystemExit("--generator scipy needs tests/ on PYTHONPATH (PYTHONPATH=src:tests)") from None
    return G, {"paper": G.ISSUE_AXIS, "olsson": G.OLSSON_AXIS}[name]


def one_scipy(name, seed, counts, Ts, noise, fixed=None, noise_frac=0.005, **identify_kw):
    G, axis = scipy_truth(name)
    logs = G.logs(axis, noise=noise, counts=counts, seed=seed, Ts=Ts, noise_frac=noise_frac)
    return identify(logs, m_ref=axis.m, fixed=fixed, **identify_kw)


def one(plant, seed, counts, Ts, fixed=None, start_at_truth=False, torque_noise="applied", fit_options=None):
    setup = Setup(Ts=Ts, encoder_counts=counts, torque_noise_std=TORQUE_NOISE_FRACTION * plant.friction.Fs)
    runs = [make_experiment(plant, k, setup, seed=seed, states=start_at_truth) for k in KINDS]
    logs = [lg for lg, _ in runs]
    if not start_at_truth:
        return identify(logs, m_ref=plant.m, fixed=fixed, torque_noise=torque_noise, fit_options=fit_options)
    # Local identifiability at the truth: no fit, the information at the true parameters and
    # node states (what the data can see, whether or not a fit from the data's own starts
    # converges); its estimates are the truth, so only the intervals and flags mean anything.
    p_true = dict(zip(PARAM_NAMES, plant_vector(plant)))
    return identify(logs, m_ref=plant.m, fixed=fixed, fit_options={"optimise": False},
                    start=(p_true, [truth["states"] for _, truth in runs]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--truth", choices=[*TRUTHS, "both"], default="both")
    ap.add_argument("--datasets", type=int, default=1, help="data sets per truth (seeds 0..N-1)")
    ap.add_argument("--counts", type=int, default=65536, help="encoder counts per revolution")
    ap.add_argument("--Ts", type=float, default=1e-3)
    ap.add_argument("--seed0", type=int, default=0, help="first seed")
    ap.add_argument("--seeds", help="comma-separated seeds instead of --seed0/--datasets (a re-run of some)")
    ap.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE", help="as identify --fix")
    ap.add_argument("--start-at-truth", action="store_true",
                    help="no fit: the intervals of the information at the true parameters and states "
                         "(local identifiability at the truth)")
    ap.add_argument("--summarise", nargs="+", metavar="ROWS.json", help="only summarise stored rows (no fit)")
    ap.add_argument("--json", help="write per-data-set rows to this JSON file")
    ap.add_argument("--generator", choices=("experiment", "scipy"), default="experiment",
                    help="frictionlab experiment's three logs, or the tests' independent scipy generator "
                         "(constant velocities under a PID, ramps + 5 Hz sine, multi-sine)")
    ap.add_argument("--noise", choices=("applied", "measured"), default="measured",
                    help="scipy generator: torque noise in the applied torque, or in its measurement")
    ap.add_argument("--noise-frac", type=float, default=0.005,
                    help="scipy generator: the torque noise's std as a fraction of Fs (default 0.005)")
    ap.add_argument("--torque-noise", choices=TORQUE_NOISE, default="applied",
                    help="identify's model of the logged torque (as identify --torque-noise)")
    ap.add_argument("--threads", default="1", metavar="N[,N...]",
                    help="the fit's threads (identify --threads); several: each data set is fitted once per count, "
                         "in turn, and its row gets every fit's wall time, side by side in one run")
    a = ap.parse_args(argv)
    threads = [int(x) for x in a.threads.split(",")]
    if a.summarise:
        # A data set (truth, counts, start, seed) stored twice counts once: the later file's row.
        keyed = {(r["truth"], r["counts"], r.get("start_at_truth", False), r["seed"]): r
                 for f in a.summarise for r in json.load(open(f))}
        rows = list(keyed.values())
        groups = dict.fromkeys((r["truth"], r["counts"], r.get("start_at_truth", False)) for r in rows)
        for name, counts, at_truth in groups:
            summarise([r for r in rows if (r["truth"], r["counts"], r.get("start_at_truth", False)) ==
                       (name, counts, at_truth)], name, counts)
        return 0
    truths = list(TRUTHS) if a.truth == "both" else [a.truth]
    rows = []
    for name in truths:
        plant = TRUTHS[name]
        truth = dict(zip(PARAM_NAMES, plant_vector(plant)))
        label = name
        if a.generator == "scipy":
            truth = scipy_truth(name)[1].params()
            label = f"{name}-scipy-{a.noise}" + ("" if a.noise_frac == 0.005 else f"-{100 * a.noise_frac:g}%")
        seeds = [int(x) for x in a.seeds.split(",")] if a.seeds else range(a.seed0, a.seed0 + a.datasets)
        for seed in seeds:
            t0 = time.perf_counter()
            try:
                outs = [one_scipy(name, seed, a.counts, a.Ts, a.noise, parse_fix(a.fix), a.noise_frac,
                                  torque_noise=a.torque_noise, fit_options={"threads": th}) if a.generator == "scipy"
                        else one(plant, seed, a.counts, a.Ts, parse_fix(a.fix), a.start_at_truth, a.torque_noise,
                                 {"threads": th}) for th in threads]
                out = outs[0]
            except ConfigError as exc:          # a fit that does not converge is a row, not a crash
                print(f"{label:<7} seed {seed:<3} failed: {exc}", flush=True)
                rows.append({"truth": label, "seed": seed, "counts": a.counts, "failed": str(exc),
                             "start_at_truth": a.start_at_truth})
                _store(rows, a.json)
                continue
            tn = out.get("torque_noise", {})
            row = {"truth": label, "seed": seed, "counts": a.counts, "start_at_truth": a.start_at_truth,
                   "torque_noise": a.torque_noise, "torque_noise_std_Nm": tn.get("std_Nm"),
                   "iterations": out["iterations"], "fit_wall_s": out["fit_wall_s"],
                   "total_wall_s": time.perf_counter() - t0, "status": out["status"], "continuity": out["continuity"]}
            if len(threads) > 1:
                row["fit_wall_s_by_threads"] = {str(th): o["fit_wall_s"] for th, o in zip(threads, outs)}
                row["same_estimate_by_threads"] = all(o["params"] == out["params"] for o in outs)
                print(f"{label:<7} seed {seed:<3} fit wall by threads: " + ", ".join(
                    f"{th}: {o['fit_wall_s']:.1f} s ({out['fit_wall_s'] / o['fit_wall_s']:.2f}x)"
                    for th, o in zip(threads, outs)) + f"; the same estimate: {row['same_estimate_by_threads']}",
                      flush=True)
            for k in PARAM_NAMES:
                e = out["params"][k]
                lo, hi = e["ci95_low"], e["ci95_high"]
                row[k] = {"rel_err": e["estimate"] / truth[k] - 1, "identifiable": e["identifiable"],
                          "covered": bool(lo <= truth[k] <= (np.inf if hi is None else hi)),
                          "rel_half_width": None if e["std"] is None else 1.96 * e["std"] / e["estimate"]}
            rows.append(row)
            # Per data set: error, and "in" when the 95 % interval holds the truth ("n.i.": flagged).
            print(f"{label:<7} seed {seed:<3} {out['iterations']:>4} it  fit {out['fit_wall_s']:6.1f} s  "
                  f"{out['continuity']:<9} "
                  + "  ".join(f"{k} {100 * row[k]['rel_err']:+.2e}%"
                              f"{'' if row[k]['identifiable'] else ' n.i.'}{' in' if row[k]['covered'] else ' out'}"
                              for k in PARAM_NAMES)
                  + ("" if tn.get("std_Nm") is None else f"  s_u {tn['std_Nm']:.3g} N·m"), flush=True)
            _store(rows, a.json)
        summarise([r for r in rows if r["truth"] == label], label, a.counts)
    return 0


def _store(rows, path):
    """Rewritten after every data set: a long run interrupted keeps its rows."""
    if path:
        with open(path, "w") as fh:
            json.dump(rows, fh, indent=1)


def summarise(rows, name, counts):
    failed = [r for r in rows if "failed" in r]
    rows = [r for r in rows if "failed" not in r]
    n = len(rows)
    at_truth = " (started at the truth)" if any(r.get("start_at_truth") for r in rows + failed) else ""
    print(f"\n{name}: {n + len(failed)} data set(s){at_truth}, {counts} counts; {len(failed)} did not converge")
    if not rows:
        return
    if at_truth:
        print("  no fit: the errors (0) and the coverage (100 %) hold by construction; the half-widths and "
              "the identifiable column are the information's at the truth, after the data checks")
    print(f"  fit wall median {np.median([r['fit_wall_s'] for r in rows]):.1f} s, "
          f"iterations median {np.median([r['iterations'] for r in rows]):.0f}")
    cont = [r.get("continuity", "penalised") for r in rows]
    print(f"  continuity exact in {cont.count('exact')} of {n}"
          + "".join(f", {c} in {cont.count(c)}" for c in ("one-step", "penalised") if c in cont))
    # Coverage counts the data sets where the parameter is flagged identifiable: a flagged one
    # claims no interval (an unbounded one covers anything).
    print(f"  {'param':<8}{'median |rel err|':>18}{'target':>9}{'CI covers truth (of identifiable)':>35}"
          f"{'median CI half-width':>22}{'identifiable':>14}")
    for k in PARAM_NAMES:
        med = float(np.median([abs(r[k]["rel_err"]) for r in rows]))
        ident = [r for r in rows if r[k]["identifiable"]]
        cov = (f"{100 * np.mean([r[k]['covered'] for r in ident]):.0f}% ({sum(r[k]['covered'] for r in ident)}"
               f"/{len(ident)})" if ident else "- (0 identifiable)")
        idf = len(ident) / n
        hw = [r[k]["rel_half_width"] for r in ident if r[k]["rel_half_width"] is not None]
        hw_s = f"{100 * np.median(hw):.3g}%" if hw else "-"
        tgt = "-" if TARGET[k] is None else f"{100 * TARGET[k]:.0f}%"
        print(f"  {k:<8}{100 * med:>17.3g}%{tgt:>9}{cov:>35}{hw_s:>22}{100 * idf:>13.0f}%")
    for kind in ("exact", "one-step", "penalised"):
        sub = [r for r in rows if r.get("continuity", "penalised") == kind]
        if sub and len(sub) < n:
            print(f"  {kind} continuity only ({len(sub)}): CI covers truth (of identifiable) "
                  + ", ".join(f"{k} {sum(r[k]['covered'] for r in sub if r[k]['identifiable'])}/"
                              f"{sum(r[k]['identifiable'] for r in sub)}" for k in PARAM_NAMES)
                  + "; median |rel err| "
                  + ", ".join(f"{k} {100 * np.median([abs(r[k]['rel_err']) for r in sub]):.2g}%" for k in PARAM_NAMES))
    flagged_ok = all((not r["sigma1"]["identifiable"]) == (r["sigma1"]["rel_half_width"] is None or
                                                          r["sigma1"]["rel_half_width"] > 1.0) for r in rows)
    print(f"  sigma1 flagged exactly when its interval exceeds +-100 %: {flagged_ok}")


if __name__ == "__main__":
    raise SystemExit(main())
