"""Write a tuned scenario: the input scenario's TOML with the tuned gains set, as a complete file
that ``simulate``, ``sweep``, ``bound`` and ``codegen`` read unchanged.

When the tuned observer or controller table is shared with other cases, the tuned values go
into a copy ``<key>_tuned`` that only the tuned case points to, so every other case of the file
still runs with the gains it had.
"""

import copy
import json
import math
import tomllib

from .. import scenario as scen


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if math.isnan(v):
            return "nan"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def dumps(data: dict, header: str = "") -> str:
    """TOML text of a scenario dict (scalars, tables, one level of sub-tables, arrays of tables)."""
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    scalars = {k: v for k, v in data.items() if not isinstance(v, (dict, list)) or
               (isinstance(v, list) and not any(isinstance(x, dict) for x in v))}
    lines += [f"{k} = {_value(v)}" for k, v in scalars.items()]
    for k, v in data.items():
        if isinstance(v, dict):
            flat = {kk: vv for kk, vv in v.items() if not isinstance(vv, dict)}
            subs = {kk: vv for kk, vv in v.items() if isinstance(vv, dict)}
            if flat or not subs:
                lines += ["", f"[{k}]"] + [f"{kk} = {_value(vv)}" for kk, vv in flat.items()]
            for kk, vv in subs.items():
                lines += ["", f"[{k}.{kk}]"] + [f"{a} = {_value(b)}" for a, b in vv.items()]
    for k, v in data.items():
        if isinstance(v, list) and any(isinstance(x, dict) for x in v):
            for item in v:
                lines += ["", f"[[{k}]]"] + [f"{a} = {_value(b)}" for a, b in item.items()]
    return "\n".join(lines) + "\n"


def tuned_toml(source: str, case_name: str, values: dict, header: str = "") -> str:
    """The scenario ``source`` with ``values`` ({dotted path: number}) set for ``case_name``.

    The result is parsed back before it is returned, so an invalid value fails here."""
    data = copy.deepcopy(tomllib.loads(source))
    cases = data["cases"]
    case = next(c for c in cases if c.get("name") == case_name)
    for table, ref in (("observers", "observer"), ("controllers", "controller")):
        mine = {p.split(".")[2]: v for p, v in values.items() if p.split(".")[0] == table}
        if not mine:
            continue
        key = case[ref]
        shared = any(c is not case and c.get(ref) == key for c in cases)
        if shared:
            new_key = _fresh(data[table], f"{key}_tuned")
            data[table][new_key] = copy.deepcopy(data[table][key])
            case[ref] = key = new_key
        data[table][key].update({f: float(v) for f, v in mine.items()})
    text = dumps(data, header)
    scen.parse(text)
    return text


def _fresh(tables: dict, name: str) -> str:
    k, out = 1, name
    while out in tables:
        k += 1
        out = f"{name}{k}"
    return out
