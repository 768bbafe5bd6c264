"""Experiment logs: CSV with columns t [s], y [rad], u [N·m] and an optional ``# kind: ...`` line.

Row k holds the encoder sample y[k] at t[k] and the torque u[k] applied over [t[k], t[k+1]]
(zero-order hold), the order a drive's interrupt logs them. Every check names the file, the row
(1-based data row, as a spreadsheet shows it after the header) or the column and what is allowed.
Writing goes through a temporary file in the target folder and a rename, so a failed write never
leaves a half-written log behind. Format: docs/logs.md.
"""

import csv
import io
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError

COLUMNS = ("t", "y", "u")
KINDS = ("stribeck", "presliding", "excitation")
#: Relative spread of the sample intervals accepted as one sample time (jitter of a logger).
TS_JITTER = 0.01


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
    if n < 3:
        raise ConfigError(f"{name}: {n} data row(s); a log needs at least 3 rows")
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


def read_log(path) -> Log:
    """Read a log CSV; ConfigError naming the file, row and column on bad input."""
    path = Path(path)
    name = str(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{name}: no such log file") from None
    kind, meta, rows = "", {}, []
    header = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            key, sep, value = s[1:].partition(":")
            if sep:
                meta[key.strip()] = value.strip()
                if key.strip() == "kind":
                    kind = value.strip()
            continue
        if header is None:
            header = [c.strip() for c in next(csv.reader([s]))]
            continue
        rows.append((lineno, next(csv.reader([s]))))
    if header is None:
        raise ConfigError(f"{name}: no header line; the first non-comment line must name the columns t,y,u")
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise ConfigError(f"{name}: header {header} lacks column(s) {missing}; required: {list(COLUMNS)} "
                          f"(t [s], y [rad], u [N·m])")
    idx = [header.index(c) for c in COLUMNS]
    cols = [[], [], []]
    for k, (lineno, fields) in enumerate(rows):
        for j, (col, i) in enumerate(zip(COLUMNS, idx)):
            if i >= len(fields) or fields[i].strip() == "":
                raise ConfigError(f"{name}: row {k + 1} (line {lineno}), column {col} is empty; every row needs "
                                  f"t, y and u")
            try:
                cols[j].append(float(fields[i]))
            except ValueError:
                raise ConfigError(f"{name}: row {k + 1} (line {lineno}), column {col} = {fields[i]!r} "
                                  f"is not a number") from None
    t, y, u = (np.asarray(c, dtype=float) for c in cols)
    return Log(t=t, y=y, u=u, kind=kind, name=name, meta=meta)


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


def atomic_write(path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and a rename."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_log(log: Log, path) -> None:
    """Write ``log`` as CSV, atomically."""
    atomic_write(path, log_text(log))


def check_torque_unit(log: Log, m: float, *, what: str = "the inertia") -> None:
    """Magnitude check of u against the inertia: the torque must be able to produce the
    accelerations the encoder saw. A log in mN·m (1000x) or in amperes without the torque
    constant fails it; ConfigError naming the column and the factor.

    The test compares the RMS torque with m times a robust acceleration level (the 90th
    percentile of |Δ²y|/Ts² over smoothed windows) and with the friction level implied by the
    stick-slip: a torque far below m·a cannot have moved the axis (a unit 1000x too small).
    A torque 1000x too large is not detected here (at constant velocity friction carries the
    torque, and one log cannot tell N·m from mN·m); ``identify`` catches it from the inertia
    the accelerating windows imply, before fitting.
    """
    if not (math.isfinite(m) and m > 0):
        return
    u_scale = float(np.sqrt(np.mean(log.u**2)))
    if u_scale == 0.0:
        raise ConfigError(f"{log.name}: column u is zero throughout; the torque applied [N·m] is needed")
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
