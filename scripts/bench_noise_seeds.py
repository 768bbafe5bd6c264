"""How many noise seeds the sampled objective needs (`frictionlab tune --noise-seeds K`): for each K,
tune the drive case (the paper preset at 1 kHz, a 2^12 encoder, a one-sample delay, 0.1 mrad of
seeded noise, u_max = 1 N·m) and run the tuned gains on fresh seeds (disjoint from the tuning
and the validation seeds). Prints, per K, the tuned objective's RMS, the fresh seeds' mean and
their largest deviation from the objective, the RMS torque rate and the wall time.

    python scripts/bench_noise_seeds.py --seeds 1,2,4,8 --workers 2 [--tune-seed 1]
    python scripts/bench_noise_seeds.py --scenario my_drive.toml --fresh 16 --json k.json
"""

import argparse
import dataclasses
import json

import numpy as np

from frictionlab import scenario
from frictionlab.sampled.loop import simulate_scenario_case
from frictionlab.tuning import tune

DRIVE = ("\n[sampling]\nTs = 1e-3\nencoder_counts = 4096\ndelay = true\nnoise_std = 1e-4\n\n"
         "[actuator]\nu_max = 1.0\n")
#: Fresh seeds start here: beyond the tuning seeds (sampling.seed + K) and validate's held-out ones.
FRESH_OFFSET = 2_000_000


def drive_text(t_end: float | None = None) -> str:
    text = scenario.load("paper").source + DRIVE
    return text if t_end is None else text.replace("t_end = 20.0", f"t_end = {t_end!r}")


def measure(sc, case: str, k: int, *, fresh: int, max_evals: int | None, workers: int, method: str,
            seed: int = 0) -> dict:
    r = tune(sc, case, method=method, noise_seeds=k, max_evals=max_evals, workers=workers, seed=seed)
    tuned = scenario.parse(r.toml)
    rms = [simulate_scenario_case(dataclasses.replace(tuned, sampling=dataclasses.replace(
        tuned.sampling, seed=tuned.sampling.seed + FRESH_OFFSET + i)), tuned.case(case)).metrics["rms_rad"]
           for i in range(fresh)]
    obj = float(np.sqrt(r.objective_after))
    return {"noise_seeds": k, "tune_seed": seed, "status": r.status, "objective_rms_rad": obj,
            "fresh_mean_rms_rad": float(np.mean(rms)),
            "fresh_max_deviation": float(np.max(np.abs(np.array(rms) / obj - 1))), "fresh_rms_rad": rms,
            "torque_rate_Nm_per_s": r.torque_rate_after, "evaluations": r.evaluations, "wall_s": r.wall_s,
            "params": r.after}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", help="a scenario with [sampling] (default: the drive case above)")
    ap.add_argument("--case", default="npd_nl_rej")
    ap.add_argument("--t-end", type=float, help="shorten the drive case's horizon [s]")
    ap.add_argument("--seeds", default="1,2,4,8", help="comma-separated K values")
    ap.add_argument("--fresh", type=int, default=16, help="fresh seeds per tuned gain set")
    ap.add_argument("--max-evals", type=int, help="the tuner's budget (default: tune's)")
    ap.add_argument("--method", default="cmaes")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--tune-seed", type=int, default=0, help="the optimiser's seed (tune --seed)")
    ap.add_argument("--json", help="write the rows to this JSON file")
    a = ap.parse_args(argv)
    sc = scenario.load(a.scenario) if a.scenario else scenario.parse(drive_text(a.t_end))
    rows = []
    print(f"{'K':>3} {'objective':>10} {'fresh mean':>11} {'max dev':>8} {'rate':>8} {'evals':>6} {'wall':>7}")
    for k in (int(s) for s in a.seeds.split(",")):
        r = measure(sc, a.case, k, fresh=a.fresh, max_evals=a.max_evals, workers=a.workers, method=a.method,
                    seed=a.tune_seed)
        rows.append(r)
        print(f"{k:>3} {1e3 * r['objective_rms_rad']:>8.4f}mr {1e3 * r['fresh_mean_rms_rad']:>9.4f}mr "
              f"{100 * r['fresh_max_deviation']:>7.2f}% {r['torque_rate_Nm_per_s']:>8.3g} {r['evaluations']:>6} "
              f"{r['wall_s']:>6.1f}s", flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
