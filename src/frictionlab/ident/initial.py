"""Initial estimates by the classical two-step procedure (Canudas de Wit & Lischinsky 1997;
Olsson et al. 1998, Section 6).

1. Static map: the steady windows of the constant-velocity runs (velocity from a quadratic fit
   of the encoder position over 0.1 s and 0.4 s, steady when it changes by < 5 %, moves >= 8 quanta and
   the torque changes by < 1 %)
   give points (v, mean u) of F(v) = sgn(v)·(Fc + (Fs − Fc)·exp(−(v/vs)²)) + σ2·v, fitted by
   least squares with a grid start over vs.
2. Inertia from the transient windows (30 ms): m = Σ a·(u − F(v)) / Σ a² with the static map of step 1
   (used when there is no presliding log: the bristles are off the static map in transients).
3. Presliding: near rest the axis is a linear spring-mass-damper,
   m θ'' + (σ1 + σ2) θ' + σ0 θ = u, fitted on the presliding log by output error (exact ZOH
   discretisation, scipy least_squares on the encoder position), giving σ0, σ1 and m.
4. Cross-checks and physical bounds (issue 19): whether the presliding log drives its resonance
   is read from the log (the torque's power near the resonance that the quasi-static stiffness
   of its travel and the windows' m imply); where it does not, the fit of step 3 holds m at the
   windows' value and σ1 starts at √(σ0·m); where it does, its m is used only within
   M_CONSISTENT of the windows'. σ0 is kept within [0.7, 10]x the secant stiffness of the
   travel, σ1 within [0, 10·2√(σ0·m)], Fs >= Fc. A start replaced is a note "start out of
   bounds: ..." naming the value and its source; the log evidence goes to ``checks``.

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
ACC_WINDOW_S = 0.03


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

    f_scale = 0.005 * float(np.max(np.abs(F)))
    best = None
    for vs0 in np.geomspace(av.min() + 1e-9, av.max(), 12):
        th0 = [np.log(Fc0), np.log(max(Fs0 - Fc0, 1e-3 * Fc0)), np.log(vs0), s20]
        # Robust loss: a window that passed as steady inside a stick-slip cycle (a PID at a level on
        # the falling branch) is one outlier, which squared residuals would follow.
        r = so.least_squares(res, th0, method="trf", loss="soft_l1", f_scale=f_scale)
        if best is None or r.cost < best.cost:
            best = r
    Fc, dF, vs, s2 = np.exp(best.x[0]), np.exp(best.x[1]), np.exp(best.x[2]), best.x[3]
    return float(Fc), float(Fc + dF), float(vs), float(max(s2, 0.0))


def presliding_fit(log: Log, m0: float, sigma2: float, Fs: float, *, fit_m: bool = True):
    """(m, sigma0, sigma1) from the linear presliding model fitted to the encoder position.

    ``fit_m=False`` holds m at ``m0``: a response far below the resonance shows the stiffness
    and little else, and a free m there runs off to any value (1.8e-7 kg·m² on the issue's
    logs). The damping is bounded to [0, 20·√(k·m)] (10x critical) inside the fit."""
    y = log.y - log.y[0]
    u = log.u - log.u[0]

    def sim(m, c, k):
        sysd = ss.cont2discrete(([1.0], [m, c, k]), log.Ts, method="zoh")
        b, a = np.ravel(sysd[0]), np.ravel(sysd[1])
        return ss.lfilter(b, a, u)

    def unpack(th):
        m = np.exp(th[0]) if fit_m else m0
        k = np.exp(th[-1])
        # th[-2] in [0, 1] is the damping as a share of 20·√(k·m): the bound is physical.
        return m, th[-2] * 20 * np.sqrt(k * m), k

    def res(th):
        return sim(*unpack(th)) - y

    k_guess = max(np.max(np.abs(u)) / max(np.max(np.abs(y)), log.quantum, 1e-9), 1e-6)
    th0 = [0.05, np.log(k_guess)]
    lo, hi = [1e-6, np.log(k_guess) - 10], [1.0, np.log(k_guess) + 10]
    if fit_m:
        th0, lo, hi = [np.log(m0)] + th0, [np.log(m0) - 10] + lo, [np.log(m0) + 10] + hi
    r = so.least_squares(res, th0, bounds=(lo, hi), method="trf", x_scale=1.0)
    m, c, k = unpack(r.x)
    return float(m), float(k), float(max(c - sigma2, 0.05 * c))


QUASI_STATIC_HZ = 10.0


def presliding_travel(log: Log, Fs: float):
    """(secant stiffness [N·m/rad], travel [encoder counts]) of the first rise from rest to
    0.5·Fs: y regressed on u (the rounding is in y), both low-passed. LuGre's stiffness σ0 is the initial slope,
    so σ0 >= the secant (by ~1.4x at 0.5·Fs); None when the rise spans under 3 counts."""
    du = log.u - log.u[0]
    over = np.flatnonzero(np.abs(du) > 0.5 * Fs)
    n = over[0] if over.size else len(du)
    du, dy = du[:n], (log.y - log.y[0])[:n]
    q = max(log.quantum, 1e-12)
    counts = float(np.ptp(dy) / q) if n else 0.0
    if n < 30 or counts < 3:
        return None, counts
    # Quasi-static: both low-passed at QUASI_STATIC_HZ, far below any presliding resonance, so
    # that a chirp's inertial response does not pass for stiffness.
    b, a = ss.butter(2, min(QUASI_STATIC_HZ, 0.05 / log.Ts), fs=1.0 / log.Ts)
    du, dy = ss.filtfilt(b, a, du), ss.filtfilt(b, a, dy)
    if float(du @ dy) <= 0:
        return None, counts
    return float(du @ du / (du @ dy)), counts


def resonance_excitation(log: Log, f_r: float) -> tuple[float, float]:
    """Whether the log drives the presliding resonance f_r: (share of the torque's detrended power
    between f_r/2 and 2·f_r, mean power density there over that of the top fifth of the band
    below Nyquist, where only noise is). Measured: a chirp through the resonance 0.04-0.39 and
    370-7000; ramps to 0.85·Fs and a 5 Hz sine 0.0008 and 15-35 (the ramps' corners, then noise)."""
    f, P = ss.periodogram(ss.detrend(log.u), fs=1.0 / log.Ts)
    band = (f >= 0.5 * f_r) & (f <= 2.0 * f_r)
    top = f >= 0.4 / log.Ts
    tot = float(np.sum(P[1:]))
    if tot <= 0 or not band.any():
        return 0.0, 0.0
    floor = max(float(np.mean(P[top])) if top.any() else 0.0, 1e-30 * tot)
    return float(np.sum(P[band]) / tot), float(np.mean(P[band]) / floor)


#: A log drives its resonance when that band holds EXCITED_FRACTION of the torque power and
#: EXCITED_OVER_NOISE times the noise floor's density (both needed: a noise-free ramp has no
#: floor, a noisy one little power near the resonance).
EXCITED_FRACTION = 0.01
EXCITED_OVER_NOISE = 100.0
#: How far the inertias from the accelerating windows and from the resonance may differ and still
#: be one inertia.
M_CONSISTENT = 1.5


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
    if Fs < Fc:
        notes.append(f"start out of bounds: Fs = {Fs:.4g} < Fc = {Fc:.4g} from the static map; started at Fs = Fc")
    Fs = max(Fs, Fc * 1.001)
    # Inertia from accelerating windows with friction from the static map.
    # Short windows (ACC_WINDOW_S): over 0.1 s the acceleration of a reversal varies, and the
    # mean torque is not m times the fitted acceleration (m 33 % low on a multi-sine log).
    Wa = np.vstack([windows(lg, ACC_WINDOW_S) for lg in logs])
    acc = Wa[(Wa[:, 3] == 0) & (np.abs(Wa[:, 0]) > 5 * vs)]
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
    evidence = {}
    if pres and not seen:
        counts = float(np.ptp(pres[0].y) / max(pres[0].quantum, 1e-12))
        notes.append(f"the presliding log spans {counts:.3g} encoder quanta: too few to fit; crude starts for sigma0, sigma1")
        evidence.update(log=pres[0].name, presliding_counts=counts)
    pres = seen
    if "m" in fixed:
        m = fixed["m"]
    m_start = m if m is not None else 1e-3
    if pres:
        lg = max(pres, key=lambda x: len(x.t))
        k_sec, counts = presliding_travel(lg, Fs)
        evidence.update(log=lg.name, presliding_counts=float(np.ptp(lg.y) / max(lg.quantum, 1e-12)),
                        secant_stiffness=k_sec)
        # Whether the resonance is driven is read from the log: the torque's power near the
        # resonance the stiffness of its own travel and the sliding inertia imply, and that
        # resonance under a quarter of the sample rate.
        excited = True
        if k_sec is not None and m is not None:
            f_r = np.sqrt(1.4 * k_sec / m) / (2 * np.pi)
            frac, over_noise = resonance_excitation(lg, f_r)
            excited = frac >= EXCITED_FRACTION and over_noise >= EXCITED_OVER_NOISE and f_r < 0.25 / lg.Ts
            evidence.update(resonance_hz=float(f_r), band_fraction=frac, band_over_noise=over_noise)
        evidence["excited"] = bool(excited)
        mp, s0, s1 = presliding_fit(lg, m_start, s2, Fs, fit_m=excited or m is None)
        notes.append(f"sigma0, sigma1 from the presliding response of {lg.name}")
        if not excited:
            # Far below the resonance the damping hardly shows: a damping ratio of 0.5, not the
            # fit's value, is the start.
            s1 = float(np.sqrt(s0 * m_start))
            notes[-1] += (f" with m held at {m_start:.4g} (its torque puts {100 * evidence['band_fraction']:.2g} % "
                          f"of its power near the resonance {evidence['resonance_hz']:.3g} Hz: not excited; sigma1 started at "
                          f"sqrt(sigma0 m))")
        elif "m" not in fixed:
            if m is None or 1 / M_CONSISTENT <= mp / m <= M_CONSISTENT:
                # The resonance pins m better than the transient windows, whose friction is not
                # yet on the static map.
                m = mp
                notes[-1] += ", m from its resonance"
            else:
                notes.append(f"start out of bounds: m = {mp:.3g} kg·m² from the resonance of {lg.name} is "
                             f"{mp / m:.3g}x the m = {m:.4g} from the accelerating windows; kept the latter")
        if k_sec is not None and not 0.7 * k_sec <= s0 <= 10 * k_sec:
            clipped = 1.4 * k_sec
            notes.append(f"start out of bounds: sigma0 = {s0:.3g} N·m/rad from the presliding fit of {lg.name} "
                         f"contradicts its travel ({counts:.3g} counts up to 0.5·Fs: secant stiffness "
                         f"{k_sec:.3g}, sigma0 within [0.7, 10]x it); started at {clipped:.3g}")
            s0 = clipped
    else:
        s0 = Fs / (20 * max(max(lg.quantum for lg in logs), 1e-5))
        s1 = np.sqrt(s0 * m_start)
        notes.append("no presliding log: sigma0 = Fs/(20 quanta), sigma1 = sqrt(sigma0 m) as crude starts; "
                     "add a presliding log (torques below breakaway)")
    if m is None:
        raise ConfigError("the logs show neither accelerating motion nor a presliding response: m cannot be "
                          "started; give --fix m=VALUE or add an excitation log")
    s1_max = 10 * 2 * np.sqrt(s0 * m)
    if s1 > s1_max:
        notes.append(f"start out of bounds: sigma1 = {s1:.3g} N·m·s/rad from the presliding fit is "
                     f"{s1 / (2 * np.sqrt(s0 * m)):.3g}x critical damping 2·sqrt(sigma0·m); started at 10x critical "
                     f"({s1_max:.3g})")
        s1 = s1_max
    est = {"m": m, "sigma0": s0, "sigma1": s1, "sigma2": s2, "Fc": Fc, "Fs": Fs, "vs": vs}
    if m_dyn is not None:
        notes.append(f"inertia from the accelerating windows: {m_dyn:.4g} kg·m² (torque-unit check)")
    est.update(fixed)
    out = {k: float(est[k]) for k in PARAM_NAMES}
    if m_dyn is not None:
        out["_m_dynamic"] = float(m_dyn)
    out["_evidence"] = evidence
    return out, notes
