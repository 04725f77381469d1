"""Computed torque (single rate, SPT's poles) and the robust two-rate regulator (PD+ with
integral action): exact closed loops, the discrete design, Lyapunov functions along
trajectories, the integral's fixed point under a wrong model, errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as S
from soro_spt.control import (
    ComputedTorqueController,
    FastBackstepping,
    RobustStrainRegulator,
    SetPoint,
    SlowBackstepping,
    backstepping_acceleration,
)
from soro_spt.partition import Partition, blocks, split
from soro_spt.oracles import dynamics_terms
from soro_spt.terms import ModelTerms

ARM = S.paper_arm(3, quadrature_points=2)  # cheap to compile
PART = Partition(3, fast=(0, 1), slow=(2,))
REF = SetPoint.uniform(3, [0.1, -0.2, 0.0, 1.05, 0.3, 0.0])


def _state(key, size=0.2):
    k1, k2 = jax.random.split(key)
    return (S.rest_strain(ARM) + size * jax.random.normal(k1, (ARM.dof,)),
            size * jax.random.normal(k2, (ARM.dof,)))


def _ct(tau=None):
    return ComputedTorqueController(PART, FastBackstepping(jnp.asarray(5.0), jnp.asarray(0.5)),
                                    SlowBackstepping(kr=1.0, kp=0.5), tau=tau)


# ---------------------------------------------------------------- computed torque

@pytest.mark.parametrize("tau", [None, 0.25])
def test_computed_torque_closed_loop_is_the_template(tau):
    """Exact model, law re-formed at the state: ``M^{-1}(s + u) = qdd*``, the fast pieces'
    block the backstepping template at ``eps`` of ``M`` (or the fixed ``tau``), the slow
    pieces' the slow law."""
    ctrl = _ct(tau)
    q, qd = _state(jax.random.PRNGKey(1))

    @jax.jit
    def run(ctrl, q, qd):
        terms = ModelTerms(ARM, q, qd)
        r = REF(0.0)
        held = ctrl.sample_fast(terms, 0.0, q, qd, r, ctrl.init(terms, 0.0, q, qd, r))
        qdd = S.forward_dynamics(ARM, q, qd, ctrl.torque(ModelTerms(ARM, q, qd), q, qd, held))
        M = S.mass_matrix(ARM, q)
        scale = S.perturbation_ratio(PART, M) if tau is None else tau
        (e_f, e_s), (ed_f, ed_s) = split(PART, q - r[0]), split(PART, qd)
        want_f = backstepping_acceleration(e_f, ed_f, 0.0, jnp.asarray(5.0), jnp.asarray(0.5),
                                           scale)
        want_s = backstepping_acceleration(e_s, ed_s, 0.0, jnp.asarray(0.5), jnp.asarray(1.0), 1.0)
        return split(PART, qdd), (want_f, want_s)

    (got_f, got_s), (want_f, want_s) = run(ctrl, q, qd)
    # The inversion is a Cholesky solve of M (condition ~1e4 here): 1e-9 relative.
    np.testing.assert_allclose(got_f, want_f, rtol=1e-9, atol=1e-9 * np.abs(want_f).max())
    np.testing.assert_allclose(got_s, want_s, rtol=1e-9, atol=1e-9 * np.abs(want_f).max())


def _single_rate_design(sol, ctrl, h):
    """Single-rate sampled double integrator: every piece's target re-sampled every ``h``
    (fast template at the recorded ``eps``), held in between."""
    q_d = np.asarray(REF.q)
    e, v = np.asarray(sol.q[0]) - q_d, np.asarray(sol.qd[0])
    fi, si = PART.fast_index, PART.slow_index
    es, vs = [e.copy()], [v.copy()]
    a = np.zeros_like(e)
    for i in range(len(sol.ts) - 1):
        eps = float(sol.records["eps"][i])
        a[fi] = -2 / eps * v[fi] - (1 + 5.0 / 0.5) * e[fi] / eps**2
        a[si] = -2 * v[si] - (1 + 0.5) * e[si]
        e, v = e + h * v + 0.5 * h**2 * a, v + h * a
        es.append(e.copy())
        vs.append(v.copy())
    return np.array(es) + q_d, np.array(vs)


@pytest.mark.slow
def test_computed_torque_targets_held_is_the_single_rate_design():
    """On the full plant with targets held, the loop is the single-rate discrete design
    (slow pieces re-sampled every fast period too): any error in the inversion or the
    schedule shows at 1e-9; SPT's two-rate loop differs from it."""
    h, m = 0.02, 5
    kw = dict(t1=0.5, h_fast=h, slow_every=m)
    sol = S.simulate(ARM, _ct(), REF, **kw)
    q, qd = _single_rate_design(sol, _ct(), h)
    np.testing.assert_allclose(sol.q, q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sol.qd, qd, rtol=0, atol=1e-8)
    assert sol.num_steps.tolist() == [1] * 25  # constant acceleration: one step per period
    spt = S.simulate(ARM, S.SPTController(PART, _ct().fast, _ct().slow), REF, **kw)
    assert float(jnp.max(jnp.abs(spt.q - sol.q))) > 1e-4


@pytest.mark.slow
def test_computed_torque_held_torque_approaches_the_design_as_h_shrinks():
    """Torque held: the plant drifts from the design by the stale model inside a period
    (the cancelled viscous and elastic forces go stale), an O(h) error: halving h halves
    it (ratio 0.5 +- 0.15). It is large: on this arm ~0.4 at h = 2 ms within 0.2 s, more
    than the initial error of 0.3 (the hypersensitivity of cancelling the stiff forces)."""
    devs = []
    for h in (0.002, 0.001):
        sol = S.simulate(ARM, _ct(), REF, t1=0.2, h_fast=h, slow_every=1, hold="torque")
        q, _ = _single_rate_design(sol, _ct(), h)
        devs.append(float(np.abs(np.asarray(sol.q) - q).max()))
    assert 0.35 < devs[1] / devs[0] < 0.65, devs
    assert devs[1] > 0.05, devs  # not a small effect: the hold is what this test sees


# ---------------------------------------------------------------- robust regulator

def _robust(ki=0.0, model=ARM, **kw):
    return RobustStrainRegulator.shaped(PART, model, REF.q, ki_fast=ki, ki_slow=ki, **kw)


@pytest.mark.slow
def test_robust_energy_derivative_is_the_dissipation():
    """Continuous law, exact model, no integral: along the closed loop
    ``dSigma/dt = -e_dot^T (Y + D + kd_mass M(q)) e_dot`` (the layers' storage plus the
    lossless interconnection), with ``D`` from the matrix-form oracle."""
    ctrl = _robust()
    q, qd = _state(jax.random.PRNGKey(4))

    @jax.jit
    def run(ctrl, q, qd):
        r = REF(0.0)
        held = ctrl.sample_fast(ModelTerms(ARM, q, qd), 0.0, q, qd, r,
                                ctrl.init(ModelTerms(ARM, q, qd), 0.0, q, qd, r))
        u = ctrl.torque(ModelTerms(ARM, q, qd), q, qd, held)
        qdd = S.forward_dynamics(ARM, q, qd, u)
        sigma = lambda q, qd: ctrl.lyapunov(ModelTerms(ARM, q, qd), q, qd, r)[2]  # noqa: E731
        _, dV = jax.jvp(sigma, (q, qd), (qd, qdd))
        D = dynamics_terms(ARM, q, qd).D
        M = S.mass_matrix(ARM, q)
        return dV, -(qd @ (ARM.damping * qd) + qd @ D @ qd + ctrl.kd_mass * qd @ M @ qd)

    dV, want = run(ctrl, q, qd)
    assert float(want) < 0
    np.testing.assert_allclose(dV, want, rtol=1e-8)


@pytest.mark.slow
def test_robust_lyapunov_functions_along_a_trajectory():
    """``hold="acceleration"``, exact model, no integral: the composite ``Sigma`` is
    nonincreasing at every sample (to the integrator's tolerance: the state is accurate
    to ~rtol = 1e-6 per period, so ``Sigma`` to ~2e-6 of itself), falls by orders of
    magnitude, and is the two layers' functions plus their interconnection."""
    ctrl = _robust()
    sol = S.simulate(ARM, ctrl, REF, t1=2.0, h_fast=0.02, slow_every=5)
    V, Vf, Vs = (np.asarray(x) for x in (sol.Sigma, sol.records["V_f"], sol.records["V_s"]))
    assert np.all(np.diff(V) <= 2e-6 * V[:-1] + 1e-12), np.diff(V).max()
    assert V[-1] < 1e-3 * V[0]
    assert np.all(Vf >= 0) and np.all(Vs >= 0)
    e, ed = np.asarray(sol.q - REF.q), np.asarray(sol.qd)
    k = len(sol.ts) // 3
    M = np.asarray(S.mass_matrix(ARM, sol.q[k]))
    b = blocks(PART, M)
    (e_f, e_s), (ed_f, ed_s) = split(PART, e[k]), split(PART, ed[k])
    kp = np.asarray(ctrl.kp)
    cross = ed_f @ b.H_fs @ ed_s + e_f @ kp[np.ix_(PART.fast_index, PART.slow_index)] @ e_s
    np.testing.assert_allclose(V[k], Vf[k] + Vs[k] + cross, rtol=1e-12)


@pytest.mark.parametrize("hold", ["acceleration", "torque"])
@pytest.mark.slow
def test_robust_integral_removes_the_static_error_of_a_wrong_model(hold):
    """Model: E -20 %, density +10 %, tip load +10 %. Without integral action the loop
    settles off the target by what the PD+ stiffness leaves of the static force error;
    with it the error goes to zero and the integrals converge to that force error,
    ``xi* = K_m (q^d - q*) - G_m(q^d) + s(q^d, 0)``."""
    model = S.paper_arm(3, quadrature_points=2, young=0.8 * 110e3, density=1.1 * 2000.0,
                        tip_force=(0.0, 11.0, 0.0))
    kw = dict(t1=15.0, h_fast=0.01, slow_every=10, hold=hold, model=model)
    plain = S.simulate(ARM, _robust(0.0, model), REF, **kw)
    integral = S.simulate(ARM, _robust(1.0, model), REF, **kw)
    assert float(S.final_error(plain, REF)) > 1e-2
    assert float(S.final_error(integral, REF)) < 1e-6
    zero = jnp.zeros(ARM.dof)
    ctrl = _robust(1.0, model)
    xi_star = (ctrl.feedforward(ModelTerms(model, REF.q, zero), REF(0.0))
               + S.noncontrol_forces(ARM, REF.q, zero))
    xi = np.concatenate([integral.held.xi_f, integral.held.xi_s])
    xi_star = np.concatenate(split(PART, xi_star))
    np.testing.assert_allclose(xi, xi_star, rtol=0, atol=1e-4 * np.abs(xi_star).max())


@pytest.mark.slow
def test_robust_held_restarts_a_run():
    """``held.restarted(t1)`` continues a run: 1 s + 1 s equals 2 s (integral state and
    its clock carried; tolerance: the integrator's first step differs, rtol 1e-6)."""
    ctrl = _robust(1.0)
    kw = dict(h_fast=0.02, slow_every=5, hold="torque")
    q0, qd0 = S.rest_strain(ARM), jnp.zeros(ARM.dof)
    held0 = ctrl.init(ModelTerms(ARM, q0, qd0), 0.0, q0, qd0, REF(0.0))
    whole = S.simulate(ARM, ctrl, REF, t1=2.0, held0=held0, **kw)
    first = S.simulate(ARM, ctrl, REF, t1=1.0, held0=held0, **kw)
    second = S.simulate(ARM, ctrl, REF, t1=1.0, q0=first.q[-1], qd0=first.qd[-1],
                        held0=first.held.restarted(1.0), **kw)
    assert float(jnp.max(jnp.abs(first.q[-1] - REF.q))) > 1e-3  # still moving at 1 s
    np.testing.assert_allclose(second.q[-1], whole.q[-1], rtol=0, atol=1e-6)


def test_bad_arguments():
    with pytest.raises(ValueError, match="tau must be > 0"):
        _ct(tau=-1.0)
    with pytest.raises(ValueError, match="ki_slow"):
        RobustStrainRegulator(PART, kp=1.0, ki_slow=-1.0)
    with pytest.raises(ValueError, match="kd_mass must be a scalar"):
        RobustStrainRegulator(PART, kp=1.0, kd_mass=jnp.ones(3))
    with pytest.raises(ValueError, match="feedforward_rate"):
        RobustStrainRegulator(PART, kp=1.0, feedforward_rate="medium")
    with pytest.raises(ValueError, match=r"kp must be .*\(18,\)"):
        RobustStrainRegulator(PART, kp=jnp.ones(12))
    with pytest.raises(ValueError, match="partition"):
        RobustStrainRegulator((0, 1), kp=1.0)
    # The design parameters of shaped are checked before anything is compiled.
    for bad, match in ((dict(omega=-6.0), r"omega must be positive definite \(every entry > 0\)"),
                       (dict(zeta=-1.0), r"zeta must be positive semi-definite \(every entry >= 0\)"),
                       (dict(gravity_margin=float("nan")), "gravity_margin must be finite"),
                       (dict(omega=jnp.ones(2)), "omega must be a scalar")):
        with pytest.raises(ValueError, match=match):
            RobustStrainRegulator.shaped(PART, ARM, REF.q, **bad)


@pytest.mark.slow
def test_path_shaping_bounds_the_bandwidth_at_both_ends():
    """``q_from``: ``Kp``'s inertia term is twice the parallel sum of the inertias at the
    start and the target, so ``omega^2 M_path <= 2 omega^2 M(q)`` at either end (the
    feedback's bandwidth at most ``sqrt(2) omega``); shaping at the target alone exceeds
    that bound at a start whose inertia is smaller in some direction."""
    from soro_spt.control.shaping import parallel_sum
    from soro_spt.dynamics import mass_matrix

    q0 = S.rest_strain(ARM)
    target = REF.q.at[2::6].set(jnp.pi)  # strongly bent: the inertia differs from straight
    omega = 6.0
    bw = lambda ctrl, q: float(jnp.sqrt(jnp.max(jnp.linalg.eigvals(  # noqa: E731
        jnp.linalg.solve(mass_matrix(ARM, q), ctrl.kp)).real)))
    shape = dict(gravity_margin=0.0, ki_fast=0.0, ki_slow=0.0)
    path = RobustStrainRegulator.shaped(PART, ARM, target, omega=omega, q_from=q0, **shape)
    at_target = RobustStrainRegulator.shaped(PART, ARM, target, omega=omega, **shape)
    for q in (q0, target):
        assert bw(path, q) <= np.sqrt(2.0) * omega * (1 + 1e-9)
    assert bw(at_target, target) == pytest.approx(omega, rel=1e-9)
    assert bw(at_target, q0) > np.sqrt(2.0) * omega
    A, B = mass_matrix(ARM, q0), mass_matrix(ARM, target)
    P = parallel_sum(A, B)
    np.testing.assert_allclose(np.linalg.inv(P), np.linalg.inv(A) + np.linalg.inv(B),
                               rtol=1e-8, atol=1e-8 * float(np.abs(np.linalg.inv(P)).max()))
