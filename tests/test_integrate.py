"""One sampling period's integration (``soro_spt.simulate._integrate.advance``) on a
linear field with a closed form, ``y' = A y``: ``y(h) = expm(A h) y0``. Its derivatives
in both differentiation modes (reverse mode: diffrax's online checkpointing, with fewer
checkpoints than steps, so steps are recomputed), with and without the first stage
handed over, equal ``expm(A h)``; an exhausted budget is reported and leaves the state
where it was; a closed loop's program has no host callback."""

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
import pytest

import diffrax

from soro_spt.simulate._integrate import adjoint, advance
from soro_spt.simulate._settings import settings
from soro_spt.simulate._solution import MAX_STEPS, SUCCESS

#: A lightly damped oscillator and a decaying mode: y = (position (2,), velocity (2,)).
A = jnp.asarray([[0.0, 0.0, 1.0, 0.0],
                 [0.0, 0.0, 0.0, 1.0],
                 [-40.0, 3.0, -0.4, 0.0],
                 [2.0, -9.0, 0.0, -1.5]])
H = 0.3
Y0 = jnp.asarray([0.4, -0.2, 0.1, 0.3])


def field(t, y, args):
    return args @ y


def _cfg(max_steps, differentiation="reverse"):
    return settings(t1=H, h_fast=H, slow_every=1, h_slow=None, plant="full",
                    hold="acceleration", solver=diffrax.Dopri5(), rtol=1e-10, atol=1e-12,
                    max_steps=max_steps, delay=0, differentiation=differentiation)


def _end(cfg, handed):
    def y1(y0):
        f0 = field(0.0, y0, A) if handed else None
        return advance(field, y0, 0.0, H, A, 1e-3, jnp.asarray(False), cfg, f0=f0)[0]
    return y1


@pytest.mark.parametrize("max_steps", [64, 256])  # 10 and 23 checkpoints for ~60 steps
@pytest.mark.parametrize("handed", [False, True])
def test_derivatives_of_a_period_are_the_matrix_exponential(max_steps, handed):
    exact = jsl.expm(A * H)
    reverse = _cfg(max_steps)
    assert isinstance(adjoint(reverse), diffrax.RecursiveCheckpointAdjoint)
    y1, steps, _, code = jax.jit(lambda y: advance(field, y, 0.0, H, A, 1e-3,
                                                   jnp.asarray(False), reverse))(Y0)
    assert int(code) == SUCCESS and 23 < int(steps) < 64
    np.testing.assert_allclose(y1, exact @ Y0, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(jax.jit(jax.jacrev(_end(reverse, handed)))(Y0), exact,
                               rtol=1e-9, atol=1e-11)
    forward = _cfg(max_steps, "forward")
    assert isinstance(adjoint(forward), diffrax.ForwardMode)
    np.testing.assert_allclose(jax.jit(jax.jacfwd(_end(forward, handed)))(Y0), exact,
                               rtol=1e-9, atol=1e-11)


def test_an_exhausted_budget_is_reported_and_leaves_the_state():
    y1, steps, _, code = advance(field, Y0, 0.0, H, A, 1e-3, jnp.asarray(False), _cfg(2))
    assert int(code) == MAX_STEPS and int(steps) == 2
    np.testing.assert_array_equal(y1, Y0)
    y1, steps, _, code = advance(field, Y0, 0.0, H, A, 1e-3, jnp.asarray(True), _cfg(2))
    assert int(code) == SUCCESS and int(steps) == 0  # frozen: a zero-length period
    np.testing.assert_array_equal(y1, Y0)


@pytest.mark.parametrize("hold", ["acceleration", "torque"])
def test_a_closed_loop_program_calls_no_host_callback(hold):
    """A closed loop compiles to a program without a host callback, so JAX's persistent
    compilation cache can keep it (it never writes a program with one). The step carried
    from period to period goes to diffrax inside the step-size controller: as
    ``diffeqsolve``'s traced ``dt0`` it would add a run-time check that calls back."""
    import soro_spt as S

    arm = S.paper_arm(2, quadrature_points=2)
    ref = S.SetPoint.uniform(2, [0.0, 0.0, 0.0, 1.0, 0.3, 0.0])
    program = jax.jit(lambda kp: S.simulate(arm, S.PDController(kp, 0.5), ref, t1=0.04,
                                            h_fast=0.01, slow_every=2, hold=hold,
                                            throw=False).q).lower(5.0).as_text()
    assert "while" in program  # the closed loop is in it
    assert "callback" not in program
