"""The identification pipeline as one call: checks → initial estimates → output-error fit →
uncertainty → (validation). Plain data in, a plain dict out (the ``--json`` object)."""

import math
import time

import numpy as np

from ..errors import ConfigError
from .checks import check_breakaway, data_checks
from .fit import FitError, fit, simulate_log
from .initial import initial_estimates
from .logs import UNIT_FACTOR, Log, check_sample_rates, check_torque_magnitudes, check_torque_sign, check_torque_unit
from .params import PARAM_NAMES, check_fix_physical
from .torque_noise import fit_measured
from .uncertainty import PINNED_BY, passivity, uncertainty

PENALISED_NOTE = ("continuity is penalised, not exact: the exact multiple-shooting stage did not converge, so the "
                  "estimates carry the penalty's bias and the intervals do not include it (docs/calibrate.md)")
MEASURED_FAILED_NOTE = ("the measured-torque (errors-in-variables) fit did not converge; the estimate is the "
                        "applied-torque model's, which replays the sensor noise as a disturbance (biased, its intervals "
                        "without the noise: docs/calibrate.md)")
ONE_STEP_NOTE = ("continuity is not exact: the exact multiple-shooting stage did not converge; the estimates are one "
                 "Gauss-Newton step of the exact problem from the penalised stage's result, which removes most of the "
                 "penalty's bias but not all (docs/calibrate.md, 'The one-step estimate')")
#: Where continuity is not exact the linearised intervals miss the estimate's bias: none is claimed.
UNTRUSTED = ("{names}: no interval is claimed: continuity is {continuity}, not exact, and the linearised interval "
             "would not include the estimate's bias (docs/calibrate.md); what would give one: an exact fit, from "
             "constant-velocity levels the position loop holds without reversing (on the issue's PID logs 0.01 "
             "rad/s and up; below that the velocity chatters across zero), or --fix a parameter you know")
#: The exact stage converged only with chattering runs left out (fit.chatter_runs): said, with where.
EXCLUDED_NOTE = ("exact continuity only with these chattering windows left out (the model velocity crosses zero "
                 "there again and again with the bristle loaded, where the Gauss-Newton linearisation fails: "
                 "docs/calibrate.md); the estimates and intervals are from the rest of the data")
MEASURED_ONE_STEP_NOTE = ("the measured-torque (errors-in-variables) fit's exact stage did not converge: its one-step "
                          "estimate is at the sensor noise std the torque's white floor gives, {s_u:.3g} N·m, not "
                          "estimated (docs/calibrate.md)")
#: What the logged torque is: "applied" (the torque the axis got; noise in it moves the axis) or
#: "measured" (a current measurement: the applied torque plus white sensor noise, estimated).
TORQUE_NOISE = ("applied", "measured")


def identify(logs: list[Log], *, fixed: dict | None = None, validate: list[Log] | None = None,
             m_ref: float | None = None, fit_options: dict | None = None, start: tuple | None = None,
             torque_noise: str = "applied") -> dict:
    """Estimate PARAM_NAMES from ``logs``; returns the ``--json`` object plus "notes", "checks",
    "weak", "initial", "stages" and "model_params" (every field of each parameter's uncertainty,
    from which the model file is written). ``m_ref``: a reference inertia [kg·m²] for the torque-unit check
    (the fixed m if given). ``start``: (parameters, per-log 3×N states) replacing the two-step
    initial values and the data's state guesses (an identifiability study at a known truth).
    ``torque_noise``: one of TORQUE_NOISE; "measured" fits the errors-in-variables model and
    estimates the sensor noise's std (docs/calibrate.md, "Torque measurement noise")."""
    t0 = time.perf_counter()
    if torque_noise not in TORQUE_NOISE:
        raise ConfigError(f"torque_noise: {torque_noise!r} is not one of {', '.join(TORQUE_NOISE)}")
    fixed = dict(fixed or {})
    if not logs:
        raise ConfigError("identify needs at least one log")
    # Unit checks first: they take milliseconds, the fit of a log in the wrong unit minutes.
    check_sample_rates(logs)
    check_torque_magnitudes([*logs, *(validate or [])])
    for lg in [*logs, *(validate or [])]:
        check_torque_sign(lg)
    m_ref = fixed.get("m", m_ref)
    if m_ref is not None:
        for lg in [*logs, *(validate or [])]:
            check_torque_unit(lg, m_ref)
    check_breakaway(logs)
    if start is None:
        p0, notes = initial_estimates(logs, fixed)
        states = None
    else:
        p0 = {**{k: float(start[0][k]) for k in PARAM_NAMES}, **fixed}
        states = start[1]
        notes = ["started at the given parameters and states, not the two-step initial values"]
    # The unit check uses the inertia the sliding accelerations imply (the presliding resonance
    # is invisible to a coarse encoder).
    m_windows = p0.pop("_m_dynamic", None)
    m_dyn = p0["m"] if m_windows is None else m_windows
    evidence = p0.pop("_evidence", {})
    if m_ref is not None and "m" not in fixed and not (1 / UNIT_FACTOR <= m_dyn / m_ref <= UNIT_FACTOR):
        raise ConfigError(f"{', '.join(lg.name for lg in logs)}: column u implies an inertia m = {m_dyn:.3g} kg·m², "
                          f"{m_dyn / m_ref:.3g}x the reference {m_ref:g} kg·m²; u must be in N·m "
                          f"(mN·m or A without the torque constant?), or give --fix m=VALUE")
    if start is None:
        check_fix_physical(fixed, p0, m_data=m_windows,
                           u_max=max(float(np.max(np.abs(lg.u))) for lg in logs))
    checks = data_checks(logs, p0, evidence)
    try:
        fitter = fit_measured if torque_noise == "measured" else fit
        res = fitter(logs, p0, fixed=fixed, states=states, **(fit_options or {}))
    except FitError as exc:
        raise ConfigError(str(exc)) from None
    unc = uncertainty(res)
    for name in dict.fromkeys(n for c in checks for n in c["blind"]):
        e = unc["params"][name]
        if not e.get("fixed") and e["identifiable"]:
            # The data check overrules a narrow interval: the linearised white-noise model claims
            # information that a quantum larger than the whole presliding range, or a resonance
            # above Nyquist, cannot carry.
            e.update(std=None, ci95_low=0.0, ci95_high=None, identifiable=False)
            unc["weak"].append({"direction": {name: 1.0}, "log_std": None,
                                "sentence": f"{name} is not identifiable from these data whatever its interval says "
                                            f"(data check); what would pin it: {PINNED_BY[name]}"})
    untrusted = [n for n in res.free if unc["params"][n]["identifiable"]] if res.continuity != "exact" else []
    for name in untrusted:
        unc["params"][name].update(std=None, ci95_low=0.0, ci95_high=None, identifiable=False)
    if untrusted:
        unc["weak"].append({"direction": {n: 1.0 for n in untrusted}, "log_std": None,
                            "sentence": UNTRUSTED.format(names=", ".join(untrusted), continuity=res.continuity)})
    params = {k: {kk: unc["params"][k][kk] for kk in ("estimate", "std", "ci95_low", "ci95_high", "identifiable")}
              for k in PARAM_NAMES}
    rms = float(np.sqrt(np.mean(np.concatenate(res.residuals) ** 2)))
    out = {"status": res.status, "continuity": res.continuity, "params": params, "correlation": unc["correlation"],
           "residual_rms_rad": rms,
           "validation_rms_rad": None, "passivity": passivity(params), "iterations": res.iterations,
           "wall_s": None}
    if validate:
        est = {k: params[k]["estimate"] for k in PARAM_NAMES}
        try:
            err = np.concatenate([simulate_log(lg, est) - lg.y for lg in validate])
        except FitError as exc:
            raise ConfigError(f"validation: {exc}") from None
        out["validation_rms_rad"] = float(np.sqrt(np.mean(err**2)))
    out["wall_s"] = time.perf_counter() - t0
    if res.continuity != "exact":
        notes.append(continuity_note(res.continuity))
    if res.jac.get("excluded"):
        notes.append(f"{EXCLUDED_NOTE}: " + "; ".join(f"{e['log']} {e['t0']:.3f}-{e['t1']:.3f} s ({e['crossings']} "
                                                      f"crossings)" for e in res.jac["excluded"]))
    out["notes"] = notes
    out["checks"] = checks
    out["weak"] = unc["weak"]
    out["initial"] = p0
    out["stages"] = res.jac.get("stages", [])
    out["s_rad"] = unc["s_rad"]
    out["fit_wall_s"] = res.wall_s
    vc = res.jac.get("vce")
    fits = res.jac.get("torque_noise_fits") or [{}]
    if torque_noise == "measured" and not vc and fits[-1].get("continuity") == "one-step":
        notes.append(MEASURED_ONE_STEP_NOTE.format(s_u=fits[-1]["s_u_fit"]))
    if res.jac.get("torque_noise_failed"):
        notes.append(f"{MEASURED_FAILED_NOTE}: {res.jac['torque_noise_failed']}")
    out["torque_noise"] = {"model": torque_noise, "std_Nm": vc["s_u"] if vc else None,
                           "redundancy": vc["redundancy"] if vc else None,
                           "fits": res.jac.get("torque_noise_fits", []),
                           "converged": None if torque_noise == "applied" else bool(vc)}
    # Every field of each parameter's uncertainty (more than "params" shows): the model file is written from it.
    out["model_params"] = {k: {**unc["params"][k]} for k in PARAM_NAMES}
    if not all(math.isfinite(params[k]["estimate"]) for k in PARAM_NAMES):
        raise ConfigError("identify: the fit returned a non-finite estimate")
    return out


def continuity_note(continuity: str) -> str | None:
    """The note a non-exact estimate carries (None for an exact one)."""
    return {"exact": None, "one-step": ONE_STEP_NOTE}.get(continuity, PENALISED_NOTE)
