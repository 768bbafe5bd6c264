"""The fixed-step plant integration inside one sample: order and agreement with CVODES."""

import casadi as ca
import numpy as np
import pytest

from frictionlab import scenario
from frictionlab.errors import ConfigError
from frictionlab.integrate import Tolerances, cvodes, run, scaled_dae
from frictionlab.model.plant import plant_rhs
from frictionlab.sampled.plant_step import ORDER, plant_step_function, substeps

SC = scenario.load("paper")
TS = 1e-3          # the slowest rate of the study (1 kHz): the most substeps, the stiffest sample
K = 10             # samples integrated one after the other, as the loop does
U = 0.3            # N·m, held: the axis slides and the bristles relax from z0


def _cvodes_reference(x0):
    """The same held-torque problem by CVODES at rtol 1e-13 on scaled states: ~1e-12 accurate,
    five orders below the smallest fixed-step error the test looks at."""
    pl = SC.plant
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 3)
    dae, _ = scaled_dae(t, x, plant_rhs(pl, x, U)[0], pl.state_scale())
    F = cvodes("ref", dae, np.linspace(0, K * TS, K + 1), Tolerances(rtol=1e-13, atol=1e-14))
    out, _, _ = run(F, case="plant_step_reference", x0=np.asarray(x0) / np.array(pl.state_scale()))
    return out["xf"] * np.array(pl.state_scale())[:, None]


def _fixed_step_error(x0, X, n):
    """Largest error over the K samples, each state in units of its scale (z in units of Fs/σ0)."""
    f = plant_step_function(SC.plant, SC.reference, TS, n)
    S = np.array(SC.plant.state_scale())
    xk, err = np.asarray(x0, float), 0.0
    for k in range(K):
        xk = np.asarray(f(k * TS, xk, [0, 0], U)[0]).ravel()
        err = max(err, float(np.max(np.abs(xk - X[:, k + 1]) / S)))
    return err


# v = 2 rad/s with unloaded bristles: relaxation rate σ0|v|/g ≈ 2,500 1/s, the stiffest case.
@pytest.mark.parametrize("x0", [[0.0, 2.0, 0.0], [0.0, 0.5, -1e-3]])
def test_rk4_converges_to_cvodes_with_declared_order(x0):
    X = _cvodes_reference(x0)
    ns = np.array([8, 16, 32, 64])
    errs = np.array([_fixed_step_error(x0, X, int(n)) for n in ns])
    slope = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    # Classical RK4 is order 4; the fit over h = 125..16 µs measured 4.0-4.1.
    assert abs(slope - ORDER) < 0.3, (errs, slope)


def test_default_substeps_agree_with_cvodes():
    x0 = [0.0, 2.0, 0.0]
    n = substeps(TS)
    assert n == 20  # h = 50 µs
    # Measured 2.3e-7 of each state's scale; 1e-6 leaves margin and is far below the
    # encoder quantum at 2^20 counts (6e-6 rad).
    assert _fixed_step_error(x0, _cvodes_reference(x0), n) < 1e-6


def test_quadrature_of_squared_torque_is_exact_for_held_torque():
    f = plant_step_function(SC.plant, SC.reference, TS, 3)
    _, q = f(0.0, [0.0, 0.0, 0.0], [0.0, 0.0], U)
    assert float(q[1]) == pytest.approx(U**2 * TS, rel=1e-14)


def test_bad_substeps():
    with pytest.raises(ConfigError, match="substeps"):
        plant_step_function(SC.plant, SC.reference, TS, 0)
    with pytest.raises(ConfigError, match="h_max"):
        substeps(TS, -1.0)
