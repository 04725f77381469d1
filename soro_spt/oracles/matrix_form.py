r"""The matrix form of the PCS model: full Jacobians and the integrals as written.

This is the *reference implementation* the fast path (:mod:`soro_spt.dynamics`) is
checked against, and the source of the individual matrices ``C1``, ``C2``, ``D``
when a caller needs them (passivity checks, linearisation). It follows
``docs/model.md`` literally, with spatial (base-frame) Jacobians at the
Gauss-Legendre points: O(N^3 K) per evaluation.

- :func:`piece_frames`: base pose ``G_{n-1}`` and distal block ``S_n`` of every piece;
- :func:`point_kinematics`: poses and own-piece Jacobian blocks at the points;
- :func:`spatial_jacobian`: the full ``(6, 6N)`` spatial Jacobian at every point;
- :func:`dynamics_terms`: ``M, C1, C2, D, K, Y, Q_g, Q_tip, s``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import lie
from ..arm import Arm, rest_strain
from ..kinematics import check_strain
from ..quadrature import gauss_legendre

__all__ = ["PieceFrames", "PointKinematics", "piece_frames", "piece_index", "point_kinematics",
           "spatial_jacobian", "DynamicsTerms", "dynamics_terms"]


def _norm(v):
    """``|v|`` along the last axis with a finite gradient at 0."""
    n2 = jnp.sum(v * v, -1)
    pos = n2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, n2, 1.0)), 0.0)


class PieceFrames(eqx.Module):
    """Per-piece quantities. ``base``: ``G_{n-1}`` (N, 4, 4); ``S``: (N, 6, 6); ``tip``: (4, 4)."""

    base: jax.Array
    S: jax.Array
    tip: jax.Array


class PointKinematics(eqx.Module):
    """Per quadrature point (``P = N K`` points, piece-major).

    ``g`` (P, 4, 4) pose, ``B`` (P, 6, 6) own-piece spatial Jacobian block,
    ``w`` (P,) weight (m). Point ``p`` lies on piece ``piece_index(arm)[p]``.
    """

    g: jax.Array
    B: jax.Array
    w: jax.Array


def piece_frames(arm: Arm, q) -> PieceFrames:
    """Base pose ``G_{n-1}`` and distal Jacobian block ``S_n`` of every piece."""
    xi = q.reshape(arm.num_pieces, 6)
    g_end, T_end = jax.vmap(lie.exp_tangent)(xi, arm.lengths)
    prefix = jax.lax.associative_scan(lie.mm, g_end)  # G_1 ... G_N
    eye = jnp.eye(4, dtype=prefix.dtype)[None]
    base = jnp.concatenate([eye, prefix[:-1]], 0)
    S = lie.mm(lie.Ad(base), T_end)
    return PieceFrames(base=base, S=S, tip=prefix[-1])


def piece_index(arm: Arm) -> np.ndarray:
    """Static piece index of each quadrature point, (N K,)."""
    return np.repeat(np.arange(arm.num_pieces), arm.quadrature_points)


def _nodes(arm: Arm):
    s, w = gauss_legendre(arm.quadrature_points)
    piece = piece_index(arm)
    frac_s = np.tile(s, arm.num_pieces)
    frac_w = np.tile(w, arm.num_pieces)
    lengths = arm.lengths[piece]
    return piece, frac_s * lengths, frac_w * lengths


def point_kinematics(arm: Arm, q, frames: PieceFrames | None = None) -> PointKinematics:
    """Poses and own-piece Jacobian blocks at the Gauss-Legendre points."""
    frames = piece_frames(arm, q) if frames is None else frames
    piece, x, w = _nodes(arm)
    xi = q.reshape(arm.num_pieces, 6)[piece]
    g_loc, T_loc = jax.vmap(lie.exp_tangent)(xi, x)
    G = frames.base[piece]
    return PointKinematics(g=lie.mm(G, g_loc), B=lie.mm(lie.Ad(G), T_loc), w=w)


def spatial_jacobian(arm: Arm, frames: PieceFrames, points: PointKinematics) -> jax.Array:
    """Full spatial Jacobians at the points, (P, 6, 6N). For oracles and ``dynamics_terms``."""
    n = np.arange(arm.num_pieces)
    piece = piece_index(arm)
    earlier = (n[None, :] < piece[:, None])[:, None, :, None]
    own = (n[None, :] == piece[:, None])[:, None, :, None]
    S = jnp.swapaxes(frames.S, 0, 1)[None]  # (1, 6, N, 6)
    B = points.B[:, :, None, :]
    J = jnp.where(earlier, S, 0.0) + jnp.where(own, B, 0.0)
    return J.reshape(J.shape[0], 6, arm.dof)


class DynamicsTerms(eqx.Module):
    """The terms of ``M qdd + (C1 + C2 + D) qd = -K (q - q*) - Y qd + Q_g + Q_tip + u``.

    ``M, C1, C2, D, K, Y``: (6N, 6N); ``gravity`` (``Q_g``), ``tip`` (``Q_tip``) and
    ``s`` (all non-control forces): (6N,).
    """

    M: jax.Array
    C1: jax.Array
    C2: jax.Array
    D: jax.Array
    K: jax.Array
    Y: jax.Array
    gravity: jax.Array
    tip: jax.Array
    s: jax.Array


def _body_jacobians(arm: Arm, q):
    frames = piece_frames(arm, q)
    points = point_kinematics(arm, q, frames)
    J = lie.Ad_inv(points.g) @ spatial_jacobian(arm, frames, points)
    return J, (frames, points)


def dynamics_terms(arm: Arm, q, qd) -> DynamicsTerms:
    """Matrix form of the dynamics (docs/model.md integrals, body Jacobians). O(N^3 K)."""
    q, qd = check_strain(arm, q), check_strain(arm, qd, "qd")
    J, Jd, (frames, points) = jax.jvp(
        lambda q: _body_jacobians(arm, q), (q,), (qd,), has_aux=True)
    w = points.w[:, None, None]
    Ma = arm.inertia_diag
    eta = jnp.einsum("pij,j->pi", J, qd)
    JT = jnp.swapaxes(J, -1, -2)
    M = jnp.sum(w * JT @ (Ma[:, None] * J), 0)
    # C1 = int J^T (coad_eta Ma + Ma ad_eta) J. The Ma ad_eta term vanishes on qd
    # (ad_eta eta = 0), so C1 qd is int J^T coad_eta Ma eta; it makes
    # coad_eta Ma + Ma ad_eta skew, hence Mdot - 2 (C1 + C2) skew (docs/model.md).
    C1 = jnp.sum(w * JT @ (lie.coad(eta) @ (Ma[:, None] * J)
                           + Ma[:, None] * (lie.ad(eta) @ J)), 0)
    C2 = jnp.sum(w * JT @ (Ma[:, None] * Jd), 0)
    cd = _norm(eta[:, 3:])[:, None] * arm.drag_coefficients
    drag = jnp.concatenate([jnp.zeros_like(cd), cd], -1)
    D = jnp.sum(w * JT @ (drag[:, :, None] * J), 0)
    R = points.g[:, :3, :3]
    grav_body = arm.net_weight_density * jnp.einsum("pji,j->pi", R, arm.gravity_base)
    gravity = jnp.sum(points.w[:, None] * jnp.einsum(
        "pji,pj->pi", J[:, 3:, :], grav_body), 0)
    J_tip = lie.Ad_inv(frames.tip) @ jnp.swapaxes(frames.S, 0, 1).reshape(6, arm.dof)
    tip = J_tip[3:].T @ (frames.tip[:3, :3].T @ arm.tip_force)
    K = jnp.diag(arm.stiffness)
    Y = jnp.diag(arm.damping)
    s = -(C1 + C2 + D) @ qd - K @ (q - rest_strain(arm)) - Y @ qd + gravity + tip
    return DynamicsTerms(M=M, C1=C1, C2=C2, D=D, K=K, Y=Y, gravity=gravity, tip=tip, s=s)
