r"""PCS kinematics in the base frame.

Piece ``n`` spans ``X in [L_{n-1}, L_n]`` with local abscissa ``x``;
``g(X) = G_{n-1} exp(x hat xi_n)`` with ``G_{n-1} = g(L_{n-1})``.

Everything is expressed with *spatial* (base-frame) Jacobians, which is what
makes the dynamics cheap: the spatial twist of a point of piece ``n`` is

    V(X) = sum_{j<n} S_j xid_j + B_n(x) xid_n,
    S_j = Ad_{G_{j-1}} T_{xi_j}(l_j),   B_n(x) = Ad_{G_{n-1}} T_{xi_n}(x),

so the columns of every piece before ``n`` are constant along piece ``n``.
The body twist of MODEL.md is ``eta = Ad_{g(X)}^{-1} V``.

Two implementations: the matrix-valued functions (:func:`piece_frames`,
:func:`point_kinematics`, :func:`spatial_jacobian`), used by the oracle
``dynamics_terms`` and by tests; and the fast path (:func:`local_kinematics`,
:func:`chain`) used by ``dynamics``, which works in the body frame of each
point with the closed-form 3x3 blocks of ``lie.exp_tangent_blocks`` and the
component-major layout of ``_fused`` (docs/performance.md).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _fused as f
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


def spatial_twists(arm: Arm, frames: PieceFrames, points: PointKinematics, qd) -> jax.Array:
    """Spatial twists ``V = J_s qd`` at the points, (P, 6)."""
    xid = qd.reshape(arm.num_pieces, 6)
    increments = lie.mv(frames.S, xid)
    before = jnp.cumsum(increments, 0) - increments  # sum_{j<n} S_j xid_j
    piece = piece_index(arm)
    return before[piece] + lie.mv(points.B, xid[piece])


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


def tip_pose(arm: Arm, q) -> jax.Array:
    """Pose of the tip frame ``g(L)`` in the base frame, (4, 4)."""
    q = check_strain(arm, q)
    return piece_frames(arm, q).tip


def backbone(arm: Arm, q, points_per_piece: int = 10) -> jax.Array:
    """Backbone positions in the base frame, (N * points_per_piece + 1, 3), base first."""
    q = check_strain(arm, q)
    if int(points_per_piece) != points_per_piece or points_per_piece < 1:
        raise ValueError(f"points_per_piece must be an integer >= 1, got {points_per_piece!r}")
    frames = piece_frames(arm, q)
    piece = np.repeat(np.arange(arm.num_pieces), points_per_piece)
    frac = np.tile(np.arange(1, points_per_piece + 1) / points_per_piece, arm.num_pieces)
    xi = q.reshape(arm.num_pieces, 6)[piece]
    g = frames.base[piece] @ jax.vmap(lie.exp)(xi, frac * arm.lengths[piece])
    return jnp.concatenate([jnp.zeros((1, 3), g.dtype), g[:, :3, 3]], 0)


# ---------------------------------------------------------------------------
# Fast path: body-frame kinematics, component-major layout (see _fused)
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
    u, s = f.dot(K, K), f.dot(K, E)
    eye = f.eye3(K.dtype)
    KK = f.outer(K, K)
    Kh, Eh = f.skew(K), f.skew(E)
    R = f.sc(1 - b * u) * eye + f.sc(a) * Kh + f.sc(b) * KK
    p = f.vc(a) * E + f.vc(b) * f.cross(K, E) + f.vc(c * s) * K
    # b(x) = x [[Jl^T, 0], [Q^T, Jl^T]] (lie.exp_tangent_blocks)
    Xb = f.sc(x) * (f.sc(a) * eye - f.sc(b) * Kh + f.sc(c) * KK)
    Yb = f.sc(x) * (f.sc(c) * (f.outer(E, K) + f.outer(K, E)) + f.sc(2 * s * (c3 * u - c)) * eye
                    - f.sc(2 * c3 * s) * KK - f.sc(b) * Eh - f.sc((2 * c2 - c) * s) * Kh)
    return R, p, Xb, Yb


def _own_twist(xi, coefficients, x, xid):
    """``b_xi(x) xid`` with cross products only, (6, P)."""
    (a, b, c, c2, c3) = coefficients
    K, E = x * xi[:3, None], x * xi[3:, None]
    w = jnp.broadcast_to(xid[:3, None], K.shape)
    v = jnp.broadcast_to(xid[3:, None], K.shape)
    u, s = f.dot(K, K), f.dot(K, E)
    Kw = f.dot(K, w)
    Jrw = f.vc(a) * w - f.vc(b) * f.cross(K, w) + f.vc(c * Kw) * K
    Jrv = f.vc(a) * v - f.vc(b) * f.cross(K, v) + f.vc(c * f.dot(K, v)) * K
    Qw = (f.vc(c) * (E * f.vc(Kw) + K * f.vc(f.dot(E, w))) + f.vc(2 * s * (c3 * u - c)) * w
          - f.vc(2 * c3 * s * Kw) * K - f.vc(b) * f.cross(E, w) - f.vc((2 * c2 - c) * s) * f.cross(K, w))
    return f.cat(f.vc(x) * Jrw, f.vc(x) * (Qw + Jrv))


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
        return (f.mm(RG, Re), pG + f.mv(RG, pe)), carry

    init = (f.eye3(dt), jnp.zeros((3, 1), dt))
    (RGt, pGt), (RG, pG) = jax.lax.scan(step, init, (Re, pe))
    if ue is None:
        return Chain(RG=RG, pG=pG, eta_b=None, etad_b=None, tip=(RGt, pGt))
    RE, pE = f.mm(RG, Re), pG + f.mv(RG, pe)  # G_n, the end frame of piece n
    Z = f.Ad(RE, pE, ue)
    V = jnp.cumsum(Z, 0) - Z
    dZ = f.ad(V, Z) + f.Ad(RE, pE, ude)
    A = jnp.cumsum(dZ, 0) - dZ
    return Chain(RG=RG, pG=pG, eta_b=f.Ad_inv(RG, pG, V), etad_b=f.Ad_inv(RG, pG, A), tip=(RGt, pGt))
