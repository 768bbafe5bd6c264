"""Synthetic identification experiments on a known plant: the inputs, and the log they produce.

Three designs, each a plain function of the plant's nominal levels (a user plans them from a
rough guess of Fs, vs and m; here the truth stands in for that guess):

- ``stribeck``: the axis held at constant velocities, both directions in turn, geometric levels
  from 0.5·vs to max(2, 20·vs) rad/s (dense near zero), fast to slow in each direction, by a stiff PD on the true states
  (a velocity-hold experiment; only y and the torque reach the log);
- ``presliding``: open torque mode, a slow triangle to ±0.5·Fs and a logarithmic chirp of
  amplitude 0.15·Fs from 2 Hz to min(200 Hz, fs/4) around the presliding resonance, all below
  breakaway;
- ``excitation``: position control with the paper's PD (kp = 2, kd = 0.015) of a 0.5 Hz sine
  (reversals), then a soft spring (kp = 5) pulled along a 0.1 rad/s ramp (stick-slip).
"""

import json
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..files import atomic_write
from ..model.plant import Plant
from ..sampled.loop import check_noise_std, encoder_step
from .logs import KINDS, Log
from .params import PARAM_NAMES, plant_vector
from .runner import run

#: Torque measurement noise of the accuracy targets, as a fraction of Fs.
TORQUE_NOISE_FRACTION = 0.005


@dataclass(frozen=True)
class Setup:
    """Sampling of the synthetic log: Ts [s], encoder counts/rev (None: ideal), position noise
    std [rad], torque noise std [N·m]."""

    Ts: float = 1e-3
    encoder_counts: int | None = 65536
    noise_std: float = 0.0
    torque_noise_std: float = 0.0

    def __post_init__(self):
        if not (isinstance(self.Ts, (int, float)) and np.isfinite(self.Ts) and 0 < self.Ts <= 0.01):
            raise ConfigError(f"sampling.Ts = {self.Ts!r} is invalid for an identification experiment: must be in (0, 0.01] s")
        encoder_step(self.encoder_counts)
        check_noise_std(self.noise_std)
        if not (np.isfinite(self.torque_noise_std) and self.torque_noise_std >= 0):
            raise ConfigError(f"torque noise = {self.torque_noise_std!r} is invalid: must be a finite number >= 0 [N·m]")


def _smooth(s):
    """Quintic smoothstep on [0, 1] (C² at both ends)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def stribeck_levels(plant: Plant, n: int = 10) -> np.ndarray:
    vs = plant.friction.vs
    return np.geomspace(0.5 * vs, max(2.0, 20 * vs), n)


def stribeck_rows(plant: Plant, Ts: float, *, hold: float = 0.5, move: float = 0.1) -> dict:
    # Each direction from fast to slow: the bristle is already deflected, and its transient to a
    # new level decays over a travel of about Fs/σ0, so a slow level is held for 4 such travels.
    levels = stribeck_levels(plant)[::-1]
    targets = [0.0] + [s * v for s in (1.0, -1.0) for v in levels] + [0.0]
    zmax = plant.friction.z_max
    nm = int(round(move / Ts))
    vr = []
    for a, b in zip(targets[:-1], targets[1:]):
        h = hold if b == 0.0 else max(hold, 4 * zmax / abs(b))
        k = np.arange(nm + int(round(h / Ts)))
        vr.append(a + (b - a) * _smooth(k / nm))
    vr = np.concatenate(vr)
    xr = np.concatenate([[0.0], np.cumsum(0.5 * (vr[1:] + vr[:-1]) * Ts)])
    ar = np.gradient(vr, Ts)
    kd = 0.8 * plant.m / Ts          # Ts·kd/m = 0.8: a stiff but stable sampled velocity loop
    kp = kd**2 / (4 * plant.m)       # critically damped position loop
    N = len(vr)
    return {"xr": xr, "vr": vr, "uff": plant.m * ar, "kp": np.full(N, kp), "kd": np.full(N, kd)}


def presliding_rows(plant: Plant, Ts: float) -> dict:
    Fs = plant.friction.Fs
    t_rest, t_tri, t_chirp = 0.2, 2.0, 2.0
    t = np.arange(int(round((t_rest + t_tri + t_chirp + t_rest) / Ts))) * Ts
    u = np.zeros_like(t)
    tt = (t - t_rest) / t_tri
    tri = np.where(tt < 0.25, 4 * tt, np.where(tt < 0.75, 2 - 4 * tt, 4 * tt - 4))
    on = (tt >= 0) & (tt <= 1)
    u[on] = 0.5 * Fs * tri[on]
    f0, f1 = 2.0, min(200.0, 0.25 / Ts)
    tc = t - t_rest - t_tri
    onc = (tc >= 0) & (tc <= t_chirp)
    k = np.log(f1 / f0) / t_chirp
    phase = 2 * np.pi * f0 * (np.exp(k * tc) - 1) / k
    envelope = _smooth(tc / 0.1) * _smooth((t_chirp - tc) / 0.1)
    u[onc] = 0.15 * Fs * (np.sin(phase) * envelope)[onc]
    return {"uff": u}


def excitation_rows(plant: Plant, Ts: float) -> dict:
    t1, t2 = 4.0, 3.0
    ta = np.arange(int(round(t1 / Ts))) * Ts
    tb = np.arange(int(round(t2 / Ts))) * Ts
    w = 2 * np.pi * 0.5
    xa, va = 0.4 * np.sin(w * ta), 0.4 * w * np.cos(w * ta)
    x_end = xa[-1] + va[-1] * Ts
    xb, vb = x_end + 0.1 * tb, np.full_like(tb, 0.1)
    return {"xr": np.r_[xa, xb], "vr": np.r_[va, vb],
            "kp": np.r_[np.full_like(ta, 2.0), np.full_like(tb, 5.0)],
            "kd": np.r_[np.full_like(ta, 0.015), np.full_like(tb, 0.015)]}


DESIGNS = {"stribeck": stribeck_rows, "presliding": presliding_rows, "excitation": excitation_rows}


def make_experiment(plant: Plant, kind: str, setup: Setup = Setup(), *, seed: int = 0, name: str | None = None,
                    states: bool = False):
    """Run experiment ``kind`` on ``plant``; returns (Log, truth dict). ``states``: the truth also
    holds the true (x, v, z) at every sample as a 3×N array under "states" (not for the sidecar)."""
    if kind not in DESIGNS:
        raise ConfigError(f"--kind = {kind!r} is invalid: must be one of {list(KINDS)}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"--seed = {seed!r} is invalid: must be an integer >= 0")
    rows = DESIGNS[kind](plant, setup.Ts)
    N = len(next(iter(rows.values())))
    rng = np.random.default_rng([seed, KINDS.index(kind)])
    rows["n_y"] = rng.standard_normal(N) * setup.noise_std
    rows["w_u"] = rng.standard_normal(N) * setup.torque_noise_std
    q = encoder_step(setup.encoder_counts)
    out = run(plant, setup.Ts, rows, qstep=q, name=name or kind)
    meta = {"Ts": repr(setup.Ts), "encoder_counts": str(setup.encoder_counts), "seed": str(seed),
            "source": "frictionlab experiment (synthetic)"}
    log = Log(t=out["t"], y=out["y"], u=out["u"], kind=kind, name=name or kind, meta=meta)
    truth = {"kind": kind, "params": dict(zip(PARAM_NAMES, map(float, plant_vector(plant)))),
             "x0": [0.0, 0.0, 0.0], "Ts": setup.Ts, "encoder_counts": setup.encoder_counts,
             "noise_std": setup.noise_std, "torque_noise_std": setup.torque_noise_std, "seed": seed,
             "max_abs_v": float(np.max(np.abs(out["v"]))), "max_abs_z_over_zmax": float(np.max(np.abs(out["z"])) / plant.friction.z_max)}
    if states:
        truth["states"] = np.vstack([out["x"], out["v"], out["z"]])
    return log, truth


def truth_path(log_path):
    """Sidecar path: LOG.csv → LOG.truth.json."""
    from pathlib import Path

    p = Path(log_path)
    return p.with_name(p.stem + ".truth.json")


def write_truth(truth: dict, log_path) -> None:
    atomic_write(truth_path(log_path), json.dumps(truth, indent=2) + "\n")
