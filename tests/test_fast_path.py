"""The fast dynamics path's own building blocks: closed-form 3x3 blocks, the f_k
coefficients and their derivatives, and agreement with the matrix-form oracle on
both sides of the series/closed-form switch (phi^2 = 4)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as ss
from soro_spt import lie
from soro_spt.oracles import dynamics_terms

THETAS = (0.0, 1e-12, 1e-9, 1e-6, 1e-4, 1e-2, 1.0, 1.999, 2.0, 2.001, 5.0)


@pytest.mark.parametrize("theta", THETAS)
def test_blocks_match_polynomial_tangent(theta):
    """R, p, Jl, Q against lie.exp_tangent (6x6 polynomial in ad) to round-off."""
    rng = np.random.default_rng(int(theta * 1e3) % 97)
    k = rng.normal(size=3)
    k = theta * k / np.linalg.norm(k)
    xi = jnp.asarray(np.concatenate([k, rng.normal(size=3)]))
    g, T = lie.exp_tangent(xi, 1.0)
    R, p, Jl, Q = lie.exp_tangent_blocks(xi, 1.0)
    np.testing.assert_allclose(R, g[:3, :3], rtol=0, atol=2e-15)
    np.testing.assert_allclose(p, g[:3, 3], rtol=0, atol=2e-15)
    np.testing.assert_allclose(Jl, T[:3, :3], rtol=0, atol=2e-15)
    np.testing.assert_allclose(Jl, T[3:, 3:], rtol=0, atol=2e-15)
    np.testing.assert_allclose(Q, T[3:, :3], rtol=0, atol=4e-15)


def test_coefficient_derivatives():
    """tangent_coefficients' d/du against autodiff of the values, on both branches."""
    u = jnp.array([0.0, 1e-8, 0.5, 3.9, 4.0, 4.1, 9.0, 30.0])

    def values(u):
        return jnp.stack(lie.tangent_coefficients(lie.series_coefficients(u))[0])

    auto = jax.vmap(jax.jacfwd(values))(u)  # (P, 5)
    closed = jnp.stack(lie.tangent_coefficients(lie.series_coefficients(u))[1], -1)
    np.testing.assert_allclose(closed, auto, rtol=1e-12, atol=1e-15)
    # f_k(u) against its definition at a large argument (closed branch)
    phi = 3.0
    ref = [np.sin(phi) / phi, (1 - np.cos(phi)) / phi**2, (phi - np.sin(phi)) / phi**3]
    np.testing.assert_allclose(lie.series_coefficients(jnp.asarray(phi**2))[:3], ref, rtol=1e-14)


def test_coefficients_continuous_at_switch():
    below, above = lie.series_coefficients(jnp.array([np.nextafter(4.0, 0.0), 4.0]), axis=-1)
    np.testing.assert_allclose(below, above, rtol=1e-14)  # one ulp apart: series vs closed form


@pytest.mark.parametrize("n,bend", [(1, 4.0), (3, 3.0)])
@pytest.mark.slow
def test_fast_path_matches_oracle_strong_bends(n, bend):
    """Strong bends put x |k| above 2 (closed-form branch) at some points."""
    arm = ss.paper_arm(n, added_mass=0.5, drag_tangent=0.3, piece_length=jnp.linspace(0.4, 0.8, n))
    rng = np.random.default_rng(n)
    q = ss.rest_strain(arm) + jnp.asarray(rng.normal(size=arm.dof) * np.tile([bend] * 3 + [0.2] * 3, n))
    qd = jnp.asarray(rng.normal(size=arm.dof))
    ref = dynamics_terms(arm, q, qd)
    M, s = jax.jit(ss.mass_and_forces)(arm, q, qd)
    np.testing.assert_allclose(M, ref.M, rtol=0, atol=1e-12 * float(jnp.abs(ref.M).max()))
    np.testing.assert_allclose(s, ref.s, rtol=0, atol=1e-12 * float(jnp.abs(ref.s).max()))
    if n == 1:  # the separate entry points run the same code
        np.testing.assert_allclose(jax.jit(ss.mass_matrix)(arm, q), M, rtol=0,
                                   atol=1e-15 * float(jnp.abs(M).max()))
        np.testing.assert_allclose(jax.jit(ss.noncontrol_forces)(arm, q, qd), s, rtol=0,
                                   atol=1e-15 * float(jnp.abs(s).max()))


@pytest.mark.slow
def test_fast_path_gradient_at_straight_rod():
    arm = ss.paper_arm(2)
    q0 = ss.rest_strain(arm)
    qd = jnp.ones(arm.dof) * 0.1
    loss = jax.jit(lambda q: jnp.sum(ss.forward_dynamics(arm, q, qd) ** 2))
    g = jax.jit(jax.grad(loss))(q0)
    assert bool(jnp.all(jnp.isfinite(g)))
    # against central differences along a random direction
    d = jnp.asarray(np.random.default_rng(0).normal(size=arm.dof))
    h = 1e-6
    fd = (loss(q0 + h * d) - loss(q0 - h * d)) / (2 * h)
    np.testing.assert_allclose(g @ d, fd, rtol=1e-6)
