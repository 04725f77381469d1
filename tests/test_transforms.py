"""Shapes, dtypes, vmap, grad and jit behaviour of the public dynamics functions."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as ss
from soro_spt.oracles.cases import bent_state

ARM = ss.paper_arm(2)  # every force on (paper preset)
STRAIGHT = ss.rest_strain(ARM)


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=1)
def _accel(arm, q, qd, u):
    return ss.forward_dynamics(arm, q, qd, u)


@eqx.filter_jit
def _mass_and_forces(arm, q, qd):
    return ss.mass_and_forces(arm, q, qd)


def test_shapes_and_dtypes():
    N, n = ARM.num_pieces, ARM.dof
    q, qd = bent_state(ARM, 1.0)
    M, s = _mass_and_forces(ARM, q, qd)
    qdd = _accel(ARM, q, qd, jnp.zeros(n))
    assert M.shape == (n, n) and s.shape == qdd.shape == (n,)
    assert M.dtype == s.dtype == qdd.dtype == jnp.float64
    tip, line = eqx.filter_jit(lambda a, q: (ss.tip_pose(a, q), ss.backbone(a, q, 5)))(ARM, q)
    assert tip.shape == (4, 4) and line.shape == (N * 5 + 1, 3)
    # Integer strains are promoted (q* written as integers is a common input).
    tip_int = eqx.filter_jit(ss.tip_pose)(ARM, jnp.tile(jnp.array([0, 0, 0, 1, 0, 0]), N))
    assert tip_int.dtype == jnp.float64
    np.testing.assert_allclose(tip_int[:3, 3], [2.0, 0.0, 0.0], rtol=0, atol=1e-15)


def test_forward_dynamics_is_the_cholesky_solve_and_traces_once():
    """qdd = M^{-1} (s + u), one trace for many states, inputs and parameter values."""
    for seed, bend in ((0, 0.0), (1, 1.0), (2, 2.0)):
        q, qd = bent_state(ARM, bend, seed)
        u = jnp.asarray(np.random.default_rng(seed).normal(size=ARM.dof))
        arm = eqx.tree_at(lambda a: a.young, ARM, ARM.young * (1 + seed))
        M, s = _mass_and_forces(arm, q, qd)
        qdd = _accel(arm, q, qd, u)
        # M is SPD with cond ~1e4: the solve's residual is round-off of M qdd.
        np.testing.assert_allclose(M @ qdd, s + u, rtol=0, atol=1e-11 * float(jnp.max(jnp.abs(s + u))))


@pytest.mark.slow
def test_vmap_over_states_and_parameters():
    states = [bent_state(ARM, b, seed) for seed, b in enumerate((0.0, 0.5, 1.5))]
    q = jnp.stack([s[0] for s in states])
    qd = jnp.stack([s[1] for s in states])
    u = jnp.zeros_like(q)
    batched = eqx.filter_jit(jax.vmap(ss.forward_dynamics, in_axes=(None, 0, 0, 0)))(ARM, q, qd, u)
    single = jnp.stack([_accel(ARM, q[i], qd[i], u[i]) for i in range(3)])
    # vmap changes XLA's fusion and summation order: round-off of qdd (cond(M) 1e4).
    np.testing.assert_allclose(batched, single, rtol=0, atol=1e-11 * float(jnp.max(jnp.abs(single))))

    youngs = jnp.array([50e3, 110e3, 300e3])

    def with_young(E):
        return ss.forward_dynamics(eqx.tree_at(lambda a: a.young, ARM, E), q[1], qd[1])

    per_arm = eqx.filter_jit(eqx.filter_vmap(with_young))(youngs)
    looped = jnp.stack([_accel(eqx.tree_at(lambda a: a.young, ARM, E), q[1], qd[1], u[1])
                        for E in youngs])
    np.testing.assert_allclose(per_arm, looped, rtol=0, atol=1e-11 * float(jnp.max(jnp.abs(looped))))
    assert not np.allclose(per_arm[0], per_arm[2])  # young really reached the dynamics


@eqx.filter_jit
def _derivatives(arm, q, qd, dq, dqd, w):
    """qdd, its jvp along (dq, dqd), and its vjp with w w.r.t. (arm, q, qd): one compilation."""
    qdd, tangent = jax.jvp(lambda q, qd: ss.forward_dynamics(arm, q, qd), (q, qd), (dq, dqd))
    _, pullback = jax.vjp(ss.forward_dynamics, arm, q, qd)
    return qdd, tangent, pullback(w)


def _directions(seed):
    rng = np.random.default_rng(seed)
    return tuple(jnp.asarray(rng.normal(size=ARM.dof)) for _ in range(3))


@pytest.mark.parametrize("moving", [False, True], ids=["at_rest", "moving"])
@pytest.mark.slow
def test_grad_at_the_straight_rod_is_finite(moving):
    """theta = 0 (series branch) and v = 0 at rest (drag's |v|): no NaN in any derivative."""
    qd = _directions(9)[0] if moving else jnp.zeros(ARM.dof)
    qdd, tangent, (g_arm, g_q, g_qd) = _derivatives(ARM, STRAIGHT, qd, *_directions(0))
    leaves = jax.tree_util.tree_leaves(eqx.filter(g_arm, eqx.is_inexact_array))
    for g in (qdd, tangent, *leaves, g_q, g_qd):
        assert bool(jnp.all(jnp.isfinite(g)))
    # Not trivially zero either (at q* the elastic force, hence d/dE, vanishes; the
    # density enters through gravity and M).
    assert float(jnp.max(jnp.abs(g_q))) > 0 and float(jnp.abs(g_arm.density)) > 0


@pytest.mark.parametrize("state", [(0, 0.0, False), (1, 0.0, True), (2, 1.0, True)],
                         ids=["straight_at_rest", "straight_moving", "bent"])
@pytest.mark.slow
def test_jvp_vjp_match_finite_differences(state):
    """jvp and vjp of qdd w.r.t. (q, qd, young) against central differences."""
    seed, bend, moving = state
    q, qd = bent_state(ARM, bend, seed)
    qd = qd if moving else jnp.zeros_like(qd)
    dq, dqd, w = _directions(seed)
    _, tangent, (g_arm, g_q, g_qd) = _derivatives(ARM, q, qd, dq, dqd, w)

    def f(arm, q, qd):
        return _derivatives(arm, q, qd, dq, dqd, w)[0]

    # Central differences: truncation O(eps^2 f''') and round-off O(1e-16 f / eps);
    # with eps = 1e-5 on O(1) strains both are ~1e-9..1e-8 relative. 1e-6 leaves
    # margin, while a wrong derivative term is O(1).
    eps = 1e-5
    fd = (f(ARM, q + eps * dq, qd + eps * dqd) - f(ARM, q - eps * dq, qd - eps * dqd)) / (2 * eps)
    scale = float(jnp.max(jnp.abs(fd)))
    np.testing.assert_allclose(tangent, fd, rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(g_q @ dq + g_qd @ dqd, w @ fd, rtol=1e-6)
    E = ARM.young

    def young(E):
        return eqx.tree_at(lambda a: a.young, ARM, E)

    fd_E = (f(young(E * (1 + eps)), q, qd) - f(young(E * (1 - eps)), q, qd)) / (2 * eps * E)
    np.testing.assert_allclose(g_arm.young, w @ fd_E, rtol=1e-6,
                               atol=1e-6 * float(jnp.abs(w) @ jnp.abs(fd_E)) + 1e-300)
