"""The robust regulator along a path (ScheduledStrainRegulator): the ramp, the
scheduled stiffness, the robust regulator after the ramp, Lyapunov decrease."""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as S
from soro_spt.control import RobustStrainRegulator, ScheduledStrainRegulator, SetPoint
from soro_spt.control.scheduled import smoothstep
from soro_spt.partition import Partition
from soro_spt.terms import ModelTerms

ARM = S.paper_arm(3, quadrature_points=2)  # cheap to compile
PART = Partition(3, fast=(0, 1), slow=(2,))
REF = SetPoint.uniform(3, [0.1, -0.2, 0.0, 1.05, 0.3, 0.0])
RAMP = 0.6


@functools.lru_cache(maxsize=None)
def _scheduled(ki=0.0, omega=6.0):
    """Shaped once per gain set (shaping runs op by op: seconds each)."""
    return ScheduledStrainRegulator.shaped(PART, ARM, REF.q, ramp=RAMP, omega=omega,
                                           ki_fast=ki, ki_slow=ki)


@functools.lru_cache(maxsize=None)
def _robust(ki=0.0, omega=6.0):
    return RobustStrainRegulator.shaped(PART, ARM, REF.q, omega=omega, ki_fast=ki, ki_slow=ki)


def _state(seed):
    rng = np.random.default_rng(seed)
    q = S.rest_strain(ARM) + 0.2 * jnp.asarray(rng.normal(size=ARM.dof))
    return q, jnp.asarray(rng.normal(size=ARM.dof))


def test_smoothstep_and_path_derivatives():
    x = jnp.linspace(0.05, 0.95, 7)
    s, ds, dds = smoothstep(x)
    np.testing.assert_allclose(jax.vmap(jax.grad(lambda v: smoothstep(v)[0]))(x), ds, rtol=1e-13)
    np.testing.assert_allclose(jax.vmap(jax.grad(lambda v: smoothstep(v)[1]))(x), dds,
                               rtol=1e-12, atol=1e-12)
    ends = [np.asarray(v) for v in smoothstep(jnp.asarray([0.0, 1.0]))]
    np.testing.assert_array_equal(ends[0], [0.0, 1.0])
    np.testing.assert_array_equal(ends[1], [0.0, 0.0])
    c = _scheduled()
    q0, _ = _state(0)
    t_from = 0.3
    path = lambda t: c.path(t, REF(t), q0, t_from)  # noqa: E731
    np.testing.assert_array_equal(path(t_from)[0], q0)
    np.testing.assert_allclose(path(t_from + RAMP)[0], REF.q, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(path(t_from + 2 * RAMP)[1], np.zeros(ARM.dof))
    t = jnp.asarray(t_from + 0.37 * RAMP)
    r, r_dot, r_ddot = path(t)
    np.testing.assert_allclose(jax.jacfwd(lambda t: path(t)[0])(t), r_dot, rtol=1e-12)
    np.testing.assert_allclose(jax.jacfwd(lambda t: path(t)[1])(t), r_ddot, rtol=1e-11)
    # A restarted run continues the same path.
    held = c.init(ModelTerms(ARM, q0, None), t_from, q0, jnp.zeros(ARM.dof), REF(t_from))
    moved = held.restarted(1.0)
    np.testing.assert_allclose(c.path(t - 1.0, REF(t), moved.q_from, moved.t_from)[0], r,
                               rtol=1e-12, atol=1e-15)


def test_scheduled_stiffness_gives_the_design_bandwidth_along_the_path():
    """``M(r)^{-1} (Kp(r) - kp_static) = omega^2 I`` at every point of the path, and at the
    set point ``Kp`` is the robust regulator's shaped gain."""
    omega = 4.0
    c = _scheduled(omega=omega)
    robust = _robust(omega=omega)
    np.testing.assert_allclose(c.kp, robust.kp, rtol=1e-12, atol=1e-12)
    q0 = S.rest_strain(ARM)
    mass, kp_of = eqx.filter_jit(S.mass_matrix), eqx.filter_jit(c.scheduled_kp)
    np.testing.assert_allclose(kp_of(ARM, REF.q), robust.kp, rtol=1e-12, atol=1e-9)
    for t in (0.0, 0.25 * RAMP, 0.7 * RAMP):
        r = c.path(t, REF(t), q0, 0.0)[0]
        M = np.asarray(mass(ARM, r))
        shaped = np.asarray(kp_of(ARM, r) - c.kp_static)
        np.testing.assert_allclose(np.linalg.solve(M, shaped), omega**2 * np.eye(ARM.dof),
                                   atol=1e-9 * omega**2)
    # Not trivially so: the straight rod's inertia differs from the set point's.
    assert not np.allclose(mass(ARM, q0), mass(ARM, REF.q), rtol=1e-2)


@pytest.mark.parametrize("ki", [0.0, 1.0])
def test_after_the_ramp_it_is_the_robust_regulator(ki):
    """From ``t_from + T`` on: the same samples and torques as
    :class:`RobustStrainRegulator` with the shaped gains at the set point."""
    c = _scheduled(ki)
    robust = _robust(ki)
    q0, qd0 = _state(1)
    terms0 = ModelTerms(ARM, q0, qd0)
    h_s, h_r = c.init(terms0, 0.0, q0, qd0, REF(0.0)), robust.init(terms0, 0.0, q0, qd0, REF(0.0))
    t = 2.0 * RAMP
    q, qd = _state(2)
    terms = ModelTerms(ARM, q, qd)
    for layer in ("sample_slow", "sample_fast"):
        h_s = getattr(c, layer)(terms, t, q, qd, REF(t), h_s)
        h_r = getattr(robust, layer)(terms, t, q, qd, REF(t), h_r)
    for f in ("xi_f", "xi_s", "u_s", "fb_s"):
        np.testing.assert_allclose(getattr(h_s, f), getattr(h_r, f), rtol=1e-12, atol=1e-12,
                                   err_msg=f)
    q1, qd1 = _state(3)
    t1 = ModelTerms(ARM, q1, qd1)
    for law in ("torque", "held_torque"):
        np.testing.assert_allclose(getattr(c, law)(t1, q1, qd1, h_s),
                                   getattr(robust, law)(t1, q1, qd1, h_r), rtol=1e-12,
                                   atol=1e-9, err_msg=law)
    # During the ramp it is not: the reference and the stiffness differ.
    early = c.sample_fast(terms, 0.5 * RAMP, q, qd, REF(0.5 * RAMP),
                          c.init(terms0, 0.0, q0, qd0, REF(0.0)))
    assert not np.allclose(early.ref[0], REF.q)
    assert not np.allclose(early.kp_t, c.kp)


@pytest.mark.slow
def test_follows_the_path_and_sigma_decreases_after_the_ramp():
    """``hold="acceleration"``, exact model, no integral, from the straight rod: the arm
    stays near the path during the ramp, and from ``T`` on the robust regulator's ``Sigma``
    is nonincreasing at every sample (to the integrator's tolerance) and falls by orders
    of magnitude."""
    c = _scheduled()
    sol = S.simulate(ARM, c, REF, t1=2.0, h_fast=0.02, slow_every=5)
    ts = np.asarray(sol.ts)
    q0 = np.asarray(sol.q[0])
    r = np.stack([np.asarray(c.path(t, REF(t), q0, 0.0)[0]) for t in ts])
    lag = np.max(np.abs(np.asarray(sol.q) - r), axis=1)
    e0 = np.max(np.abs(q0 - np.asarray(REF.q)))
    assert np.max(lag[ts <= RAMP]) < 0.5 * e0, (lag.max(), e0)
    V = np.asarray(sol.Sigma)
    after = V[np.asarray(sol.sample_times) >= RAMP]
    assert np.all(np.diff(after) <= 2e-6 * after[:-1] + 1e-12), np.diff(after).max()
    assert V[-1] < 1e-3 * V[0]
    assert float(S.final_error(sol, REF)) < 1e-2 * e0


def test_a_ramp_must_be_positive():
    with pytest.raises(ValueError, match="ramp must be > 0"):
        ScheduledStrainRegulator.shaped(PART, ARM, REF.q, ramp=0.0)


def test_decomposed_plant_needs_a_coupling():
    """The robust laws have a partition but no fast/slow coupling: the decomposed plant
    is refused before anything compiles (the experiments run them on the full plant
    only: tests/test_experiments.py)."""
    spt = S.SPTController(PART, S.FastBackstepping(5.0, 0.5))
    assert spt.decomposable
    for c in (_scheduled(), _robust()):
        assert not c.decomposable
        with pytest.raises(ValueError, match="partition and coupling"):
            S.simulate(ARM, c, REF, t1=0.1, plant="decomposed")
    assert not S.PDController(5.0, 0.5).decomposable
