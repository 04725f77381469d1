"""SE(3) operators of soro_spt.lie against definitions and independent references.

References: ``jax.scipy.linalg.expm`` (Pade, scaling and squaring) for the
exponential; a 40-point Gauss-Legendre integral of ``Ad(expm(s hat xi))`` for
the tangent operator; matrix inverses and commutators for the adjoints.
Every check runs at the bend angles ``theta = |x k|`` of MODEL.md, including
the tiny angles where naive closed forms cancel catastrophically and the
series/closed-form switch at ``theta = 1``.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.scipy.linalg import expm
from jax.test_util import check_grads

from soro_spt import lie

THETAS = [0.0, 1e-12, 1e-9, 1e-6, 1e-4, 1e-2, 0.5, 1.0 - 1e-9, 1.0, 1.0 + 1e-9, 1.5, 3.0]
SEEDS = st.integers(0, 2**32 - 1)


def twist(theta, x=0.7, seed=0):
    """Strain whose bend over length ``x`` is ``theta`` (random axis), random extension/shear."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    e = np.array([1.0, 0.0, 0.0]) + rng.uniform(-0.3, 0.3, 3)
    return jnp.asarray(np.concatenate([theta / x * u, e]))


def reference_tangent(xi, x, points=40):
    """``int_0^x Ad(expm(s hat xi)) ds`` by Gauss-Legendre (exact to round-off for |x xi| < 5)."""
    t, w = np.polynomial.legendre.leggauss(points)
    s = 0.5 * x * (t + 1.0)
    Ads = jax.vmap(lambda s: lie.Ad(expm(s * lie.hat(xi))))(jnp.asarray(s))
    return jnp.einsum("k,kij->ij", 0.5 * x * w, Ads)


@settings(max_examples=20, deadline=None)
@given(SEEDS)
def test_hat_vee_skew(seed):
    rng = np.random.default_rng(seed)
    xi, w = jnp.asarray(rng.normal(size=6)), jnp.asarray(rng.normal(size=3))
    assert jnp.array_equal(lie.vee(lie.hat(xi)), xi)  # exact: pure data movement
    m = lie.hat(xi)
    assert jnp.array_equal(lie.hat(lie.vee(m)), m)
    np.testing.assert_allclose(lie.skew(xi[:3]) @ w, jnp.cross(xi[:3], w), rtol=0, atol=1e-15)


@settings(max_examples=20, deadline=None)
@given(SEEDS)
def test_ad_is_the_commutator_and_coad_its_dual(seed):
    rng = np.random.default_rng(seed)
    x, y = jnp.asarray(rng.normal(size=6)), jnp.asarray(rng.normal(size=6))
    bracket = lie.vee(lie.hat(x) @ lie.hat(y) - lie.hat(y) @ lie.hat(x))
    np.testing.assert_allclose(lie.ad(x) @ y, bracket, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(lie.coad(x), -lie.ad(x).T)


@settings(max_examples=20, deadline=None)
@given(SEEDS)
def test_Ad_homomorphism_and_inverse(seed):
    rng = np.random.default_rng(seed)
    g1, g2 = (expm(lie.hat(jnp.asarray(rng.normal(size=6)))) for _ in range(2))
    xi = jnp.asarray(rng.normal(size=6))
    # Entries are O(1-10); products of O(1) matrices: a few ulps, 1e-13 leaves margin.
    np.testing.assert_allclose(lie.Ad(g1 @ g2), lie.Ad(g1) @ lie.Ad(g2), rtol=0, atol=1e-13)
    np.testing.assert_allclose(lie.Ad_inv(g1), jnp.linalg.inv(lie.Ad(g1)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(lie.Ad_inv(g1) @ lie.Ad(g1), jnp.eye(6), rtol=0, atol=1e-13)
    # Ad_g xi = vee(g hat(xi) g^-1): the defining property.
    np.testing.assert_allclose(lie.Ad(g1) @ xi, lie.vee(g1 @ lie.hat(xi) @ jnp.linalg.inv(g1)),
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("theta", THETAS)
@pytest.mark.parametrize("seed", [0, 1])
def test_exp_matches_expm(theta, seed):
    x = 0.7
    xi = twist(theta, x, seed)
    ref = expm(x * lie.hat(xi))
    # expm is accurate to a few ulps of its O(1) entries; the series is truncated at
    # phi^16 (error 1e-16 at the switch). 2e-15 would catch any cancellation (the
    # naive closed form is off by ~1e-6 at theta = 1e-4 and by O(1) at 1e-9).
    np.testing.assert_allclose(lie.exp(xi, x), ref, rtol=0, atol=2e-15)
    np.testing.assert_allclose(lie.Ad_exp(xi, x), lie.Ad(ref), rtol=0, atol=4e-15)


@pytest.mark.parametrize("theta", THETAS)
def test_exp_tangent_matches_integral_of_Ad_exp(theta):
    x = 0.7
    xi = twist(theta, x, seed=3)
    g, T = lie.exp_tangent(xi, x)
    np.testing.assert_allclose(g, expm(x * lie.hat(xi)), rtol=0, atol=2e-15)
    # T entries are O(x) = O(1); the 40-point integral is exact to round-off.
    np.testing.assert_allclose(T, reference_tangent(xi, x), rtol=0, atol=4e-15)


def test_exp_tangent_at_zero_length_and_straight_rod():
    xi = jnp.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    g, T = lie.exp_tangent(xi, 0.0)
    np.testing.assert_array_equal(g, jnp.eye(4))
    np.testing.assert_array_equal(T, jnp.zeros((6, 6)))
    # Straight rod, closed form: T(x) = [[x I, 0], [x^2/2 skew(e1), x I]].
    x = 0.3
    _, T = lie.exp_tangent(xi, x)
    ref = jnp.block([[x * jnp.eye(3), jnp.zeros((3, 3))],
                     [x**2 / 2 * lie.skew(jnp.array([1.0, 0.0, 0.0])), x * jnp.eye(3)]])
    np.testing.assert_allclose(T, ref, rtol=0, atol=1e-16)


def test_series_switch_is_continuous():
    """Across phi = 1 the two branches agree to round-off (no jump in values)."""
    x = 1.0
    u = jnp.array([0.6, 0.0, 0.8])
    below = lambda d: lie.exp_tangent(jnp.concatenate([(1 - d) * u, jnp.ones(3)]), x)  # noqa: E731
    for d in (1e-12, 1e-10):
        (g0, T0), (g1, T1) = below(d), below(-d)
        # the true change over 2d is ~2d |dT/dphi| < 4d; the rest would be a branch jump
        assert float(jnp.max(jnp.abs(T1 - T0))) < 4 * d + 5e-15
        assert float(jnp.max(jnp.abs(g1 - g0))) < 4 * d + 5e-15


STRAIGHT = jnp.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
X_GRAD = 0.7


def _exp(xi):
    return lie.exp(xi, X_GRAD)


def _tangent(xi):
    return lie.exp_tangent(xi, X_GRAD)[1]


# Compiled once per module (eager autodiff of these small graphs is slow).
_JACOBIANS = jax.jit(lambda xi: (jax.jacfwd(_exp)(xi), jax.jacrev(_exp)(xi),
                                 jax.jacfwd(_tangent)(xi), jax.jacrev(_tangent)(xi),
                                 jax.hessian(lambda xi: jnp.sum(_tangent(xi) ** 2))(xi)))
_REFERENCE_JACOBIANS = jax.jit(lambda xi: (
    jax.jacfwd(lambda xi: expm(X_GRAD * lie.hat(xi)))(xi),
    jax.jacfwd(lambda xi: reference_tangent(xi, X_GRAD))(xi)))


@pytest.mark.parametrize("xi", [STRAIGHT, jnp.zeros(6), jnp.array([0.0, 0.0, 1e-9, 1.0, 0.1, 0.0])],
                         ids=["straight", "zero", "1e-9"])
def test_gradients_at_straight_rod(xi):
    """jacfwd/jacrev through exp and exp_tangent are finite at theta = 0 and exact."""
    fwd_exp, rev_exp, fwd_T, rev_T, hess = _JACOBIANS(xi)
    ref_exp, ref_T = _REFERENCE_JACOBIANS(xi)
    for J, ref in ((fwd_exp, ref_exp), (rev_exp, ref_exp), (fwd_T, ref_T), (rev_T, ref_T)):
        assert jnp.all(jnp.isfinite(J))
        # Reference: derivative of expm / of the 40-point integral, exact to round-off;
        # entries O(1), so 1e-14 is a few ulps (a lax.cond branch at 0 would give NaN,
        # a dropped series term an O(1) error).
        np.testing.assert_allclose(J, ref, rtol=0, atol=1e-14)
    assert jnp.all(jnp.isfinite(hess))


@pytest.mark.parametrize("fun", [_exp, _tangent], ids=["exp", "tangent"])
def test_check_grads_at_straight_rod(fun):
    # jvp and vjp against central finite differences. With eps = 1e-5 their error
    # is O(eps^2) = 1e-10, well inside check_grads' float64 tolerance (1e-5); a wrong
    # derivative of a series coefficient is O(1). (Second derivatives: the Hessian
    # in test_gradients_at_straight_rod is finite.)
    check_grads(jax.jit(fun), (STRAIGHT,), order=1, modes=("fwd", "rev"), eps=1e-5)


def test_batched_shapes():
    rng = np.random.default_rng(0)
    xi = jnp.asarray(rng.normal(size=(5, 6)))
    x = jnp.linspace(0.1, 1.0, 5)
    g, T = jax.vmap(lie.exp_tangent)(xi, x)
    assert g.shape == (5, 4, 4) and T.shape == (5, 6, 6)
    assert lie.Ad(g).shape == (5, 6, 6) and lie.ad(xi).shape == (5, 6, 6)
    np.testing.assert_allclose(lie.mm(T, T), T @ T, rtol=0, atol=1e-14)
    v = xi[:, :6]
    np.testing.assert_allclose(lie.mv(T, v), jnp.einsum("bij,bj->bi", T, v), rtol=0, atol=1e-14)
    np.testing.assert_allclose(lie.mtv(T, v), jnp.einsum("bji,bj->bi", T, v), rtol=0, atol=1e-14)


@pytest.mark.parametrize("theta", [0.0, 1e-6, 1.0, 4.0])
def test_oracle_expm_matches_scipy_expm(theta):
    """The test oracle's Taylor exponential (soro_spt/oracles/lagrangian.py) is accurate too."""
    from soro_spt.oracles.lagrangian import expm as taylor_expm

    for x in (0.3, 1.0, 2.0):
        a = x * lie.hat(twist(theta, x, seed=5))
        np.testing.assert_allclose(jax.jit(taylor_expm)(a), expm(a), rtol=0, atol=4e-15)
