"""Stage 1, the spec: a sweep TOML validated into plain, frozen data.

A spec names a base scenario (preset or path), the cases to run, the axes (scenario fields by
dotted path, each with explicit values or a relative/absolute range and a distribution), the
design (grid, random, Latin hypercube, Sobol) and its seed. docs/sweep.md describes every key.
Every error is a ConfigError that names the key, the value and what is allowed.
"""

import copy
import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from ... import scenario as scen
from ..._validate import check_table
from ...errors import ConfigError

DESIGNS = ("grid", "random", "lhs", "sobol", "saltelli")
DISTRIBUTIONS = ("uniform", "loguniform")
ON_INVARIANT = ("clip", "fail")
MB_PARAMETERS = ("nominal", "true")
TOP_KEYS = ("name", "description", "scenario", "cases", "axes", "design", "define", "model_based", "pin_nominal",
            "on_invariant", "trajectories", "summary")
AXIS_KEYS = ("path", "values", "relative", "absolute", "distribution", "levels", "scales")
MB_KEYS = ("parameters", "controller", "k", "feedforward")
DEFINE_KEYS = ("observer", "controller", "rejection", "knows", "gains_of")
# dotted-path roots: (number of segments, how to reach the dataclass in a Scenario)
ROOTS = {"plant": 2, "friction": 2, "reference": 2, "horizon": 2, "tolerances": 2, "actuator": 2, "sampling": 2,
         "observers": 3, "controllers": 3}
NOT_AXES = {"plant.friction", "controllers.rejection"}
# Samples x cases the plan may hold. The plan is built whole before anything runs, at ~0.9 KB
# and ~0.15 ms per run (measured on the robustness preset with 10^4 draws): 10^6 runs is ~1 GB
# and ~2.5 min of planning, and days of simulation on a workstation; the robustness preset is
# 9000 runs. Beyond that, split the study into several sweeps.
MAX_RUNS = 1_000_000


@dataclass(frozen=True)
class Axis:
    """One varied scenario field. values: explicit levels (grid) or categories (random designs);
    otherwise [lo, hi] in the field's units (resolved from ``relative`` = nominal·(1 + r)),
    drawn with ``distribution``; levels: grid points over [lo, hi]; integer: round draws."""

    path: str
    nominal: object
    values: tuple | None = None
    lo: float | None = None
    hi: float | None = None
    distribution: str = "uniform"
    levels: int | None = None
    integer: bool = False
    scales: tuple = ()            # derived axis "scale.<name>": ((field path, power, nominal), ...)


@dataclass(frozen=True)
class ModelBased:
    """``[model_based.NAME]``, the alias of an ordinary case (``definition``): the observer kind
    "lugre" and a linear PD with rejection. parameters "nominal": the observer and the feedforward
    know the base scenario's friction and m (what an engineer would deploy); "true": the run's own
    friction and m (the oracle). kp, kd: the run's ``controller`` gains; k: the observer's error
    injection [1/s]. Kept as its own record so its run ids and the spec hash stay those of stores
    written before it was an alias."""

    name: str
    parameters: str = "nominal"
    controller: str = "pd"
    k: float = 1.0
    feedforward: bool = True


@dataclass(frozen=True)
class SweepSpec:
    name: str
    description: str
    scenario: str                 # as written: preset name or path
    scenario_text: str            # the base scenario's TOML text (what the runs use)
    cases: tuple                  # selected case names, in order
    available: tuple              # every case the spec defines (scenario cases + model_based)
    axes: tuple
    design: str
    draws: int | None
    seed: int
    model_based: tuple = ()
    defined: tuple = ()           # ((name, definition), ...) of [define.NAME]
    pin_nominal: bool = True
    on_invariant: str = "clip"
    trajectories: tuple = ()
    summary: dict = dataclasses.field(default_factory=lambda: {"kind": "table"})
    source: str = dataclasses.field(default="", repr=False)

    def content(self) -> dict:
        """What fixes the runs' numbers (the manifest hashes this): not the case selection, the
        trajectories kept or the summary."""
        return {"scenario_text": self.scenario_text, "design": self.design, "draws": self.draws, "seed": self.seed,
                "axes": [_axis_dict(a) for a in self.axes], "model_based": [dataclasses.asdict(m) for m in self.model_based],
                "pin_nominal": self.pin_nominal, "on_invariant": self.on_invariant,
                # only when present: a spec without [define] hashes as before it existed
                **({"define": [[n, d] for n, d in self.defined]} if self.defined else {})}

    @property
    def hash(self) -> str:
        return hashlib.sha256(json.dumps(self.content(), sort_keys=True).encode()).hexdigest()

    def to_dict(self) -> dict:
        """Plain data for the manifest and the summarisers."""
        return {**self.content(), "name": self.name, "description": self.description, "scenario": self.scenario,
                "cases": list(self.cases), "available": list(self.available), "trajectories": list(self.trajectories),
                "summary": dict(self.summary), "hash": self.hash}


def _axis_dict(a: Axis) -> dict:
    d = dataclasses.asdict(a)
    d["values"] = list(a.values) if a.values is not None else None
    d.pop("scales")  # only derived axes carry it: a plain axis hashes as before
    if a.scales:
        d["scales"] = [list(t) for t in a.scales]
    return d


def _presets_dir():
    return resources.files("frictionlab.presets").joinpath("sweeps")


def preset_names() -> list[str]:
    return sorted(p.name[:-5] for p in _presets_dir().iterdir() if p.name.endswith(".toml"))


def preset_text(name: str) -> str:
    if name not in preset_names():
        raise ConfigError(f"sweep spec = {name!r} is not a preset; presets: {', '.join(preset_names())} "
                          f"(or give the path of a .toml file)")
    return _presets_dir().joinpath(f"{name}.toml").read_text()


def load(source: str | Path, *, draws: int | None = None, seed: int | None = None, cases=None) -> SweepSpec:
    """Load a sweep preset by name or a spec file by path; ``draws``, ``seed``, ``cases`` override
    the spec's (as the CLI options do)."""
    path = Path(source)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ConfigError(f"sweep spec = {str(source)!r}: no such file")
        return parse(path.read_text(), base_dir=path.parent, draws=draws, seed=seed, cases=cases)
    return parse(preset_text(str(source)), draws=draws, seed=seed, cases=cases)


def _int(where: str, value, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ConfigError(f"{where} = {value!r} is invalid: must be an integer >= {lo}")
    return value


def _scenario_text(ref, base_dir: Path | None) -> str:
    if not isinstance(ref, str) or not ref:
        raise ConfigError(f"scenario = {ref!r} is invalid: must be a preset name or the path of a scenario .toml")
    path = Path(ref)
    if path.suffix == ".toml":
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        if not path.is_file():
            raise ConfigError(f"scenario = {ref!r}: no such file ({path})")
        return path.read_text()
    try:
        return scen.preset_text(ref)
    except ConfigError as exc:
        raise ConfigError(f"scenario: {exc}") from None


def resolve(sc, path: str, where: str):
    """The dataclass a dotted path points into and the field name; ConfigError naming the path."""
    parts = path.split(".") if isinstance(path, str) else []
    if not parts or parts[0] not in ROOTS or len(parts) != ROOTS[parts[0]]:
        raise ConfigError(f"{where} = {path!r} is invalid: must be a scenario field by dotted path, "
                          f"<table>.<field> for {[r for r, n in ROOTS.items() if n == 2]} or "
                          f"observers.<name>.<field> / controllers.<name>.<field>")
    root = parts[0]
    if root in ("observers", "controllers"):
        table = getattr(sc, root)
        if parts[1] not in table:
            raise ConfigError(f"{where} = {path!r} is invalid: the base scenario has no {root}.{parts[1]}; "
                              f"it has {sorted(table)}")
        obj = table[parts[1]]
    else:
        obj = {"plant": sc.plant, "friction": sc.plant.friction}.get(root, getattr(sc, root, None))
        if obj is None:
            raise ConfigError(f"{where} = {path!r} is invalid: the base scenario has no [{root}] table")
    field = parts[-1]
    names = [f.name for f in dataclasses.fields(obj) if f"{root}.{f.name}" not in NOT_AXES]
    if field not in names:
        raise ConfigError(f"{where} = {path!r} is invalid: [{'.'.join(parts[:-1])}] has no field {field!r}; "
                          f"fields: {names}")
    return obj, field


def _pair(where: str, value) -> tuple[float, float]:
    if (not isinstance(value, list) or len(value) != 2
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in value)):
        raise ConfigError(f"{where} = {value!r} is invalid: must be [low, high], two finite numbers")
    lo, hi = float(value[0]), float(value[1])
    if not lo < hi:
        raise ConfigError(f"{where} = {value!r} is invalid: empty range, low must be < high")
    return lo, hi


def _axis(sc, i: int, tab, design: str) -> Axis:
    where = f"axes[{i}]"
    check_table(where, tab, AXIS_KEYS, what='a table with path = "table.field"')
    path = tab.get("path")
    if isinstance(path, str) and path.startswith("scale."):
        return _scale_axis(sc, i, tab, design)
    if "scales" in tab:
        raise ConfigError(f"{where}.scales: applies to a derived axis path = \"scale.<name>\" only (got {path!r})")
    obj, field = resolve(sc, path, f"{where}.path")
    nominal = getattr(obj, field)
    where = f"axes[{i}] ({path})"
    integer = isinstance(nominal, int) and not isinstance(nominal, bool)
    return _range_axis(path, nominal, tab, where, design, integer=integer)


def _range_axis(path: str, nominal, tab: dict, where: str, design: str, *, integer: bool) -> Axis:
    given = [k for k in ("values", "relative", "absolute") if k in tab]
    if len(given) != 1:
        raise ConfigError(f"{where}: give exactly one of values, relative, absolute (got {given or 'none'})")
    dist = tab.get("distribution", "uniform")
    if dist not in DISTRIBUTIONS:
        raise ConfigError(f"{where}.distribution = {dist!r} is invalid: must be one of {list(DISTRIBUTIONS)}")
    if "values" in tab:
        values = tab["values"]
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{where}.values = {values!r} is invalid: must be a non-empty list")
        for k in ("distribution", "levels"):
            if k in tab:
                raise ConfigError(f"{where}.{k}: applies to a range (relative or absolute), not to values")
        return Axis(path, nominal, values=tuple(values))
    if "relative" in tab:
        r_lo, r_hi = _pair(f"{where}.relative", tab["relative"])
        if isinstance(nominal, bool) or not isinstance(nominal, (int, float)) or not math.isfinite(nominal):
            raise ConfigError(f"{where}.relative: the nominal value {nominal!r} is not a finite number; "
                              f"give absolute = [low, high] or values")
        if r_lo <= -1:
            raise ConfigError(f"{where}.relative = {tab['relative']!r} is invalid: low must be > -1 (a factor 1 + r > 0)")
        lo, hi = sorted((nominal * (1 + r_lo), nominal * (1 + r_hi)))
        if not lo < hi:
            raise ConfigError(f"{where}.relative: empty range, the nominal value is {nominal!r}")
    else:
        lo, hi = _pair(f"{where}.absolute", tab["absolute"])
    if dist == "loguniform" and lo <= 0:
        raise ConfigError(f"{where}.distribution = 'loguniform' needs low > 0 (got {lo!r})")
    levels = tab.get("levels")
    if design == "grid":
        if levels is None:
            raise ConfigError(f"{where}.levels: a grid design needs levels = N (>= 2) for a range, or values")
        levels = _int(f"{where}.levels", levels, 2)
    elif levels is not None:
        raise ConfigError(f"{where}.levels: applies to design.kind = \"grid\" only (this design is {design!r})")
    return Axis(path, nominal, lo=lo, hi=hi, distribution=dist, levels=levels, integer=integer)


def _scale_axis(sc, i: int, tab, design: str) -> Axis:
    """A derived axis ``scale.<name>``: one factor k (nominal 1) that writes nominal·k^power into
    each field of ``scales = {"<dotted path>" = power, ...}``; e.g. the observer bandwidth
    l1·k, l2·k², l3·k³ of several observers at once. Its range is the factor's."""
    path = tab["path"]
    where = f"axes[{i}] ({path})"
    if path.count(".") != 1 or not path.split(".")[1]:
        raise ConfigError(f"axes[{i}].path = {path!r} is invalid: a derived axis is named scale.<name>")
    scales = tab.get("scales")
    if not isinstance(scales, dict) or not scales:
        raise ConfigError(f"{where}.scales = {scales!r} is invalid: must be a table {{\"<dotted path>\" = power, ...}}")
    targets = []
    for target, power in scales.items():
        obj, field = resolve(sc, target, f"{where}.scales key")
        nominal = getattr(obj, field)
        if isinstance(power, bool) or not isinstance(power, (int, float)) or not math.isfinite(power):
            raise ConfigError(f"{where}.scales[{target!r}] = {power!r} is invalid: must be a finite number (the power of k)")
        if isinstance(nominal, bool) or not isinstance(nominal, (int, float)):
            raise ConfigError(f"{where}.scales[{target!r}]: the nominal value {nominal!r} is not a number")
        targets.append((target, float(power), float(nominal)))
    rng = {k: v for k, v in tab.items() if k not in ("path", "scales")}
    if "relative" in rng:  # k = 1 + r
        r_lo, r_hi = _pair(f"{where}.relative", rng.pop("relative"))
        if r_lo <= -1:
            raise ConfigError(f"{where}.relative = {tab['relative']!r} is invalid: low must be > -1 (a factor 1 + r > 0)")
        rng["absolute"] = [1.0 + r_lo, 1.0 + r_hi]
    base = _range_axis(path, 1.0, rng, where, design, integer=False)
    factors = base.values if base.values is not None else (base.lo,)
    if not all(isinstance(k, (int, float)) and not isinstance(k, bool) and k > 0 for k in factors):
        raise ConfigError(f"{where}: the factor k must be a number > 0 (got {list(factors)!r})")
    return dataclasses.replace(base, scales=tuple(targets))


def _model_based(sc, name: str, tab) -> ModelBased:
    where = f"model_based.{name}"
    check_table(where, tab, MB_KEYS)
    mb = ModelBased(name, **tab)
    if mb.parameters not in MB_PARAMETERS:
        raise ConfigError(f"{where}.parameters = {mb.parameters!r} is invalid: must be one of {list(MB_PARAMETERS)}")
    if mb.controller not in sc.controllers:
        raise ConfigError(f"{where}.controller = {mb.controller!r} is invalid: must be one of {sorted(sc.controllers)}")
    if isinstance(mb.k, bool) or not isinstance(mb.k, (int, float)) or not mb.k >= 0:
        raise ConfigError(f"{where}.k = {mb.k!r} is invalid: must be a number >= 0 [1/s]")
    if not isinstance(mb.feedforward, bool):
        raise ConfigError(f"{where}.feedforward = {mb.feedforward!r} is invalid: must be true or false")
    return mb


def alias_definition(mb: dict) -> dict:
    """The ordinary case a ``[model_based.NAME]`` table stands for: observer kind "lugre" with
    injection k, a linear PD (kp, kd of the scenario's ``controller``) with rejection, knowing the
    nominal or the run's own friction and m."""
    return {"observer": {"kind": "lugre", "k": float(mb["k"])},
            "controller": {"kind": "pd", "a": 1.0, "feedforward": mb["feedforward"]},
            "gains_of": mb["controller"], "rejection": True, "knows": mb["parameters"]}


def add_case(data: dict, name: str, defn: dict, nominal: dict) -> None:
    """Write a spec-level case into scenario data (a run's, overrides applied) as ordinary tables:
    its observer and controller tables (an inline table, or the name of one of the scenario's),
    and a [[cases]] entry. knows "nominal": the kinds' m and friction fields left out take
    ``nominal`` (``scenario.plant_defaults`` of the base plant); "true": the run's plant (the
    scenario's own default). gains_of: kp, kd copied from that controller table of the run."""
    from ...compensators.registry import controller_kind, observer_kind

    entry = {"name": name, "rejection": defn.get("rejection", False)}
    for root, key, resolve, default in (("observers", "observer", observer_kind, "eso"),
                                        ("controllers", "controller", controller_kind, "pd")):
        tab = defn.get(key, "none" if key == "observer" else None)
        if isinstance(tab, dict):
            tab = dict(tab)
            if key == "controller" and defn.get("gains_of"):
                src = data.get("controllers", {}).get(defn["gains_of"], {})
                src_cls = scen.table_kind(controller_kind, "pd", "controllers", defn["gains_of"], src)
                for g in ("kp", "kd"):
                    tab[g] = src.get(g, getattr(src_cls, g))
            if defn.get("knows") == "nominal":
                fields = {f.name for f in dataclasses.fields(scen.table_kind(resolve, default, root, f"_{name}", tab))}
                tab = {**{k: v for k, v in nominal.items() if k in fields}, **tab}
            data.setdefault(root, {})[f"_{name}"] = tab
            tab = f"_{name}"
        entry[key] = tab
    data["cases"] = [*data.get("cases", []), entry]


def _define(data: dict, sc, name: str, tab, pin: bool) -> tuple:
    """A [define.NAME] table checked by building the case on the base scenario."""
    where = f"define.{name}"
    check_table(where, tab, DEFINE_KEYS, what="a table with observer and controller")
    if "controller" not in tab:
        raise ConfigError(f"{where}.controller: required (an inline table {{kind = \"pd\", ...}} or the name of a "
                          f"controller of the base scenario: {sorted(sc.controllers)})")
    for key, names in (("observer", ["none", *sc.observers]), ("controller", list(sc.controllers))):
        v = tab.get(key)
        if v is not None and not isinstance(v, dict) and v not in names:
            raise ConfigError(f"{where}.{key} = {v!r} is invalid: must be an inline table {{kind = ..., ...}} or one "
                              f"of {names}")
    knows = tab.get("knows", "nominal" if pin else "true")
    if knows not in MB_PARAMETERS:
        raise ConfigError(f"{where}.knows = {knows!r} is invalid: must be one of {list(MB_PARAMETERS)}")
    gains = tab.get("gains_of")
    if gains is not None and gains not in sc.controllers:
        raise ConfigError(f"{where}.gains_of = {gains!r} is invalid: must be one of {sorted(sc.controllers)}")
    defn = {**tab, "knows": knows}
    trial = copy.deepcopy(data)
    try:
        add_case(trial, name, defn, scen.plant_defaults(sc.plant))
        scen.parse_data(trial).case(name)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return name, defn


def _check_size(kind: str, draws, axes, available) -> None:
    """Refuse a design whose plan (every sample x every case the spec defines) exceeds MAX_RUNS."""
    if kind == "grid":
        sizes = [len(a.values) if a.values is not None else a.levels for a in axes]
        samples, field = math.prod(sizes), f"axes (levels/values per axis {sizes})"
    else:
        samples = draws * (len(axes) + 2) if kind == "saltelli" else draws
        field = f"design.draws = {draws}" + (f" (x {len(axes) + 2} for saltelli)" if kind == "saltelli" else "")
    runs = samples * len(available)
    if runs > MAX_RUNS:
        raise ConfigError(f"{field}: {samples} samples x {len(available)} cases = {runs} runs exceeds the limit of "
                          f"{MAX_RUNS} runs per sweep (the plan, every run of every case the spec defines, is "
                          f"built in memory first): use fewer draws or levels, or split the study")


def parse(text: str, *, base_dir: Path | None = None, draws=None, seed=None, cases=None) -> SweepSpec:
    """Validate sweep TOML text (paths in it are relative to ``base_dir``)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"sweep spec TOML is malformed: {exc}") from None
    unknown = sorted(set(data) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(f"sweep spec: unknown key(s) {unknown}; allowed: {list(TOP_KEYS)}")
    scenario_ref = data.get("scenario", "paper")
    scenario_text = _scenario_text(scenario_ref, base_dir)
    try:
        sc = scen.parse(scenario_text)
    except ConfigError as exc:
        raise ConfigError(f"scenario = {scenario_ref!r}: {exc}") from None

    design_tab = data.get("design", {})
    if not isinstance(design_tab, dict):
        raise ConfigError(f"design = {design_tab!r} is invalid: must be a table (kind, draws, seed)")
    unknown = sorted(set(design_tab) - {"kind", "draws", "seed"})
    if unknown:
        raise ConfigError(f"design: unknown key(s) {unknown}; allowed: ['kind', 'draws', 'seed']")
    kind = design_tab.get("kind", "lhs")
    if kind not in DESIGNS:
        raise ConfigError(f"design.kind = {kind!r} is invalid: must be one of {list(DESIGNS)}")
    n = draws if draws is not None else design_tab.get("draws")
    if kind == "grid":
        if n is not None:
            raise ConfigError(f"design.draws = {n!r}: a grid design takes its size from the axes' levels/values, "
                              f"not draws")
    else:
        if n is None:
            raise ConfigError(f"design.draws: design.kind = {kind!r} needs draws = N (an integer >= 1)")
        n = _int("design.draws", n, 1)
        if kind in ("sobol", "saltelli") and n & (n - 1):
            raise ConfigError(f"design.draws = {n} is invalid for kind = \"sobol\": must be a power of 2 "
                              f"(Sobol points are balanced only then), e.g. {1 << n.bit_length()}")
    s = _int("design.seed", seed if seed is not None else design_tab.get("seed", 0), 0)

    raw_axes = data.get("axes", [])
    if not isinstance(raw_axes, list) or not raw_axes:
        raise ConfigError("axes: a sweep needs at least one [[axes]] entry (path = \"table.field\", values or a range)")
    axes = tuple(_axis(sc, i, tab, kind) for i, tab in enumerate(raw_axes))
    paths = [a.path for a in axes]
    if len(set(paths)) != len(paths):
        raise ConfigError(f"axes: each path may appear once; got {paths}")

    mb_tab = data.get("model_based", {})
    if not isinstance(mb_tab, dict):
        raise ConfigError(f"model_based = {mb_tab!r} is invalid: must be a table of [model_based.<name>] tables")
    scenario_cases = [c.name for c in sc.cases]
    for name in mb_tab:
        if name in scenario_cases:
            raise ConfigError(f"model_based.{name}: the name is already a case of the base scenario")
    model_based = tuple(_model_based(sc, name, tab) for name, tab in mb_tab.items())
    pin = data.get("pin_nominal", True)
    if not isinstance(pin, bool):
        raise ConfigError(f"pin_nominal = {pin!r} is invalid: must be true or false")
    def_tab = data.get("define", {})
    if not isinstance(def_tab, dict):
        raise ConfigError(f"define = {def_tab!r} is invalid: must be a table of [define.<name>] tables")
    for name in def_tab:
        if name in scenario_cases or name in mb_tab:
            raise ConfigError(f"define.{name}: the name is already a case of the base scenario or of [model_based]")
    defined = tuple(_define(tomllib.loads(scenario_text), sc, name, tab, pin) for name, tab in def_tab.items())
    available = tuple(scenario_cases + [m.name for m in model_based] + [n for n, _ in defined])
    _check_size(kind, n, axes, available)
    chosen = cases if cases is not None else data.get("cases", list(available))
    if isinstance(chosen, str):
        chosen = [c for c in chosen.split(",") if c]
    if not isinstance(chosen, list | tuple) or not chosen or not all(isinstance(c, str) for c in chosen):
        raise ConfigError(f"cases = {chosen!r} is invalid: must be a non-empty list of case names from {list(available)}")
    bad = [c for c in chosen if c not in available]
    if bad:
        raise ConfigError(f"cases: {bad} not defined; available: {list(available)}")

    rule = data.get("on_invariant", "clip")
    if rule not in ON_INVARIANT:
        raise ConfigError(f"on_invariant = {rule!r} is invalid: must be one of {list(ON_INVARIANT)}")
    traj = data.get("trajectories", [])
    if not isinstance(traj, list) or any(isinstance(t, bool) or not isinstance(t, int) or t < 0 for t in traj):
        raise ConfigError(f"trajectories = {traj!r} is invalid: must be a list of sample ids (integers >= 0)")
    summary = data.get("summary", {"kind": "table"})
    if isinstance(summary, str):
        summary = {"kind": summary}
    if not isinstance(summary, dict) or not isinstance(summary.get("kind", "table"), str):
        raise ConfigError(f"summary = {summary!r} is invalid: must be a table with kind = \"<summariser>\"")
    summary = {"kind": "table", **summary}
    from .summaries import check_summary  # the summarisers validate their own options

    check_summary(summary, available)
    name = data.get("name", "sweep")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"name = {name!r} is invalid: must be a non-empty string")
    return SweepSpec(name=name, description=str(data.get("description", "")), scenario=scenario_ref,
                     scenario_text=scenario_text, cases=tuple(dict.fromkeys(chosen)), available=available, axes=axes,
                     design=kind, draws=n, seed=s, model_based=model_based, defined=defined, pin_nominal=pin, on_invariant=rule,
                     trajectories=tuple(traj), summary=summary, source=text)
