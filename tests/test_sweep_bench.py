"""scripts/bench_sweep.py runs on a tiny size and prints every executor's line and the ratios."""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_sweep.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_sweep", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _check(out: str, executors):
    lines = out.splitlines()
    assert lines[0].startswith("6 runs of npd_nl_rej, 0.3 s horizon; bare call")
    for name in executors:
        row = next(line for line in lines if line.startswith(name))
        workers, wall, rate = row[len(name):].split()[:3]
        wall, rate = float(wall), float(rate)  # wall printed to 0.01 s, rate to 0.01 runs/s
        assert wall > 0 and 6 / (wall + 0.005) - 0.005 <= rate <= 6 / max(wall - 0.005, 1e-9) + 0.005
    assert any(line.startswith("speed-up pool 1 -> 2 workers: ") for line in lines)


def test_bench_sweep_tiny(capsys):
    assert _bench().main(["--runs", "6", "--t-end", "0.3", "--bare-runs", "2", "--no-dask", "--serial"]) == 0
    _check(capsys.readouterr().out, ["serial", "pool 1", "pool 2"])


@pytest.mark.slow
def test_bench_sweep_tiny_with_dask(capsys):
    assert _bench().main(["--runs", "6", "--t-end", "0.3", "--bare-runs", "2"]) == 0
    out = capsys.readouterr().out
    _check(out, ["pool 1", "pool 2", "dask 2"])
    assert "dask vs pool (2 workers): wall " in out
