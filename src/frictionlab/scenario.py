"""Scenarios: TOML files describing plant, friction, observers, controllers, reference, horizon,
tolerances and the cases to run. Presets ship in ``frictionlab/presets``.

Every key is checked: an unknown key, a wrong type or an invalid value raises ConfigError naming
the key, the value and what is allowed.
"""

import dataclasses
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from ._validate import check_table
from .compensators.registry import controller_kind, kind_name, observer_kind
from .errors import ConfigError
from .integrate import Horizon, Tolerances, fixed_steps
from .loop.closed import Case
from .model.actuator import Actuator
from .model.friction import LuGre
from .model.plant import Plant
from .model.reference import Expression, PaperReference, Reference, Sine, Step, check_finite
from .sampled.discrete import check_ts
from .sampled.loop import check_noise_std, encoder_step
from .sampled.plant_step import substeps

REFERENCE_KINDS = {"paper": PaperReference, "step": Step, "sine": Sine, "expression": Expression}
OBSERVER_DISCRETISATIONS = ("euler", "zoh")
TOP_KEYS = ("name", "description", "plant", "friction", "reference", "horizon", "tolerances",
            "actuator", "sampling", "observers", "controllers", "cases")


@dataclass(frozen=True)
class Sampling:
    """Sampled-data loop settings: Ts [s]; observer discretisation ("euler" | "zoh", zoh for a = 1
    only); delay: one-sample computation delay; encoder_counts per revolution (None: ideal
    sensor); noise_std: position noise [rad]; seed for the noise."""

    Ts: float = 1e-4
    discretisation: str = "euler"
    delay: bool = False
    encoder_counts: int | None = None
    noise_std: float = 0.0
    seed: int = 0

    def __post_init__(self):
        # The same checks guard simulate_sampled's keyword arguments: one rule, one message.
        check_ts(self.Ts)
        substeps(self.Ts)
        encoder_step(self.encoder_counts)
        check_noise_std(self.noise_std)
        if self.discretisation not in OBSERVER_DISCRETISATIONS:
            raise ConfigError(f"sampling.discretisation = {self.discretisation!r} is invalid: "
                              f"must be one of {list(OBSERVER_DISCRETISATIONS)}")
        if not isinstance(self.delay, bool):
            raise ConfigError(f"sampling.delay = {self.delay!r} is invalid: must be true or false")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"sampling.seed = {self.seed!r} is invalid: must be an integer >= 0")


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    plant: Plant
    reference: Reference
    horizon: Horizon
    tolerances: Tolerances
    actuator: Actuator
    observers: dict
    controllers: dict
    cases: tuple
    sampling: Sampling | None = None
    source: str = field(default="", repr=False)

    def case(self, name: str) -> Case:
        for c in self.cases:
            if c.name == name:
                return c
        raise ConfigError(f"case = {name!r} is not in scenario {self.name!r}; "
                          f"available: {', '.join(c.name for c in self.cases)}")


def preset_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("frictionlab.presets").iterdir() if p.name.endswith(".toml"))


def preset_text(name: str) -> str:
    if name not in preset_names():
        raise ConfigError(f"scenario = {name!r} is not a preset; presets: {', '.join(preset_names())} "
                          f"(or give the path of a .toml file)")
    return resources.files("frictionlab.presets").joinpath(f"{name}.toml").read_text()


def load(spec: str | Path) -> Scenario:
    """Load a preset by name or a scenario TOML file by path."""
    path = Path(spec)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ConfigError(f"scenario = {str(spec)!r}: no such file")
        text = path.read_text()
    else:
        text = preset_text(str(spec))
    return parse(text)


def _table(data: dict, key: str, where: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"{where}{key} = {value!r} is invalid: must be a table")
    return value


def _build(cls, values: dict, where: str, *, defaults: dict | None = None, skip=(), also=()):
    names = [f.name for f in dataclasses.fields(cls) if f.name not in skip]
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {[*also, *names]}")
    kwargs = {**(defaults or {}), **values}
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _within(where: str, check, *args) -> None:
    """``check(*args)``, its ConfigError prefixed with the table it concerns."""
    try:
        check(*args)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def plant_defaults(plant: Plant) -> dict:
    """Values a kind's field takes from the plant when its table leaves it out: the inertia m and
    the LuGre fields (a kind that knows the friction model, e.g. "lugre", knows the scenario's)."""
    return {"m": plant.m, **{f.name: getattr(plant.friction, f.name) for f in dataclasses.fields(plant.friction)}}


def table_kind(resolve, default: str, root: str, key: str, tab: dict):
    """The kind class of table ``[root.key]`` (its ``kind``, else ``default``)."""
    return resolve(tab.get("kind", default), f"[{root}.{key}]")


def _kind_table(resolve, default: str, root: str, key: str, tab, shared: dict, *, skip=()):
    tab = dict(_table({key: tab}, key, f"{root}."))
    cls = table_kind(resolve, default, root, key, tab)
    tab.pop("kind", None)
    fields = {f.name for f in dataclasses.fields(cls)}
    return _build(cls, tab, f"[{root}.{key}]", defaults={k: v for k, v in shared.items() if k in fields},
                  skip=tuple(k for k in skip if k in fields), also=("kind",))


def parse(text: str) -> Scenario:
    """Parse scenario TOML text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"scenario TOML is malformed: {exc}") from None
    return parse_data(data, source=text)


def parse_data(data: dict, *, source: str = "") -> Scenario:
    """Validate scenario data (a parsed TOML table, e.g. with a sweep's draw applied to it)."""
    unknown = sorted(set(data) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(f"scenario: unknown key(s) {unknown}; allowed: {list(TOP_KEYS)}")
    name = data.get("name", "custom")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"name = {name!r} is invalid: must be a non-empty string")
    description = data.get("description", "")

    friction = _build(LuGre, _table(data, "friction", ""), "[friction]")
    plant = _build(Plant, _table(data, "plant", ""), "[plant]", defaults={"friction": friction}, skip=("friction",))
    ref_tab = dict(_table(data, "reference", ""))
    kind = ref_tab.pop("kind", "paper")
    if kind not in REFERENCE_KINDS:
        raise ConfigError(f"[reference] kind = {kind!r} is invalid: must be one of {list(REFERENCE_KINDS)}")
    if kind == "expression" and "expression" in ref_tab:
        ref_tab["text"] = ref_tab.pop("expression")
    reference = _build(REFERENCE_KINDS[kind], ref_tab, f"[reference] (kind = {kind!r})")
    horizon = _build(Horizon, _table(data, "horizon", ""), "[horizon]")
    if isinstance(reference, Expression):   # the fixed kinds are finite by their parameters' checks
        _within(f"[reference] (kind = {kind!r})", check_finite, reference, horizon.t_end)
    tolerances = _build(Tolerances, _table(data, "tolerances", ""), "[tolerances]")
    if tolerances.method == "fixed":   # its step count on the horizon, before anything is built
        _within("[tolerances]", fixed_steps, horizon.grid(), tolerances.fixed_step)
    actuator = _build(Actuator, _table(data, "actuator", ""), "[actuator]")
    sampling = _build(Sampling, data["sampling"], "[sampling]") if "sampling" in data else None

    shared = plant_defaults(plant)
    observers = {}
    for key, tab in _table(data, "observers", "").items():
        observers[key] = _kind_table(observer_kind, "eso", "observers", key, tab, shared)
    controllers = {}
    for key, tab in _table(data, "controllers", "").items():
        controllers[key] = _kind_table(controller_kind, "pd", "controllers", key, tab, shared, skip=("rejection",))

    raw_cases = data.get("cases", [])
    if not isinstance(raw_cases, list) or not raw_cases:
        raise ConfigError("cases: a scenario needs at least one [[cases]] entry")
    cases, seen = [], set()
    allowed = ["name", "controller", "observer", "rejection"]
    for i, c in enumerate(raw_cases):
        where = f"[[cases]] #{i + 1}"
        check_table(where, c, allowed)
        cname = c.get("name")
        if not isinstance(cname, str) or not cname or cname in seen:
            raise ConfigError(f"{where}: name = {cname!r} is invalid: must be a unique non-empty string")
        seen.add(cname)
        ctrl = c.get("controller")
        if ctrl not in controllers:
            raise ConfigError(f"case {cname!r}: controller = {ctrl!r} is invalid: must be one of {sorted(controllers)}")
        obs = c.get("observer", "none")
        if obs != "none" and obs not in observers:
            raise ConfigError(f"case {cname!r}: observer = {obs!r} is invalid: must be \"none\" or one of {sorted(observers)}")
        rej = c.get("rejection", False)
        if not isinstance(rej, bool):
            raise ConfigError(f"case {cname!r}: rejection = {rej!r} is invalid: must be true or false")
        controller = controllers[ctrl]
        if "rejection" in {f.name for f in dataclasses.fields(controller)}:
            controller = dataclasses.replace(controller, rejection=rej)
        elif rej:
            raise ConfigError(f"case {cname!r}: rejection = true is invalid: controller {ctrl!r} "
                              f"(kind {kind_name(controller)!r}) has no rejection term")
        cases.append(Case(cname, controller, None if obs == "none" else observers[obs]))
    return Scenario(name=name, description=description, plant=plant, reference=reference, horizon=horizon,
                    tolerances=tolerances, actuator=actuator, observers=observers, controllers=controllers,
                    cases=tuple(cases), sampling=sampling, source=source)
