"""Reproduction of the paper's Section 5: the RMS table beside the paper's values and the
sensitivity of the reported cases to the choices the paper leaves unstated."""

import dataclasses

from ..integrate import Horizon
from ..loop.closed import Case, simulate
from ..observers.eso import ESO
from ..scenario import Scenario

# Section 5 of the paper: the only three RMS values it prints [rad].
PAPER_RMS = {"pd_lin_rej": 0.0769, "pd_nl_rej": 0.0479, "npd_nl_rej": 0.0028}
REPORTED = tuple(PAPER_RMS)
TABLE_COLUMNS = ("case", "observer", "controller", "rejection", "rms_rad", "paper_rms_rad", "ratio")

EPS_VALUES = (1e-4, 1e-3, 1e-2, 1e-1)
HORIZON_FACTORS = (0.5, 1.0, 2.0)  # × the scenario's horizon (10, 20, 40 s for the paper preset)
GAIN_FACTORS = (0.5, 1.5)
# Observer bandwidth scaling (l1·k, l2·k², l3·k³): moves every pole by k, the usual ESO tuning knob.
BANDWIDTH_FACTORS = (0.5, 2.0)


def table_row(case: Case, rms: float) -> dict:
    paper = PAPER_RMS.get(case.name)
    return {"case": case.name, "observer": case.observer_label, "controller": case.controller_label,
            "rejection": case.rejection, "rms_rad": rms,
            "paper_rms_rad": "" if paper is None else paper, "ratio": "" if paper is None else rms / paper}


def run_cases(sc: Scenario, *, horizon: Horizon | None = None, progress=None) -> dict:
    """Simulate every case of the scenario; returns {case name: SimResult}."""
    results = {}
    for case in sc.cases:
        res = simulate(sc.plant, sc.reference, case, horizon=horizon or sc.horizon, tol=sc.tolerances,
                       actuator=sc.actuator)
        results[case.name] = res
        if progress:
            progress(f"  {case.name:<12} rms {res.metrics['rms_rad']:.5g} rad  ({res.sim_wall_s:.2f} s)")
    return results


def _variant(case: Case, parameter: str, value) -> Case:
    """The case with one unstated choice changed."""
    obs, ctrl = case.observer, case.controller
    if parameter == "eps":  # the linear zone of every fal in the loop (observer and NPD alike)
        obs = obs and dataclasses.replace(obs, eps=value)
        ctrl = dataclasses.replace(ctrl, eps=value)
    elif parameter in ("l1", "l2", "l3"):
        obs = dataclasses.replace(obs, **{parameter: getattr(obs, parameter) * value})
    elif parameter == "l_all":
        obs = dataclasses.replace(obs, l1=obs.l1 * value, l2=obs.l2 * value, l3=obs.l3 * value)
    elif parameter == "bandwidth":
        obs = dataclasses.replace(obs, l1=obs.l1 * value, l2=obs.l2 * value**2, l3=obs.l3 * value**3)
    elif parameter == "feedforward":
        ctrl = dataclasses.replace(ctrl, feedforward=value)
    elif parameter != "horizon":
        raise ValueError(parameter)
    return dataclasses.replace(case, observer=obs, controller=ctrl)


def sensitivity_plan(sc: Scenario) -> list[tuple]:
    """(parameter, value, case) for every variant of the reported cases."""
    plan = []
    for name in REPORTED:
        base = sc.case(name)
        plan += [("eps", v, base) for v in EPS_VALUES]
        plan += [("horizon", f * sc.horizon.t_end, base) for f in HORIZON_FACTORS]
        for gain in ("l1", "l2", "l3", "l_all"):
            plan += [(gain, f, base) for f in GAIN_FACTORS]
        plan += [("bandwidth", k, base) for k in BANDWIDTH_FACTORS]
        plan += [("feedforward", v, base) for v in (True, False)]
    return plan


def _run_variant(args) -> dict:
    """One variant run directly (the reference the engine's rows are tested against)."""
    sc, parameter, value, base = args
    case = _variant(base, parameter, value)
    horizon = Horizon(t_end=value, dt_out=sc.horizon.dt_out) if parameter == "horizon" else sc.horizon
    res = simulate(sc.plant, sc.reference, case, horizon=horizon, tol=sc.tolerances, actuator=sc.actuator)
    paper = PAPER_RMS[base.name]
    return {"parameter": parameter, "value": value, "case": base.name, "rms_rad": res.metrics["rms_rad"],
            "paper_rms_rad": paper, "ratio": res.metrics["rms_rad"] / paper}


def best_joint_reading(rows: list[dict]) -> list[dict]:
    """The single variant (parameter, value) that brings all reported cases closest to the paper
    at once: smallest worst-case |log(ratio)|. Returns its rows, one per case."""
    import math

    groups = {}
    for r in rows:
        groups.setdefault((r["parameter"], r["value"]), []).append(r)
    full = [g for g in groups.values() if len(g) == len(REPORTED)]
    return min(full, key=lambda g: max(abs(math.log(r["ratio"])) for r in g)) if full else []


def closest_reading(rows: list[dict]) -> dict:
    """For each reported case, the variant whose RMS is closest to the paper's (in log ratio)."""
    import math

    best = {}
    for r in rows:
        score = abs(math.log(r["ratio"]))
        if r["case"] not in best or score < best[r["case"]][0]:
            best[r["case"]] = (score, r)
    return {k: v[1] for k, v in best.items()}


# ----------------------------------------------------------------------------- compensators
# "Compensators on the paper's axis" (issue 20): one case per built-in kind on the paper's plant
# and reference, as ordinary scenario cases appended to the scenario's text (so the nominal run is
# ``simulate`` and the robustness draws are engine rows over the same text). The rule, not tuned
# for any kind: every kind at its class's defaults, with m (and the friction fields of lugre and
# feedforward) from the scenario's plant; every observer feeds one PD, the paper's kp, kd with the
# feedforward m·ẍ_r and rejection (+F̂), as the ladder's model-based rung; feedforward runs with
# PID and LADRC with its own controller (their defaults). The ESO rows use the paper's observers.
COMPENSATOR_CASES = (   # (case, observer table or "none", controller table, rejection)
    ("cmp_none_pd", "none", "cmp_pd", False),
    ("cmp_eso_pd", "linear", "cmp_pd", True),
    ("cmp_eso_npd", "nonlinear", "cmp_npd", True),
    ("cmp_lugre_pd", "cmp_lugre", "cmp_pd", True),
    ("cmp_dob_pd", "cmp_dob", "cmp_pd", True),
    ("cmp_smo_pd", "cmp_smo", "cmp_pd", True),
    ("cmp_feedforward_pid", "cmp_feedforward", "cmp_pid", True),
    ("cmp_ladrc_ladrc", "cmp_ladrc", "cmp_ladrc", False),   # LADRC's law adds F̂ itself
)
COMPENSATOR_RULE = (
    "Gains: every kind at its class's defaults ({defaults}), m and the LuGre/Stribeck fields of `lugre` and "
    "`feedforward` from the nominal plant; every observer feeds one PD, the paper's kp = {kp:g}, kd = {kd:g} with "
    "the feedforward m·ẍ_r and rejection +F̂ (as the ladder's model-based rung); `feedforward` runs with `pid`, "
    "`ladrc` with its own controller. The `eso` rows are the paper's observers (`linear`, and `nonlinear` with the "
    "paper's NPD, the case `npd_nl_rej`). Nothing is tuned for this table.")


def compensator_text(sc: Scenario) -> str:
    """The scenario's text with the observer, controller and case tables of COMPENSATOR_CASES."""
    from ..controllers.pd import NPD, PD

    pd, npd = sc.controllers.get("pd", PD()), sc.controllers.get("npd", NPD())
    tables = ["", "# added by reproduce: the table \"Compensators on the paper's axis\"",
              *(f'[observers.cmp_{k}]\nkind = "{k}"\n' for k in ("lugre", "dob", "smo", "feedforward", "ladrc")),
              f'[controllers.cmp_pd]\nkind = "pd"\nkp = {pd.kp!r}\nkd = {pd.kd!r}\na = 1.0\nfeedforward = true\n',
              f'[controllers.cmp_npd]  # the paper\'s NPD\nkind = "npd"\nkp = {npd.kp!r}\nkd = {npd.kd!r}\na = {npd.a!r}\n'
              f'eps = {npd.eps!r}\nfeedforward = {str(npd.feedforward).lower()}\n',
              '[controllers.cmp_pid]\nkind = "pid"\n', '[controllers.cmp_ladrc]\nkind = "ladrc"\n',
              *(f'[[cases]]\nname = "{n}"\nobserver = "{o}"\ncontroller = "{c}"\nrejection = {str(r).lower()}\n'
                for n, o, c, r in COMPENSATOR_CASES)]
    return sc.source.rstrip() + "\n" + "\n".join(tables)


def compensator_scenario(sc: Scenario) -> Scenario:
    """``sc`` with the comparison's cases (its horizon and tolerances kept)."""
    from .. import scenario as scen

    ext = scen.parse(compensator_text(sc))
    return dataclasses.replace(ext, horizon=sc.horizon, tolerances=sc.tolerances, actuator=sc.actuator)


def compensator_label(case: Case) -> tuple[str, str]:
    """(kind, source) of a comparison case: "observer / controller" by kind name, and the kinds' REFERENCE."""
    from ..compensators.registry import kind_name
    from ..observers.true_states import TrueStates

    obs = case.observer if case.observer is not None else TrueStates()
    variant = f" ({'linear' if obs.linear else 'fal'})" if isinstance(obs, ESO) else ""
    kind = f"`{kind_name(obs)}`{variant} / `{kind_name(case.controller)}`"
    ctrl = case.controller   # the paper's PD/NPD is the axis, not a source of its own
    refs = [obs.REFERENCE] + ([ctrl.REFERENCE] if ctrl.REFERENCE != obs.REFERENCE and kind_name(ctrl) not in ("pd", "npd")
                              else [])
    return kind, "; ".join(refs)


def compensator_defaults(sc: Scenario) -> str:
    """The baselines' own parameters as the comparison runs them (not m, the friction fields or
    flags): "`dob` g = 100 rad/s, ...; ..."."""
    from .. import scenario as scen
    from ..compensators.registry import kind_name
    from ..observers.true_states import TrueStates

    ext, shared, seen, parts = compensator_scenario(sc), set(scen.plant_defaults(sc.plant)), set(), []
    for name, *_ in COMPENSATOR_CASES:
        case = ext.case(name)
        for kind in (case.observer or TrueStates(), case.controller):
            label = kind_name(kind)
            if type(kind) in seen or label in ("eso", "none", "pd", "npd"):   # the paper's, given in its tables
                continue
            seen.add(type(kind))
            vals = [f"{n} = {getattr(kind, n):g} {kind.UNITS[n]}" for n in kind.param_names()
                    if n not in shared and not isinstance(getattr(kind, n), bool)]
            role = " controller" if kind is case.controller and label == kind_name(case.observer) else ""
            parts.append(f"`{label}`{role} " + ", ".join(vals) if vals else f"`{label}` (no parameters of its own)")
    return "; ".join(parts)


def run_compensators(sc: Scenario, actuators: dict) -> dict:
    """{case: {actuator label: RMS [rad]}}: ``simulate`` of every comparison case under each actuator."""
    ext = compensator_scenario(sc)
    out = {}
    for name, *_ in COMPENSATOR_CASES:
        out[name] = {label: simulate(ext.plant, ext.reference, ext.case(name), horizon=ext.horizon,
                                     tol=ext.tolerances, actuator=act).metrics["rms_rad"]
                     for label, act in actuators.items()}
    return out
