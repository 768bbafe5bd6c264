"""Stage 5, summarise: reads the stored table and the manifest, never re-runs.

Summarisers are pluggable per preset: the spec's ``[summary] kind`` names one of SUMMARIES, a
module with ``OPTIONS`` (allowed keys with defaults) and ``summarise(table, spec, out, options)
-> Path`` (writes ``out/summary.md`` and its figures, returns the summary's path). A new preset
registers its module here.
"""

import importlib
from pathlib import Path

from ....errors import ConfigError
from ..store import read_manifest
from ..table import read

SUMMARIES = {"table": "frictionlab.studies.sweep.summaries.generic",
             "robustness": "frictionlab.studies.sweep.summaries.robustness",
             "sensitivity": "frictionlab.studies.sweep.summaries.sensitivity"}


def _module(kind: str):
    if kind not in SUMMARIES:
        raise ConfigError(f"summary.kind = {kind!r} is invalid: must be one of {sorted(SUMMARIES)}")
    return importlib.import_module(SUMMARIES[kind])


def options(summary: dict) -> dict:
    mod = _module(summary["kind"])
    opts = {k: v for k, v in summary.items() if k != "kind"}
    unknown = sorted(set(opts) - set(mod.OPTIONS))
    if unknown:
        raise ConfigError(f"summary: unknown key(s) {unknown} for kind = {summary['kind']!r}; "
                          f"allowed: {sorted(mod.OPTIONS)}")
    return {**mod.OPTIONS, **opts}


def check_summary(summary: dict, cases) -> None:
    """Validate a spec's [summary] table against the cases the spec defines."""
    opts = options(summary)
    check = getattr(_module(summary["kind"]), "check", None)
    if check is not None:
        check(opts, list(cases))


def summarise(out: str | Path) -> Path:
    """Write ``out/summary.md`` (and figures) from what ``out`` holds; returns its path."""
    manifest = read_manifest(Path(out))
    spec = manifest["spec"]
    table = read(out)
    spec = {**spec, "cases": [c for c in spec["available"] if c in set(table["case"])] if len(table) else []}
    table = read(out, cases=spec["cases"])
    return _module(spec["summary"]["kind"]).summarise(table, spec, Path(out), options(spec["summary"]))
