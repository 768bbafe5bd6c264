"""Benchmark: the generated C observer step (-O2) vs the same step called from Python (CasADi)
and vs pyadrc's linear ESO step, side by side in one run; prints ns per call and the ratios.

    python scripts/bench_codegen.py [--scenario paper] [--calls 10000000]

Needs gcc and make for the C numbers; pyadrc (``pip install pyadrc``, the ``bench`` extra) for
the peer's numbers (skipped with a note when it is missing).
"""

import argparse
import shutil
import subprocess
import tempfile
import timeit
from pathlib import Path

import numpy as np

from frictionlab import scenario
from frictionlab.codegen import control_kernel, generate, observer_kernel


def c_bench(out: Path, case: str, calls: int, repeat: int = 3) -> dict:
    """Best of ``repeat`` runs of the C benchmark (the machine may be shared)."""
    best = {"observer": float("inf"), "control": float("inf")}
    for _ in range(repeat):
        r = subprocess.run([str(out / "bench"), case, str(calls)], capture_output=True, text=True, check=True)
        vals = dict(line.split(None, 1) for line in r.stdout.splitlines())
        best["observer"] = min(best["observer"], float(vals["observer_step_ns"]))
        best["control"] = min(best["control"], float(vals["control_ns"]))
    return best


def python_ns(f, args, n: int) -> float:
    """ns per call of a CasADi Function called from Python with numpy/float arguments."""
    f(*args)
    return 1e9 * min(timeit.repeat(lambda: f(*args), number=n, repeat=3)) / n


def pyadrc_ns(Ts: float, m: float, n: int):
    try:
        import pyadrc
    except ImportError:
        return None
    eso = pyadrc.StateSpace(2, Ts, 1 / m, 10.0, 5.0)
    eso._update_eso(0.01, 0.1)
    return 1e9 * min(timeit.repeat(lambda: eso._update_eso(0.01, 0.1), number=n, repeat=3)) / n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--calls", type=int, default=10_000_000, help="calls per C timing")
    ap.add_argument("--python-calls", type=int, default=20_000, help="calls per Python timing")
    ap.add_argument("--out", type=Path, help="folder for the generated code (default: a temporary one)")
    args = ap.parse_args(argv)
    sc = scenario.load(args.scenario)
    if shutil.which("gcc") is None or shutil.which("make") is None:
        print("no gcc/make: cannot build the generated C")
        return 1
    tmp = None
    out = args.out
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="frictionlab_codegen_")
        out = Path(tmp.name) / "c"
    info = generate(sc, out, force=True)
    subprocess.run(["make", "-C", str(out)], capture_output=True, text=True, check=True)
    P, Ts = info["prefix"], info["Ts"]
    obs, ctl = observer_kernel(P), control_kernel(P)
    m = sc.plant.m
    peer = pyadrc_ns(Ts, m, args.python_calls)
    print(f"scenario {sc.name}, Ts = {Ts:g} s, generated C at -O2 ({P}_step / {P}_control through the API)")
    print(f"{'case':<14}{'observer':<11}{'C step ns':>10}{'Python ns':>11}{'ratio':>8}{'pyadrc ns':>11}{'ratio':>8}"
          f"{'C control ns':>14}{'Python ns':>11}{'ratio':>8}")
    for case in (c for c in sc.cases if c.observer is not None and c.controller.rejection):
        cb = c_bench(out, case.name, args.calls)
        po = np.r_[case.observer.vector(), Ts]
        pc = np.r_[case.controller.vector(), sc.actuator.u_max]
        py_o = python_ns(obs, (np.array([0.01, 0.1, 5.0]), 0.011, 0.1, po), args.python_calls)
        py_c = python_ns(ctl, (np.array([0.5, 0.1, 0.0]), np.array([0.49, 0.1, 5.0]), pc), args.python_calls)
        peer_s = f"{peer:11.0f}{peer / cb['observer']:7.0f}x" if peer is not None else f"{'n/a':>11}{'':>8}"
        print(f"{case.name:<14}{case.observer_label:<11}{cb['observer']:10.1f}{py_o:11.0f}{py_o / cb['observer']:7.0f}x"
              f"{peer_s}{cb['control']:14.1f}{py_c:11.0f}{py_c / cb['control']:7.0f}x")
    if peer is None:
        print("pyadrc is not installed (pip install pyadrc): no peer numbers")
    else:
        print("pyadrc: StateSpace(order 2)._update_eso, its linear current-observer step in numpy (one call per sample)")
    print("target: generated observer step < 50 ns/call")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
