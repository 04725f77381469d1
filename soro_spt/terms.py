r"""The model evaluated at one state, lazily: what a controller (and the plant) asks for.

A :class:`ModelTerms` holds an :class:`~soro_spt.Arm` and a state ``(q, qd)`` and
computes, on first request and once per trace, the quantities controllers use:
``(M, s)`` (:func:`~soro_spt.mass_and_forces`), the mass matrix alone, the
gravity/buoyancy/tip-load force, the accelerations under a given torque and the
torque that gives given accelerations.
Sharing one object between the plant and a controller that uses the exact model
means the model is evaluated once per state. It is a plain Python object, created
inside traced code; it is never carried across a ``jit``/``scan`` boundary.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .arm import Arm, rest_strain
from .dynamics import (accelerations_of, forces_for, mass_and_forces, mass_matrix,
                       noncontrol_forces, piece_terms, solve_mass)

__all__ = ["ModelTerms"]


class ModelTerms:
    """``arm`` evaluated at ``(q, qd)``; every quantity computed at most once."""

    def __init__(self, arm: Arm, q, qd):
        self.arm, self.q, self.qd = arm, q, qd
        self._cache = {}

    def _get(self, name, compute):
        if name not in self._cache:
            self._cache[name] = compute()
        return self._cache[name]

    def mass_and_forces(self) -> tuple[jax.Array, jax.Array]:
        """``(M(q), s(q, qd))``, ``s`` all non-control generalised forces."""
        return self._get("Ms", lambda: mass_and_forces(self.arm, self.q, self.qd))

    @property
    def M(self) -> jax.Array:
        return self.mass_and_forces()[0]

    @property
    def s(self) -> jax.Array:
        return self.mass_and_forces()[1]

    def mass_matrix(self) -> jax.Array:
        """``M(q)``, from ``(M, s)`` when those were computed already."""
        if "Ms" in self._cache:
            return self._cache["Ms"][0]
        return self._get("M", lambda: mass_matrix(self.arm, self.q))

    def gravity_and_tip(self) -> jax.Array:
        """``Q_g(q) + Q_tip(q) = s(q, 0) + K (q - q*)`` (gravity, buoyancy and tip load)."""
        def compute():
            zero = jnp.zeros_like(self.q)
            return (noncontrol_forces(self.arm, self.q, zero)
                    + self.arm.stiffness * (self.q - rest_strain(self.arm)))
        return self._get("gravity_and_tip", compute)

    def pieces(self):
        """The per-piece terms of the recursion (:func:`~soro_spt.dynamics.piece_terms`)."""
        return self._get("pieces", lambda: piece_terms(self.arm, self.q, self.qd))

    def accelerations(self, u) -> jax.Array:
        """``qdd = M^{-1} (s + u)``: from ``(M, s)`` if already computed, else by
        the articulated-body recursion (which need not form ``M``)."""
        if "Ms" in self._cache:
            M, s = self._cache["Ms"]
            return solve_mass(M, s + u)
        return accelerations_of(self.pieces(), u)

    def inverse_dynamics(self, qdd) -> jax.Array:
        """``u = M qdd - s``: from ``(M, s)`` if already computed, else by
        the recursion's two sums (no ``M``, no solve; the same per-piece terms as
        :meth:`accelerations`, so a computed-torque law and the plant's response at one
        state share their kinematics)."""
        if "Ms" in self._cache:
            M, s = self._cache["Ms"]
            return M @ qdd - s
        return forces_for(self.pieces(), qdd)
