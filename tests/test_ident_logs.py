"""Reading identification logs from real files: every failure names the file and the row, line or
column; short, binary, ragged and oversized files are refused before the fit; a torque in the
wrong unit in one log of several is named before the fit (issue 21, rows 5, 13-15)."""

import tracemalloc

import numpy as np
import pytest

from frictionlab.cli import main
from frictionlab.errors import ConfigError
from frictionlab.ident import experiments as ex
from frictionlab.ident import logs as L
from frictionlab.ident.identify import identify
from frictionlab.ident.logs import Log, check_torque_magnitudes, read_log, write_log
from frictionlab.model.friction import LuGre
from frictionlab.model.plant import Plant

PAPER = Plant(m=0.0025, friction=LuGre(sigma2=0.005))
KINDS = ("stribeck", "presliding", "excitation")


def _csv(path, n, *, last=None):
    rows = [f"{k * 1e-3!r},{float(np.sin(k * 1e-3))!r},{float(np.cos(k * 1e-3))!r}" for k in range(n)]
    if last is not None:
        rows[-1] = last
    path.write_text("# kind: excitation\nt,y,u\n" + "\n".join(rows) + "\n")
    return path


def _refused(capsys, path, match):
    """The CLI refuses ``path`` with one line (exit 2, no traceback) that names it and matches."""
    assert main(["identify", str(path), "--out", str(path.with_suffix(".toml"))]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and str(path) in err, err
    assert __import__("re").search(match, err), err
    assert not path.with_suffix(".toml").exists()


def test_log_too_short_for_the_filters_is_refused_with_the_minimum(tmp_path, capsys):
    # 10 rows used to reach scipy's savgol_filter (an 11-sample window) and die with its ValueError.
    p = _csv(tmp_path / "short.csv", 10)
    with pytest.raises(ConfigError, match=r"short\.csv: 10 data row\(s\) is too short: a log needs at least 11 rows"):
        read_log(p)
    _refused(capsys, p, r"at least 11 rows")
    assert len(read_log(_csv(tmp_path / "ok.csv", L.MIN_ROWS)).t) == L.MIN_ROWS


@pytest.mark.parametrize("content, match", [
    (b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4, r"line 1, byte 1 = b'\\x89' is not UTF-8 text"),
    (b"t,y,u\n0,0,0\n0.001,0\xff,0\n", r"line 3, byte 8 = b'\\xff' is not UTF-8 text"),
    (b"t,y,u\n0,0,0\n0.001,\x000,0\n", r"line 3, byte 7 is a NUL byte"),
    (b"t,y,u\n" + b"1" * (L.MAX_LINE + 10) + b"\n", r"line 2 is longer than 65536 bytes"),
    (b'"t,y,u\n0,0,0\n', r"line 1 is not CSV"),
])
def test_binary_or_garbled_file_is_a_clear_error(tmp_path, capsys, content, match):
    # A binary file used to end in a UnicodeDecodeError traceback.
    p = tmp_path / "bin.csv"
    p.write_bytes(content)
    with pytest.raises(ConfigError, match=match):
        read_log(p)
    _refused(capsys, p, match)


def test_unreadable_path_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"cannot read the log \(Is a directory\)"):
        read_log(tmp_path)


def test_row_with_an_extra_field_is_refused(tmp_path, capsys):
    p = _csv(tmp_path / "extra.csv", 20)
    lines = p.read_text().splitlines()
    lines[6] += ",0.5"                           # data row 5 (line 7) has a fourth field
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=r"extra\.csv: row 5 \(line 7\) has 4 fields, the header 3 \(t,y,u\)"):
        read_log(p)
    _refused(capsys, p, r"row 5 \(line 7\) has 4 fields")
    # extra columns named in the header are still ignored
    p.write_text("t,y,u,i\n" + "\n".join(f"{k * 1e-3},{k},{k},7" for k in range(12)) + "\n")
    assert len(read_log(p).u) == 12


def test_nan_in_the_last_row_of_a_large_log_streams(tmp_path):
    # A 190 MB log with a NaN in its last row used to take a minute at 2.2 GB: the whole text and
    # its list of lines were in memory. Streamed, the peak is the three float columns
    # (24 bytes a row, under half of a ~60-byte text row) whatever the file's size.
    n = 380_000
    p = _csv(tmp_path / "big.csv", n, last="0.5,nan,0")
    size = p.stat().st_size
    assert size > 18e6
    tracemalloc.start()
    try:
        with pytest.raises(ConfigError, match=rf"big\.csv: row {n}, column y = nan is invalid: must be a finite"):
            read_log(p)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < size, (peak, size)             # the old reader peaked at over 3x


def test_log_size_limits_name_the_size_and_the_limit(tmp_path, monkeypatch, capsys):
    p = _csv(tmp_path / "sized.csv", 40)
    monkeypatch.setattr(L, "MAX_BYTES", 1000)
    size = p.stat().st_size
    with pytest.raises(ConfigError, match=rf"sized\.csv: file size {size} bytes is too large: the limit for a log is "
                                          rf"1000 bytes"):
        read_log(p)
    _refused(capsys, p, "the limit for a log is 1000 bytes")
    monkeypatch.setattr(L, "MAX_BYTES", 10**9)
    monkeypatch.setattr(L, "MAX_ROWS", 30)
    with pytest.raises(ConfigError, match=r"sized\.csv: row 31 \(line 33\): more than 30 data rows, the limit"):
        read_log(p)


@pytest.fixture(scope="module")
def experiment_logs():
    return [ex.make_experiment(PAPER, k, ex.Setup(), seed=0)[0] for k in KINDS]


def test_the_experiments_logs_pass_the_unit_checks(experiment_logs):
    coarse = [ex.make_experiment(Plant(m=0.01, friction=LuGre(sigma2=0.02, Fc=0.3, Fs=0.5)), k,
                                 ex.Setup(encoder_counts=4096, torque_noise_std=0.005), seed=1)[0] for k in KINDS]
    for logs in (experiment_logs, coarse, experiment_logs[:2], experiment_logs[1:]):
        check_torque_magnitudes(logs)


def test_one_log_in_mNm_among_three_is_named_before_the_fit(experiment_logs, tmp_path, capsys):
    # The stribeck log's torque x1000 (mN·m), the other two in N·m: used to fit for 4 minutes and
    # end with "fit did not converge". Now refused before the fit, naming that file only.
    paths = []
    for lg in experiment_logs:
        k = 1000.0 if lg.kind == "stribeck" else 1.0
        paths.append(tmp_path / f"{lg.kind}.csv")
        write_log(Log(t=lg.t, y=lg.y, u=k * lg.u, kind=lg.kind, meta=lg.meta), paths[-1])
    out = tmp_path / "m.toml"
    assert main(["identify", *map(str, paths), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    head = err.split(": column u")[0]
    assert head.endswith("stribeck.csv") and "presliding.csv (" in err and "excitation.csv (" in err, err
    assert "x larger than in the other logs" in err and "must be in N·m in every log" in err
    assert not out.exists()
    # Two logs a unit apart: which one is wrong cannot be told, so both are named.
    two = [Log(t=lg.t, y=lg.y, u=k * lg.u, kind=lg.kind, name=f"{lg.kind}.csv")
           for lg, k in zip(experiment_logs[::2], (1000.0, 1.0))]
    with pytest.raises(ConfigError, match=r"torque RMS of stribeck\.csv \(.* N·m\) is .*x that of excitation\.csv"):
        identify(two)
    # A validation log in mN·m is named too.
    with pytest.raises(ConfigError, match=r"^stribeck\.csv: column u"):
        identify(experiment_logs[1:], validate=[two[0]])


def test_fast_and_row_by_row_parsing_agree(tmp_path, monkeypatch):
    # numpy parses plain blocks; a block with a comment, quotes, blank lines or a bad value goes
    # row by row: the same numbers, and the row numbers count across blocks.
    monkeypatch.setattr(L, "BLOCK_LINES", 7)
    plain = read_log(_csv(tmp_path / "plain.csv", 40))
    lines = (tmp_path / "plain.csv").read_text().splitlines()
    t, y, u = lines[12].split(",")
    lines[12] = f'{t},"{y}",{u}'                        # a quoted cell
    lines.insert(20, "# operator: x")
    lines.insert(30, "")
    (tmp_path / "mixed.csv").write_text("\n".join(lines) + "\n")
    mixed = read_log(tmp_path / "mixed.csv")
    assert mixed.meta["operator"] == "x" and mixed.kind == "excitation"
    for c in ("t", "y", "u"):
        np.testing.assert_array_equal(getattr(mixed, c), getattr(plain, c))
    lines[35] = lines[35].split(",")[0] + ",inf,0"        # line 36: data row 32 (a comment and a blank before)
    (tmp_path / "mixed.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=r"row 32, column y = inf is invalid: must be a finite number \(line 36\)"):
        read_log(tmp_path / "mixed.csv")
