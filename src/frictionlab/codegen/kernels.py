"""The CasADi functions that become C kernels, and their post-processing for strict C99.

Kernels (symbols ``<prefix>_<role>_kernel``, CasADi's calling convention, private to the generated
folder): ``<prefix>_observer_kernel(xhat, y, u, p) -> xhat_next`` (forward-Euler ESO, p ordered as
``sampled.EULER_PARAM_NAMES``) and ``<prefix>_control_kernel(ref, est, p) -> u`` (the PD/NPD law then
the saturation, p = ``controllers.pd.PARAM_NAMES`` + u_max).
"""

import re

import casadi as ca

from ..controllers.pd import PARAM_NAMES as CONTROL_PARAM_NAMES
from ..controllers.pd import control_law
from ..sampled.discrete import EULER_PARAM_NAMES, euler_step

#: Parameters of the generated control kernel, in order.
CONTROL_KERNEL_PARAMS = (*CONTROL_PARAM_NAMES, "u_max")
OBSERVER_KERNEL_PARAMS = EULER_PARAM_NAMES


def observer_kernel(prefix: str) -> ca.Function:
    """``<prefix>_observer_kernel(xhat, y, u, p) -> xhat_next``: one Euler ESO update."""
    xhat, y, u = ca.SX.sym("xhat", 3), ca.SX.sym("y"), ca.SX.sym("u")
    p = ca.SX.sym("p", len(OBSERVER_KERNEL_PARAMS))
    return ca.Function(f"{prefix}_observer_kernel", [xhat, y, u, p], [euler_step(xhat, y, u, p)],
                       ["xhat", "y", "u", "p"], ["xhat_next"])


def control_kernel(prefix: str) -> ca.Function:
    """``<prefix>_control_kernel(ref, est, p) -> u``: saturated PD/NPD torque, p[-1] = u_max."""
    ref, est = ca.SX.sym("ref", 3), ca.SX.sym("est", 3)
    p = ca.SX.sym("p", len(CONTROL_KERNEL_PARAMS))
    u = control_law(ref, est, p[:-1])
    u_max = p[-1]
    return ca.Function(f"{prefix}_control_kernel", [ref, est, p], [ca.fmin(ca.fmax(u, -u_max), u_max)],
                       ["ref", "est", "p"], ["u"])


_DEF = re.compile(r"^((?:CASADI_SYMBOL_EXPORT |static )?[A-Za-z_][\w \*]*?\b\w+)\(([^()]*)\) ?\{", re.M)


def silence_unused_parameters(source: str) -> str:
    """Insert ``(void)name;`` for every parameter of every function definition.

    CasADi's generated functions take (arg, res, iw, w, mem) whether or not they use them, which
    ``-Wall -Wextra -Werror`` rejects; a cast to void is the standard C idiom and changes no code.
    """
    def fix(m):
        params = m.group(2).strip()
        names = [] if params in ("", "void") else [re.findall(r"\w+", q)[-1] for q in params.split(",")]
        return m.group(0) + "".join(f" (void){n};" for n in names)

    return _DEF.sub(fix, source)


def generate_kernels(prefix: str, folder, functions=None) -> tuple[str, str, dict]:
    """Write ``<prefix>_kernels.c/.h`` into ``folder`` with ``functions`` (default: the ESO's and the
    PD/NPD's kernels); return their names and the work sizes of the first two."""
    obs, ctl = functions[:2] if functions else (observer_kernel(prefix), control_kernel(prefix))
    name = f"{prefix}_kernels"
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": "double", "casadi_int": "long",
                                         "prefix": f"{prefix}_", "indent": 2, "verbose": False})
    for f in functions or (obs, ctl):
        cg.add(f)
    cg.generate(str(folder) + "/")
    cpath = folder / f"{name}.c"
    cpath.write_text(silence_unused_parameters(cpath.read_text()))
    sizes = {}
    for role, f in (("OBS", obs), ("CTL", ctl)):
        sizes[role] = {"arg": f.sz_arg(), "res": f.sz_res(), "iw": f.sz_iw(), "w": f.sz_w()}
    return f"{name}.c", f"{name}.h", sizes
