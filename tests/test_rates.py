"""soro_spt.analysis.period_map (what experiments.rates maps): the linearised one-slow-period
map of the closed loop at the target, checked against the design (closed form) and against
perturbed runs of soro_spt.simulate.

Experiment 1's arm (6 pieces, 4 fast / 2 slow): the torque-hold instability of SPT comes
from its light distal pieces and does not show on a 2-piece arm, so the test uses the
paper's. Each case compiles one Jacobian function and one simulation (minutes on a busy
2-core CPU): marked slow. The controllers and configuration are the paper's (as in
experiments.paper and soro_spt.control.registry), built here from the library.
"""

import numpy as np
import pytest

import soro_spt
from soro_spt.analysis import period_map, spectral_radius
from soro_spt.control import SetPoint
from soro_spt.partition import Partition

pytestmark = pytest.mark.slow

#: Experiment 1 of the paper: 6 pieces, 4 fast / 2 slow, Kp = 5, Kd = 0.5.
ARM = soro_spt.paper_arm(6)
PARTITION = Partition.proximal(6, 4)
REFERENCE = SetPoint.uniform(6, [0.0, 0.0, 0.0, 1.0, 0.5, 0.0])
CONTROLLERS = {
    "spt": lambda: soro_spt.SPTController(PARTITION, soro_spt.FastBackstepping(5.0, 0.5),
                                          soro_spt.SlowBackstepping(tau=1.0)),
    "pd": lambda: soro_spt.PDController(5.0, 0.5),
}
#: Simulations resolve the perturbation: its size (1e-6 relative) is far above their
#: error per period at these tolerances, and small enough to stay linear.
TOL = dict(rtol=1e-10, atol=1e-12)


def _map(name, hold, h, m):
    ctrl = CONTROLLERS[name]()
    return ctrl, period_map(ARM, ctrl, REFERENCE, h_fast=h, slow_every=m, hold=hold)


def _perturbed_run(ctrl, pm, hold, h, m, periods, direction, size):
    """Simulate ``periods`` slow periods from ``z* + size * direction`` (state and held
    values); returns the simulated and the predicted (``J^k dz``) state deviations at
    the slow instants, ``(periods, 2n)`` each."""
    import jax.numpy as jnp

    assert pm.residual < 1e-9  # the target is an equilibrium
    n, J = pm.n, pm.jacobian
    nx = 2 * n
    np.testing.assert_allclose(pm.z[:n], np.asarray(REFERENCE.q), atol=1e-12)
    dz = size * direction / np.linalg.norm(direction[:nx])
    z0 = pm.z + dz
    sol = soro_spt.simulate(ARM, ctrl, REFERENCE, t1=periods * h * m, h_fast=h,
                            slow_every=m, hold=hold, q0=jnp.asarray(z0[:n]),
                            qd0=jnp.asarray(z0[n:nx]),
                            held0=pm.unravel(jnp.asarray(z0[nx:])), throw=False, **TOL)
    assert int(sol.status) == 0
    x = np.concatenate([np.asarray(sol.q), np.asarray(sol.qd)], 1)[m::m]
    sim = x - pm.z[:nx]
    pred, d = [], dz
    for _ in range(periods):
        d = J @ d
        pred.append(d[:nx])
    return sim, np.asarray(pred)


def _dominant(J):
    ev, V = np.linalg.eig(J)
    k = int(np.argmax(np.abs(ev)))
    return ev[k], np.real(V[:, k])


def test_spt_acceleration_hold_is_the_sampled_design():
    """Targets held, exact model: the slow pieces are the sampled double integrator
    e'' = -2 e' - e with the acceleration held for h_s = 0.1 s, whose poles are the roots
    of l^2 - 1.795 l + 0.805 (0.92 and 0.875); the fast loop's are smaller."""
    hold = "acceleration"
    ctrl, pm = _map("spt", hold, 0.01, 10)
    J = pm.jacobian
    rho, lam = spectral_radius(J)
    assert rho == pytest.approx(0.92, abs=1e-9)
    ev = np.sort(np.abs(np.linalg.eigvals(J)))[::-1]
    assert np.isclose(ev, 0.875, atol=1e-8).any()


def test_spt_torque_hold_default_rates_unstable_as_simulated():
    """h_f = 0.01 s, m = 10, torque held: radius ~9.6 per slow period; a perturbation
    along the dominant direction grows by that factor per period in the simulation."""
    hold = "torque"
    ctrl, pm = _map("spt", hold, 0.01, 10)
    J = pm.jacobian
    rho, lam = spectral_radius(J)
    assert rho > 2
    _, w = _dominant(J)
    sim, pred = _perturbed_run(ctrl, pm, hold, 0.01, 10, 3, w, 1e-6)
    growth = np.linalg.norm(sim, axis=1) / 1e-6
    assert growth[-1] > 100  # it grows ...
    # ... as predicted, period by period
    assert np.allclose(np.linalg.norm(sim, axis=1), np.linalg.norm(pred, axis=1), rtol=0.02)
    assert np.linalg.norm(sim[-1] - pred[-1]) < 0.02 * np.linalg.norm(pred[-1])


def test_spt_torque_hold_1ms_single_rate_stable_as_simulated():
    """h_f = 1 ms, m = 1: radius just below 1 (a slow mode, decay ~0.1 /s); along its
    direction the simulated deviation shrinks as predicted over 2 s."""
    hold = "torque"
    ctrl, pm = _map("spt", hold, 0.001, 1)
    J = pm.jacobian
    rho, lam = spectral_radius(J)
    assert 0.99 < rho < 1
    _, w = _dominant(J)
    sim, pred = _perturbed_run(ctrl, pm, hold, 0.001, 1, 2000, w, 1e-4)
    ratio_sim = np.linalg.norm(sim[-1]) / 1e-4
    ratio_pred = np.linalg.norm(pred[-1]) / 1e-4
    assert ratio_pred < 0.9 and ratio_sim < 0.9  # it decays ...
    assert ratio_sim == pytest.approx(ratio_pred, rel=0.02)  # ... at the predicted rate


def test_pd_torque_hold_10ms_unstable_as_simulated():
    """PD's law compensates gravity, buoyancy and the tip load, G(q), from the sampled
    configuration; held for 10 ms, that compensation lags the arm, whose equilibrium
    under a constant force is unstable (an open-loop eigenvalue of about +21 /s at the
    target): radius > 1 per fast period. A random perturbation (state only) grows as
    the linear prediction says."""
    hold = "torque"
    ctrl, pm = _map("pd", hold, 0.01, 1)
    J = pm.jacobian
    rho, _ = spectral_radius(J)
    assert rho > 1.5
    rng = np.random.default_rng(0)
    w = np.zeros(J.shape[0])
    w[:2 * pm.n] = rng.standard_normal(2 * pm.n)
    sim, pred = _perturbed_run(ctrl, pm, hold, 0.01, 1, 20, w, 1e-6)
    assert np.linalg.norm(sim[-1]) > 100 * 1e-6
    assert np.linalg.norm(sim[-1] - pred[-1]) < 0.02 * np.linalg.norm(pred[-1])
    # single rate: the map over m fast periods is the m-th power of one period's
    _, pm10 = _map("pd", hold, 0.01, 10)
    assert pm10.spectral_radius == pytest.approx(rho ** 10, rel=1e-6)


def test_pd_torque_hold_1ms_stable_as_simulated():
    """At h_f = 1 ms the sampled PD is stable (radius just below 1: PD's slow mode, which
    decays at ~0.01 /s, so 0.2 s cannot show the decay); a random perturbation follows
    the prediction over 0.2 s and, after a transient (the state norm mixes strains and strain rates: a strain
    perturbation along a stiff direction first turns into rates), shrinks."""
    hold = "torque"
    ctrl, pm = _map("pd", hold, 0.001, 1)
    J = pm.jacobian
    rho, _ = spectral_radius(J)
    assert rho < 1
    rng = np.random.default_rng(1)
    w = np.zeros(J.shape[0])
    w[:2 * pm.n] = rng.standard_normal(2 * pm.n)
    sim, pred = _perturbed_run(ctrl, pm, hold, 0.001, 1, 200, w, 1e-4)
    size = np.linalg.norm(sim, axis=1)
    assert size[-1] < 0.25 * size.max()
    assert np.all(np.diff(size[len(size) // 4:]) < 0)
    assert np.linalg.norm(sim[-1] - pred[-1]) < 0.02 * np.linalg.norm(pred[-1])
