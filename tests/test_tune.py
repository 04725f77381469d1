"""Gain tuning machinery on a problem with a closed-form optimum (LQR of a double integrator)."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from soro_spt.tune import log_value_and_grad, tune

R = 0.25  # control weight: LQR gains kp = 1/sqrt(R) = 2, kd = sqrt(2 kp) = 2


def lqr_cost(g, horizon=20.0, adjoint=None):
    """J = int_0^T x^2 + R u^2 for x'' = u, u = -kp x - kd x', x(0) = 1."""

    def f(t, y, args):
        x, v, _ = y
        u = -g["kp"] * x - g["kd"] * v
        return jnp.stack([v, u, x * x + R * u * u])

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(f), diffrax.Dopri5(), 0.0, horizon, 0.01, jnp.array([1.0, 0.0, 0.0]),
        stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-12), max_steps=20000,
        adjoint=adjoint or diffrax.RecursiveCheckpointAdjoint())
    return sol.ys[-1, 2]


@pytest.mark.parametrize("mode", ["reverse", "forward"])
def test_log_gradient_matches_finite_differences(mode):
    gains = {"kp": jnp.array(5.0), "kd": jnp.array(0.5)}
    cost = (lqr_cost if mode == "reverse" else
            lambda g: lqr_cost(g, adjoint=diffrax.ForwardMode()))  # noqa: E731
    J, g = log_value_and_grad(cost, mode)(jax.tree_util.tree_map(jnp.log, gains))
    assert float(J) == pytest.approx(float(lqr_cost(gains)), rel=1e-12)
    h = 1e-5  # relative step in log space; central differences, error O(h^2) ~ 1e-10
    for k in gains:
        up = dict(gains, **{k: gains[k] * np.exp(h)})
        dn = dict(gains, **{k: gains[k] * np.exp(-h)})
        fd = (lqr_cost(up) - lqr_cost(dn)) / (2 * h)
        np.testing.assert_allclose(g[k], fd, rtol=1e-6)


def test_tuning_reaches_the_lqr_gains():
    res = tune(lqr_cost, {"kp": 5.0, "kd": 0.5}, steps=120, learning_rate=0.12)
    assert res.costs[-1] < 0.5 * res.costs[0]
    # A finite horizon of 20 s barely changes the infinite-horizon optimum.
    np.testing.assert_allclose(res.final_gains["kp"], 1 / np.sqrt(R), rtol=0.05)
    np.testing.assert_allclose(res.final_gains["kd"], np.sqrt(2 / np.sqrt(R)), rtol=0.05)
    assert res.gains["kp"].shape == (121,) and res.costs.shape == (121,)
    assert res.grads["kp"].shape == (121,) and res.aux is None  # no has_aux


def test_bad_gains_are_refused():
    with pytest.raises(ValueError, match="gain 'kd' must be positive"):
        tune(lqr_cost, {"kp": 1.0, "kd": -1.0}, steps=1)
    with pytest.raises(ValueError, match="steps must be a positive integer"):
        tune(lqr_cost, {"kp": 1.0}, steps=0)
    with pytest.raises(ValueError, match="mode must be 'reverse' or 'forward', got 'adjoint'"):
        tune(lqr_cost, {"kp": 1.0}, steps=1, mode="adjoint")
    # Forward mode through a solve that can only be reverse-differentiated: the remedy named.
    with pytest.raises(TypeError, match=r"differentiation='forward'"):
        tune(lqr_cost, {"kp": 1.0, "kd": 1.0}, steps=1, mode="forward")


@pytest.mark.parametrize("mode", ["reverse", "forward"])
def test_aux_and_the_last_iterate_come_from_the_gradient_program(mode):
    """``has_aux``: what the cost returns beside J is recorded at every iterate; the last
    iterate's cost and gradient are those of ``log_value_and_grad`` at its gains."""
    adjoint = None if mode == "reverse" else diffrax.ForwardMode()

    def cost(g):
        J = lqr_cost(g, horizon=5.0, adjoint=adjoint)
        return J, {"kp_seen": g["kp"], "twice": 2.0 * J}

    res = tune(cost, {"kp": 5.0, "kd": 0.5}, steps=3, learning_rate=0.1, mode=mode,
               has_aux=True)
    assert res.costs.shape == res.aux["twice"].shape == res.grads["kp"].shape == (4,)
    np.testing.assert_allclose(res.aux["kp_seen"], res.gains["kp"], rtol=1e-14)
    np.testing.assert_allclose(res.aux["twice"], 2.0 * res.costs, rtol=1e-14)
    assert res.best == int(np.argmin(res.costs))
    last = {k: jnp.asarray(v[-1]) for k, v in res.gains.items()}
    J, g = log_value_and_grad(lambda g: cost(g)[0], mode)(jax.tree_util.tree_map(jnp.log, last))
    assert res.costs[-1] == pytest.approx(float(J), rel=1e-12)
    for k in last:
        np.testing.assert_allclose(res.grads[k][-1], g[k] / last[k], rtol=1e-10)
