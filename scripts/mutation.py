"""Mutation testing (issues 13 and 23): mutmut over the numerical core (model/, observers/,
controllers/, loop/, scenario.py) with the fast test subset of ``[tool.mutmut]`` in
pyproject.toml, over each package added since (ident/, tuning/, studies/sweep/, sampled/, ocp/,
codegen/: ``PACKAGES``, each in its own scratch tree), and the score net of the equivalent
mutants listed in docs/mutation.md.

    python scripts/mutation.py                 # run mutmut (niced), then print the score
    python scripts/mutation.py --results-only  # score of the last run (mutants/ folder)
    python scripts/mutation.py --only 'frictionlab.observers.*'   # one module (mutmut globs)
    python scripts/mutation.py --package ocp --sample 60 --seed 0 --max-children 1
                                               # a seeded sample of one package, 95 % bound
    python scripts/mutation.py --table         # the hand mutations vs the default suite

Slow (minutes to an hour on 2 cores): never part of the default test run or CI. Run it from the
repository root.
"""

import argparse
import json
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
     [("src/frictionlab/observers/lugre_known.py", "bristle_rate(fr, zhat, v) - obs.k * e", "bristle_rate(fr, zhat, v) + obs.k * e")]),
    ("eso: + x̂₃ → − x̂₃ in dv̂/dt",
     [("src/frictionlab/observers/eso.py", "u / m + xhat[2] - l2 * g", "u / m - xhat[2] - l2 * g")]),
    ("fal: exponent (a−1) → (a−1)/2", [("src/frictionlab/observers/fal.py", "fmax(ca.fabs(e), eps) ** (a - 1)",
                                        "fmax(ca.fabs(e), eps) ** ((a - 1) / 2)")]),
    ("result: RMS over T → over (N+1)·dt",
     [("src/frictionlab/loop/result.py", "T = t[-1] - t[0]", "T = t.size * (t[1] - t[0])")]),
    ("pd: sign of the feedforward m·ẍ_r",
     [("src/frictionlab/controllers/pd.py", "return ff * m * ar +", "return -ff * m * ar +")]),
    ("scenario: observers and controllers no longer default m to the plant's",
     [("src/frictionlab/scenario.py", 'return {"m": plant.m, **{f.name', "return {**{f.name")]),
    ("parametric (hand): the torque limit dropped",
     [("src/frictionlab/loop/parametric.py", "    if saturates:\n        u_cmd = saturate(", "    if False:\n        u_cmd = saturate(")]),
    ("parametric (hand): observer fed the commanded, not the applied torque",
     [("src/frictionlab/loop/parametric.py", "obs.rhs(xo, y, u, po, sig)", "obs.rhs(xo, y, u_cmd, po, sig)")]),
    ("parametric (hand): controller reads the true velocity instead of v̂",
     [("src/frictionlab/loop/parametric.py", "est = ca.vertcat(xh, vh, Fh)", "est = ca.vertcat(xh, xp[1], Fh)")]),
    ("parametric (hand): δ̂ scaled by Fs instead of Fs/m (accuracy only)",
     [("src/frictionlab/observers/eso.py", "disturbance_scale = plant.friction.Fs / plant.m if", "disturbance_scale = plant.friction.Fs if")]),
    # Issue 23: hand mutations of the packages added since, that survived the suite before
    # tests/test_caught_mutations.py.
    ("uncertainty (issue 23): covariance not scaled by the residual variance s²",
     [("src/frictionlab/ident/uncertainty.py", "    C = s2 * Cth\n", "    C = Cth\n")]),
    ("checks (issue 23): presliding resonance in rad/s, not Hz",
     [("src/frictionlab/ident/checks.py", 'fr = evidence.get("resonance_hz") or math.sqrt(p["sigma0"] / p["m"]) / (2 * math.pi)',
       'fr = evidence.get("resonance_hz") or math.sqrt(p["sigma0"] / p["m"])')]),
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


#: The packages added after the core (issue 23): per package, what mutmut mutates and the fast
#: tests that cover it. Each runs in its own scratch copy (``--package``), so its "stats" run
#: (mutmut's one traced pass over the selected tests) is that package's tests, not the suite's.
PACKAGES = {
    "sweep": (["src/frictionlab/studies/sweep/*"],
              ["tests/test_sweep.py", "tests/test_sweep_parallel.py", "tests/test_sweep_store.py",
               "tests/test_divergence.py", "tests/test_sensitivity.py", "tests/test_sweep_paths.py",
               "tests/test_caught_mutations.py",
               "tests/test_caught_mutations_kinds.py"]),
    "ident": (["src/frictionlab/ident/*"],
              ["tests/test_ident.py", "tests/test_ident_logs.py", "tests/test_ident_generator.py",
               "tests/test_ident_pipeline.py", "tests/test_ident_torque_noise.py", "tests/test_ident_paths.py",
               "tests/test_caught_mutations.py"]),
    "tuning": (["src/frictionlab/tuning/*"],
               ["tests/test_tune.py", "tests/test_tune_noise.py", "tests/test_tune_outcome.py",
                "tests/test_tune_sampled.py", "tests/test_tune_hybrid.py", "tests/test_tuning_paths.py",
                "tests/test_caught_mutations.py"]),
    "sampled": (["src/frictionlab/sampled/*"],
                ["tests/test_sampled.py", "tests/test_sampled_parametric.py", "tests/test_sampled_plant_step.py",
                 "tests/test_sampled_study.py", "tests/test_torque_rate.py", "tests/test_sampled_kinds.py",
                 "tests/test_compensators.py"]),
    "ocp": (["src/frictionlab/ocp/*"], ["tests/test_ocp.py", "tests/test_ocp_ladder.py", "tests/test_ocp_paths.py",
                                        "tests/test_caught_mutations.py"]),
    "codegen": (["src/frictionlab/codegen/*"],
                ["tests/test_codegen.py", "tests/test_codegen_fal.py", "tests/test_codegen_limits.py",
                 "tests/test_codegen_kinds.py", "tests/test_codegen_paths.py", "tests/test_caught_mutations.py",
                 "tests/test_caught_mutations_kinds.py"]),
}
#: Matches no mutant: ``mutmut run`` then generates the mutants and collects the stats, and stops.
NO_MUTANT = "no.such.module.x_none__mutmut_0"


def package_tree(name: str, workdir: Path) -> Path:
    """A scratch copy of the tree whose [tool.mutmut] mutates package ``name`` with its tests."""
    import tomllib

    mutate, tests = PACKAGES[name]
    dst = workdir / name
    if not dst.is_dir():
        shutil.copytree(ROOT, dst, ignore=shutil.ignore_patterns("mutants", ".git", "results", "__pycache__",
                                                                  ".hypothesis", "*.egg-info", "build"))
    # the current tests (a rerun re-tests named mutants against tests added since)
    shutil.copytree(ROOT / "tests", dst / "tests", dirs_exist_ok=True, ignore=shutil.ignore_patterns("__pycache__"))
    text = (ROOT / "pyproject.toml").read_text()
    head, tail = text.split("[tool.mutmut]", 1)
    rest = tail.split("\n[", 1)[1] if "\n[" in tail else ""
    cfg = tomllib.loads("[tool.mutmut]" + tail.split("\n[", 1)[0])["tool"]["mutmut"]
    cfg |= {"only_mutate": mutate, "pytest_add_cli_args_test_selection": tests,
            # mutmut runs the tests in mutants/, a copy of src/, tests/ and also_copy only: the
            # kinds' codegen tests import the user example's observer from examples/, and some
            # tests read the docs and the README they check (the worked example, the snippets)
            "also_copy": sorted(set(cfg.get("also_copy", [])) | {"examples/", "docs/", "README.md"})}
    lines = ["[tool.mutmut]"] + [f"{k} = {json.dumps(v, ensure_ascii=False)}" for k, v in cfg.items()]
    (dst / "pyproject.toml").write_text(head + "\n".join(lines) + "\n" + ("\n[" + rest if rest else ""))
    return dst


def mutmut(tree: Path, *args: str, check: bool = False) -> subprocess.CompletedProcess:
    # Subprocesses the tests start (the CLI, sweep workers) import the mutated tree too.
    src = tree / "mutants" / "src"
    # The folder must exist when mutmut starts: Python caches a sys.path entry that does not exist
    # yet as "nothing here" (sys.path_importer_cache), so mutmut's own sys.path.insert of the same
    # folder, once it has copied the tree there, would be skipped, and the first run of a fresh tree
    # would import frictionlab from wherever else it is installed (an editable install's src/).
    src.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(src)}
    return subprocess.run(["nice", sys.executable, "-m", "mutmut", *args], cwd=tree, env=env, check=check)


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) two-sided interval of a binomial proportion, k of n."""
    import scipy.stats as st

    if n == 0:
        return 0.0, 1.0
    ci = st.binomtest(k, n).proportion_ci(confidence_level=level, method="exact")
    return float(ci.low), float(ci.high)


def draw(names, k: int, seed: int) -> list[str]:
    """A seeded simple random sample of k of ``names`` (all of them when k = 0 or k >= their number)."""
    import random

    names = sorted(names)
    return names if not k or k >= len(names) else sorted(random.Random(seed).sample(names, k))


def run_package(name: str, k: int, seed: int, max_children: int, workdir: Path, retest_timeouts: bool = False) -> dict:
    """mutmut over a seeded simple random sample of k of package ``name``'s mutants (all when
    k = 0 or k >= their number) in a scratch tree; returns {mutant: status} of the sample.
    ``retest_timeouts``: run the sample's timeouts again too (a hang of the harness, not of the
    mutant, would otherwise stay counted as a kill)."""
    tree = package_tree(name, workdir)
    if not (tree / "mutants").is_dir() or not results(tree):
        mutmut(tree, "run", "--max-children", "1", NO_MUTANT)       # generate + stats; the filter then stops it
    status = results(tree)
    chosen = draw(status, k, seed)
    # survivors of an earlier run are re-tested against the current tests
    again = ("not checked", "survived", "no tests", "suspicious") + (("timeout",) if retest_timeouts else ())
    todo = [n for n in chosen if status[n] in again]
    print(f"{name}: {len(status)} mutants, sample of {len(chosen)} (seed {seed}), {len(todo)} to run", flush=True)
    if todo:
        mutmut(tree, "run", "--max-children", str(max_children), *todo)
    status = results(tree)
    # mutmut forgets the results of mutants whose tests changed since (when it starts): run those too
    left = [n for n in chosen if status[n] == "not checked"]
    if left:
        mutmut(tree, "run", "--max-children", str(max_children), *left)
        status = results(tree)
    return {n: status[n] for n in chosen}


def print_package_score(name: str, status: dict[str, str], equivalent: set[str]) -> float:
    c = score(status, equivalent)["total"]
    live = c["killed"] + c["surviving"]
    lo, hi = clopper_pearson(c["surviving"], live)
    share = c["surviving"] / live if live else 0.0
    print(f"{name}: {len(status)} sampled, {c['killed']} killed, {c['equivalent']} equivalent, "
          f"{c['surviving']} surviving non-equivalent, {c['unchecked']} unchecked: {100 * share:.1f} % "
          f"(95 % Clopper-Pearson {100 * lo:.1f}-{100 * hi:.1f} %; target <= {100 * TARGET:.0f} %)")
    for n, st in sorted(status.items()):
        if st not in ("killed", "timeout", "segfault", "caught by type check"):
            print(f"    {n}: {st}{' (equivalent)' if n in equivalent else ''}")
    return share


def module_of(name: str) -> str:
    """frictionlab.observers.eso.x_eso_rhs__mutmut_3 -> frictionlab.observers.eso"""
    return name.split(".x_")[0].split(".xǁ")[0]


def results(tree: Path = ROOT) -> dict[str, str]:
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"], cwd=tree,
                         capture_output=True, text=True, check=True).stdout
    return dict(line.strip().rsplit(": ", 1) for line in out.splitlines() if line.strip() and ": " in line)


def equivalent_names() -> set[str]:
    """The names under "## Equivalent survivors" in docs/mutation.md and in its dated companions
    (docs/mutation-YYYY-MM-DD.md: a later run's results, written beside it until folded in)."""
    names = set()
    for doc in [DOC, *sorted(DOC.parent.glob("mutation-*.md"))]:
        text = doc.read_text() if doc.is_file() else ""
        section = text.split("## Equivalent survivors", 1)[-1] if "## Equivalent survivors" in text else ""
        names |= set(EQUIVALENT.findall(section.split("\n## ", 1)[0]))
    return names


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
    p.add_argument("--package", action="append", default=[], choices=sorted(PACKAGES),
                   help="mutate this package added after the core, in its own scratch tree (repeatable; with "
                        "--sample K: a seeded simple random sample of K of its mutants)")
    p.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "frictionlab-mutation",
                   help="where --package keeps its scratch trees (kept between runs: a rerun resumes)")
    p.add_argument("--retest-timeouts", action="store_true",
                   help="--package: run the sample's timed-out mutants again (after a fix to a test that hung)")
    args = p.parse_args(argv)
    if args.table:
        return run_table(args.pytest_args, args.row)
    if args.package:
        worst = 0.0
        for name in args.package:
            status = (results(package_tree(name, args.workdir)) if args.results_only else
                      run_package(name, args.sample, args.seed, args.max_children or 1, args.workdir,
                                  args.retest_timeouts))
            if args.results_only:
                status = {n: status[n] for n in draw(status, args.sample, args.seed)}
            worst = max(worst, print_package_score(name, status, equivalent_names()))
        return 0 if worst <= TARGET else 1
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
