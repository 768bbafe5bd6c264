"""Mutation testing of the numerical core (issue 13): mutmut over model/, observers/,
controllers/, loop/ and scenario.py with the fast test subset of ``[tool.mutmut]`` in
pyproject.toml, and the score net of the equivalent mutants listed in docs/mutation.md.

    python scripts/mutation.py                 # run mutmut (niced), then print the score
    python scripts/mutation.py --results-only  # score of the last run (mutants/ folder)
    python scripts/mutation.py --only 'frictionlab.observers.*'   # one module (mutmut globs)
    python scripts/mutation.py --table         # the issue's hand mutations vs the default suite

Slow (minutes to an hour on 2 cores): never part of the default test run or CI. Run it from the
repository root.
"""

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "mutation.md"
#: A surviving mutant listed in docs/mutation.md as `equivalent: <name>` changes no behaviour.
EQUIVALENT = re.compile(r"`(frictionlab\.[^`\s]+__mutmut_\d+)`")
TARGET = 0.10

#: The issue's table, each mutation (a list of (file, text, replacement)) applied alone to a
#: scratch copy; then hand mutations of loop.parametric.loop_model, the composition itself, which
#: mutmut leaves alone (it skips decorated functions, and loop_model is functools-cached).
TABLE = [
    ("lugre_known: − k·e → + k·e",
     [("src/frictionlab/observers/lugre_known.py", "/ stribeck(fr, v) * zhat - obs.k * e", "/ stribeck(fr, v) * zhat + obs.k * e")]),
    ("eso: + x̂₃ → − x̂₃ in dv̂/dt",
     [("src/frictionlab/observers/eso.py", "u / m + xhat[2] - l2 * g", "u / m - xhat[2] - l2 * g")]),
    ("fal: exponent (a−1) → (a−1)/2", [("src/frictionlab/observers/fal.py", "fmax(ca.fabs(e), eps) ** (a - 1)",
                                        "fmax(ca.fabs(e), eps) ** ((a - 1) / 2)")]),
    ("result: RMS over T → over (N+1)·dt",
     [("src/frictionlab/loop/result.py", "T = t[-1] - t[0]", "T = t.size * (t[1] - t[0])")]),
    ("pd: sign of the feedforward m·ẍ_r",
     [("src/frictionlab/controllers/pd.py", "return ff * m * ar +", "return -ff * m * ar +")]),
    ("scenario: observers and controllers no longer default m to the plant's",
     [("src/frictionlab/scenario.py", '                                defaults={"m": plant.m})\n', "                                )\n"),
      ("src/frictionlab/scenario.py", '                                  defaults={"m": plant.m}, skip=("rejection",))',
       '                                  skip=("rejection",))')]),
    ("parametric (hand): the torque limit dropped",
     [("src/frictionlab/loop/parametric.py", "    if saturates:\n        u_cmd = saturate(", "    if False:\n        u_cmd = saturate(")]),
    ("parametric (hand): observer fed the commanded, not the applied torque",
     [("src/frictionlab/loop/parametric.py", "eso_rhs(xo, xp[0], u, po)", "eso_rhs(xo, xp[0], u_cmd, po)")]),
    ("parametric (hand): controller reads the true velocity instead of v̂",
     [("src/frictionlab/loop/parametric.py", "        est = xo\n", "        est = ca.vertcat(xo[0], xp[1], xo[2])\n")]),
    ("parametric (hand): δ̂ scaled by Fs instead of Fs/m (accuracy only)",
     [("src/frictionlab/loop/parametric.py", "scale += [1.0, 1.0, friction.Fs / plant.m]", "scale += [1.0, 1.0, friction.Fs]")]),
    # Issue 23: hand mutations of the packages added since, that survived the suite before
    # tests/test_caught_mutations.py.
    ("uncertainty (issue 23): covariance not scaled by the residual variance s²",
     [("src/frictionlab/ident/uncertainty.py", "    C = s2 * Cth\n", "    C = Cth\n")]),
    ("checks (issue 23): presliding resonance in rad/s, not Hz",
     [("src/frictionlab/ident/checks.py", 'fr = math.sqrt(p["sigma0"] / p["m"]) / (2 * math.pi)',
       'fr = math.sqrt(p["sigma0"] / p["m"])')]),
    ("validate (issue 23): held-out draws seeded like the training draws",
     [("src/frictionlab/tuning/validate.py", "plant_draws(sc.plant, draws, seed + HELD_OUT_OFFSET)",
       "plant_draws(sc.plant, draws, seed)")]),
    ("report (issue 23): compare's held-out draws seeded like the training draws",
     [("src/frictionlab/tuning/report.py", "plant_draws(sc.plant, draws, seed + HELD_OUT_OFFSET)",
       "plant_draws(sc.plant, draws, seed)")]),
    ("store (issue 23): rows whose run_id is stored are written again",
     [("src/frictionlab/studies/sweep/store.py", 'new = [r for r in rows if r["run_id"] not in self._done]',
       "new = list(rows)")]),
]


def module_of(name: str) -> str:
    """frictionlab.observers.eso.x_eso_rhs__mutmut_3 -> frictionlab.observers.eso"""
    return name.split(".x_")[0].split(".xǁ")[0]


def results() -> dict[str, str]:
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    return dict(line.strip().rsplit(": ", 1) for line in out.splitlines() if line.strip() and ": " in line)


def equivalent_names() -> set[str]:
    text = DOC.read_text() if DOC.is_file() else ""
    section = text.split("## Equivalent survivors", 1)[-1] if "## Equivalent survivors" in text else ""
    return set(EQUIVALENT.findall(section.split("\n## ", 1)[0]))


def score(status: dict[str, str], equivalent: set[str]) -> dict:
    """Per module and in total: killed, surviving (survived or not covered, timeouts count as
    killed), equivalent, and the share of non-equivalent mutants that survive."""
    per = defaultdict(Counter)
    for name, st in status.items():
        mod = module_of(name)
        if st in ("killed", "timeout", "segfault", "caught by type check"):
            per[mod]["killed"] += 1
        elif name in equivalent:
            per[mod]["equivalent"] += 1
        elif st in ("survived", "no tests", "suspicious"):
            per[mod]["surviving"] += 1
        else:
            per[mod]["unchecked"] += 1
    total = sum(per.values(), Counter())
    return {"modules": dict(per), "total": total}


def print_score(sc: dict) -> float:
    print(f"{'module':<36}{'killed':>8}{'surv.':>7}{'equiv.':>8}{'unchk.':>8}{'surviving':>11}")
    rows = list(sorted(sc["modules"].items())) + [("TOTAL", sc["total"])]
    share = 0.0
    for mod, c in rows:
        live = c["killed"] + c["surviving"]
        share = c["surviving"] / live if live else 0.0
        print(f"{mod:<36}{c['killed']:>8}{c['surviving']:>7}{c['equivalent']:>8}{c['unchecked']:>8}{100 * share:>10.1f}%")
    t = sc["total"]
    print(f"surviving non-equivalent mutants: {t['surviving']} of {t['killed'] + t['surviving']} "
          f"({100 * share:.1f} %; target <= {100 * TARGET:.0f} %)")
    return share


def sample_names(status: dict[str, str], k: int, seed: int) -> list[str]:
    """k unchecked mutants drawn per module in proportion to its unchecked count, plus every
    survivor (to re-test it against the current tests)."""
    import random

    rng = random.Random(seed)
    pool = defaultdict(list)
    for name, st in sorted(status.items()):
        if st == "not checked":
            pool[module_of(name)].append(name)
    total = sum(len(v) for v in pool.values())
    chosen = []
    for mod, names in sorted(pool.items()):
        chosen += rng.sample(names, min(len(names), max(1, round(k * len(names) / total))))
    return chosen + sorted(n for n, st in status.items() if st in ("survived", "no tests", "suspicious"))


def run_table(pytest_args: list[str], rows: list[str] = ()) -> int:
    """Apply each table mutation alone to a scratch copy of the tree; the default suite must fail.
    ``rows``: substrings of the row names to run (all rows when empty)."""
    failures = 0
    for what, edits in TABLE:
        if rows and not any(r in what for r in rows):
            continue
        with tempfile.TemporaryDirectory(prefix="mut_table_") as tmp:
            dst = Path(tmp) / "tree"
            shutil.copytree(ROOT, dst, ignore=shutil.ignore_patterns("mutants", ".git", "results", "__pycache__",
                                                                      ".hypothesis", "*.egg-info"))
            missing = []
            for path, old, new in edits:
                f = dst / path
                text = f.read_text()
                if text.count(old) != 1:
                    missing.append(path)
                    continue
                f.write_text(text.replace(old, new))
            if missing:
                print(f"{what}: pattern not found once in {missing}; the table needs updating", flush=True)
                failures += 1
                continue
            env = {**os.environ, "PYTHONPATH": str(dst / "src")}
            r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *pytest_args],
                               cwd=dst, env=env, capture_output=True, text=True)
            failed = sorted(set(re.findall(r"^FAILED (\S+?)(?: - |$)", r.stdout, re.M)))
            summary = (r.stdout.strip().splitlines() or ["?"])[-1]
            failures += r.returncode == 0
            print(f"{what}: {'caught' if r.returncode != 0 else 'SURVIVES'} ({summary})", flush=True)
            for name in failed:
                print(f"    {name}", flush=True)
    return 1 if failures else 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results-only", action="store_true", help="do not run mutmut; score the last run")
    p.add_argument("--only", nargs="*", default=[], help="mutant name globs passed to `mutmut run`")
    p.add_argument("--max-children", type=int, default=None, help="parallel mutmut workers (default: cores)")
    p.add_argument("--sample", type=int, default=0, metavar="K",
                   help="run K mutants drawn at random (stratified by module) from those not yet checked, "
                        "plus every survivor of the last run; needs mutants/ from an earlier (partial) run")
    p.add_argument("--seed", type=int, default=0, help="seed of --sample")
    p.add_argument("--table", action="store_true", help="check the issue's hand mutations against the default suite")
    p.add_argument("--pytest-args", nargs="*", default=[], help="extra pytest arguments for --table (e.g. -x)")
    p.add_argument("--row", action="append", default=[], metavar="TEXT",
                   help="--table: only the rows whose name contains TEXT (repeatable)")
    args = p.parse_args(argv)
    if args.table:
        return run_table(args.pytest_args, args.row)
    only = list(args.only)
    if args.sample:
        only = sample_names(results(), args.sample, args.seed)
        print(f"running {len(only)} mutants: {args.sample} sampled (seed {args.seed}) + the last run's survivors")
    if not args.results_only:
        cmd = ["nice", sys.executable, "-m", "mutmut", "run", *only]
        if args.max_children:
            cmd[4:4] = ["--max-children", str(args.max_children)]
        subprocess.run(cmd, cwd=ROOT, check=False)
    status = results()
    if only:
        import fnmatch

        status = {k: v for k, v in status.items() if any(fnmatch.fnmatch(k, g) for g in only)}
    share = print_score(score(status, equivalent_names()))
    return 0 if share <= TARGET else 1


if __name__ == "__main__":
    sys.exit(main())
