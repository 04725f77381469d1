r"""PCS Cosserat dynamics (docs/model.md):

    M(q) qdd + (C1 + C2 + D)(q, qd) qd = -K (q - q*) - Y qd + Q_g(q) + Q_tip(q) + u.

Two implementations that must agree (the tests check it):

- the *fast path* (:func:`mass_matrix`, :func:`noncontrol_forces`, :func:`mass_and_forces`,
  and the per-piece terms :func:`piece_terms` from which
  :mod:`soro_spt.forward_inverse` solves the forward and inverse dynamics),
  O(N K + N^2) and never forming ``C1``, ``C2``, ``D``:

  * kinematics in the body frame of each point, from closed-form 3x3 blocks
    (``kinematics.local_kinematics``): the own-piece body Jacobian block is
    ``b(x) = Ad^{-1}_{exp(x xi)} T_xi(x)``, which does not depend on the
    pieces before; the base frames and base twists come from one outward pass
    (``kinematics.chain``); ``Jdot qd`` from a forward-mode derivative of
    ``b(x) xid`` only, with the coefficient derivatives in closed form;
  * forces: at each point the body wrench ``w (f_ext - Ma etad + ad_eta^T Ma eta)``
    (gravity, buoyancy, drag, inertial bias); its own-piece projection
    ``b^T W``; the wrenches of all later pieces (and the tip load) summed in the
    base frame (one suffix sum) and projected with ``S_n^T``;
  * mass: composite-rigid-body. With ``S_n = Ad_{G_{n-1}} T_n(l_n)``, the
    spatial inertia of piece ``n``, ``Is_n = sum_x w Ms(x)``, and of all later
    pieces, ``Ic_n = sum_{m > n} Is_m``: ``M_ij = S_i^T P_j`` (i < j),
    ``P_j = Ic_j S_j + Ad^{-T}_{G_{j-1}} sum_x w Ad^{-T}_{g(x)} Ma b(x)``,
    ``M_jj = S_j^T Ic_j S_j + sum_x w b^T Ma b``. The per-point sums are formed
    in the piece's own frame and moved to the base frame once per piece.

- the *matrix form* (:func:`soro_spt.oracles.matrix_form.dynamics_terms`): the
  integrals with full body Jacobians, O(N^3 K), kept apart as the reference.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from . import pointwise as pw
from .arm import Arm, rest_strain
from .kinematics import check_strain, chain, local_kinematics
from .precision import warn_if_float32
from .quadrature import gauss_legendre


def point_weights(arm: Arm):
    """Gauss-Legendre weights per point, (N, K) in metres."""
    return arm.lengths[:, None] * gauss_legendre(arm.quadrature_points)[1]


def _point_gravity(arm: Arm, R, frames):
    """The weight net of buoyancy per unit length in each point's body frame, (N, 3, K)."""
    return pw.matvec_t(R, pw.matvec_t(frames.RG, (arm.net_weight_density * arm.gravity_base)[:, None]))


def _point_wrenches(arm: Arm, local, frames):
    """Weighted body wrench at every point, ``w (f_ext - Ma etad + ad_eta^T Ma eta)``, (N, 6, K)."""
    R, p, u, ud = (a[..., :-1] for a in (local.R, local.p, local.u, local.ud))
    y = pw.twist_to_child(R, p, frames.eta_b)
    eta = y + u
    etad = pw.twist_to_child(R, p, frames.etad_b) + pw.bracket(y, u) + ud
    gravity = _point_gravity(arm, R, frames)
    v = eta[..., 3:, :]
    n2 = pw.dot(v, v)
    pos = n2 > 0
    speed = jnp.where(pos, jnp.sqrt(jnp.where(pos, n2, 1.0)), 0.0)
    drag = -pw.vector_factor(speed) * arm.drag_coefficients[:, None] * v
    Ma = arm.inertia_diag[:, None]
    inertial = Ma * etad - pw.ad_transpose(eta, Ma * eta)
    external = pw.vstack(jnp.zeros_like(gravity), gravity + drag)
    return pw.vector_factor(point_weights(arm)) * (external - inertial)


def _piece_wrenches(local, frames, W):
    """Per piece: ``sum_x b^T W`` (N, 6) and its points' wrench in the base frame,
    ``Ad^{-T}_{G_{n-1}} sum_x Ad^{-T}_{g(x)} W(x)`` (N, 6, 1)."""
    Xb, Yb = local.Xb[..., :-1], local.Yb[..., :-1]
    own = pw.vstack(pw.matvec_t(Xb, W[..., :3, :]) + pw.matvec_t(Yb, W[..., 3:, :]), pw.matvec_t(Xb, W[..., 3:, :])).sum(-1)
    Wp = pw.wrench_to_parent(local.R[..., :-1], local.p[..., :-1], W).sum(-1, keepdims=True)
    return own, pw.wrench_to_parent(frames.RG, frames.pG, Wp)


def _tip_wrench(arm: Arm, frames):
    """The tip load as a wrench in the base frame, ``[p(L) x f_tip; f_tip]``, (6, 1)."""
    f_tip = arm.tip_force[:, None]
    return pw.vstack(pw.cross(frames.tip[1], f_tip), f_tip)


def _generalised_forces(arm: Arm, local, frames, W):
    """``sum_x b^T W`` + ``S_n^T`` (wrenches of all later pieces + tip load), (N, 6)."""
    own, Fs = _piece_wrenches(local, frames, W)
    after = jnp.cumsum(Fs[::-1], 0)[::-1] - Fs + _tip_wrench(arm, frames)  # wrench of pieces > n, base frame
    Sa, Sc = _distal_blocks(local, frames)
    projected = pw.vstack(pw.matvec_t(Sa, after[..., :3, :]) + pw.matvec_t(Sc, after[..., 3:, :]),
                      pw.matvec_t(Sa, after[..., 3:, :]))
    return own + projected[..., 0]


def _distal_blocks(local, frames):
    """``S_n = Ad_{G_{n-1}} T_n(l_n) = [[Sa, 0], [Sc, Sa]]``, each (N, 3, 3, 1)."""
    Xe, Ye = local.Xb[..., -1:], local.Yb[..., -1:]
    Sa = pw.matmul(frames.RG, pw.transpose(Xe))
    Sc = pw.matmul(pw.skew(frames.pG), Sa) + pw.matmul(frames.RG, pw.transpose(Ye))
    return Sa, Sc


def _piece_inertias(arm: Arm, local):
    """Per piece, in its base frame: ``sum_x w Ad^{-T} Ma Ad^{-1}``, ``sum_x w Ad^{-T} Ma b``,
    ``sum_x w b^T Ma b``, each (N, 6, 6, 1).

    Uses the axisymmetry of the section, ``Ma = diag(i1, i2, i2, m1, m2, m2)``
    (``Arm.inertia_diag``): ``R diag(i1, i2, i2) R^T = i2 I + (i1 - i2) r r^T`` with
    ``r = R e1``, so the spatial inertia needs only rank-one moments of the points.
    """
    R, p, X, Y = (a[..., :-1] for a in (local.R, local.p, local.Xb, local.Yb))
    Ma = arm.inertia_diag
    i1, i2, m1, m2 = Ma[0], Ma[1], Ma[3], Ma[4]
    di, dm = i1 - i2, m1 - m2
    w = point_weights(arm)
    eye = pw.eye3(R.dtype)
    total = lambda a: (pw.matrix_factor(w) * a).sum(-1, keepdims=True)  # noqa: E731
    totalv = lambda a: (pw.vector_factor(w) * a).sum(-1, keepdims=True)  # noqa: E731
    r = R[..., :, 0, :]
    pr = pw.cross(p, r)
    W = w.sum(-1, keepdims=True)
    rr, pp, qq, qr = total(pw.outer(r, r)), total(pw.outer(p, p)), total(pw.outer(pr, pr)), total(pw.outer(pr, r))
    p1, p2 = totalv(p), (w * pw.dot(p, p)).sum(-1, keepdims=True)
    A22 = pw.matrix_factor(m2 * W) * eye + dm * rr
    A12 = m2 * pw.skew(p1) + dm * qr
    A11 = pw.matrix_factor(i2 * W + m2 * p2) * eye + di * rr - m2 * pp + dm * qq
    inertia = pw.block_matrix(A11, A12, pw.transpose(A12), A22)
    x1, y1 = X[..., 0, :, :], Y[..., 0, :, :]
    RX, RY = pw.matmul(R, X), pw.matmul(R, Y)
    RmX, RmY = m2 * RX + dm * pw.outer(r, x1), m2 * RY + dm * pw.outer(r, y1)
    ph = pw.skew(p)
    coupling = pw.block_matrix(total(i2 * RX + di * pw.outer(r, x1) + pw.matmul(ph, RmY)), total(pw.matmul(ph, RmX)),
                        total(RmY), total(RmX))
    XX, YY, YX = total(pw.matmul(pw.transpose(X), X)), total(pw.matmul(pw.transpose(Y), Y)), total(pw.matmul(pw.transpose(Y), X))
    xx, yy, yx = total(pw.outer(x1, x1)), total(pw.outer(y1, y1)), total(pw.outer(y1, x1))
    D12 = m2 * YX + dm * yx
    own = pw.block_matrix(i2 * XX + di * xx + m2 * YY + dm * yy, D12, pw.transpose(D12), m2 * XX + dm * xx)
    return inertia, coupling, own


def _base_frame_inertias(arm: Arm, local, frames):
    """Per piece, in the base frame: its spatial inertia ``Is_n = Z I_n Z^T`` and coupling
    ``Z C_n`` with ``Z = Ad^{-T}_{G_{n-1}}``, and its own block ``D_n``; each (N, 6, 6, 1)
    (``I_n``, ``C_n``, ``D_n`` from :func:`_piece_inertias`)."""
    inertia, coupling, own = _piece_inertias(arm, local)
    RG, pGh = frames.RG, pw.skew(frames.pG)
    # Is = Z I Z^T and Z C with Z = Ad^{-T}_G = [[RG, pG^ RG], [0, RG]].
    rot = lambda X: pw.matmul(pw.matmul(RG, X), pw.transpose(RG))  # noqa: E731
    A, B, C = rot(inertia[:, :3, :3]), rot(inertia[:, :3, 3:]), rot(inertia[:, 3:, 3:])
    BpC = B + pw.matmul(pGh, C)
    Is = pw.block_matrix(A + pw.matmul(pGh, pw.transpose(B)) - pw.matmul(BpC, pGh), BpC, pw.transpose(BpC), C)
    Z = pw.block_matrix(RG, pw.matmul(pGh, RG), jnp.zeros_like(RG), RG)
    return Is, pw.matmul(Z, coupling), own


def _mass(arm: Arm, local, frames):
    return _assemble_mass(*_base_frame_inertias(arm, local, frames), _distal_blocks(local, frames))


def _assemble_mass(Is, ZC, own, distal):
    """``M`` from the per-piece inertias (each (N, 6, 6, 1)) and distal blocks."""
    N = Is.shape[0]
    Sa, Sc = distal
    S = pw.block_matrix(Sa, jnp.zeros_like(Sa), Sc, Sa)
    Ic = jnp.cumsum(Is[::-1], 0)[::-1] - Is  # inertia of pieces > n, base frame
    P = pw.matmul(Ic, S) + ZC
    flat = lambda a: a[..., 0].transpose(1, 0, 2).reshape(6, 6 * N)  # noqa: E731
    # One GEMM: S_i^T P_j and S_i^T ZC_j for all pairs; M_nn = S_n^T P_n - S_n^T ZC_n + own_n.
    X = flat(S).T @ jnp.concatenate([flat(P), flat(ZC)], 1)
    X, Y = X[:, :6 * N], X[:, 6 * N:]
    blk = np.repeat(np.arange(N), 6)
    upper = jnp.where(blk[:, None] < blk[None, :], X, 0.0)
    diag = jnp.where(blk[:, None] == blk[None, :], X - Y, 0.0)
    own_full = (own[..., 0][:, :, None, :] * np.eye(N)[:, None, :, None]).reshape(6 * N, 6 * N)
    return upper + upper.T + diag + own_full


def _elastic_viscous(arm: Arm, q, qd):
    """``-K (q - q*) - Y qd``, (6N,)."""
    return -arm.stiffness * (q - rest_strain(arm)) - arm.damping * qd


def _forces(arm: Arm, q, qd, local, frames):
    Q = _generalised_forces(arm, local, frames, _point_wrenches(arm, local, frames))
    return Q.reshape(-1) + _elastic_viscous(arm, q, qd)


@eqx.filter_jit
def mass_matrix(arm: Arm, q) -> jax.Array:
    """Generalised mass matrix ``M(q) = int J^T Ma J dX``, (6N, 6N), SPD."""
    q = check_strain(arm, q)
    local = local_kinematics(arm, q)
    return _mass(arm, local, chain(local))


def _mass_and_forces(arm: Arm, q, qd):
    local = local_kinematics(arm, q, qd)
    frames = chain(local)
    return _mass(arm, local, frames), _forces(arm, q, qd, local, frames)


@eqx.filter_jit
def noncontrol_forces(arm: Arm, q, qd) -> jax.Array:
    r"""All non-control generalised forces ``s(q, qd)`` (6N,):
    ``-(C1 + C2 + D) qd - K (q - q*) - Y qd + Q_g + Q_tip`` (fast path)."""
    q, qd = check_strain(arm, q), check_strain(arm, qd, "qd")
    local = local_kinematics(arm, q, qd)
    return _forces(arm, q, qd, local, chain(local))


@eqx.filter_jit
def mass_and_forces(arm: Arm, q, qd) -> tuple[jax.Array, jax.Array]:
    """``(M(q), s(q, qd))`` in one pass (what controllers need)."""
    q, qd = check_strain(arm, q), check_strain(arm, qd, "qd")
    return _mass_and_forces(arm, q, qd)


def solve_mass(M, b):
    """``M^{-1} b`` by Cholesky (``M`` SPD)."""
    return jsl.cho_solve(jsl.cho_factor(M), b)


class PieceTerms(NamedTuple):
    """What both passes of :mod:`soro_spt.articulated` take, per piece, at one state: the
    inertias ``(Is, H, D)`` (N, 6, 6), the distal blocks ``(Sa, Sc)``, the points' wrenches
    ``w`` and the generalised bias forces ``f`` without ``u`` (N, 6, 1), the tip wrench (6, 1).

    One set serves both :func:`~soro_spt.forward_inverse.accelerations_of` and
    :func:`~soro_spt.forward_inverse.forces_for` (a computed-torque law and the plant's
    response at the same state share their kinematics)."""

    inertia: jax.Array
    coupling: jax.Array
    own: jax.Array
    distal: tuple
    wrench: jax.Array
    force: jax.Array
    tip_wrench: jax.Array


def state_kinematics(arm: Arm, q, qd=None):
    """``(local, frames)``: the pieces' local kinematics and the chain of frames at
    ``(q, qd)`` (``qd=None``: poses only), what :func:`piece_terms` and
    :func:`gravity_and_tip_forces` read."""
    q = check_strain(arm, q)
    qd = None if qd is None else check_strain(arm, qd, "qd")
    local = local_kinematics(arm, q, qd)
    return local, chain(local)


def gravity_and_tip_forces(arm: Arm, local, frames) -> jax.Array:
    """``Q_g(q) + Q_tip(q)`` (6N,): the generalised forces of the weight net of buoyancy
    and of the tip load, from the kinematics at ``q`` (:func:`state_kinematics`; its
    rates are not read)."""
    g = _point_gravity(arm, local.R[..., :-1], frames)
    W = pw.vector_factor(point_weights(arm)) * pw.vstack(jnp.zeros_like(g), g)
    return _generalised_forces(arm, local, frames, W).reshape(-1)


def piece_terms(arm: Arm, q, qd, kinematics=None) -> PieceTerms:
    """:class:`PieceTerms` of ``arm`` at ``(q, qd)``: O(N K). ``kinematics``: the
    :func:`state_kinematics` at ``(q, qd)`` when already formed."""
    q, qd = check_strain(arm, q), check_strain(arm, qd, "qd")
    warn_if_float32(q)
    local, frames = state_kinematics(arm, q, qd) if kinematics is None else kinematics
    own, wrench = _piece_wrenches(local, frames, _point_wrenches(arm, local, frames))
    force = (own + _elastic_viscous(arm, q, qd).reshape(arm.num_pieces, 6))[..., None]
    Is, ZC, D = (a[..., 0] for a in _base_frame_inertias(arm, local, frames))
    return PieceTerms(Is, ZC, D, _distal_blocks(local, frames), wrench, force, _tip_wrench(arm, frames))


def mass_from_pieces(pieces: PieceTerms) -> jax.Array:
    """``M(q)`` (6N, 6N) assembled from :class:`PieceTerms` (no second kinematics pass)."""
    return _assemble_mass(*(a[..., None] for a in (pieces.inertia, pieces.coupling, pieces.own)),
                          pieces.distal)
