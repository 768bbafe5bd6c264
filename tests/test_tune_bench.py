"""scripts/bench_tune.py runs end to end on a tiny size (1 s horizon, one start, one iteration)."""

import importlib.util
import json
from pathlib import Path

import pytest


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


def _bench():
    path = Path(__file__).parents[1] / "scripts" / "bench_tune.py"
    spec = importlib.util.spec_from_file_location("bench_tune", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bench_tune_peers_tiny(tmp_path, capsys):
    """--peers on the drive preset, tiny: tune and the three peers each report a row, the budget
    is the one given, and each peer's best point is scored by the tuner's own sampled objective
    (its J re-evaluated there is the J the bench reports)."""
    import math

    import numpy as np

    from frictionlab import scenario
    from frictionlab.tuning import noisy

    mod = _bench()
    out = tmp_path / "p.json"
    assert mod.main(["--peers", "--scenario", "paper_drive", "--t-end", "0.3", "--max-evals", "4",
                     "--budget", "0.5", "--json", str(out)]) == 0
    p = json.loads(out.read_text())["peers"]
    assert p["objective"] == "sampled" and p["budget_s"] == 0.5 and p["rate_limit_Nm_per_s"] > 0
    assert [r["method"] for r in p["rows"]] == ["tune (cmaes)", "differential evolution", "Nelder-Mead, restarts",
                                               "bandwidth grid (w_o, w_c)"]
    assert all(r["evaluations"] > 0 for r in p["rows"])
    for r in p["rows"]:
        best = [b for _, b in r["history"]]
        assert best == sorted(best, reverse=True)          # best-so-far only falls
    text = scenario.load("paper_drive").source.replace("t_end = 20.0", "t_end = 0.3")
    sc = scenario.parse(text)
    for r in p["rows"][1:]:
        if not math.isfinite(r["objective_rms_rad"]):
            continue
        bw = r["method"].startswith("bandwidth")
        problem = noisy.SampledProblem(text, "npd_nl_rej", None, bw, (), noisy.tuning_seeds(sc, 2))
        theta = np.log([r["params"][k] for k in noisy.prepared(problem).space.names])
        assert math.isclose(math.sqrt(noisy.evaluate_theta(problem, theta)["J"]), r["objective_rms_rad"],
                            rel_tol=1e-9)
    assert "t(rms/10)" in capsys.readouterr().out


def test_bench_tune_peers_continuous_tiny(tmp_path):
    """--peers on the continuous paper preset, tiny: tune's row is grid+gradient, and its history
    holds the global phase's points (time-stamped from the call) as well as Ipopt's."""
    mod = _bench()
    out = tmp_path / "p.json"
    assert mod.main(["--peers", "--t-end", "0.3", "--max-iter", "2", "--budget", "0.5", "--json", str(out)]) == 0
    p = json.loads(out.read_text())["peers"]
    assert p["objective"] == "continuous" and p["rows"][0]["method"] == "tune (grid+gradient)"
    hist = p["rows"][0]["history"]
    assert hist and all(t > 0 for t, _ in hist) and [b for _, b in hist] == sorted((b for _, b in hist), reverse=True)
    assert hist[-1][1] == pytest.approx(p["rows"][0]["objective_rms_rad"] ** 2, rel=1e-12)
