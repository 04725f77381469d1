"""Small tip load on a cantilever: PCS -> Timoshenko as the number of pieces grows.

Linear PCS theory (virtual work with piecewise-constant strain): the bending
strain of piece n is ``F (L - X_mid,n) / (E J)``, so the bending deflection is
the midpoint rule for ``int_0^L F (L - X)^2 / (E J) dX``,
``F/(E J) (L^3/3 - L^3/(12 N^2))``, and the shear part ``F L / (G A)`` is exact:
the error is ``-F L^3/(12 E J N^2)``, second order in N. The test checks that
order and the exact linear PCS value (to the 2e-8 geometric nonlinearity of a
deflection of 1.5e-4 L).
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import pytest

import soro_spt as ss
from soro_spt.oracles.cases import cantilever_arm, pcs_prediction, timoshenko


@eqx.filter_jit
def _tip_deflection(arm):
    """Solve s(q, 0) = 0 by the chord method: q <- q + K^{-1} s(q, 0).

    The load's geometric stiffness is ~F L / (E J) ~ 1e-4 of K, so each iteration
    gains 4 digits: 6 iterations reach round-off. Returns the tip's y and the
    residual ``max |s|`` before the last update (that update is ~1e-4 of it).
    """
    z = jnp.zeros(arm.dof)

    def step(i, carry):
        q, _ = carry
        s = ss.noncontrol_forces(arm, q, z)
        return q + s / arm.stiffness, jnp.max(jnp.abs(s))

    q, residual = jax.lax.fori_loop(0, 6, step, (ss.rest_strain(arm), jnp.asarray(1.0)))
    return ss.tip_pose(arm, q)[1, 3], residual


@pytest.mark.slow
def test_cantilever_converges_to_timoshenko_at_second_order():
    errors = []
    for N in (1, 2, 4, 8):
        arm = cantilever_arm(N, length=2.0, force=1e-3)
        y, residual = _tip_deflection(arm)
        assert float(residual) < 1e-12  # N and N m; s itself is ~1e-3
        ref = timoshenko(arm)
        # Linear PCS value, exact up to geometric nonlinearity ~ (y / L)^2 = 2e-8.
        assert abs(float(y) / pcs_prediction(arm) - 1) < 2e-7, (N, float(y))
        errors.append((float(y) - ref) / ref)
    orders = [math.log2(a / b) for a, b in zip(errors, errors[1:])]
    # Measured (docs/model.md): -24.9 %, -6.2 %, -1.55 %, -0.39 %; orders 2.00.
    assert all(e < 0 for e in errors)  # PCS is stiffer than the continuum
    assert all(abs(p - 2.0) < 0.01 for p in orders), orders
    assert abs(errors[-1]) < 5e-3
