"""Broad tests of frictionlab.ident (issue 23): each public and private function's result pinned
exactly against an independent computation (numpy/scipy, closed forms, hand-built inputs), every
branch and boundary, the numbers inside the error messages. Logs are small and synthetic; the
few fits are fixed-parameter, not optimised, or capped at a few iterations."""

import math
import re

import numpy as np
import pytest
import scipy.integrate as si
import scipy.signal as ss
import scipy.stats as st

from frictionlab.errors import ConfigError
from frictionlab.ident import logs as logs_mod
from frictionlab.ident.logs import Log, log_text, read_log

PAPER_P = {"m": 0.0025, "sigma0": 280.0, "sigma1": 1.0, "sigma2": 0.005, "Fc": 0.22, "Fs": 0.39, "vs": 0.1}


def _log(n=50, Ts=1e-3, y=None, u=None, **kw):
    t = np.arange(n) * Ts
    return Log(t=t, y=np.sin(t) if y is None else np.asarray(y, float),
               u=np.cos(t) if u is None else np.asarray(u, float), **kw)


def _csv(tmp_path, text, name="a.csv"):
    p = tmp_path / name
    p.write_bytes(text.encode() if isinstance(text, str) else text)
    return p


def _rows(n, Ts=1e-3):
    return "".join(f"{k * Ts!r},{1e-4 * k!r},{0.1 + 1e-3 * k!r}\n" for k in range(n))


# ---------------------------------------------------------------- logs: the Log and validate


def test_sample_time_is_the_mean_interval_and_the_quantum_the_grid_step():
    # 11 rows over 0.5 s: Ts = 0.05 exactly; y on a grid of 0.25 with steps of 1 and 3 quanta
    t = np.linspace(0.0, 0.5, 11)
    y = 0.25 * np.array([0, 1, 1, 4, 4, 5, 8, 8, 9, 9, 10])
    lg = Log(t=t, y=y, u=np.ones(11))
    assert lg.Ts == pytest.approx(0.05, rel=1e-15)
    assert lg.quantum == 0.25
    # a change of 1.0005 quanta is off the grid by 5e-4 < 1e-3: still a grid
    assert Log(t=t, y=np.r_[y[:-1], y[-2] + 0.25 * 1.0005], u=np.ones(11)).quantum == 0.25
    # 1.002 quanta (2e-3 off): not a grid, an ideal sensor
    assert Log(t=t, y=np.r_[y[:-1], y[-2] + 0.25 * 1.002], u=np.ones(11)).quantum == 0.0
    # a constant position (no change) and changes at round-off level (1e-13 < 1e-12) alike: 0
    assert Log(t=t, y=np.zeros(11), u=np.ones(11)).quantum == 0.0
    assert Log(t=t, y=1e-13 * np.arange(11), u=np.ones(11)).quantum == 0.0
    # a change of exactly the 1e-12 threshold is not counted; 2e-12 is the quantum
    assert Log(t=t, y=2e-12 * np.arange(11), u=np.ones(11)).quantum == pytest.approx(2e-12, rel=1e-3)


def test_a_log_of_exactly_min_rows_is_accepted_one_fewer_refused_with_the_count():
    assert logs_mod.MIN_ROWS == 11
    _log(11)
    with pytest.raises(ConfigError, match=r"^<log>: 10 data row\(s\) is too short: a log needs at least 11 rows "
                                          r"\(the fit's velocity estimate filters over 11 samples\)$"):
        _log(10)


def test_unequal_columns_are_named_with_their_lengths():
    t = np.arange(12) * 1e-3
    with pytest.raises(ConfigError, match=re.escape("x: columns have unequal lengths {'t': 12, 'y': 12, 'u': 11}; "
                                                    "every row needs t, y and u")):
        Log(t=t, y=t, u=t[:-1], name="x")


@pytest.mark.parametrize("col", ["t", "y", "u"])
def test_a_non_finite_value_names_its_row_column_and_value(col):
    d = {"t": np.arange(20) * 1e-3, "y": np.zeros(20), "u": np.zeros(20)}
    d[col] = d[col].copy()
    d[col][13] = -np.inf
    with pytest.raises(ConfigError, match=re.escape(f"f: row 14, column {col} = -inf is invalid: must be a finite "
                                                    f"number (an empty cell reads as nan)")):
        Log(**d, name="f")


def test_time_that_does_not_increase_names_both_rows_and_times():
    t = np.arange(20) * 1e-3
    t[5] = t[4]
    with pytest.raises(ConfigError, match=re.escape("f: row 6: t = 0.004 is not after row 5's t = 0.004; "
                                                    "time must increase strictly")):
        Log(t=t, y=np.zeros(20), u=np.zeros(20), name="f")
    t = np.arange(20) * 1e-3
    t[0] = 0.0015                                    # row 2 before row 1
    with pytest.raises(ConfigError, match=re.escape("row 2: t = 0.001 is not after row 1's t = 0.0015")):
        Log(t=t, y=np.zeros(20), u=np.zeros(20), name="f")


def test_sample_jitter_up_to_one_percent_is_one_sample_time_beyond_it_names_the_interval():
    assert logs_mod.TS_JITTER == 0.01
    n, Ts = 101, 1e-3
    # One interval longer by d and the next shorter by d keeps the mean at Ts exactly (t[-1] unchanged).
    def log_with(d):
        t = np.arange(n) * Ts
        t[50] += d
        return Log(t=t, y=np.zeros(n), u=np.zeros(n), name="j")
    log_with(0.0099 * Ts)
    with pytest.raises(ConfigError, match=re.escape("j: row 51: sample interval 0.0010101 s differs from the mean "
                                                    "Ts = 0.001 s by more than 1 %; logs must be uniformly sampled")):
        log_with(0.0101 * Ts)


def test_an_unknown_kind_is_refused_and_an_absent_one_accepted():
    assert _log(kind="").kind == ""
    for k in logs_mod.KINDS:
        assert _log(kind=k).kind == k
    with pytest.raises(ConfigError, match=re.escape("k.csv: kind = 'ramp' is invalid: must be one of "
                                                    "['stribeck', 'presliding', 'excitation'] or absent")):
        _log(kind="ramp", name="k.csv")


# ---------------------------------------------------------------- logs: reading CSV


def test_read_log_takes_columns_by_header_name_in_any_order_with_extra_columns(tmp_path):
    n = 12
    body = "".join(f"{0.5 + k},{k * 1e-3!r},7,{2e-4 * k!r}\n" for k in range(n))
    p = _csv(tmp_path, "# kind: stribeck\n#   axis :  2 \n# a comment without a colon\n\nu, t , extra,y\n" + body)
    lg = read_log(p)
    np.testing.assert_array_equal(lg.t, np.arange(n) * 1e-3)
    np.testing.assert_array_equal(lg.y, 2e-4 * np.arange(n))
    np.testing.assert_array_equal(lg.u, 0.5 + np.arange(n))
    assert lg.kind == "stribeck" and lg.name == str(p)
    assert lg.meta == {"kind": "stribeck", "axis": "2"}


def test_comments_and_blank_lines_between_rows_take_the_row_by_row_path_with_the_same_numbers(tmp_path):
    lines = _rows(30).splitlines(keepends=True)
    text = "t,y,u\n" + "".join(lines[:10]) + "# note: mid\n\n   \n" + "".join(lines[10:])
    lg = read_log(_csv(tmp_path, text))
    ref = read_log(_csv(tmp_path, "t,y,u\n" + "".join(lines), "b.csv"))
    for c in ("t", "y", "u"):
        np.testing.assert_array_equal(getattr(lg, c), getattr(ref, c))
    assert len(lg.t) == 30 and lg.meta == {"note": "mid"}


def test_rows_spanning_several_parse_blocks_are_all_read_in_order(tmp_path, monkeypatch):
    monkeypatch.setattr(logs_mod, "BLOCK_LINES", 7)
    lines = _rows(40).splitlines(keepends=True)
    # block 3 (lines 15-21 after the header) holds a quoted field: that block goes row by row
    lines[16] = '"' + lines[16].split(",")[0] + '",' + ",".join(lines[16].split(",")[1:])
    lg = read_log(_csv(tmp_path, "t,y,u\n" + "".join(lines)))
    np.testing.assert_array_equal(lg.t, np.arange(40) * 1e-3)
    np.testing.assert_array_equal(lg.y, 1e-4 * np.arange(40))


def test_exactly_max_rows_are_read_and_one_more_names_its_row_and_line(tmp_path, monkeypatch):
    monkeypatch.setattr(logs_mod, "MAX_ROWS", 20)
    monkeypatch.setattr(logs_mod, "BLOCK_LINES", 8)
    assert len(read_log(_csv(tmp_path, "t,y,u\n" + _rows(20))).t) == 20
    with pytest.raises(ConfigError, match=re.escape("a.csv: row 21 (line 22): more than 20 data rows, the limit "
                                                    "for a log; split it or decimate it")):
        read_log(_csv(tmp_path, "t,y,u\n" + _rows(21)))


def test_a_file_of_only_comments_has_no_header(tmp_path):
    p = _csv(tmp_path, "# kind: stribeck\n\n# x: 1\n")
    with pytest.raises(ConfigError, match=re.escape(f"{p}: no header line; the first non-comment line must name "
                                                    f"the columns t,y,u")):
        read_log(p)


def test_missing_file_and_directory_are_named(tmp_path):
    with pytest.raises(ConfigError, match=re.escape(f"{tmp_path / 'nope.csv'}: no such log file")):
        read_log(tmp_path / "nope.csv")
    with pytest.raises(ConfigError, match=re.escape(f"{tmp_path}: cannot read the log (Is a directory)")):
        read_log(tmp_path)


def test_a_line_longer_than_max_line_is_refused_a_line_of_exactly_max_line_is_not(tmp_path):
    L = logs_mod.MAX_LINE
    head = "t,y,u," + "x" * (L - 6)                  # the header line alone is L bytes (+ newline)
    assert len(head) == L
    row = "".join(f"{k * 1e-3!r},0,0.1,1\n" for k in range(12))
    assert len(read_log(_csv(tmp_path, head + "\n" + row)).t) == 12
    long_head = head + "x"                           # L + 1 bytes before the newline
    with pytest.raises(ConfigError, match=rf"a\.csv: line 1 is longer than {L} bytes; a log row is t,y,u"):
        read_log(_csv(tmp_path, long_head + "\n" + row))


def test_nul_and_non_utf8_bytes_name_line_and_byte(tmp_path):
    good = ("t,y,u\n" + _rows(12)).encode()
    lines = good.split(b"\n")
    lines[2] = lines[2][:3] + b"\0" + lines[2][3:]
    with pytest.raises(ConfigError, match=r"a\.csv: line 3, byte 4 is a NUL byte; a log is a CSV text file$"):
        read_log(_csv(tmp_path, b"\n".join(lines)))
    lines = good.split(b"\n")
    lines[4] = lines[4][:5] + b"\xff" + lines[4][5:]
    with pytest.raises(ConfigError, match=r"a\.csv: line 5, byte 6 = b'\\xff' is not UTF-8 text; a log is a CSV "
                                          r"text file$"):
        read_log(_csv(tmp_path, b"\n".join(lines)))


def test_a_byte_order_mark_is_dropped_on_the_first_line_only(tmp_path):
    bom = b"\xef\xbb\xbf"
    text = ("t,y,u\n" + _rows(12)).encode()
    assert len(read_log(_csv(tmp_path, bom + text)).t) == 12
    lines = text.split(b"\n")
    lines[1] = bom + lines[1]
    with pytest.raises(ConfigError, match=re.escape("row 1 (line 2), column t = '\\ufeff0.0' is not a number")):
        read_log(_csv(tmp_path, b"\n".join(lines)))


def test_row_errors_name_row_line_column_and_value(tmp_path):
    base = _rows(12).splitlines()

    def bad(k, text):
        lines = list(base)
        lines[k] = text
        return _csv(tmp_path, "t,y,u\n" + "\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=r"row 4 \(line 5\), column u = 'x1' is not a number$"):
        read_log(bad(3, "0.003,0.0003,x1"))
    with pytest.raises(ConfigError, match=r"a\.csv: row 5, column y = inf is invalid: must be a finite number "
                                          r"\(line 6\)$"):
        read_log(bad(4, "0.004,inf,0.1"))
    with pytest.raises(ConfigError, match=r"row 6 \(line 7\) has 4 fields, the header 3 \(t,y,u\); every row has "
                                          r"one field per column$"):
        read_log(bad(5, "0.005,0.0005,0.1,9"))
    with pytest.raises(ConfigError, match=r"row 7 \(line 8\), column t is empty"):
        read_log(bad(6, " ,0.0006,0.1"))
    with pytest.raises(ConfigError, match=r"a\.csv: line 9 is not CSV \("):
        read_log(bad(7, '0.007,"0.0007"x,0.1'))


def test_log_text_is_kind_then_meta_then_repr_exact_rows():
    lg = _log(11, y=np.arange(11) / 3, u=np.full(11, 0.1), kind="excitation", meta={"kind": "x", "seed": "4", "a": "b"})
    text = log_text(lg)
    lines = text.splitlines()
    assert lines[:4] == ["# kind: excitation", "# seed: 4", "# a: b", "t,y,u"]
    assert lines[5] == f"{1e-3!r},{1 / 3!r},0.1" and len(lines) == 15 and text.endswith("\n")
    assert log_text(_log(11, meta={"seed": "1"})).splitlines()[0] == "# seed: 1"


def test_written_log_reads_back_bit_for_bit(tmp_path):
    rng = np.random.default_rng(1)
    lg = _log(30, y=rng.normal(size=30), u=rng.normal(size=30), kind="stribeck", meta={"seed": "9"})
    logs_mod.write_log(lg, tmp_path / "w.csv")
    back = read_log(tmp_path / "w.csv")
    for c in ("t", "y", "u"):
        np.testing.assert_array_equal(getattr(back, c), getattr(lg, c))
    assert back.kind == "stribeck"
    assert back.meta == {"kind": "stribeck", "seed": "9"}


# ---------------------------------------------------------------- logs: unit and sign checks


def test_torque_magnitudes_split_at_the_largest_gap_and_name_the_odd_group():
    assert logs_mod.UNIT_FACTOR == 100.0
    t = np.arange(20) * 1e-3
    mk = lambda name, r: Log(t=t, y=np.zeros(20), u=np.full(20, r), name=name)
    logs_mod.check_torque_magnitudes([mk("one", 1e-9)])                    # one log: nothing to compare
    logs_mod.check_torque_magnitudes([mk("a", 1.0), mk("b", 100.0)])       # exactly 100x: one axis
    with pytest.raises(ConfigError, match=re.escape("c: column u (RMS 0.001 N·m) is 300x smaller than in the other "
                                                    "logs (a (0.3 N·m), b (0.5 N·m)); the logs of one axis agree "
                                                    "within 100x")):
        logs_mod.check_torque_magnitudes([mk("a", 0.3), mk("b", 0.5), mk("c", -1e-3)])
    with pytest.raises(ConfigError, match=re.escape("c: column u (RMS 500 N·m) is 1e+03x larger than in the other "
                                                    "logs (a (0.3 N·m), b (0.5 N·m))")):
        logs_mod.check_torque_magnitudes([mk("a", 0.3), mk("b", 0.5), mk("c", 500.0)])
    with pytest.raises(ConfigError, match=re.escape("torque RMS of b (101 N·m) is 101x that of a (1 N·m); one group "
                                                    "is in the wrong unit: the logs of one axis agree within 100x: u "
                                                    "must be in N·m in every log (mN·m, or A without the torque "
                                                    "constant?)")):
        logs_mod.check_torque_magnitudes([mk("b", 101.0), mk("a", 1.0)])
    with pytest.raises(ConfigError, match=r"^z: column u is zero throughout; the torque applied \[N·m\] is needed$"):
        logs_mod.check_torque_magnitudes([mk("a", 1.0), mk("z", 0.0)])


def test_torque_unit_check_compares_the_rms_torque_with_m_times_the_90th_percentile_acceleration():
    """y = a·t²/2 exactly: every window acceleration is a (the smoothing of a parabola changes only
    its constant); m·a = 1e-3·100 = 0.1 N·m: the bound is 0.02 of it."""
    t = np.arange(200) * 1e-3
    y = 0.5 * 100.0 * t**2
    mk = lambda u: Log(t=t, y=y, u=np.full(200, u), name="p")
    logs_mod.check_torque_unit(mk(0.00201), 1e-3)
    with pytest.raises(ConfigError, match=re.escape("p: column u (RMS 0.00199) is 50.3x smaller than the inertia "
                                                    "times the accelerations the encoder saw (m = 0.001 kg·m², "
                                                    "m·|a|_90 = 0.1 N·m); u must be in N·m")):
        logs_mod.check_torque_unit(mk(0.00199), 1e-3)
    with pytest.raises(ConfigError, match="p: column u .* than the reference inertia times"):
        logs_mod.check_torque_unit(mk(1e-5), 1e-3, what="the reference inertia")
    for m in (0.0, -1.0, math.inf, math.nan):                # no inertia to compare with: no check
        logs_mod.check_torque_unit(mk(1e-9), m)


def test_torque_unit_check_needs_three_ten_ms_windows():
    """At 1 kHz the window is w = 10 samples: 29 samples (under 3 windows) are not checked, 30 are
    not either (3 window means, one acceleration: fewer than 3), 50 are (3 accelerations). At
    10 kHz the window is round(0.01/Ts) = 100 samples: 299 are not checked, 500 are."""
    for Ts, n, checked in ((1e-3, 29, False), (1e-3, 30, False), (1e-3, 50, True), (1e-4, 299, False),
                           (1e-4, 500, True)):
        t = np.arange(n) * Ts
        lg = Log(t=t, y=50.0 * t**2, u=np.full(n, 1e-6), name="w")
        if checked:
            with pytest.raises(ConfigError, match="w: column u"):
                logs_mod.check_torque_unit(lg, 1e-3)
        else:
            logs_mod.check_torque_unit(lg, 1e-3)


def test_torque_sign_check_is_the_share_of_the_work_of_u_over_the_next_interval():
    """y steps of one quantum up each sample (q = 1e-3, 300 steps > 200 quanta); u[k] acts over
    [t[k], t[k+1]]: the work share is Σu[:-1]·dy / Σ|u[:-1]|·|dy|."""
    n, q = 301, 1e-3
    t = np.arange(n) * 1e-3
    y = q * np.arange(n)
    # share exactly −0.5 is accepted (the check is strict); below it refused
    u = np.r_[np.full(75, 1.0), np.full(225, -1.0), 1e6]     # the last torque acts on nothing
    share = float(u[:-1] @ np.diff(y)) / float(np.abs(u[:-1]) @ np.abs(np.diff(y)))
    assert share == -0.5
    logs_mod.check_torque_sign(Log(t=t, y=y, u=u, name="s"))
    u2 = np.r_[np.full(74, 1.0), np.full(226, -1.0), 1e6]
    work = float(u2[:-1] @ np.diff(y))
    with pytest.raises(ConfigError, match=re.escape(f"s: the torque does negative work on the axis (sum u·dy = "
                                                    f"{work:.3g} J, {100 * work / 0.3:.3g} % of sum |u·dy|)")):
        logs_mod.check_torque_sign(Log(t=t, y=y, u=u2, name="s"))
    # under 200 quanta of travel: not checked, whatever the sign
    short = Log(t=t[:200], y=y[:200], u=-np.ones(200), name="s")
    assert np.sum(np.abs(np.diff(short.y))) < 200 * q
    logs_mod.check_torque_sign(short)
    # exactly 200 quanta of travel is checked
    with pytest.raises(ConfigError, match="negative work"):
        logs_mod.check_torque_sign(Log(t=t[:201], y=y[:201], u=-np.ones(201), name="s"))


def test_sample_rates_within_one_percent_are_one_rate_and_beyond_name_both_logs():
    a = _log(20, Ts=1e-3, name="a")
    logs_mod.check_sample_rates([a, _log(20, Ts=1.0099e-3, name="b"), _log(20, Ts=0.9901e-3, name="c")])
    with pytest.raises(ConfigError, match=re.escape("c: sampled at 500 Hz (Ts = 0.002 s), a at 1000 Hz (Ts = 0.001 "
                                                    "s); the logs of one identification must share one sample rate")):
        logs_mod.check_sample_rates([a, _log(20, Ts=1.0e-3, name="b"), _log(20, Ts=2e-3, name="c")])
    with pytest.raises(ConfigError, match="b: sampled at"):
        logs_mod.check_sample_rates([a, _log(20, Ts=1.0102e-3, name="b")])


# ---------------------------------------------------------------- params


def test_parse_fix_reads_names_and_values_and_refuses_each_bad_entry_by_name():
    from frictionlab.ident.params import parse_fix

    assert parse_fix(None) == {} and parse_fix([]) == {}
    assert parse_fix([" Fc = 0.2", "sigma1=0", "sigma2=0", "Fs=0.2"]) == {"Fc": 0.2, "sigma1": 0.0, "sigma2": 0.0,
                                                                          "Fs": 0.2}
    cases = [
        (["m"], "--fix 'm' is invalid: must be NAME=VALUE with NAME one of ['m', 'sigma0', 'sigma1', 'sigma2', 'Fc', "
                "'Fs', 'vs']"),
        (["m=abc"], "--fix 'm=abc': value 'abc' is not a number"),
        (["m=0"], "--fix 'm=0': m = 0 is invalid: must be finite and > 0 [kg m^2]"),
        (["vs=inf"], "--fix 'vs=inf': vs = inf is invalid: must be finite and > 0 [rad/s]"),
        (["sigma1=-1"], "--fix 'sigma1=-1': sigma1 = -1 is invalid: must be finite and >= 0 [N m s/rad]"),
        (["sigma0=nan"], "--fix 'sigma0=nan': sigma0 = nan is invalid: must be finite and > 0 [N m/rad]"),
        (["Fc=0.1", "Fc=0.2"], "--fix 'Fc=0.2': Fc is fixed twice"),
        (["Fc=0.3", "Fs=0.2"], "--fix Fc = 0.3 > Fs = 0.2 is invalid: the Coulomb level must be <= the static one"),
    ]
    for items, msg in cases:
        with pytest.raises(ConfigError, match="^" + re.escape(msg) + "$"):
            parse_fix(items)


def test_plant_vector_and_vector_plant_are_inverse_in_param_names_order():
    from frictionlab.ident.params import PARAM_NAMES, plant_vector, vector_plant
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant

    assert PARAM_NAMES == ("m", "sigma0", "sigma1", "sigma2", "Fc", "Fs", "vs")
    plant = Plant(m=0.003, friction=LuGre(sigma0=300.0, sigma1=2.0, sigma2=0.01, Fc=0.2, Fs=0.3, vs=0.05))
    v = plant_vector(plant)
    assert v.dtype == float and v.tolist() == [0.003, 300.0, 2.0, 0.01, 0.2, 0.3, 0.05]
    assert vector_plant(v) == plant and vector_plant(list(v)) == plant


def test_physical_bounds_of_fixed_values_are_closed_and_named_with_the_numbers():
    from frictionlab.ident.params import check_fix_physical

    p = {"m": 0.0025, "sigma0": 400.0, "sigma1": 1.0, "sigma2": 0.0, "Fc": 0.2, "Fs": 0.3, "vs": 0.1}
    hi = 10 * 2 * math.sqrt(400.0 * 0.0025)                          # 20 N·m·s/rad
    assert hi == 20.0
    check_fix_physical({"sigma1": 20.0}, p, m_data=None, u_max=1.0)
    with pytest.raises(ConfigError, match=re.escape("--fix sigma1=20.1 is outside the physical bounds [0, 20] "
                                                    "N m s/rad: above 10x the critical damping 2·sqrt(sigma0·m) of "
                                                    "sigma0 = 400, m = 0.0025")):
        check_fix_physical({"sigma1": 20.1}, p, m_data=None, u_max=1.0)
    # m within [m_data/10, 10·m_data], both ends included; m_data None: not checked
    check_fix_physical({"m": 0.02}, p, m_data=0.002, u_max=1.0)
    check_fix_physical({"m": 0.0002}, p, m_data=0.002, u_max=1.0)
    check_fix_physical({"m": 1e6}, p, m_data=None, u_max=1.0)
    for m in (0.0201, 0.000199):
        with pytest.raises(ConfigError, match=re.escape(f"--fix m={m:g} is outside the physical bounds [0.0002, 0.02] "
                                                        f"kg m^2: the logs' accelerating windows imply m = 0.002 "
                                                        f"(within 10x)")):
            check_fix_physical({"m": m}, p, m_data=0.002, u_max=1.0)
    check_fix_physical({"Fc": 1.5}, p, m_data=None, u_max=1.0)
    with pytest.raises(ConfigError, match=re.escape("--fix Fc=1.51 is outside the physical bounds (0, 1.5] N m: above "
                                                    "1.5x the largest torque logged (1 N·m), yet the axis slid")):
        check_fix_physical({"Fc": 1.51}, p, m_data=None, u_max=1.0)
    check_fix_physical({}, p, m_data=0.002, u_max=1e-9)             # nothing fixed: nothing checked


# ---------------------------------------------------------------- checks


def _grid_log(n=400, Ts=2.0**-10, q=1e-4, name="g"):
    """A log on a grid of q, sampled at exactly 1024 Hz (Ts = 2^-10 s), with no steady run."""
    t = np.arange(n) * Ts
    return Log(t=t, y=q * np.floor(np.arange(n) / 4), u=np.zeros(n), name=name)


def _check(logs, p, evidence=None, which=None):
    from frictionlab.ident.checks import data_checks

    out = data_checks(logs, p, evidence)
    return out if which is None else next(c for c in out if c["check"] == which)


def test_encoder_check_boundaries_at_ten_and_two_counts():
    lg = _grid_log()
    q = lg.quantum
    assert q == pytest.approx(1e-4, rel=1e-9)
    for counts, ok, blind in ((10.0, True, []), (9.99, False, []), (2.0, False, []), (1.99, False, ["sigma0", "sigma1"])):
        p = {**PAPER_P, "sigma0": PAPER_P["Fs"] / (counts * q)}
        c = _check([lg], p, which="encoder_vs_presliding")
        assert (c["ok"], c["blind"]) == (ok, blind), counts
        assert c["sentence"].startswith(f"encoder quantum {q:.3g} rad vs presliding range Fs/sigma0 = "
                                        f"{counts * q:.3g} rad: {counts:.3g} counts")
    ideal = Log(t=lg.t, y=np.sin(lg.t), u=lg.u)
    c = _check([ideal], PAPER_P, which="encoder_vs_presliding")
    assert c == {"check": "encoder_vs_presliding", "ok": True, "blind": [],
                 "sentence": f"encoder: no quantisation detected; presliding range Fs/sigma0 = {0.39 / 280:.3g} rad"}


def test_encoder_check_takes_the_coarsest_quantum_of_the_logs():
    fine, coarse = _grid_log(q=1e-5), _grid_log(q=1e-3)
    c = _check([fine, coarse], PAPER_P, which="encoder_vs_presliding")
    assert c["sentence"].startswith(f"encoder quantum {1e-3:.3g} rad") and c["blind"] == ["sigma0", "sigma1"]


def test_the_presliding_logs_own_travel_overrules_a_start_that_passes():
    lg = _grid_log(q=1e-6)                       # 1393 counts over Fs/sigma0: fine by the start
    for seen, ok in ((9.5, False), (10.0, True)):
        c = _check([lg], PAPER_P, {"presliding_counts": seen, "log": "pre.csv"}, which="encoder_vs_presliding")
        assert c["ok"] is ok and c["blind"] == ([] if ok else ["sigma0", "sigma1"])
        if not ok:
            assert c["sentence"].endswith(" counts — but the presliding log pre.csv spans only 9.5 counts: sigma0 and "
                                          "sigma1 cannot be seen; use a finer encoder or a presliding log with >= 10 "
                                          "counts of travel below breakaway")
    # already blind by the start: the log's count adds nothing
    p = {**PAPER_P, "sigma0": PAPER_P["Fs"] / (1.5 * 1e-6)}
    c = _check([lg], p, {"presliding_counts": 1.0, "log": "pre.csv"}, which="encoder_vs_presliding")
    assert "but the presliding log" not in c["sentence"] and c["blind"] == ["sigma0", "sigma1"]


def test_rate_check_counts_samples_per_resonance_period_with_its_boundaries():
    lg = _grid_log()                                  # fs = 1024 Hz exactly
    for fr, ok, blind, tail in ((102.4, True, [], ""),
                                (128.0, False, [], " — under 10 samples per period: sigma1 is poorly resolved"),
                                (512.0, False, [], " — under 10 samples per period: sigma1 is poorly resolved"),
                                (513.0, False, ["sigma0", "sigma1"],
                                 " — below Nyquist: the resonance, sigma1 and sigma0 cannot be seen")):
        c = _check([lg], PAPER_P, {"resonance_hz": fr}, which="rate_vs_resonance")
        assert (c["ok"], c["blind"]) == (ok, blind), fr
        assert c["sentence"] == (f"sample rate 1024 Hz vs presliding resonance sqrt(sigma0/m)/2pi = {fr:.3g} Hz (from the "
                                 f"presliding travel and the sliding inertia): {1024 / fr:.3g} samples per period" + tail)
    # without evidence: the start's sqrt(sigma0/m)/2pi, and the fastest log's rate
    slow = _grid_log(Ts=2.0**-9)
    c = _check([slow, lg], PAPER_P, which="rate_vs_resonance")
    fr = math.sqrt(280 / 0.0025) / (2 * math.pi)
    assert c["sentence"] == (f"sample rate 1024 Hz vs presliding resonance sqrt(sigma0/m)/2pi = {fr:.3g} Hz: "
                             f"{1024 / fr:.3g} samples per period")


def test_an_unexcited_resonance_is_its_own_check_naming_the_band_to_drive():
    lg = _grid_log()
    ev = {"resonance_hz": 100.0, "excited": False, "log": "pre.csv", "band_fraction": 0.0012}
    c = _check([lg], PAPER_P, ev, which="resonance_excited")
    assert c == {"check": "resonance_excited", "ok": False, "blind": ["sigma1"], "sentence": (
        "pre.csv: its torque puts 0.12 % of its power near the presliding resonance (100 Hz): the resonance is not "
        "excited, so sigma1 (the bristle damping) cannot be seen; add a chirp through it, below breakaway (e.g. "
        "0.15·Fs from 25 to 256 Hz, as frictionlab experiment --kind presliding)")}
    # the upper end is 4·f_r where that is under a quarter of the rate
    c = _check([lg], PAPER_P, {**ev, "resonance_hz": 40.0}, which="resonance_excited")
    assert "from 10 to 160 Hz" in c["sentence"]
    names = lambda ev: [c["check"] for c in _check([lg], PAPER_P, ev)]
    assert names({**ev, "excited": True}) == ["encoder_vs_presliding", "rate_vs_resonance", "steady_vs_stribeck"]
    assert "resonance_excited" in names({**ev, "resonance_hz": 512.0})          # ratio exactly 2
    assert "resonance_excited" not in names({**ev, "resonance_hz": 513.0})      # below Nyquist: blind anyway
    assert "resonance_excited" not in names({k: v for k, v in ev.items() if k != "excited"})


def test_steady_check_is_the_slowest_steady_window_against_vs():
    t = np.arange(1000) * 1e-3
    steady = Log(t=t, y=-0.05 * t, u=np.full(1000, -0.3), name="s")      # one steady run at -0.05 rad/s
    for vs, ok in ((0.051, True), (0.049, False)):
        c = _check([steady], {**PAPER_P, "vs": vs}, which="steady_vs_stribeck")
        assert c["ok"] is ok and c["blind"] == []
        assert c["sentence"].startswith(f"slowest steady velocity 0.05 rad/s vs Stribeck velocity vs = {vs:.3g} rad/s")
        assert c["sentence"].endswith("" if ok else " — no steady run below vs: Fs and vs are seen in transients only; "
                                                    "add slower constant-velocity runs")
    still = Log(t=t, y=np.zeros(1000), u=np.zeros(1000))
    c = _check([still], PAPER_P, which="steady_vs_stribeck")
    assert c["ok"] is False and c["sentence"].startswith("slowest steady velocity inf rad/s")


def test_breakaway_needs_more_than_two_hundred_quanta_of_travel():
    from frictionlab.ident.checks import check_breakaway

    q, n = 2.0**-13, 400                          # binary: the grid and its steps are exact
    t = np.arange(n) * 1e-3
    ramp = lambda counts, name: Log(t=t, y=q * np.floor(np.linspace(0, counts, n)), u=np.zeros(n), name=name)
    assert np.ptp(ramp(200, "a").y) == 200 * ramp(200, "a").quantum
    check_breakaway([ramp(200, "a"), ramp(201, "b")])
    with pytest.raises(ConfigError, match=r"^a, b: too short or too still to contain a breakaway \(every log moves less "
                                          r"than 200 encoder quanta or lasts under 0\.2 s\); Fc, Fs and vs need at least "
                                          r"one log in which the axis slides \(a stribeck or excitation log\)$"):
        check_breakaway([ramp(200, "a"), ramp(100, "b")])
    # an ideal sensor: the quantum is taken as 1e-9 rad
    check_breakaway([Log(t=t, y=2.1e-7 * t / t[-1], u=np.zeros(n))])
    with pytest.raises(ConfigError):
        check_breakaway([Log(t=t, y=1.9e-7 * np.sin(t / t[-1] * np.pi / 2), u=np.zeros(n))])


# ---------------------------------------------------------------- experiments


def _plant(**fr):
    from frictionlab.model.friction import LuGre
    from frictionlab.model.plant import Plant

    return Plant(m=0.0025, friction=LuGre(**{"sigma2": 0.005, **fr}))


def test_setup_refuses_each_bad_field_with_its_value():
    from frictionlab.ident.experiments import Setup

    Setup(Ts=0.01)
    Setup(Ts=1e-6, encoder_counts=None, noise_std=0.0, torque_noise_std=0.0)
    for Ts in (0.0, -1e-3, 0.0100001, math.inf, "1e-3"):
        with pytest.raises(ConfigError, match=re.escape(f"sampling.Ts = {Ts!r} is invalid for an identification "
                                                        f"experiment: must be in (0, 0.01] s")):
            Setup(Ts=Ts)
    for s in (-1e-9, math.nan, math.inf):
        with pytest.raises(ConfigError, match=re.escape(f"torque noise = {s!r} is invalid: must be a finite number >= 0 "
                                                        f"[N·m]")):
            Setup(torque_noise_std=s)
    with pytest.raises(ConfigError, match="sampling.encoder_counts = 0 is invalid"):
        Setup(encoder_counts=0)
    with pytest.raises(ConfigError, match="sampling.noise_std = -1 is invalid"):
        Setup(noise_std=-1)


def test_smoothstep_is_the_quintic_clipped_to_the_unit_interval():
    from frictionlab.ident.experiments import _smooth

    s = np.array([-1.0, 0.0, 0.25, 0.5, 0.75, 1.0, 2.0])
    ref = np.array([0.0, 0.0, 0.103515625, 0.5, 0.896484375, 1.0, 1.0])     # 6s^5 - 15s^4 + 10s^3
    np.testing.assert_allclose(_smooth(s), ref, rtol=0, atol=1e-15)


def test_stribeck_levels_are_geometric_from_half_vs_to_twenty_vs_or_two():
    from frictionlab.ident.experiments import stribeck_levels

    np.testing.assert_allclose(stribeck_levels(_plant(vs=0.01)), np.geomspace(0.005, 2.0, 10), rtol=1e-15)
    np.testing.assert_allclose(stribeck_levels(_plant(vs=0.2), n=4), [0.1, 0.1 * 40 ** (1 / 3), 0.1 * 40 ** (2 / 3), 4.0],
                               rtol=1e-12)


def test_stribeck_rows_hold_each_level_after_a_smooth_move_fast_to_slow_both_ways():
    from frictionlab.ident.experiments import stribeck_levels, stribeck_rows

    plant, Ts, hold, move = _plant(vs=0.1), 1e-3, 0.05, 0.02
    rows = stribeck_rows(plant, Ts, hold=hold, move=move)
    lv = stribeck_levels(plant)[::-1]
    targets = [0.0, *lv, *(-lv), 0.0]
    zmax = 0.39 / 280.0
    nm = 20
    lengths = [nm + round((hold if b == 0.0 else max(hold, 4 * zmax / abs(b))) / Ts) for b in targets[1:]]
    assert lengths[0] == 70 and lengths[9] == 20 + round(4 * zmax / 0.05 / Ts)      # the slowest level held longer
    starts = np.r_[0, np.cumsum(lengths)[:-1]]
    vr = rows["vr"]
    assert len(vr) == sum(lengths) and set(rows) == {"xr", "vr", "uff", "kp", "kd"}
    for a, b, s, L in zip(targets[:-1], targets[1:], starts, lengths):
        assert vr[s] == pytest.approx(a, abs=1e-15)              # each segment starts at the old level
        np.testing.assert_allclose(vr[s + nm:s + L], b, rtol=1e-15, atol=1e-15)   # and holds the new one
    np.testing.assert_allclose(rows["xr"], si.cumulative_trapezoid(vr, dx=Ts, initial=0.0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(rows["uff"], 0.0025 * np.gradient(vr, Ts), rtol=1e-15, atol=1e-15)
    kd = 0.8 * 0.0025 / Ts
    np.testing.assert_array_equal(rows["kd"], np.full(len(vr), kd))
    np.testing.assert_allclose(rows["kp"], kd**2 / (4 * 0.0025), rtol=1e-15)
    # the defaults: 0.5 s holds, 0.1 s moves
    d = stribeck_rows(plant, Ts)["vr"]
    assert len(d) == sum(100 + round((0.5 if b == 0.0 else max(0.5, 4 * zmax / abs(b))) / Ts) for b in targets[1:])


def test_presliding_rows_are_a_triangle_to_half_fs_then_a_logarithmic_chirp():
    from frictionlab.ident.experiments import presliding_rows

    for Ts, f1 in ((1e-3, 200.0), (2e-3, 125.0)):
        u = presliding_rows(_plant(), Ts)["uff"]
        t = np.arange(len(u)) * Ts
        assert len(u) == round(4.4 / Ts)
        rest = (t < 0.2 - Ts / 2) | (t > 4.2 + Ts / 2)
        assert np.all(u[rest] == 0.0)
        k = lambda s: round(s / Ts)
        assert u[k(0.7)] == pytest.approx(0.195, rel=1e-9) and u[k(1.7)] == pytest.approx(-0.195, rel=1e-9)
        assert u[k(0.45)] == pytest.approx(0.0975, rel=1e-9)                     # a quarter way up
        assert u[k(2.0)] == pytest.approx(-0.4 * 0.195, rel=1e-9)                # on the way back: 4·0.9 − 4
        tc = t - 2.2
        mid = (tc >= 0.1) & (tc <= 1.9)
        # scipy's logarithmic chirp cos(phase − 90°) = sin(phase), f0 = 2 Hz to f1 over 2 s
        ref = 0.15 * 0.39 * ss.chirp(tc[mid], f0=2.0, t1=2.0, f1=f1, method="logarithmic", phi=-90)
        np.testing.assert_allclose(u[mid], ref, rtol=0, atol=1e-9)
        assert np.max(np.abs(u[(tc > 0) & (tc < 0.1)])) < 0.15 * 0.39              # the envelope's rise
        assert u[k(2.2)] == 0.0 and abs(u[k(2.2) + 1]) < 1e-6


def test_excitation_rows_are_seven_seconds_with_the_papers_damping():
    from frictionlab.ident.experiments import excitation_rows

    rows = excitation_rows(_plant(), 1e-3)
    assert {k: len(v) for k, v in rows.items()} == {"xr": 7000, "vr": 7000, "kp": 7000, "kd": 7000}
    np.testing.assert_array_equal(rows["kd"], 0.015)
    t = np.arange(4000) * 1e-3
    np.testing.assert_allclose(rows["xr"][:4000], 0.4 * np.sin(np.pi * t), atol=1e-15)
    np.testing.assert_allclose(rows["vr"][4000:], 0.1)
    x_end = 0.4 * math.sin(np.pi * 3.999) + 0.4 * np.pi * math.cos(np.pi * 3.999) * 1e-3
    np.testing.assert_allclose(rows["xr"][4000:], x_end + 0.1 * np.arange(3000) * 1e-3, rtol=1e-12, atol=1e-15)


def test_make_experiment_refuses_unknown_kinds_and_bad_seeds():
    from frictionlab.ident.experiments import make_experiment

    with pytest.raises(ConfigError, match=re.escape("--kind = 'chirp' is invalid: must be one of ['stribeck', "
                                                    "'presliding', 'excitation']")):
        make_experiment(_plant(), "chirp")
    for seed in (-1, True, 1.0, "1"):
        with pytest.raises(ConfigError, match=re.escape(f"--seed = {seed!r} is invalid: must be an integer >= 0")):
            make_experiment(_plant(), "presliding", seed=seed)


@pytest.fixture(scope="module")
def noisy_presliding():
    from frictionlab.ident.experiments import Setup, make_experiment

    setup = Setup(encoder_counts=None, noise_std=1e-5, torque_noise_std=2e-3)
    return make_experiment(_plant(), "presliding", setup, seed=3, states=True), setup


def test_experiment_noise_is_drawn_from_the_seed_and_kind_position_then_torque(noisy_presliding):
    """Ideal encoder: y − x is the position noise; open loop: u − u_ff is the torque noise, both
    the draws of default_rng([seed, index of the kind]) in that order."""
    from frictionlab.ident.experiments import presliding_rows

    (log, truth), setup = noisy_presliding
    N = len(log.t)
    rng = np.random.default_rng([3, 1])
    n_y, w_u = rng.standard_normal(N) * 1e-5, rng.standard_normal(N) * 2e-3
    np.testing.assert_allclose(log.y - truth["states"][0], n_y, rtol=0, atol=1e-15)
    np.testing.assert_allclose(log.u - presliding_rows(_plant(), 1e-3)["uff"], w_u, rtol=0, atol=1e-15)


def test_experiment_truth_and_meta_describe_the_run(noisy_presliding):
    (log, truth), setup = noisy_presliding
    X = truth.pop("states")
    assert X.shape == (3, 4400) and np.all(X[:, 0] == 0.0)
    assert truth == {"kind": "presliding", "params": {"m": 0.0025, "sigma0": 280.0, "sigma1": 1.0, "sigma2": 0.005,
                                                      "Fc": 0.22, "Fs": 0.39, "vs": 0.1},
                     "x0": [0.0, 0.0, 0.0], "Ts": 1e-3, "encoder_counts": None, "noise_std": 1e-5,
                     "torque_noise_std": 2e-3, "seed": 3, "max_abs_v": float(np.max(np.abs(X[1]))),
                     "max_abs_z_over_zmax": float(np.max(np.abs(X[2])) / (0.39 / 280.0))}
    assert 0.1 < truth["max_abs_z_over_zmax"] < 1.0          # presliding: below breakaway
    truth["states"] = X
    assert log.meta == {"Ts": "0.001", "encoder_counts": "None", "seed": "3",
                        "source": "frictionlab experiment (synthetic)"}
    assert log.kind == "presliding" and log.name == "presliding"


def test_experiment_positions_are_on_the_encoder_grid():
    from frictionlab.ident.experiments import Setup, make_experiment

    log, truth = make_experiment(_plant(), "excitation", Setup(encoder_counts=4096), seed=0, states=True)
    q = 2 * np.pi / 4096
    np.testing.assert_allclose(log.y, q * np.floor(truth["states"][0] / q + 0.5), rtol=0, atol=1e-12)
    assert truth["encoder_counts"] == 4096 and log.meta["encoder_counts"] == "4096"
    assert "states" not in make_experiment(_plant(), "presliding")[1]


def test_truth_sidecar_is_beside_the_log_as_indented_json(tmp_path):
    import json

    from frictionlab.ident.experiments import truth_path, write_truth

    assert truth_path("a/b.csv") == type(tmp_path)("a/b.truth.json")
    assert truth_path(tmp_path / "x.y.csv") == tmp_path / "x.y.truth.json"
    write_truth({"a": 1, "b": [1, 2]}, tmp_path / "log.csv")
    assert (tmp_path / "log.truth.json").read_text() == json.dumps({"a": 1, "b": [1, 2]}, indent=2) + "\n"


# ---------------------------------------------------------------- runner


def _lugre_rhs(p):
    def f(x, u):
        v, z = x[1], x[2]
        g = p["Fc"] + (p["Fs"] - p["Fc"]) * math.exp(-(v / p["vs"]) ** 2)
        zd = v - p["sigma0"] * abs(v) / g * z
        F = p["sigma0"] * z + p["sigma1"] * zd + p["sigma2"] * v
        return np.array([v, (u - F) / p["m"], zd])
    return f


def _zoh_replay(p, x0, u, Ts):
    """Exact (scipy, rtol 1e-11) states at every sample for torques u held per sample."""
    f = _lugre_rhs(p)
    xs, x = [], np.asarray(x0, float)
    for uk in u:
        xs.append(x)
        x = si.solve_ivp(lambda t, s: f(s, uk), (0, Ts), x, method="DOP853", rtol=1e-11, atol=1e-14).y[:, -1]
    return np.array(xs).T, x


def test_runner_closes_the_loop_on_the_true_states_and_matches_an_exact_replay():
    """120 samples (two full blocks of 50 and a padded one), a PD on the true states from a
    non-zero x0: u[k] = u_ff + kp·(x_r − x) + kd·(v_r − v) + w; the states match scipy's replay of
    the logged torque (RK4 at 20 substeps of 50 µs)."""
    from frictionlab.ident.runner import run

    p, Ts, N = {**PAPER_P, "vs": 0.1}, 1e-3, 120
    rng = np.random.default_rng(2)
    rows = {"xr": 1e-4 * np.ones(N), "vr": np.full(N, 0.01), "uff": 0.05 * np.sin(np.arange(N) / 10),
            "kp": np.full(N, 50.0), "kd": np.full(N, 0.2), "w_u": 1e-3 * rng.normal(size=N)}
    x0 = (2e-4, -0.01, 1e-4)
    out = run(_plant(vs=0.1), Ts, rows, qstep=0.0, x0=x0)
    assert set(out) == {"t", "y", "u", "u_true", "x", "v", "z"} and all(len(v) == N for v in out.values())
    np.testing.assert_array_equal(out["t"], np.arange(N) * Ts)
    assert (out["x"][0], out["v"][0], out["z"][0]) == x0
    u_ref = rows["uff"] + 50.0 * (1e-4 - out["x"]) + 0.2 * (0.01 - out["v"]) + rows["w_u"]
    np.testing.assert_allclose(out["u"], u_ref, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(out["u_true"], out["u"])
    np.testing.assert_array_equal(out["y"], out["x"])                      # qstep 0: the ideal sensor
    X, _ = _zoh_replay(p, x0, out["u"], Ts)
    # x and z to 1e-9 rad; v to 2e-8 rad/s: RK4 is first order locally across the kink of |v| where
    # the velocity reverses inside a sample (measured 6e-9 there, 1e-12 elsewhere)
    np.testing.assert_allclose(out["x"], X[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(out["v"], X[1], rtol=0, atol=2e-8)
    np.testing.assert_allclose(out["z"], X[2], rtol=0, atol=1e-9)


def test_runner_rounds_position_plus_noise_to_the_encoder_grid_and_missing_rows_are_zero():
    from frictionlab.ident.runner import run

    N, q = 60, 1e-3
    n_y = np.linspace(-0.0026, 0.0031, N)
    out = run(_plant(), 1e-3, {"n_y": n_y}, qstep=q)
    np.testing.assert_array_equal(out["u"], 0.0)                           # no torque rows: u = 0, at rest
    np.testing.assert_array_equal(out["x"], 0.0)
    np.testing.assert_allclose(out["y"], q * np.floor(n_y / q + 0.5), rtol=0, atol=1e-15)
    assert out["y"][0] == -0.003 and out["y"][-1] == pytest.approx(0.003)


# ---------------------------------------------------------------- initial


def test_windows_fit_a_parabola_per_half_overlapping_window():
    """y = 0.3 + 2t + 5t² exactly: each window's velocity is the derivative at its centre sample
    and its acceleration 10, to round-off; u's mean and the steady flag per window."""
    from frictionlab.ident.initial import windows

    n, Ts = 300, 1e-3
    t = np.arange(n) * Ts
    lg = Log(t=t, y=0.3 + 2 * t + 5 * t**2, u=0.1 + 0.02 * t)
    W = windows(lg, 0.1)                                   # w = 100 samples, hop 50
    assert W.shape == ((n - 100) // 50 + 1, 4)
    starts = np.arange(0, n - 100 + 1, 50)
    np.testing.assert_allclose(W[:, 0], 2 + 10 * t[starts + 50], rtol=1e-9)
    np.testing.assert_allclose(W[:, 1], 10.0, rtol=1e-7)
    np.testing.assert_allclose(W[:, 2], [np.mean(lg.u[s:s + 100]) for s in starts], rtol=1e-12)
    assert np.all(W[:, 3] == 0.0)                          # |a|·dur = 0.99 > 5 % of v: accelerating
    # windows of at least 10 samples, however short asked: 0.004 s -> 10, hop 5
    assert len(windows(lg, 0.004)) == (n - 10) // 5 + 1
    assert len(windows(lg, 0.02)) == (n - 20) // 10 + 1


def test_a_window_is_steady_when_it_travels_eight_quanta_at_constant_velocity_and_torque():
    from frictionlab.ident.initial import windows

    n, Ts, q = 200, 1e-3, 2.0**-14
    t = np.arange(n) * Ts
    dur = 99 * Ts                                          # a window's time span (100 samples)
    fine = lambda v, u: Log(t=t, y=v * t, u=u, name="s")    # ideal sensor: quantum taken as 1e-9
    assert np.all(windows(fine(8e-6 / dur, np.full(n, 0.3)), 0.1)[:, 3] == 1.0)
    # torque drift: |du| over the window <= 1 % of the mean torque
    slope_ok, slope_bad = 0.0099 * 0.3 / dur, 0.0101 * 0.3 / dur
    W_ok = windows(fine(0.5, 0.3 + slope_ok * (t - t[50])), 0.1)
    W_bad = windows(fine(0.5, 0.3 + slope_bad * (t - t[50])), 0.1)
    assert W_ok[0, 3] == 1.0 and W_bad[0, 3] == 0.0
    # travel of 8 quanta of the encoder's grid: a ramp of 8.1 counts over the window fits a travel
    # of 8.17 quanta (steady), one of 7.9 counts 7.996 (not)
    grid = lambda counts: Log(t=t, y=q * np.round(counts * t / dur), u=np.full(n, 0.3), name="g")
    assert windows(grid(8.1), 0.1)[0, 3] == 1.0 and windows(grid(7.9), 0.1)[0, 3] == 0.0
    # acceleration: |a|·dur <= 5 % of |v|
    acc = lambda a: Log(t=t, y=0.5 * (t - t[50]) + 0.5 * a * (t - t[50]) ** 2, u=np.full(n, 0.3), name="a")
    assert windows(acc(0.049 * 0.5 / dur), 0.1)[0, 3] == 1.0 and windows(acc(0.051 * 0.5 / dur), 0.1)[0, 3] == 0.0
    assert windows(acc(-0.051 * 0.5 / dur), 0.1)[0, 3] == 0.0


def test_static_map_is_the_models_steady_friction():
    from frictionlab.ident.initial import static_map

    v = np.array([-1.0, -0.05, 0.0, 0.02, 0.3])
    Fc, Fs, vs, s2 = 0.2, 0.35, 0.05, 0.01
    ref = np.sign(v) * (Fc + (Fs - Fc) * np.exp(-(v / vs) ** 2)) + s2 * v
    np.testing.assert_allclose(static_map(v, Fc, Fs, vs, s2), ref, rtol=1e-15)


def test_static_map_fit_recovers_the_map_of_one_direction_with_a_falling_branch():
    """Exact points, positive velocities only, dense near vs: the robust fit returns the truth."""
    from frictionlab.ident.initial import fit_static_map

    Fc, Fs, vs, s2 = 0.3, 0.5, 0.04, 0.02
    v = np.geomspace(0.01, 3.0, 16)
    F = Fc + (Fs - Fc) * np.exp(-(v / vs) ** 2) + s2 * v
    assert fit_static_map(v, F) == pytest.approx((Fc, Fs, vs, s2), rel=1e-5)
    # a negative viscous trend is clipped to σ2 = 0
    got = fit_static_map(v, Fc + (Fs - Fc) * np.exp(-(v / vs) ** 2) - 0.01 * v)
    assert got[3] == 0.0


def _zoh_linear(m, c, k, u, Ts):
    """m·θ'' + c·θ' + k·θ = u, u held per sample: θ at every sample by the exact matrix exponential."""
    import scipy.linalg as sla

    A = np.array([[0.0, 1.0], [-k / m, -c / m]])
    E = sla.expm(np.block([[A, np.array([[0.0], [1.0 / m]])], [np.zeros((1, 3))]]) * Ts)
    Ad, Bd = E[:2, :2], E[:2, 2]
    x, y = np.zeros(2), []
    for uk in u:
        y.append(x[0])
        x = Ad @ x + Bd * uk
    return np.array(y)


def test_presliding_fit_recovers_mass_stiffness_and_damping_of_a_resonant_response():
    """A linear spring-mass-damper (m 0.0025, k 280, c 1.0: damping ratio 0.6, 53 Hz) driven by a
    sum of sines through its resonance, exact ZOH: m, σ0 = k and σ1 = c − σ2."""
    from frictionlab.ident.initial import presliding_fit

    Ts, n = 1e-3, 800
    t = np.arange(n) * Ts
    u = 0.05 * (np.sin(2 * np.pi * 20 * t) + np.sin(2 * np.pi * 55 * t) + np.sin(2 * np.pi * 110 * t))
    y = _zoh_linear(0.0025, 1.0, 280.0, u, Ts)
    lg = Log(t=t, y=y + 1e-3, u=u + 0.2, name="pre")        # offsets: the fit takes y, u from their start
    m, k, s1 = presliding_fit(lg, 0.001, 0.2, 0.39)
    # 1e-4: least_squares' default tolerances stop there (measured 1.6e-5 on m)
    assert (m, k, s1) == pytest.approx((0.0025, 280.0, 0.8), rel=1e-4)
    # a viscous start above the bristle damping leaves 5 % of it
    assert presliding_fit(lg, 0.001, 2.0, 0.39)[2] == pytest.approx(0.05 * 1.0, rel=1e-4)


def test_presliding_travel_is_none_for_a_short_rise_or_a_backwards_one():
    from frictionlab.ident.initial import presliding_travel

    q, k = 2.0**-14, np.arange(200)
    # the rise to 0.5·Fs within 29 samples (the first over 0.5·Fs at sample 29): too short
    lg = Log(t=k * 1e-3, y=q * (k // 2), u=k / 56, name="r")
    assert presliding_travel(lg, 1.0) == (None, pytest.approx(14.0))
    # 2 counts over the rise: under 3
    lg = Log(t=k * 1e-3, y=q * np.minimum(k // 40, 2), u=0.004 * k, name="r")
    assert presliding_travel(lg, 1.0) == (None, pytest.approx(2.0))
    # position moving against the torque: no positive stiffness
    lg = Log(t=k * 1e-3, y=-q * (k // 5), u=0.002 * k, name="r")
    k_sec, counts = presliding_travel(lg, 1.0)
    assert k_sec is None and counts == pytest.approx(39.0)


def test_resonance_excitation_is_the_band_share_of_the_torque_power_and_its_density_over_the_top_band():
    """Two tones on exact bins (2000 samples at 1 kHz: 0.5 Hz bins): 50 Hz (amplitude 1) in the
    band [f_r/2, 2f_r] of f_r = 50, 450 Hz (0.01) in the top fifth (>= 400 Hz)."""
    from frictionlab.ident.initial import resonance_excitation

    n, Ts = 2000, 1e-3
    t = np.arange(n) * Ts
    u = np.sin(2 * np.pi * 50 * t) + 0.01 * np.sin(2 * np.pi * 450 * t)
    frac, over = resonance_excitation(Log(t=t, y=np.zeros(n), u=u), 50.0)
    f = np.fft.rfftfreq(n, Ts)
    P = np.abs(np.fft.rfft(u - np.polyval(np.polyfit(t, u, 1), t))) ** 2
    P[1:-1] *= 2
    band, top = (f >= 25) & (f <= 100), f >= 400
    assert band.sum() == 151 and top.sum() == 201
    assert frac == pytest.approx(P[band].sum() / P[1:].sum(), rel=1e-9)
    assert frac == pytest.approx(1 / 1.0001, rel=1e-3)        # the detrend leaks 1e-4 of the tone
    assert over == pytest.approx(P[band].mean() / P[top].mean(), rel=1e-6)
    assert over == pytest.approx((1 / 151) / (1e-4 / 201), rel=1e-3)
    # a torque without power; a band between the bins holds none
    assert resonance_excitation(Log(t=t, y=np.zeros(n), u=np.zeros(n)), 50.0) == (0.0, 0.0)
    assert resonance_excitation(Log(t=t, y=np.zeros(n), u=u), 0.2) == (0.0, 0.0)


# ---------------------------------------------------------------- fit: the pure parts


def test_fastest_rate_is_the_largest_of_the_bristle_the_damping_and_the_resonance():
    from frictionlab.ident.fit import fastest_rate

    p = {"m": 0.01, "sigma0": 100.0, "sigma1": 0.0, "sigma2": 0.0, "Fc": 0.5, "Fs": 0.25, "vs": 0.1}
    assert fastest_rate(p, 2.0) == pytest.approx(100 * 2 / 0.25)                 # σ0·vmax/min(Fc, Fs)
    assert fastest_rate(p, 0.0) == pytest.approx(100.0)                          # √(σ0/m)
    assert fastest_rate({**p, "sigma1": 3.0, "sigma2": 1.0}, 0.0) == pytest.approx(7 / 0.01)
    assert fastest_rate({**p, "m": -0.01}, 0.0) == pytest.approx(100.0)           # magnitudes of a bad trial
    assert fastest_rate({**p, "Fc": -0.2}, 1.0) == pytest.approx(100 / 0.2)
    assert fastest_rate({**p, "sigma0": -100.0, "m": 1.0}, 2.0) == pytest.approx(800.0)
    assert fastest_rate({**p, "m": 0.0, "sigma0": 0.0}, 0.0) == 0.0               # no division by zero


def test_substeps_meet_the_step_bound_and_rk4_stability_with_margin_up_to_the_cap():
    from frictionlab.ident.fit import MAX_SUBSTEPS, substeps

    assert MAX_SUBSTEPS == 32
    slow = {"m": 1.0, "sigma0": 1.0, "sigma1": 0.0, "sigma2": 0.0, "Fc": 1.0, "Fs": 1.0, "vs": 0.1}
    assert substeps(1e-3, 250e-6, slow, 0.0) == 4                 # Ts/h = 4 (to 1e-9)
    assert substeps(1e-3, 3e-4, slow, 0.0) == 4                   # ceil(3.33)
    assert substeps(1e-3, 1.0, slow, 0.0) == 1
    # rate 10000 1/s (σ0·vmax/Fc): ceil(1.5·1e-3·1e4/2.78) = 6
    fast = {**slow, "sigma0": 1e4}
    assert substeps(1e-3, 1.0, fast, 1.0) == math.ceil(1.5 * 10 / 2.78) == 6
    assert substeps(1e-3, 1.0, {**slow, "sigma0": 1e6}, 1.0) == 32
    assert substeps(1e-3, 1e-5, {**slow, "sigma0": 1e6}, 1.0) == 100   # the step bound is not capped


def test_chatter_runs_are_runs_of_intervals_with_two_loaded_crossings_joined_over_short_gaps():
    """M = 10: intervals 1, 2, 3 with two loaded crossings each (a run of 3, 6 crossings);
    interval 6 with two crossings at a load of exactly CHATTER_LOAD (not loaded); interval 7 with
    one loaded crossing (a clean reversal); intervals 9, 13 (4 crossings), 17, each gap under 5
    intervals, joined (9 to 18, 8 crossings); interval 23 with two, 5 after the run's end: alone,
    too short; intervals 30, 31 (a run of 2): too short."""
    from frictionlab.ident.fit import CHATTER_LOAD, chatter_runs

    p = {"m": 1.0, "sigma0": 1.0, "sigma1": 0.0, "sigma2": 0.0, "Fc": 1.0, "Fs": 1.0, "vs": 0.1}   # g = 1
    N, M = 400, 10
    cross = {13, 15, 23, 25, 33, 35, 63, 65, 75, 93, 95, 133, 134, 136, 137, 173, 175, 233, 235, 303, 305, 313, 315}
    v = np.cumprod([(-1.0 if i in cross else 1.0) for i in range(N)])
    z = np.full(N, 0.6)
    z[60:70] = CHATTER_LOAD
    xs = np.vstack([np.zeros(N), v, z])
    assert chatter_runs(xs, p, M) == [(1, 4, 6), (9, 18, 8)]
    # a log length off the interval grid: the last partial interval still counts
    assert chatter_runs(xs[:, :395], p, M) == [(1, 4, 6), (9, 18, 8)]
    # the load is |z|·σ0/g(v): with g = 1.3, z = 0.6 loads 0.46, under CHATTER_LOAD
    assert chatter_runs(xs, {**p, "Fc": 1.3, "Fs": 1.3}, M) == []


def test_state_guess_is_the_position_its_savgol_velocity_and_the_implicit_euler_bristle():
    """A constant velocity v: the Savitzky-Golay derivative is v exactly, and the implicit Euler
    bristle z_k = (z_{k−1} + Ts·v)/(1 + Ts·r) from 0 is (v/r)·(1 − (1 + Ts·r)^−k), r = σ0|v|/g(v)."""
    from frictionlab.ident.fit import state_guess

    p = {"m": 0.0025, "sigma0": 280.0, "sigma1": 1.0, "sigma2": 0.0, "Fc": 0.22, "Fs": 0.39, "vs": 0.1}
    Ts, n, v = 1e-3, 60, -0.05
    t = np.arange(n) * Ts
    lg = Log(t=t, y=0.1 + v * t, u=np.zeros(n))
    X = state_guess(lg, p)
    g = 0.22 + 0.17 * math.exp(-(v / 0.1) ** 2)
    r = 280.0 * abs(v) / g
    k = np.arange(n)
    np.testing.assert_array_equal(X[0], lg.y)
    np.testing.assert_allclose(X[1], v, rtol=1e-9)
    np.testing.assert_allclose(X[2], (v / r) * (1 - (1 + Ts * r) ** -k), rtol=1e-9, atol=1e-15)
    # a sine: the velocity is scipy's quadratic Savitzky-Golay derivative over 11 samples
    lg = Log(t=t, y=np.sin(20 * t), u=np.zeros(n))
    np.testing.assert_allclose(state_guess(lg, p)[1], ss.savgol_filter(lg.y, 11, 2, deriv=1, delta=Ts), rtol=1e-12)


def test_interval_function_is_rk4_of_the_lugre_axis_with_the_torque_held_per_sample():
    """8 samples from a sliding state: the positions (and, with ``states``, every state) agree with
    scipy's exact replay to RK4's error at 4 substeps (measured 1e-11 rad; bound 1e-9)."""
    from frictionlab.ident.fit import interval_function

    p = {"m": 0.0025, "sigma0": 280.0, "sigma1": 1.0, "sigma2": 0.005, "Fc": 0.22, "Fs": 0.39, "vs": 0.1}
    M, Ts = 8, 1e-3
    u = 0.3 + 0.05 * np.arange(M)
    x0 = [0.01, 0.2, 0.5e-3]
    X, x_end = _zoh_replay(p, x0, u, Ts)
    P = [p[k] for k in ("m", "sigma0", "sigma1", "sigma2", "Fc", "Fs", "vs")]
    xe, y = interval_function(M, 4)(x0, P, u.reshape(1, -1), Ts)
    np.testing.assert_allclose(np.asarray(y).ravel(), X[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(xe).ravel(), x_end, rtol=1e-6, atol=1e-9)
    F = interval_function(M, 4, states=True)
    assert F.name_out() == ["x_end", "y", "xs"] and interval_function(M, 4).name_out() == ["x_end", "y"]
    _, y2, xs = F(x0, P, u.reshape(1, -1), Ts)
    np.testing.assert_allclose(np.asarray(xs), X, rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(np.asarray(y2), np.asarray(y))
    # more substeps: closer to the exact end state
    xe8 = np.asarray(interval_function(M, 8)(x0, P, u.reshape(1, -1), Ts)[0]).ravel()
    assert np.abs(xe8 - x_end).max() < np.abs(np.asarray(xe).ravel() - x_end).max()


# ---------------------------------------------------------------- fit: evaluated and short fits


@pytest.fixture(scope="module")
def excitation():
    """The paper axis's noise-free excitation experiment (2^16 counts, seed 0) and its truth."""
    from frictionlab.ident.experiments import make_experiment

    return make_experiment(_plant(), "excitation", seed=0, states=True)


def _cut(log, a, b, name):
    return Log(t=log.t[a:b], y=log.y[a:b], u=log.u[a:b], kind=log.kind, name=name)


def test_an_evaluated_fit_lays_out_one_node_per_interval_and_log_and_scales_the_residuals(excitation):
    """Two logs (400 and 410 samples, intervals of 20: 20 + 21 nodes, the second log's first node
    41 − 21 = 20), evaluated at the true parameters and states: the residuals are the true position
    minus the encoder's to the fit model's RK4 error, the continuity defects below 1 % of σ_r."""
    from frictionlab.ident.fit import fit

    log, truth = excitation
    p, X = truth["params"], truth["states"]
    logs = [_cut(log, 0, 400, "a"), _cut(log, 400, 810, "b")]
    res = fit(logs, p, optimise=False, states=[X[:, :400], X[:, 400:810]])
    j = res.jac
    q = 2 * np.pi / 65536
    assert (res.status, res.continuity, res.iterations, res.success) == ("evaluated", "exact", 0, True)
    assert res.free == tuple(p) and res.params == p
    assert (j["nf"], j["K"], j["first"], j["n_eps"], j["s_u"], j["stages"]) == (7, 41, [0, 20], 0, None, [])
    assert math.isinf(j["W"]) and j["eps"].size == 0
    assert j["sig_r"] == pytest.approx(q / math.sqrt(12), rel=1e-9)
    np.testing.assert_allclose(j["node_scale"], [1.0, 1.0, p["Fs"] / p["sigma0"]], rtol=1e-15)
    np.testing.assert_allclose(j["gscale"], np.array([1.0, 20 * 1e-3, 1.0]) / j["sig_r"], rtol=1e-12)
    assert j["Jr"].shape == (810, 7 + 3 * 41) and j["Jg"].shape == (3 * 39, 7 + 3 * 41)   # 39 links
    # the decision vector: θ = 0, then the node states (scaled) at every 20th sample of each log
    nodes = j["w"][7:].reshape(41, 3).T * j["node_scale"][:, None]
    np.testing.assert_allclose(nodes, np.hstack([X[:, 0:400:20], X[:, 400:810:20]]), rtol=1e-12, atol=1e-18)
    assert np.all(j["w"][:7] == 0.0)
    assert [r.size for r in res.residuals] == [400, 410]
    for r, (a, b) in zip(res.residuals, ((0, 400), (400, 810))):
        np.testing.assert_allclose(r, X[0, a:b] - log.y[a:b], rtol=0, atol=1e-3 * q)
    np.testing.assert_allclose(np.vstack(res.x0), np.vstack([X[:, 0], X[:, 400]]), rtol=1e-12, atol=1e-18)
    assert np.max(np.abs(j["g"])) < 1e-2


def test_fixed_values_replace_the_start_and_zero_damping_starts_become_small_positive(excitation):
    from frictionlab.ident.fit import fit

    log, truth = excitation
    p = {**truth["params"], "sigma1": 0.0, "sigma2": 0.0}
    res = fit([_cut(log, 0, 100, "a")], p, fixed={"Fc": 0.25, "vs": 0.02}, optimise=False)
    assert res.free == ("m", "sigma0", "sigma1", "sigma2", "Fs")
    assert res.params["sigma1"] == pytest.approx(1e-3 * math.sqrt(280 * 0.0025), rel=1e-15)
    assert res.params["sigma2"] == pytest.approx(1e-4 * 0.25, rel=1e-15)     # of the fixed Fc
    assert (res.params["Fc"], res.params["vs"]) == (0.25, 0.02)
    assert res.jac["Jr"].shape == (100, 5 + 3 * 5)
    # an ideal sensor: σ_r from a quantum of 1e-5 rad
    ideal = Log(t=log.t[:100], y=truth["states"][0, :100], u=log.u[:100])
    assert fit([ideal], truth["params"], optimise=False).jac["sig_r"] == pytest.approx(1e-5 / math.sqrt(12), rel=1e-12)


def test_a_warm_start_is_the_evaluated_point_and_an_applied_torque_one_gets_zero_torque_errors(excitation):
    from frictionlab.ident.fit import fit

    log, truth = excitation
    p = truth["params"]
    lg = _cut(log, 0, 103, "a")                           # 6 intervals; the last of 3 samples: 1 block
    base = fit([lg], p, optimise=False)
    w = base.jac["w"].copy()
    w[0], w[4] = math.log(1.1), math.log(0.9)              # m and Fc
    res = fit([lg], p, optimise=False, warm=w, torque_noise=0.01)
    assert res.params["m"] == pytest.approx(1.1 * p["m"], rel=1e-12)
    assert res.params["Fc"] == pytest.approx(0.9 * p["Fc"], rel=1e-12)
    assert res.jac["n_eps"] == 5 * 4 + 1 and res.jac["s_u"] == 0.01
    np.testing.assert_array_equal(res.jac["w"], np.r_[w, np.zeros(21)])
    with pytest.raises(ValueError, match=r"^warm start of 5 values for 46 decision variables$"):   # 7 + 3·6 + 21
        fit([lg], p, optimise=False, warm=np.zeros(5), torque_noise=0.01)


def test_torque_errors_are_one_per_five_samples_of_an_interval_and_move_only_that_interval(excitation):
    """The errors-in-variables fit's Jacobian column of block j is −s_u/√n_j times the positions'
    derivative with respect to the torques of its samples: zero before the block's first sample
    is integrated and after its interval; by finite differences of the interval model (1e-4)."""
    from frictionlab.ident.fit import H_FIT, fit, interval_function, substeps
    from frictionlab.ident.uncertainty import _sparse

    log, truth = excitation
    p, X = truth["params"], truth["states"]
    lg = _cut(log, 1000, 1040, "a")                       # 2 intervals, 4 blocks each
    s_u = 0.004
    res = fit([lg], p, optimise=False, states=[X[:, 1000:1040]], torque_noise=s_u)
    plain = fit([lg], p, optimise=False, states=[X[:, 1000:1040]])
    assert res.jac["n_eps"] == 8
    np.testing.assert_array_equal(res.residuals[0], plain.residuals[0])   # ε = 0: the logged torque
    J = _sparse(res.jac["Jr"]).toarray()
    assert J.shape == (40, 7 + 6 + 8)
    col = J[:, 7 + 6 + 1]                                  # block 1: samples 5-9 of interval 0
    assert np.all(col[:6] == 0.0) and np.all(col[20:] == 0.0) and np.all(np.abs(col[7:20]) > 0)
    n = substeps(1e-3, H_FIT, p, float(np.max(np.abs(X[1, 1000:1040:20]))))
    F = interval_function(20, n)
    P = [p[k] for k in ("m", "sigma0", "sigma1", "sigma2", "Fc", "Fs", "vs")]
    du = 1e-6
    U = lg.u[:20].copy()
    y0 = np.asarray(F(X[:, 1000], P, U.reshape(1, -1), 1e-3)[1]).ravel()
    U[5:10] -= s_u * du / math.sqrt(5)
    y1 = np.asarray(F(X[:, 1000], P, U.reshape(1, -1), 1e-3)[1]).ravel()
    np.testing.assert_allclose(col[:20], (y1 - y0) / du / res.jac["sig_r"], rtol=1e-4, atol=1e-6 * np.abs(col).max())


def test_fit_threads_give_the_same_numbers(excitation):
    from frictionlab.ident.fit import fit

    log, truth = excitation
    lg = _cut(log, 0, 200, "a")
    one = fit([lg], truth["params"], optimise=False)
    two = fit([lg], truth["params"], optimise=False, threads=2)
    np.testing.assert_array_equal(one.residuals[0], two.residuals[0])
    np.testing.assert_array_equal(one.jac["g"], two.jac["g"])


def _fc_problem(excitation, n=400):
    log, truth = excitation
    p = truth["params"]
    return _cut(log, 0, n, f"exc{n}"), {**p, "Fc": 1.1 * p["Fc"]}, {k: v for k, v in p.items() if k != "Fc"}, p


def test_a_fit_that_cannot_start_its_penalised_stage_names_status_counts_stage_and_start(excitation):
    from frictionlab.ident.fit import FitError, fit

    lg, start, fixed, _ = _fc_problem(excitation)
    msg = ("output-error fit did not converge: Ipopt status Maximum_Iterations_Exceeded after 0 iterations (1 log(s), "
           "400 samples, free ['Fc']; stages [{'W': 1.0, 'status': 'Maximum_Iterations_Exceeded', 'iterations': 0}]); "
           "failed in the penalised-continuity stage (weight 1.0) from the start {m=0.0025, sigma0=280, sigma1=1, "
           "sigma2=0.005, Fc=0.242, Fs=0.39, vs=0.1}; what might help: --fix a parameter you know")
    with pytest.raises(FitError, match="^" + re.escape(msg)) as exc:
        fit([lg], start, fixed=fixed, max_iter=0)
    assert (exc.value.status, exc.value.iterations) == ("Maximum_Iterations_Exceeded", 0)
    # no homotopy and no warm start: no stage ran at all
    with pytest.raises(FitError, match=re.escape("after 0 iterations (1 log(s), 400 samples, free ['Fc']; stages []); "
                                                 "failed in the penalised-continuity stage (weight None) from")):
        fit([lg], start, fixed=fixed, homotopy=())
    # a warm start straight to the exact stage that fails there says so
    w = fit([lg], start, fixed=fixed, optimise=False).jac["w"]
    # (both EXACT_ATTEMPTS, capped at max_iter)
    stage = "{'W': None, 'status': 'Maximum_Iterations_Exceeded', 'iterations': 0}"
    with pytest.raises(FitError, match=re.escape(f"stages [{stage}, {stage}]); failed in the exact-continuity stage "
                                                 f"from the warm start from the start {{m=0.0025")):
        fit([lg], start, fixed=fixed, homotopy=(), warm=w, max_iter=0, one_step=False)
    # by default the warm start is where the one-step estimate is linearised (the measured-torque
    # fit's path): its Gauss-Newton step is the estimate, the residuals the warm start's
    res = fit([lg], start, fixed=fixed, homotopy=(), warm=w, max_iter=0)
    # (the model chatters at the warm start: the first exact attempt, then the chatter-cut one,
    # capped at 0 iterations too, fails, then the second exact attempt on the whole log)
    assert res.continuity == "one-step" and [s["status"] for s in res.jac["stages"]] == [
        "Maximum_Iterations_Exceeded", "one-step", "Maximum_Iterations_Exceeded", "Maximum_Iterations_Exceeded"]
    np.testing.assert_array_equal(res.jac["w"], w)
    fc = fit([lg], start, fixed=fixed).params["Fc"]
    assert abs(res.params["Fc"] - fc) < 0.05 * abs(start["Fc"] - fc)     # measured: 0.012 of the way


def test_the_homotopy_weights_run_in_order_then_the_exact_stage(excitation, capfd):
    from frictionlab.ident.fit import fit

    lg, start, fixed, p = _fc_problem(excitation)
    res = fit([lg], start, fixed=fixed, homotopy=(1.0, 100.0), progress=True)
    # Ipopt's acceptable stop (3 iterations changing the objective by < 1e-6): 7, 6 and 5
    # iterations (measured; deterministic here: MUMPS, no threads)
    ok = "Solved_To_Acceptable_Level"
    assert res.jac["stages"] == [{"W": 1.0, "status": ok, "iterations": 7}, {"W": 100.0, "status": ok, "iterations": 6},
                                 {"W": None, "status": ok, "iterations": 5}]
    assert res.continuity == "exact" and math.isinf(res.jac["W"])
    assert res.iterations == sum(s["iterations"] for s in res.jac["stages"]) > 0
    assert res.status == res.jac["stages"][-1]["status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert res.params["Fc"] == pytest.approx(p["Fc"], rel=1e-4)
    assert 0 < res.wall_s < 600
    out = capfd.readouterr().out
    assert out.count("Number of Iterations....") == 3                       # progress: Ipopt's own report
    fit([lg], start, fixed=fixed, optimise=False)
    assert capfd.readouterr().out == ""


def test_without_the_exact_stage_the_estimate_is_the_penalised_one_labelled(excitation):
    from frictionlab.ident.fit import fit

    lg, start, fixed, p = _fc_problem(excitation)
    pen = fit([lg], start, fixed=fixed, exact=False)
    assert pen.continuity == "penalised" and pen.jac["W"] == 1.0
    assert pen.jac["stages"] == [{"W": 1.0, "status": "Solved_To_Acceptable_Level", "iterations": 7}]
    assert pen.iterations == pen.jac["stages"][0]["iterations"] and pen.status == pen.jac["stages"][0]["status"]
    # an exact attempt that fails on a log without chatter leaves the one-step estimate, on the
    # record, with the penalised stage's status: the exact problem's Gauss-Newton step from the
    # penalised solution takes Fc from 8.3e-5 off the exact fit's to 1.4e-6 (measured)
    failed = fit([lg], start, fixed=fixed, exact_attempts=((0, {}),))
    assert failed.continuity == "one-step" and math.isinf(failed.jac["W"])
    assert [(s["W"], s["status"]) for s in failed.jac["stages"]] == [(1.0, pen.status), (None, "Maximum_Iterations_Exceeded"),
                                                                     (None, "one-step")]
    assert failed.status == pen.status and "excluded" not in failed.jac
    exact = fit([lg], start, fixed=fixed)
    assert abs(failed.params["Fc"] - exact.params["Fc"]) < 0.05 * abs(pen.params["Fc"] - exact.params["Fc"])
    # linearised at the penalised solution: its residuals and initial states
    np.testing.assert_array_equal(failed.residuals[0], pen.residuals[0])
    np.testing.assert_array_equal(failed.x0[0], pen.x0[0])


def test_an_exact_stage_that_fails_on_chatter_converges_without_its_chattering_windows(excitation):
    """A calm log (1.7-2.1 s, no reversal) then 800 samples with the 0.5 s reversal, Fc free, the
    caller's exact attempt capped at 0 iterations: the last fit (a penalised stage, then
    EXACT_ATTEMPTS, not the caller's) on the logs without the chattering run converges; the second log's segments are
    whole intervals either side of the run, each its own log, the calm log whole."""
    from frictionlab.ident.fit import CHATTER_CROSSINGS, CHATTER_RUN, fit

    lg, start, fixed, p = _fc_problem(excitation, 800)
    log, _ = excitation
    res = fit([_cut(log, 1700, 2100, "calm"), lg], start, fixed=fixed, exact_attempts=((0, {}),))
    assert res.continuity == "exact"
    st_ = res.jac["stages"]
    assert [s["W"] for s in st_] == [1.0, None, None, 1.0, None] and st_[1]["status"] == "Maximum_Iterations_Exceeded"
    assert st_[2]["status"] == "one-step"                   # its parameters start the last fit
    assert [s["iterations"] for s in st_] == [9, 0, 0, 7, 6]        # measured, as in the homotopy test
    assert res.iterations == sum(s["iterations"] for s in st_)
    (ex_,) = res.jac["excluded"]
    a, b = round(ex_["t0"] / 1e-3), round(ex_["t1"] / 1e-3) + 1
    assert ex_["log"] == "exc800" and a % 20 == 0 and b % 20 == 0 and b - a >= 20 * CHATTER_RUN
    assert ex_["crossings"] >= CHATTER_CROSSINGS * CHATTER_RUN
    # the model's chatter at the penalised solution, where the sine's reversal at 0.5 s sticks (measured)
    assert ex_ == {"log": "exc800", "t0": 0.48, "t1": 0.679, "crossings": 14}
    assert [r.size for r in res.residuals] == [400, a, 800 - b] and res.jac["first"] == [0, 20, 20 + a // 20]
    assert res.params["Fc"] == pytest.approx(p["Fc"], rel=1e-3)
    assert 0 < res.wall_s < 600                          # the whole fit's time (a generous hang bound)


def test_where_the_chatter_cut_fit_fails_the_whole_logs_exact_fit_still_runs(excitation, monkeypatch):
    """The same logs, the first exact attempt capped at 0 iterations and the chatter-cut fit made
    to fail: the second exact attempt on the whole logs, put after the cut fit because the model
    chatters at the penalised result, still runs, and its converged fit is the estimate (on every
    sample, nothing excluded), not the one-step one."""
    from frictionlab.ident import fit as fit_mod

    lg, start, fixed, p = _fc_problem(excitation, 800)
    log, _ = excitation
    logs = [_cut(log, 1700, 2100, "calm"), lg]
    tried = []

    def failing_cut(logs_, p0, wk, ctx):
        tried.append(len(fit_mod._chatter_windows(logs_, wk, ctx)[0]))
        return {"W": None, "status": "Maximum_Iterations_Exceeded", "iterations": 3, "excluded": tried[-1]}

    monkeypatch.setattr(fit_mod, "_exact_without_chatter", failing_cut)
    res = fit_mod.fit(logs, start, fixed=fixed, exact_attempts=((0, {}), (40, {})))
    assert tried == [1]
    assert res.continuity == "exact" and "excluded" not in res.jac and [r.size for r in res.residuals] == [400, 800]
    assert [s["status"] for s in res.jac["stages"]][1:4] == ["Maximum_Iterations_Exceeded", "one-step",
                                                              "Maximum_Iterations_Exceeded"]
    assert res.jac["stages"][-1]["W"] is None and res.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert res.iterations == sum(s["iterations"] for s in res.jac["stages"])
    assert res.params["Fc"] == pytest.approx(p["Fc"], rel=1e-3)


def test_errors_in_variables_fit_converges_without_the_chattering_windows_and_refits_there(excitation, monkeypatch):
    """The same logs with the measured-torque model: its first exact stage capped at 0
    iterations, the chatter-cut fit (torque errors of the kept intervals, from 0) converges, and
    the variance components' refits run on those segments (the full logs' warm start would not
    fit them), the windows left out carried to the result."""
    from frictionlab.ident import torque_noise as tn

    lg, start, fixed, p = _fc_problem(excitation, 800)
    log, _ = excitation
    logs = [_cut(log, 1700, 2100, "calm"), lg]
    calls, fit0 = [], tn.fit

    def capped_first(lgs, p0, **kw):
        calls.append((len(lgs), kw.get("torque_noise") is not None, kw.get("cut_chatter", True)))
        if len(calls) == 2:                 # the first errors-in-variables fit
            kw["exact_attempts"] = ((0, {}),)
        return fit0(lgs, p0, **kw)

    monkeypatch.setattr(tn, "fit", capped_first)
    res = tn.fit_measured(logs, start, fixed=fixed)
    assert res.continuity == "exact" and res.jac["n_eps"] > 0
    assert [ex_["log"] for ex_ in res.jac["excluded"]] == ["exc800"]
    assert [x.name for x in res.jac["logs"]] == ["calm", "exc800 [0.000, 0.479] s", "exc800 [0.680, 0.799] s"]
    # the applied penalised fit, the errors-in-variables one (cut inside), then refits on 3 segments
    assert calls[:2] == [(2, False, True), (2, True, True)] and len(calls) >= 3
    assert all(c == (3, True, False) for c in calls[2:])
    assert len(res.residuals) == 3 and all(f["continuity"] == "exact" for f in res.jac["torque_noise_fits"])
    # noise-free logs: the variance components put s_u at ~0, and Fc is the truth's
    assert res.jac["vce"]["s_u"] < 1e-9 and res.params["Fc"] == pytest.approx(p["Fc"], rel=1e-3)


def test_errors_in_variables_fit_starts_from_a_penalised_stage_that_ran_out_of_iterations(excitation, monkeypatch):
    """The applied model's penalised stage capped at 2 iterations (it ran out of its 100 on 3 of
    the issue's measured-noise seeds 0-8, which then refused): the errors-in-variables fit starts
    from its last iterate and converges; the iterations are every fit's."""
    from frictionlab.ident import torque_noise as tn
    from frictionlab.ident.fit import FitError

    lg, start, fixed, p = _fc_problem(excitation, 800)
    log, _ = excitation
    calls, fit0 = [], tn.fit

    def capped_first(lgs, p0, **kw):
        calls.append(kw.get("torque_noise"))
        return fit0(lgs, p0, **({**kw, "max_iter": 2} if len(calls) == 1 else kw))

    monkeypatch.setattr(tn, "fit", capped_first)
    with pytest.raises(FitError) as exc_info:           # the stage alone: an error carrying its last iterate
        fit0([_cut(log, 1700, 2100, "calm"), lg], start, fixed=fixed, exact=False, max_iter=2)
    assert exc_info.value.w_last is not None and exc_info.value.iterations == 2
    res = tn.fit_measured([_cut(log, 1700, 2100, "calm"), lg], start, fixed=fixed)
    assert calls[0] is None and all(c is not None for c in calls[1:])
    assert res.continuity == "exact" and "torque_noise_failed" not in res.jac
    fits = res.jac["torque_noise_fits"]
    assert res.iterations == fits[-1]["iterations"] > fits[0]["iterations"] > 2
    assert res.params["Fc"] == pytest.approx(p["Fc"], rel=1e-3)


# ---------------------------------------------------------------- uncertainty


def _result(Jr, Jg, r, *, W=None, nf=3, n_logs=1, params=None, free=("m", "sigma0", "sigma1"), **jac):
    from frictionlab.ident.fit import FitResult

    params = params or dict(PAPER_P)
    j = {"nf": nf, "K": n_logs, "first": list(range(n_logs)), "Jr": Jr, "Jg": Jg, "W": W, "sig_r": 1.0, **jac}
    return FitResult(params=params, free=free, status="evaluated", continuity="exact", iterations=0, success=True,
                     wall_s=0.0, residuals=[r], x0=[np.zeros(3)] * n_logs, jac=j)


def test_passivity_is_strict_and_reads_estimates_or_numbers():
    from frictionlab.ident.uncertainty import passivity

    p = {"sigma1": 2.0, "sigma2": 1.0, "Fc": 0.2, "Fs": 0.3}        # σ1(Fs − Fc)/Fc = 1 (to round-off)
    p["sigma2"] = p["sigma1"] * (p["Fs"] - p["Fc"]) / p["Fc"]
    assert passivity(p) is False
    assert passivity({**p, "sigma2": p["sigma2"] * (1 + 1e-12)}) is True
    assert passivity({k: {"estimate": v} for k, v in {**p, "sigma2": 2.0}.items()}) is True


def test_weak_sentence_names_the_mix_its_spread_and_the_pins():
    from frictionlab.ident.uncertainty import PINNED_BY, weak_sentence

    s = weak_sentence(["vs", "Fs"], 0.5, 2.0)
    assert s == (f"the data barely see vs and Fs (95 % spread a factor {math.exp(1.0):.3g} along this direction of JᵀJ); "
                 f"what would pin it: vs: {PINNED_BY['vs']}; Fs: {PINNED_BY['Fs']}")
    assert weak_sentence([], math.inf, 2.0) == ("the data barely see the parameters (95 % spread unbounded along this "
                                                "direction of JᵀJ); what would pin it: ")
    assert f"a factor {math.exp(50):.3g} " in weak_sentence(["m"], 1e3, 2.0)       # capped at e^50
    assert weak_sentence(["x"], 0.1, 1.0).endswith("what would pin it: ")


def test_the_equilibrated_refined_solver_is_the_inverse_of_a_badly_scaled_kkt_matrix():
    import scipy.sparse as sp

    from frictionlab.ident.uncertainty import _theta_block_of_inverse, solver

    rng = np.random.default_rng(4)
    J = rng.normal(size=(30, 6)) * np.array([1e-4, 1e-2, 1, 1e2, 1e4, 1.0])
    G = rng.normal(size=(2, 6))
    A = np.block([[J.T @ J, G.T], [G, np.zeros((2, 2))]])
    B = rng.normal(size=(8, 3))
    X = solver(sp.csc_matrix(A))(B)
    ref = np.linalg.solve(A, B)
    np.testing.assert_allclose(X, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    C = _theta_block_of_inverse(sp.csc_matrix(A), 3)
    inv = np.linalg.inv(A)[:3, :3]
    np.testing.assert_allclose(C, 0.5 * (inv + inv.T), rtol=1e-8, atol=1e-14 * np.abs(inv).max())
    np.testing.assert_array_equal(C, C.T)


def test_normal_matrix_is_the_kkt_or_the_penalised_weighted_sum_with_the_torque_errors_prior():
    from frictionlab.ident.uncertainty import normal_matrix

    rng = np.random.default_rng(7)
    Jr, Jg = rng.normal(size=(12, 8)), rng.normal(size=(3, 8))
    H = 2.0 * Jr.T @ Jr
    H = H + 1e-12 * H.diagonal().max() * np.eye(8)
    H[6, 6] += 5.0
    H[7, 7] += 5.0
    res = _result(Jr, Jg, np.zeros(12), n_eps=2)
    A = normal_matrix(res, 2.0, 5.0).toarray()
    np.testing.assert_allclose(A, np.block([[H, Jg.T], [Jg, np.zeros((3, 3))]]), rtol=1e-14, atol=1e-14)
    res.jac["W"] = 10.0
    A = normal_matrix(res, 2.0, 5.0).toarray()
    Hp = 2.0 * Jr.T @ Jr + 10.0 * Jg.T @ Jg
    Hp = Hp + 1e-12 * Hp.diagonal().max() * np.eye(8)
    Hp[6:, 6:] += 5.0 * np.eye(2)
    np.testing.assert_allclose(A, Hp, rtol=1e-14, atol=1e-12)
    # no continuity rows and no torque errors: the ridged JᵀJ alone (default weights 1)
    A = normal_matrix(_result(Jr, np.zeros((0, 8)), np.zeros(12))).toarray()
    F = Jr.T @ Jr
    np.testing.assert_allclose(A, F + 1e-12 * F.diagonal().max() * np.eye(8), rtol=1e-14, atol=1e-14)
    res.jac["W"] = math.inf                                    # an infinite weight is exact continuity
    assert normal_matrix(res, 2.0, 5.0).shape == (11, 11)


def test_theta_covariance_counts_residuals_and_parameters_with_initial_states():
    from frictionlab.ident.uncertainty import theta_covariance

    rng = np.random.default_rng(8)
    Jr = rng.normal(size=(25, 2 + 6))
    C, n, p = theta_covariance(_result(Jr, np.zeros((0, 8)), np.zeros(25), nf=2, n_logs=2, free=("m", "Fc")))
    assert (n, p) == (25, 2 + 3 * 2)
    F = Jr.T @ Jr
    ref = np.linalg.inv(F + 1e-12 * F.diagonal().max() * np.eye(8))[:2, :2]
    np.testing.assert_allclose(C, ref, rtol=1e-9)


def test_summary_intervals_are_t_times_the_log_std_identifiable_up_to_exactly_one_hundred_percent():
    from frictionlab.ident.uncertainty import MAX_REL_HALF_WIDTH, _summary

    assert MAX_REL_HALF_WIDTH == 1.0
    params = {**PAPER_P}
    res = _result(np.eye(3), np.zeros((0, 3)), np.zeros(3), params=params, free=("m", "sigma0", "Fc"))
    res.jac["sig_r"] = 1e-4
    C = np.array([[0.25, 0.1, 0.0], [0.1, 0.2500001, np.inf], [0.0, np.inf, 0.01]])
    V = np.array([[1.0, 0.0, 0.3], [0.0, 1.0, 0.29], [0.0, 0.0, 0.91]])
    out = _summary(res, C, 4.0, 2.0, np.array([0.0625, 0.0625001, 0.001]), V, 17)
    m, s0, fc = (out["params"][k] for k in ("m", "sigma0", "Fc"))
    assert m == {"estimate": 0.0025, "std": 0.00125, "ci95_low": 0.0, "ci95_high": 0.005, "identifiable": True}
    assert s0["identifiable"] is False and s0["ci95_low"] == 0.0 and s0["ci95_high"] is None
    assert s0["std"] == pytest.approx(280 * math.sqrt(0.2500001), rel=1e-12)
    assert fc == {"estimate": 0.22, "std": pytest.approx(0.022), "ci95_low": pytest.approx(0.176),
                  "ci95_high": pytest.approx(0.264), "identifiable": True}
    assert out["params"]["vs"] == {"estimate": 0.1, "std": 0.0, "ci95_low": 0.1, "ci95_high": 0.1, "identifiable": True,
                                   "fixed": True}
    assert out["correlation"]["names"] == ["m", "sigma0", "Fc"]
    R = np.array(out["correlation"]["matrix"])
    np.testing.assert_allclose(R, [[1.0, round(0.1 / math.sqrt(0.25 * 0.2500001), 6), 0.0],
                                   [round(0.1 / math.sqrt(0.25 * 0.2500001), 6), 1.0, 0.0], [0.0, 0.0, 1.0]], atol=0)
    assert out["s_rad"] == pytest.approx(2e-4) and out["dof"] == 17 and out["t"] == 2.0
    assert out["cov_eigenvalues"] == [0.0625, 0.0625001, 0.001]
    # weak: t·√(s²·μ) > 1 only for the second direction; its components >= 0.3 in size
    (w,) = out["weak"]
    assert w["direction"] == {"sigma0": 1.0} and w["log_std"] == pytest.approx(math.sqrt(4 * 0.0625001))
    assert w["sentence"].startswith("the data barely see sigma0 (95 % spread a factor ")
    out = _summary(res, C, 4.0, 2.0, np.array([0.0, 0.0, 1.0]), V, 17)
    assert out["weak"][0]["direction"] == {"m": 0.3, "Fc": 0.91}
    assert out["weak"][0]["sentence"].startswith("the data barely see Fc and m ")
    out = _summary(res, C, 4.0, 2.0, np.array([0.0, 0.0, math.inf]), V, 17)
    assert out["weak"][0]["log_std"] is None and "unbounded" in out["weak"][0]["sentence"]


def test_uncertainty_level_sets_the_student_t_quantile_and_dof_is_at_least_one():
    from frictionlab.ident.uncertainty import uncertainty

    rng = np.random.default_rng(9)
    Jr = rng.normal(size=(10, 6))
    r = rng.normal(size=10)
    u = uncertainty(_result(Jr, np.zeros((0, 6)), r), level=0.9)
    assert u["dof"] == 4 and u["t"] == pytest.approx(st.t.ppf(0.95, 4), rel=1e-12)
    assert u["s_rad"] == pytest.approx(math.sqrt(r @ r / 4), rel=1e-12)
    few = uncertainty(_result(Jr[:5], np.zeros((0, 6)), r[:5]))
    assert few["dof"] == 1 and few["t"] == pytest.approx(st.t.ppf(0.975, 1), rel=1e-12)


def test_uncertainty_of_an_errors_in_variables_fit_takes_the_variance_components():
    """With ``vce``: s² = 1/a_r, dof = round(n − p − r_w), and the covariance is the inverse of the
    normal matrix weighted by (a_r, a_e), not rescaled by the residuals."""
    from frictionlab.ident.uncertainty import uncertainty

    rng = np.random.default_rng(10)
    n, n_e = 30, 4
    Jr = np.hstack([rng.normal(size=(n, 1 + 3)), 0.3 * rng.normal(size=(n, n_e))])
    res = _result(Jr, np.zeros((0, 8)), rng.normal(size=n), nf=1, free=("m",), n_eps=n_e,
                  vce={"a_r": 2.5, "a_e": 4.0, "redundancy": 2.6, "s_u": 0.1})
    u = uncertainty(res)
    H = 2.5 * Jr.T @ Jr
    H = H + 1e-12 * H.diagonal().max() * np.eye(8) + np.diag([0.0] * 4 + [4.0] * n_e)
    C = np.linalg.inv(H)[0, 0]
    assert u["dof"] == round(30 - 4 - 2.6) == 23 and u["s_rad"] == pytest.approx(1 / math.sqrt(2.5), rel=1e-12)
    assert u["params"]["m"]["std"] == pytest.approx(0.0025 * math.sqrt(C), rel=1e-8)
    res.jac["vce"]["redundancy"] = 25.6                   # n − p − r_w = 0.4: at least one degree of freedom
    assert uncertainty(res)["dof"] == 1


# ---------------------------------------------------------------- torque noise


def test_torque_floor_is_the_normal_mad_of_the_second_difference_over_root_six_least_over_logs():
    from frictionlab.ident.torque_noise import torque_floor

    rng = np.random.default_rng(12)
    t = np.arange(500) * 1e-3
    logs = [Log(t=t, y=np.zeros(500), u=np.sin(t) + s * rng.normal(size=500), name=str(s)) for s in (0.02, 0.01, 0.05)]
    ref = min(st.median_abs_deviation(np.diff(lg.u, 2), scale="normal") / math.sqrt(6) for lg in logs)
    assert torque_floor(logs) == pytest.approx(ref, rel=1e-5)         # 1.4826 for 1/Φ⁻¹(3/4) = 1.482602
    assert torque_floor(logs) == pytest.approx(0.01, rel=0.15)


def _vce_reference(Jr, Jg, r0, e0, g0, W, nf, n_logs, probes=32, iterations=30, rtol=1e-3):
    """Variance-component estimation by dense numpy (module docstring of torque_noise): the
    same fixed point, the same Rademacher probes for the trace."""
    n_e, nw = e0.size, Jr.shape[1]
    n, p = r0.size, nf + 3 * n_logs
    Z = np.random.default_rng(0).choice([-1.0, 1.0], size=(n_e, probes))
    a_r, a_e = (n - p) / (r0 @ r0), 1.0
    exact = W is None
    for it in range(1, iterations + 1):
        H = a_r * Jr.T @ Jr + (0 if exact else W * Jg.T @ Jg)
        H = H + 1e-12 * H.diagonal().max() * np.eye(nw)
        H[nw - n_e:, nw - n_e:] += a_e * np.eye(n_e)
        grad = a_r * Jr.T @ r0
        grad[nw - n_e:] += a_e * e0
        if exact:
            A = np.block([[H, Jg.T], [Jg, np.zeros((Jg.shape[0],) * 2)]])
            rhs = -np.r_[grad, g0]
        else:
            A, rhs = H, -(grad + W * Jg.T @ g0)
        Ainv = np.linalg.inv(A)
        d = (Ainv @ rhs)[:nw]
        r1, e1 = r0 + Jr @ d, e0 + d[nw - n_e:]
        tr = float(np.sum(Z * (Ainv[nw - n_e:nw, nw - n_e:nw] @ Z))) / probes
        r_w = min(max(n_e - a_e * tr, 1.0), n - p - 1.0)
        a_e_new, a_r_new = min(r_w / max(e1 @ e1, 1e-300), 1e12), (n - p - r_w) / (r1 @ r1)
        done = abs(a_e_new / a_e - 1) < rtol and abs(a_r_new / a_r - 1) < rtol
        a_e, a_r = a_e_new, a_r_new
        if done:
            break
    return {"a_r": a_r, "a_e": a_e, "redundancy": r_w, "iterations": it}


def test_torque_errors_the_positions_do_not_see_keep_a_redundancy_of_one_and_the_largest_weight():
    """Torque-error columns of zero: nothing determines them (tr = n_e/a_e, r_w = 0, floored at 1)
    and, at zero, their sum of squares is 0: a_e is A_E_MAX, s_u 1e-6 of the fit's."""
    from frictionlab.ident.torque_noise import A_E_MAX, variance_components

    rng = np.random.default_rng(15)
    n, n_e = 40, 6
    Jr = np.hstack([rng.normal(size=(n, 4)), np.zeros((n, n_e))])
    r0 = rng.normal(size=n)
    res = _result(Jr, np.zeros((0, 4 + n_e)), r0, nf=1, free=("m",), n_eps=n_e, eps=np.zeros(n_e), g=np.zeros(0),
                  s_u=0.02)
    vc = variance_components(res)
    assert A_E_MAX == 1e12
    assert vc["redundancy"] == 1.0 and vc["a_e"] == A_E_MAX and vc["s_u"] == pytest.approx(0.02 * 1e-6, rel=1e-12)
    ref = _vce_reference(Jr, np.zeros((0, 4 + n_e)), r0, np.zeros(n_e), np.zeros(0), None, 1, 1)
    assert vc["a_r"] == pytest.approx(ref["a_r"], rel=1e-9) and vc["iterations"] == ref["iterations"]


@pytest.mark.parametrize("W", [None, 50.0], ids=["exact", "penalised"])
def test_variance_components_are_the_fixed_point_of_the_group_redundancies(W):
    """A linearised errors-in-variables problem (1 parameter, one log's initial state, 12 torque
    errors, 2 continuity rows), against the same estimator by dense numpy."""
    from frictionlab.ident.torque_noise import variance_components

    rng = np.random.default_rng(13)
    n, n_e = 60, 12
    Jr = np.hstack([rng.normal(size=(n, 4)), 0.5 * rng.normal(size=(n, n_e))])
    Jg = rng.normal(size=(2, 4 + n_e))
    r0, e0, g0 = 0.7 * rng.normal(size=n), 0.4 * rng.normal(size=n_e), 0.01 * rng.normal(size=2)
    res = _result(Jr, Jg, r0, W=W, nf=1, free=("m",), n_eps=n_e, eps=e0, g=g0, s_u=0.02)
    res.jac["sig_r"] = 1e-3
    res.residuals = [r0 * 1e-3]
    vc = variance_components(res)
    ref = _vce_reference(Jr, Jg, r0, e0, g0, W, 1, 1)
    assert vc["iterations"] == ref["iterations"] > 1
    for k in ("a_r", "a_e", "redundancy"):
        assert vc[k] == pytest.approx(ref[k], rel=1e-7), k
    assert vc["s_u"] == pytest.approx(0.02 / math.sqrt(ref["a_e"]), rel=1e-7)
    assert vc["s_r_rad"] == pytest.approx(1e-3 / math.sqrt(ref["a_r"]), rel=1e-7)
    one = variance_components(res, iterations=1)
    assert one["iterations"] == 1 and one["a_r"] == pytest.approx(_vce_reference(Jr, Jg, r0, e0, g0, W, 1, 1,
                                                                               iterations=1)["a_r"], rel=1e-7)
    loose = variance_components(res, rtol=0.5)
    assert loose["iterations"] == _vce_reference(Jr, Jg, r0, e0, g0, W, 1, 1, rtol=0.5)["iterations"] < ref["iterations"]
    few = variance_components(res, probes=4)
    assert few["redundancy"] == pytest.approx(_vce_reference(Jr, Jg, r0, e0, g0, W, 1, 1, probes=4)["redundancy"],
                                              rel=1e-7)


class _FakeFits:
    """Stands in for ``fit`` and ``variance_components`` in torque_noise: records every fit's
    keywords and returns results whose variance components are the given s_u sequence."""

    def __init__(self, s_u_seq, fail_at=()):
        self.calls, self.s_u_seq, self.fail_at = [], list(s_u_seq), set(fail_at)

    def fit(self, logs, p0, **kw):
        from frictionlab.ident.fit import FitError, FitResult

        i = len(self.calls)
        self.calls.append(kw)
        if i in self.fail_at:
            raise FitError("output-error fit did not converge: no; what might help: more", status="x", iterations=3)
        n_e = 4 if kw.get("torque_noise") else 0
        w = np.r_[np.full(3, float(i)), np.linspace(-9.5, 9.5, n_e)]
        return FitResult(params={}, free=(), status="s", continuity="exact" if kw.get("exact", True) else "penalised",
                         iterations=10 + i, success=True, wall_s=0.0, residuals=[], x0=[],
                         jac={"w": w, "n_eps": n_e})

    def vc(self, res):
        return {"s_u": self.s_u_seq.pop(0), "redundancy": 1.0}


def _run_measured(monkeypatch, fake, **kw):
    from frictionlab.ident import torque_noise as tn

    monkeypatch.setattr(tn, "fit", fake.fit)
    monkeypatch.setattr(tn, "variance_components", fake.vc)
    t = np.arange(20) * 1e-3
    return tn.fit_measured([Log(t=t, y=np.zeros(20), u=np.sin(50 * t))], {}, **kw)


def test_measured_fit_starts_at_the_applied_penalised_fit_and_refits_warm_while_s_u_moves(monkeypatch):
    from frictionlab.ident.torque_noise import EPS_BOUND, MAX_FITS, REFIT_TOL, torque_floor

    assert MAX_FITS == 3 and REFIT_TOL == math.log(1.2)
    fake = _FakeFits([0.02, 0.024])                 # 2x: refit at 0.02; then 1.2x exactly: stop
    res = _run_measured(monkeypatch, fake, s_u=0.01, interval=7)
    assert fake.calls[0] == {"exact": False, "interval": 7}
    assert fake.calls[1]["torque_noise"] == 0.01 and fake.calls[1]["homotopy"] == () and fake.calls[1]["interval"] == 7
    np.testing.assert_array_equal(fake.calls[1]["warm"], np.zeros(3))   # the applied fit's w
    # the refit: at the estimate, its torque errors rescaled by 0.01/0.02 and kept inside 0.9·EPS_BOUND
    assert fake.calls[2]["torque_noise"] == 0.02 and fake.calls[2]["homotopy"] == ()
    np.testing.assert_allclose(fake.calls[2]["warm"], np.r_[np.ones(3), np.clip(np.linspace(-9.5, 9.5, 4) * 0.5,
                                                                                 -0.9 * EPS_BOUND, 0.9 * EPS_BOUND)])
    assert len(fake.calls) == 3
    assert res.jac["torque_noise_fits"] == [
        {"s_u_fit": 0.01, "s_u_estimate": 0.02, "iterations": 11 + 10, "continuity": "exact"},
        {"s_u_fit": 0.02, "s_u_estimate": 0.024, "iterations": 12 + 21, "continuity": "exact"}]
    assert res.iterations == 33 and res.jac["vce"] == {"s_u": 0.024, "redundancy": 1.0}
    # clipping: a rescale by 10 would leave the bound
    fake = _FakeFits([0.001, 0.001])
    _run_measured(monkeypatch, fake, s_u=0.01)
    np.testing.assert_array_equal(fake.calls[2]["warm"][3:], [-9.0, -9.0, 9.0, 9.0])   # ±9.5, ±3.17 times 10
    # the default start is the torque floor of the logs
    t = np.arange(20) * 1e-3
    floor = torque_floor([Log(t=t, y=np.zeros(20), u=np.sin(50 * t))])
    fake = _FakeFits([floor])
    _run_measured(monkeypatch, fake)
    assert fake.calls[1]["torque_noise"] == floor and len(fake.calls) == 2


def test_measured_fit_stops_after_max_fits_or_a_failed_refit_and_falls_back_when_the_first_fails(monkeypatch):
    fake = _FakeFits([0.02, 0.04, 0.08, 0.16])
    res = _run_measured(monkeypatch, fake, s_u=0.01)
    assert len(fake.calls) == 1 + 3 and [h["s_u_fit"] for h in res.jac["torque_noise_fits"]] == [0.01, 0.02, 0.04]
    assert res.jac["vce"]["s_u"] == 0.08
    fake = _FakeFits([0.02, 0.04], fail_at={2})
    res = _run_measured(monkeypatch, fake, s_u=0.01)
    assert len(res.jac["torque_noise_fits"]) == 1 and res.jac["vce"]["s_u"] == 0.02 and res.iterations == 21
    fake = _FakeFits([], fail_at={1})
    res = _run_measured(monkeypatch, fake, s_u=0.01)
    assert res.continuity == "penalised" and res.iterations == 10
    assert res.jac["torque_noise_failed"] == "output-error fit did not converge: no"
    assert "vce" not in res.jac and "torque_noise_fits" not in res.jac


def test_measured_fit_whose_exact_stage_fails_returns_its_one_step_estimate_without_refits(monkeypatch):
    """The errors-in-variables fit returns a one-step estimate: no variance components are read
    at its linearisation point (they would take its defects for torque noise), no refit; the
    record says so with the s_u it used."""
    fake = _FakeFits([0.5])

    def one_step_fit(logs, p0, **kw):
        res = _FakeFits.fit(fake, logs, p0, **kw)
        if kw.get("torque_noise"):
            res.continuity = "one-step"
        return res
    monkeypatch.setattr(fake, "fit", one_step_fit)
    res = _run_measured(monkeypatch, fake, s_u=0.01)
    assert res.continuity == "one-step" and len(fake.calls) == 2 and fake.s_u_seq == [0.5]
    assert res.jac["torque_noise_fits"] == [{"s_u_fit": 0.01, "s_u_estimate": None, "iterations": 21,
                                             "continuity": "one-step"}]
    assert "vce" not in res.jac and "torque_noise_failed" not in res.jac


# ---------------------------------------------------------------- model_toml


def test_drop_tables_keeps_the_top_lines_and_the_other_tables_blocks():
    from frictionlab.ident.model_toml import _drop_tables

    text = "\n".join(["# c", 'name = "x"', "", "[plant]", "m = 1", "[ cases.a ]  # note", "k = 2", "[[cases]]",
                      "j = 3", "[friction]", "Fc = 1", "  [[ extra ]]", "e = 4"])
    top, blocks = _drop_tables(text, {"plant", "friction"})
    assert top == ["# c", 'name = "x"', ""]
    assert blocks == [["[ cases.a ]  # note", "k = 2"], ["[[cases]]", "j = 3"], ["  [[ extra ]]", "e = 4"]]
    assert _drop_tables(text, set()) == (top, [["[plant]", "m = 1"], blocks[0], blocks[1], ["[friction]", "Fc = 1"],
                                               blocks[2]])


def test_interval_numbers_are_six_significant_digits_or_unbounded():
    from frictionlab.ident.model_toml import _fmt

    assert _fmt(None) == "unbounded" and _fmt(0.123456789) == "0.123457" and _fmt(2.0) == "2" and _fmt(1e-9) == "1e-09"


def test_model_text_heads_with_source_and_notes_and_takes_the_rest_from_the_base():
    from frictionlab import scenario
    from frictionlab.ident.model_toml import model_text

    est = {k: {"estimate": v, "identifiable": True, "ci95_low": 0.5 * v, "ci95_high": 2 * v} for k, v in PAPER_P.items()}
    text = model_text(est, base="paper_drive", notes=["a", "b"])
    lines = text.splitlines()
    assert lines[0] == "# Identified by frictionlab identify from logs; base scenario 'paper_drive' for the rest."
    assert lines[3:7] == ["# note: a", "# note: b", 'name = "identified"', 'description = "LuGre axis identified from logs"']
    assert "[plant]" in lines and lines[lines.index("[plant]") + 1] == "m = 0.0025    # [kg m^2] 95 % CI [0.00125, 0.005]"
    sc, base = scenario.parse(text), scenario.load("paper_drive")
    assert [c.name for c in sc.cases] == [c.name for c in base.cases]
    # the base's own name, description and comment lines are not carried over
    head = lines[:lines.index("[plant]")]
    assert sum(ln.startswith("name =") for ln in head) == 1 and sum(ln.startswith("description =") for ln in head) == 1
    assert [ln for ln in head if ln.startswith("#")] == lines[:5]
    base_top = [ln for ln in base.source.splitlines()[:base.source.splitlines().index("[plant]")]
                if ln.strip() and not ln.startswith("#") and not re.match(r"\s*(name|description)\s*=", ln)]
    assert head[7:] == base_top + [""]
    assert text.endswith("\n") and not text.endswith("\n\n")
    bad = {**est, "m": {"estimate": -1.0, "identifiable": True, "ci95_low": -2.0, "ci95_high": 0.0}}
    with pytest.raises(ConfigError):
        model_text(bad)


# ---------------------------------------------------------------- identify


def _at_truth(excitation, n=400, **kw):
    from frictionlab.ident.identify import identify

    log, truth = excitation
    lg = _cut(log, 0, n, f"exc{n}")
    kw.setdefault("fit_options", {"optimise": False})
    return identify([lg], start=(truth["params"], [truth["states"][:, :n]]), **kw), lg, truth


def test_identify_refuses_an_unknown_noise_model_and_no_logs():
    from frictionlab.ident.identify import identify

    with pytest.raises(ConfigError, match=r"^torque_noise: 'white' is not one of applied, measured$"):
        identify([_log()], torque_noise="white")
    with pytest.raises(ConfigError, match=r"^identify needs at least one log$"):
        identify([])


def test_identify_at_the_truth_reports_every_field_of_the_evaluated_fit(excitation):
    from frictionlab.ident.fit import fit
    from frictionlab.ident.uncertainty import passivity, uncertainty

    out, lg, truth = _at_truth(excitation)
    p = truth["params"]
    res = fit([lg], p, optimise=False, states=[truth["states"][:, :400]])
    unc = uncertainty(res)
    assert (out["status"], out["continuity"], out["iterations"], out["stages"]) == ("evaluated", "exact", 0, [])
    assert out["notes"] == ["started at the given parameters and states, not the two-step initial values"]
    assert out["initial"] == p and out["validation_rms_rad"] is None
    assert out["model_params"] == unc["params"]
    for k, e in out["params"].items():
        assert e == {kk: unc["params"][k][kk] for kk in ("estimate", "std", "ci95_low", "ci95_high", "identifiable")}
    assert out["correlation"] == unc["correlation"] and out["weak"] == unc["weak"] and out["s_rad"] == unc["s_rad"]
    assert out["residual_rms_rad"] == pytest.approx(float(np.sqrt(np.mean(res.residuals[0] ** 2))), rel=1e-12)
    assert out["passivity"] is passivity(out["params"])
    assert out["torque_noise"] == {"model": "applied", "std_Nm": None, "redundancy": None, "fits": [], "converged": None}
    assert [c["check"] for c in out["checks"]] == ["encoder_vs_presliding", "rate_vs_resonance", "steady_vs_stribeck"]
    assert 600 > out["wall_s"] >= out["fit_wall_s"] >= 0         # seconds (a generous hang bound)


def test_identify_turns_fit_and_validation_failures_into_config_errors(excitation, monkeypatch):
    from frictionlab.ident import identify as id_mod
    from frictionlab.ident.fit import FitError

    log, truth = excitation
    p = truth["params"]
    with pytest.raises(ConfigError, match=r"^output-error fit did not converge: Ipopt status Maximum_Iterations_Exceeded "
                                          r"after 0 iterations"):
        _at_truth(excitation, fit_options={"max_iter": 0})

    replayed = []

    def diverges(lg, est, **kw):
        replayed.append((lg.name, est, kw))
        raise FitError(f"{lg.name}: the identified model diverged near t = 0.1 s", status="simulation", iterations=0)
    monkeypatch.setattr(id_mod, "simulate_log", diverges)
    with pytest.raises(ConfigError, match=r"^validation: val: the identified model diverged near t = 0\.1 s$"):
        _at_truth(excitation, validate=[_cut(log, 400, 800, "val")])
    assert replayed == [("val", p, {})]                   # the estimates (here the truth), default options


def test_identify_notes_a_penalised_estimate(excitation):
    from frictionlab.ident.identify import PENALISED_NOTE, identify

    log, truth = excitation
    p = truth["params"]
    lg = _cut(log, 0, 400, "exc400")
    out = identify([lg], fixed={k: v for k, v in p.items() if k != "Fc"}, fit_options={"exact": False},
                   start=({**p, "Fc": 1.1 * p["Fc"]}, [truth["states"][:, :400]]))
    assert out["continuity"] == "penalised" and out["notes"][-1] == PENALISED_NOTE
    assert out["params"]["m"]["std"] == 0.0 and out["initial"]["Fc"] == pytest.approx(1.1 * p["Fc"])
    assert out["initial"]["m"] == p["m"]


def test_identify_names_the_windows_the_exact_stage_left_out(excitation):
    from frictionlab.ident.identify import EXCLUDED_NOTE, identify

    log, truth = excitation
    p = truth["params"]
    out = identify([_cut(log, 0, 800, "exc800")], fixed={k: v for k, v in p.items() if k != "Fc"},
                   fit_options={"exact_attempts": ((0, {}),)}, start=({**p, "Fc": 1.1 * p["Fc"]}, None))
    assert out["continuity"] == "exact"
    (note,) = [n for n in out["notes"] if n.startswith(EXCLUDED_NOTE)]
    assert re.fullmatch(re.escape(EXCLUDED_NOTE) + r": exc800 \d\.\d{3}-\d\.\d{3} s \(\d+ crossings\)", note), note


def test_identify_reports_the_measured_models_variance_components_or_its_failure(excitation, monkeypatch):
    from frictionlab.ident import identify as id_mod
    from frictionlab.ident.fit import fit

    log, truth = excitation
    seen = {}

    def measured(logs, p0, **kw):
        seen.update(kw)
        res = fit(logs, p0, **kw)
        res.jac["vce"] = {"s_u": 0.0123, "redundancy": 4.5, "a_r": 1.0, "a_e": 1.0}
        res.jac["torque_noise_fits"] = [{"s_u_fit": 0.01}]
        return res
    monkeypatch.setattr(id_mod, "fit_measured", measured)
    out, _, _ = _at_truth(excitation, torque_noise="measured")
    assert out["torque_noise"] == {"model": "measured", "std_Nm": 0.0123, "redundancy": 4.5,
                                   "fits": [{"s_u_fit": 0.01}], "converged": True}
    assert seen["optimise"] is False and seen["fixed"] == {} and len(seen["states"]) == 1

    def failed(logs, p0, **kw):
        res = fit(logs, p0, **kw)
        res.jac["torque_noise_failed"] = "why"
        return res
    monkeypatch.setattr(id_mod, "fit_measured", failed)
    out, _, _ = _at_truth(excitation, torque_noise="measured")
    assert out["torque_noise"]["converged"] is False and out["torque_noise"]["std_Nm"] is None
    assert out["notes"][-1] == f"{id_mod.MEASURED_FAILED_NOTE}: why"

    def one_step(logs, p0, **kw):
        res = fit(logs, p0, **kw)
        res.jac["torque_noise_fits"] = [{"s_u_fit": 0.00456, "s_u_estimate": None, "continuity": "one-step"}]
        return res
    monkeypatch.setattr(id_mod, "fit_measured", one_step)
    out, _, _ = _at_truth(excitation, torque_noise="measured")
    assert out["torque_noise"]["converged"] is False and out["torque_noise"]["std_Nm"] is None
    assert out["notes"][-1] == id_mod.MEASURED_ONE_STEP_NOTE.format(s_u=0.00456)
    assert "0.00456 N·m, not estimated" in out["notes"][-1]


def test_identify_checks_the_units_against_a_fixed_inertia_first(excitation):
    from frictionlab.ident.identify import identify

    log, truth = excitation
    lg = _cut(log, 0, 400, "exc400")
    milli = Log(t=lg.t, y=lg.y, u=lg.u / 1000, name="milli")
    # the fixed m is the reference, whatever m_ref says
    with pytest.raises(ConfigError, match=r"^milli: column u .* \(m = 0\.0025 kg·m²"):
        identify([milli], fixed={"m": 0.0025}, m_ref=1e-9)
    # a fixed m skips the inertia-band check against m_ref (the start's m is the fixed one)
    out = identify([lg], fixed={"m": 0.0025}, m_ref=1.0, fit_options={"optimise": False},
                   start=(truth["params"], [truth["states"][:, :400]]))
    assert out["params"]["m"]["estimate"] == 0.0025
    # sample rates before torque magnitudes: two faults, the first named
    slow = Log(t=2 * lg.t, y=lg.y, u=1e3 * lg.u, name="slow")
    with pytest.raises(ConfigError, match="^slow: sampled at 500 Hz"):
        identify([lg, slow])


# ---------------------------------------------------------------- initial estimates


_STATIC = {"Fc": 0.2, "Fs": 0.3, "vs": 0.01, "sigma2": 0.01}


def _accelerating(m, n=1000, sign=1.0, name="acc"):
    """y = t + 10t² (v = 1 + 20t, a = 20), u = sign·m·a + Fc + σ2·v: the static map of _STATIC
    (its Stribeck term is e^−10⁴ at v >= 1) plus the inertial torque."""
    t = np.arange(n) * 1e-3
    return Log(t=t, y=t + 10 * t**2, u=sign * m * 20 + 0.2 + 0.01 * (1 + 20 * t), name=name)


def _linear_presliding(chirp=True, name="pre", amplitude=0.05, noise=0.0):
    """A spring-mass-damper (m 0.0025, k 280, c 1: 53 Hz) driven by a ramp to 0.25 N·m (through
    0.5·Fs = 0.15), with ``chirp`` a chirp of ``amplitude`` N·m from 20 to 150 Hz, and white torque
    of std ``noise`` (seeded); exact ZOH."""
    t = np.arange(2000) * 1e-3
    u = np.where(t < 0.5, 0.5 * t, 0.25) + noise * np.random.default_rng(16).normal(size=t.size)
    if chirp:
        u = u + np.where(t > 0.7, amplitude * ss.chirp(np.clip(t - 0.7, 0, None), 20, 1.3, 150, method="logarithmic",
                                                  phi=-90), 0.0)
    return Log(t=t, y=_zoh_linear(0.0025, 1.0, 280.0, u, 1e-3), u=u, kind="presliding", name=name)


def test_inertia_starts_from_the_accelerating_windows_by_least_squares():
    """m = Σa·(u − F(v))/Σa² over the 65 windows of 30 ms: each window's mean torque is F at the
    mean velocity of its samples, half a sample before its centre, so m − σ2·Ts/2 exactly. No
    presliding log: σ0 = Fs/(20 quanta) with the quantum floored at 1e-5, σ1 = √(σ0·m)."""
    from frictionlab.ident.initial import initial_estimates

    p, notes = initial_estimates([_accelerating(0.003)], _STATIC)
    m = 0.003 - 0.01 * 1e-3 / 2
    assert p["m"] == pytest.approx(m, rel=1e-9) and p["_m_dynamic"] == p["m"]
    assert p["sigma0"] == pytest.approx(0.3 / (20 * 1e-5), rel=1e-12)
    assert p["sigma1"] == pytest.approx(math.sqrt(p["sigma0"] * p["m"]), rel=1e-12)
    assert {k: p[k] for k in _STATIC} == _STATIC and p["_evidence"] == {}
    assert notes == [
        "only 0 steady windows (0 +, 0 −): Fc from the median moving torque, Fs = 1.5 Fc, vs = 0.1 rad/s, sigma2 = 0 "
        "as crude starts; add a stribeck log",
        "m from 65 accelerating windows",
        "no presliding log: sigma0 = Fs/(20 quanta), sigma1 = sqrt(sigma0 m) as crude starts; add a presliding log "
        "(torques below breakaway)",
        f"inertia from the accelerating windows: {p['m']:.4g} kg·m² (torque-unit check)"]
    # a fixed m is the start (σ1 from it), the windows' m still reported for the unit check
    q, _ = initial_estimates([_accelerating(0.003)], {**_STATIC, "m": 0.004})
    assert q["m"] == 0.004 and q["_m_dynamic"] == pytest.approx(m, rel=1e-9)
    assert q["sigma1"] == pytest.approx(math.sqrt(q["sigma0"] * 0.004), rel=1e-12)
    # the quantum of an encoder log sets σ0's start: 20 quanta of 2^-10 rad over Fs
    coarse = Log(t=np.arange(1000) * 1e-3, y=2.0**-10 * np.round(_accelerating(0.003).y * 2**10),
                 u=_accelerating(0.003).u, name="c")
    assert initial_estimates([coarse], _STATIC)[0]["sigma0"] == pytest.approx(0.3 / (20 * 2.0**-10), rel=1e-9)


def test_no_inertia_start_without_five_positive_accelerating_windows_faster_than_five_vs():
    from frictionlab.ident.initial import initial_estimates

    msg = r"neither accelerating motion nor a presliding response: m cannot be started"
    with pytest.raises(ConfigError, match=msg):
        initial_estimates([_accelerating(0.003, sign=-1.0)], _STATIC)         # m < 0: not a start
    with pytest.raises(ConfigError, match=msg):
        initial_estimates([_accelerating(0.003)], {**_STATIC, "vs": 5.0})     # every |v| <= 5·vs = 25
    # 4 windows (89 samples) are too few, 5 (90) enough
    with pytest.raises(ConfigError, match=msg):
        initial_estimates([_accelerating(0.003, n=89)], _STATIC)
    p, notes = initial_estimates([_accelerating(0.003, n=90)], _STATIC)
    assert "m from 5 accelerating windows" in notes


def test_a_driven_presliding_log_gives_sigma0_sigma1_and_m_from_its_resonance():
    from frictionlab.ident.initial import initial_estimates, presliding_travel, resonance_excitation

    pre = _linear_presliding()
    p, notes = initial_estimates([_accelerating(0.003), pre], _STATIC)
    # the linear response fitted exactly (least_squares' tolerance: 1e-5)
    assert (p["m"], p["sigma0"], p["sigma1"]) == pytest.approx((0.0025, 280.0, 1.0 - 0.01), rel=1e-5)
    assert "sigma0, sigma1 from the presliding response of pre, m from its resonance" in notes
    assert not [n for n in notes if n.startswith("start out of bounds")]
    ev = p["_evidence"]
    k_sec, counts = presliding_travel(pre, 0.3)
    assert ev["secant_stiffness"] == k_sec == pytest.approx(280.0, rel=0.03)     # quasi-static travel
    m_win = 0.003 - 0.01 * 1e-3 / 2
    assert ev["resonance_hz"] == pytest.approx(math.sqrt(1.4 * k_sec / m_win) / (2 * math.pi), rel=1e-9)
    frac, over = resonance_excitation(pre, ev["resonance_hz"])
    assert (ev["band_fraction"], ev["band_over_noise"]) == (frac, over) and frac > 0.1 and ev["excited"] is True
    assert ev["log"] == "pre" and ev["presliding_counts"] == pytest.approx(np.ptp(pre.y) / 1e-12)


def test_a_resonance_inertia_far_from_the_windows_is_named_and_not_taken():
    from frictionlab.ident.initial import initial_estimates

    p, notes = initial_estimates([_accelerating(0.005), _linear_presliding()], _STATIC)
    m_win = 0.005 - 0.01 * 1e-3 / 2
    assert p["m"] == pytest.approx(m_win, rel=1e-9)
    mp = 0.0025
    (note,) = [n for n in notes if n.startswith("start out of bounds")]
    assert re.fullmatch(rf"start out of bounds: m = 0\.0025 kg·m² from the resonance of pre is 0\.5\d*x the m = "
                        rf"{m_win:.4g} from the accelerating windows; kept the latter", note), note
    assert mp / m_win < 1 / 1.5
    # a fixed m is kept whatever the resonance says, with no note about it
    p, notes = initial_estimates([_accelerating(0.005), _linear_presliding()], {**_STATIC, "m": 0.005})
    assert p["m"] == 0.005 and not [n for n in notes if "start out of bounds" in n or "m from its resonance" in n]
    assert p["sigma0"] == pytest.approx(280.0, rel=1e-5)


def test_an_undriven_presliding_log_holds_m_and_starts_sigma1_at_half_critical():
    from frictionlab.ident.initial import initial_estimates

    p, notes = initial_estimates([_accelerating(0.003), _linear_presliding(chirp=False)], _STATIC)
    ev = p["_evidence"]
    m_win = 0.003 - 0.01 * 1e-3 / 2
    assert ev["excited"] is False and ev["band_fraction"] < 0.01
    assert p["m"] == pytest.approx(m_win, rel=1e-9)
    assert p["sigma0"] == pytest.approx(280.0, rel=1e-4)
    assert p["sigma1"] == pytest.approx(math.sqrt(p["sigma0"] * m_win), rel=1e-12)
    assert (f"sigma0, sigma1 from the presliding response of pre with m held at {m_win:.4g} (its torque puts "
            f"{100 * ev['band_fraction']:.2g} % of its power near the resonance {ev['resonance_hz']:.3g} Hz: not "
            f"excited; sigma1 started at sqrt(sigma0 m))") in notes


def test_starts_outside_the_physical_bounds_are_replaced_and_named(monkeypatch):
    from frictionlab.ident import initial as ini

    logs = [_accelerating(0.003), _linear_presliding()]
    real = ini.presliding_travel
    monkeypatch.setattr(ini, "presliding_travel", lambda lg, Fs: (20.0, real(lg, Fs)[1]))
    p, notes = ini.initial_estimates(logs, _STATIC)
    assert p["sigma0"] == pytest.approx(1.4 * 20.0, rel=1e-12)
    (note,) = [n for n in notes if n.startswith("start out of bounds: sigma0")]
    assert re.fullmatch(r"start out of bounds: sigma0 = 280 N·m/rad from the presliding fit of pre contradicts its "
                        r"travel \(\S+ counts up to 0\.5·Fs: secant stiffness 20, sigma0 within \[0\.7, 10\]x it\); "
                        r"started at 28", note), note
    # within [0.7, 10]x the secant kept, just outside replaced (the fitted 280 is exact to 1e-8)
    for k_sec, kept in ((28.01, True), (27.99, False), (399.9, True), (400.1, False)):
        monkeypatch.setattr(ini, "presliding_travel", lambda lg, Fs, k=k_sec: (k, real(lg, Fs)[1]))
        p, notes = ini.initial_estimates(logs, {**_STATIC, "m": 0.0025})
        assert p["sigma0"] == (pytest.approx(280.0, rel=1e-5) if kept else pytest.approx(1.4 * k_sec, rel=1e-12)), k_sec
    monkeypatch.setattr(ini, "presliding_travel", real)
    monkeypatch.setattr(ini, "presliding_fit", lambda lg, m0, s2, Fs, fit_m: (0.0025, 280.0, 100.0))
    p, notes = ini.initial_estimates(logs, _STATIC)
    s1_max = 10 * 2 * math.sqrt(280.0 * 0.0025)
    assert p["sigma1"] == pytest.approx(s1_max, rel=1e-12)
    assert (f"start out of bounds: sigma1 = 100 N·m·s/rad from the presliding fit is {100 / (s1_max / 10):.3g}x "
            f"critical damping 2·sqrt(sigma0·m); started at 10x critical ({s1_max:.3g})") in notes
    # Fs below Fc: the start is Fs = 1.001·Fc inside, the note says so; a fixed Fs is still returned
    p, notes = ini.initial_estimates([_accelerating(0.003)], {**_STATIC, "Fs": 0.1})
    assert "start out of bounds: Fs = 0.1 < Fc = 0.2 from the static map; started at Fs = Fc" in notes
    assert p["Fs"] == 0.1 and p["sigma0"] == pytest.approx(0.2 * 1.001 / (20 * 1e-5), rel=1e-12)


def test_the_static_map_start_is_fitted_on_the_steady_windows_of_both_directions():
    """Constant-velocity segments at ±(0.005 ... 1) rad/s, 0.5 s each, their torque the static map
    exactly: the windows inside a segment are steady, those across a change are not, and the fit
    returns the map."""
    from frictionlab.ident.initial import initial_estimates

    Fc, Fs, vs, s2 = 0.2, 0.3, 0.02, 0.01
    levels = [0.005, 0.01, 0.02, 0.04, 0.1, 0.3, 1.0]
    vel = np.repeat([s * v for s in (1, -1) for v in levels], 500)
    t = np.arange(vel.size) * 1e-3
    y = np.r_[0.0, np.cumsum(vel[:-1]) * 1e-3]
    u = np.sign(vel) * (Fc + (Fs - Fc) * np.exp(-(vel / vs) ** 2)) + s2 * vel
    p, notes = initial_estimates([Log(t=t, y=y, u=u, name="st")], {"m": 0.003})
    assert (p["Fc"], p["Fs"], p["vs"], p["sigma2"]) == pytest.approx((Fc, Fs, vs, s2), rel=1e-4)
    # per segment of 500 samples (starting at 500j): the 0.1 s windows (100 samples, hop 50) that
    # start at 500j + 0, 50, ..., 400 (9), the 0.4 s ones (400, hop 200) whose start, a multiple of
    # 200, is within 500j + [0, 100] (one each): 7·10 per direction
    assert "static map from 140 steady windows (70 positive, 70 negative velocities)" in notes


def test_the_evaluated_residuals_and_defects_are_the_interval_models_at_the_nodes(excitation):
    """The fit's assembly against the interval model run by hand node by node: residual j of
    interval k is its predicted position minus the encoder's, defect k the scaled gap
    (δx/σ_r, δv·M·Ts/σ_r, δz/σ_r) between its end state and node k+1, links only within a log."""
    from frictionlab.ident.fit import H_FIT, fit, interval_function, substeps

    log, truth = excitation
    p, X = truth["params"], truth["states"]
    logs = [_cut(log, 0, 100, "a"), _cut(log, 100, 190, "b")]
    # the nodes off the truth: the defects are not round-off
    rng = np.random.default_rng(14)
    states = [X[:, 0:100] + 1e-6 * rng.normal(size=(3, 100)), X[:, 100:190] + 1e-6 * rng.normal(size=(3, 90))]
    res = fit(logs, p, optimise=False, states=states, h_max=1e-4)        # 10 substeps, not H_FIT's 4
    nodes = [s[:, ::20] for s in states]
    n = substeps(1e-3, 1e-4, p, float(max(np.max(np.abs(nd[1])) for nd in nodes)))
    assert n == 10 and substeps(1e-3, H_FIT, p, 1.0) == 4
    F = interval_function(20, n)
    P = [p[k] for k in ("m", "sigma0", "sigma1", "sigma2", "Fc", "Fs", "vs")]
    sig_r = res.jac["sig_r"]
    gscale = np.array([1.0, 20e-3, 1.0]) / sig_r
    r_ref, g_ref = [], []
    for lg, nd in zip(logs, nodes):
        U = np.r_[lg.u, np.zeros(20 * nd.shape[1] - lg.u.size)]
        ys, ends = [], []
        for k in range(nd.shape[1]):
            xe, y = F(nd[:, k], P, U[20 * k:20 * k + 20].reshape(1, -1), 1e-3)
            ys.append(np.asarray(y).ravel())
            ends.append(np.asarray(xe).ravel())
        r_ref.append(np.concatenate(ys)[:lg.t.size] - lg.y)
        g_ref += [gscale * (ends[k] - nd[:, k + 1]) for k in range(nd.shape[1] - 1)]
    for r, ref in zip(res.residuals, r_ref):
        np.testing.assert_allclose(r, ref, rtol=1e-9, atol=1e-15)
    g_ref = np.concatenate(g_ref)
    assert g_ref.size == 3 * (4 + 4) and np.abs(g_ref).max() > 1e-3
    np.testing.assert_allclose(res.jac["g"], g_ref, rtol=1e-8, atol=1e-9 * np.abs(g_ref).max())


def test_a_log_of_one_interval_has_no_continuity_and_its_uncertainty_is_the_plain_least_squares(excitation):
    from frictionlab.ident.fit import fit
    from frictionlab.ident.uncertainty import _sparse, reduced_jacobian, theta_covariance

    log, truth = excitation
    lg = _cut(log, 2000, 2015, "one")
    res = fit([lg], truth["params"], optimise=False, states=[truth["states"][:, 2000:2015]],
              fixed={k: truth["params"][k] for k in ("sigma1", "sigma2", "Fc", "Fs", "vs")})
    assert res.jac["Jg"].shape == (0, 2 + 3) and res.jac["g"].size == 0
    J, nf = reduced_jacobian(res)                         # every column independent: no elimination
    np.testing.assert_array_equal(J, _sparse(res.jac["Jr"]).toarray())
    assert nf == 2
    C, n, p = theta_covariance(res)
    F = J.T @ J
    ref = np.linalg.inv(F + 1e-12 * F.diagonal().max() * np.eye(5))[:2, :2]
    assert (n, p) == (15, 5)
    np.testing.assert_allclose(C, 0.5 * (ref + ref.T), rtol=1e-6)


def test_a_block_of_blank_lines_reads_as_no_rows(tmp_path, monkeypatch):
    monkeypatch.setattr(logs_mod, "BLOCK_LINES", 5)
    lines = _rows(20).splitlines(keepends=True)
    lg = read_log(_csv(tmp_path, "t,y,u\n" + "".join(lines[:4]) + "\n" * 12 + "".join(lines[4:])))
    np.testing.assert_array_equal(lg.t, np.arange(20) * 1e-3)
    np.testing.assert_array_equal(lg.u, 0.1 + 1e-3 * np.arange(20))


def test_identify_refuses_a_non_finite_estimate(excitation, monkeypatch):
    from frictionlab.ident import identify as id_mod

    real = id_mod.fit

    def nan_fit(logs, p0, **kw):
        res = real(logs, p0, **kw)
        res.params = {**res.params, "vs": math.nan}
        return res
    monkeypatch.setattr(id_mod, "fit", nan_fit)
    with pytest.raises(ConfigError, match=r"^identify: the fit returned a non-finite estimate$"):
        _at_truth(excitation, fixed={"vs": 0.1})


def test_validation_replay_is_the_model_from_the_datas_first_state_to_its_rk4_step(excitation):
    """150 samples of the excitation log (v reverses nowhere in them): the replay from
    state_guess's first state against scipy's exact replay of the same torques; RK4's error
    scales as h⁴ (measured 5e-9 rad at 250 µs, 8e-12 at 50 µs); the shooting interval changes
    nothing (the replay is one chain)."""
    from frictionlab.ident.fit import FitError, simulate_log, state_guess

    log, truth = excitation
    p = truth["params"]
    lg = _cut(log, 500, 650, "val")
    X, _ = _zoh_replay(p, state_guess(lg, p)[:, 0], lg.u, 1e-3)
    y = simulate_log(lg, p)
    assert np.abs(y - X[0]).max() < 2e-8
    assert np.abs(simulate_log(lg, p, h_max=50e-6) - X[0]).max() < 1e-10
    np.testing.assert_array_equal(simulate_log(lg, p, interval=7), y)
    with pytest.raises(FitError, match=r"^val: the identified model diverged near t = 0\.501 s in the validation "
                                       r"simulation$") as exc:
        simulate_log(lg, {**p, "m": -1e-9})
    assert (exc.value.status, exc.value.iterations) == ("simulation", 0)


def test_the_steady_check_reads_both_window_lengths():
    """A 0.2 s run at 0.05 rad/s before 1 s at 0.5: only the 0.1 s windows fit inside the slow run.
    A slow ramp of 3 counts per 0.1 s: only the 0.4 s windows travel 8 counts."""
    t = np.arange(1200) * 1e-3
    vel = np.where(t < 0.2, 0.05, 0.5)
    short = Log(t=t, y=np.r_[0.0, np.cumsum(vel[:-1]) * 1e-3], u=np.where(t < 0.2, 0.25, 0.3), name="short")
    c = _check([short], {**PAPER_P, "vs": 0.1}, which="steady_vs_stribeck")
    assert c["sentence"].startswith("slowest steady velocity 0.05 rad/s") and c["ok"] is True
    q = 2.0**-14
    slow = Log(t=t, y=q * np.round(0.002 * t / q), u=np.full(1200, 0.25), name="slow")
    c = _check([slow], {**PAPER_P, "vs": 0.1}, which="steady_vs_stribeck")
    # (the fit of a rounded ramp: 0.00199)
    assert float(c["sentence"].split()[3]) == pytest.approx(0.002, rel=0.01), c["sentence"]


def test_a_file_of_exactly_max_bytes_is_read_one_byte_more_refused(tmp_path, monkeypatch):
    p = _csv(tmp_path, "t,y,u\n" + _rows(12))
    size = p.stat().st_size
    monkeypatch.setattr(logs_mod, "MAX_BYTES", size)
    assert len(read_log(p).t) == 12
    monkeypatch.setattr(logs_mod, "MAX_BYTES", size - 1)
    monkeypatch.setattr(logs_mod, "MAX_ROWS", 77)
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(p))}: file size {size} bytes is too large: the limit for a "
                                          rf"log is {size - 1} bytes \(about 77 rows\); split it or decimate it$"):
        read_log(p)


def test_identify_checks_the_validation_logs_units_and_sign_with_the_fitted_ones():
    from frictionlab.ident.identify import identify

    good = _accelerating(0.003)
    milli = Log(t=good.t, y=good.y, u=good.u / 1000, name="val_mNm")
    with pytest.raises(ConfigError, match=r"^torque RMS of acc \(0\.374 N·m\) is 1e\+03x that of val_mNm \(0\.000374 N·m\)"):
        identify([good], validate=[milli])
    flipped = Log(t=good.t, y=-good.y, u=good.u, name="val_flipped")
    with pytest.raises(ConfigError, match=r"^val_flipped: the torque does negative work"):
        identify([good], validate=[flipped])
    # the same torque moving the axis 1000x as far: too small for m_ref times those accelerations
    with pytest.raises(ConfigError, match=r"^val_far: column u \(RMS 0\.374\) is \S+x smaller than the inertia"):
        identify([good], validate=[Log(t=good.t, y=1000 * good.y, u=good.u, name="val_far")], m_ref=0.003)


def test_identify_bounds_fixed_values_by_the_logs_before_fitting():
    """From the starts: the largest logged torque (0.4698 N·m) bounds a fixed Fc, the windows'
    inertia (0.003 − σ2·Ts/2) a fixed m."""
    from frictionlab.ident.identify import identify

    lg = _accelerating(0.003)
    u_max = float(np.max(np.abs(lg.u)))
    assert u_max == pytest.approx(0.003 * 20 + 0.2 + 0.01 * (1 + 20 * 0.999), rel=1e-12)
    with pytest.raises(ConfigError, match=re.escape(f"--fix Fc=10 is outside the physical bounds (0, {1.5 * u_max:.3g}] "
                                                    f"N m: above 1.5x the largest torque logged ({u_max:.3g} N·m)")):
        identify([lg], fixed={**_STATIC, "Fc": 10.0, "Fs": 10.0, "m": 0.003})   # m: friction above u has no m
    m = 0.003 - 0.01 * 1e-3 / 2
    with pytest.raises(ConfigError, match=re.escape(f"--fix m=0.1 is outside the physical bounds [{m / 10:.3g}, "
                                                    f"{m * 10:.3g}] kg m^2: the logs' accelerating windows imply m = "
                                                    f"{m:.3g} (within 10x)")):
        identify([lg], fixed={**_STATIC, "m": 0.1})


def test_a_later_homotopy_stage_that_fails_leaves_the_last_converged_one(excitation):
    """Weights 1 then 1e9 with 7 iterations allowed: the second stage stops at the cap; without
    the exact stage the estimate, weight and status are the first stage's, bit for bit."""
    from frictionlab.ident.fit import fit

    lg, start, fixed, _ = _fc_problem(excitation)
    res = fit([lg], start, fixed=fixed, homotopy=(1.0, 1e9), max_iter=7, exact=False)
    ok = "Solved_To_Acceptable_Level"
    assert res.jac["stages"] == [{"W": 1.0, "status": ok, "iterations": 7},
                                 {"W": 1e9, "status": "Maximum_Iterations_Exceeded", "iterations": 7}]
    assert (res.status, res.jac["W"], res.continuity, res.iterations) == (ok, 1.0, "penalised", 14)
    assert res.params == fit([lg], start, fixed=fixed, exact=False).params


def test_a_segment_beside_a_chattering_run_is_fitted_as_its_own_log_from_min_rows_on(excitation):
    """The chattering run of the 800-sample log ends at sample 680: a log of 691 samples keeps the
    11 (MIN_ROWS) after it as a segment of its own, one of 690 drops the 10."""
    from frictionlab.ident.fit import fit

    _, start, fixed, _ = _fc_problem(excitation)
    log, _ = excitation
    for n, sizes in ((691, [480, 11]), (690, [480])):
        res = fit([_cut(log, 0, n, f"exc{n}")], start, fixed=fixed, exact_attempts=((0, {}),))
        assert res.continuity == "exact" and [r.size for r in res.residuals] == sizes, n
        assert res.jac["excluded"] == [{"log": f"exc{n}", "t0": 0.48, "t1": 0.679, "crossings": 14}]


def test_torque_unit_check_takes_the_90th_percentile_of_the_smoothed_accelerations():
    """y = 5t³ + 2t: the acceleration 30t grows along the log; the 10 ms window means, subsampled,
    their second differences over (10 ms)², and numpy's 90th percentile of them give m·|a|_90."""
    Ts, n, m = 1e-3, 400, 1e-3
    t = np.arange(n) * Ts
    y = 5 * t**3 + 2 * t
    ys = np.array([np.mean(y[i:i + 10]) for i in range(0, n - 9, 10)])
    a90 = float(np.percentile(np.abs(np.diff(ys, 2)) / (10 * Ts) ** 2, 90))
    # 38 accelerations, linear in the window index: the 90th percentile is at index 0.9·37, whose
    # centre sample is 10·(33.3 + 1) + 4.5: 30·0.3475 rad/s²
    assert a90 == pytest.approx(30 * 0.3475, rel=1e-9)
    with pytest.raises(ConfigError, match=re.escape(f"m·|a|_90 = {m * a90:.3g} N·m)")):
        logs_mod.check_torque_unit(Log(t=t, y=y, u=np.full(n, 1e-6), name="c"), m)


def test_torque_unit_windows_are_at_least_five_samples():
    """At Ts = 4 ms, 10 ms is 2.5 samples: the window is 5, so 25 samples give five window means
    and three accelerations: checked."""
    t = np.arange(25) * 4e-3
    with pytest.raises(ConfigError, match="slow: column u"):
        logs_mod.check_torque_unit(Log(t=t, y=50.0 * t**2, u=np.full(25, 1e-6), name="slow"), 1e-3)


def test_a_resonance_above_a_quarter_of_the_sample_rate_is_not_excited_whatever_the_band_holds():
    """At 4 kHz a fixed m of 8e-6 puts the start's resonance √(1.4·k_sec/m)/2π near 1.1 kHz, above
    0.25/Ts = 1 kHz; a chirp from 400 to 1500 Hz fills its band, far above the noise-free top."""
    from frictionlab.ident.initial import initial_estimates

    Ts = 2.5e-4
    t = np.arange(8000) * Ts
    u = np.where(t < 0.5, 0.5 * t, 0.25) + np.where(t > 0.7, 0.05 * ss.chirp(np.clip(t - 0.7, 0, None), 400, 1.3,
                                                                              1500, method="logarithmic"), 0.0)
    pre = Log(t=t, y=_zoh_linear(0.0025, 1.0, 280.0, u, Ts), u=u, kind="presliding", name="fast")
    p, _ = initial_estimates([pre], {**_STATIC, "m": 8e-6})
    ev = p["_evidence"]
    assert 1000.0 < ev["resonance_hz"] < 2000.0
    assert ev["band_fraction"] >= 0.01 and ev["band_over_noise"] >= 100.0
    assert ev["excited"] is False


def test_a_fit_with_every_parameter_fixed_has_no_free_direction(excitation):
    from frictionlab.ident.fit import fit
    from frictionlab.ident.uncertainty import uncertainty

    log, truth = excitation
    p = truth["params"]
    res = fit([_cut(log, 0, 100, "a")], p, fixed=p, optimise=False, states=[truth["states"][:, :100]])
    assert res.free == () and res.jac["Jr"].shape == (100, 3 * 5)
    u = uncertainty(res)
    assert u["weak"] == [] and u["correlation"] == {"names": [], "matrix": []} and u["cov_eigenvalues"] == []
    assert all(u["params"][k]["fixed"] and u["params"][k]["std"] == 0.0 for k in p)
    assert u["dof"] == 100 - 3


def test_without_accelerating_windows_the_longest_presliding_log_gives_m():
    from frictionlab.ident.initial import initial_estimates

    pre = _linear_presliding()
    short = Log(t=pre.t[:1500], y=pre.y[:1500], u=pre.u[:1500], kind="presliding", name="short")
    p, notes = initial_estimates([short, pre], _STATIC)
    assert (p["m"], p["sigma0"]) == pytest.approx((0.0025, 280.0), rel=1e-5)
    assert "_m_dynamic" not in p and p["_evidence"]["log"] == "pre" and "resonance_hz" not in p["_evidence"]
    assert "sigma0, sigma1 from the presliding response of pre, m from its resonance" in notes
    assert not [n for n in notes if n.startswith("inertia from the accelerating windows")]


def test_the_steady_check_needs_a_velocity_strictly_below_vs():
    from frictionlab.ident.initial import windows

    t = np.arange(1000) * 1e-3
    lg = Log(t=t, y=-0.05 * t, u=np.full(1000, -0.3), name="s")
    W = np.vstack([windows(lg, ws) for ws in (0.1, 0.4)])
    vmin = float(np.min(np.abs(W[W[:, 3] > 0][:, 0])))
    assert _check([lg], {**PAPER_P, "vs": vmin}, which="steady_vs_stribeck")["ok"] is False
    assert _check([lg], {**PAPER_P, "vs": float(np.nextafter(vmin, 1.0))}, which="steady_vs_stribeck")["ok"] is True


def test_a_start_that_diverges_is_refused_naming_the_non_finite_count_the_substeps_and_the_start(excitation):
    """m = 1e-9 at the paper's σ1: (2σ1 + σ2)/m = 2e9 1/s, far past RK4's limit at the cap of 32
    substeps; the count is that of the non-finite residuals and defects of the same start
    evaluated without Ipopt."""
    from frictionlab.ident.fit import FitError, fit, substeps

    log, truth = excitation
    lg = _cut(log, 0, 20, "a")
    start = {**truth["params"], "m": 1e-9}
    fixed = {k: start[k] for k in ("sigma0", "sigma1", "sigma2", "Fc", "Fs", "vs")}
    ev = fit([lg], start, fixed=fixed, optimise=False, interval=5)      # short intervals: a small model
    bad = int(np.sum(~np.isfinite(ev.residuals[0])) + np.sum(~np.isfinite(ev.jac["g"])))
    assert bad > 0 and substeps(1e-3, 250e-6, start, 1.0) == 32
    with pytest.raises(FitError, match="^" + re.escape(
            f"output-error fit cannot start: the model diverges at the start ({bad} non-finite residuals or defects "
            f"with 32 RK4 substeps per sample; start {{m=1e-09, sigma0=280, sigma1=1, sigma2=0.005, Fc=0.22, "
            f"Fs=0.39, vs=0.1}}); what might help: --fix a parameter")) as exc:
        fit([lg], start, fixed=fixed, interval=5)
    assert (exc.value.status, exc.value.iterations) == ("start", 0)


def test_a_blind_parameter_is_overruled_in_the_params_the_model_params_and_the_weak_list(excitation):
    """The excitation log re-rounded to 2^13 counts (7.7e-4 rad, Fs/σ0 = 1.4e-3 rad is 1.8 counts):
    the data check calls σ0 and σ1 blind; identify drops their intervals and appends one weak direction
    each, after the intervals' own."""
    from frictionlab.ident.identify import identify
    from frictionlab.ident.uncertainty import PINNED_BY

    log, truth = excitation
    X = truth["states"][:, :1000]                         # 1 s: 0.24 rad of travel, over 200 quanta
    q = 2 * np.pi / 8192
    coarse = Log(t=log.t[:1000], y=q * np.round(X[0] / q), u=log.u[:1000], name="coarse")
    out = identify([coarse], fit_options={"optimise": False}, start=(truth["params"], [X]))
    enc = out["checks"][0]
    assert enc["check"] == "encoder_vs_presliding" and enc["blind"] == ["sigma0", "sigma1"]
    blind = [{"direction": {k: 1.0}, "log_std": None,
              "sentence": f"{k} is not identifiable from these data whatever its interval says (data check); what "
                          f"would pin it: {PINNED_BY[k]}"} for k in ("sigma0", "sigma1")]
    assert out["weak"][-2:] == blind
    for k in ("sigma0", "sigma1"):
        assert out["params"][k] == {"estimate": truth["params"][k], "std": None, "ci95_low": 0.0, "ci95_high": None,
                                    "identifiable": False}
        assert out["model_params"][k]["identifiable"] is False and out["model_params"][k]["ci95_high"] is None
    assert out["params"]["m"]["identifiable"] is True


def test_a_resonance_is_excited_only_with_both_the_band_share_and_the_margin_over_noise():
    """A chirp of 0.005 N·m (a hundredth of the power of 0.05) beside the ramp: both its band share
    and its margin over the top band fall short. The chirp of 0.05 with white torque of 0.01 N·m:
    its band holds a fifth of the power, but at 36x the noise's density, not 100x."""
    from frictionlab.ident.initial import EXCITED_FRACTION, EXCITED_OVER_NOISE, initial_estimates

    for pre, share_ok in ((_linear_presliding(amplitude=0.005), False), (_linear_presliding(noise=0.01), True)):
        ev = initial_estimates([_accelerating(0.003), pre], _STATIC)[0]["_evidence"]
        assert (ev["band_fraction"] >= EXCITED_FRACTION) is share_ok and ev["band_over_noise"] < EXCITED_OVER_NOISE
        assert ev["excited"] is False


# --- seed-3 survivors (issue 23, docs/mutation.md): mutants the tests above let live

def _spy_least_squares(monkeypatch):
    """Every call of scipy's least_squares as (x0, kwargs); the real solver still runs."""
    import scipy.optimize as so

    calls, real = [], so.least_squares

    def spy(fun, x0, **kw):
        calls.append((np.array(x0, dtype=float), kw))
        return real(fun, x0, **kw)

    monkeypatch.setattr(so, "least_squares", spy)
    return calls


def test_static_map_starts_fs_minus_fc_at_one_percent_of_fc_without_a_falling_branch(monkeypatch):
    """No Stribeck hump (F = Fc + σ2·v): Fs0 is its floor 1.01·Fc0, so every grid start holds
    Fs − Fc = 0.01·Fc0. (The max with 1e-3·Fc0 beside it cannot bind: Fs0 >= 1.01·Fc0.)"""
    from frictionlab.ident.initial import fit_static_map

    calls = _spy_least_squares(monkeypatch)
    v = np.geomspace(0.01, 3.0, 16)
    fit_static_map(v, 0.05 + 0.002 * v)
    assert len(calls) == 12
    for x0, _ in calls:
        assert math.exp(x0[0]) == pytest.approx(0.05, rel=1e-9)
        assert math.exp(x0[1]) == pytest.approx(0.01 * 0.05, rel=1e-6)


def test_presliding_fit_hands_least_squares_unit_parameter_scales_within_its_bounds(monkeypatch):
    """x_scale = 1: θ is log m, the damping share in [0, 1] and log k, all of order one (scipy's
    default scales by the Jacobian instead); the bounds are the share's [1e-6, 1] and ±10 on the logs."""
    from frictionlab.ident.initial import presliding_fit

    calls = _spy_least_squares(monkeypatch)
    Ts, n = 1e-3, 200
    u = 0.05 * np.sin(2 * np.pi * 20 * np.arange(n) * Ts)
    lg = Log(t=np.arange(n) * Ts, y=_zoh_linear(0.0025, 1.0, 280.0, u, Ts), u=u, name="pre")
    presliding_fit(lg, 0.001, 0.2, 0.39)
    ((x0, kw),) = calls
    k0 = math.log(np.max(np.abs(u)) / np.max(np.abs(lg.y)))
    np.testing.assert_allclose(x0, [math.log(0.001), 0.05, k0], rtol=1e-12)
    assert kw["method"] == "trf" and kw["x_scale"] == 1.0
    np.testing.assert_allclose(kw["bounds"], [[math.log(0.001) - 10, 1e-6, k0 - 10],
                                              [math.log(0.001) + 10, 1.0, k0 + 10]], rtol=1e-12)


def test_a_window_travelling_exactly_eight_quanta_is_steady(monkeypatch):
    """Ts = 2^-10 s, q = 2^-14 rad, 17 samples: a window whose fitted velocity is 2^-5 rad/s
    travels exactly 8 q over its 16 intervals and is steady (the limit is inclusive). The fit is
    replaced by its exact answer (v = 2^-5, no acceleration, constant torque) so that the
    boundary does not hang on how a LAPACK build rounds the least squares."""
    from frictionlab.ident import initial

    Ts, q = 2.0**-10, 2.0**-14
    counts = np.r_[0, np.cumsum(np.isin(np.arange(16), (0, 1, 2, 6, 8, 10, 11, 12)))]
    lg = Log(t=Ts * np.arange(17), y=q * counts, u=np.full(17, 0.3), name="w")
    assert lg.quantum == q
    exact = {2: np.array([0.0, 2.0**-5, 0.0]), 1: np.array([0.0, 0.3])}       # y(t), then u(t)
    monkeypatch.setattr(initial.np, "polyfit", lambda x, y, deg: exact[deg])
    ((v, _, _, steady),) = initial.windows(lg, 17 * Ts)
    assert abs(v) * 16 * Ts == 8 * q and steady == 1.0


def test_torque_sign_check_runs_on_exactly_sign_travel_quanta_of_travel():
    """q = 2^-10: 200 steps of one quantum sum to exactly SIGN_TRAVEL·q, so the log is checked and
    a torque against the motion refused; one step fewer is not checked."""
    q = 2.0**-10
    y = q * np.arange(logs_mod.SIGN_TRAVEL + 1)
    lg = _log(len(y), y=y, u=-np.ones(len(y)), name="s")
    assert np.sum(np.abs(np.diff(lg.y))) == logs_mod.SIGN_TRAVEL * lg.quantum
    with pytest.raises(ConfigError, match="^s: the torque does negative work on the axis"):
        logs_mod.check_torque_sign(lg)
    logs_mod.check_torque_sign(_log(len(y) - 1, y=y[:-1], u=-np.ones(len(y) - 1), name="s"))


# --- seed-4 survivors (issue 23, docs/mutation.md): mutants the tests above let live

def test_an_exact_attempts_own_ipopt_options_reach_its_solver(excitation, monkeypatch):
    """Warm start, no homotopy, max_iter 0: the two exact attempts each build one solver, and the
    second's option dict (EXACT_ATTEMPTS' "no scaling" retry) is in its Ipopt options, the first's
    empty one adds nothing."""
    import casadi as ca

    from frictionlab.ident.fit import FitError, fit

    lg, start, fixed, _ = _fc_problem(excitation)
    w = fit([lg], start, fixed=fixed, optimise=False).jac["w"]
    seen, real = [], ca.nlpsol

    def spy(name, plugin, nlp, opts):
        seen.append(dict(opts["ipopt"]))
        return real(name, plugin, nlp, opts)

    monkeypatch.setattr(ca, "nlpsol", spy)
    with pytest.raises(FitError, match="failed in the exact-continuity stage from the warm start"):
        fit([lg], start, fixed=fixed, homotopy=(), warm=w, max_iter=0,
            exact_attempts=((40, {}), (25, {"nlp_scaling_method": "none"})), one_step=False)
    assert [o.get("nlp_scaling_method") for o in seen] == [None, "none"]
    assert [o["max_iter"] for o in seen] == [0, 0]


def test_static_map_floors_a_negative_fc_start_at_a_thousandth_of_the_largest_torque(monkeypatch):
    """F = 0.01·v·|v| (no Coulomb level, convex): the straight line through the faster half has a
    negative intercept (−0.0139), so every grid start's Fc is the floor 1e-3·max|F| = 9e-5."""
    from frictionlab.ident.initial import fit_static_map

    calls = _spy_least_squares(monkeypatch)
    v = np.geomspace(0.01, 3.0, 16)
    v = np.r_[-v, v]
    F = 0.01 * v * np.abs(v)
    fit_static_map(v, F)
    assert len(calls) == 12
    for x0, _ in calls:
        assert math.exp(x0[0]) == pytest.approx(1e-3 * float(np.max(np.abs(F))), rel=1e-12)


def test_a_presliding_log_travelling_exactly_ten_quanta_is_fitted_nine_is_not():
    """q = 2^-12 rad: a presliding log stepping up one quantum at a time to 10 q (np.ptp exact)
    is a response and gets the presliding fit; stopping at 9 q it is quantisation, named with
    its count, and σ0, σ1 get the crude starts. m fixed: no accelerating windows here."""
    from frictionlab.ident.initial import initial_estimates

    q, n = 2.0**-12, 400
    t = np.arange(n) * 1e-3
    u = np.minimum(t, 0.25)
    for top, fitted in ((10, True), (9, False)):
        lg = Log(t=t, y=q * np.minimum(np.arange(n) // 20, top), u=u, kind="presliding", name="pre")
        assert lg.quantum == q and np.ptp(lg.y) == top * q
        p, notes = initial_estimates([lg], {**_STATIC, "m": 0.0025})
        assert any(n_.startswith("sigma0, sigma1 from the presliding response of pre") for n_ in notes) is fitted
        too_few = f"the presliding log spans {top} encoder quanta: too few to fit; crude starts for sigma0, sigma1"
        assert (too_few in notes) is not fitted
        assert p["_evidence"]["presliding_counts"] == top


# ---------------------------------------------------------------- the one-step estimate


def test_a_penalised_stage_that_ran_out_of_iterations_still_gives_the_one_step_estimate(excitation):
    """Fc free, the penalised stage capped at 3 of the 7 iterations it needs: its last iterate is
    linearised, and the exact problem's Gauss-Newton step from there lands within 1e-5 of the
    exact fit's Fc (the problem is nearly linear in Fc), labelled one-step, with Ipopt's status
    of the stage that stopped."""
    from frictionlab.ident.fit import fit

    lg, start, fixed, p = _fc_problem(excitation)
    exact = fit([lg], start, fixed=fixed)
    res = fit([lg], start, fixed=fixed, max_iter=3)
    assert res.continuity == "one-step" and res.status == "Maximum_Iterations_Exceeded"
    assert [(s["W"], s["status"], s["iterations"]) for s in res.jac["stages"]] == [
        (1.0, "Maximum_Iterations_Exceeded", 3), (None, "one-step", 0)]
    assert res.iterations == 3
    assert res.params["Fc"] == pytest.approx(exact.params["Fc"], rel=1e-5)
    assert res.params["Fc"] != pytest.approx(start["Fc"], rel=1e-3)


def test_a_one_step_that_moves_a_parameter_too_far_is_rejected_and_said(excitation, monkeypatch):
    """ONE_STEP_MAX_FACTOR at 1 rejects any move: a converged penalised stage then stands as the
    estimate (labelled penalised), and an unconverged one raises as before, the rejected step on
    the record with the factor it would have moved."""
    import frictionlab.ident.fit as fit_mod

    lg, start, fixed, _ = _fc_problem(excitation)
    monkeypatch.setattr(fit_mod, "ONE_STEP_MAX_FACTOR", 1.0)
    pen = fit_mod.fit([lg], start, fixed=fixed, exact=False)
    res = fit_mod.fit([lg], start, fixed=fixed, exact_attempts=((0, {}),))
    assert res.continuity == "penalised" and res.params == pen.params and res.jac["W"] == 1.0
    rej = res.jac["stages"][-1]
    assert rej["status"] == "one-step rejected" and rej["max_factor"] > 1.0
    with pytest.raises(fit_mod.FitError, match=r"'status': 'one-step rejected', 'iterations': 0, 'max_factor': 1\.\d+"):
        fit_mod.fit([lg], start, fixed=fixed, max_iter=3)


def test_identify_claims_no_interval_where_continuity_is_not_exact(excitation):
    """Penalised and one-step estimates: every free parameter's interval is unbounded, its std
    None, flagged, with one sentence naming them and why; the fixed ones stay fixed; the note
    says which estimate it is."""
    from frictionlab.ident.identify import ONE_STEP_NOTE, PENALISED_NOTE, UNTRUSTED, continuity_note, identify

    log, truth = excitation
    p = truth["params"]
    lg = _cut(log, 0, 400, "exc400")
    fixed = {k: v for k, v in p.items() if k not in ("Fc", "Fs")}
    start = ({**p, "Fc": 1.1 * p["Fc"]}, [truth["states"][:, :400]])
    for opts, cont, note in (({"exact": False}, "penalised", PENALISED_NOTE),
                             ({"exact_attempts": ((0, {}),)}, "one-step", ONE_STEP_NOTE)):
        out = identify([lg], fixed=fixed, fit_options=opts, start=start)
        assert out["continuity"] == cont and note in out["notes"] and continuity_note(cont) == note
        for k in ("Fc", "Fs"):
            assert out["params"][k] == {"estimate": out["params"][k]["estimate"], "std": None, "ci95_low": 0.0,
                                        "ci95_high": None, "identifiable": False}, (cont, k)
        assert out["weak"][-1] == {"direction": {"Fc": 1.0, "Fs": 1.0}, "log_std": None,
                                   "sentence": UNTRUSTED.format(names="Fc, Fs", continuity=cont)}
        assert out["params"]["m"]["std"] == 0.0 and out["params"]["m"]["identifiable"]
        assert out["model_params"]["Fc"]["ci95_high"] is None
    assert continuity_note("exact") is None
    exact = identify([lg], fixed=fixed, start=start)
    assert exact["continuity"] == "exact" and exact["params"]["Fc"]["identifiable"]
    assert not any(w["sentence"].startswith("Fc, Fs: no interval") for w in exact["weak"])


def test_a_one_step_across_fs_equal_fc_is_rejected(excitation, monkeypatch):
    """The Gauss-Newton step ignores the inequality Fs >= Fc: with Fs fixed just below the
    truth's Fc (Fc free, from 1.1x the truth), the penalised stage ends on Fs = Fc and the step
    crosses it (measured: by 2.7x; the factor rule widened to 10x, so that the inequality alone
    rejects it); the rejection is said, and the estimate is the penalised one."""
    import frictionlab.ident.fit as fit_mod
    from frictionlab.ident.fit import fit

    monkeypatch.setattr(fit_mod, "ONE_STEP_MAX_FACTOR", 10.0)

    lg, start, fixed, p = _fc_problem(excitation)
    low = {**fixed, "Fs": 0.99 * p["Fc"]}
    start_low = {**start, "Fs": low["Fs"]}
    pen = fit([lg], start_low, fixed=low, exact=False)
    assert pen.params["Fc"] <= low["Fs"] * (1 + 1e-6)         # the penalised stage keeps Fs >= Fc (Ipopt's tol)
    res = fit([lg], start_low, fixed=low, exact_attempts=((0, {}),), cut_chatter=False)
    rej = res.jac["stages"][-1]
    assert rej["status"] == "one-step rejected" and rej["Fs_below_Fc"] is True and 1.5 < rej["max_factor"] < 10
    assert res.continuity == "penalised" and res.params == pen.params
