"""Exceptions raised by frictionlab.

Every error says which field or scenario it concerns, the offending value and what is allowed,
so a user can fix the input without reading the source.

Exit statuses of the ``frictionlab`` command: 0 done; EXIT_ERROR (2) bad input or a failed
integration, one line on stderr; EXIT_ALL_FAILED (3) a sweep in which every run failed (its
table and summary are written); EXIT_DIVERGED (4) ``simulate``: a case diverged; EXIT_NOT_IMPROVED
(5) ``tune``: the tuned gains are not better than the scenario's on the objective, so ``--out``
was not written (``--force`` writes it).
"""

EXIT_ERROR = 2
EXIT_ALL_FAILED = 3
EXIT_DIVERGED = 4
EXIT_NOT_IMPROVED = 5


class ConfigError(ValueError):
    """An invalid parameter, scenario key or option value."""


class DataWarning(UserWarning):
    """Stored data found damaged or foreign and set aside (the command goes on without it)."""


class IntegrationError(RuntimeError):
    """CVODES (or another integrator) failed; carries the scenario/case and the failure time."""

    def __init__(self, message: str, *, case: str | None = None, time: float | None = None):
        super().__init__(message)
        self.case = case
        self.time = time


class OptimisationError(RuntimeError):
    """Ipopt did not converge; carries its return status and the iteration count reached."""

    def __init__(self, message: str, *, status: str, iterations: int):
        super().__init__(message)
        self.status = status
        self.iterations = iterations
