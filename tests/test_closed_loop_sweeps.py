"""Sweeps on the real multi-rate closed loop (small arm, short horizon).

The member function is built here from the library (what experiments.sweep_gains does
at full size); the gradients of the same closed loop: tests/test_closed_loop_gradients.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt
from helpers import RUN, setup
from soro_spt import measures
from soro_spt.control import FastBackstepping, SPTController
from soro_spt.sweep import grid, members, sweep
from soro_spt.tune import DEFAULT_COST_WEIGHTS


def _member_function():
    """``{"kp", "kd"} -> metrics`` of one SPT run (pure JAX, never raises)."""
    arm, partition, ref = setup()

    def run(m):
        c = SPTController(partition, FastBackstepping(m["kp"], m["kd"]))
        sol = soro_spt.simulate(arm, c, ref, throw=False, **RUN)
        return {"cost": measures.cost(sol, ref, **DEFAULT_COST_WEIGHTS),
                "final_error": measures.final_error(sol, ref),
                "peak_torque": jnp.max(jnp.abs(sol.u)), "status": sol.status}

    return run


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
