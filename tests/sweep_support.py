"""Shared pieces of the sweep tests: a short base scenario and small specs written to a folder."""

import os
import re
import sys
from pathlib import Path

from frictionlab import scenario

SRC = Path(__file__).resolve().parents[1] / "src"


def env() -> dict:
    """Environment for subprocesses that must import this checkout's frictionlab."""
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
            "MPLBACKEND": "Agg"}


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "frictionlab.cli", *args]


def short_scenario(folder: Path, t_end: float = 1.5) -> Path:
    """The paper preset on a short horizon (the sweep tests need many cheap runs)."""
    text = re.sub(r"(?m)^t_end = 20\.0", f"t_end = {t_end}", scenario.preset_text("paper"))
    assert f"t_end = {t_end}" in text
    path = folder / "short.toml"
    path.write_text(text)
    return path


def write_spec(folder: Path, *, draws: int = 6, seed: int = 3, cases=("pd_true", "npd_nl_rej", "mb_nominal"),
               extra: str = "", axes: str | None = None, t_end: float = 1.5, design: str = "lhs") -> Path:
    base = short_scenario(folder, t_end)
    axes = axes if axes is not None else """
[[axes]]
path = "friction.Fc"
relative = [-0.5, 0.5]
[[axes]]
path = "friction.Fs"
relative = [-0.5, 0.5]
[[axes]]
path = "plant.m"
relative = [-0.2, 0.2]
"""
    text = f"""name = "tiny"
scenario = "{base.name}"
cases = {list(cases)!r}
{extra}
[design]
kind = "{design}"
draws = {draws}
seed = {seed}
{axes}
[model_based.mb_nominal]
parameters = "nominal"
[model_based.mb_true]
parameters = "true"
""".replace("'", '"')
    path = folder / "spec.toml"
    path.write_text(text)
    return path
