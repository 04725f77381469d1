r"""Forward and inverse dynamics from the per-piece terms (docs/model.md):

    forward:  qdd = M(q)^{-1} (s(q, qd) + u)      inverse:  u = M(q) qdd - s(q, qd)

Both take the :class:`~soro_spt.dynamics.PieceTerms` of one state (one kinematics pass,
:func:`~soro_spt.dynamics.piece_terms`) and run the passes of :mod:`soro_spt.articulated`:
O(N K), no mass matrix, no LAPACK call. :class:`~soro_spt.terms.ModelTerms` shares one set
of terms between a control law and the plant's response at the same state.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from . import articulated
from .arm import Arm
from .dynamics import PieceTerms, piece_terms
from .kinematics import check_strain


def _per_piece_vector(pieces: PieceTerms, x, name: str) -> jax.Array:
    """``x`` as a (6N,) array for the arm of ``pieces``; a ``ValueError`` naming ``name`` otherwise."""
    x, n = jnp.asarray(x), pieces.force.shape[0]
    if x.shape != (n * 6,):
        raise ValueError(f"{name} must have shape ({n * 6},) = 6 x num_pieces, got shape {x.shape}")
    return x


def _inertias(pieces: PieceTerms):
    return pieces.inertia, pieces.coupling, pieces.own, pieces.distal


def forces_for(pieces: PieceTerms, qdd) -> jax.Array:
    """``u = M qdd - s`` (6N,) from :class:`PieceTerms` (two sums over the pieces, no solve)."""
    qdd = _per_piece_vector(pieces, qdd, "qdd")
    lhs = articulated.generalised_inertial_forces(*_inertias(pieces), pieces.wrench,
                                                  qdd.reshape(pieces.force.shape), pieces.tip_wrench)
    return (lhs - pieces.force).reshape(-1)


def bias_forces(pieces: PieceTerms) -> jax.Array:
    """``s`` (6N,), all non-control generalised forces, from :class:`PieceTerms`: the
    inverse dynamics at zero acceleration, negated."""
    return -forces_for(pieces, jnp.zeros(pieces.force.size, pieces.force.dtype))


def accelerations_of(pieces: PieceTerms, u=None) -> jax.Array:
    """``qdd = M^{-1} (s + u)`` (6N,) from :class:`PieceTerms` (articulated-body recursion).

    The solve is a ``lax.custom_linear_solve``: ``M v`` by the recursion's two sums
    (:func:`soro_spt.articulated.generalised_inertial_forces` without bias) and ``M^{-1} b``
    by the recursion (:func:`soro_spt.articulated.accelerations` without bias). So
    derivatives never pass through the recursion's scans: the tangent (and, transposed,
    the cotangent) of ``qdd`` is one more solve of ``dM qdd`` and ``d(s + u)``, and only
    the sums and the per-piece terms are differentiated (implicit differentiation of
    ``M qdd = s + u``; ``M`` is symmetric).
    """
    shape = pieces.force.shape
    no_wrench, no_tip = jnp.zeros_like(pieces.wrench), jnp.zeros_like(pieces.tip_wrench)

    def mass_times(v):
        return articulated.generalised_inertial_forces(*_inertias(pieces), no_wrench,
                                                       v.reshape(shape), no_tip).reshape(-1)

    def mass_solve(_, b):
        return articulated.accelerations(*_inertias(pieces), no_wrench, b.reshape(shape),
                                         no_tip).reshape(-1)

    b = bias_forces(pieces)
    if u is not None:
        b = b + _per_piece_vector(pieces, u, "u")
    return jax.lax.custom_linear_solve(mass_times, b, mass_solve, symmetric=True)


@eqx.filter_jit
def forward_dynamics(arm: Arm, q, qd, u=None) -> jax.Array:
    r"""Generalised accelerations ``qdd = M(q)^{-1} (s(q, qd) + u)``, (6N,). ``u`` defaults to 0.

    Solved by the articulated-body recursion of :mod:`soro_spt.articulated` (a
    tip-to-base pass with one 6x6 SPD solve per piece, then a base-to-tip pass),
    O(N K), without forming ``M``; it equals ``solve_mass(*mass_and_forces(arm, q, qd))``
    (plus ``u``) to round-off (``tests/test_articulated.py``).

    **Arguments:** ``q``, ``qd``, ``u``: (6N,) strains, strain rates, generalised control forces.
    """
    pieces = piece_terms(arm, q, qd)
    return accelerations_of(pieces, None if u is None else check_strain(arm, u, "u"))


@eqx.filter_jit
def inverse_dynamics(arm: Arm, q, qd, qdd) -> jax.Array:
    r"""The generalised force that gives the accelerations ``qdd``:
    ``u = M(q) qdd - s(q, qd)``, (6N,).

    The same per-piece terms as :func:`forward_dynamics` (:func:`piece_terms`) and two
    sums over the pieces (:func:`soro_spt.articulated.generalised_inertial_forces`),
    O(N K), without forming ``M`` and without a solve.
    ``forward_dynamics(arm, q, qd, inverse_dynamics(arm, q, qd, a)) = a`` to round-off
    (``tests/test_articulated.py``). Computed-torque laws (``M qdd* - s``) use it.

    **Arguments:** ``q``, ``qd``, ``qdd``: (6N,) strains, strain rates, strain accelerations.
    """
    pieces = piece_terms(arm, q, qd)
    return forces_for(pieces, check_strain(arm, qdd, "qdd"))
