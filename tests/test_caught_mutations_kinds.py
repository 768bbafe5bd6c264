"""Tests written from the mutation runs of codegen/ (kinds) and studies/sweep/ on the code of
2026-12-18 (docs/mutation-2026-12-18.md): each kills a surviving mutant."""

import casadi as ca
import numpy as np
import pytest

from frictionlab.codegen.kinds import c_field, jury_margins
from frictionlab.errors import ConfigError


@pytest.mark.parametrize("n", [1, 2, 3])
def test_jury_margins_are_positive_iff_the_eigenvalues_are_inside_the_unit_circle(n):
    rng = np.random.default_rng(n)
    seen = set()
    for _ in range(400):
        A = rng.uniform(-1.2, 1.2, (n, n)) / np.sqrt(n)
        stable = bool(np.max(np.abs(np.linalg.eigvals(A))) < 1)
        margins = np.asarray(ca.evalf(ca.vertcat(*jury_margins(ca.DM(A))))).ravel()
        assert bool(np.all(margins > 0)) == stable, A
        seen.add(stable)
    assert seen == {True, False}           # both sides of the boundary were drawn


@pytest.mark.parametrize("name", ["double", "1k", "k-1", ""])
def test_c_field_rejects_keywords_and_non_identifiers(name):
    with pytest.raises(ConfigError, match="cannot be a C struct field"):
        c_field(name, "parameter")
    assert c_field("k_1", "parameter") == "k_1"
