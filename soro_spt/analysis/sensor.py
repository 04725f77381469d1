r"""The simulator's sensor as a controller around the controller: its delay line and a
measurement perturbation in the held pytree and the controller's leaves, where the
linearisation of one slow period (:func:`~soro_spt.analysis.period_map`) reaches them.

``simulate(..., delay=d h_f, noise=...)`` shows the controller at fast sample ``k`` the
plant's state of sample ``k - d`` plus noise (:mod:`soro_spt.simulate`). :class:`Sensed`
does the same inside the controller: it keeps the last ``d`` sampled states (the delay
line, ``(d, 2n)``, oldest first) and adds ``perturbation[j]`` at the ``j``-th fast
sample of a slow period (``(m, 2n)``, zero: a leaf to differentiate by). Run without the
simulator's delay and noise, ``Sensed(controller, delay=d)`` is the loop of
``simulate(controller, delay=d h_f)``, with the delay line in the state.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..control.reader import Reader
from ..control.protocol import Controller

__all__ = ["Sensed", "SensorState"]


class SensorState(eqx.Module):
    """The sensor's memory: ``past`` ``(d, 2n)``, the sampled ``(q, qd)`` of the last ``d``
    fast samples, oldest first; ``count``: fast samples taken (an integer: not part of the
    linearised state)."""

    past: jax.Array
    count: jax.Array


class Sensed(Reader):
    """``inner`` reading the state ``delay`` fast periods old plus ``perturbation`` (module
    docstring). ``perturbation``: ``(m, 2n)``, ``m`` the fast samples of a slow period."""

    perturbation: jax.Array
    delay: int = eqx.field(static=True, default=0)

    @classmethod
    def around(cls, inner: Controller, dof: int, slow_every: int, delay: int) -> "Sensed":
        """The sensor with zero perturbation for a ``dof``-strain arm."""
        return cls(inner, perturbation=jnp.zeros((slow_every, 2 * dof)), delay=delay)

    def start(self, terms, t, q, qd, ref):
        y = jnp.concatenate([q, qd])
        return SensorState(past=jnp.tile(y, (self.delay, 1)), count=jnp.zeros((), jnp.int32))

    def read(self, terms, t, q, qd, state):
        n = q.shape[0]
        y = jnp.concatenate([q, qd])
        seen = state.past[0] if self.delay else y
        seen = seen + self.perturbation[state.count % self.perturbation.shape[0]]
        past = jnp.concatenate([state.past[1:], y[None]], 0) if self.delay else state.past
        return seen[:n], seen[n:], SensorState(past=past, count=state.count + 1)
