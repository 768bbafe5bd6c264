"""Initial estimates by the classical two-step procedure (Canudas de Wit & Lischinsky 1997;
Olsson et al. 1998, Section 6).

1. Static map: the steady windows of the constant-velocity runs (velocity from a quadratic fit
   of the encoder position over 0.1 s and 0.4 s, steady when it changes by < 5 %, moves >= 8 quanta and
   the torque changes by < 1 %)
   give points (v, mean u) of F(v) = sgn(v)·(Fc + (Fs − Fc)·exp(−(v/vs)²)) + σ2·v, fitted by
   least squares with a grid start over vs.
2. Inertia from the transient windows: m = Σ a·(u − F(v)) / Σ a² with the static map of step 1
   (used when there is no presliding log: the bristles are off the static map in transients).
3. Presliding: near rest the axis is a linear spring-mass-damper,
   m θ'' + (σ1 + σ2) θ' + σ0 θ = u, fitted on the presliding log by output error (exact ZOH
   discretisation, scipy least_squares on the encoder position), giving σ0, σ1 and m.

Only starting values: the output-error fit of ``fit`` refines all of them together.
"""

from types import SimpleNamespace

import numpy as np
import scipy.optimize as so
import scipy.signal as ss

from ..errors import ConfigError
from ..model.friction import static_friction
from .logs import Log
from .params import PARAM_NAMES

WINDOW_S = 0.1


def windows(log: Log, window_s: float = WINDOW_S):
    """Per half-overlapping window of ``window_s``: velocity, acceleration, mean torque, steady flag."""
    w = max(10, int(round(window_s / log.Ts)))
    q = max(log.quantum, 1e-9)
    out = []
    for s in range(0, len(log.t) - w + 1, w // 2):
        tt = log.t[s:s + w] - log.t[s + w // 2]
        c2, c1, _ = np.polyfit(tt, log.y[s:s + w], 2)
        v, a = c1, 2 * c2
        dur = tt[-1] - tt[0]
        travel = abs(v) * dur
        um = float(np.mean(log.u[s:s + w]))
        du = np.polyfit(tt, log.u[s:s + w], 1)[0] * dur     # torque change: the bristle still settling
        steady = travel >= 8 * q and abs(a) * dur <= 0.05 * abs(v) and abs(du) <= 0.01 * abs(um)
        out.append((v, a, um, steady))
    return np.array(out, dtype=float).reshape(-1, 4)


def static_map(v, Fc, Fs, vs, sigma2):
    """The model's static map (``model.friction.static_friction``), parameters positional for curve_fit."""
    return static_friction(SimpleNamespace(Fc=Fc, Fs=Fs, vs=vs, sigma2=sigma2), v)


def fit_static_map(v, F):
    """(Fc, Fs, vs, sigma2) from steady points (v, F); both directions share the parameters."""
    av, aF = np.abs(v), np.sign(v) * F
    hi = av >= np.percentile(av, 50)
    A = np.c_[np.ones(hi.sum()), av[hi]]
    Fc0, s20 = np.linalg.lstsq(A, aF[hi], rcond=None)[0]
    Fc0 = max(Fc0, 1e-3 * np.max(np.abs(F)))
    s20 = max(s20, 0.0)
    Fs0 = max(np.max(aF[av <= np.percentile(av, 25)]), Fc0 * 1.01)

    def res(th):
        Fc, dF, vs, s2 = np.exp(th[0]), np.exp(th[1]), np.exp(th[2]), th[3]
        return static_map(v, Fc, Fc + dF, vs, s2) - F

    best = None
    for vs0 in np.geomspace(av.min() + 1e-9, av.max(), 12):
        th0 = [np.log(Fc0), np.log(max(Fs0 - Fc0, 1e-3 * Fc0)), np.log(vs0), s20]
        r = so.least_squares(res, th0, method="lm")
        if best is None or r.cost < best.cost:
            best = r
    Fc, dF, vs, s2 = np.exp(best.x[0]), np.exp(best.x[1]), np.exp(best.x[2]), best.x[3]
    return float(Fc), float(Fc + dF), float(vs), float(max(s2, 0.0))


def presliding_fit(log: Log, m0: float, sigma2: float, Fs: float):
    """(m, sigma0, sigma1) from the linear presliding model fitted to the encoder position."""
    y = log.y - log.y[0]
    u = log.u - log.u[0]

    def sim(th):
        m, c, k = np.exp(th[:3])
        sysd = ss.cont2discrete(([1.0], [m, c, k]), log.Ts, method="zoh")
        b, a = np.ravel(sysd[0]), np.ravel(sysd[1])
        return ss.lfilter(b, a, u)

    def res(th):
        return sim(th) - y

    k_guess = max(np.max(np.abs(u)) / max(np.max(np.abs(y)), log.quantum, 1e-9), 1e-6)
    th0 = np.log([m0, 2 * 0.5 * np.sqrt(k_guess * m0), k_guess])
    r = so.least_squares(res, th0, method="trf", x_scale=1.0)
    m, c, k = np.exp(r.x)
    return float(m), float(k), float(max(c - sigma2, 0.05 * c))


def initial_estimates(logs: list[Log], fixed: dict | None = None) -> tuple[dict, list[str]]:
    """Starting values for PARAM_NAMES from the logs; notes say which step gave which value."""
    fixed = dict(fixed or {})
    notes = []
    # Short windows for the fast levels, long ones so that slow levels still travel 8 quanta.
    W = np.vstack([windows(lg, ws) for lg in logs for ws in (WINDOW_S, 4 * WINDOW_S)])
    steady = W[W[:, 3] > 0]
    n_pos, n_neg = int(np.sum(steady[:, 0] > 0)), int(np.sum(steady[:, 0] < 0))
    if n_pos + n_neg >= 6 and min(n_pos, n_neg) >= 2:
        Fc, Fs, vs, s2 = fit_static_map(steady[:, 0], steady[:, 2])
        notes.append(f"static map from {n_pos + n_neg} steady windows ({n_pos} positive, {n_neg} negative velocities)")
    else:
        moving = W[np.abs(W[:, 0]) > 0]
        F = np.abs(moving[:, 2]) if moving.size else np.abs(np.concatenate([lg.u for lg in logs]))
        Fc = float(np.median(F)) if F.size else 0.1
        Fs, vs, s2 = 1.5 * Fc, 0.1, 0.0
        notes.append(f"only {n_pos + n_neg} steady windows ({n_pos} +, {n_neg} −): Fc from the median moving "
                     f"torque, Fs = 1.5 Fc, vs = 0.1 rad/s, sigma2 = 0 as crude starts; add a stribeck log")
    Fc, Fs, vs, s2 = (fixed.get("Fc", Fc), fixed.get("Fs", Fs), fixed.get("vs", vs), fixed.get("sigma2", s2))
    Fs = max(Fs, Fc * 1.001)
    # Inertia from accelerating windows with friction from the static map.
    acc = W[(W[:, 3] == 0) & (np.abs(W[:, 0]) > 5 * vs)]
    m = m_dyn = None
    if len(acc) >= 5 and np.sum(acc[:, 1] ** 2) > 0:
        resid = acc[:, 2] - static_map(acc[:, 0], Fc, Fs, vs, s2)
        m_ls = float(np.sum(acc[:, 1] * resid) / np.sum(acc[:, 1] ** 2))
        if m_ls > 0:
            m = m_dyn = m_ls
            notes.append(f"m from {len(acc)} accelerating windows")
    pres = [lg for lg in logs if lg.kind == "presliding"] or \
        [lg for lg in logs if np.ptp(lg.y) < 100 * max(lg.quantum, 1e-6)]
    # A presliding response spanning under 10 encoder quanta is quantisation, not a response.
    seen = [lg for lg in pres if lg.quantum == 0 or np.ptp(lg.y) >= 10 * lg.quantum]
    if pres and not seen:
        notes.append(f"the presliding log spans {np.ptp(pres[0].y) / max(pres[0].quantum, 1e-12):.3g} encoder quanta: "
                     f"too few to fit; crude starts for sigma0, sigma1")
    pres = seen
    if "m" in fixed:
        m = fixed["m"]
    m_start = m if m is not None else 1e-3
    if pres:
        lg = max(pres, key=lambda x: len(x.t))
        mp, s0, s1 = presliding_fit(lg, m_start, s2, Fs)
        notes.append(f"sigma0, sigma1 from the presliding response of {lg.name}")
        if "m" not in fixed:
            # The resonance pins m better than the transient windows, whose friction is not yet
            # on the static map.
            m = mp
            notes[-1] += ", m from its resonance"
    else:
        s0 = Fs / (20 * max(max(lg.quantum for lg in logs), 1e-5))
        s1 = np.sqrt(s0 * m_start)
        notes.append("no presliding log: sigma0 = Fs/(20 quanta), sigma1 = sqrt(sigma0 m) as crude starts; "
                     "add a presliding log (torques below breakaway)")
    if m is None:
        raise ConfigError("the logs show neither accelerating motion nor a presliding response: m cannot be "
                          "started; give --fix m=VALUE or add an excitation log")
    est = {"m": m, "sigma0": s0, "sigma1": s1, "sigma2": s2, "Fc": Fc, "Fs": Fs, "vs": vs}
    if m_dyn is not None:
        notes.append(f"inertia from the accelerating windows: {m_dyn:.4g} kg·m² (torque-unit check)")
    est.update(fixed)
    out = {k: float(est[k]) for k in PARAM_NAMES}
    if m_dyn is not None:
        out["_m_dynamic"] = float(m_dyn)
    return out, notes
