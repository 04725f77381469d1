r"""One sampling period: ``y' = field(t, y, args)`` over ``[t0, t0 + h]`` with the chosen
diffrax solver (adaptive steps inside the period, PID step-size control)."""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp

from ._solution import MAX_STEPS, NONFINITE, SOLVER_FAILED, SUCCESS
from ._settings import Settings

__all__ = ["advance", "next_dt", "all_finite", "adjoint", "StepCarriedPID"]


class StepCarriedPID(diffrax.PIDController):
    """diffrax's PID step-size control whose first step is ``first_dt`` (the step the
    closed loop carries from one period to the next), a field of the controller rather
    than ``diffeqsolve``'s ``dt0``. Same steps, same results; but a traced ``dt0`` makes
    diffrax check its sign at run time with a host callback, and a program with a host
    callback is never written to JAX's persistent compilation cache."""

    first_dt: jax.Array | None = None

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        return super().init(terms, t0, t1, y0, self.first_dt if dt0 is None else dt0, args,
                            func, error_order)


def adjoint(cfg: Settings):
    """diffrax's adjoint for ``cfg.differentiation``: forward mode, or the reverse
    adjoint that checkpoints a period's steps online (its number of checkpoints chosen by
    diffrax from ``max_steps``; storing every step was measured and not adopted:
    docs/performance.md). ``None`` (not differentiated) runs the same primal program as
    ``"reverse"``."""
    if cfg.differentiation == "forward":
        return diffrax.ForwardMode()
    return diffrax.RecursiveCheckpointAdjoint()


def all_finite(tree) -> jax.Array:
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def advance(field, y, t0, h, args, dt0, frozen, cfg: Settings, f0=None, probe=None,
            first=False):
    """Solve over one period (zero length when ``frozen``: a failed run stays put).

    ``f0``: ``field(t0, y, args)`` if the caller has it already (only for a solver whose
    :meth:`~soro_spt.simulate._stiff.Unsplit.takes_first_stage`): the solver starts from
    it instead of evaluating it again; not with ``differentiation="reverse"``, where it is
    evaluated again: diffrax's online checkpointing recomputes steps, and with a handed
    first stage its derivative was 4e-9 off ``expm(A h)`` on tests/test_integrate.py's
    field against 2.5e-10 (the forward mode's, and storing every step) without it. ``probe``: the power iteration's vector of
    ``cfg.stability_cap`` (``None`` where there is no cap), ``first`` whether this is
    the run's first period. Returns ``(y1, steps, accepted, code, probe')``; on failure
    ``y1`` is the input ``y``.
    """
    t1 = t0 + jnp.where(frozen, 0.0, h)
    if cfg.differentiation == "reverse":
        f0 = None
    ode_terms, args = cfg.solver.ode_terms(field, y, args)
    dtmax = None
    if probe is not None:
        dtmax, probe = cfg.stability_cap.bound(cfg.solver.explicit_field(field), t0, y,
                                               args, probe, first)
    sol = diffrax.diffeqsolve(
        ode_terms, cfg.solver.solver, t0, t1, None, y, args,
        stepsize_controller=StepCarriedPID(rtol=cfg.rtol, atol=cfg.atol,
                                           first_dt=jnp.asarray(dt0), dtmax=dtmax),
        max_steps=cfg.max_steps, throw=False, saveat=diffrax.SaveAt(t1=True),
        solver_state=None if f0 is None else cfg.solver.first_stage_state(f0),
        adjoint=adjoint(cfg))
    y1 = jax.tree_util.tree_map(lambda x: x[-1], sol.ys)
    code = jnp.where(sol.result == diffrax.RESULTS.successful, SUCCESS,
                     jnp.where(sol.result == diffrax.RESULTS.max_steps_reached, MAX_STEPS,
                               SOLVER_FAILED))
    code = jnp.where((code == SUCCESS) & ~all_finite(y1), NONFINITE, code)
    good = code == SUCCESS
    y1 = jax.tree_util.tree_map(lambda a, b: jnp.where(good, a, b), y1, y)
    return y1, sol.stats["num_steps"], sol.stats["num_accepted_steps"], code, probe


def next_dt(h, accepted, dt):
    """Initial step of the next period: the mean accepted step of this one."""
    return jnp.where(accepted > 0, h / jnp.maximum(accepted, 1), dt)
