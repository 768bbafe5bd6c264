"""Observer and controller kinds by name, and a user's own kind by import path.

A kind is named in a scenario TOML (``[observers.NAME] kind = "eso"``) by its registered name or
by an import path ``"package.module:Class"``. The tables below map each shipped name to where its
class lives; the module is imported only when the name is first looked up, so a baseline module
that does not exist (yet) makes its name unknown, never an import error at start-up. A class
passed through the Python API, or added with ``register_observer``/``register_controller``, needs
no table entry.

Adding a shipped kind: one entry in OBSERVER_TABLE or CONTROLLER_TABLE.
"""

import dataclasses
import importlib

from ..errors import ConfigError
from .base import CONTROLLER_MEMBERS, OBSERVER_MEMBERS, ControllerKind, ObserverKind

#: Shipped observer kinds: name -> "module:Class".
OBSERVER_TABLE = {
    "eso": "frictionlab.observers.eso:ESO",
    "none": "frictionlab.observers.true_states:TrueStates",
    "lugre": "frictionlab.observers.lugre_known:LuGreKnown",
    "dob": "frictionlab.compensators.dob:DOB",
    "ladrc": "frictionlab.compensators.ladrc:LADRC",
    "smo": "frictionlab.compensators.smo:SuperTwisting",
    "feedforward": "frictionlab.compensators.feedforward:StribeckFeedforward",
}
#: Shipped controller kinds: name -> "module:Class".
CONTROLLER_TABLE = {
    "pd": "frictionlab.controllers.pd:PD",
    "npd": "frictionlab.controllers.pd:NPD",
    "pid": "frictionlab.compensators.feedforward:PID",
    "ladrc": "frictionlab.compensators.ladrc:LADRCController",
}
#: Kinds registered in this process (by ``register_*`` or resolved from a table): name -> class.
OBSERVER_KINDS: dict = {}
CONTROLLER_KINDS: dict = {}

_ROLES = {
    "observer": (OBSERVER_KINDS, OBSERVER_TABLE, OBSERVER_MEMBERS, ObserverKind),
    "controller": (CONTROLLER_KINDS, CONTROLLER_TABLE, CONTROLLER_MEMBERS, ControllerKind),
}


def _a(role: str) -> str:
    return f"an {role}" if role == "observer" else f"a {role}"


def check_kind_class(cls, role: str, where: str):
    """``cls`` as a usable kind class of ``role``; ConfigError naming ``where`` and what is missing."""
    members = _ROLES[role][2]
    if not isinstance(cls, type):
        raise ConfigError(f"{where}: {cls!r} is not a class; {_a(role)} kind is a frozen dataclass "
                          f"subclassing frictionlab.compensators.base.{_ROLES[role][3].__name__}")
    missing = [m for m in members if not hasattr(cls, m)]
    if not dataclasses.is_dataclass(cls):
        missing.append("dataclass fields (decorate it with @dataclass(frozen=True))")
    if missing:
        raise ConfigError(f"{where}: class {cls.__module__}.{cls.__qualname__} is not {_a(role)} kind: "
                          f"it lacks {', '.join(missing)} (required: {list(members)})")
    return cls


def _register(cls, role: str, name: str | None):
    kinds = _ROLES[role][0]
    check_kind_class(cls, role, f"register_{role}({cls!r})")
    key = name or getattr(cls, "kind", "") or cls.__name__.lower()
    if not isinstance(key, str) or not key:
        raise ConfigError(f"register_{role}: {cls.__qualname__} needs a name (its class attribute kind is empty)")
    kinds[key] = cls
    return cls


def register_observer(cls, name: str | None = None):
    """Register an observer kind class under ``name`` (default: its ``kind``); usable as a decorator
    (a decorator with a name: ``functools.partial(register_observer, name="mine")``)."""
    return _register(cls, "observer", name)


def register_controller(cls, name: str | None = None):
    """Register a controller kind class under ``name`` (default: its ``kind``); usable as a decorator."""
    return _register(cls, "controller", name)


def _import(path: str, role: str, where: str):
    module, _, attr = path.partition(":")
    if not module or not attr:
        raise ConfigError(f"{where}: kind = {path!r} is invalid: an import path is \"package.module:Class\"")
    try:
        mod = importlib.import_module(module)
    except Exception as exc:   # a user's module may fail in any way: report it, do not crash
        raise ConfigError(f"{where}: kind = {path!r} does not import: {type(exc).__name__}: {exc}") from None
    try:
        cls = getattr(mod, attr)
    except AttributeError:
        raise ConfigError(f"{where}: kind = {path!r} does not import: module {module!r} has no {attr!r}") from None
    return check_kind_class(cls, role, f"{where} (kind = {path!r})")


def known(role: str) -> list[str]:
    """Every name a lookup of ``role`` can resolve now (registered, or a table entry whose module imports)."""
    kinds, table = _ROLES[role][:2]
    names = list(kinds)
    for name in table:
        if name not in kinds:
            try:
                if _resolve_table(name, role) is not None:
                    names.append(name)
            except ConfigError:
                continue
    return sorted(set(names))


def _resolve_table(name: str, role: str):
    """The class of a table entry, None when its module is not installed; a module that is
    there but fails to import is a ConfigError saying why."""
    kinds, table = _ROLES[role][:2]
    path = table[name]
    module = path.partition(":")[0]
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and module.startswith(exc.name):
            return None
    except Exception:
        pass   # _import below reports it
    cls = _import(path, role, f"{role} kind {name!r}")
    kinds[name] = cls
    return cls


def _kind(spec, role: str, where: str):
    kinds, table = _ROLES[role][:2]
    if isinstance(spec, type):
        return check_kind_class(spec, role, where)
    if not isinstance(spec, str) or not spec:
        raise ConfigError(f"{where}: kind = {spec!r} is invalid: must be a kind name or \"package.module:Class\"")
    if ":" in spec:
        return _import(spec, role, where)
    if spec in kinds:
        return kinds[spec]
    if spec in table:
        cls = _resolve_table(spec, role)
        if cls is not None:
            return cls
    raise ConfigError(f"{where}: kind = {spec!r} is not a known {role} kind; known: {known(role)} "
                      f"(or an import path \"package.module:Class\")")


def observer_kind(spec, where: str = "observer"):
    """The observer kind class named by ``spec``: a registered name, "package.module:Class", or a class."""
    return _kind(spec, "observer", where)


def controller_kind(spec, where: str = "controller"):
    """The controller kind class named by ``spec``: a registered name, "package.module:Class", or a class."""
    return _kind(spec, "controller", where)


def kind_name(obj) -> str:
    """The name a kind instance or class is known by: its table/registry name, else its import path."""
    cls = obj if isinstance(obj, type) else type(obj)
    for kinds in (OBSERVER_KINDS, CONTROLLER_KINDS):
        for name, c in kinds.items():
            if c is cls:
                return name
    for table in (OBSERVER_TABLE, CONTROLLER_TABLE):
        for name, path in table.items():
            if path == f"{cls.__module__}:{cls.__qualname__}":
                return name
    return f"{cls.__module__}:{cls.__qualname__}"


def from_vector(cls, p, where: str = ""):
    """An instance of kind ``cls`` from a parameter vector ordered as ``cls.param_names()``;
    ConfigError when the length is wrong."""
    names = cls.param_names()
    values = list(p)
    if len(values) != len(names):
        raise ConfigError(f"{where or cls.__name__}: {len(values)} parameters given, {cls.__name__} takes "
                          f"{len(names)}: {list(names)}")
    kw = {}
    for f in dataclasses.fields(cls):
        if f.name in names:
            v = values[names.index(f.name)]
            kw[f.name] = bool(v) if isinstance(f.default, bool) else float(v)
    return cls(**kw)
