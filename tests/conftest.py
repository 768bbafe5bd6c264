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


@pytest.fixture(scope="session")
def paper():
    """The shipped ``paper`` preset, parsed once per session."""
    from frictionlab import scenario

    return scenario.load("paper")
