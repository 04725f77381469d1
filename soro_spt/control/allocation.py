r"""A full-force law on an arm with few bounded actuators: allocate its command.

:class:`Allocated` wraps any controller that commands a generalised force ``u_c``
(6N,) on every strain (SPT, PD, the robust regulator) and writes, at each fast
sample, the admissible efforts closest to it,

    a = argmin_{lower <= a <= upper} |W (B(q) a - u_c)|,   W = K^{-1} (default),

(a bounded least-squares problem, :func:`~soro_spt.actuation.bounded_lsq.bounded_lstsq`;
``W = K^{-1}`` weighs every strain by the deflection the missing force would cause).
It records the part of the command no admissible effort produces,
``unallocated = |W (B a - u_c)| / |W u_c|`` (0: produced exactly; 1: nothing of it).
The wrapped law's own analysis (its Lyapunov function, its poles) assumes ``u_c`` is
applied; with ``m < 6N`` efforts it is not, and nothing of that analysis carries over.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..actuation.bounded_lsq import bounded_lstsq
from .protocol import Controller

__all__ = ["Allocated"]


class Allocated(Controller):
    """``controller``'s command mapped to the actuators' efforts (module docstring).
    ``weights`` (6N,) or ``None`` (``1 / K`` of the controller's model)."""

    controller: Controller
    weights: jax.Array | None = None

    commands = "efforts"

    def __check_init__(self):
        if not isinstance(self.controller, Controller):
            raise ValueError(f"Allocated.controller must be a soro_spt.control.Controller, got "
                             f"{type(self.controller).__name__}")
        if getattr(self.controller, "commands", "force") != "force":
            raise ValueError(f"Allocated.controller must command a generalised force, got "
                             f"{type(self.controller).__name__} (it commands efforts already)")

    @property
    def slow_terms(self):
        return self.controller.slow_terms

    @property
    def has_slow_layer(self) -> bool:
        return self.controller.has_slow_layer

    def check(self, arm) -> None:
        self.controller.check(arm)
        if self.weights is not None and jnp.shape(self.weights) != (arm.dof,):
            raise ValueError(f"Allocated.weights must have shape ({arm.dof},), got "
                             f"{jnp.shape(self.weights)}")

    def init(self, terms, t, q, qd, ref):
        return self.controller.init(terms, t, q, qd, ref)

    def sample_slow(self, terms, t, q, qd, ref, held):
        return self.controller.sample_slow(terms, t, q, qd, ref, held)

    def sample_fast(self, terms, t, q, qd, ref, held):
        return self.controller.sample_fast(terms, t, q, qd, ref, held)

    def allocate(self, terms, u):
        """``(a, unallocated)`` for the command ``u`` at the state of ``terms``."""
        act = terms.actuation
        B = terms.actuator_paths()[1]
        w = 1.0 / terms.arm.stiffness if self.weights is None else self.weights
        fit = bounded_lstsq(w[:, None] * B, w * u, act.lower, act.upper)
        size = jnp.sqrt(jnp.sum((w * u) ** 2))
        missing = jnp.sqrt(jnp.sum(fit.residual ** 2))
        return fit.x, jnp.where(size > 0, missing / jnp.where(size > 0, size, 1.0), 0.0)

    def held_torque(self, terms, q, qd, held):
        return self.allocate(terms, self.controller.held_torque(terms, q, qd, held))[0]

    def torque(self, terms, q, qd, held):
        return self.allocate(terms, self.controller.torque(terms, q, qd, held))[0]

    def diagnostics(self, terms, q, qd, ref, held) -> dict:
        u = self.controller.held_torque(terms, q, qd, held)
        out = dict(self.controller.diagnostics(terms, q, qd, ref, held))
        out["unallocated"] = self.allocate(terms, u)[1]
        return out
