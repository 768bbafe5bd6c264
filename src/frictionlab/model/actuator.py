"""Actuator limits shared by the closed loops, the sampled loop and the optimal-control bound.

One model of each limit, used everywhere:

* torque: u = sat(u_c) = min(max(u_c, −u_max), u_max);
* rate, continuous loops: the applied torque u_a is a state,
  du_a/dt = rate_max·tanh(ω_a·(sat(u_c) − u_a)/rate_max), so |du_a/dt| < rate_max always and,
  below the limit, u_a follows the command with a first-order lag 1/ω_a (ω_a = RATE_TRACKING);
* rate, sampled loops: u_a[k] = u_a[k−1] + clip(sat(u_c[k]) − u_a[k−1], ±rate_max·Ts), the
  drive's per-sample slew limit, exact for a held torque.
"""

import math
from dataclasses import dataclass

import casadi as ca

from ..errors import ConfigError

#: Tracking bandwidth ω_a [1/s] of the continuous rate limiter: a 0.1 ms lag, far faster than
#: any loop here (the fastest observer pole of the paper's gains is ~1e2 rad/s), stiff only for
#: an implicit integrator, which CVODES is.
RATE_TRACKING = 1e4


@dataclass(frozen=True)
class Actuator:
    """u_max: torque limit |u| <= u_max [N·m]; rate_max: |du/dt| <= rate_max [N·m/s]
    (inf: no limit). Both bind in the closed loops, the sampled loop and the OCP alike."""

    u_max: float = math.inf
    rate_max: float = math.inf

    def __post_init__(self):
        for name in ("u_max", "rate_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or v <= 0:
                raise ConfigError(f"Actuator.{name} = {v!r} is invalid: must be > 0 (inf for no limit)")

    @property
    def saturates(self) -> bool:
        return math.isfinite(self.u_max)

    @property
    def rate_limited(self) -> bool:
        return math.isfinite(self.rate_max)

    def apply(self, u):
        """Saturated torque (identity when u_max is infinite)."""
        return saturate(u, self.u_max) if self.saturates else u


def saturate(u, u_max):
    """sat(u) for a CasADi expression u and a (possibly symbolic) limit u_max [N·m]."""
    return ca.fmin(ca.fmax(u, -u_max), u_max)


def rate_limited_rhs(u_cmd, u_applied, rate_max):
    """du_a/dt [N·m/s] of the continuous rate limiter for command u_cmd (already saturated)."""
    return rate_max * ca.tanh(RATE_TRACKING * (u_cmd - u_applied) / rate_max)


def rate_limit_step(u_cmd, u_prev, max_change):
    """Applied torque of one sample: u_prev moved towards u_cmd by at most max_change = rate·Ts."""
    return u_prev + ca.fmin(ca.fmax(u_cmd - u_prev, -max_change), max_change)
