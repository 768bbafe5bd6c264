"""Generated C at its limits: ``check_params`` on every bad field, a round trip with the torque
saturation active, and the four-column client's differentiated reference against the analytic
derivatives. (tests/test_codegen.py holds the main round trips.)"""

import shutil
import subprocess

import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.codegen import control_kernel, generate
from frictionlab.integrate import Horizon
from frictionlab.model.reference import reference_function
from frictionlab.sampled import simulate_sampled

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="no C compiler (gcc/make)")

U_MAX = 0.35                    # [N·m]: below the paper loops' peak torque (0.44-0.64 N·m in 8 s)
TS = 1e-3
T_END = 8.0
SC = scenario.parse(scenario.preset_text("paper").replace("t_end = 20.0", f"t_end = {T_END}", 1)
                    + f"\n[actuator]\nu_max = {U_MAX}\n")
CASES = ("pd_lin_rej", "npd_nl_rej")
# (struct field, 1-based index check_params returns for it, bad values, allowed boundary values)
FIELDS = [
    ("observer.l1", 1, ["0", "-1", "nan"], ["1e-300"]),
    ("observer.l2", 2, ["0", "-5", "nan"], ["1e-300"]),
    ("observer.l3", 3, ["0", "-5", "nan"], ["1e-300"]),
    ("observer.a", 4, ["0", "-0.5", "1.0000001", "nan"], ["1", "1e-9"]),
    ("observer.eps", 5, ["0", "-0.01", "nan"], ["1e-12"]),
    ("observer.m", 6, ["0", "-0.0025", "nan"], ["1e-9"]),
    ("observer.Ts", 7, ["0", "-1e-4", "nan"], ["1e-9"]),
    ("control.kp", 8, ["0", "-2", "nan"], ["1e-9"]),
    ("control.kd", 9, ["-1e-12", "-1", "nan"], ["0"]),
    ("control.a", 10, ["0", "2", "nan"], ["1", "0.001"]),
    ("control.eps", 11, ["0", "-1", "nan"], ["1e-12"]),
    ("control.m", 12, ["0", "-1", "nan"], ["1e-9"]),
    ("control.feedforward", 13, ["0.5", "2", "-1", "nan"], ["0", "1"]),
    ("control.rejection", 14, ["0.5", "2", "-1", "nan"], ["0", "1"]),
    ("control.u_max", 15, ["0", "-0.3", "nan"], ["inf", "1e-9"]),
]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("limits") / "c"
    info = generate(SC, out, Ts=TS)
    P = info["prefix"]
    cases = "\n".join(f'    case {i}: p.{name} = v; break;' for name, i, _, _ in FIELDS)
    # A harness over the public API only: per stdin line "index value [index value]", the default
    # parameters with those fields set, then check_params's answer.
    (out / "check_harness.c").write_text(f'''#include <stdio.h>
#include <stdlib.h>
#include "{P}.h"
static void set({P}_params *pp, int i, double v) {{
  {P}_params p = *pp;
  switch (i) {{
{cases}
    default: break;
  }}
  *pp = p;
}}
int main(void) {{
  char line[256];
  while (fgets(line, sizeof line, stdin)) {{
    {P}_params p;
    char a[64], b[64];
    int i = 0, j = 0, n;
    if ({P}_params_default(&p, "npd_nl_rej") != 0) return 3;
    n = sscanf(line, "%d %63s %d %63s", &i, a, &j, b);
    if (n >= 2) set(&p, i, strtod(a, 0));
    if (n == 4) set(&p, j, strtod(b, 0));
    printf("%d\\n", {P}_check_params(&p));
  }}
  return 0;
}}
''')
    r = subprocess.run(["make", "-C", str(out), "all"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    cflags = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]
    objs = sorted(o.name for o in out.glob("*.o") if o.stem not in ("example_client", "bench"))   # the API's
    r = subprocess.run(["gcc", *cflags, "-o", "check_harness", "check_harness.c", *objs, "-lm"],
                       cwd=out, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out, info


def _check(out, lines):
    r = subprocess.run([str(out / "check_harness")], input="".join(f"{ln}\n" for ln in lines),
                       capture_output=True, text=True, check=True)
    return [int(v) for v in r.stdout.split()]


def test_check_params_flags_every_bad_field(built):
    out, _ = built
    lines, want = ["0"], [0]                              # the defaults pass
    for name, idx, bad, good in FIELDS:
        for v in bad:
            lines.append(f"{idx} {v}")
            want.append(idx)
        for v in good:                                     # the boundary of each rule is allowed
            lines.append(f"{idx} {v}")
            want.append(0)
    got = _check(out, lines)
    assert len(got) == len(want)
    wrong = [(ln, g, w) for ln, g, w in zip(lines, got, want) if g != w]
    assert not wrong, wrong


def test_check_params_reports_the_first_bad_field(built):
    out, _ = built
    pairs = [(1, 15), (4, 9), (8, 14), (13, 14), (7, 8)]
    got = _check(out, [f"{i} nan {j} -1" for i, j in pairs] + [f"{j} -1 {i} nan" for i, j in pairs])
    assert got == [i for i, _ in pairs] * 2


def test_generated_defaults_carry_the_torque_limit(built):
    out, info = built
    src = (out / f"{info['prefix']}.c").read_text()
    # every case row ends with u_max; the scenario's finite limit, written exactly
    assert src.count(f", {U_MAX!r}}}}}") == len([c for c in SC.cases if c.observer is not None])
    assert "HUGE_VAL" not in src.split("static const case_defaults CASES[]")[1].split("};")[0]


@pytest.fixture(scope="module", params=CASES)
def saturated_record(request):
    case = SC.case(request.param)
    res = simulate_sampled(SC.plant, SC.reference, case, Ts=TS, horizon=SC.horizon, actuator=SC.actuator,
                           every_sample=True)
    ref = reference_function(SC.reference).map(res.t.size)
    R = np.vstack([np.asarray(v).ravel() for v in ref(res.t[None, :])])
    return case, res, R


def _client(out, case_name, rows):
    csv = "\n".join(",".join(f"{v:.17g}" for v in row) for row in rows) + "\n"
    r = subprocess.run([str(out / "example_client"), case_name], input=csv, capture_output=True, text=True,
                       check=True)
    return np.array([[float(v) for v in line.split(",")] for line in r.stdout.strip().splitlines()[1:]])


def test_round_trip_with_saturation_active(built, saturated_record):
    out, _ = built
    case, res, R = saturated_record
    N = res.t.size - 1
    at_limit = np.abs(res.u[:N]) >= U_MAX * (1 - 1e-15)
    # the limit binds on a good share of the samples, so the round trip exercises the clip
    assert np.max(np.abs(res.u)) <= U_MAX and at_limit.sum() > 50, at_limit.sum()
    C = _client(out, case.name, np.column_stack([res.t[:N], res.y[:N], res.u[:N], R[0, :N], R[1, :N], R[2, :N]]))
    assert C.shape == (N, 5)
    # Same double operations in C and in CasADi: 1e-12 of each series' size (test_codegen.py's bar)
    for col, series in ((1, res.xhat), (2, res.vhat), (3, res.Fhat), (4, res.u)):
        scale = max(1.0, float(np.max(np.abs(series[:N]))))
        assert np.max(np.abs(C[:, col] - series[:N])) <= 1e-12 * scale, col
    # the client's torque is clipped exactly where the loop's is, to exactly ±u_max
    np.testing.assert_array_equal(np.abs(C[at_limit, 4]), U_MAX)
    assert np.all(np.abs(C[:, 4]) <= U_MAX)


def test_four_column_client_differentiates_the_reference(built, saturated_record):
    """Without (vr, ar) the client takes backward differences of xr: row 0 has vr = ar = 0, row 1
    ar = 0. Its torque must be the control kernel's for those differences (to round-off), and the
    differences must approach the analytic derivatives as the Taylor remainders say:
    |Δxr/h − ẋr| <= h/2·max|ẍr| and |Δ²xr/h² − ẍr| <= 3h/2·max|x⃛r| (+ round-off ~ ulp(xr)/h²)."""
    out, info = built
    case, res, R = saturated_record
    N = 3000                                    # 3 s: the limit binds from 1.1 s (npd) and 2.6 s (pd)
    t, xr = res.t[:N], R[0, :N]
    four = _client(out, case.name, np.column_stack([t, res.y[:N], res.u[:N], xr]))
    six = _client(out, case.name, np.column_stack([t, res.y[:N], res.u[:N], R[0, :N], R[1, :N], R[2, :N]]))
    np.testing.assert_array_equal(four[:, :4], six[:, :4])          # the observer ignores the reference
    h = np.diff(t)
    vr_bd = np.r_[0.0, np.diff(xr) / h]
    ar_bd = np.r_[0.0, 0.0, np.diff(vr_bd[1:]) / h[1:]]
    # the torque is the saturated control law at the client's estimates and those differences
    est = np.vstack([four[:, 1], four[:, 2], -four[:, 3] / case.observer.m])
    pc = np.r_[case.controller.vector(), U_MAX]
    u_want = np.asarray(control_kernel("k").map(N)(np.vstack([xr, vr_bd, ar_bd]), est, pc)).ravel()
    np.testing.assert_allclose(four[:, 4], u_want, rtol=0, atol=1e-12)
    # the differences against the analytic derivatives (jerk by central differences of ẍr)
    jerk = np.max(np.abs(np.gradient(R[2, :N], t)))
    assert np.max(np.abs(vr_bd[1:] - R[1, 1:N])) <= TS / 2 * np.max(np.abs(R[2, :N])) + 1e-12
    assert np.max(np.abs(ar_bd[2:] - R[2, 2:N])) <= 1.5 * TS * jerk * 1.05 + 1e-9
    # and the torques differ by what the derivative errors explain: kd·|Δvr| + ff·m·|Δar|
    kd, m, ff = case.controller.kd, case.controller.m, float(case.controller.feedforward)
    bound = kd * np.abs(vr_bd - R[1, :N]) + ff * m * np.abs(ar_bd - R[2, :N]) + 1e-12
    assert np.all(np.abs(four[:, 4] - six[:, 4]) <= bound)
    assert np.sum(np.abs(four[:, 4]) == U_MAX) > 10 and np.all(np.abs(four[:, 4]) <= U_MAX)
