"""scripts/mutation.py without running mutmut (that takes an hour): its hand mutations still
apply to the code, its list of equivalent mutants parses, and its score and sample are right."""

import runpy
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
M = runpy.run_path(str(ROOT / "scripts" / "mutation.py"), run_name="mutation_script")


@pytest.mark.parametrize("what, edits", M["TABLE"], ids=[w for w, _ in M["TABLE"]])
def test_each_hand_mutation_applies_once(what, edits):
    for path, old, new in edits:
        text = (ROOT / path).read_text()
        assert text.count(old) == 1, (what, path)          # else --table would say it needs updating
        assert old != new


def test_equivalent_list_parses():
    names = M["equivalent_names"]()
    assert len(names) >= 20
    assert all(n.startswith("frictionlab.") and "__mutmut_" in n for n in names)
    assert "frictionlab.model.reference.xǁExpressionǁexpr__mutmut_15" in names
    assert "frictionlab.codegen.kind_templates.x_source__mutmut_57" in names    # docs/mutation-2026-12-18.md


def test_score_counts_per_module():
    status = {"frictionlab.observers.eso.x_eso_rhs__mutmut_1": "killed",
              "frictionlab.observers.eso.x_eso_rhs__mutmut_2": "survived",
              "frictionlab.observers.eso.xǁESOǁvector__mutmut_1": "timeout",
              "frictionlab.scenario.x_parse__mutmut_3": "no tests",
              "frictionlab.scenario.x_parse__mutmut_4": "not checked",
              "frictionlab.scenario.x_parse__mutmut_5": "survived"}
    sc = M["score"](status, {"frictionlab.scenario.x_parse__mutmut_5"})
    eso, scen = sc["modules"]["frictionlab.observers.eso"], sc["modules"]["frictionlab.scenario"]
    assert (eso["killed"], eso["surviving"], eso["equivalent"]) == (2, 1, 0)
    assert (scen["killed"], scen["surviving"], scen["equivalent"], scen["unchecked"]) == (0, 1, 1, 1)
    assert sc["total"]["surviving"] == 2 and sc["total"]["killed"] == 2


def test_sample_is_seeded_and_stratified():
    status = {f"frictionlab.scenario.x_parse__mutmut_{i}": "not checked" for i in range(300)}
    status |= {f"frictionlab.observers.fal.x_fal__mutmut_{i}": "not checked" for i in range(100)}
    status["frictionlab.observers.fal.x_fal__mutmut_0"] = "survived"
    a, b = M["sample_names"](status, 40, 3), M["sample_names"](status, 40, 3)
    assert a == b and "frictionlab.observers.fal.x_fal__mutmut_0" in a     # survivors are re-tested
    drawn = [n for n in a if status[n] == "not checked"]
    assert sum(n.startswith("frictionlab.scenario") for n in drawn) == 30   # 40 · 300/399, rounded
    assert M["module_of"]("frictionlab.observers.eso.xǁESOǁvector__mutmut_1") == "frictionlab.observers.eso"


def test_package_sample_is_seeded_and_bounded():
    names = [f"frictionlab.ocp.solve.x_solve__mutmut_{i}" for i in range(500)]
    a = M["draw"](names, 60, 2)
    assert a == M["draw"](reversed(names), 60, 2) and len(set(a)) == 60 and a != M["draw"](names, 60, 3)
    assert M["draw"](names[:40], 60, 2) == sorted(names[:40])          # fewer than K: all of them
    # Clopper-Pearson: 0 of 60 has the closed-form upper end 1 - 0.025^(1/60); 1 of 116 (the
    # core's sample) ends at 4.7 %.
    assert M["clopper_pearson"](0, 60)[1] == pytest.approx(1 - 0.025 ** (1 / 60), rel=1e-9)
    assert M["clopper_pearson"](1, 116)[1] == pytest.approx(0.047, abs=5e-4)


def test_package_tree_mutates_the_package_with_its_tests(tmp_path):
    import tomllib

    tree = M["package_tree"]("sweep", tmp_path)
    cfg = tomllib.loads((tree / "pyproject.toml").read_text())
    mutate, tests = M["PACKAGES"]["sweep"]
    assert cfg["tool"]["mutmut"]["only_mutate"] == mutate
    assert cfg["tool"]["mutmut"]["pytest_add_cli_args_test_selection"] == tests
    assert cfg["tool"]["mutmut"]["disable_mutation_types"] == ["string"]            # the rest is kept
    # the user example's kinds; the docs and README some tests read
    assert {"scripts/", "examples/", "docs/", "README.md"} <= set(cfg["tool"]["mutmut"]["also_copy"])
    assert cfg["tool"]["pytest"]["ini_options"]["addopts"] == "-ra -m 'not slow'"
    for path in [p for _, ts in M["PACKAGES"].values() for p in ts]:
        assert (ROOT / path).is_file(), path


def test_mutmut_of_a_fresh_tree_imports_the_mutated_copy(tmp_path, monkeypatch):
    """A fresh scratch tree has no mutants/ yet. ``mutmut`` copies the tree to mutants/src and then
    inserts that folder in sys.path; the script's PYTHONPATH names the same folder, and Python
    caches a PYTHONPATH folder that did not exist at start-up as empty. The stand-in for mutmut
    here does what mutmut does (copies a package there, inserts the path, imports it) in a real
    process started with the script's environment: the package must be found."""
    import subprocess
    import sys

    probe = ("import pathlib, sys; d = pathlib.Path('mutants/src/probe_pkg'); d.mkdir(parents=True, exist_ok=True); "
             "(d / '__init__.py').write_text(''); sys.path.insert(0, str(d.parent.resolve())); "
             "import probe_pkg; print(probe_pkg.__file__)")
    run = subprocess.run

    def stand_in(cmd, cwd, env, check):
        assert cmd[:4] == ["nice", sys.executable, "-m", "mutmut"]
        return run([sys.executable, "-c", probe], cwd=cwd, env=env, capture_output=True, text=True)

    monkeypatch.setattr(subprocess, "run", stand_in)
    r = M["mutmut"](tmp_path, "run")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(tmp_path / "mutants" / "src" / "probe_pkg" / "__init__.py")


@pytest.mark.parametrize("retest, rerun", [(False, ["a_survived", "c_unchecked"]),
                                           (True, ["a_survived", "b_timeout", "c_unchecked"])])
def test_package_rerun_retests_survivors_and_timeouts_only_when_asked(tmp_path, monkeypatch, retest, rerun):
    """A rerun of a sample runs its survivors and unchecked mutants again; its timeouts (which a
    hang of the harness produces as well as an endless mutant) only with ``retest_timeouts``."""
    (tmp_path / "mutants").mkdir()
    g = M["run_package"].__globals__
    status = {"a_survived": "survived", "b_timeout": "timeout", "c_unchecked": "not checked", "d_killed": "killed"}
    runs = []
    monkeypatch.setitem(g, "package_tree", lambda name, workdir: tmp_path)
    monkeypatch.setitem(g, "results", lambda tree: dict(status))
    monkeypatch.setitem(g, "mutmut", lambda tree, *args: runs.append(args[3:]))
    M["run_package"]("sweep", 0, 0, 1, tmp_path, retest_timeouts=retest)
    assert runs[0] == tuple(rerun)
