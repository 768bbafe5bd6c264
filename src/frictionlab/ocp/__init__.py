"""The optimal-control bound: the best tracking any controller could reach on the same plant with
full knowledge of its friction and of the future reference, under the same actuator limits
(Radau collocation, Ipopt/MUMPS, exact Hessian), verified by CVODES replays and a mesh check."""

from .ipopt import SolveError
from .problem import EPS_V, BoundOptions
from .result import BoundResult
from .solve import STARTS, bound, warm_resolve

__all__ = ["SolveError", "EPS_V", "BoundOptions", "BoundResult", "STARTS", "bound", "warm_resolve"]
