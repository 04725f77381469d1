r"""One sampling period: ``y' = field(t, y, args)`` over ``[t0, t0 + h]`` with the chosen
diffrax solver (adaptive steps inside the period, PID step-size control)."""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp

from ._solution import MAX_STEPS, NONFINITE, SOLVER_FAILED, SUCCESS
from ._settings import Settings

__all__ = ["advance", "next_dt", "all_finite", "adjoint", "STORE_EVERY_STEP", "StepCarriedPID"]

#: Reverse mode stores every step of a period when its step budget ``max_steps`` is at
#: most this: no step is recomputed in the backward pass, and the program compiles
#: faster than the online checkpointing's (docs/performance.md). That is no more memory
#: than diffrax's automatic choice for the default budget (90 checkpoints for 4096).
STORE_EVERY_STEP = 64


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
    """diffrax's adjoint for ``cfg.differentiation``: forward mode, or the checkpointed
    reverse adjoint (every step stored for budgets up to :data:`STORE_EVERY_STEP`)."""
    if cfg.differentiation == "forward":
        return diffrax.ForwardMode()
    if cfg.max_steps <= STORE_EVERY_STEP:
        return diffrax.RecursiveCheckpointAdjoint(checkpoints=cfg.max_steps)
    return diffrax.RecursiveCheckpointAdjoint()


def all_finite(tree) -> jax.Array:
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def advance(field, y, t0, h, args, dt0, frozen, cfg: Settings, f0=None):
    """Solve over one period (zero length when ``frozen``: a failed run stays put).

    ``f0``: ``field(t0, y, args)`` if the caller has it already (only for a solver whose
    :meth:`~soro_spt.simulate._stiff.Unsplit.takes_first_stage`): the solver starts from
    it instead of evaluating it again. Returns ``(y1, steps, accepted, code)``; on
    failure ``y1`` is the input ``y``.
    """
    t1 = t0 + jnp.where(frozen, 0.0, h)
    terms, args = cfg.solver.terms(field, y, args)
    sol = diffrax.diffeqsolve(
        terms, cfg.solver.solver, t0, t1, None, y, args,
        stepsize_controller=StepCarriedPID(rtol=cfg.rtol, atol=cfg.atol,
                                           first_dt=jnp.asarray(dt0)),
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
    return y1, sol.stats["num_steps"], sol.stats["num_accepted_steps"], code


def next_dt(h, accepted, dt):
    """Initial step of the next period: the mean accepted step of this one."""
    return jnp.where(accepted > 0, h / jnp.maximum(accepted, 1), dt)
