"""Gradients of the closed-loop cost through the real multi-rate closed loop (the small
arm and horizon of tests/helpers.py), in both modes, against central
differences; tuning lowers the cost. The gains -> Solution map is built here from the
library (what experiments.tune_gains does at full size). Its own file: the reverse-mode
program is the suite's longest compilation, and whole files are what the test workers
share out (``--dist loadfile``).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt
from helpers import PAPER_GAINS, RUN, setup
from soro_spt import measures
from soro_spt.control import FastBackstepping, SlowBackstepping, SPTController
from soro_spt.tune import DEFAULT_COST_WEIGHTS, log_cost, tune


def _closed_loop(differentiation="reverse"):
    """``gains -> Solution`` (fast Kp, Kd and the slow time scale tau) and the reference."""
    arm, partition, ref = setup()

    def run(g):
        g = {**PAPER_GAINS, **g}
        c = SPTController(partition, FastBackstepping(g["kp"], g["kd"]),
                          SlowBackstepping(tau=g["tau"]))
        return soro_spt.simulate(arm, c, ref, throw=False, differentiation=differentiation,
                                 **RUN)

    return run, ref


@pytest.mark.parametrize("mode", ["reverse", "forward"])
@pytest.mark.slow
def test_cost_gradient_matches_central_differences_and_tuning_lowers_it(mode):
    run, ref = _closed_loop(differentiation=mode)

    def cost(g):
        return measures.cost(run(g), ref, **DEFAULT_COST_WEIGHTS)

    # One compilation of the gradient serves both checks: tune() records dJ/dgains. The
    # differences go through one compiled forward program (log_cost: J of exp(theta)),
    # with every argument as tune() passes it (float64 arrays, not weakly typed), so its
    # seven evaluations share that one compilation.
    res = tune(cost, PAPER_GAINS, steps=3, learning_rate=0.1, mode=mode)
    theta = {k: jnp.log(jnp.asarray(v, jnp.float64)) for k, v in PAPER_GAINS.items()}
    f = jax.jit(log_cost(cost))
    assert res.costs[0] == pytest.approx(float(f(theta)), rel=1e-12)
    h = 1e-5  # central step in log(gain): truncation O(h^2) ~ 1e-10, round-off ~1e-16/h
    for k in theta:
        up, dn = dict(theta, **{k: theta[k] + h}), dict(theta, **{k: theta[k] - h})
        fd = (f(up) - f(dn)) / (2 * h * PAPER_GAINS[k])  # d J / d gain = dJ/dtheta / gain
        np.testing.assert_allclose(res.grads[k][0], fd, rtol=1e-6, err_msg=k)
    assert res.costs[-1] < res.costs[0]
    assert np.all(np.diff(res.costs) < 0)
