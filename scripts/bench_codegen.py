"""Benchmark: the generated C observer and control steps with fal's gain by ``pow`` (generic), pow-free
(specialised, the default) and in float, vs the same step called from Python (CasADi) and vs pyadrc's
ESO step, side by side in one run; prints ns per call and the ratios.

    python scripts/bench_codegen.py [--scenario paper] [--calls 10000000] [--repeat 5]

The three C builds run interleaved (build after build, repeat after repeat), so a change of load on
a shared machine hits them alike. Each run of the generated ``bench`` times 20 blocks of calls on
the thread's CPU clock; the table shows the fastest block over all runs (the cost of the code when
it has the core) and, in parentheses, the mean over every block of every run. Needs gcc and make; pyadrc (``pip install pyadrc``, the ``bench``
extra) for the peer's numbers (skipped with a note when it is missing).
"""

import argparse
import shutil
import statistics
import subprocess
import tempfile
import timeit
from pathlib import Path

import numpy as np

from frictionlab import scenario
from frictionlab.codegen import control_kernel, generate, observer_kernel

#: (label, generate options) of the C builds, in the table's order.
BUILDS = (("generic", {"fal": "generic"}), ("specialised", {}), ("float", {"real": "float"}))
TARGET_NS = 30.0   # issue 9: specialised nonlinear observer step


def build(sc, out: Path, **kw) -> dict:
    info = generate(sc, out, force=True, **kw)
    subprocess.run(["make", "-C", str(out)], capture_output=True, text=True, check=True)
    return info


def run_bench(out: Path, case: str, calls: int) -> dict:
    r = subprocess.run([str(out / "bench"), case, str(calls)], capture_output=True, text=True, check=True)
    vals = dict(line.split(None, 1) for line in r.stdout.splitlines())
    return {k: float(vals[f"{k}_ns"]) for k in ("observer_step", "control", "observer_step_mean", "control_mean")}


def c_bench(outs: dict, case: str, calls: int, repeat: int) -> dict:
    """{build: {key: [ns per run]}}, keys as ``run_bench``'s, builds interleaved within each repeat."""
    got = {b: {} for b in outs}
    for _ in range(repeat):
        for b, out in outs.items():
            for k, v in run_bench(out, case, calls).items():
                got[b].setdefault(k, []).append(v)
    return got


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
    ap.add_argument("--repeat", type=int, default=5, help="runs of each C build per case (min and median shown)")
    ap.add_argument("--python-calls", type=int, default=20_000, help="calls per Python timing")
    ap.add_argument("--out", type=Path, help="folder for the generated code (default: a temporary one)")
    args = ap.parse_args(argv)
    sc = scenario.load(args.scenario)
    if shutil.which("gcc") is None or shutil.which("make") is None:
        print("no gcc/make: cannot build the generated C")
        return 1
    tmp = None
    root = args.out
    if root is None:
        tmp = tempfile.TemporaryDirectory(prefix="frictionlab_codegen_")
        root = Path(tmp.name)
    outs, info = {}, None
    for label, kw in BUILDS:
        outs[label] = root / label
        info = build(sc, outs[label], **kw)
    P, Ts = info["prefix"], info["Ts"]
    obs, ctl = observer_kernel(P), control_kernel(P)
    peer = pyadrc_ns(Ts, sc.plant.m, args.python_calls)
    print(f"scenario {sc.name}, Ts = {Ts:g} s, generated C at -O2 through the API ({P}_step, {P}_control); "
          f"ns per call on the CPU clock, min (mean) over {args.repeat} interleaved runs of {args.calls} calls")
    print("builds: generic = double, pow(x, a - 1); specialised = double, pow-free fal for a = 1/3 and 1 "
          "(the default); float = --real float, specialised")
    head = (f"{'case':<13}{'observer':<10}" + "".join(f"{b + ' ns':>22}" for b, _ in BUILDS)
            + f"{'gen/spec':>9}{'spec/flt':>9}{'Python ns':>11}{'py/spec':>9}{'pyadrc ns':>11}{'peer/spec':>10}")
    print("observer step")
    print(head)
    rows, ctl_rows, spec_nl = [], [], []
    for case in (c for c in sc.cases if c.observer is not None and c.controller.rejection):
        got = c_bench(outs, case.name, args.calls, args.repeat)
        best = {b: {"observer": min(g["observer_step"]), "control": min(g["control"])} for b, g in got.items()}
        med = {b: {"observer": statistics.mean(g["observer_step_mean"]), "control": statistics.mean(g["control_mean"])}
               for b, g in got.items()}
        po = np.r_[case.observer.vector(), Ts]
        pc = np.r_[case.controller.vector(), sc.actuator.u_max]
        py_o = python_ns(obs, (np.array([0.01, 0.1, 5.0]), 0.011, 0.1, po), args.python_calls)
        py_c = python_ns(ctl, (np.array([0.5, 0.1, 0.0]), np.array([0.49, 0.1, 5.0]), pc), args.python_calls)
        s = best["specialised"]["observer"]
        peer_s = f"{peer:11.0f}{peer / s:9.0f}x" if peer is not None else f"{'n/a':>11}{'':>10}"
        cells = "".join(f"{best[b]['observer']:13.1f} ({med[b]['observer']:5.1f})" for b, _ in BUILDS)
        rows.append(f"{case.name:<13}{case.observer_label:<10}{cells}"
                    f"{best['generic']['observer'] / s:8.2f}x{s / best['float']['observer']:8.2f}x"
                    f"{py_o:11.0f}{py_o / s:8.0f}x{peer_s}")
        c = best["specialised"]["control"]
        cells = "".join(f"{best[b]['control']:13.1f} ({med[b]['control']:5.1f})" for b, _ in BUILDS)
        ctl_rows.append(f"{case.name:<13}{case.controller.kind:<10}{cells}"
                        f"{best['generic']['control'] / c:8.2f}x{c / best['float']['control']:8.2f}x"
                        f"{py_c:11.0f}{py_c / c:8.0f}x")
        if not case.observer.linear:
            spec_nl.append((case.name, s))
        print(rows[-1], flush=True)
    print("control step (controller: pd = a 1, npd = a 1/3)")
    print(head[:head.index("pyadrc")].replace("observer", "control "))
    for r in ctl_rows:
        print(r)
    if peer is None:
        print("pyadrc is not installed (pip install pyadrc): no peer numbers")
    else:
        print("pyadrc: StateSpace(order 2)._update_eso, its linear current-observer step in numpy (one call per sample)")
    for name, s in spec_nl:
        verdict = "met" if s <= TARGET_NS else f"missed by {s - TARGET_NS:.1f} ns"
        print(f"target: specialised nonlinear observer step <= {TARGET_NS:g} ns: {name} {s:.1f} ns, {verdict}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
