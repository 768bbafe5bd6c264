"""frictionlab: friction compensation in servo drives with extended-state disturbance observers.

The paper's one-mass LuGre servo, its linear and Han-type nonlinear observers and PD/NPD
controllers as CasADi symbolic models integrated by CVODES.
"""

from .controllers import NPD, PD
from .errors import ConfigError, IntegrationError
from .integrate import Horizon, Tolerances
from .loop import Case, SimResult, simulate
from .model import LuGre, PaperReference, Plant
from .observers import ESO

__version__ = "0.1.0"
__all__ = ["NPD", "PD", "ConfigError", "IntegrationError", "Horizon", "Tolerances", "Case", "SimResult",
           "simulate", "LuGre", "PaperReference", "Plant", "ESO", "__version__"]
