r"""Forward dynamics of the PCS arm by an articulated-body recursion over the pieces, O(N).

The generalised accelerations ``qdd`` of ``M(q) qdd = s + u`` are found without
forming the 6N x 6N mass matrix: one tip-to-base pass (a ``lax.scan``) that
eliminates each piece's strain acceleration with one 6x6 SPD solve, then one
base-to-tip pass (a second ``lax.scan``) that recovers the accelerations.
Derivation: docs/model.md, "Forward dynamics by an articulated-body recursion".

Everything is in the base frame, where wrenches add and accelerations of rigidly
attached frames are additive, so the passes need no frame transforms. The spatial
twist of a point of piece ``n`` is ``V_n + B_n(x) xid_n`` with ``V_n = sum_{j<n} S_j xid_j``
(``S_j = B_j(l_j)``); ``alpha_n = sum_{j<n} S_j qdd_j`` is the part of the acceleration
of the piece's base frame that is linear in ``qdd`` (the rest is in the bias wrenches).
Per piece ``n``, with its inertia ``Is_n = sum_x w Ms``, coupling ``H_n = sum_x w Ms B_n``
and own block ``D_n = sum_x w B_n^T Ms B_n`` (``Ms`` the spatial inertia of a point),
the applied bias wrench of its points ``w_n`` and its generalised bias force ``f_n``:

    D_n qdd_n + H_n^T alpha_n + S_n^T F_{n+1} = f_n                 (strain equation of piece n)
    F_n = Is_n alpha_n + H_n qdd_n - w_n + F_{n+1},  F_{N+1} = -W_tip    (wrench pieces >= n need)
    alpha_{n+1} = alpha_n + S_n qdd_n,  alpha_1 = 0

With ``F_{n+1} = A_{n+1} alpha_{n+1} + beta_{n+1}`` (articulated inertia and bias of the
pieces after ``n``), ``Dt_n = D_n + S_n^T A_{n+1} S_n = L_n L_n^T``,
``U_n = H_n + A_{n+1} S_n``, ``r_n = f_n - S_n^T beta_{n+1}``, ``V_n = L_n^{-1} U_n^T``,
``v_n = L_n^{-1} r_n``:

    A_n = Is_n + A_{n+1} - V_n^T V_n,   beta_n = beta_{n+1} - w_n + V_n^T v_n   (tip to base)
    qdd_n = L_n^{-T} (v_n - V_n alpha_n)                                        (base to tip)

from ``A_{N+1} = 0``, ``beta_{N+1} = -W_tip``. ``Dt_n`` is SPD (``D_n`` is, ``A_{n+1}``
is positive semi-definite); its Cholesky factor is unrolled in plain ``jnp`` (no LAPACK
custom call, so XLA:CPU can compile a loop around it into one kernel; docs/performance.md).

Layout: a 6x6 matrix is ``(6, 6)`` and a 6-vector ``(6, 1)``; the trailing axis is the
*columns*, so the pointwise helpers of :mod:`soro_spt.pointwise` (whose trailing axis is
the points) apply a 3x3 block to all columns at once.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import pointwise as pw


def _t(a):
    """Transpose of a (6, m) block."""
    return jnp.swapaxes(a, -1, -2)


def _sum(terms):
    """Sum of a non-empty list of arrays, or ``None`` for an empty one (no added zero)."""
    out = None
    for t in terms:
        out = t if out is None else out + t
    return out


def cholesky(A):
    r"""Lower factor of ``A = L L^T`` (SPD, (n, n)) as an (n, n) array that holds ``L`` below
    the diagonal and the reciprocals ``1 / L_jj`` on it (zeros above).

    Unrolled over the entries: ``L_jj = sqrt(A_jj - sum_k L_jk^2)``,
    ``L_ij = (A_ij - sum_k L_ik L_jk) / L_jj``; only the lower triangle of ``A`` is read.
    ``n^3/6`` multiply-adds and ``n`` reciprocal square roots, elementwise ops only.
    """
    n = A.shape[-1]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = _sum([L[j][k] * L[j][k] for k in range(j)])
        L[j][j] = jax.lax.rsqrt(A[j, j] if s is None else A[j, j] - s)
        for i in range(j + 1, n):
            s = _sum([L[i][k] * L[j][k] for k in range(j)])
            L[i][j] = (A[i, j] if s is None else A[i, j] - s) * L[j][j]
    zero = jnp.zeros_like(A[0, 0])
    return jnp.stack([jnp.stack([L[i][j] if j <= i else zero for j in range(n)]) for i in range(n)])


def forward_substitution(L, B):
    """``L^{-1} B`` for the factor of :func:`cholesky` (reciprocal diagonal) and ``B`` (n, m)."""
    y = []
    for i in range(L.shape[-1]):
        s = _sum([L[i, k] * y[k] for k in range(i)])
        y.append((B[i] if s is None else B[i] - s) * L[i, i])
    return jnp.stack(y)


def back_substitution(L, B):
    """``L^{-T} B`` for the factor of :func:`cholesky` (reciprocal diagonal) and ``B`` (n, m)."""
    n = L.shape[-1]
    x = [None] * n
    for i in reversed(range(n)):
        s = _sum([L[k, i] * x[k] for k in range(i + 1, n)])
        x[i] = (B[i] if s is None else B[i] - s) * L[i, i]
    return jnp.stack(x)


def spd_solve(A, B):
    """``A^{-1} B`` for SPD ``A`` (n, n) and ``B`` (n, m) by :func:`cholesky` and two substitutions."""
    L = cholesky(A)
    return back_substitution(L, forward_substitution(L, B))


def _project(Sa, Sc, F):
    """``S^T F`` for ``S = [[Sa, 0], [Sc, Sa]]`` and wrench columns ``F`` (6, m)."""
    return pw.vstack(pw.matvec_t(Sa, F[:3]) + pw.matvec_t(Sc, F[3:]), pw.matvec_t(Sa, F[3:]))


def _apply(Sa, Sc, v):
    """``S v`` for ``S = [[Sa, 0], [Sc, Sa]]`` and columns ``v`` (6, m)."""
    return pw.vstack(pw.matvec(Sa, v[:3]), pw.matvec(Sc, v[:3]) + pw.matvec(Sa, v[3:]))


def _matmul(a, b):
    """``a @ b`` for ``a`` (6, k), ``b`` (k, m), as broadcast multiply-adds."""
    return pw.matvec(a[..., None], b)


def accelerations(inertia, coupling, own, distal, wrench, force, tip_wrench):
    r"""Strain accelerations ``qdd`` (N, 6, 1) by the articulated-body recursion (module docstring).

    **Arguments** (per piece ``n``, in the base frame):

    - ``inertia`` ``Is_n = sum_x w Ms``, ``coupling`` ``H_n = sum_x w Ms B_n(x)``,
      ``own`` ``D_n = sum_x w B_n^T Ms B_n``: (N, 6, 6), the piece's spatial inertia, the
      inertia coupling its own strain rate with a rigid motion of its base, and its
      own-strain inertia;
    - ``distal``: the blocks ``(Sa, Sc)`` (N, 3, 3, 1) of ``S_n = B_n(l_n) = [[Sa, 0], [Sc, Sa]]``;
    - ``wrench`` ``w_n`` (N, 6, 1): the applied bias wrench of the piece's points (gravity,
      buoyancy, drag, minus the velocity-product inertial wrench);
    - ``force`` ``f_n`` (N, 6, 1): the generalised bias force of the piece, its points'
      wrenches projected on its own strain, ``- K_n (xi_n - xi*) - Y_n xid_n + u_n``;
    - ``tip_wrench`` (6, 1): the applied tip wrench.

    **Returns:** ``qdd`` (N, 6, 1).
    """
    Sa, Sc = distal

    def inward(carry, piece):
        A, beta = carry  # articulated inertia and bias of the pieces after n
        I, H, D, w, f, Sa, Sc = piece
        AS = _t(_project(Sa, Sc, A))  # A S = (S^T A)^T, A symmetric
        U = H + AS
        L = cholesky(D + _project(Sa, Sc, AS))
        V = forward_substitution(L, jnp.concatenate([_t(U), f - _project(Sa, Sc, beta)], 1))
        Vu, v = V[:, :6], V[:, 6:]  # L^{-1} U^T, L^{-1} r
        A = I + A - _matmul(_t(Vu), Vu)  # U Dt^{-1} U^T = Vu^T Vu
        beta = beta - w + _matmul(_t(Vu), v)
        return (A, beta), (L, Vu, v)

    init = (jnp.zeros_like(inertia[0]), -tip_wrench)
    _, (L, Vu, v) = jax.lax.scan(inward, init, (inertia, coupling, own, wrench, force, Sa, Sc), reverse=True)

    def outward(alpha, piece):
        L, Vu, v, Sa, Sc = piece
        qdd = back_substitution(L, v - _matmul(Vu, alpha))
        return alpha + _apply(Sa, Sc, qdd), qdd

    _, qdd = jax.lax.scan(outward, jnp.zeros_like(v[0]), (L, Vu, v, Sa, Sc))
    return qdd


def generalised_inertial_forces(inertia, coupling, own, distal, wrench, qdd, tip_wrench):
    r"""``M(q) qdd`` minus the points' and the tip's wrenches projected on the strains of the
    pieces before them, (N, 6, 1): the left side of the strain equations of the module
    docstring, ``D_n qdd_n + H_n^T alpha_n + S_n^T F_{n+1}``, at a given ``qdd``.

    Two sums, no solve: ``alpha_n = sum_{j<n} S_j qdd_j`` (base to tip) and
    ``F_{n+1} = sum_{m>n} (Is_m alpha_m + H_m qdd_m - w_m) - W_tip`` (tip to base).
    With ``f_n`` the generalised bias force of :func:`accelerations` (without ``u``), the
    generalised force that produces ``qdd`` is ``u_n = (this)_n - f_n`` (inverse dynamics).

    **Arguments:** as :func:`accelerations`, with ``qdd`` (N, 6, 1) in place of ``force``.
    """
    Sa, Sc = distal
    per_piece = jax.vmap
    Sq = per_piece(_apply)(Sa, Sc, qdd)
    alpha = jnp.cumsum(Sq, 0) - Sq
    G = per_piece(_matmul)(inertia, alpha) + per_piece(_matmul)(coupling, qdd) - wrench
    after = jnp.cumsum(G[::-1], 0)[::-1] - G - tip_wrench
    return (per_piece(_matmul)(own, qdd) + per_piece(_matmul)(jnp.swapaxes(coupling, -1, -2), alpha)
            + per_piece(_project)(Sa, Sc, after))
