"""C code generation of the observer and controller (the ESO with PD/NPD by hand-written C, any
other CasADi-expressible kind by its own kernels: ``kinds``), and serialised CasADi functions."""

from .generate import API_VERSION, c_prefix, export_casadi, generate
from .kernels import CONTROL_KERNEL_PARAMS, OBSERVER_KERNEL_PARAMS, control_kernel, observer_kernel

__all__ = ["API_VERSION", "c_prefix", "export_casadi", "generate", "CONTROL_KERNEL_PARAMS",
           "OBSERVER_KERNEL_PARAMS", "control_kernel", "observer_kernel"]
