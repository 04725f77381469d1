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
