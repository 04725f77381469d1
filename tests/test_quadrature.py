"""Gauss-Legendre rule, and convergence of M and qdd with points per piece.

The full study (more bend levels, K = 1..8, the paper's equilibrium, the
paper's trapezoid grids) is ``python -m experiments.validate_model``; its
table is in docs/model.md. Here: the rule itself, and the convergence and
accuracy of the default at one bent state.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as ss
from soro_spt.oracles.cases import bent_state
from soro_spt.arm import DEFAULT_QUADRATURE_POINTS
from soro_spt.quadrature import gauss_legendre

EPS = np.finfo(np.float64).eps


@pytest.mark.parametrize("K", [1, 2, 3, 5, 8, 13, 16])
def test_gauss_legendre_rule(K):
    s, w = gauss_legendre(K)
    assert s.shape == w.shape == (K,) and s.dtype == w.dtype == np.float64
    assert np.all((s > 0) & (s < 1)) and np.all(np.diff(s) > 0) and np.all(w > 0)
    # Weights sum to 1 to round-off (soromox's float32 nodes are off by 5e-8).
    assert abs(w.sum() - 1.0) <= 4 * K * EPS
    np.testing.assert_allclose(s + s[::-1], 1.0, rtol=0, atol=4 * EPS)  # symmetric
    # Exact up to degree 2K - 1 (measured: <= 1.3 ulp), and not for degree 2K
    # (error (K!)^4 / ((2K+1) ((2K)!)^3), above 1e3 ulp up to K = 8).
    for d in range(2 * K):
        assert abs(w @ s**d - 1.0 / (d + 1)) <= 8 * K * EPS, d
    if K <= 8:
        assert abs(w @ s ** (2 * K) - 1.0 / (2 * K + 1)) > 1e3 * EPS


def test_gauss_legendre_rejects_bad_counts():
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="quadrature points"):
            gauss_legendre(bad)


def test_point_weights_sum_to_piece_lengths():
    """Straight arm, gravity along the rod: V_g = -rho A g int_0^L X dX = -rho A g L^2 / 2.

    Per piece this needs sum w = l_n (the offset L_{n-1} of every point) and
    sum w x = l_n^2 / 2, with unequal pieces.
    """
    arm = ss.Arm(num_pieces=3, piece_length=jnp.array([0.3, 0.5, 0.7]), radius=0.1, young=1e5,
                 poisson=0.3, viscosity=0.0, density=1000.0, gravity=(-9.81, 0.0, 0.0))
    V = eqx.filter_jit(ss.potential_energy)(arm, ss.rest_strain(arm))
    np.testing.assert_allclose(V, 1000.0 * np.pi * 0.01 * 9.81 * 1.5**2 / 2, rtol=16 * EPS)


def _mass_and_accel(arm, q, qd):
    M, s = eqx.filter_jit(ss.mass_and_forces)(arm, q, qd)  # one compilation per K
    return M, np.linalg.solve(M, s)


@pytest.mark.slow
def test_mass_and_accel_converge_with_points():
    """Fast convergence in K at a state bent by 1 rad per piece (paper arm, all loads)."""
    ref_arm = ss.paper_arm(3, quadrature_points=16)
    q, qd = bent_state(ref_arm, 1.0, seed=0)
    M_ref, a_ref = _mass_and_accel(ref_arm, q, qd)
    rel = lambda a, b: float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))  # noqa: E731
    errors = {K: np.array([rel(M, M_ref), rel(a, a_ref)]) for K, (M, a) in (
        (K, _mass_and_accel(ss.paper_arm(3, quadrature_points=K), q, qd))
        for K in (4, DEFAULT_QUADRATURE_POINTS))}
    # docs/model.md table at this state: K = 4: 1.3e-8 / 9.4e-6, K = 6: 7.4e-14 / 4.9e-10
    # (M / qdd). Limits with 10x margin against drift of the state or the code.
    assert np.all(errors[4] > 1e-9), errors  # 4 points is visibly under-resolved ...
    e = errors[DEFAULT_QUADRATURE_POINTS]
    assert e[0] < 1e-12 and e[1] < 5e-9, e  # ... the default is not
    assert np.all(e < errors[4] / 1e3), errors
