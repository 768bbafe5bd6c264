"""``generate``: write the C99 folder (kernels, API, client, benchmark, Makefile) and the
serialised CasADi functions for a scenario."""

import errno
import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import casadi as ca

from .. import __version__
from ..compiled import STALE_S
from ..controllers.pd import PD, control_function
from ..errors import ConfigError
from ..files import remove_stale
from ..loop.closed import closed_loop_model
from ..model.plant import plant_function
from ..observers.eso import ESO, eso_function
from ..observers.true_states import TrueStates
from ..sampled.discrete import check_discrete_stability, check_ts, observer_step_function
from ..sampled.loop import sample_step_function
from ..scenario import Scenario
from . import templates
from .falc import check_fal, check_real, fal_header, gain_code, lit, specialised_exponents
from .kernels import control_kernel, generate_kernels, observer_kernel
from .kind_templates import check_code, client, header, readme, source
from .kinds import KindLayout, kernel_functions, law_owner, layout, sign_rules

API_VERSION = 1
DEFAULT_TS = 1e-4   # 10 kHz when the scenario has no [sampling] section


def c_prefix(name: str) -> str:
    """A C identifier from a scenario name: lower case, [a-z0-9_], not starting with a digit."""
    p = re.sub(r"[^a-z0-9_]", "_", name.lower()).strip("_") or "frictionlab"
    return p if not p[0].isdigit() else f"fl_{p}"


def _eso_pd(case) -> bool:
    """The ESO with the PD/NPD law: the hand-written API of ``templates.py``."""
    return isinstance(case.observer, ESO) and law_owner(type(case.controller)) is PD


def _kinds_key(case) -> tuple:
    return type(case.observer), law_owner(type(case.controller))


def _kinds_label(case) -> str:
    return f"({'none' if case.observer is None else case.observer.label}, {case.controller.label})"


def codegen_cases(sc: Scenario, default_case: str | None) -> tuple[list, str, KindLayout | None]:
    """(the cases the folder holds, the default case, the kinds' C layout or None for the ESO with
    PD/NPD). The cases with an observer (all cases when none has one); one folder holds one
    observer kind and one controller law, so a scenario mixing kinds needs ``default_case``,
    whose kinds' cases are then generated."""
    pool = [c for c in sc.cases if c.observer is not None] or list(sc.cases)
    names = [c.name for c in pool]
    what = "cases with an observer" if pool[0].observer is not None else "cases"
    if default_case is not None and default_case not in names:
        raise ConfigError(f"codegen --case = {default_case!r} is invalid: must be one of {names} ({what})")
    groups = {}
    for c in pool:
        groups.setdefault(_kinds_key(c), []).append(c)
    if default_case is None:
        if len(groups) > 1:
            listing = "; ".join(f"{_kinds_label(g[0])}: {', '.join(c.name for c in g)}" for g in groups.values())
            raise ConfigError(f"scenario {sc.name!r}: codegen writes one observer kind and one controller kind per "
                              f"folder, and its cases use several ({listing}); pass --case NAME to generate the "
                              f"kinds of case NAME and the cases that share them")
        cases = pool
        default_case = next((c.name for c in cases if c.rejection), names[0])
    else:
        cases = groups[_kinds_key(sc.case(default_case))]
    if all(_eso_pd(c) for c in cases):
        return cases, default_case, None
    return cases, default_case, layout(cases[0].observer, cases[0].controller)


def default_params(sc: Scenario, case, Ts: float) -> tuple[list[float], list[float]]:
    """(observer parameters, control parameters) in the C structs' field order."""
    o, c = case.observer, case.controller
    return ([o.l1, o.l2, o.l3, o.a, o.eps, o.m, Ts],
            [c.kp, c.kd, c.a, c.eps, c.m, float(c.feedforward), float(c.rejection), sc.actuator.u_max])


def generate(sc: Scenario, out: Path, *, force: bool = False, prefix: str | None = None,
             default_case: str | None = None, Ts: float | None = None, real: str = "double",
             fal: str = "specialised") -> dict:
    """Write the generated folder ``out``; return {"prefix", "files", "casadi", "default_case", "Ts",
    "real", "fal", "specialised"}.

    Ts: the sample time baked into the defaults (scenario sampling.Ts, else 1e-4 s); it stays a
    run-time parameter of the C API. ``out`` must be empty or absent unless ``force``.
    real: "double" or "float", the C type of the API (state, parameters, arithmetic).
    fal: "specialised" (default): the exponents among the cases' a that are 1 or 1/3 get a pow-free
    gain, chosen at run time when the parameter a equals them (codegen/falc.py); any other a runs
    ``pow``. "generic": ``pow`` with the run-time a everywhere. "specialised" lists those exponents.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"codegen --out = {str(out)!r} is a file; give a folder")
    if out.exists() and any(out.iterdir()) and not force:
        raise ConfigError(f"codegen --out = {str(out)!r} is not empty; pass --force to overwrite its files")
    _check_targets(out, ["casadi/plant.casadi"])     # a file named casadi: refused before any work
    Ts = check_ts(Ts if Ts is not None else (sc.sampling.Ts if sc.sampling is not None else DEFAULT_TS))
    P = prefix if prefix is not None else c_prefix(sc.name)
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", P):
        raise ConfigError(f"codegen --prefix = {P!r} is invalid: must be a C identifier")
    check_real(real)
    check_fal(fal)
    cases, default_case, lay = codegen_cases(sc, default_case)
    if lay is not None:
        return _generate_kinds(sc, out, P, cases, default_case, lay, Ts, real, fal)
    names = [c.name for c in cases]
    for c in cases:
        check_discrete_stability(c.observer, Ts, "euler")

    # Everything is written into a staging folder on the target's filesystem and moved into place
    # at the end: a failure (a full disk, an error in the export) leaves the target as it was.
    with _staging(out) as stage:
        kc, kh, _ = generate_kernels(P, stage)
        rows = []
        for c in cases:
            po, pc = (", ".join(lit(v, real) for v in vals) for vals in default_params(sc, c, Ts))
            rows.append(f'  {{"{c.name}", {{{{{po}}}, {{{pc}}}}}}}')
        obs_a = specialised_exponents([c.observer.a for c in cases], fal)
        ctl_a = specialised_exponents([c.controller.a for c in cases], fal)
        spec = sorted(set(obs_a) | set(ctl_a), reverse=True)
        note = ("generic pow" if not spec else
                "pow-free fal for a = " + ", ".join("1" if a == 1 else "1/3" for a in spec) + ", pow otherwise")
        subs = {"P": P, "PU": P.upper(), "api_version": API_VERSION, "version": __version__, "scenario": sc.name,
                "default_case": default_case, "cases": ",\n".join(rows), "name_len": max(map(len, names)) + 1,
                "case_list": ", ".join(names), "real": real, "f": "f" if real == "float" else "", "fal": fal,
                "huge": "HUGE_VALF" if real == "float" else "HUGE_VAL", "fal_note": note,
                "obs_gain": gain_code(P, real, "g", "e", "o->a", "o->eps", obs_a),
                "ctl_gain": gain_code(P, real, "g", "e", "c->a", "c->eps", ctl_a),
                "objs": f"{P}.o", "deps": f"{P}.h {P}_fal.h {P}_kernels.h", "bench_signals": "", "bench_out": ""}
        casadi_files = export_casadi(sc, stage / "casadi", P, Ts)
        subs["casadi_list"] = "\n".join(f"- `casadi/{name}`: {what}" for name, what in casadi_files.items())
        (stage / f"{P}_fal.h").write_text(fal_header(P, real))
        files = {f"{P}.h": templates.HEADER, f"{P}.c": templates.SOURCE, "example_client.c": templates.CLIENT,
                 "bench.c": templates.BENCH, "Makefile": templates.MAKEFILE, "README.md": templates.README}
        for name, tpl in files.items():
            (stage / name).write_text(tpl.substitute(subs))
        _install(stage, out)
    return {"prefix": P, "files": sorted([kc, kh, f"{P}_fal.h", *files]), "casadi": sorted(casadi_files),
            "default_case": default_case, "Ts": Ts, "real": real, "fal": fal, "specialised": spec}


def _generate_kinds(sc, out: Path, P: str, cases: list, default_case: str, lay: KindLayout, Ts: float,
                    real: str, fal: str) -> dict:
    """``generate`` for any kind pair but the ESO with PD/NPD: the API over the kinds' CasADi kernels."""
    if real != "double":
        raise ConfigError(f"codegen --real = {real!r} is invalid for observer kind {lay.obs_label!r} with controller "
                          f"kind {lay.ctl_label!r}: their C is CasADi-generated in double (float is the ESO/PD API's)")
    for c in cases:
        for role, kind in (("observer", c.observer or TrueStates()), ("controller", c.controller)):
            why = kind.stability(Ts) if hasattr(kind, "stability") else None
            if why is not None:
                raise ConfigError(f"case {c.name!r}: codegen at Ts = {Ts:g} s: {role} {kind.label!r} is unstable: {why}")
    k = kernel_functions(P, lay, Ts)
    obs0 = lay.observer or TrueStates()
    obs_rules, ctl_rules = sign_rules(obs0), sign_rules(lay.controller)
    n_margins = k["check"].size1_out(0) if k["check"] is not None else 0
    shown = lambda rules: ", ".join(f"{n} {r.replace('0', ' 0')}" for n, r in rules.items() if r != "flag")
    flags = [n for n, r in ctl_rules.items() if r == "flag"]
    checks = (f"\n *   every field finite (u_max may be HUGE_VAL), Ts > 0, u_max > 0"
              + (f";\n *   observer: {shown(obs_rules)}" if shown(obs_rules) else "")
              + (f";\n *   controller: {shown(ctl_rules)}" if shown(ctl_rules) else "")
              + (f";\n *   flags 0 or 1: {', '.join(flags)}" if flags else "")
              + ((";\n *   the kind's stability margins (its stability(Ts) in closed form) > 0 at p.observer.Ts,\n"
                  if k["margins_declared"] else
                  ";\n *   the observer's Euler step linearised at rest has every eigenvalue inside the unit\n"
                  " *   circle at p.observer.Ts (Jury's criterion),\n")
                 + f" *   else {P.upper()}_CHECK_UNSTABLE." if n_margins else
                 ".\n *   The observer's stability at Ts is not checked here (checked at generation by the kind's\n"
                 " *   stability(Ts) with the defaults)."))
    init_doc = ("Observer state at rest at position y0 (its linearisation's rest state), controller states 0,\n"
                " * estimates (y0, 0, 0)." if k["init_follows"] else
                "Every observer and controller state 0 (the frictionlab loops' start), estimates (y0, 0, 0).")
    rows = []
    for c in cases:
        o = c.observer or TrueStates()
        po = ", ".join(lit(v, real) for v in [*o.vector(), Ts])
        pc = ", ".join(lit(v, real) for v in [*c.controller.vector(), sc.actuator.u_max])
        rows.append(f'  {{"{c.name}", {{{{{po}}}, {{{pc}}}}}}}')
    names = [c.name for c in cases]
    cols = "t,y,u,xr,vr,ar" + (",v" if "v" in lay.signals else "")
    with _staging(out) as stage:
        funcs = [k["observer"], k["control"], k["init"]] + ([k["check"]] if k["check"] is not None else [])
        kc, kh, _ = generate_kernels(P, stage, funcs)
        casadi_files = export_casadi(sc, stage / "casadi", P, Ts,
                                     {"observer": k["observer"], "control": k["control"], "init": k["init"]})
        casadi_list = "\n".join(f"- `casadi/{name}`: {what}" for name, what in casadi_files.items())
        texts = {
            f"{P}.h": header(P, lay, version=__version__, scenario=sc.name, api_version=API_VERSION,
                             default_case=default_case, checks=checks, init_doc=init_doc),
            f"{P}.c": source(P, lay, cases=",\n".join(rows), name_len=max(map(len, names)) + 1,
                             default_case=default_case, checks=check_code(P, lay, obs_rules, ctl_rules, n_margins)),
            "example_client.c": client(P, lay, default_case),
            "bench.c": templates.BENCH.substitute(P=P, real="double", fal="kernels", default_case=default_case,
                                                  bench_signals=", 0.1" * len(lay.signals), bench_out=", &s"),
            "Makefile": templates.MAKEFILE.substitute(
                P=P, real="double", fal_note=f"kinds {lay.obs_label}/{lay.ctl_label}: the CasADi kernels",
                scenario=sc.name, objs=f"{P}.o {P}_kernels.o", deps=f"{P}.h {P}_kernels.h"),
            "README.md": readme(P, lay, scenario=sc.name, version=__version__, default_case=default_case,
                                case_list=", ".join(names), casadi_list=casadi_list, cols=cols)}
        for name, text in texts.items():
            (stage / name).write_text(text)
        _install(stage, out)
    return {"prefix": P, "files": sorted([kc, kh, *texts]), "casadi": sorted(casadi_files),
            "default_case": default_case, "Ts": Ts, "real": real, "fal": fal, "specialised": [],
            "observer_kind": lay.obs_label, "controller_kind": lay.ctl_label}


def export_casadi(sc: Scenario, folder: Path, P: str, Ts: float, kernels: dict | None = None) -> dict:
    """Serialise the model, the observers, the controller and each case's closed loop (continuous
    and, where the sampled loop runs the case's kinds, one sample at Ts) with
    ``casadi.Function.save``; return {file: description}. kernels: {role: Function} of a kind
    pair's C kernels (``codegen.kinds``) instead of the ESO's and the PD/NPD's."""
    folder.mkdir(parents=True, exist_ok=True)
    made = {}

    def save(f: ca.Function, name: str, what: str):
        f.save(str(folder / name))
        made[name] = what

    save(plant_function(sc.plant), "plant.casadi", "plant(t, x, u) -> (xdot, F), x = (x, v, z)")
    if kernels is None:
        save(eso_function(), "eso.casadi", "continuous observer eso(xhat, y, u, p) -> xhat_dot")
        for disc in ("euler", "zoh"):
            save(observer_step_function(disc), f"observer_step_{disc}.casadi",
                 f"one {disc} observer sample observer_step(xhat, y, u, p) -> xhat_next")
        save(control_function(), "control.casadi", "control(ref, est, p) -> u (unsaturated)")
        kernels = {"observer": observer_kernel(P), "control": control_kernel(P)}
    for role, f in kernels.items():
        save(f, f"{role}_kernel.casadi", f"the function generated as C {role} kernel")
    for case in sc.cases:
        t, X, xdot, quad, outputs, _ = closed_loop_model(sc.plant, sc.reference, case, sc.actuator)
        f = ca.Function(f"closed_loop_{case.name}", [t, X], [xdot, quad, outputs], ["t", "X"], ["Xdot", "quad", "outputs"])
        save(f, f"closed_loop_{case.name}.casadi",
             f"case {case.name}: continuous closed loop (t, X) -> (Xdot, quad = (e^2, u^2), outputs)")
        s = sc.sampling
        # zoh is the linear ESO's only; every other kind is stepped as it declares (Euler by default).
        zoh = (s is not None and s.discretisation == "zoh" and isinstance(case.observer, ESO)
               and case.observer.linear)
        step = sample_step_function(sc.plant, sc.reference, case, Ts=Ts, discretisation="zoh" if zoh else "euler",
                                    delay=s.delay if s is not None else False, actuator=sc.actuator)
        save(step, f"sample_step_{case.name}.casadi",
             f"case {case.name}: one sample of the digital loop at Ts = {Ts:g} s (c, t, n, qstep) -> (c_next, out)")
    return made


def _fs_error(out: Path, exc: OSError) -> ConfigError:
    return ConfigError(f"codegen --out = {str(out)!r} is not writable: {exc.strerror or exc} "
                       f"({exc.filename or out})")


@contextmanager
def _staging(out: Path):
    """A fresh folder to write into: inside ``out`` when it exists (the same filesystem even if it
    is a mount point), else beside it; removed afterwards, whatever happened."""
    try:
        if out.exists():
            if not os.access(out, os.W_OK | os.X_OK):
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(out))
            remove_stale(out, (".codegen-",), STALE_S)  # what a killed codegen left
            stage = Path(tempfile.mkdtemp(prefix=".codegen-", dir=out))
        else:
            # the nearest existing ancestor must be a folder (mkdir would say "File exists")
            near = next(d for d in out.parents if d.exists())
            if not near.is_dir():
                raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(near))
            out.parent.mkdir(parents=True, exist_ok=True)
            remove_stale(out.parent, (f".{out.name}.codegen-",), STALE_S)
            stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.codegen-", dir=out.parent))
    except OSError as exc:
        raise _fs_error(out, exc) from None
    try:
        yield stage
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _check_targets(out: Path, rels) -> None:
    """ConfigError if a generated file cannot replace what is at its place in ``out``: a folder where
    a file goes, or a file where a folder goes (``casadi``)."""
    for rel in rels:
        dest = out / rel
        for d in reversed(dest.relative_to(out).parents[:-1]):
            if (out / d).exists() and not (out / d).is_dir():
                raise ConfigError(f"codegen --out = {str(out)!r}: {str(out / d)!r} is a file where the generated "
                                  f"folder {str(d)!r} goes; remove or rename it")
        if dest.is_dir() and not dest.is_symlink():
            raise ConfigError(f"codegen --out = {str(out)!r}: {str(dest)!r} is a folder where a generated file goes; "
                              f"remove or rename it")


def _install(stage: Path, out: Path) -> None:
    """Move the staged files into ``out``: the whole folder by one rename when ``out`` is absent,
    else file by file (``--force`` overwrites the generated files and leaves the others)."""
    try:
        if not out.exists():
            umask = os.umask(0)
            os.umask(umask)
            stage.chmod(0o777 & ~umask)           # mkdtemp's 0700 is not what a user's mkdir makes
            os.rename(stage, out)
            return
        rels = sorted(p.relative_to(stage) for p in stage.rglob("*") if not p.is_dir())
        _check_targets(out, rels)
        for rel in rels:
            (out / rel).parent.mkdir(exist_ok=True)
            os.replace(stage / rel, out / rel)
    except OSError as exc:
        raise _fs_error(out, exc) from None
