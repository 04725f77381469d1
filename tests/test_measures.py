"""Measures on finished and failed runs: a failed run has no settling time, no final
error and infinite cost (also vmapped), and the cost's gradient of a finished run is
the gradient of J."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt
from soro_spt import measures
from soro_spt.control import FastBackstepping, SetPoint, SPTController
from soro_spt.partition import Partition

PIECES = 2
REF = SetPoint.uniform(PIECES, [0.0, 0.0, 0.0, 1.0, 0.5, 0.0])


class Run(eqx.Module):
    """What the measures read of a :class:`~soro_spt.simulate.Solution`."""

    ts: jax.Array
    q: jax.Array
    qd: jax.Array
    u: jax.Array
    status: jax.Array


def _decaying(status=0, n=200, h=0.01, rate=3.0):
    """q = q^d + e0 exp(-rate t): settles at a known time; ``status`` as given."""
    ts = h * jnp.arange(n + 1)
    q_d = REF(0.0)[0]
    e0 = 0.4 * jnp.cos(jnp.arange(6 * PIECES))
    decay = jnp.exp(-rate * ts)[:, None]
    q = q_d + decay * e0
    qd = -rate * decay * e0
    u = jnp.sin(ts[:-1, None] + jnp.arange(6 * PIECES))
    return Run(ts, q, qd, u, jnp.asarray(status, jnp.int32))


def _j(ts, q, qd, u, Q, R, r):
    """J written out: trapezoid of Q |e|^2 + R |e_dot|^2, plus r sum dt |u|^2."""
    e = q - REF(0.0)[0]
    run = Q * jnp.sum(e * e, -1) + R * jnp.sum(qd * qd, -1)
    dt = jnp.diff(ts)
    return jnp.sum(0.5 * dt * (run[1:] + run[:-1])) + r * jnp.sum(dt * jnp.sum(u * u, -1))


W = {"Q": 2.0, "R": 0.3, "r": 0.05}


def test_finished_run_is_measured():
    sol = _decaying()
    # max |e| = 0.4 exp(-3 t) <= 0.02 * 0.4 from t = ln(50)/3 = 1.304 s on: first sample 1.31.
    assert float(measures.settling_time(sol, REF)) == pytest.approx(1.31, abs=1e-12)
    assert float(measures.final_error(sol, REF)) == pytest.approx(0.4 * np.exp(-6.0), rel=1e-12)
    J = measures.cost(sol, REF, **W)
    assert float(J) == pytest.approx(float(_j(sol.ts, sol.q, sol.qd, sol.u, **W)), rel=1e-13)


def test_noise_floor_widens_the_settling_band():
    """A decay to a noise floor: e = 0.4 exp(-3t) + a floor f; the 2 % band (0.008) never
    holds when f > 0.008, and the widened band max(2 % e0, 3 f) is first held from the
    closed-form time on."""
    from soro_spt import analysis

    sol = _decaying()
    e0 = 0.4 * jnp.cos(jnp.arange(6 * PIECES))
    f = 0.01  # above the 2 % band of the initial error (0.008)
    noisy = Run(sol.ts, sol.q + f * jnp.sign(e0) * jnp.cos(37.0 * sol.ts)[:, None] ** 2,
                sol.qd, sol.u, sol.status)
    assert np.isnan(float(analysis.settling_time(noisy, REF)))
    # max|e| = 0.4 e^{-3t} + f cos^2(37 t) < 3 f from 0.4 e^{-3t} <= 2 f: t = ln(20)/3 = 0.9986 s
    t = float(analysis.settling_time(noisy, REF, min_dwell=0.0, floor=f))
    assert 0.95 < t <= 1.0
    # without a floor above the band the rule is unchanged
    assert float(analysis.settling_time(sol, REF, min_dwell=0.0, floor=1e-4)) == pytest.approx(
        float(measures.settling_time(sol, REF)), abs=1e-12)
    with pytest.raises(ValueError, match="floor must be a number >= 0"):
        analysis.settling_time(sol, REF, floor=-1.0)


@pytest.mark.parametrize("status", [1, 2, 3])
def test_failed_run_has_no_measures(status):
    ok, bad = _decaying(), _decaying(status)  # the same samples, only the status differs
    assert np.isfinite(float(measures.settling_time(ok, REF)))
    assert np.isnan(float(measures.settling_time(bad, REF)))
    assert np.isnan(float(measures.settling_time(bad, REF, min_dwell=0.1)))
    assert np.isnan(float(measures.final_error(bad, REF)))
    assert float(measures.cost(bad, REF, **W)) == np.inf
    assert float(jax.jit(lambda s: measures.cost(s, REF))(bad)) == np.inf


def test_batched_solutions_vmapped():
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x),
                                   _decaying(0), _decaying(1), _decaying(0, rate=2.0),
                                   _decaying(2))
    ts = jax.jit(jax.vmap(lambda s: measures.settling_time(s, REF)))(batch)
    fe = jax.vmap(lambda s: measures.final_error(s, REF))(batch)
    J = jax.vmap(lambda s: measures.cost(s, REF, **W))(batch)
    ok = np.array([True, False, True, False])
    assert np.all(np.isfinite(ts[ok])) and np.all(np.isnan(ts[~ok]))
    assert np.all(np.isfinite(fe[ok])) and np.all(np.isnan(fe[~ok]))
    assert np.all(np.isfinite(J[ok])) and np.all(J[~ok] == np.inf)
    np.testing.assert_allclose(J[2], measures.cost(_decaying(0, rate=2.0), REF, **W), rtol=1e-14)


def test_cost_gradient_of_finished_run_is_that_of_j_and_zero_when_failed():
    def grads(sol, fn):
        def f(q, qd, u, Q, R, r):
            s = eqx.tree_at(lambda s: (s.q, s.qd, s.u), sol, (q, qd, u))
            return fn(s, Q, R, r)

        return jax.grad(f, argnums=tuple(range(6)))(sol.q, sol.qd, sol.u, *(
            jnp.asarray(W[k]) for k in ("Q", "R", "r")))

    via_measures = lambda s, Q, R, r: measures.cost(s, REF, Q, R, r)  # noqa: E731
    written_out = lambda s, Q, R, r: _j(s.ts, s.q, s.qd, s.u, Q, R, r)  # noqa: E731
    ok = _decaying()
    for got, want in zip(grads(ok, via_measures), grads(ok, written_out)):
        assert np.any(np.asarray(want) != 0)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    for g in grads(_decaying(1), via_measures):
        assert np.all(np.asarray(g) == 0)  # finite, no direction out of a failure


@pytest.mark.slow
def test_failed_simulation_is_not_measured():
    """A real run that runs out of integrator steps (a stiff loop, one step per
    period allowed) stops in its first period with a frozen, finite trajectory."""
    from soro_spt.simulate import simulate_spt

    arm = soro_spt.paper_arm(PIECES, quadrature_points=1)
    ctrl = SPTController(Partition.proximal(PIECES, 1), FastBackstepping(1e8, 1e4))
    sol = simulate_spt(arm, ctrl, REF, t1=0.05, h_fast=0.01, slow_every=1, rtol=1e-12,
                       atol=1e-14, max_steps=1, throw=False)
    assert int(sol.status) == 1  # MAX_STEPS
    assert np.all(np.isfinite(np.asarray(sol.q)))  # frozen, not NaN: finite measures would lie
    assert np.isnan(float(measures.settling_time(sol, REF)))
    assert np.isnan(float(measures.final_error(sol, REF)))
    assert float(measures.cost(sol, REF)) == np.inf
    # The same samples with the status cleared give finite numbers: the status decides.
    cleared = eqx.tree_at(lambda s: s.status, sol, jnp.zeros_like(sol.status))
    assert np.isfinite(float(measures.final_error(cleared, REF)))
    assert np.isfinite(float(measures.cost(cleared, REF)))
