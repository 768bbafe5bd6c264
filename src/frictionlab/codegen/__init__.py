"""C code generation of the observer and controller, and serialised CasADi functions."""

from .generate import API_VERSION, c_prefix, export_casadi, generate
from .kernels import CONTROL_KERNEL_PARAMS, OBSERVER_KERNEL_PARAMS, control_kernel, observer_kernel

__all__ = ["API_VERSION", "c_prefix", "export_casadi", "generate", "CONTROL_KERNEL_PARAMS",
           "OBSERVER_KERNEL_PARAMS", "control_kernel", "observer_kernel"]
