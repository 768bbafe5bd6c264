"""Can the data see what is asked? Plain sentences before the fit.

- The encoder quantum q against the presliding range Fs/σ0: presliding spans Fs/σ0/q counts;
  below about 10 the bristle stiffness and damping are guesses.
- The sample rate against the presliding resonance √(σ0/m)/2π: below two samples per period
  (Nyquist) σ1 and the resonance are invisible; below ten they are poorly resolved.
- The steady velocities against vs: without steady points below vs the Stribeck drop is only
  seen in transients.
"""

import math

import numpy as np

from ..errors import ConfigError
from .initial import windows
from .logs import Log


def data_checks(logs: list[Log], p: dict, evidence: dict | None = None) -> list[dict]:
    """List of {"check", "ok", "sentence", "blind"} for the starting parameters ``p`` and what
    ``initial.initial_estimates`` read from the logs themselves (``evidence``: the presliding
    log's travel, the resonance its stiffness and the sliding inertia imply, and whether its
    torque drives that resonance; a start may be wrong, the log is not); "blind"
    names the parameters the data cannot see at all (``identify`` flags them whatever their
    intervals say: the intervals model quantisation as white noise, which a quantum larger than
    the whole presliding range is not)."""
    out = []
    q = max(lg.quantum for lg in logs)
    zr = p["Fs"] / p["sigma0"]
    if q > 0:
        counts = zr / q
        ok = counts >= 10
        s = (f"encoder quantum {q:.3g} rad vs presliding range Fs/sigma0 = {zr:.3g} rad: {counts:.3g} counts"
             + ("" if ok else (" — too coarse to see presliding: sigma0 and sigma1 will not be identifiable; "
                               "use an encoder with >= 10 counts over Fs/sigma0" if counts < 2 else
                               " — coarse: sigma0 and sigma1 are resolved by few counts")))
        blind = ["sigma0", "sigma1"] if counts < 2 else []
    else:
        ok, s, blind = True, f"encoder: no quantisation detected; presliding range Fs/sigma0 = {zr:.3g} rad", []
    counts_seen = (evidence or {}).get("presliding_counts")
    if counts_seen is not None and counts_seen < 10 and not blind:
        # The log's own travel, whatever the start says (a crude σ0 start = Fs/(20 quanta) would
        # otherwise pass this check by construction).
        ok, blind = False, ["sigma0", "sigma1"]
        s += (f" — but the presliding log {evidence['log']} spans only {counts_seen:.3g} counts: sigma0 and sigma1 "
              f"cannot be seen; use a finer encoder or a presliding log with >= 10 counts of travel below breakaway")
    out.append({"check": "encoder_vs_presliding", "ok": bool(ok), "sentence": s, "blind": blind})
    evidence = evidence or {}
    fs = 1.0 / min(lg.Ts for lg in logs)
    fr = evidence.get("resonance_hz") or math.sqrt(p["sigma0"] / p["m"]) / (2 * math.pi)
    src = (" (from the presliding travel and the sliding inertia)" if evidence.get("resonance_hz") else "")
    ratio = fs / fr
    ok = ratio >= 10
    s = (f"sample rate {fs:.4g} Hz vs presliding resonance sqrt(sigma0/m)/2pi = {fr:.3g} Hz{src}: {ratio:.3g} samples per period"
         + ("" if ok else (" — below Nyquist: the resonance, sigma1 and sigma0 cannot be seen" if ratio < 2 else
                           " — under 10 samples per period: sigma1 is poorly resolved")))
    out.append({"check": "rate_vs_resonance", "ok": bool(ok), "sentence": s,
                "blind": ["sigma0", "sigma1"] if ratio < 2 else []})
    if evidence.get("excited") is False and ratio >= 2:
        lo, hi = 0.25 * fr, min(4 * fr, 0.25 * fs)
        out.append({"check": "resonance_excited", "ok": False, "blind": ["sigma1"], "sentence": (
            f"{evidence['log']}: its torque puts {100 * evidence['band_fraction']:.2g} % of its power near the "
            f"presliding resonance ({fr:.3g} Hz): the resonance is not excited, so sigma1 (the bristle damping) "
            f"cannot be seen; add a chirp through it, below breakaway (e.g. 0.15·Fs from {lo:.3g} to {hi:.3g} Hz, "
            f"as frictionlab experiment --kind presliding)")})
    W = np.vstack([windows(lg, ws) for lg in logs for ws in (0.1, 0.4)])
    steady = W[W[:, 3] > 0]
    vmin = float(np.min(np.abs(steady[:, 0]))) if steady.size else math.inf
    ok = vmin < p["vs"]
    s = (f"slowest steady velocity {vmin:.3g} rad/s vs Stribeck velocity vs = {p['vs']:.3g} rad/s"
         + ("" if ok else " — no steady run below vs: Fs and vs are seen in transients only; add slower constant-velocity runs"))
    out.append({"check": "steady_vs_stribeck", "ok": bool(ok), "sentence": s, "blind": []})
    return out


def check_breakaway(logs: list[Log]) -> None:
    """ConfigError when no log moves beyond presliding: friction levels need a breakaway."""
    for lg in logs:
        q = max(lg.quantum, 1e-9)
        if np.ptp(lg.y) > 200 * q and len(lg.t) * lg.Ts >= 0.2:
            return
    names = ", ".join(lg.name for lg in logs)
    raise ConfigError(f"{names}: too short or too still to contain a breakaway (every log moves less than 200 encoder "
                      f"quanta or lasts under 0.2 s); Fc, Fs and vs need at least one log in which the axis slides "
                      f"(a stribeck or excitation log)")
