"""A path that needs a missing extra ends with one line naming the extra and its install command,
exit 2, before any work starts (issue 22). The extras are installed here, so their absence is
simulated by hiding their modules from ``importlib.util.find_spec``, the only check `require`
makes; CI's core-install job (.ci/run) checks the real thing in a venv without extras."""

import importlib.util

import pytest

from frictionlab import cli, extras
from sweep_support import write_spec


@pytest.fixture
def hide(monkeypatch):
    real = importlib.util.find_spec

    def hide_modules(*names):
        monkeypatch.setattr(importlib.util, "find_spec",
                            lambda name, *a, **k: None if name.split(".")[0] in names else real(name, *a, **k))
    return hide_modules


def _one_line_error(capsys, argv, extra):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"pip install 'frictionlab[{extra}]'" in err
    return err


def test_scheduler_without_dask_names_the_extra_and_writes_nothing(hide, capsys, tmp_path):
    hide("distributed")
    spec = write_spec(tmp_path, draws=2, cases=("pd_true",))
    out = tmp_path / "sw"
    err = _one_line_error(capsys, ["sweep", str(spec), "--out", str(out), "--scheduler", "tcp://127.0.0.1:1"], "dask")
    assert "--scheduler" in err and "'distributed'" in err
    assert not out.exists()  # checked before the store is opened


def test_saltelli_design_without_salib_names_the_extra(hide, capsys, tmp_path):
    hide("SALib")
    out = tmp_path / "sens"
    err = _one_line_error(capsys, ["sweep", "sensitivity", "--out", str(out), "--draws", "2"], "sobol")
    assert "saltelli" in err
    assert not out.exists()


def test_require_passes_when_installed():
    for extra in extras.EXTRAS:
        extras.require(extra, "test")  # the test extra installs every runtime extra


def test_every_extra_module_is_declared_in_pyproject():
    """The names `require` prints must be extras pip can install."""
    import tomllib
    from pathlib import Path

    project = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]
    declared = project["optional-dependencies"]
    assert set(extras.EXTRAS) <= set(declared)
    for dep in ("scipy", "pandas", "pyarrow", "tqdm"):  # the core set of issue 22
        assert any(d.startswith(dep) for d in project["dependencies"]), dep
