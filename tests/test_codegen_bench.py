"""The codegen benchmark script runs (timings are printed, never asserted)."""

import importlib.util
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None, reason="no C compiler")
def test_bench_codegen_script_runs(capsys, tmp_path):
    spec = importlib.util.spec_from_file_location("bench_codegen", ROOT / "scripts" / "bench_codegen.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--calls", "1000", "--repeat", "1", "--python-calls", "50", "--out", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    for word in ("npd_nl_rej", "generic ns", "specialised ns", "float ns", "gen/spec", "control step",
                 "target: specialised nonlinear observer step"):
        assert word in out, word
    for build in ("generic", "specialised", "float"):
        assert (tmp_path / "c" / build / "bench").is_file()
