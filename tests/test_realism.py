"""Realism in the loop: torque hold for every controller, saturation, seeded measurement
noise, measurement delay, and their argument checks.

A probe controller defined here (not in the library) records what it measured: the
protocol lets a new controller run without any change to the simulator.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as S

ARM = S.paper_arm(2, quadrature_points=2)
REF = S.SetPoint.uniform(2, [0.0, 0.0, 0.0, 1.0, 0.3, 0.0])
PD = S.PDController(5.0, 0.5)


class Probe(S.Controller):
    """Compensated PD that records the measured state it was given at every sample."""

    kp: jax.Array = eqx.field(converter=jnp.asarray, default=5.0)

    def check(self, arm):
        pass

    def init(self, terms, t, q, qd, ref):
        return ref[0]

    def sample_fast(self, terms, t, q, qd, ref, held):
        return ref[0]

    def torque(self, terms, q, qd, held):
        return -self.kp * (q - held) - qd + terms.arm.stiffness * (held - S.rest_strain(terms.arm)) \
            - terms.gravity_and_tip()

    def diagnostics(self, terms, q, qd, ref, held):
        return dict(q=q, qd=qd)


class SlowProbe(Probe):
    """The probe with a slow layer: it holds the time and ``tr M`` of its last slow sample
    (its torque ignores them)."""

    has_slow_layer = True

    def init(self, terms, t, q, qd, ref):
        return ref[0], jnp.asarray(-1.0, q.dtype), jnp.zeros((), q.dtype)

    def sample_slow(self, terms, t, q, qd, ref, held):
        return held[0], jnp.asarray(t, q.dtype), jnp.trace(terms.mass_matrix())

    def sample_fast(self, terms, t, q, qd, ref, held):
        return (ref[0],) + held[1:]

    def torque(self, terms, q, qd, held):
        return super().torque(terms, q, qd, held[0])

    def diagnostics(self, terms, q, qd, ref, held):
        return dict(t_slow=held[1], trace_slow=held[2], trace=jnp.trace(terms.mass_matrix()))


class SharedSlowProbe(SlowProbe):
    slow_terms = (S.ModelTerms.mass_matrix,)  # formed once for both layers at a slow instant


@pytest.mark.slow
def test_a_slow_layer_samples_at_slow_instants_only_and_reads_the_same_model():
    """A new two-rate controller: its slow layer runs at the slow instants only (the
    held time), before the fast layer, on the same state; declaring what it reads
    (``slow_terms``: shared with the fast layer) or not (formed again inside its branch)
    gives the same run."""
    m = 3
    kw = dict(t1=0.12, h_fast=0.01, slow_every=m, hold="torque")
    runs = [S.simulate(ARM, c(), REF, **kw) for c in (SlowProbe, SharedSlowProbe)]
    k = np.arange(12)
    for sol in runs:
        assert int(sol.status) == 0 and sol.records["t_slow"].shape == (12,)
        np.testing.assert_allclose(sol.records["t_slow"], 0.01 * m * (k // m), rtol=0, atol=1e-15)
        trace = np.asarray(sol.records["trace"])
        assert np.ptp(trace) > 0  # the state, hence M, moves between slow instants
        np.testing.assert_allclose(sol.records["trace_slow"], trace[(k // m) * m], rtol=1e-14)
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_allclose(runs[0].records["trace_slow"], runs[1].records["trace_slow"],
                               rtol=1e-14)


@pytest.mark.slow
def test_a_new_controller_runs_unchanged_and_sees_the_true_state_by_default():
    sol = S.simulate(ARM, Probe(), REF, t1=0.2, h_fast=0.01, slow_every=2)
    assert int(sol.status) == 0
    np.testing.assert_array_equal(sol.records["q"], sol.q[:-1])  # one record per sample
    # Its law is PD with Kd = 1: the same closed loop as the library's PDController.
    pd = S.simulate(ARM, S.PDController(5.0, 1.0), REF, t1=0.2, h_fast=0.01, slow_every=2)
    np.testing.assert_allclose(sol.q, pd.q, rtol=0, atol=1e-12)


def test_delay_shows_the_state_whole_periods_old():
    d = 3
    sol = S.simulate(ARM, Probe(), REF, t1=0.2, h_fast=0.01, slow_every=2, delay=d * 0.01)
    seen, true = np.asarray(sol.records["q"]), np.asarray(sol.q[:-1])
    np.testing.assert_array_equal(seen[d:], true[:-d])
    np.testing.assert_array_equal(seen[:d], np.repeat(true[:1], d, 0))  # the initial state


@pytest.mark.slow
def test_noise_is_seeded_gaussian_and_vmaps_over_keys():
    std = 1e-3
    kw = dict(t1=0.4, h_fast=0.01, slow_every=2, hold="torque")
    # Torque hold: the noisy sample is what acts (with hold="acceleration" the torque
    # between samples is re-formed at the true state). One program, vmapped over keys.
    run = eqx.filter_jit(eqx.filter_vmap(lambda key: S.simulate(
        ARM, Probe(), REF, noise=S.Noise(key, q_std=std, qd_std=2 * std), **kw)))
    k0, k1, k2 = jax.random.key(0), *jax.random.split(jax.random.key(1), 2)
    keys = jax.vmap(jax.random.wrap_key_data)(
        jnp.stack([jax.random.key_data(k) for k in (k0, k0, k1, k2)]))
    sols, again = run(keys), run(keys)
    plain = S.simulate(ARM, Probe(), REF, **kw)
    assert sols.q.shape == (4,) + plain.q.shape and np.all(np.asarray(sols.status) == 0)
    np.testing.assert_array_equal(sols.q, again.q)  # reproducible across calls
    np.testing.assert_array_equal(sols.q[0], sols.q[1])  # and within a batch
    assert np.abs(np.asarray(sols.q[2] - sols.q[3])).max() > 0  # different keys differ
    assert np.abs(np.asarray(sols.q[0] - sols.q[2])).max() > 0
    n_q = np.asarray(sols.records["q"][0] - sols.q[0, :-1])
    n_qd = np.asarray(sols.records["qd"][0] - sols.qd[0, :-1])
    # 40 samples x 12 strains: mean within 4 sigma / sqrt(480), std within 15 %.
    for noise, s in ((n_q, std), (n_qd, 2 * std)):
        assert abs(noise.mean()) < 4 * s / np.sqrt(noise.size)
        assert abs(noise.std() / s - 1) < 0.15
    # Zero standard deviations: exactly the run without noise.
    zero = S.simulate(ARM, Probe(), REF, noise=S.Noise(k0), **kw)
    np.testing.assert_array_equal(zero.q, plain.q)


@pytest.mark.slow
def test_torque_hold_converges_to_the_continuous_law_at_first_order():
    """A zero-order hold of period h differs from the continuously re-formed law by O(h)
    (PD; SPT's torque hold is checked against its schedule in tests/test_simulate.py)."""
    controller, kw = PD, dict(t1=0.2, slow_every=1)
    cont = S.simulate(ARM, controller, REF, h_fast=0.002, **kw)
    gaps = []
    for h in (0.004, 0.002):
        held = S.simulate(ARM, controller, REF, h_fast=h, hold="torque", **kw)
        assert int(held.status) == 0
        # The held torque is constant over each period: u[k] is what acted on [t_k, t_k+1).
        gaps.append(float(jnp.max(jnp.abs(held.q[-1] - cont.q[-1]))))
    assert gaps[1] < 0.7 * gaps[0] and gaps[1] > 0.3 * gaps[0], gaps


@pytest.mark.slow
def test_saturation_bounds_the_applied_force():
    free = S.simulate(ARM, PD, REF, t1=0.2, h_fast=0.01, slow_every=2, hold="torque")
    peak = float(jnp.max(jnp.abs(free.u)))
    cap = 0.5 * peak
    sat = S.simulate(ARM, PD, REF, t1=0.2, h_fast=0.01, slow_every=2, hold="torque", u_max=cap)
    assert float(jnp.max(jnp.abs(sat.u))) <= cap * (1 + 1e-12)
    assert float(jnp.max(jnp.abs(sat.q - free.q))) > 1e-6  # it acted
    # A scalar cap is that cap on every generalised force (and the same program).
    same = S.simulate(ARM, PD, REF, t1=0.2, h_fast=0.01, slow_every=2, hold="torque",
                      u_max=jnp.full(12, cap))
    np.testing.assert_array_equal(same.q, sat.q)
    loose = S.simulate(ARM, PD, REF, t1=0.2, h_fast=0.01, slow_every=2, hold="torque",
                       u_max=jnp.full(12, 10 * peak))
    np.testing.assert_array_equal(loose.q, free.q)


def test_bad_realism_arguments():
    kw = dict(t1=0.2, h_fast=0.01, slow_every=2)
    with pytest.raises(ValueError, match=r"u_max must be > 0"):
        S.simulate(ARM, PD, REF, u_max=-1.0, **kw)
    with pytest.raises(ValueError, match=r"u_max must be a scalar or have shape \(12,\)"):
        S.simulate(ARM, PD, REF, u_max=jnp.ones(3), **kw)
    with pytest.raises(ValueError, match=r"delay = 0.015 must be a non-negative integer multiple "
                                         r"of h_fast = 0.01"):
        S.simulate(ARM, PD, REF, delay=0.015, **kw)
    with pytest.raises(ValueError, match="delay must be >= 0"):
        S.simulate(ARM, PD, REF, delay=-0.01, **kw)
    with pytest.raises(TypeError, match="Noise.key must be a jax.random key"):
        S.Noise(jnp.zeros(2), 1e-3)
    with pytest.raises(ValueError, match="Noise.q_std must be finite and >= 0"):
        S.Noise(jax.random.key(0), -1.0)
    with pytest.raises(TypeError, match="noise must be a soro_spt.Noise"):
        S.simulate(ARM, PD, REF, noise=jax.random.key(0), **kw)
    with pytest.raises(TypeError, match="solver must be a diffrax solver"):
        S.simulate(ARM, PD, REF, solver="kvaerno5", **kw)
    with pytest.raises(ValueError, match=r"PDController.kp must be a scalar, \(12,\)"):
        S.simulate(ARM, S.PDController(jnp.ones(5), 1.0), REF, **kw)
