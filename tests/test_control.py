"""Controllers: the backstepping Lyapunov identities, computed torque, PD passivity, errors."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as S
from soro_spt.control import (
    FastBackstepping,
    PDController,
    SetPoint,
    SlowBackstepping,
    SPTController,
    Trajectory,
    backstepping_acceleration,
    backstepping_dissipation,
    backstepping_lyapunov,
    check_reference,
    gravity_and_tip,
)
from soro_spt.dynamics import solve_mass
from soro_spt.oracles import dynamics_terms
from soro_spt.partition import Partition, blocks, merge, split

KEY = jax.random.PRNGKey(3)


def _spd(key, d, scale=1.0):
    A = jax.random.normal(key, (d, d))
    return scale * (A @ A.T / d + 0.5 * jnp.eye(d))


def _state(arm, key, size=0.2):
    k1, k2 = jax.random.split(key)
    q = S.rest_strain(arm) + size * jax.random.normal(k1, (arm.dof,))
    return q, size * jax.random.normal(k2, (arm.dof,))


def _wave(num_pieces):
    """A smooth time-varying strain reference with a closed form."""
    base = jnp.tile(jnp.array([0.1, -0.2, 0.3, 1.0, 0.2, -0.1]), num_pieces)
    amp = 0.05 * jnp.cos(jnp.arange(6.0 * num_pieces))
    return Trajectory(lambda t: base + amp * jnp.sin(3.0 * t + 0.4))


# ---------------------------------------------------------------- template

@pytest.mark.parametrize("gains", ["scalar", "diagonal", "matrix"])
def test_template_lyapunov_derivative_is_exact(gains):
    """Under ``qdd = qdd*``: ``dV/dt = -(e^T Kp e + z^T Kq z) / tau`` (any SPD gains, tau)."""
    d, tau = 7, 0.37
    ks = jax.random.split(KEY, 6)
    kp, kq = {"scalar": (jnp.array(3.0), jnp.array(0.7)),
              "diagonal": (jnp.abs(jax.random.normal(ks[0], (d,))) + 0.1,
                           jnp.abs(jax.random.normal(ks[1], (d,))) + 0.1),
              "matrix": (_spd(ks[0], d, 2.0), _spd(ks[1], d))}[gains]
    q_d, qd_d, qdd_d = (jax.random.normal(k, (d,)) for k in ks[2:5])
    q, qd = q_d + jax.random.normal(ks[5], (d,)), qd_d + 0.3
    qdd = backstepping_acceleration(q - q_d, qd - qd_d, qdd_d, kp, kq, tau)
    # d/dt of V(q - q_d(t), qd - qd_d(t)) along (qd, qdd) and (qd_d, qdd_d).
    _, V_dot = jax.jvp(lambda e, ed: backstepping_lyapunov(e, ed, kp, kq, tau),
                       (q - q_d, qd - qd_d), (qd - qd_d, qdd - qdd_d))
    expected = -backstepping_dissipation(q - q_d, qd - qd_d, kp, kq, tau) / tau
    np.testing.assert_allclose(V_dot, expected, rtol=1e-12)
    assert expected < 0


# ---------------------------------------------------------------- subsystem models

ARM = S.paper_arm(3, quadrature_points=2)  # cheap: the identities do not need accuracy
PART = Partition(3, fast=(0, 2), slow=(1,))  # non-contiguous on purpose


def _controller():
    k = jax.random.split(KEY, 3)
    fast = FastBackstepping(kp=_spd(k[0], 12, 5.0), kd=jnp.linspace(0.3, 0.8, 12))
    slow = SlowBackstepping(kr=_spd(k[1], 6), kp=jnp.array(2.0), tau=jnp.array(0.8))
    return SPTController(PART, fast, slow, lam=0.3)


def _along(field, values, y0, ts):
    """Integrate a subsystem model tightly and evaluate ``values(t, *y)`` on ``ts`` (one jit)."""

    @jax.jit
    def run(y0, ts):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(field), diffrax.Dopri5(), ts[0], ts[-1], 1e-3, y0,
            saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-12), max_steps=20000)
        return jax.vmap(values)(ts, *sol.ys)

    return run(y0, ts)


def _check_along(ts, V, dissipation, tau, rtol):
    """Compare a centred finite difference of ``V(t)`` with ``-dissipation / tau``."""
    h = ts[1] - ts[0]
    dV = (V[2:] - V[:-2]) / (2 * h)
    want = -dissipation[1:-1] / tau
    np.testing.assert_allclose(dV, want, rtol=rtol, atol=rtol * np.abs(want).max())
    assert np.all(want < 0)


@pytest.mark.slow
def test_fast_law_lyapunov_along_fast_subsystem():
    """Fast subsystem (slow frozen, held slow acceleration), eps frozen at the sample:
    ``dV_2/dt = -(e^T Kp e + z^T Kd z) / eps`` along the closed loop."""
    ctrl, ref = _controller(), _wave(3)
    q0, qd0 = _state(ARM, jax.random.PRNGKey(7))
    (q_f0, q_s), (qd_f0, qd_s) = split(PART, q0), split(PART, qd0)
    a_s_hold = jnp.linspace(-1.0, 1.0, 6)
    eps = ctrl.eps(S.mass_matrix(ARM, q0))

    def field(t, y, args):
        q_f, qd_f = y
        q, qd = merge(PART, q_f, q_s), merge(PART, qd_f, qd_s)
        M, s = S.mass_and_forces(ARM, q, qd)
        a_f = ctrl.fast_acceleration(q, qd, ref(t), eps)
        u_f = ctrl.fast_control(M, s, a_f, a_s_hold)
        b = blocks(PART, M)
        return qd_f, solve_mass(b.H_f, split(PART, s)[0] + u_f - b.H_fs @ a_s_hold)

    def values(t, q_f, qd_f):
        q_d, qd_d, _ = (split(PART, x)[0] for x in ref(t))
        e, ed = q_f - q_d, qd_f - qd_d
        return (ctrl.fast.lyapunov(e, ed, eps),
                backstepping_dissipation(e, ed, ctrl.fast.kp, ctrl.fast.kd, eps))

    ts = jnp.linspace(0.0, 0.05, 41)
    V, diss = _along(field, values, (q_f0, qd_f0), ts)
    _check_along(np.asarray(ts), np.asarray(V), np.asarray(diss), float(eps), rtol=2e-4)


def test_slow_law_lyapunov_along_slow_subsystem():
    """Slow subsystem (fast frozen, held fast acceleration), ``tau``, ``Kp_s``, ``Kr`` SPD:
    ``dV_3/dt = -(e^T Kp e + z^T Kr z) / tau``."""
    ctrl, ref = _controller(), _wave(3)
    q0, qd0 = _state(ARM, jax.random.PRNGKey(8))
    (q_f, q_s0), (qd_f, qd_s0) = split(PART, q0), split(PART, qd0)
    a_f_hold = jnp.linspace(2.0, -1.0, 12)
    tau = ctrl.slow.tau

    def field(t, y, args):
        q_s, qd_s = y
        q, qd = merge(PART, q_f, q_s), merge(PART, qd_f, qd_s)
        M, s = S.mass_and_forces(ARM, q, qd)
        u_s = ctrl.slow_control(M, s, ctrl.slow_acceleration(q, qd, ref(t)), a_f_hold)
        b = blocks(PART, M)
        return qd_s, solve_mass(b.H_s, split(PART, s)[1] + u_s - b.H_sf @ a_f_hold)

    def values(t, q_s, qd_s):
        q_d, qd_d, _ = (split(PART, x)[1] for x in ref(t))
        e, ed = q_s - q_d, qd_s - qd_d
        return (ctrl.slow.lyapunov(e, ed),
                backstepping_dissipation(e, ed, ctrl.slow.kp, ctrl.slow.kr, tau))

    ts = jnp.linspace(0.0, 0.2, 41)
    V, diss = _along(field, values, (q_s0, qd_s0), ts)
    _check_along(np.asarray(ts), np.asarray(V), np.asarray(diss), float(tau), rtol=2e-4)


def test_composite_with_exact_coupling_is_computed_torque():
    """Continuous sampling, exact coupling: ``M^{-1}(s + u) = qdd* = [qdd_f*; qdd_s*]``."""
    ctrl, ref = _controller(), _wave(3)
    q, qd = _state(ARM, jax.random.PRNGKey(11))

    @jax.jit
    def run(ctrl, q, qd):
        M, s = S.mass_and_forces(ARM, q, qd)
        r = ref(0.3)
        qdd = S.forward_dynamics(ARM, q, qd, ctrl.control(M, s, q, qd, r))
        eps = ctrl.eps(M)
        want = merge(PART, ctrl.fast_acceleration(q, qd, r, eps), ctrl.slow_acceleration(q, qd, r))
        e_f, ed_f, qdd_f = (split(PART, x)[0] for x in (q - r[0], qd - r[1], r[2]))
        template = backstepping_acceleration(e_f, ed_f, qdd_f, ctrl.fast.kp, ctrl.fast.kd, eps)
        target = ctrl.target_acceleration(M, q, qd, r)
        return qdd, want, target, template, ctrl.lyapunov(M, q, qd, r)

    qdd, want, target, template, (V2, V3, Sigma) = run(ctrl, q, qd)
    np.testing.assert_allclose(qdd, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    np.testing.assert_allclose(target, want, rtol=1e-14)
    # The closed loop then follows the template: each block is its own backstepping law.
    np.testing.assert_allclose(split(PART, qdd)[0], template, rtol=1e-9,
                               atol=1e-9 * np.abs(want).max())
    np.testing.assert_allclose(Sigma, 0.7 * V2 + 0.3 * V3, rtol=1e-14)


# ---------------------------------------------------------------- PD

def test_pd_target_is_an_equilibrium_and_V_dissipates():
    """With the compensation the target is an equilibrium, and along the closed loop
    ``dV/dt = -qd^T (Y + Kd + D) qd`` (passivity, skew ``Mdot - 2C``)."""
    arm = S.paper_arm(3, quadrature_points=2)
    ref = SetPoint.uniform(3, [0.0, 0.3, -0.2, 1.1, 0.4, 0.1])
    pd = PDController(kp=jnp.linspace(1.0, 3.0, 18), kd=_spd(KEY, 18, 0.5))
    q, qd = _state(arm, jax.random.PRNGKey(5))

    @jax.jit
    def run(pd, q, qd):
        r = ref(0.0)
        zero = jnp.zeros(18)
        at_target = S.forward_dynamics(arm, r[0], zero, pd.control(arm, r[0], zero, r))
        qdd = S.forward_dynamics(arm, q, qd, pd.control(arm, q, qd, r))
        _, V_dot = jax.jvp(lambda q, qd: pd.lyapunov(arm, S.mass_matrix(arm, q), q, qd, r),
                           (q, qd), (qd, qdd))
        D = dynamics_terms(arm, q, qd).D
        return at_target, V_dot, -(qd @ (arm.damping * qd) + qd @ (pd.kd @ qd) + qd @ D @ qd)

    at_target, V_dot, want = run(pd, q, qd)
    np.testing.assert_allclose(at_target, 0.0, atol=1e-9)
    np.testing.assert_allclose(V_dot, want, rtol=1e-8)


def test_gravity_and_tip_matches_matrix_form():
    arm = S.paper_arm(3, quadrature_points=2)
    q, _ = _state(arm, jax.random.PRNGKey(2))

    @jax.jit
    def run(q):
        terms = dynamics_terms(arm, q, jnp.zeros(18))
        return gravity_and_tip(arm, q), terms.gravity + terms.tip

    got, want = run(q)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------- references

def test_trajectory_derivatives_and_reference_checks():
    traj = _wave(2)
    q, qd, qdd = traj(0.7)
    base = jnp.tile(jnp.array([0.1, -0.2, 0.3, 1.0, 0.2, -0.1]), 2)
    amp = 0.05 * jnp.cos(jnp.arange(12.0))
    np.testing.assert_allclose(q, base + amp * jnp.sin(2.5), rtol=1e-14)
    np.testing.assert_allclose(qd, 3 * amp * jnp.cos(2.5), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(qdd, -9 * amp * jnp.sin(2.5), rtol=1e-13, atol=1e-15)
    check_reference(S.paper_arm(2), traj)
    with pytest.raises(ValueError, match=r"each of shape \(18,\) for a 3-piece arm"):
        check_reference(S.paper_arm(3), traj)
    with pytest.raises(ValueError, match="must be callable"):
        check_reference(S.paper_arm(2), jnp.zeros(12))
    with pytest.raises(ValueError, match=r"SetPoint.q must have shape \(6N,\)"):
        SetPoint(jnp.zeros(7))
    with pytest.raises(ValueError, match=r"strain must have shape \(6,\)"):
        SetPoint.uniform(2, [0, 0, 1])


# ---------------------------------------------------------------- gains

@pytest.mark.parametrize("make, match", [
    (lambda: FastBackstepping(-1.0, 0.5), "FastBackstepping.kp must be positive definite"),
    (lambda: FastBackstepping(1.0, jnp.array([1.0, 0.0])), "FastBackstepping.kd must be positive"),
    (lambda: FastBackstepping(jnp.array([[1.0, 2.0], [2.0, 1.0]]), 1.0),
     "FastBackstepping.kp must be positive definite, but its smallest eigenvalue is -1"),
    (lambda: FastBackstepping(jnp.array([[1.0, 0.5], [0.0, 1.0]]), 1.0), "must be symmetric"),
    (lambda: FastBackstepping(jnp.ones((2, 3)), 1.0), r"got shape \(2, 3\)"),
    (lambda: FastBackstepping(jnp.nan, 1.0), "must be finite"),
    (lambda: SlowBackstepping(kp=-0.1), "SlowBackstepping.kp must be positive semi-definite"),
    (lambda: SlowBackstepping(kr=0.0), "SlowBackstepping.kr must be positive definite"),
    (lambda: SlowBackstepping(tau=jnp.ones(2)), "tau must be a scalar"),
    (lambda: SPTController(Partition.proximal(3, 2), FastBackstepping(jnp.ones(6), 1.0)),
     r"SPTController.fast.kp must be a scalar, \(12,\) or \(12, 12\)"),
    (lambda: SPTController(Partition.proximal(3, 2), FastBackstepping(1.0, 1.0),
                           SlowBackstepping(kr=jnp.ones(12))), r"slow.kr must be .*\(6,\)"),
    (lambda: SPTController(Partition.proximal(3, 2), FastBackstepping(1.0, 1.0), lam=1.0),
     r"lam must lie in \(0, 1\)"),
    (lambda: SPTController((0, 1), FastBackstepping(1.0, 1.0)), "must be a Partition"),
    (lambda: PDController(1.0, -2.0), "PDController.kd must be positive definite"),
])
def test_bad_gains(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_batched_gains_build_under_vmap():
    """Batches are built with ``filter_vmap`` (traced values skip the value checks)."""
    kps = jnp.array([1.0, 5.0, 10.0])
    fast = eqx.filter_vmap(FastBackstepping)(kps, 0.5 * kps)
    assert fast.kp.shape == (3,)
    ctrl = eqx.filter_vmap(lambda f: SPTController(Partition.proximal(3, 2), f))(fast)
    e = jnp.ones(12)
    a = eqx.filter_vmap(lambda c: c.fast.acceleration(e, 0 * e, 0 * e, 0.5))(ctrl)
    np.testing.assert_allclose(a[:, 0], -(1 + 2.0) / 0.25)  # kp / kd = 2 for all members
