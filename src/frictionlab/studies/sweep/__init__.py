"""Sweeps and Monte Carlo studies: spec -> plan -> execute -> store -> summarise.

    from frictionlab.studies.sweep import sweep, summarise
    table = sweep("robustness", "out/rob", workers=2, draws=50)   # a pandas DataFrame
    summarise("out/rob")                                          # out/rob/summary.md

docs/sweep.md describes the spec format, the table and the executors. The names below import
lazily, so the ``frictionlab`` command starts without pandas, pyarrow or dask.
"""

import importlib

_WHERE = {"sweep": "engine", "plan": "planning", "SweepSpec": "spec", "load": "spec", "parse": "spec",
          "preset_names": "spec", "preset_text": "spec", "summarise": "summaries", "SweepTable": "table",
          "read": "table"}
__all__ = list(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
