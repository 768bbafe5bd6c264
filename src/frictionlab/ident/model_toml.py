"""The identified model as a scenario TOML: [plant] and [friction] from the estimates (95 %
intervals as comments), everything else from a base scenario (the paper preset by default).

The text is parsed by ``scenario.parse`` before it is written, and written atomically, so what
lands at --out is a scenario every command accepts, or nothing.
"""

import re

from .. import scenario as scen
from ..files import atomic_write
from .params import PARAM_NAMES, UNITS

_HEADER = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_.]+)\s*\]?\]\s*(#.*)?$")


def _drop_tables(text: str, names: set) -> tuple[list, list]:
    """Top-level lines (before any table) and the table blocks not in ``names``."""
    top, blocks, cur, skip = [], [], None, False
    for line in text.splitlines():
        m = _HEADER.match(line)
        if m:
            skip = m.group(1) in names
            cur = [] if not skip else None
            if cur is not None:
                blocks.append(cur)
        if m is None and cur is None and not skip:
            top.append(line)
            continue
        if cur is not None:
            cur.append(line)
    return top, blocks


def _fmt(v) -> str:
    return "unbounded" if v is None else f"{v:.6g}"


def model_text(estimate: dict, *, base: str = "paper", source: str = "", notes=()) -> str:
    """Scenario text with the identified plant and friction; ``estimate`` as from uncertainty()."""
    sc = scen.load(base)
    top, blocks = _drop_tables(sc.source, {"plant", "friction"})
    top = [ln for ln in top if not re.match(r"^\s*(name|description)\s*=", ln) and not ln.startswith("#")]
    lines = [f"# Identified by frictionlab identify from {source or 'logs'}; base scenario {base!r} for the rest.",
             "# Each value: estimate, then its 95 % interval (Student t on s^2 (J^T J)^-1); 'not identifiable'",
             "# marks a value the data do not pin (kept at the fit's value: replace it if you know better)."]
    lines += [f"# note: {n}" for n in notes]
    lines += ['name = "identified"', f'description = "LuGre axis identified from {source or "logs"}"']
    lines += [ln for ln in top if ln.strip()]
    lines.append("")
    for table, names in (("plant", ("m",)), ("friction", PARAM_NAMES[1:])):
        lines.append(f"[{table}]")
        for n in names:
            e = estimate[n]
            if e.get("fixed"):
                c = "fixed (--fix)"
            elif e["identifiable"]:
                c = f"95 % CI [{_fmt(e['ci95_low'])}, {_fmt(e['ci95_high'])}]"
            else:
                c = "not identifiable: 95 % CI unbounded"
            lines.append(f"{n} = {e['estimate']!r}    # [{UNITS[n]}] {c}")
        lines.append("")
    for b in blocks:
        lines += b
    text = "\n".join(lines).rstrip() + "\n"
    scen.parse(text)    # raises ConfigError if the result is not a valid scenario
    return text


def write_model(path, estimate: dict, **kw) -> str:
    text = model_text(estimate, **kw)
    atomic_write(path, text)
    return text
