"""The stiff solver: on a stiff closed loop (PD keeps the plant's viscoelastic forces),
``soro_spt.stiff_solver()`` reaches the state of a tight-tolerance Dopri5 run with far
fewer steps (Dopri5's steps are bounded by stability, not accuracy), and errors for
solver choices it cannot honour.
"""

import jax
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


def test_first_stage_hand_over_matches_the_solver_state():
    """Explicit FSAL Runge-Kutta methods take the period's first field evaluation from
    the closed loop: the state handed over has the layout of the solver's own (diffrax's
    ``(first_step, f0)``), and a step from it equals a step from the solver's own init."""
    from soro_spt.simulate._stiff import as_integrator

    field = lambda t, y, args: (y[1], -4.0 * y[0] - 0.1 * y[1])  # noqa: E731
    y0 = (jnp.asarray([1.0, -0.5]), jnp.asarray([0.2, 0.0]))
    for solver, takes in ((diffrax.Dopri5(), True), (diffrax.Tsit5(), True),
                          (diffrax.Kvaerno5(), False), (diffrax.Euler(), False)):
        integ = as_integrator(solver, "full")
        assert integ.takes_first_stage() is takes, solver
        if not takes:
            continue
        term = diffrax.ODETerm(field)
        own = solver.init(term, 0.0, 0.1, y0, None)
        handed = integ.first_stage_state(field(0.0, y0, None))
        assert jax.tree_util.tree_structure(own) == jax.tree_util.tree_structure(handed)
        a = solver.step(term, 0.0, 0.1, y0, None, own, made_jump=False)[0]
        b = solver.step(term, 0.0, 0.1, y0, None, handed, made_jump=False)[0]
        for x, z in zip(a, b):
            np.testing.assert_allclose(x, z, rtol=1e-14, atol=1e-15)
    assert not soro_spt.ViscoelasticSplit().takes_first_stage()
