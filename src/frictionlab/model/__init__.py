"""Plant, friction laws and reference trajectories."""

from .friction import LuGre, lugre, lugre_function, static_friction, stribeck
from .plant import STATE_NAMES, Plant, plant_function, plant_ode, plant_rhs
from .reference import Expression, PaperReference, Reference, Sine, Step, derivatives, reference_function

__all__ = ["LuGre", "lugre", "lugre_function", "static_friction", "stribeck", "STATE_NAMES", "Plant",
           "plant_function", "plant_ode", "plant_rhs", "Expression", "PaperReference", "Reference", "Sine",
           "Step", "derivatives", "reference_function"]
