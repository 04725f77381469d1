"""Sweeps and tuning on the real multi-rate closed loop (small arm, short horizon).

The member function and the gains -> Solution map are built here from the library
(what experiments.sweep_gains and experiments.tune_gains do at full size).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt
from soro_spt import measures, paper_arm
from soro_spt.control import FastBackstepping, SetPoint, SlowBackstepping, SPTController
from soro_spt.partition import Partition
from soro_spt.sweep import grid, members, sweep
from soro_spt.tune import DEFAULT_COST_WEIGHTS, tune

PIECES, FAST = 2, 1
RUN = dict(t1=1.0, h_fast=0.01, slow_every=5, rtol=1e-8, atol=1e-10, max_steps=16)
PAPER_GAINS = {"kp": 5.0, "kd": 0.5, "tau": 1.0}
STRAIN = [0.0, 0.0, 0.0, 1.0, 0.5, 0.0]


def _setup():
    return (paper_arm(PIECES), Partition.proximal(PIECES, FAST),
            SetPoint.uniform(PIECES, STRAIN))


def _member_function():
    """``{"kp", "kd"} -> metrics`` of one SPT run (pure JAX, never raises)."""
    arm, partition, ref = _setup()

    def run(m):
        c = SPTController(partition, FastBackstepping(m["kp"], m["kd"]))
        sol = soro_spt.simulate(arm, c, ref, throw=False, **RUN)
        return {"cost": measures.cost(sol, ref, **DEFAULT_COST_WEIGHTS),
                "final_error": measures.final_error(sol, ref),
                "peak_torque": jnp.max(jnp.abs(sol.u)), "status": sol.status}

    return run


def _closed_loop(differentiation="reverse"):
    """``gains -> Solution`` (fast Kp, Kd and the slow time scale tau) and the reference."""
    arm, partition, ref = _setup()

    def run(g):
        g = {**PAPER_GAINS, **g}
        c = SPTController(partition, FastBackstepping(g["kp"], g["kd"]),
                          SlowBackstepping(tau=g["tau"]))
        return soro_spt.simulate(arm, c, ref, throw=False, differentiation=differentiation,
                                 **RUN)

    return run, ref


@pytest.mark.slow
def test_spt_sweep_equals_single_runs():
    fn = _member_function()
    params = grid(kp=[2.0, 20.0], kd=[0.5, 2.0])
    res = sweep(fn, params, progress=False)
    single = jax.jit(fn)
    for i, m in enumerate(members(params)):
        one = single({k: jnp.asarray(v) for k, v in m.items()})
        for k in ("cost", "final_error", "peak_torque"):
            # Same arithmetic batched; the adaptive step decisions are per member.
            np.testing.assert_allclose(res[k][i], one[k], rtol=1e-10, err_msg=k)
        assert res["status"][i] == one["status"] == 0
    # Physics, not just bookkeeping: the fast loop depends on the gains only
    # through Kd^-1 Kp (CONTROL.md template), so members (2, 0.5) and (20, ...)
    # differ, and cost is finite everywhere.
    assert np.all(np.isfinite(res["cost"]))
    assert not np.allclose(res["cost"][0], res["cost"][2])


@pytest.mark.parametrize("mode", ["reverse", "forward"])
@pytest.mark.slow
def test_cost_gradient_matches_central_differences_and_tuning_lowers_it(mode):
    run, ref = _closed_loop(differentiation=mode)

    def cost(g):
        return measures.cost(run(g), ref, **DEFAULT_COST_WEIGHTS)

    # One compilation of the gradient serves both checks: tune() records dJ/dgains.
    res = tune(cost, PAPER_GAINS, steps=3, learning_rate=0.1, mode=mode)
    gains = {k: jnp.asarray(v) for k, v in PAPER_GAINS.items()}
    f = jax.jit(cost)
    assert res.costs[0] == pytest.approx(float(f(gains)), rel=1e-12)
    h = 1e-5  # central step in log(gain): truncation O(h^2) ~ 1e-10, round-off ~1e-16/h
    for k in gains:
        up = dict(gains, **{k: gains[k] * np.exp(h)})
        dn = dict(gains, **{k: gains[k] * np.exp(-h)})
        fd = (f(up) - f(dn)) / (2 * h * gains[k])  # d J / d gain
        np.testing.assert_allclose(res.grads[k][0], fd, rtol=1e-6, err_msg=k)
    assert res.costs[-1] < res.costs[0]
    assert np.all(np.diff(res.costs) < 0)
