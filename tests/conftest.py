"""Shared test configuration.

Hypothesis profiles: "ci", the default (``.ci/run`` sets no variable), is derandomized so that a
failure reproduces on every run and CI never turns red on a new random draw; "dev"
(``HYPOTHESIS_PROFILE=dev``) explores new examples each run. Both have ``deadline=None``: the properties
build CasADi integrators, whose first call is slow and whose timing says nothing about correctness.
"""

import os

import matplotlib
import pytest
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")

settings.register_profile("ci", derandomize=True, deadline=None, max_examples=25, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", deadline=None, max_examples=25,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def shared_scope(default: str):
    """A fixture scope: ``default``, or "function" under mutmut (MUTANT_UNDER_TEST set), which
    credits a fixture's calls only to the first test that sets it up; per test, every test that
    uses the fixture is run against the mutants of what it calls."""
    return lambda fixture_name, config: "function" if os.environ.get("MUTANT_UNDER_TEST") else default


def skip_in_mutmut_worker(what: str) -> None:
    """Skip under mutmut's forked workers (MUTANT_UNDER_TEST set): an in-process Dask cluster
    started there hung (seen with py-spy: ``as_completed`` waiting forever), and mutmut counts
    the hang as a kill by timeout, which would credit the test with mutants it never judged."""
    if os.environ.get("MUTANT_UNDER_TEST"):
        pytest.skip(f"{what}: an in-process Dask cluster hangs in mutmut's forked workers")


class Stopped(Exception):
    """Raised by ``stop_at``'s stand-in with the (args, kwargs) it was called with."""


def stop_at(monkeypatch, owner, name: str) -> None:
    """Replace ``owner.name`` by a stand-in that raises ``Stopped(args, kwargs)``: a test reads
    what a call hands on, and nothing after that call runs (no pool, no compile)."""
    def stop(*a, **k):
        raise Stopped(a, k)

    monkeypatch.setattr(owner, name, stop)


@pytest.fixture(scope=shared_scope("session"))
def paper():
    """The shipped ``paper`` preset, parsed once per session."""
    from frictionlab import scenario

    return scenario.load("paper")


@pytest.fixture(autouse=True)
def _fresh_caches_under_mutation_testing():
    """Under mutmut (which sets MUTANT_UNDER_TEST) every test starts with empty frictionlab caches.

    The parametric loop is built once per structure and process (functools caches). mutmut maps
    tests to the functions they call in one process and forks mutants from it: with the caches
    kept, only the first test of a structure would be seen calling the physics, and a mutant of
    it would run against a loop built from the original code. Outside mutation testing the
    caches are kept (they are what makes the suite fast)."""
    if os.environ.get("MUTANT_UNDER_TEST"):
        import sys

        for name, module in list(sys.modules.items()):
            if name.startswith("frictionlab") and module is not None:
                for attr in list(vars(module).values()):
                    if callable(getattr(attr, "cache_clear", None)):
                        attr.cache_clear()
    yield
