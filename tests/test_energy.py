"""Energy balance: dE/dt = qd^T (u - Y qd - D qd); conserved without viscosity, drag, u.

Drift is measured against the largest kinetic energy along the trajectory
(the energy that actually moves; the total has an arbitrary gravity zero).
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import soro_spt as ss
from soro_spt.oracles import dynamics_terms
from soro_spt.oracles.cases import bent_state

# Two pieces with gravity + buoyancy and the 10 N tip load (paper preset).
LOSSY = ss.paper_arm(2, drag_tangent=0.3)
CONSERVATIVE = ss.paper_arm(2, viscosity=0.0, drag_normal=0.0, drag_tangent=0.0)
T1 = 2.0
TS = jnp.linspace(0.0, T1, 81)


@eqx.filter_jit
def _simulate(arm, q0, qd0, tol):
    rhs = lambda t, y, arm: (y[1], ss.forward_dynamics(arm, y[0], y[1]))  # noqa: E731
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs), diffrax.Dopri5(), 0.0, T1, 1e-3, (q0, qd0), args=arm,
        stepsize_controller=diffrax.PIDController(rtol=tol, atol=tol),
        saveat=diffrax.SaveAt(ts=TS), max_steps=100_000)
    q, qd = sol.ys
    energy = jax.vmap(ss.energy, (None, 0, 0))(arm, q, qd)
    kinetic = jax.vmap(ss.kinetic_energy, (None, 0, 0))(arm, q, qd)
    return energy, kinetic


@pytest.fixture(scope="module")
def initial_state():
    return bent_state(CONSERVATIVE, 0.5, seed=1)


@pytest.mark.slow
def test_energy_is_conserved_and_drift_shrinks_with_tolerance(initial_state):
    drifts = []
    for tol in (1e-7, 1e-10):
        E, T = _simulate(CONSERVATIVE, *initial_state, jnp.asarray(tol))
        assert float(jnp.max(T)) > 1.0  # really moving (J)
        drifts.append(float(jnp.max(jnp.abs(E - E[0])) / jnp.max(T)))
    # Dopri5's global error ~ tol: measured 2.8e-7 and 2.2e-10 (docs/model.md); limits
    # with 10x margin. A wrong Coriolis or gravity term drifts by O(1) within 0.1 s.
    assert drifts[1] < 2e-9, drifts
    assert drifts[1] < drifts[0] / 100, drifts


@pytest.mark.slow
def test_energy_decreases_with_viscosity_and_drag(initial_state):
    E, T = _simulate(LOSSY, *initial_state, jnp.asarray(1e-10))
    steps = jnp.diff(E)
    # Non-increasing up to the integration error (1e-10 relative, per saved step).
    assert float(jnp.max(steps)) <= 1e-8 * float(jnp.max(T)), float(jnp.max(steps))
    assert float(E[-1]) < float(E[0]) - 0.1 * float(jnp.max(T))  # and it does dissipate


@eqx.filter_jit
def _power_balance(arm, q, qd, u):
    qdd = ss.forward_dynamics(arm, q, qd, u)
    _, dE = jax.jvp(lambda q, qd: ss.energy(arm, q, qd), (q, qd), (qd, qdd))
    t = dynamics_terms(arm, q, qd)
    return dE, qd @ (u - t.Y @ qd - t.D @ qd), qd @ t.Y @ qd, qd @ t.D @ qd


@settings(max_examples=6, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.0, 0.5, 1.5]))
def test_power_balance(seed, bend):
    """d/dt E along (qd, qdd(q, qd, u)) equals qd^T (u - (Y + D) qd); Y, D dissipate."""
    q, qd = bent_state(LOSSY, bend, seed)
    u = jnp.asarray(np.random.default_rng(seed + 1).normal(size=q.shape))
    dE, power, viscous, drag = _power_balance(LOSSY, q, qd, u)
    assert float(viscous) > 0 and float(drag) >= 0
    # Both sides are sums of terms of size ~ qd^T Y qd; agreement to round-off.
    np.testing.assert_allclose(dE, power, rtol=0, atol=1e-11 * float(viscous + abs(power)))
