"""The stiff solver: on a stiff closed loop (PD keeps the plant's viscoelastic forces),
``soro_spt.stiff_solver()`` reaches the state of a tight-tolerance Dopri5 run with far
fewer steps (Dopri5's steps are bounded by stability, not accuracy), and errors for
solver choices it cannot honour.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import diffrax

import soro_spt
from soro_spt.control import PDController, SetPoint

PIECES = 2
#: 100x the paper's 3 kPa s: the viscous relaxation of the light modes is 100x faster, so
#: Dopri5's stability-limited steps are 100x shorter, and the stiff solver, which treats
#: the viscoelastic forces implicitly, should not care.
VISCOSITY = 3e5
#: A whole-second period: the stiff solver chooses its own steps inside it; the test
#: starts near the target (the slow, lightly damped regime where PD spends its time).
T1, PERIOD = 2.0, 1.0
#: Dopri5 took 433x more steps than the stiff solver on this case (80 096 against 185);
#: assert a quarter of that (4 s; this test runs 2 s).
MIN_STEP_RATIO = 100.0


def _run(solver, rtol, atol):
    arm = soro_spt.paper_arm(PIECES, viscosity=VISCOSITY)
    ref = SetPoint.uniform(PIECES, (0.0, 0.0, 0.0, 1.0, 0.5, 0.0))
    q0 = ref.q + 0.05 * jnp.sin(jnp.arange(arm.dof, dtype=float))
    return soro_spt.simulate(arm, PDController(5.0, 0.5), ref, t1=T1, h_fast=PERIOD,
                             slow_every=1, solver=solver, rtol=rtol, atol=atol,
                             max_steps=100_000, q0=q0)


@pytest.mark.slow
def test_stiff_solver_matches_tight_dopri5_with_far_fewer_steps():
    stiff = _run(soro_spt.stiff_solver(), 1e-6, 1e-8)
    tight = _run(diffrax.Dopri5(), 1e-10, 1e-12)
    loose = _run(diffrax.Dopri5(), 1e-6, 1e-8)
    assert int(stiff.status) == 0 and int(tight.status) == 0 and int(loose.status) == 0
    y = lambda s: np.concatenate([np.asarray(s.q[-1]), np.asarray(s.qd[-1])])  # noqa: E731
    assert np.max(np.abs(y(stiff) - y(tight))) <= 1e-6
    # Not a trivial pass: the state moved by far more than the tolerance.
    assert np.max(np.abs(np.asarray(tight.q[-1]) - np.asarray(tight.q[0]))) > 1e-2
    steps_stiff = int(np.asarray(stiff.num_steps).sum())
    steps_dopri = int(np.asarray(loose.num_steps).sum())
    assert steps_dopri >= MIN_STEP_RATIO * steps_stiff, (steps_dopri, steps_stiff)


def test_solver_errors():
    arm = soro_spt.paper_arm(PIECES)
    ref = SetPoint.uniform(PIECES, (0.0, 0.0, 0.0, 1.0, 0.5, 0.0))
    part = soro_spt.Partition(PIECES, fast=(0,), slow=(1,))
    spt = soro_spt.SPTController(part, soro_spt.FastBackstepping(5.0, 0.5))
    with pytest.raises(ValueError, match="plant must be 'full'"):
        soro_spt.simulate(arm, spt, ref, t1=1.0, plant="decomposed", solver=soro_spt.stiff_solver())
    with pytest.raises(TypeError, match="IMEX"):
        soro_spt.simulate(arm, spt, ref, t1=1.0, solver=diffrax.KenCarp4())
    with pytest.raises(TypeError, match="solver must be a diffrax solver"):
        soro_spt.simulate(arm, spt, ref, t1=1.0, solver="kvaerno5")
    with pytest.raises(TypeError, match="ViscoelasticSplit.solver"):
        soro_spt.ViscoelasticSplit(diffrax.Kvaerno5())
