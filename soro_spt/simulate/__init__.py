r"""Closed-loop simulation: one multi-rate runner for every controller.

:func:`simulate` runs any :class:`~soro_spt.control.Controller` on the PCS plant.
Fast period ``h_f``, slow period ``h_s = m h_f``, realised as nested ``lax.scan``s:
at every slow instant the controller samples its slow layer, at every fast instant
its fast layer; the plant is advanced over each fast period with a diffrax solver
(adaptive inside the period).

- ``hold="acceleration"`` (default): what the controller decided at its samples is
  held, and the torque is re-formed from its model at the current state between
  samples (for SPT: the backstepping targets are held, an inner inverse-dynamics
  loop; for PD: the law is evaluated continuously).
- ``hold="torque"``: zero-order hold of the torque written at each fast sample
  (SPT: ``u_s`` as formed at the last slow sample): what a digital controller on a
  robot does.
- ``plant="full"``: the true coupled dynamics; ``plant="decomposed"``: the paper's
  scheme, for controllers with a fast/slow partition (each subsystem integrated
  with the other frozen at the slow sample and the held coupling acceleration).
- ``model=``: the controller's own arm (parameters differ from the plant's).
- ``u_max``: actuator saturation; ``noise``: seeded measurement noise
  (:class:`Noise`); ``delay``: measurement delay in seconds, a whole number of fast
  periods. Noise and delay act on what the controller samples; with
  ``hold="acceleration"`` the torque between samples is re-formed at the plant's
  true state (an idealised inner loop; use ``hold="torque"`` for a digital one).

All of it is ``jit``-able, ``eqx.filter_vmap``-able over batched controllers, arms,
noise keys (topology and time grid are static) and differentiable in every leaf
(reverse mode: diffrax's checkpointed adjoint inside a period, ``jax.checkpoint``
around each slow period; ``differentiation="forward"``: diffrax's forward mode, for
``jax.jvp`` and ``jax.jacfwd``).

**Failures.** Every period is solved with ``throw=False``; the first failure is
recorded in :attr:`Solution.status` with its time and the last finite state, and the
run is frozen from there (later periods take zero steps), so one diverging member of
a batch does not poison the others. With ``throw=True`` (default) a failure raises
:class:`SimulationError` when called eagerly, or an ``eqx.error_if`` runtime error
under a transformation.
"""

from __future__ import annotations

import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp

from ..arm import Arm
from ..control.protocol import Controller
from ..control.references import check_reference
from ..precision import warn_if_float32
from ._closed_loop import run
from ._stiff import ViscoelasticSplit
from ._settings import Noise, check_drive, check_model, initial_state, settings
from ._solution import (
    MAX_STEPS,
    NONFINITE,
    SOLVER_FAILED,
    STATUS_MESSAGES,
    Status,
    SUCCESS,
    SimulationError,
    Solution,
    raise_if_failed,
)

#: The error of a run simulated with ``differentiation=None`` and then differentiated.
NOT_DIFFERENTIATED = (
    "simulate(..., differentiation=None) was differentiated: a run that is not "
    "differentiated takes an explicit solver's steps by error control alone, and on a stiff "
    "loop its derivatives are wrong; pass differentiation='reverse' (jax.grad) or "
    "'forward' (jax.jvp, jax.jacfwd)")

__all__ = ["simulate", "simulate_spt", "simulate_pd", "stiff_solver", "ViscoelasticSplit",
           "Noise", "Solution",
           "SimulationError", "raise_if_failed", "SUCCESS", "MAX_STEPS", "NONFINITE",
           "SOLVER_FAILED", "STATUS_MESSAGES", "Status"]


def stiff_solver() -> ViscoelasticSplit:
    """The recommended solver for stiff closed loops that keep the viscoelastic plant
    and run long between samples (PD or the robust regulator acting between samples
    0.05 s or more apart, the open-loop arm) or act between samples with high gains:
    the plant's Kelvin-Voigt forces implicit through the period's first mass matrix,
    the rest explicit, by diffrax's IMEX ``KenCarp4`` (:class:`ViscoelasticSplit`;
    full plant only). At the paper's gains and 10 ms samples Dopri5 (the default) was
    faster in every loop measured, torques held or not. Measurements and the
    alternatives: docs/performance.md, "Stiff solver"."""
    return ViscoelasticSplit()


def simulate(arm: Arm, controller: Controller, reference, *, t1: float, h_fast: float = 0.01,
             slow_every: int | None = None, h_slow: float | None = None, plant: str = "full",
             hold: str = "acceleration", model: Arm | None = None, solver=None,
             rtol: float = 1e-6, atol: float = 1e-8, max_steps: int = 4096, u_max=None,
             noise: Noise | None = None, delay: float = 0.0, throw: bool = True, q0=None,
             qd0=None, held0=None, differentiation: str | None = None, actuation=None,
             model_actuation=None) -> Solution:
    r"""Run ``controller`` on ``arm`` from ``t = 0`` to ``t1`` (module docstring).

    **Arguments:**

    - ``arm``: the plant; ``controller``: any :class:`~soro_spt.control.Controller`;
      ``reference``: ``t -> (q^d, qd^d, qdd^d)`` (e.g. :class:`~soro_spt.SetPoint`).
    - ``t1``: horizon (s), a multiple of ``h_slow``. ``h_fast``: fast period ``h_f`` (s).
      ``slow_every``: ``m`` (integer, default 10) or ``h_slow = m h_f``. Static.
    - ``plant``: ``"full"`` or ``"decomposed"``; ``hold``: ``"acceleration"`` or
      ``"torque"``; ``model``: the controller's arm (default: the plant, exact model).
    - ``solver``: a diffrax solver (default ``diffrax.Dopri5()``;
      :func:`stiff_solver` for stiff loops); ``rtol``, ``atol``: its tolerances;
      ``max_steps``: its step budget per period (and the size of the checkpointing
      for gradients).
    - ``u_max``: saturation, scalar or ``(6N,)``, ``|u_i| <= u_max_i``; ``noise``: a
      :class:`Noise`; ``delay``: measurement delay (s), a multiple of ``h_fast``.
    - ``throw``: raise on failure or only record ``Solution.status``.
    - ``q0``, ``qd0``: initial state, default the straight rod at rest; ``held0``: the
      controller's held pytree at the start (default ``controller.init``; e.g. the
      ``held`` of an earlier :class:`Solution` to continue it).
    - ``differentiation``: how the run will be differentiated: ``None`` (default: not
      at all; differentiating it raises), ``"reverse"`` (``jax.grad``, ``jax.vjp``) or
      ``"forward"`` (``jax.jvp``, ``jax.jacfwd``: no reverse pass, so it compiles in well
      under half the time; for a few parameters, e.g. ``soro_spt.tune(..., mode="forward")``).
      A differentiated run with an explicit solver caps its steps inside the solver's
      stability region for the loop's stiffest mode (estimated at every period): on a
      stiff loop the error control of the solution alone lets steps through at which the
      sensitivities grow without bound, and the derivative is wrong while the solution
      is right. Static. docs/tuning.md, "Gradients you can trust".
    - ``actuation``: the plant's actuators (:class:`~soro_spt.actuation.Actuation`):
      the controller then writes their efforts ``a`` (m,) (a controller with
      ``commands = "efforts"``, e.g. :class:`~soro_spt.control.ActuatorPID`, or a
      full-force law through :class:`~soro_spt.control.Allocated`), held between samples
      (``hold="torque"``), clipped to the actuation's bounds, and the plant feels
      ``B(q) a`` at its current shape; ``Solution.u`` holds the efforts written and
      ``Solution.records`` how many were clipped (``clipped_efforts``) and by how much
      (``clip``) at each sample. ``model_actuation``: the controller's model of the
      actuators (offsets, areas; default ``actuation``). docs/actuation.md.

    **Returns:** a :class:`Solution` on the fast grid.
    """
    if not isinstance(arm, Arm):
        raise TypeError(f"arm must be a soro_spt.Arm, got {type(arm).__name__}")
    if not isinstance(controller, Controller):
        raise TypeError(f"controller must be a soro_spt.control.Controller (e.g. "
                        f"SPTController, PDController), got {type(controller).__name__}")
    warn_if_float32(arm.young)
    cfg = settings(t1=t1, h_fast=h_fast, slow_every=slow_every, h_slow=h_slow, plant=plant,
                   hold=hold, solver=solver, rtol=rtol, atol=atol, max_steps=max_steps,
                   delay=delay, differentiation=differentiation)
    controller.check(arm)
    if cfg.plant == "decomposed" and not controller.decomposable:
        raise ValueError(f"plant='decomposed' needs a controller with a fast/slow partition "
                         f"and coupling (e.g. SPTController), got {type(controller).__name__}")
    check_reference(arm, reference)
    check_model(arm, model)
    drive, model_actuation = check_drive(arm, controller, cfg, u_max, actuation, model_actuation)
    if noise is not None and not isinstance(noise, Noise):
        raise TypeError(f"noise must be a soro_spt.Noise or None, got {type(noise).__name__}")
    q0, qd0 = initial_state(arm, q0, qd0)
    inputs = (arm, model, controller, reference, q0, qd0, held0, drive, model_actuation, noise)
    if cfg.differentiation is None:
        inputs = eqxi.nondifferentiable(inputs, msg=NOT_DIFFERENTIATED)
    # h_fast traced: runs that differ only in it share one program.
    sol = run(*inputs, jnp.asarray(float(h_fast), q0.dtype), cfg)
    if not throw:
        return sol
    if isinstance(sol.status, jax.core.Tracer):
        # Under a transformation: a runtime error with the status's message (its time
        # and state: rerun with throw=False and read Solution.failure_time, ...).
        return sol.result.error_if(sol, sol.status != SUCCESS)
    return raise_if_failed(sol, "simulate",
                           f" (max_steps = {cfg.max_steps} per period of {float(h_fast):g} s)")


def simulate_spt(arm, controller, reference, **kwargs) -> Solution:
    """:func:`simulate` (kept for the paper's name of the two-rate SPT run)."""
    return simulate(arm, controller, reference, **kwargs)


def simulate_pd(arm, controller, reference, *, t1, dt=0.01, **kwargs) -> Solution:
    """:func:`simulate` at one rate, period ``dt`` (``h_fast = dt``, ``slow_every = 1``)."""
    return simulate(arm, controller, reference, t1=t1, h_fast=dt, slow_every=1, **kwargs)
