"""System identification of the one-mass LuGre axis from logged (t, y, u) data.

Data flows one way: ``logs`` (read and validate CSV) → ``initial`` (the classical two-step
estimates) → ``fit`` (one output-error fit on encoder position by multiple shooting, Ipopt with a
Gauss-Newton Hessian) → ``uncertainty`` (covariance, intervals, identifiability) → ``model_toml``
(a scenario every command reads). ``experiments`` makes synthetic logs from a known plant.
"""

from .params import PARAM_NAMES, parse_fix
from .logs import Log, read_log, write_log

__all__ = ["PARAM_NAMES", "parse_fix", "Log", "read_log", "write_log"]
