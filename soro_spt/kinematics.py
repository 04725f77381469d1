r"""PCS kinematics in the base frame.

Piece ``n`` spans ``X in [L_{n-1}, L_n]`` with local abscissa ``x``;
``g(X) = G_{n-1} exp(x hat xi_n)`` with ``G_{n-1} = g(L_{n-1})``.

Everything is expressed with *spatial* (base-frame) Jacobians, which is what
makes the dynamics cheap: the spatial twist of a point of piece ``n`` is

    V(X) = sum_{j<n} S_j xid_j + B_n(x) xid_n,
    S_j = Ad_{G_{j-1}} T_{xi_j}(l_j),   B_n(x) = Ad_{G_{n-1}} T_{xi_n}(x),

so the columns of every piece before ``n`` are constant along piece ``n``.
The body twist is ``eta = Ad_{g(X)}^{-1} V``.

This module is the fast path (:func:`local_kinematics`, :func:`chain`), which works
in the body frame of each point with the closed-form 3x3 blocks of
``lie.exp_tangent_blocks`` in the layout of :mod:`soro_spt.pointwise`
(docs/performance.md), and what is built on it (:func:`tip_pose`, :func:`backbone`).
The matrix-valued kinematics (full spatial Jacobians) is the reference
implementation in :mod:`soro_spt.oracles.matrix_form`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import pointwise as pw
from . import lie
from .arm import Arm
from .quadrature import gauss_legendre


def check_strain(arm: Arm, q, name: str = "q") -> jax.Array:
    """``q`` as an array of shape ``(6N,)``; a ``ValueError`` naming ``name`` otherwise."""
    q = jnp.asarray(q)
    if q.shape != (arm.dof,):
        raise ValueError(
            f"{name} must have shape ({arm.dof},) = 6 x num_pieces for a "
            f"{arm.num_pieces}-piece arm, got shape {q.shape}")
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.result_type(float))
    return q


# ---------------------------------------------------------------------------
# Fast path: body-frame kinematics, component-major layout (see pointwise)
# ---------------------------------------------------------------------------


class LocalKinematics(eqx.Module):
    r"""Per piece ``n`` and per abscissa ``x``: its ``K`` Gauss points, then ``x = l_n`` last.

    ``R`` (N, 3, 3, K+1), ``p`` (N, 3, K+1): the local pose ``exp(x hat xi_n)``;
    ``Xb``, ``Yb`` (N, 3, 3, K+1): the body Jacobian block
    ``b(x) = Ad^{-1}_{exp(x hat xi)} T_xi(x) = [[Xb, 0], [Yb, Xb]]``;
    ``u`` (N, 6, K+1): ``b(x) xid_n``, the twist the point gains from its own piece;
    ``ud``: its time derivative at fixed ``xid`` (the ``Jdot qd`` part). ``u``,
    ``ud`` are ``None`` when no ``qd`` is given.
    """

    R: jax.Array
    p: jax.Array
    Xb: jax.Array
    Yb: jax.Array
    u: jax.Array | None
    ud: jax.Array | None


def _piece_points(xi, x, coefficients):
    """Closed-form pose and body Jacobian blocks at abscissae ``x`` (P,) of one piece."""
    (a, b, c, c2, c3) = coefficients
    K, E = x * xi[:3, None], x * xi[3:, None]
    u, s = pw.dot(K, K), pw.dot(K, E)
    eye = pw.eye3(K.dtype)
    KK = pw.outer(K, K)
    Kh, Eh = pw.skew(K), pw.skew(E)
    R = pw.matrix_factor(1 - b * u) * eye + pw.matrix_factor(a) * Kh + pw.matrix_factor(b) * KK
    p = pw.vector_factor(a) * E + pw.vector_factor(b) * pw.cross(K, E) + pw.vector_factor(c * s) * K
    # b(x) = x [[Jl^T, 0], [Q^T, Jl^T]] (lie.exp_tangent_blocks)
    Xb = pw.matrix_factor(x) * (pw.matrix_factor(a) * eye - pw.matrix_factor(b) * Kh + pw.matrix_factor(c) * KK)
    Yb = pw.matrix_factor(x) * (pw.matrix_factor(c) * (pw.outer(E, K) + pw.outer(K, E)) + pw.matrix_factor(2 * s * (c3 * u - c)) * eye
                    - pw.matrix_factor(2 * c3 * s) * KK - pw.matrix_factor(b) * Eh - pw.matrix_factor((2 * c2 - c) * s) * Kh)
    return R, p, Xb, Yb


def _own_twist(xi, coefficients, x, xid):
    """``b_xi(x) xid`` with cross products only, (6, P)."""
    (a, b, c, c2, c3) = coefficients
    K, E = x * xi[:3, None], x * xi[3:, None]
    w = jnp.broadcast_to(xid[:3, None], K.shape)
    v = jnp.broadcast_to(xid[3:, None], K.shape)
    u, s = pw.dot(K, K), pw.dot(K, E)
    Kw = pw.dot(K, w)
    Jrw = pw.vector_factor(a) * w - pw.vector_factor(b) * pw.cross(K, w) + pw.vector_factor(c * Kw) * K
    Jrv = pw.vector_factor(a) * v - pw.vector_factor(b) * pw.cross(K, v) + pw.vector_factor(c * pw.dot(K, v)) * K
    Qw = (pw.vector_factor(c) * (E * pw.vector_factor(Kw) + K * pw.vector_factor(pw.dot(E, w))) + pw.vector_factor(2 * s * (c3 * u - c)) * w
          - pw.vector_factor(2 * c3 * s * Kw) * K - pw.vector_factor(b) * pw.cross(E, w) - pw.vector_factor((2 * c2 - c) * s) * pw.cross(K, w))
    return pw.vstack(pw.vector_factor(x) * Jrw, pw.vector_factor(x) * (Qw + Jrv))


def local_kinematics(arm: Arm, q, qd=None) -> LocalKinematics:
    """:class:`LocalKinematics` of every piece (no dependence between pieces)."""
    N, Kp = arm.num_pieces, arm.quadrature_points
    xi = q.reshape(N, 6)
    s, _ = gauss_legendre(Kp)
    x = arm.lengths[:, None] * np.append(s, 1.0)  # (N, K+1)
    coeff = lie.series_coefficients(x * x * jnp.sum(xi[:, :3] ** 2, -1)[:, None], axis=1)

    # One piece per iteration: the loop boundary keeps XLA from re-evaluating the
    # shared coefficients inside every component of every output (docs/performance.md).
    def piece(args):
        xi_n, xid_n, x_n, f_n = args
        values, derivatives = lie.tangent_coefficients(f_n)
        R, p, Xb, Yb = _piece_points(xi_n, x_n, values)
        if xid_n is None:
            return R, p, Xb, Yb, None, None
        # d/dt of b(x) xid at fixed xid; the coefficients move with u = x^2 |k|^2.
        du = 2 * x_n * x_n * jnp.sum(xi_n[:3] * xid_n[:3])
        dvalues = tuple(d * du for d in derivatives)
        own, down = jax.jvp(lambda z, cf: _own_twist(z, cf, x_n, xid_n), (xi_n, values), (xid_n, dvalues))
        return R, p, Xb, Yb, own, down

    xid = None if qd is None else qd.reshape(N, 6)
    # Two trips of N/2 pieces each: fewer kernel launches than N trips, and still a
    # loop boundary (a single trip would be inlined and lose it).
    R, p, Xb, Yb, u, ud = jax.lax.map(piece, (xi, xid, x, coeff), batch_size=max(1, -(-N // 2)))
    return LocalKinematics(R=R, p=p, Xb=Xb, Yb=Yb, u=u, ud=ud)


class Chain(eqx.Module):
    r"""Per piece ``n``, its base frame ``G_{n-1} = (RG, pG)`` (N, 3, 3, 1), (N, 3, 1) and
    the body twist ``eta_b`` and bias acceleration ``etad_b`` (``qdd = 0``) of that frame
    (N, 6, 1); ``tip``: ``(R, p)`` of ``g(L)``, (3, 3, 1), (3, 1)."""

    RG: jax.Array
    pG: jax.Array
    eta_b: jax.Array | None
    etad_b: jax.Array | None
    tip: tuple


def chain(local: LocalKinematics) -> Chain:
    r"""Outward pass over the pieces: ``G_n = G_{n-1} exp(l_n hat xi_n)`` (a ``lax.scan``
    of the poses only) and, with rates, the base frames' twists and bias accelerations
    from cumulative sums of spatial increments: ``V_{n+1} = V_n + Z_n``,
    ``A_{n+1} = A_n + ad_{V_n} Z_n + Ad_{G_n} ud_n(l_n)``, ``Z_n = Ad_{G_n} u_n(l_n)``;
    ``eta_b = Ad^{-1}_{G_{n-1}} V_n``, ``etad_b = Ad^{-1}_{G_{n-1}} A_n``."""
    end = lambda a: None if a is None else a[..., -1:]  # noqa: E731
    Re, pe, ue, ude = map(end, (local.R, local.p, local.u, local.ud))
    dt = Re.dtype

    def step(carry, inp):
        RG, pG = carry
        Re, pe = inp
        return (pw.matmul(RG, Re), pG + pw.matvec(RG, pe)), carry

    init = (pw.eye3(dt), jnp.zeros((3, 1), dt))
    (RGt, pGt), (RG, pG) = jax.lax.scan(step, init, (Re, pe))
    if ue is None:
        return Chain(RG=RG, pG=pG, eta_b=None, etad_b=None, tip=(RGt, pGt))
    RE, pE = pw.matmul(RG, Re), pG + pw.matvec(RG, pe)  # G_n, the end frame of piece n
    Z = pw.twist_to_parent(RE, pE, ue)
    V = jnp.cumsum(Z, 0) - Z
    dZ = pw.bracket(V, Z) + pw.twist_to_parent(RE, pE, ude)
    A = jnp.cumsum(dZ, 0) - dZ
    return Chain(RG=RG, pG=pG, eta_b=pw.twist_to_child(RG, pG, V), etad_b=pw.twist_to_child(RG, pG, A), tip=(RGt, pGt))


@eqx.filter_jit
def tip_pose(arm: Arm, q) -> jax.Array:
    """Pose of the tip frame ``g(L)`` in the base frame, (4, 4)."""
    q = check_strain(arm, q)
    R, p = chain(local_kinematics(arm, q)).tip
    return lie.pose(R[..., 0], p[..., 0])


@eqx.filter_jit
def backbone(arm: Arm, q, points_per_piece: int = 10) -> jax.Array:
    """Backbone positions in the base frame, (N * points_per_piece + 1, 3), base first."""
    q = check_strain(arm, q)
    if int(points_per_piece) != points_per_piece or points_per_piece < 1:
        raise ValueError(f"points_per_piece must be an integer >= 1, got {points_per_piece!r}")
    frames = chain(local_kinematics(arm, q))
    base = lie.pose(frames.RG[..., 0], frames.pG[..., 0])  # G_{n-1}, (N, 4, 4)
    piece = np.repeat(np.arange(arm.num_pieces), points_per_piece)
    frac = np.tile(np.arange(1, points_per_piece + 1) / points_per_piece, arm.num_pieces)
    xi = q.reshape(arm.num_pieces, 6)[piece]
    g = base[piece] @ jax.vmap(lie.exp)(xi, frac * arm.lengths[piece])
    return jnp.concatenate([jnp.zeros((1, 3), g.dtype), g[:, :3, 3]], 0)
