"""Noise and delay in the analysis and in the law: the sampled loop's linearisation with
the delay line in its state (soro_spt.analysis.period_map(delay=)), its stationary error
covariance under white measurement noise (soro_spt.analysis.noise_floor), checked
against soro_spt.simulate's own delay and noise; the estimator soro_spt.control.Estimated.

The loop of the slow checks: the 2-piece arm, the robust regulator shaped at omega = 20
(stable with one period of delay) and 40 rad/s (unstable with it), torques held at
h_f = 10 ms, m = 2. The period maps are built with ``noise_inputs=True`` and share one
compiled program; the simulations share another (zero noise is the noise-free run).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt
from soro_spt import analysis, measures
from soro_spt.analysis.sensor import Sensed
from soro_spt.control import Estimated
from soro_spt.control.kalman import filter_riccati, kalman_gain

import helpers

H, M = 0.01, 2
RUN = dict(h_fast=H, slow_every=M, hold="torque")
#: The horizon of every run of the delayed loops (static: one program for all of them).
T_RUN = 20.0
NOISE = dict(q_std=1e-4, qd_std=1e-3)


# ---------------------------------------------------------------- the linear algebra

def test_discrete_lyapunov_doubling_solves_it_and_matches_kronecker():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((7, 7))
    A *= 0.97 / analysis.spectral_radius(A)[0]
    B = rng.standard_normal((7, 3))
    Q = B @ B.T
    P = analysis.discrete_lyapunov(A, Q)
    np.testing.assert_allclose(P, A @ P @ A.T + Q, rtol=0, atol=1e-10 * np.abs(P).max())
    np.testing.assert_allclose(P, analysis.discrete_lyapunov(A, Q, method="kronecker"),
                               rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="spectral radius < 1"):
        analysis.discrete_lyapunov(1.01 * A / 0.97, Q)
    with pytest.raises(ValueError, match="method must be"):
        analysis.discrete_lyapunov(A, Q, method="schur")


def test_filter_riccati_solves_the_filter_equation():
    """An unstable, lightly observed system (one eigenvalue 1.1, one random walk)."""
    rng = np.random.default_rng(2)
    A = np.diag([1.1, 1.0, 0.5, -0.3]) + 0.1 * rng.standard_normal((4, 4))
    C = rng.standard_normal((2, 4))
    B = rng.standard_normal((4, 4))
    Q, R = B @ B.T * 0.01, np.diag([0.1, 0.2])
    P = np.asarray(filter_riccati(A, C, Q, R))
    S = C @ P @ C.T + R
    rhs = A @ P @ A.T - A @ P @ C.T @ np.linalg.solve(S, C @ P @ A.T) + Q
    np.testing.assert_allclose(P, rhs, rtol=1e-10, atol=1e-12)
    L = np.asarray(kalman_gain(A, C, Q, R))
    # the filter's error dynamics x - x_hat: (I - L C) A, stable
    assert analysis.spectral_radius((np.eye(4) - L @ C) @ A)[0] < 1


# ---------------------------------------------------------------- bad input, before compiling

def test_bad_noise_and_delay_raise_before_compiling():
    arm, partition, ref = helpers.setup()
    pd = soro_spt.PDController(5.0, 0.5)
    with pytest.raises(ValueError, match=r"delay must be a whole number of fast periods "
                                         r"\(h_fast = 0.01 s\), got delay = 0.015 s"):
        analysis.period_map(arm, pd, ref, h_fast=0.01, delay=0.015)
    with pytest.raises(ValueError, match="delay must be a finite number >= 0 s, got -0.01"):
        analysis.period_map(arm, pd, ref, h_fast=0.01, delay=-0.01)
    with pytest.raises(ValueError, match=r"\['noise'\] are set by the linearisation"):
        analysis.period_map(arm, pd, ref, h_fast=0.01, noise=object())
    for bad, match in ((dict(q_std=-1e-4), r"q_std must be finite and >= 0, got -0.0001"),
                       (dict(qd_std=float("nan")), r"qd_std must be finite and >= 0, got nan"),
                       (dict(qd_std=np.ones(3)), r"qd_std must be a scalar or have shape \(12,\)"),
                       (dict(q_std="a"), "q_std must be a number")):
        levels = dict(NOISE, **bad)
        with pytest.raises(ValueError, match=match):
            analysis.noise_floor(arm, pd, ref, h_fast=0.01, **levels)
    with pytest.raises(ValueError, match="seed must be an integer, got 0.5"):
        analysis.noise_floor(arm, pd, ref, h_fast=0.01, seed=0.5, **NOISE)
    with pytest.raises(ValueError, match="Estimated.design: q_std must be finite and > 0"):
        Estimated.design(pd, arm, ref, h_fast=0.01, q_std=0.0, qd_std=1e-3)
    with pytest.raises(ValueError, match="Estimated.design: delay must be a whole number"):
        Estimated.design(pd, arm, ref, h_fast=0.01, delay=0.005, **NOISE)
    with pytest.raises(ValueError, match="Estimated.design: disturbance_std must be finite"):
        Estimated.design(pd, arm, ref, h_fast=0.01, disturbance_std=-1.0, **NOISE)
    with pytest.raises(TypeError, match="inner must be a soro_spt.control.Controller"):
        Estimated.design("pd", arm, ref, h_fast=0.01, **NOISE)


# ---------------------------------------------------------------- the delayed, noisy loop

def _robust(omega):
    arm, partition, ref = helpers.setup()
    return soro_spt.RobustStrainRegulator.shaped(partition, arm, ref.q, omega=omega,
                                                 ki_fast=1.0, ki_slow=1.0)


@pytest.fixture(scope="module")
def delayed_maps():
    """The period maps of the two loops with one period of delay (one program)."""
    arm, _, ref = helpers.setup()
    return {omega: analysis.period_map(arm, _robust(omega), ref, delay=H, noise_inputs=True,
                                       **RUN) for omega in (20.0, 40.0)}


def _run(omega, pm, dz=None, noise=None):
    """``simulate`` with its own delay line (one period) from the fixed point of ``pm``
    plus ``dz`` in ``q``; ``noise``: (key, q_std, qd_std) or none (zero noise: the same
    program)."""
    arm, _, ref = helpers.setup()
    n = pm.n
    q0 = jnp.asarray(pm.z[:n] + (0.0 if dz is None else dz))
    key, q_std, qd_std = noise or (jax.random.key(0), 0.0, 0.0)
    return soro_spt.simulate(arm, _robust(omega), ref, t1=T_RUN, q0=q0,
                             qd0=jnp.asarray(pm.z[n:2 * n]), held0=pm.held.inner, delay=H,
                             noise=soro_spt.Noise(key, q_std=q_std, qd_std=qd_std),
                             throw=False, **RUN)


@pytest.mark.slow
def test_spectral_radius_with_delay_predicts_whether_the_delayed_loop_settles(delayed_maps):
    """Radius < 1 iff simulate(..., delay=h_f) returns to the target from a small
    perturbation: omega = 20 settles, omega = 40 does not."""
    _, _, ref = helpers.setup()
    dz = 1e-4 * np.random.default_rng(0).standard_normal(helpers.PIECES * 6)
    rho = {omega: pm.spectral_radius for omega, pm in delayed_maps.items()}
    assert rho[20.0] < 1 < rho[40.0]
    for omega, pm in delayed_maps.items():
        assert pm.residual < 1e-9 and pm.delay == 1
        assert pm.noise_jacobian.shape == (pm.z.size, M * 2 * pm.n)
        sol = _run(omega, pm, dz)
        err = np.asarray(measures.strain_error(sol, ref))
        settled = int(sol.status) == 0 and err[-1] < 0.02 * err[0]
        assert settled == (rho[omega] < 1), (omega, rho[omega], int(sol.status), err[-1])


@pytest.mark.slow
def test_noise_floor_matches_a_long_noisy_delayed_run(delayed_maps):
    """The stationary strain error under noise (q_std = 1e-4, qd_std = 1e-3) and one
    period of delay: its RMS, per strain and over strains, and the mean of
    max_i |q_i - q^d_i| at the slow instants of a 20 s run (after 5 s) within a factor
    2 of the Lyapunov equation's prediction."""
    pm = delayed_maps[20.0]
    floor = analysis.floor_of(pm, **NOISE)
    sol = _run(20.0, pm, noise=(jax.random.key(7), NOISE["q_std"], NOISE["qd_std"]))
    assert int(sol.status) == 0
    e = (np.asarray(sol.q) - pm.z[:pm.n])[::M][int(5.0 / (H * M)):]
    rms = np.sqrt((e**2).mean(0))
    assert 0.5 < np.sqrt((rms**2).mean()) / floor.rms < 2
    big = floor.strain_rms > 0.1 * floor.strain_rms.max()
    ratio = rms[big] / floor.strain_rms[big]
    assert np.all((ratio > 0.5) & (ratio < 2)), ratio
    assert 0.5 < np.abs(e).max(1).mean() / floor.final_error < 2


@pytest.mark.slow
def test_sensed_controller_is_the_simulators_delay_line():
    """What period_map linearises: the controller around Sensed (delay line in its held
    pytree) run without the simulator's delay is the run with it."""
    arm, _, ref = helpers.setup()
    ctrl = _robust(20.0)
    kw = dict(t1=0.2, **RUN)
    raw = soro_spt.simulate(arm, ctrl, ref, delay=2 * H, **kw)
    sensed = soro_spt.simulate(arm, Sensed.around(ctrl, arm.dof, M, 2), ref, **kw)
    np.testing.assert_allclose(sensed.q, raw.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(sensed.u, raw.u, rtol=1e-9, atol=1e-9)


@pytest.mark.slow
def test_a_reader_taking_over_a_run_continues_it():
    """Reader.taking_over: a reader (Sensed, no delay, no perturbation: it reads the true
    state) that takes over a run of its inner controller at its end continues it as the
    inner controller alone, restarted there, does."""
    arm, _, ref = helpers.setup()
    ctrl = _robust(20.0)
    kw = dict(t1=0.2, **RUN)
    first = soro_spt.simulate(arm, ctrl, ref, **kw)
    q, qd, inner = first.q[-1], first.qd[-1], analysis.restarted(first.held, 0.2)
    alone = soro_spt.simulate(arm, ctrl, ref, q0=q, qd0=qd, held0=inner, **kw)
    reader = Sensed.around(ctrl, arm.dof, M, 0)
    taken = soro_spt.simulate(arm, reader, ref, q0=q, qd0=qd,
                              held0=reader.taking_over(inner, q, qd), **kw)
    assert float(jnp.abs(alone.q[-1] - q).max()) > 1e-4  # the continuation moves
    np.testing.assert_allclose(taken.q, alone.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(taken.u, alone.u, rtol=1e-12, atol=1e-10)
    with pytest.raises(ValueError, match="q and qd must be"):
        reader.taking_over(inner, q, qd[:3])


# ---------------------------------------------------------------- the estimator in the loop

def _estimated(omega, delay, **kw):
    arm, _, ref = helpers.setup()
    return Estimated.design(_robust(omega), arm, ref, h_fast=H, delay=delay, **NOISE, **kw)


def _estimated_run(ctrl, delay, noise=None, q0=None):
    arm, _, ref = helpers.setup()
    return soro_spt.simulate(arm, ctrl, ref, t1=T_RUN, q0=q0, delay=delay, noise=noise,
                             throw=False, **RUN)


#: RK4 steps per period that follow the omega = 40 loop's first periods (torques ~1e5
#: from the straight rod; the default, which resolves the stiffest mode at rest, does not).
SUBSTEPS = 30


@pytest.mark.slow
def test_estimator_predicts_the_delay_away_on_its_exact_model():
    """No noise, the controller's model exact, two fast periods of delay: the estimate the
    law reads at every sample is the plant's true state there (to 1e-3 of what the
    delay alone makes the reading miss by), and the loop the raw delay destabilises
    (omega = 40: its radius with one period is > 1, above) settles with the estimate."""
    _, _, ref = helpers.setup()
    sol = _estimated_run(_estimated(40.0, 2 * H, substeps=SUBSTEPS), 2 * H)
    assert int(sol.status) == 0
    q, est = np.asarray(sol.q)[:-1], np.asarray(sol.records["estimate_q"])
    qd, est_d = np.asarray(sol.qd)[:-1], np.asarray(sol.records["estimate_qd"])
    late = np.abs(q[2:] - q[:-2]).max()  # what a two-period-old reading misses by
    assert 0 < np.abs(est - q).max() < 1e-3 * late
    assert np.abs(est_d - qd).max() < 1e-3 * np.abs(qd[2:] - qd[:-2]).max()
    err = np.asarray(measures.strain_error(sol, ref))
    assert err[-1] < 1e-6 * err[0]


@pytest.mark.slow
def test_estimator_survives_noise_and_delay_at_its_predicted_floor():
    """Noise (q_std = 1e-4, qd_std = 1e-3) and two periods of delay on the omega = 40 loop
    (unstable at the target with the raw delayed reading: above), from 1e-2 off the
    target: the estimated loop stays there (status 0), its strain RMS over 5-20 s is
    within a factor 2 of the noise floor the linearised estimated loop predicts
    (measured 7.7e-4, predicted 7.5e-4), and its estimate is nearer the true state than
    a measurement is (RMS below q_std / 2; measured 0.39 q_std)."""
    arm, _, ref = helpers.setup()
    est = _estimated(40.0, 2 * H)
    floor = analysis.noise_floor(arm, est, ref, delay=2 * H, **NOISE, **RUN)
    assert floor.spectral_radius < 1
    noise = soro_spt.Noise(jax.random.key(3), **NOISE)
    q0 = ref.q + 1e-2 * np.random.default_rng(0).standard_normal(ref.q.shape)
    sol = _estimated_run(est, 2 * H, noise, q0=q0)
    assert int(sol.status) == 0
    k = int(5.0 / H)
    e = np.asarray(sol.q)[k:] - np.asarray(ref.q)
    assert 0.5 < np.sqrt((e**2).mean()) / floor.rms < 2
    gap = np.asarray(sol.records["estimate_q"])[k:] - np.asarray(sol.q)[k:-1]
    assert np.sqrt((gap**2).mean()) < 0.5 * NOISE["q_std"]


# ---------------------------------------------------------------- the gain along a path

def _path(ref, arm, k=3):
    """``k`` configurations from the rest strain to the set point, at 0, 1, ... s."""
    s = np.linspace(0.0, 1.0, k)[:, None]
    q0 = soro_spt.rest_strain(arm)
    return q0 + s * (ref.q - q0), np.arange(k, dtype=float)


def test_estimator_gain_along_a_path_is_each_points_gain_interpolated_in_time():
    """Estimated.design with q_design (K, n), t_design (K,): the gain at each point is the
    one-point design there; between points the gain is linear in time, constant outside;
    the correction a sample applies is the gain at its time after the first sample
    (counted in fast periods, held at the schedule's end: a restarted run's clock does
    not move it)."""
    arm, _, ref = helpers.setup()
    inner = _robust(20.0)
    path, times = _path(ref, arm)
    kw = dict(h_fast=H, delay=H, substeps=4, **NOISE)
    est = Estimated.design(inner, arm, ref, q_design=path, t_design=times, **kw)
    single = [Estimated.design(inner, arm, ref, q_design=q, **kw).gain for q in path]
    assert est.gain.shape == (3,) + single[0].shape
    for j in range(3):
        np.testing.assert_allclose(est.gain[j], single[j], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(est.gain_at(times[j]), single[j], rtol=1e-12, atol=1e-15)
    assert float(jnp.abs(single[0] - single[2]).max()) > 1e-3 * float(jnp.abs(single[0]).max())
    np.testing.assert_allclose(est.gain_at(1.25), 0.75 * single[1] + 0.25 * single[2],
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(est.gain_at(-1.0), single[0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(est.gain_at(7.0), single[2], rtol=1e-12, atol=1e-15)

    # A sample's correction: the gain at the time since the first sample (fast periods
    # counted, not the run's clock), held at the schedule's end.
    terms = soro_spt.ModelTerms(arm, ref.q, jnp.zeros_like(ref.q))
    zero = jnp.zeros_like(ref.q)
    first = est.start(terms, 0.5, ref.q, zero, ref)
    assert float(est.read(terms, 0.5, ref.q, zero, first)[2].elapsed) == 0.0
    y = ref.q + 1e-3
    for elapsed, want_t in ((1.24, 1.24 + H), (1.995, 2.0), (5.0, 2.0)):
        state = est.read(terms, 0.5, ref.q, zero, first)[2]
        state = dataclasses.replace(state, elapsed=jnp.asarray(elapsed))
        x_before = est.predict(terms, state)
        q_r, _, after = est.read(terms, 99.0, y, zero, state)
        assert float(after.elapsed) == pytest.approx(want_t)
        innovation = jnp.concatenate([y, zero]) - state.x[0]
        want = x_before + (est.gain_at(want_t) @ innovation)[:x_before.shape[0]]
        np.testing.assert_allclose(after.x[0], want, rtol=1e-12, atol=1e-15)


def test_estimator_gain_along_a_path_bad_input():
    arm, _, ref = helpers.setup()
    inner = _robust(20.0)
    path, times = _path(ref, arm)
    kw = dict(h_fast=H, substeps=4, **NOISE)
    for q, t, match in ((path, times[::-1], "t_design must be finite and increasing"),
                        (path, times[:2], r"shape \(K, 12\), K >= 2, .* got \(3, 12\) and \(2,\)"),
                        (path[0], times, r"got \(12,\) and \(3,\)"),
                        (path, None, r"got \(3, 12\) and None")):
        with pytest.raises(ValueError, match=match):
            Estimated.design(inner, arm, ref, q_design=q, t_design=t, **kw)
    with pytest.raises(ValueError, match="needs predictor='rk4'"):
        Estimated.design(inner, arm, ref, q_design=path, t_design=times, predictor="exponential",
                         **kw)
