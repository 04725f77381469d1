"""forward_dynamics (articulated-body recursion, soro_spt.articulated) against the
matrix form M^{-1} (s + u) (assembled M, Cholesky), and inverse_dynamics against
M qdd - s: values, derivatives, the straight rod."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as ss
from soro_spt import articulated
from soro_spt.dynamics import solve_mass
from soro_spt.oracles import dynamics_terms
from soro_spt.oracles.cases import bent_state

EPS = np.finfo(np.float64).eps
BENDS = (0.0, 1e-7, 0.5, 1.5, 2.5, 3.0)  # rad per piece; >= 2 puts points on the closed-form branch


def _arm(n, points):
    """Every force on: gravity, buoyancy, normal and tangential drag, added mass, a 3-D tip
    load; unequal pieces. Few Gauss points: the recursion does not depend on their number."""
    return ss.paper_arm(n, quadrature_points=points, added_mass=0.5, drag_tangent=0.3,
                        tip_force=(3.0, 10.0, -4.0), piece_length=np.linspace(0.3, 0.5, n))


def _matrix_solve(arm, q, qd, u):
    """The matrix form: ``M^{-1} (s + u)`` with ``M`` assembled, by Cholesky."""
    M, s = ss.mass_and_forces(arm, q, qd)
    return solve_mass(M, s + u)


def _matrix_inverse(arm, q, qd, qdd):
    """The matrix form of the inverse dynamics: ``M qdd - s`` with ``M`` assembled."""
    M, s = ss.mass_and_forces(arm, q, qd)
    return M @ qdd - s


@eqx.filter_jit
def _both(arm, q, qd, u):
    """Recursion with and without u, the Cholesky solve, (M, s), and the inverse dynamics at
    the forced accelerations: one compilation per shape."""
    M, s = ss.mass_and_forces(arm, q, qd)
    forced = ss.forward_dynamics(arm, q, qd, u)
    return (ss.forward_dynamics(arm, q, qd), forced, _matrix_solve(arm, q, qd, u), M, s,
            ss.inverse_dynamics(arm, q, qd, forced), ss.inverse_dynamics(arm, q, qd, u))


def _rel(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))


@pytest.mark.parametrize("n,points", [(1, 2), (2, 2), (3, 3), (6, 2), (16, 2)])
def test_recursion_equals_the_matrix_solve(n, points):
    """Over bends 0 ... 3 rad per piece, with and without u:

    - backward error: ``M qdd - (s + u)`` is round-off of ``M qdd`` (<= 1e-14 of
      ``|M| |qdd|``; measured <= 7e-16 for N <= 16), so the recursion solves the same
      system as the Cholesky solve, independently of the conditioning;
    - forward: the two solutions differ by <= 1e-12 relative, or by ``cond(M) eps / 2``
      when that is larger (``cond(M)`` grows from ~4e2 at N = 1 to ~7e5 at N = 16; two
      backward-stable solves of one system can differ by ~``cond(M)`` times their backward
      errors; measured <= 0.09 ``cond(M) eps``, and both matrix forms differ from each
      other by as much).
    """
    arm = _arm(n, points)
    rng = np.random.default_rng(n)
    for seed, bend in enumerate(BENDS):
        q, qd = bent_state(arm, bend, seed)
        u = jnp.asarray(20 * rng.normal(size=arm.dof))
        free, forced, matrix, M, s, back, inverse = _both(arm, q, qd, u)
        scale = float(jnp.max(jnp.abs(M)))
        for qdd, rhs in ((free, s), (forced, s + u)):
            residual = float(jnp.max(jnp.abs(M @ qdd - rhs)))
            assert residual <= 1e-14 * scale * float(jnp.max(jnp.abs(qdd))), (bend, residual)
        tol = max(1e-12, 0.5 * EPS * float(jnp.linalg.cond(M)))
        assert _rel(forced, matrix) <= tol, (bend, _rel(forced, matrix), tol)
        assert _rel(free, jnp.linalg.solve(M, s)) <= tol, bend
        assert _rel(forced, free) > 1e-3  # u really reached the recursion
        # inverse dynamics: M a - s with no solve (u as an acceleration here), and the
        # torque that gives the forced accelerations is u (a solve's round-off, as above)
        assert _rel(inverse, M @ u - s) <= 1e-13, (bend, _rel(inverse, M @ u - s))
        gap = float(jnp.max(jnp.abs(back - u)))  # the forward solve's residual, as above
        assert gap <= 1e-13 * (scale * float(jnp.max(jnp.abs(forced))) + float(jnp.max(jnp.abs(s)))), bend


def test_recursion_equals_the_reference_matrix_form():
    """Against ``reference.dynamics_terms`` (full Jacobians, O(N^3 K), its own M and s)."""
    arm = _arm(3, 3)
    q, qd = bent_state(arm, 2.5, seed=5)
    u = jnp.linspace(-30.0, 30.0, arm.dof)
    T = eqx.filter_jit(dynamics_terms)(arm, q, qd)
    out = _both(arm, q, qd, u)  # compiled for this shape above
    assert _rel(out[1], jnp.linalg.solve(T.M, T.s + u)) <= 1e-12  # cond(M) ~1e4 (measured 4e-14)
    assert _rel(out[6], T.M @ u - T.s) <= 1e-13  # inverse dynamics at qdd = u, no solve


def test_spd_solve():
    """The unrolled Cholesky solve against numpy on random SPD systems, cond up to ~1e8."""
    rng = np.random.default_rng(0)
    solve = jax.jit(articulated.spd_solve)
    for decades in (0, 4, 8):
        Q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        A = Q @ np.diag(np.logspace(0, decades, 6)) @ Q.T
        B = rng.normal(size=(6, 7))
        x = np.asarray(solve(jnp.asarray(A), jnp.asarray(B)))
        np.testing.assert_allclose(A @ x, B, rtol=0, atol=1e-14 * np.abs(A).max() * np.abs(x).max())
        ref = np.linalg.solve(A, B)
        assert np.abs(x - ref).max() <= 10 * EPS * 10.0**decades * np.abs(ref).max()


@eqx.filter_jit
def _derivatives(fd, arm, q, qd, u, dq, dqd, du, w):
    """qdd, its jvp along (dq, dqd, du) and its vjp with w w.r.t. (arm, q, qd, u), for one
    implementation ``fd``: one compilation each."""
    qdd, tangent = jax.jvp(lambda q, qd, u: fd(arm, q, qd, u), (q, qd, u), (dq, dqd, du))
    _, pullback = jax.vjp(fd, arm, q, qd, u)
    return qdd, tangent, pullback(w)


DERIVATIVE_ARM = _arm(2, 2)
STRAIGHT = ss.rest_strain(DERIVATIVE_ARM)


@pytest.mark.parametrize("state", ["bent", "straight at rest", "straight, stretching"])
@pytest.mark.slow
def test_jvp_and_vjp_equal_those_of_the_matrix_solve(state):
    """Derivatives of qdd through the recursion equal those through the Cholesky solve, for
    q, qd, u and every array parameter of the arm; all finite at the straight rod, where
    |k| = 0 (series branch of every coefficient) and, at rest, the drag's |v| = 0.
    The derivative of a solve carries cond(M) (~1e3 here) too: tolerance 1e-10 relative
    (measured <= 1e-13)."""
    _check_derivatives(ss.forward_dynamics, _matrix_solve, state, (7, 3), value=1e-12, tol=1e-10)


def _check_derivatives(f, reference, state, seeds, value, tol):
    """``f`` against ``reference`` (both ``(arm, q, qd, x) -> (6N,)``) at ``state`` (``seeds``:
    of the random directions and of the bent state): values
    to ``value``, the jvp along random ``(dq, dqd, dx)`` and the vjp (every arm parameter,
    q, qd, x) to ``tol`` relative, all finite."""
    arm = DERIVATIVE_ARM
    rng = np.random.default_rng(seeds[0])
    q, qd = {"bent": bent_state(arm, 2.0, seed=seeds[1]), "straight at rest": (STRAIGHT, jnp.zeros(arm.dof)),
             "straight, stretching": (STRAIGHT, jnp.zeros(arm.dof).at[3].set(0.2))}[state]
    x, dq, dqd, dx, w = (jnp.asarray(rng.normal(size=arm.dof)) for _ in range(5))
    (v1, t1, g1), (v2, t2, g2) = (_derivatives(fn, arm, q, qd, x, dq, dqd, dx, w)
                                  for fn in (f, reference))
    assert _rel(v1, v2) <= value
    assert _rel(t1, t2) <= tol
    leaves1, leaves2 = jax.tree.leaves(g1), jax.tree.leaves(g2)
    assert len(leaves1) == len(leaves2) > 4
    for a, b in zip(leaves1, leaves2):
        assert bool(jnp.all(jnp.isfinite(a)))
        scale = float(jnp.max(jnp.abs(b)))
        if scale == 0.0:  # a parameter that does not enter this state (zero in both)
            assert float(jnp.max(jnp.abs(a))) <= 1e-14
        else:
            assert _rel(a, b) <= tol, (a, b)


@pytest.mark.parametrize("state", ["bent", "straight, stretching"])
@pytest.mark.slow
def test_inverse_dynamics_derivatives_equal_those_of_the_matrix_form(state):
    """jvp and vjp of ``inverse_dynamics`` against those of ``M qdd - s`` (assembled ``M``)
    for q, qd, qdd and every array parameter of the arm: no solve on either side, so
    1e-12 relative (and finite at the straight rod's series branch)."""
    _check_derivatives(ss.inverse_dynamics, _matrix_inverse, state, (11, 4), value=1e-13, tol=1e-12)


def test_model_terms_equal_the_matrix_form():
    """``ModelTerms`` serves ``M``, ``s``, the accelerations and the inverse dynamics from one
    set of per-piece terms, and the gravity and tip-load force from the same kinematics:
    they equal ``mass_matrix``, ``mass_and_forces``, the Cholesky solve, ``M a - s`` with
    ``M`` assembled and ``s(q, 0) + K (q - q*)``."""
    arm = _arm(3, 3)
    q, qd = bent_state(arm, 2.5, seed=6)
    a = jnp.linspace(-2.0, 3.0, arm.dof)

    @jax.jit
    def both(q, qd, a):
        terms = ss.ModelTerms(arm, q, qd)
        u = terms.inverse_dynamics(a)
        M, s = ss.mass_and_forces(arm, q, qd)
        static = (ss.noncontrol_forces(arm, q, jnp.zeros_like(qd))
                  + arm.stiffness * (q - ss.rest_strain(arm)))
        return (terms.mass_matrix(), terms.s, u, terms.accelerations(u), ss.mass_matrix(arm, q),
                M, s, M @ a - s, solve_mass(M, s + u), terms.gravity_and_tip(), static)

    Mt, st, ut, at, M0, M, s, u, a_matrix, gt, g = both(q, qd, a)
    assert _rel(gt, g) <= 1e-13 and float(jnp.abs(g).max()) > 1.0
    assert _rel(Mt, M0) <= 1e-15 and _rel(Mt, M) <= 1e-15
    assert _rel(st, s) <= 1e-13
    assert _rel(ut, u) <= 1e-13
    assert _rel(at, a) <= 1e-11 and _rel(at, a_matrix) <= 1e-11  # solves: cond(M) eps
