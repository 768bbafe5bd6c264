"""scripts/bench_identify.py runs (one data set, one truth) and reports every parameter."""

import importlib.util
import json
from pathlib import Path

import pytest


@pytest.mark.slow
def test_bench_identify_runs(tmp_path, capsys):
    path = Path(__file__).resolve().parents[1] / "scripts" / "bench_identify.py"
    spec = importlib.util.spec_from_file_location("bench_identify", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "rows.json"
    assert mod.main(["--truth", "paper", "--datasets", "1", "--json", str(out), "--threads", "1,2"]) == 0
    rows = json.loads(out.read_text())
    assert len(rows) == 1 and rows[0]["iterations"] > 0
    # the fit once per thread count, side by side: the same estimate (CasADi's map is deterministic)
    assert set(rows[0]["fit_wall_s_by_threads"]) == {"1", "2"} and rows[0]["same_estimate_by_threads"] is True
    text = capsys.readouterr().out
    for k in ("m", "sigma0", "sigma1", "sigma2", "Fc", "Fs", "vs"):
        assert k in text
