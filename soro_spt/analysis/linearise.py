r"""The sampled closed loop linearised at its equilibrium: the Jacobian of one slow
period of :func:`soro_spt.simulate`.

The state of the sampled loop at a slow instant is ``z = (q, qd, v)``, ``v`` the
inexact leaves of the controller's held pytree; one slow period of the real closed loop
(``simulate(..., t1=h_s, q0=q, qd0=qd, held0=v)``, every setting as given, the held
clock restarted) maps it to ``z+ = P(z)``. :func:`period_map` finds the fixed point
``z* = P(z*)`` next to the target (the set point at rest, the held values after one
period there; Newton's method on ``P`` when that is not yet a fixed point, e.g. the
integral states of a controller with a wrong model) and ``dP/dz`` there by
``jax.jacfwd`` through the simulator (``differentiation="forward"``). The sampled loop
is locally stable at ``z*`` iff :func:`spectral_radius` ``< 1``.

At ``z*`` exactly the solver's error estimate is zero: error control alone would take
one step per period, and even with the steps of a differentiated run capped inside the
stability region (:func:`soro_spt.simulate`, ``differentiation="forward"``) nothing
controls the tangents' accuracy there (the sampled PD map's radius over ten periods
then differs from the tenth power of one period's by 7e-6 relative). The Jacobian is
therefore the mean of the Jacobians at ``z* + d`` and ``z* - d`` (``d``: ``step``
times ``max(1, |z*|)`` with alternating signs), where the error control resolves the
perturbation: the first-order change of the Jacobian cancels, the error is
``O(step^2)``. The fixed point's residual is ``P(z) - z`` at ``z`` itself (the mean of
``P(z* +- d)`` is off by ``O(step^2)``, which Newton's method would chase).

**Delay and noise.** With ``delay`` (a whole number ``d`` of fast periods) the loop is
the controller around the sensor's delay line (:class:`~soro_spt.analysis.sensor.Sensed`,
the same loop as ``simulate(..., delay=)``): ``z`` holds the last ``d`` sampled states
besides ``(q, qd, v)``. With ``noise_inputs`` the map's Jacobian with respect to a
perturbation ``w`` of the measurement at each of the ``m`` fast samples of the period
(``(m, 2n)``: ``q`` then ``qd``) comes too, ``z+ = P(z*) + A dz + G w``: what
:func:`~soro_spt.analysis.noise_floor` propagates.
"""

from __future__ import annotations

import typing

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from ..arm import Arm
from ..control.protocol import Controller
from ..control.reader import delay_periods
from ..simulate import simulate
from .runs import restarted
from .sensor import Sensed

__all__ = ["PeriodMap", "period_map", "spectral_radius"]


class PeriodMap(typing.NamedTuple):
    """The linearised one-slow-period map of a sampled closed loop.

    ``jacobian``: ``dz+/dz`` at ``z`` (square, ``2n + len(v)``); ``z``: the fixed point
    ``(q, qd, v)``; ``residual``: ``max |P(z) - z|`` there; ``n``: the arm's degrees of
    freedom; ``unravel``: held vector ``v`` -> the controller's held pytree (as
    ``simulate(..., held0=)`` takes it); ``steps``: integrator steps of the period at
    ``z + d``; ``delay``: the measurement delay in fast periods (``> 0``: the held pytree
    is the :class:`~soro_spt.analysis.sensor.Sensed` controller's, the delay line in it);
    ``noise_jacobian``: ``dz+/dw`` ``(len(z), m 2n)`` for the measurement perturbation
    ``w`` at the period's ``m`` fast samples (``period_map(..., noise_inputs=True)``;
    else ``None``).
    """

    jacobian: np.ndarray
    z: np.ndarray
    residual: float
    n: int
    unravel: typing.Callable
    steps: int
    delay: int = 0
    noise_jacobian: np.ndarray | None = None

    @property
    def held(self):
        """The held pytree at the fixed point."""
        return self.unravel(jnp.asarray(self.z[2 * self.n:]))

    @property
    def spectral_radius(self) -> float:
        return spectral_radius(self.jacobian)[0]


def spectral_radius(J):
    """The spectral radius of a square matrix and the eigenvalue that attains it.

    **Arguments:** ``J``: a square matrix (e.g. :attr:`PeriodMap.jacobian`).

    **Returns:** ``(max |lambda|, lambda)`` (a float and a complex).
    """
    J = np.asarray(J)
    if J.ndim != 2 or J.shape[0] != J.shape[1] or J.size == 0:
        raise ValueError(f"spectral_radius: J must be a non-empty square matrix, got shape "
                         f"{J.shape}")
    ev = np.linalg.eigvals(J)
    k = int(np.argmax(np.abs(ev)))
    return float(np.abs(ev[k])), complex(ev[k])


def _map_and_jacobian(arm, model, controller, reference, z, template, settings,
                      inputs=False):
    """``(P(z), dP/dz, dP/dw, steps, status)`` of one slow period: ``jax.jacfwd`` of the
    simulator's own compiled closed loop (not jitted around it, so ``h_fast``, traced in
    the simulator, does not key a program: one per controller structure, arm shape and
    the other static settings; ``settings``: ``(name, value)`` pairs). ``inputs``: also
    by the sensor's perturbation ``w`` (a :class:`Sensed` controller's leaf; else
    ``dP/dw`` is ``None``)."""
    settings = dict(settings)
    n = arm.dof
    dyn, rest = eqx.partition(template, eqx.is_inexact_array)
    _, unravel = ravel_pytree(dyn)

    def period(z, w):
        q, qd, v = z[:n], z[n:2 * n], z[2 * n:]
        ctrl = controller if w is None else eqx.tree_at(
            lambda c: c.perturbation, controller, w.reshape(controller.perturbation.shape))
        sol = simulate(arm, ctrl, reference, q0=q, qd0=qd,
                       held0=eqx.combine(unravel(v), rest), model=model, throw=False,
                       differentiation="forward", **settings)
        out = restarted(sol.held, settings["t1"])
        held, _ = ravel_pytree(eqx.filter(out, eqx.is_inexact_array))
        Pz = jnp.concatenate([sol.q[-1], sol.qd[-1], held])
        return Pz, (Pz, jnp.sum(sol.num_steps), sol.status)

    if not inputs:
        J, (Pz, steps, status) = jax.jacfwd(lambda z: period(z, None), has_aux=True)(z)
        return Pz, J, None, steps, status
    w0 = jnp.zeros(controller.perturbation.size, z.dtype)
    (J, G), (Pz, steps, status) = jax.jacfwd(period, argnums=(0, 1), has_aux=True)(z, w0)
    return Pz, J, G, steps, status


def _check(arm, controller, reference, h_fast, slow_every, step):
    if not isinstance(arm, Arm):
        raise TypeError(f"period_map: arm must be a soro_spt.Arm, got {type(arm).__name__}")
    if not isinstance(controller, Controller):
        raise TypeError(f"period_map: controller must be a soro_spt.control.Controller, got "
                        f"{type(controller).__name__}")
    if not (isinstance(h_fast, (int, float)) and h_fast > 0):
        raise ValueError(f"period_map: h_fast must be a number > 0 (s), got {h_fast!r}")
    if not (isinstance(slow_every, int) and not isinstance(slow_every, bool) and slow_every >= 1):
        raise ValueError(f"period_map: slow_every must be an integer >= 1, got {slow_every!r}")
    if not (isinstance(step, float) and 0 < step < 1e-2):
        raise ValueError(f"period_map: step must be a float in (0, 0.01), got {step!r}")
    if not callable(reference):
        raise TypeError(f"period_map: reference must be a set point (t -> (q^d, qd^d, "
                        f"qdd^d)), got {type(reference).__name__}")
    r0, r1 = reference(0.0), reference(h_fast * slow_every)
    if not all(np.allclose(np.asarray(a), np.asarray(b)) for a, b in zip(r0, r1)) or \
            np.any(np.asarray(r0[1]) != 0) or np.any(np.asarray(r0[2]) != 0):
        raise ValueError("period_map: reference must be a set point (constant q^d, zero "
                         "rates): the loop is linearised at a fixed point")


def period_map(arm, controller, reference, *, h_fast: float, slow_every: int = 1,
               hold: str = "acceleration", model=None, held=None, delay: float = 0.0,
               noise_inputs: bool = False, step: float = 1e-5, newton_steps: int = 4,
               tolerance: float = 1e-9, rtol: float = 1e-10, atol: float = 1e-12,
               max_steps: int = 16384, **settings) -> PeriodMap:
    """The closed loop's one-slow-period map linearised at its fixed point (module
    docstring).

    **Arguments:**

    - ``arm``, ``controller``, ``reference`` (a set point), ``h_fast``, ``slow_every``,
      ``hold``, ``model``: as :func:`soro_spt.simulate`; ``settings``: its other
      keywords (``plant``, ``solver``, ``u_max``, ...; not ``t1``, ``q0``, ``qd0``,
      ``held0``, ``noise``). ``rtol``, ``atol``, ``max_steps``: its solver's, tight by
      default (the Jacobian is only as good as the steps that resolve ``step``).
    - ``held``: the held pytree at the start of a period to begin the search from
      (default: after one period at the target from ``controller.init``; with a delay or
      ``noise_inputs``, the held pytree of the sensed controller, ``PeriodMap.held``).
    - ``delay``: the measurement delay (s), a whole number of fast periods, as
      :func:`soro_spt.simulate` takes it; ``noise_inputs``: also the Jacobian by the
      measurement perturbation (module docstring; ``m 2n`` more columns to compute).
    - ``step``: relative size of the two-sided perturbation ``d``; ``newton_steps``:
      Newton iterations at most; ``tolerance``: ``max |P(z) - z|`` that is a fixed point.

    **Returns:** a :class:`PeriodMap`.
    """
    _check(arm, controller, reference, h_fast, slow_every, step)
    clash = sorted({"t1", "q0", "qd0", "held0", "throw", "differentiation", "noise"}
                   & set(settings))
    if clash:
        raise ValueError(f"period_map: {clash} are set by the linearisation (one slow period "
                         f"from the state being linearised)")
    if not (isinstance(newton_steps, int) and newton_steps >= 0):
        raise ValueError(f"period_map: newton_steps must be an integer >= 0, got "
                         f"{newton_steps!r}")
    d = delay_periods(delay, h_fast, "period_map")
    if not isinstance(noise_inputs, bool):
        raise ValueError(f"period_map: noise_inputs must be True or False, got {noise_inputs!r}")
    sensed = bool(d) or noise_inputs
    if sensed:  # the sensor inside the controller: its delay line in z, w a leaf
        controller = Sensed.around(controller, arm.dof, slow_every, d)
    h_s = float(h_fast) * slow_every
    cfg = dict(settings, t1=h_s, h_fast=float(h_fast), slow_every=slow_every, hold=hold,
               rtol=rtol, atol=atol, max_steps=max_steps)
    frozen = tuple(sorted(cfg.items(), key=lambda kv: kv[0]))
    q_d = jnp.asarray(reference(0.0)[0])
    zero = jnp.zeros_like(q_d)
    if held is None:  # one period of samples at the target
        first = simulate(arm, controller, reference, q0=q_d, qd0=zero, model=model,
                         throw=False, **cfg)  # the simulator's program: h_fast traced
        held = restarted(first.held, h_s)
    dyn, rest = eqx.partition(held, eqx.is_inexact_array)
    v, unravel = ravel_pytree(dyn)
    n = arm.dof
    z = np.concatenate([np.asarray(q_d), np.zeros(n), np.asarray(v)])
    signs = np.where(np.arange(z.size) % 2 == 0, 1.0, -1.0)

    def jacobians(z, inputs):
        """The mean of the Jacobians at ``z +- dz`` (``inputs``: with ``dP/dw``)."""
        dz = step * np.maximum(1.0, np.abs(z)) * signs
        outs = [_map_and_jacobian(arm, model, controller, reference, jnp.asarray(z + s * dz),
                                  held, frozen, inputs) for s in (1, -1)]
        check(outs)
        mean = lambda i: 0.5 * (np.asarray(outs[0][i]) + np.asarray(outs[1][i]))  # noqa: E731
        return mean(1), mean(2) if inputs else None, int(outs[0][3])

    def check(outs):
        bad = [int(o[4]) for o in outs if int(o[4]) != 0]
        if bad:
            raise RuntimeError(f"period_map: the period's simulation failed (status {bad[0]}); "
                               f"raise max_steps or check the loop")

    def evaluate(z):
        centre = _map_and_jacobian(arm, model, controller, reference, jnp.asarray(z), held,
                                   frozen)
        check([centre])
        return (np.asarray(centre[0]),) + jacobians(z, False)

    # The fixed point by Newton's method on the state's Jacobian; the noise's Jacobian
    # (m 2n more columns) at the fixed point only.
    Pz, J, _, steps = evaluate(z)
    residual = float(np.abs(Pz - z).max())
    for _ in range(newton_steps):
        if residual <= tolerance:
            break
        z = z - np.linalg.solve(J - np.eye(z.size), Pz - z)
        Pz, J, _, steps = evaluate(z)
        residual = float(np.abs(Pz - z).max())
    G = None
    if noise_inputs:
        J, G, steps = jacobians(z, True)
    return PeriodMap(jacobian=J, z=z, residual=residual, n=n,
                     unravel=lambda w: eqx.combine(unravel(jnp.asarray(w)), rest), steps=steps,
                     delay=d, noise_jacobian=G)
