"""A second experiment generator, independent of ``frictionlab experiment`` (issue 19, item 6).

Nothing from frictionlab's simulation code: the LuGre axis ODE is written out below and integrated
by scipy's LSODA (rtol 1e-10) over each sample with the torque held (the log format's
zero-order hold, docs/logs.md). The experiment designs are not the ones ``identify`` was shaped
on: constant velocities under a sampled PID position loop on the quantised encoder, slow torque
ramps below breakaway then a 5 Hz sine (presliding that does not excite the resonance), a
multi-sine torque through breakaway around a soft centring loop, stop-and-go moves, and (the
contrast) a chirp through the resonance.

Noise models (``noise``): "applied", white noise in the applied torque, which the log records
(the synthetic logs' model); "measured", the logged torque is the applied torque plus white
measurement noise (a current sensor). Both of ``noise_frac``·Fs.
"""

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from frictionlab.ident.logs import Log


@dataclass(frozen=True)
class Axis:
    """m [kg·m²] and the LuGre parameters, SI."""

    m: float
    sigma0: float
    sigma1: float
    sigma2: float
    Fc: float
    Fs: float
    vs: float

    def params(self) -> dict:
        return dict(self.__dict__)


#: The issue's axis: m = 0.0023 with the paper's LuGre (σ2 = 0.005); resonance √(σ0/m)/2π = 55 Hz.
ISSUE_AXIS = Axis(m=0.0023, sigma0=280.0, sigma1=1.0, sigma2=0.005, Fc=0.22, Fs=0.39, vs=0.1)
#: Olsson et al. 1998, Table 2 (docs/calibrate.md).
OLSSON_AXIS = Axis(m=0.0023, sigma0=260.0, sigma1=0.6, sigma2=0.0176, Fc=0.28, Fs=0.33, vs=0.01)


def rhs(t, s, u, a: Axis):
    """(x, v, z)' of the one-mass LuGre axis under torque u."""
    v, z = s[1], s[2]
    g = a.Fc + (a.Fs - a.Fc) * np.exp(-(v / a.vs) ** 2)
    zd = v - a.sigma0 * abs(v) / g * z
    F = a.sigma0 * z + a.sigma1 * zd + a.sigma2 * v
    return (v, (u - F) / a.m, zd)


def _smooth(s):
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


class PID:
    """Sampled PID position loop on the encoder (derivative filtered over 2 ms), with velocity
    feedforward-free tracking: the integral carries the friction, as a drive's position loop does."""

    def __init__(self, a: Axis, Ts: float, bw: float = 120.0):
        self.kp, self.kd, self.ki = a.m * bw**2, 2 * a.m * bw, a.m * bw**3 / 8
        self.Ts, self.alpha = Ts, Ts / (Ts + 2e-3)
        self.i = self.d = 0.0
        self.e_prev = None

    def __call__(self, r, y):
        e = r - y
        de = 0.0 if self.e_prev is None else (e - self.e_prev) / self.Ts
        self.e_prev = e
        self.d += self.alpha * (de - self.d)
        self.i += e * self.Ts
        return self.kp * e + self.ki * self.i + self.kd * self.d


def _reference_from_velocity(vr, Ts):
    return np.concatenate([[0.0], np.cumsum(0.5 * (vr[1:] + vr[:-1]) * Ts)])


def constant_velocity(a: Axis, Ts: float, levels=(1.0, 0.3, 0.1, 0.03, 0.01, 0.005, 0.002), hold=0.4, hold_max=1.2,
                      bw=120.0):
    """Position reference at constant velocities, both directions, fast to slow; PID loop."""
    vr = []
    targets = [0.0] + [s * v for s in (1.0, -1.0) for v in levels] + [0.0]
    nm = int(round(0.1 / Ts))
    zr = a.Fs / a.sigma0
    for v0, v1 in zip(targets[:-1], targets[1:]):
        h = hold if v1 == 0 else min(hold_max, max(hold, 3 * zr / abs(v1)))
        k = np.arange(nm + int(round(h / Ts)))
        vr.append(v0 + (v1 - v0) * _smooth(k / nm))
    xr = _reference_from_velocity(np.concatenate(vr), Ts)
    pid = PID(a, Ts, bw)
    return len(xr), lambda k, y: pid(xr[k], y)


def ramps_and_sine(a: Axis, Ts: float, t_ramp=1.0, t_sine=1.0):
    """Open torque: 0 → 0.85·Fs → 0 → −0.85·Fs → 0 (each leg t_ramp/2), rest, then a 5 Hz sine
    of 0.3·Fs: presliding far below the resonance."""
    t = np.arange(int(round((2 * t_ramp + 0.1 + t_sine + 0.1) / Ts))) * Ts
    s = t / t_ramp
    tri = np.where(s < 0.5, 2 * s, np.where(s < 1.5, 2 - 2 * s, np.where(s < 2, 2 * s - 4, 0.0)))
    u = 0.85 * a.Fs * tri
    ts = t - 2 * t_ramp - 0.1
    on = (ts >= 0) & (ts <= t_sine)
    u[on] = 0.3 * a.Fs * (np.sin(2 * np.pi * 5 * ts) * _smooth(ts / 0.1) * _smooth((t_sine - ts) / 0.1))[on]
    return len(t), lambda k, y: u[k]


def chirp(a: Axis, Ts: float, T=1.5, f0=5.0, f1=200.0):
    """Open torque: a logarithmic chirp of 0.4·Fs from f0 to min(f1, fs/4) Hz, below breakaway (at
    0.15·Fs it would span under 10 counts of a 2^16 encoder):
    presliding that does drive the resonance (the contrast to ``ramps_and_sine``)."""
    t = np.arange(int(round((T + 0.2) / Ts))) * Ts
    f1 = min(f1, 0.25 / Ts)
    k = np.log(f1 / f0) / T
    tc = t - 0.1
    u = 0.4 * a.Fs * np.sin(2 * np.pi * f0 * (np.exp(k * tc) - 1) / k) * _smooth(tc / 0.05) * _smooth((T - tc) / 0.05)
    u[(tc < 0) | (tc > T)] = 0.0
    return len(t), lambda k_, y: u[k_]


def multisine(a: Axis, Ts: float, T=2.0, seed=7):
    """Torque multi-sine through breakaway (peak about 1.3·Fs; 1, 2.3, 4.1, 7.7 Hz, fixed phases)
    on top of a soft centring PD (the paper's kp = 2, kd = 0.015) that keeps the axis near 0."""
    t = np.arange(int(round(T / Ts))) * Ts
    ph = np.random.default_rng(seed).uniform(0, 2 * np.pi, 4)
    f = np.array([1.0, 2.3, 4.1, 7.7])
    s = np.sin(2 * np.pi * f[:, None] * t[None, :] + ph[:, None]).sum(axis=0)
    u_ff = 1.3 * a.Fs * s / np.max(np.abs(s)) * _smooth(t / 0.1)
    prev = [None]

    def ctl(k, y):
        v = 0.0 if prev[0] is None else (y - prev[0]) / Ts
        prev[0] = y
        return u_ff[k] - 2.0 * y - 0.015 * v
    return len(t), ctl


def stop_and_go(a: Axis, Ts: float, moves=4, v=0.2, t_move=0.4, t_stop=0.3, bw=120.0):
    """Position moves at v, alternating direction, each followed by a stop; PID loop."""
    nm, ns = int(round(t_move / Ts)), int(round(t_stop / Ts))
    k = np.arange(nm)
    bump = np.sin(np.pi * k / nm) ** 2 * v * 2       # smooth velocity profile with mean v
    vr = np.concatenate([np.r_[(-1) ** i * bump, np.zeros(ns)] for i in range(moves)])
    xr = _reference_from_velocity(np.r_[np.zeros(ns), vr], Ts)
    pid = PID(a, Ts, bw)
    return len(xr), lambda k, y: pid(xr[k], y)


DESIGNS = {"constant_velocity": constant_velocity, "ramps_and_sine": ramps_and_sine, "multisine": multisine,
           "stop_and_go": stop_and_go, "chirp": chirp}
KIND = {"constant_velocity": "stribeck", "ramps_and_sine": "presliding", "multisine": "excitation",
        "stop_and_go": "excitation", "chirp": "presliding"}


def simulate(a: Axis, design: str, *, Ts=1e-3, counts=65536, noise="measured", noise_frac=0.005, seed=0,
             kind: bool = True, **design_kw):
    """One log of ``design`` on axis ``a``; returns (Log, true states 3×N, applied torque)."""
    if design in ("constant_velocity", "stop_and_go") and counts:
        # A coarser encoder gets a slower loop (its derivative would turn the rounding into torque
        # ripple of kd·q/Ts), as a drive engineer would tune it: 120 rad/s at 2^16, 30 at 2^12.
        design_kw.setdefault("bw", 120.0 * min(1.0, (counts / 65536) ** 0.5))
    N, ctl = DESIGNS[design](a, Ts, **design_kw)
    rng = np.random.default_rng([seed, list(DESIGNS).index(design)])
    w = rng.standard_normal(N) * noise_frac * a.Fs
    q = 2 * np.pi / counts if counts else 0.0
    s = np.zeros(3)
    X, Y, U_app, U_log = np.zeros((3, N)), np.zeros(N), np.zeros(N), np.zeros(N)
    for k in range(N):
        X[:, k] = s
        y = q * np.round(s[0] / q) if q else s[0]
        u_cmd = ctl(k, y)
        u_app = u_cmd + (w[k] if noise == "applied" else 0.0)
        Y[k], U_app[k] = y, u_app
        U_log[k] = u_app + (w[k] if noise == "measured" else 0.0)
        r = solve_ivp(rhs, (0.0, Ts), s, method="LSODA", args=(u_app, a), rtol=1e-10, atol=[1e-12, 1e-10, 1e-13])
        if not r.success:
            raise RuntimeError(f"{design}: solve_ivp failed at sample {k}: {r.message}")
        s = r.y[:, -1]
    meta = {"source": "tests/ident_generator.py (scipy LSODA)", "design": design, "noise": noise, "seed": str(seed)}
    log = Log(t=np.arange(N) * Ts, y=Y, u=U_log, kind=KIND[design] if kind else "", name=f"{design}.csv", meta=meta)
    return log, X, U_app


def logs(a: Axis, designs=("constant_velocity", "ramps_and_sine", "multisine"), **kw) -> list[Log]:
    return [simulate(a, d, **kw)[0] for d in designs]
