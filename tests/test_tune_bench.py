"""scripts/bench_tune.py runs end to end on a tiny size (1 s horizon, one start, one iteration)."""

import importlib.util
import json
from pathlib import Path


def test_bench_tune_tiny(tmp_path, capsys):
    path = Path(__file__).parents[1] / "scripts" / "bench_tune.py"
    spec = importlib.util.spec_from_file_location("bench_tune", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "b.json"
    assert mod.main(["--t-end", "1.0", "--repeat", "1", "--scan-points", "3", "--starts", "1", "--max-iter", "1",
                     "--robust", "2", "--fig", str(tmp_path), "--json", str(out), "--out", str(tmp_path),
                     "--parts", "costs,robustcost,scan,tune,compare", "--robust-draws", "2"]) == 0
    s = json.loads(out.read_text())
    assert [c["gains"] for c in s["costs"]] == [5, 7]
    # before (through loop_function) and now (on the integrator) are the same derivative
    assert all(c["before_vs_now_rel"] < 1e-9 for c in s["costs"])
    assert s["robust_cost"]["cpu_per_draw_gradient_s"] > 0 and s["robust_cost"]["parallel_efficiency_gradient"] > 0
    assert s["robust"]["rms_after_rad"] > 0 and (tmp_path / "tune_scan.png").exists()
    assert [r["gains"] for r in s["compare"]][:4] == ["paper", "nominal-tuned", "robust-tuned", "best bandwidth"]
    assert (tmp_path / "tune_compare.png").exists()
    assert "adjoint" in capsys.readouterr().out
