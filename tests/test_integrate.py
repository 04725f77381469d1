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
    y1, steps, _, code, _ = jax.jit(lambda y: advance(field, y, 0.0, H, A, 1e-3,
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
    y1, steps, _, code, _ = advance(field, Y0, 0.0, H, A, 1e-3, jnp.asarray(False), _cfg(2))
    assert int(code) == MAX_STEPS and int(steps) == 2
    np.testing.assert_array_equal(y1, Y0)
    y1, steps, _, code, _ = advance(field, Y0, 0.0, H, A, 1e-3, jnp.asarray(True), _cfg(2))
    assert int(code) == SUCCESS and int(steps) == 0  # frozen: a zero-length period
    np.testing.assert_array_equal(y1, Y0)


#: A stiff linear field: a lightly damped oscillator and a mode relaxing at 2000 s^-1.
A_STIFF = jnp.asarray([[0.0, 0.0, 1.0, 0.0],
                       [0.0, 0.0, 0.0, 1.0],
                       [-40.0, 0.0, -0.4, 0.0],
                       [0.0, -4000.0, 0.0, -2002.0]])


def _stiff_end(cfg, probe):
    def y1(y0):
        out = advance(field, y0, 0.0, H, A_STIFF, 1e-3, jnp.asarray(False), cfg,
                      probe=probe, first=True)
        return out[0], out[1]
    return y1


@pytest.mark.parametrize("differentiation", ["forward", "reverse"])
def test_the_stability_cap_makes_a_stiff_period_derivative_right(differentiation):
    """Dopri5 on a stiff linear field: its error control keeps the solution right but
    takes steps at the edge of the stability region, which its tangents do not survive
    (2e-6 off here, over one period); with the cap every step is inside the region and
    the Jacobian of the period is expm(A h) to round-off."""
    cfg = settings(t1=H, h_fast=H, slow_every=1, h_slow=None, plant="full",
                   hold="acceleration", solver=diffrax.Dopri5(), rtol=1e-6, atol=1e-8,
                   max_steps=4096, delay=0, differentiation=differentiation)
    cap = cfg.stability_cap
    assert cap.limit == pytest.approx(3.3066, abs=1e-3)  # Dopri5's real-axis limit
    exact = jsl.expm(A_STIFF * H)
    jac = jax.jacfwd if differentiation == "forward" else jax.jacrev
    errors = {}
    for name, probe in (("uncapped", None), ("capped", cap.start(Y0))):
        y1, steps = jax.jit(_stiff_end(cfg, probe))(Y0)
        np.testing.assert_allclose(y1, exact @ Y0, rtol=1e-5, atol=1e-6)  # right either way
        J = jax.jit(jac(lambda y, p=probe: _stiff_end(cfg, p)(y)[0]))(Y0)
        errors[name] = float(np.max(np.abs(J - exact)))
        if name == "capped":  # steps of at most 0.75 * 3.31 / 2000 s
            assert int(steps) >= H / (0.75 * 3.31 / 2000.0)
    assert errors["capped"] < 1e-10, errors
    assert errors["uncapped"] > 1e4 * errors["capped"], errors


@pytest.mark.parametrize("hold,differentiation", [("acceleration", None), ("torque", None),
                                                   ("acceleration", "forward")])
def test_a_closed_loop_program_calls_no_host_callback(hold, differentiation):
    """A closed loop compiles to a program without a host callback, so JAX's persistent
    compilation cache can keep it (it never writes a program with one). The step carried
    from period to period goes to diffrax inside the step-size controller: as
    ``diffeqsolve``'s traced ``dt0`` it would add a run-time check that calls back."""
    import soro_spt as S

    arm = S.paper_arm(2, quadrature_points=2)
    ref = S.SetPoint.uniform(2, [0.0, 0.0, 0.0, 1.0, 0.3, 0.0])
    program = jax.jit(lambda kp: S.simulate(arm, S.PDController(kp, 0.5), ref, t1=0.04,
                                            h_fast=0.01, slow_every=2, hold=hold,
                                            throw=False,
                                            differentiation=differentiation).q
                      ).lower(5.0).as_text()
    assert "while" in program  # the closed loop is in it
    assert "callback" not in program
