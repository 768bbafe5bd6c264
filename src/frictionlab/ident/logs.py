"""Experiment logs: CSV with columns t [s], y [rad], u [N·m] and an optional ``# kind: ...`` line.

Row k holds the encoder sample y[k] at t[k] and the torque u[k] applied over [t[k], t[k+1]]
(zero-order hold), the order a drive's interrupt logs them. Every check names the file, the row
(1-based data row, as a spreadsheet shows it after the header) or the column and what is allowed.
Writing goes through a temporary file in the target folder and a rename, so a failed write never
leaves a half-written log behind. Format: docs/logs.md.
"""

import csv
import io
import itertools
import math
import os
from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..files import atomic_write

COLUMNS = ("t", "y", "u")
KINDS = ("stribeck", "presliding", "excitation")
#: Relative spread of the sample intervals accepted as one sample time (jitter of a logger).
TS_JITTER = 0.01
#: Fewest rows: the velocity estimate of the fit's state guess is a Savitzky-Golay filter over
#: this many samples (ident.fit.state_guess).
MIN_ROWS = 11
#: Largest log: a million rows is 100 s at 10 kHz, far more than an output-error fit takes in
#: reasonable time (its cost grows with the samples); the byte limit refuses a larger file before
#: reading it (about 130 characters a row: repr-exact floats and a few extra columns).
MAX_ROWS = 1_000_000
MAX_BYTES = 128 * 1024 * 1024
#: Longest line read: a row of t, y, u and a few extra columns is under 200 characters.
MAX_LINE = 65536
#: Lines parsed at once (about 0.5 MB of text: memory stays the columns plus one block).
BLOCK_LINES = 8192


@dataclass(frozen=True)
class Log:
    """One experiment: t [s] (uniform, increasing), y [rad], u [N·m]; kind: experiment type
    from the comment line ("" if absent); name: where it came from (for messages)."""

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    kind: str = ""
    name: str = "<log>"
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        validate(self.t, self.y, self.u, self.name)
        if self.kind and self.kind not in KINDS:
            raise ConfigError(f"{self.name}: kind = {self.kind!r} is invalid: must be one of {list(KINDS)} or absent")

    @property
    def Ts(self) -> float:
        """Sample time [s]: the mean interval."""
        return float((self.t[-1] - self.t[0]) / (len(self.t) - 1))

    @property
    def quantum(self) -> float:
        """Encoder quantum [rad] estimated from the data: the smallest non-zero position change
        (0 if y is not on a grid, e.g. an ideal sensor)."""
        d = np.abs(np.diff(self.y))
        d = d[d > 1e-12]
        if d.size == 0:
            return 0.0
        q = float(np.min(d))
        # On a grid, every change is an integer number of quanta.
        return q if np.max(np.abs(d / q - np.round(d / q))) < 1e-3 else 0.0


def validate(t, y, u, name: str) -> None:
    """ConfigError for unequal lengths, too few rows, NaN/inf, non-monotone or non-uniform time."""
    lengths = {"t": len(t), "y": len(y), "u": len(u)}
    if len(set(lengths.values())) != 1:
        raise ConfigError(f"{name}: columns have unequal lengths {lengths}; every row needs t, y and u")
    n = lengths["t"]
    if n < MIN_ROWS:
        raise ConfigError(f"{name}: {n} data row(s) is too short: a log needs at least {MIN_ROWS} rows (the "
                          f"fit's velocity estimate filters over {MIN_ROWS} samples)")
    for col, arr in zip(COLUMNS, (t, y, u)):
        bad = ~np.isfinite(arr)
        if bad.any():
            k = int(np.argmax(bad))
            raise ConfigError(f"{name}: row {k + 1}, column {col} = {float(arr[k])} is invalid: must be a finite number "
                              f"(an empty cell reads as nan)")
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0)) + 1
        raise ConfigError(f"{name}: row {k + 1}: t = {float(t[k]):.9g} is not after row {k}'s t = {float(t[k - 1]):.9g}; "
                          f"time must increase strictly")
    Ts = (t[-1] - t[0]) / (n - 1)
    off = np.abs(dt - Ts) > TS_JITTER * Ts
    if off.any():
        k = int(np.argmax(off)) + 1
        raise ConfigError(f"{name}: row {k + 1}: sample interval {dt[k - 1]:.6g} s differs from the mean "
                          f"Ts = {Ts:.6g} s by more than {100 * TS_JITTER:g} %; logs must be uniformly sampled "
                          f"(resample, or split the file at the gap)")


def _lines(fh, name: str):
    """(line number, text) of each physical line, read in bounded pieces and decoded one at a time
    (so a binary file fails at its line, and no line longer than MAX_LINE is ever held)."""
    for lineno in itertools.count(1):
        raw = fh.readline(MAX_LINE + 1)
        if not raw:
            return
        if len(raw) > MAX_LINE and not raw.endswith(b"\n"):
            raise ConfigError(f"{name}: line {lineno} is longer than {MAX_LINE} bytes; a log row is t,y,u "
                              f"(is it a CSV text file?)")
        nul = raw.find(b"\0")
        if nul >= 0:
            raise ConfigError(f"{name}: line {lineno}, byte {nul + 1} is a NUL byte; a log is a CSV text file")
        try:
            text = raw.decode("utf-8-sig" if lineno == 1 else "utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{name}: line {lineno}, byte {exc.start + 1} = {raw[exc.start:exc.start + 1]!r} is not "
                              f"UTF-8 text; a log is a CSV text file") from None
        yield lineno, text


def read_log(path) -> Log:
    """Read a log CSV; ConfigError naming the file, row and column on bad input.

    The file is streamed: memory holds the three float columns (24 bytes a row), never the text,
    and the first bad value ends the read at its row. Larger than MAX_BYTES or MAX_ROWS is refused.
    """
    path = Path(path)
    name = str(path)
    try:
        fh = open(path, "rb")
    except FileNotFoundError:
        raise ConfigError(f"{name}: no such log file") from None
    except OSError as exc:
        raise ConfigError(f"{name}: cannot read the log ({exc.strerror})") from None
    with fh:
        try:
            size = os.fstat(fh.fileno()).st_size
            if size > MAX_BYTES:
                raise ConfigError(f"{name}: file size {size} bytes is too large: the limit for a log is {MAX_BYTES} "
                                  f"bytes (about {MAX_ROWS} rows); split it or decimate it")
            return _parse(_lines(fh, name), name)
        except OSError as exc:
            raise ConfigError(f"{name}: cannot read the log ({exc.strerror or exc})") from None


def _content(lines, meta: dict):
    """(line number, stripped text) of the lines that are neither blank nor comments; the comments'
    ``key: value`` pairs go into ``meta``."""
    for lineno, line in lines:
        s = line.strip()
        if s.startswith("#"):
            key, sep, value = s[1:].partition(":")
            if sep:
                meta[key.strip()] = value.strip()
        elif s:
            yield lineno, s


def _fields(name: str, lineno: int, s: str) -> list:
    try:
        return next(csv.reader([s], strict=True))
    except csv.Error as exc:
        raise ConfigError(f"{name}: line {lineno} is not CSV ({exc})") from None


def _row(name: str, lineno: int, s: str, k: int, header: list, idx: list) -> tuple:
    """t, y, u of data row ``k`` (text ``s`` of line ``lineno``), or the ConfigError naming them."""
    where = f"row {k} (line {lineno})"
    if k > MAX_ROWS:
        raise ConfigError(f"{name}: {where}: more than {MAX_ROWS} data rows, the limit for a log; split it or "
                          f"decimate it")
    fields = _fields(name, lineno, s)
    vals = []
    for col, i in zip(COLUMNS, idx):
        if i >= len(fields) or fields[i].strip() == "":
            raise ConfigError(f"{name}: {where}, column {col} is empty; every row needs t, y and u")
        try:
            v = float(fields[i])
        except ValueError:
            raise ConfigError(f"{name}: {where}, column {col} = {fields[i]!r} is not a number") from None
        if not math.isfinite(v):
            raise ConfigError(f"{name}: row {k}, column {col} = {v} is invalid: must be a finite number "
                              f"(line {lineno})")
        vals.append(v)
    if len(fields) != len(header):
        raise ConfigError(f"{name}: {where} has {len(fields)} fields, the header {len(header)} "
                          f"({','.join(header)}); every row has one field per column")
    return vals


def _block(texts: list, header: list, idx: list):
    """The block's rows as an array by numpy's C parser (ten times Python's csv), or None when any
    line needs the row-by-row path: comments, quotes, a bad value or a ragged row, which that path
    then names."""
    texts = [t for t in texts if not t.isspace()]
    if not texts:
        return np.empty((0, len(header)))
    if any("#" in t or '"' in t for t in texts):
        return None
    try:
        a = np.loadtxt(texts, delimiter=",", comments=None, ndmin=2, dtype=float)
    except ValueError:
        return None
    return a if a.shape[1] == len(header) and np.isfinite(a[:, idx]).all() else None


def _parse(lines, name: str) -> Log:
    meta = {}
    first = next(_content(lines, meta), None)
    if first is None:
        raise ConfigError(f"{name}: no header line; the first non-comment line must name the columns t,y,u")
    header = [c.strip() for c in _fields(name, *first)]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise ConfigError(f"{name}: header {header} lacks column(s) {missing}; required: {list(COLUMNS)} "
                          f"(t [s], y [rad], u [N·m])")
    idx = [header.index(c) for c in COLUMNS]
    cols = [array("d"), array("d"), array("d")]
    k = 0
    while block := list(itertools.islice(lines, BLOCK_LINES)):
        a = _block([t for _, t in block], header, idx)
        if a is not None and k + len(a) <= MAX_ROWS:
            for c, i in zip(cols, idx):
                c.frombytes(np.ascontiguousarray(a[:, i]).tobytes())
            k += len(a)
            continue
        for lineno, s in _content(block, meta):
            k += 1
            for c, v in zip(cols, _row(name, lineno, s, k, header, idx)):
                c.append(v)
    t, y, u = (np.frombuffer(c, dtype=float) for c in cols)
    return Log(t=t, y=y, u=u, kind=meta.get("kind", ""), name=name, meta=meta)


def log_text(log: Log) -> str:
    """CSV text of ``log`` (comment lines for kind and meta, then t,y,u; repr-exact floats)."""
    buf = io.StringIO()
    if log.kind:
        buf.write(f"# kind: {log.kind}\n")
    for k, v in log.meta.items():
        if k != "kind":
            buf.write(f"# {k}: {v}\n")
    buf.write("t,y,u\n")
    for row in zip(log.t, log.y, log.u):
        buf.write(",".join(repr(float(v)) for v in row) + "\n")
    return buf.getvalue()


def write_log(log: Log, path) -> None:
    """Write ``log`` as CSV, atomically."""
    atomic_write(path, log_text(log))


#: How far apart the torques of one axis's logs, or the inertia the torque implies and the
#: reference inertia, may be before the torque column is called a unit error (mN·m, or amperes
#: without the torque constant, are 1000x off; the experiment's three logs differ by under 5x).
UNIT_FACTOR = 100.0


def _torque_rms(log: Log) -> float:
    u_scale = float(np.sqrt(np.mean(log.u**2)))
    if u_scale == 0.0:
        raise ConfigError(f"{log.name}: column u is zero throughout; the torque applied [N·m] is needed")
    return u_scale


def check_torque_magnitudes(logs: list[Log]) -> None:
    """ConfigError when the logs' torques fall into groups more than UNIT_FACTOR apart (RMS): logs
    of one axis share its friction and inertia, so one in mN·m among logs in N·m stands out by
    1000x. The smaller group is named (both when they are the same size)."""
    if len(logs) < 2:
        return
    rms = sorted(((_torque_rms(lg), lg.name) for lg in logs))
    gaps = [b[0] / a[0] for a, b in zip(rms[:-1], rms[1:])]
    i = int(np.argmax(gaps))
    if gaps[i] <= UNIT_FACTOR:
        return
    lo, hi = rms[:i + 1], rms[i + 1:]
    show = lambda g: ", ".join(f"{n} ({r:.3g} N·m)" for r, n in g)
    advice = (f"the logs of one axis agree within {UNIT_FACTOR:g}x: u must be in N·m in every log "
              f"(mN·m, or A without the torque constant?)")
    if len(lo) == len(hi):
        raise ConfigError(f"torque RMS of {show(hi)} is {gaps[i]:.3g}x that of {show(lo)}; one group is in the "
                          f"wrong unit: {advice}")
    odd, rest, how = (hi, lo, "larger") if len(hi) < len(lo) else (lo, hi, "smaller")
    raise ConfigError(f"{', '.join(n for _, n in odd)}: column u (RMS {', '.join(f'{r:.3g}' for r, _ in odd)} N·m) "
                      f"is {gaps[i]:.3g}x {how} than in the other logs ({show(rest)}); {advice}")


def check_torque_unit(log: Log, m: float, *, what: str = "the inertia") -> None:
    """Magnitude check of u against the inertia: the torque must be able to produce the
    accelerations the encoder saw. A log in mN·m (1000x) or in amperes without the torque
    constant fails it; ConfigError naming the column and the factor.

    The test compares the RMS torque with m times a robust acceleration level (the 90th
    percentile of |Δ²y|/Ts² over smoothed windows) and with the friction level implied by the
    stick-slip: a torque far below m·a cannot have moved the axis (a unit 1000x too small).
    A torque 1000x too large is not detected here (at constant velocity friction carries the
    torque, and one log cannot tell N·m from mN·m); ``check_torque_magnitudes`` catches it
    against the other logs, and ``identify`` from the inertia the accelerating windows imply,
    before fitting.
    """
    if not (math.isfinite(m) and m > 0):
        return
    u_scale = _torque_rms(log)
    w = max(5, int(round(0.01 / log.Ts)))            # 10 ms windows: quantisation averages out
    if len(log.y) < 3 * w:
        return
    ys = np.convolve(log.y, np.ones(w) / w, mode="valid")[::w]
    acc = np.abs(np.diff(ys, 2)) / (w * log.Ts) ** 2
    if acc.size < 3:
        return
    a90 = float(np.percentile(acc, 90))
    inertial = m * a90
    if inertial > 0 and u_scale < 0.02 * inertial:
        raise ConfigError(f"{log.name}: column u (RMS {u_scale:.3g}) is {inertial / u_scale:.3g}x smaller than "
                          f"{what} times the accelerations the encoder saw (m = {m:g} kg·m², m·|a|_90 = {inertial:.3g} N·m); "
                          f"u must be in N·m (mN·m or A without the torque constant?)")


#: A log whose torque's work Σ u·Δy is below this share of Σ |u·Δy| has torque and position of
#: opposite sign: friction only dissipates, so the torque's net work on a sliding axis is
#: positive (≈ +1 of it at steady sliding; −1 with a flipped sign). Presliding stores and returns
#: bristle energy, so its share is small either way; the check needs SIGN_TRAVEL quanta of travel.
SIGN_SHARE = -0.5
SIGN_TRAVEL = 200


def check_torque_sign(log: Log) -> None:
    """ConfigError when the torque does net negative work on the axis (a flipped encoder or
    torque sign)."""
    dy = np.diff(log.y)
    q = max(log.quantum, 1e-9)
    if np.sum(np.abs(dy)) < SIGN_TRAVEL * q:
        return
    u = log.u[:-1]                       # u[k] acts over [t[k], t[k+1]]
    work, scale = float(u @ dy), float(np.abs(u) @ np.abs(dy))
    if scale > 0 and work < SIGN_SHARE * scale:
        raise ConfigError(f"{log.name}: the torque does negative work on the axis (sum u·dy = {work:.3g} J, "
                          f"{100 * work / scale:.3g} % of sum |u·dy|); friction only dissipates, so torque and "
                          f"position disagree in sign: a flipped encoder or torque sign? (y must increase when a "
                          f"positive u drives the axis; negate y or u)")


def check_sample_rates(logs: list[Log]) -> None:
    """ConfigError when the logs are sampled at different rates (beyond TS_JITTER): one fit, one
    sample time; both files are named."""
    ref = logs[0]
    for lg in logs[1:]:
        if abs(lg.Ts - ref.Ts) > TS_JITTER * ref.Ts:
            raise ConfigError(f"{lg.name}: sampled at {1 / lg.Ts:.6g} Hz (Ts = {lg.Ts:.6g} s), {ref.name} at "
                              f"{1 / ref.Ts:.6g} Hz (Ts = {ref.Ts:.6g} s); the logs of one identification must share "
                              f"one sample rate (resample one of them)")
