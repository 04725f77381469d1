r"""The model evaluated at one state, lazily: what a controller (and the plant) asks for.

A :class:`ModelTerms` holds an :class:`~soro_spt.Arm` and a state ``(q, qd)`` and
computes, on first request and once per trace, the quantities controllers use:
``(M, s)``, the mass matrix alone, the gravity/buoyancy/tip-load force, the
accelerations under a given torque and the torque that gives given accelerations;
with an :class:`~soro_spt.actuation.Actuation`, its lengths and matrix ``B(q)``.
All of them come from one evaluation of the kinematics (the pieces' local
kinematics and the chain of frames): the mass matrix, ``s`` and the recursion's
quantities through its per-piece terms (:func:`~soro_spt.dynamics.piece_terms`),
the gravity term directly; none needs LAPACK.
Sharing one object between the plant and a controller that uses the exact model
means the model is evaluated once per state. It is a plain Python object, created
inside traced code; it is never carried across a ``jit``/``scan`` boundary.
"""

from __future__ import annotations

import jax

from .arm import Arm
from .dynamics import gravity_and_tip_forces, mass_from_pieces, piece_terms, state_kinematics
from .forward_inverse import accelerations_of, bias_forces, forces_for

__all__ = ["ModelTerms"]


class ModelTerms:
    """``arm`` evaluated at ``(q, qd)``; every quantity computed at most once."""

    def __init__(self, arm: Arm, q, qd, actuation=None):
        self.arm, self.q, self.qd, self.actuation = arm, q, qd, actuation
        self._cache = {}

    def copy(self) -> "ModelTerms":
        """A copy that starts from what is computed so far and keeps what it computes
        to itself: for a ``lax.cond`` branch, whose traced values must not reach the
        caller through the shared cache."""
        out = ModelTerms(self.arm, self.q, self.qd, self.actuation)
        out._cache = dict(self._cache)
        return out

    def _get(self, name, compute):
        if name not in self._cache:
            self._cache[name] = compute()
        return self._cache[name]

    def kinematics(self):
        """The pieces' local kinematics and the chain of frames at this state
        (:func:`~soro_spt.dynamics.state_kinematics`): everything below comes from them."""
        return self._get("kinematics", lambda: state_kinematics(self.arm, self.q, self.qd))

    def pieces(self):
        """The per-piece terms of the articulated-body recursion at this state
        (:func:`~soro_spt.dynamics.piece_terms`)."""
        return self._get("pieces", lambda: piece_terms(self.arm, self.q, self.qd,
                                                       self.kinematics()))

    def mass_and_forces(self) -> tuple[jax.Array, jax.Array]:
        """``(M(q), s(q, qd))``, ``s`` all non-control generalised forces."""
        return self.mass_matrix(), self.s

    @property
    def M(self) -> jax.Array:
        return self.mass_matrix()

    @property
    def s(self) -> jax.Array:
        """``s`` from the per-piece terms (:func:`~soro_spt.forward_inverse.bias_forces`)."""
        return self._get("s", lambda: bias_forces(self.pieces()))

    def mass_matrix(self) -> jax.Array:
        """``M(q)``, assembled from the per-piece terms."""
        return self._get("M", lambda: mass_from_pieces(self.pieces()))

    def gravity_and_tip(self) -> jax.Array:
        """``Q_g(q) + Q_tip(q) = s(q, 0) + K (q - q*)`` (gravity, buoyancy and tip load),
        from this state's kinematics (:func:`~soro_spt.dynamics.gravity_and_tip_forces`)."""
        return self._get("gravity_and_tip",
                         lambda: gravity_and_tip_forces(self.arm, *self.kinematics()))

    def accelerations(self, u) -> jax.Array:
        """``qdd = M^{-1} (s + u)`` by the articulated-body recursion (no ``M``, no LAPACK)."""
        return accelerations_of(self.pieces(), u)

    def actuator_paths(self) -> tuple[jax.Array, jax.Array]:
        """``(l(q), B(q))``: the lengths (m,) and actuation matrix (6N, m) of the model's
        actuators (:class:`~soro_spt.actuation.Actuation`; ``ValueError`` without one)."""
        if self.actuation is None:
            raise ValueError("these model terms have no actuation: the controller needs one "
                             "(simulate(..., actuation=...))")
        return self._get("actuator_paths",
                         lambda: self.actuation.lengths_and_matrix(self.arm, self.q))

    def inverse_dynamics(self, qdd) -> jax.Array:
        """``u = M qdd - s`` by the recursion's two sums (no ``M``, no solve)."""
        return forces_for(self.pieces(), qdd)
