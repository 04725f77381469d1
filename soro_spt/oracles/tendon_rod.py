r"""Statics of a tendon-driven Cosserat rod, solved as a continuum (a reference for the PCS tendons).

Independent of the PCS code: it reads the raw parameters of an :class:`~soro_spt.Arm`
(length, pieces, stiffness, weight, tip load) and nothing else of the library. The
physics is that of Rucker & Webster, "Statics and dynamics of continuum robots with
general tendon routing and external loading", IEEE Trans. Robotics 27(6), 2011
(frictionless tendons, constant tension along each one), written in the "total
wrench" form below rather than in their explicit ODE for the strains.

**Conventions** (those of the PCS model). Arc length ``X`` of the reference
(unstretched) rod, ``0 <= X <= L``; base at the origin with identity orientation;
every vector without a subscript ``b`` is in the base frame. ``p(X)`` the centreline,
``R(X)`` the section's rotation (its first column the section's normal). Strains in
the body frame, ``xi = (omega, nu)`` (angular first: torsion about the body ``x`` axis,
then the two bendings; then stretch along ``x`` and the two shears), rest strain
``(0, 0, 0, 1, 0, 0)``:

    p' = R nu,    R' = R hat(omega).

The rod's own internal force and moment ``n``, ``m`` (exerted on the part ``[0, X]`` by
the part ``[X, L]``, moment about ``p(X)``) follow the linear law of ``arm.stiffness_diag``

    R^T m = K_m omega,    R^T n = K_n (nu - e_x),
    K_m = diag(G I, E J, E J),    K_n = diag(E A, G A, G A).

**Tendons.** Tendon ``k`` runs at the body-frame offset ``d_k(X) = (0, y_k(X), z_k(X))``
from ``X = 0`` to ``X_k = `` the end of piece ``last_k``, where it is anchored to the
rod; ``d_k`` is linear within each piece and may jump between pieces. Its path is
``p + R d_k``, with body-frame tangent

    a_k = nu + omega x d_k + d_k',    t_k = a_k / |a_k|,

and, frictionless, it carries the constant tension ``T_k >= 0``: its own internal force
is ``+T_k R t_k`` (the distal part of the tendon pulls the proximal part along the
path), acting at ``p + R d_k``.

**Total wrench.** Cut the rod *with its tendons* at ``X``: the wrench that the part
``[X, L]`` exerts on ``[0, X]`` is (moment about ``p(X)``)

    N = n + sum_{k: X < X_k} T_k R t_k,
    M = m + sum_{k: X < X_k} (R d_k) x (T_k R t_k).

The tendons' pressure on the rod is internal to this free body, so ``(N, M)`` obeys the
plain rod equations with the external loads only, the weight ``w`` per unit reference
length (``arm.net_weight_density * arm.gravity_base``, at the centreline):

    N' = -w,    M' = -p' x N.

(The rod alone obeys ``n' + w + f_t = 0``, ``m' + p' x n + (R d) x f_t = 0`` under
Rucker & Webster's distributed tendon load ``f_t = (T R t)'``, the tendon's own
equilibrium; since the path's tangent ``(p + R d)'`` is parallel to ``R t``,
``(R d)' x R t = -p' x R t``, and the sums above give ``N' = -w``, ``M' = -p' x N``.)
Across an anchor ``X = X_k`` the combined free body ``[X_k-, X_k+]`` carries no external
load, so ``N`` and ``M`` are *continuous*; what jumps is the split between rod and
tendon: the anchor applies the point load ``-T_k R t_k`` at ``p + R d_k`` (the tendon
pulls the rod back toward the base), so the rod's own wrench jumps by
``n(X_k+) - n(X_k-) = +T_k R t_k`` and ``m(X_k+) - m(X_k-) = (R d_k) x (T_k R t_k)``. The
same holds where ``d_k`` jumps between pieces (the tendon's short radial run there loads
the rod with a point wrench; ``N``, ``M`` are continuous). The strains are
discontinuous at both kinds of points, so the integration stops and restarts at every
piece boundary.

**Boundary conditions.** Free tip loaded by the dead force ``F = arm.tip_force`` at
``p(L)``, tendons anchored at or before the tip: ``N(L) = F``, ``M(L) = 0``. The force
is therefore known in closed form, ``N(X) = F + (L - X) w`` (the weight is a dead load
per unit reference length), and the only unknown at the base is the moment ``M(0)``
(3 values; ``N(0) = F + L w`` is not an unknown: the tendons, being internal to the
free body, do not change it; with ``R(0) = I``, ``p(0) = 0`` the base is clamped).

**Strains from the wrench** (the implicit step). At each ``X``, given ``R``, ``N``, ``M``,
the strains solve the 6 equations

    K_m omega + sum_k T_k d_k x t_k = R^T M,
    K_n (nu - e_x) + sum_k T_k t_k  = R^T N,

(sums over the tendons present at ``X``), the stationarity conditions of the
elastic energy plus ``sum_k T_k |a_k|`` (the tendon lengths' tension work: ``d|a|/dnu = t``,
``d|a|/domega = d x t``). Newton's method from the guess ``t_k = e_x``, a fixed number
(:data:`INNER_ITERATIONS`) of steps; the Jacobian ``diag(K) + sum_k T_k B_k P_k B_k^T``,
``B_k = [hat(d_k); I]``, ``P_k = (I - t_k t_k^T) / |a_k|``, is symmetric positive definite,
and the coupling ``T_k / (E A)``, ``T_k |d_k|^2 / (E J)`` is small, so the iteration converges
quadratically to round-off in 3-4 steps for any practical tension.

**Multiple shooting.** ``p`` does not enter the right-hand side, so the state that
matters is ``(R, M)``. Each piece is cut into ``intervals_per_piece`` equal shooting
intervals (``S`` in all; the pieces' ends, where the strains jump, are always joints).
Interval ``i`` is integrated from its own start ``(R_i, M_i)`` (``R_0 = I``) with
diffrax's ``Dopri8`` (8th order, adaptive, ``rtol = atol = 1e-12`` by default), together
with the variational equations of ``(R, M)`` along the 6 start perturbations
``R_i -> exp(hat phi) R_i``, ``M_i -> M_i + dM`` (forward-mode derivatives of the
right-hand side). The ``6 S - 3`` unknowns ``M_0, (phi_i, M_i)_{i >= 1}`` solve by Newton's
method the joint conditions ``vee(skew(R_{i-1}(end) R_i^T)) = 0``,
``M_{i-1}(end) = M_i`` and the tip condition ``M(L) = 0``; ``p`` follows by summing the
intervals' displacements. (Single shooting from the base is hopeless for a heavy arm:
hanging under its weight, a perturbation of the base moment grows like
``exp(X sqrt(|w| L / (E J)))``, about ``1e7`` over the paper's arm.)

**Load continuation.** Every load (weight, tip force, tensions) is scaled by ``lambda``,
advanced from 0 (the straight rod, exact) to 1 in adaptive steps: a failed step
(no convergence in ``max_newton`` iterations, or a residual grown tenfold) is retried
with a quarter of the increment, a converged one doubles the next, and each solve
starts from the last converged one. A full-load Newton from the straight rod is never
tried: under the paper arm's weight it lands on another, looped equilibrium.

Closed form (no weight, no tip load, one tendon along the whole rod at a constant
offset ``d``): ``N = M = 0``, and the uniform strain ``omega = T (e_x x d) / (E J)``,
``nu = (1 - T / (E A), 0, 0)`` solves the equations (``t = e_x``): an arc of curvature
``T |d| / (E J)`` bending toward ``d`` (a tendon at ``+y`` moves the tip to ``+y``).

**Accuracy.** Newton stops at a step below ``1e-11`` (relative), so the solution is that
of the integration, whose error follows ``rtol``: on the paper arm (weight, tip load, a
tendon) the tip moves by ``6e-13`` m from ``rtol = 1e-10`` to ``1e-12`` and by ``1e-14`` m
from ``1e-12`` to ``1e-13``; free bodies ``[X, L]`` balance to ``1e-13`` of the load, and
the zero-tension rod meets the elastica and a planar shooting under weight to ``1e-14`` m
(tests/test_reference_tendon.py). Computes in float64 only (``jax_enable_x64``); a
float32 session raises.
"""

from __future__ import annotations

from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from ..arm import Arm

__all__ = ["INNER_ITERATIONS", "Tendon", "TendonRodSolution", "RodSample", "tendon_rod_statics",
           "sample", "strains_at"]

#: Newton steps of the strain-from-wrench solve at every right-hand-side evaluation.
INNER_ITERATIONS = 6

_EX = np.array([1.0, 0.0, 0.0])


class Tendon(NamedTuple):
    """One tendon, from the base to the end of piece ``last``, at tension ``tension`` (N).

    ``offset`` (m), the body-frame ``(y, z)`` of the tendon (its ``x`` offset is 0), one of

    - shape ``(2,)``: constant along the tendon;
    - shape ``(last + 1, 2)``: constant on each piece it spans;
    - shape ``(last + 1, 2, 2)``: linear on each piece, ``offset[n, 0]`` at the start of piece
      ``n`` and ``offset[n, 1]`` at its end (equal neighbours make ``d`` continuous).
    """

    offset: object
    last: int
    tension: float


class _Problem(NamedTuple):
    """The arrays of one problem (a pytree: one compilation per shape, ``N`` pieces, ``K`` tendons)."""

    bounds: jax.Array     # (N + 1,) piece boundaries
    stiffness: jax.Array  # (6,) diag(GI, EJ, EJ, EA, GA, GA)
    tip_force: jax.Array  # (3,)
    weight: jax.Array     # (3,) per unit reference length
    offset0: jax.Array    # (N, K, 3) d at the start of each piece (x component 0)
    slope: jax.Array      # (N, K, 3) d' on each piece
    tension: jax.Array    # (N, K) T_k on the pieces tendon k spans, 0 elsewhere
    rtol: jax.Array
    atol: jax.Array


class RodSample(NamedTuple):
    """The solved rod at abscissae ``X`` (base frame; moments about the centreline point).

    ``positions`` (P, 3), ``rotations`` (P, 3, 3), ``strains`` (P, 6) ``(omega, nu)``,
    ``wrench`` (P, 6) the total (rod + tendons) internal wrench ``(M, N)``.
    """

    X: jax.Array
    positions: jax.Array
    rotations: jax.Array
    strains: jax.Array
    wrench: jax.Array


class TendonRodSolution(NamedTuple):
    """Result of :func:`tendon_rod_statics`.

    - ``X`` (P,), ``positions`` (P, 3), ``rotations`` (P, 3, 3), ``strains`` (P, 6)
      ``(omega, nu)``, ``wrench`` (P, 6) total ``(M, N)``: the profile at the abscissae ``X``
      (at a piece boundary, the strains of the piece that starts there);
    - ``piece_strains`` (N, 6): the mean strain over each piece, ``(1 / l_n) int xi dX``;
    - ``tip_position`` (3,), ``tip_rotation`` (3, 3);
    - ``base_wrench`` (6,): the total internal wrench ``(M(0), N(0))`` at the base;
    - ``residual``: ``max |M(L)|`` (N m); ``matching``: the largest mismatch of the shooting
      intervals' joints (rad and N m); ``newton_steps`` (all solves), ``load_steps``
      (converged solves of the load continuation);
    - ``interval_rotations`` (S, 3, 3), ``interval_moments`` (S, 3): ``R`` and ``M`` at the
      starts of the ``S`` shooting intervals; ``arm``, ``tendons``, ``intervals_per_piece``,
      ``points_per_interval``, ``rtol``, ``atol``: the problem, for :func:`sample`.
    """

    X: jax.Array
    positions: jax.Array
    rotations: jax.Array
    strains: jax.Array
    wrench: jax.Array
    piece_strains: jax.Array
    tip_position: jax.Array
    tip_rotation: jax.Array
    base_wrench: jax.Array
    residual: float
    matching: float
    newton_steps: int
    load_steps: int
    interval_rotations: jax.Array
    interval_moments: jax.Array
    arm: Arm
    tendons: tuple
    intervals_per_piece: int
    points_per_interval: int
    rtol: float
    atol: float


# ---- the problem's arrays ----
def _normalise(tendon, N):
    """``(offset0, slope, span)``: ``(N, 3)``, ``(N, 3)`` arrays over the arm's pieces, and ``last + 1``."""
    if not isinstance(tendon, Tendon):
        raise TypeError(f"tendons must be Tendon(offset, last, tension), got {type(tendon).__name__}")
    last = tendon.last
    if not isinstance(last, (int, np.integer)) or isinstance(last, bool) or not 0 <= last < N:
        raise ValueError(f"Tendon.last must be an integer piece index in [0, {N - 1}], got {last!r}")
    T = float(tendon.tension)
    if not (np.isfinite(T) and T >= 0):
        raise ValueError(f"Tendon.tension must be finite and >= 0, got {tendon.tension!r}")
    span = int(last) + 1
    d = np.asarray(tendon.offset, dtype=float)
    if d.shape == (2,):
        d = np.broadcast_to(d, (span, 2, 2))
    elif d.shape == (span, 2):
        d = np.broadcast_to(d[:, None, :], (span, 2, 2))
    elif d.shape != (span, 2, 2):
        raise ValueError(f"Tendon.offset must have shape (2,), ({span}, 2) or ({span}, 2, 2) "
                         f"for last = {last}, got {d.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError(f"Tendon.offset must be finite, got {d.tolist()}")
    return d, span, T


def _problem(arm: Arm, tendons, rtol, atol) -> _Problem:
    N = arm.num_pieces
    lengths = np.asarray(arm.lengths, dtype=float)
    bounds = np.concatenate([[0.0], np.cumsum(lengths)])
    K = len(tendons)
    offset0, slope = np.zeros((N, K, 3)), np.zeros((N, K, 3))
    tension = np.zeros((N, K))
    for k, tendon in enumerate(tendons):
        d, span, T = _normalise(tendon, N)
        offset0[:span, k, 1:] = d[:, 0]
        slope[:span, k, 1:] = (d[:, 1] - d[:, 0]) / lengths[:span, None]
        tension[:span, k] = T
    weight = np.asarray(arm.net_weight_density * arm.gravity_base, dtype=float)
    return _Problem(bounds=jnp.asarray(bounds), stiffness=jnp.asarray(arm.stiffness_diag),
                    tip_force=jnp.asarray(arm.tip_force), weight=jnp.asarray(weight),
                    offset0=jnp.asarray(offset0), slope=jnp.asarray(slope),
                    tension=jnp.asarray(tension), rtol=jnp.asarray(float(rtol)),
                    atol=jnp.asarray(float(atol)))


# ---- the local equations ----
def _hat(v):
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1),
                      jnp.stack([-y, x, o], -1)], -2)


def _tangents(xi, d, dd):
    """``t_k`` (K, 3) and ``|a_k|`` (K,) for ``a_k = nu + omega x d_k + d_k'``."""
    a = xi[3:] + jnp.cross(xi[:3], d) + dd
    la = jnp.linalg.norm(a, axis=-1)
    return a / la[:, None], la


def _equations(xi, stiffness, wrench_b, d, dd, T):
    """The residual ``F(xi)`` (6,) of the strain-from-wrench equations, and their Jacobian."""
    ex = jnp.asarray(_EX)
    t, la = _tangents(xi, d, dd)
    F = jnp.concatenate([stiffness[:3] * xi[:3] + jnp.sum(T[:, None] * jnp.cross(d, t), 0),
                         stiffness[3:] * (xi[3:] - ex) + jnp.sum(T[:, None] * t, 0)]) - wrench_b
    eye = jnp.eye(3, dtype=xi.dtype)
    B = jnp.concatenate([_hat(d), jnp.broadcast_to(eye, d.shape[:-1] + (3, 3))], -2)  # (K, 6, 3)
    P = (T / la)[:, None, None] * (eye - t[:, :, None] * t[:, None, :])
    J = jnp.diag(stiffness) + jnp.einsum("kia,kab,kjb->ij", B, P, B)
    return F, J


def _spd_solve(J, F):
    return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(J), F)


@jax.custom_jvp
def _strains(stiffness, wrench_b, d, dd, T):
    """Strains ``xi`` (6,) from the body-frame total wrench ``(R^T M, R^T N)`` (module docstring).

    Newton from ``t_k = e_x``; derivatives by the implicit function theorem at the result.
    """
    ex = jnp.asarray(_EX)
    omega = (wrench_b[:3] - jnp.sum(T[:, None] * jnp.cross(d, ex), 0)) / stiffness[:3]
    nu = ex + (wrench_b[3:] - jnp.sum(T) * ex) / stiffness[3:]

    def newton_step(_, xi):
        F, J = _equations(xi, stiffness, wrench_b, d, dd, T)
        return xi - _spd_solve(J, F)

    return jax.lax.fori_loop(0, INNER_ITERATIONS, newton_step, jnp.concatenate([omega, nu]))


@_strains.defjvp
def _strains_jvp(primals, tangents):
    xi = _strains(*primals)
    _, dF = jax.jvp(lambda *args: _equations(xi, *args)[0], primals, tangents)
    _, J = _equations(xi, *primals)
    return xi, -_spd_solve(J, dF)


def _force(problem, lam, X):
    """``N(X) = lam (F + (L - X) w)``."""
    return lam * (problem.tip_force + (problem.bounds[-1] - X) * problem.weight)


def _local(problem, lam, X, n, R, M):
    """``((R', M'), (p', xi))`` at ``X`` on piece ``n`` (module docstring)."""
    N = _force(problem, lam, X)
    d = problem.offset0[n] + problem.slope[n] * (X - problem.bounds[n])
    xi = _strains(problem.stiffness, jnp.concatenate([R.T @ M, R.T @ N]), d, problem.slope[n],
                  lam * problem.tension[n])
    dp = R @ xi[3:]
    return (R @ _hat(xi[:3]), -jnp.cross(dp, N)), (dp, xi)


def _rhs(X, y, args):
    """``(p, R, M, int xi)`` and the variations ``(dR, dM)`` (6 columns) of ``(R, M)``.

    ``p`` does not enter the right-hand side, so only ``R`` and ``M`` are varied.
    """
    problem, lam, n = args
    (_, R, M, _), (dR, dM) = y
    (fR, fM), linear, (dp, xi) = jax.linearize(
        lambda R, M: _local(problem, lam, X, n, R, M), R, M, has_aux=True)
    return (dp, fR, fM, xi), jax.vmap(linear)(dR, dM)


class _Shot(NamedTuple):
    """One integration of every shooting interval ``i`` from its own start ``(R_i, M_i)``.

    Per interval and save point (S, k + 1, ...), the last point the interval's end:
    ``positions`` (from the interval's start point), ``rotations``, ``moments``,
    ``strain_integrals`` (from the interval's start), ``strains``; at the end,
    ``dR``, ``dM`` (S, 6, ...): the variations along ``(phi, dM_i)``, ``R_i -> exp(hat phi) R_i``;
    ``ok`` (S,): the integration succeeded; ``steps`` (S,) accepted steps.
    """

    positions: jax.Array
    rotations: jax.Array
    moments: jax.Array
    strain_integrals: jax.Array
    strains: jax.Array
    dR: jax.Array
    dM: jax.Array
    ok: jax.Array
    steps: jax.Array


@jax.jit
def _shoot(problem, lam, a, b, piece, R0, M0, saves):
    """Integrate every interval ``[a_i, b_i]`` (of piece ``piece_i``) from ``(R0_i, M0_i)``,
    saving at ``saves[i]`` (S, k) (sorted, in ``[a_i, b_i]``) and at ``b_i``; ``lam``
    scales every load."""
    controller = diffrax.PIDController(rtol=problem.rtol, atol=problem.atol)
    basis = _hat(jnp.eye(3, dtype=M0.dtype))

    def interval(a, b, n, R0, M0, saves):
        zero3 = jnp.zeros((3, 3, 3), R0.dtype)
        dR0 = jnp.concatenate([basis @ R0, zero3])  # R0 -> exp(hat phi) R0
        dM0 = jnp.concatenate([jnp.zeros((3, 3), R0.dtype), jnp.eye(3, dtype=R0.dtype)])
        y0 = ((jnp.zeros(3, R0.dtype), R0, M0, jnp.zeros(6, R0.dtype)), (dR0, dM0))
        saves = jnp.concatenate([saves, b[None]])
        sol = diffrax.diffeqsolve(diffrax.ODETerm(_rhs), diffrax.Dopri8(), a, b, (b - a) / 8, y0,
                                  args=(problem, lam, n), saveat=diffrax.SaveAt(ts=saves),
                                  stepsize_controller=controller, max_steps=4096, throw=False)
        (p, R, M, I), (dR, dM) = sol.ys
        xi = jax.vmap(lambda X, R, M: _local(problem, lam, X, n, R, M)[1][1])(saves, R, M)
        return _Shot(p, R, M, I, xi, dR[-1], dM[-1], sol.result == diffrax.RESULTS.successful,
                     sol.stats["num_accepted_steps"])

    return jax.vmap(interval)(a, b, piece, R0, M0, saves)


# ---- multiple shooting (NumPy) ----
def _check_float64():
    if jnp.zeros(()).dtype != jnp.float64:
        raise RuntimeError("soro_spt.oracles.tendon_rod needs float64: switch it on before any "
                           "JAX computation, jax.config.update('jax_enable_x64', True)")


def _hat_np(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _vee_skew(A):
    """``vee((A - A^T) / 2)``, batched over leading axes."""
    return 0.5 * np.stack([A[..., 2, 1] - A[..., 1, 2], A[..., 0, 2] - A[..., 2, 0],
                           A[..., 1, 0] - A[..., 0, 1]], -1)


def _expm_so3(phi):
    """Rodrigues' formula."""
    th = float(np.linalg.norm(phi))
    K = _hat_np(phi)
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * K @ K


class _Intervals(NamedTuple):
    a: np.ndarray      # (S,)
    b: np.ndarray      # (S,)
    piece: np.ndarray  # (S,)


def _intervals(bounds, per_piece):
    a, b, piece = [], [], []
    for n in range(len(bounds) - 1):
        edges = np.linspace(bounds[n], bounds[n + 1], per_piece + 1)
        edges[-1] = bounds[n + 1]
        a.extend(edges[:-1])
        b.extend(edges[1:])
        piece.extend([n] * per_piece)
    return _Intervals(np.array(a), np.array(b), np.array(piece))


def _residual(shot, R, M):
    """Matching residuals ``(r_R, r_M)`` at the interval joints and ``M(L)``; (6 S - 3,).

    ``r_R = vee(skew(R_end,i-1 R_i^T))`` (rad), ``r_M = M_end,i-1 - M_i`` (N m).
    """
    R_end, M_end = np.asarray(shot.rotations[:, -1]), np.asarray(shot.moments[:, -1])
    rR = _vee_skew(R_end[:-1] @ np.swapaxes(R[1:], -1, -2))
    rM = M_end[:-1] - M[1:]
    return np.concatenate([np.concatenate([rR, rM], -1).reshape(-1), M_end[-1]])


def _jacobian(shot, R):
    """Derivative of :func:`_residual` along the unknowns ``(M_0, phi_1, M_1, ..., phi_S-1, M_S-1)``."""
    S = R.shape[0]
    R_end = np.asarray(shot.rotations[:, -1])
    dR, dM = np.asarray(shot.dR), np.asarray(shot.dM)  # (S, 6, 3, 3), (S, 6, 3)
    n = 6 * S - 3
    J = np.zeros((n, n))

    def cols(i):  # the unknowns of interval i, and which of its 6 variations they are
        return (slice(0, 3), slice(3, 6)) if i == 0 else (slice(6 * i - 3, 6 * i + 3), slice(0, 6))

    basis = np.stack([_hat_np(e) for e in np.eye(3)])
    for j in range(1, S):
        rows = slice(6 * (j - 1), 6 * j)
        c, k = cols(j - 1)
        RjT = R[j].T
        block = np.concatenate([_vee_skew(dR[j - 1][k] @ RjT), dM[j - 1][k]], -1)  # (vars, 6)
        J[rows, c] = block.T
        A = R_end[j - 1] @ RjT
        c, _ = cols(j)
        own = np.zeros((6, 6))
        own[:3, :3] = _vee_skew(-A @ basis).T  # R_j -> exp(hat phi) R_j
        own[3:, 3:] = -np.eye(3)
        J[rows, c] = own
    c, k = cols(S - 1)
    J[6 * (S - 1):, c] = dM[S - 1][k].T
    return J


class _State(NamedTuple):
    R: np.ndarray  # (S, 3, 3) rotations at the interval starts (R_0 = I)
    M: np.ndarray  # (S, 3) total moments at the interval starts


def _newton(problem, iv, saves, state, lam, scale, max_steps, xtol):
    """Newton on the multiple-shooting residuals from ``state``.

    Returns ``(state, shot, iterations, converged)``.
    """
    args = (problem, jnp.asarray(lam, dtype=jnp.float64), jnp.asarray(iv.a), jnp.asarray(iv.b), jnp.asarray(iv.piece))
    R, M = state.R.copy(), state.M.copy()
    S = R.shape[0]
    weights = np.concatenate([np.tile(np.r_[np.full(3, scale), np.ones(3)], S - 1), np.ones(3)])
    first = None
    for step in range(1, max_steps + 1):
        shot = _shoot(*args, jnp.asarray(R), jnp.asarray(M), saves)
        if not bool(np.all(np.asarray(shot.ok))):
            return state, shot, step, False
        r = _residual(shot, R, M)
        J = _jacobian(shot, R)
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
            return state, shot, step, False
        size = np.max(np.abs(weights * r))
        first = size if first is None else first
        if size > 10 * first + 1e-300:
            return state, shot, step, False
        try:  # (SciPy's LAPACK: NumPy's threaded OpenBLAS is slow on small shared CPUs)
            du = -scipy.linalg.solve(J, r, check_finite=False)
        except np.linalg.LinAlgError:
            return state, shot, step, False
        M[0] += du[:3]
        blocks = du[3:].reshape(S - 1, 6)
        for j in range(1, S):
            R[j] = _expm_so3(blocks[j - 1, :3]) @ R[j]
        M[1:] += blocks[:, 3:]
        dM_max = max(np.max(np.abs(du[:3])), np.max(np.abs(blocks[:, 3:]), initial=0.0))
        dphi_max = np.max(np.abs(blocks[:, :3]), initial=0.0)
        if dM_max <= xtol * (np.max(np.abs(M)) + scale) and dphi_max <= xtol:
            shot = _shoot(*args, jnp.asarray(R), jnp.asarray(M), saves)
            ok = bool(np.all(np.asarray(shot.ok)))
            return _State(R, M), shot, step + 1, ok
    return state, shot, max_steps, False


def _saves_for(iv, X, side, columns):
    """Save abscissae (S, k) for ``X`` (P,): each ``X`` in its interval (at a joint, the
    interval that starts there for ``side="right"``), rows padded with the interval's end;
    ``k = max(columns, most X in one interval)``. Returns ``(saves, interval, column)``."""
    edges = np.concatenate([iv.a, iv.b[-1:]])
    S = iv.a.size
    i = np.clip(np.searchsorted(edges[1:-1], X, side=side), 0, S - 1)
    order = np.lexsort((X, i))
    counts = np.bincount(i, minlength=S)
    k = max(int(columns), int(counts.max()))
    saves = np.repeat(iv.b[:, None], k, 1)
    col = np.empty(X.size, dtype=int)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    for rank, m in enumerate(order):
        col[m] = rank - start[i[m]]
        saves[i[m], col[m]] = X[m]
    return jnp.asarray(saves), i, col


def _profile(iv, per_interval):
    """``per_interval`` equally spaced abscissae in each interval, its start included, and ``L``."""
    frac = np.arange(per_interval) / per_interval
    X = (iv.a[:, None] + (iv.b - iv.a)[:, None] * frac).reshape(-1)
    return np.concatenate([X, iv.b[-1:]])


def tendon_rod_statics(arm: Arm, tendons=(), *, points_per_interval: int = 8,
                       intervals_per_piece: int = 4, rtol: float = 1e-12, atol: float = 1e-12,
                       xtol: float = 1e-11, max_newton: int = 12, first_load_step: float = 0.25,
                       max_load_steps: int = 64, min_load_step: float = 1e-4) -> TendonRodSolution:
    r"""Static equilibrium of the continuum rod of ``arm`` with ``tendons`` (module docstring).

    **Arguments:**

    - ``arm``: the :class:`~soro_spt.Arm` (length and pieces, stiffness, weight, tip load;
      its dynamics parameters are not used).
    - ``tendons``: a sequence of :class:`Tendon` (empty: the plain rod).
    - ``intervals_per_piece``: shooting intervals per piece, ``S = N intervals_per_piece`` in
      all (module docstring).
    - ``points_per_interval``: the returned profile has ``P = S points_per_interval + 1``
      abscissae, equally spaced in each interval (equally spaced along the rod when the
      pieces are equal); :func:`sample` gives any others.
    - ``rtol``, ``atol``: tolerances of the adaptive ``Dopri8`` integration.
    - ``xtol``: Newton stops when its step is below ``xtol (max |M| + E J / L)`` in the
      moments and ``xtol`` in the rotations (rad).
    - ``max_newton``: Newton iterations per solve (a solve that needs more, or whose residual
      grows tenfold, fails and the load increment is quartered).
    - ``first_load_step``, ``max_load_steps``, ``min_load_step``: the load continuation's
      first increment and limits.

    **Returns:** :class:`TendonRodSolution`. Raises ``RuntimeError`` when the continuation
    fails. One compilation per number of pieces, tendons, intervals and points.
    """
    _check_float64()
    if not isinstance(arm, Arm):
        raise TypeError(f"arm must be a soro_spt.Arm, got {type(arm).__name__}")
    for name, v in (("intervals_per_piece", intervals_per_piece),
                    ("points_per_interval", points_per_interval)):
        if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1):
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    tendons = tuple(tendons)
    problem = _problem(arm, tendons, rtol, atol)
    bounds = np.asarray(problem.bounds)
    L = float(bounds[-1])
    iv = _intervals(bounds, int(intervals_per_piece))
    S = iv.a.size
    X = _profile(iv, int(points_per_interval))
    saves, i, col = _saves_for(iv, X, "right", int(points_per_interval) + 1)
    scale = float(problem.stiffness[1]) / L
    F, w = np.asarray(problem.tip_force), np.asarray(problem.weight)
    # the straight rod's moments at the interval starts
    straight = _State(np.broadcast_to(np.eye(3), (S, 3, 3)).copy(),
                      np.stack([(L - a) * np.cross(_EX, F) + 0.5 * (L - a)**2 * np.cross(_EX, w)
                                for a in iv.a]))

    # Load continuation from the unloaded, straight rod (lambda = 0, the exact solution).
    lam, state, dlam, tries, iterations, load_steps = 0.0, None, first_load_step, 0, 0, 0
    while lam < 1.0:
        if tries >= max_load_steps or dlam < min_load_step:
            raise RuntimeError(f"tendon_rod_statics did not converge: load fraction {lam:.4g} "
                               f"reached in {tries} solves (last increment {dlam:.3g})")
        new = min(1.0, lam + dlam)
        guess = state if state is not None else _State(straight.R, new * straight.M)
        state_try, shot_try, k, ok = _newton(problem, iv, saves, guess, new, scale, max_newton,
                                             xtol)
        tries, iterations = tries + 1, iterations + k
        if ok:
            lam, state, shot, dlam, load_steps = new, state_try, shot_try, 2 * dlam, load_steps + 1
        else:
            dlam /= 4

    out = _assemble(problem, shot, X, i, col)
    I_end = np.asarray(shot.strain_integrals[:, -1])
    piece_I = np.zeros((arm.num_pieces, 6))
    np.add.at(piece_I, iv.piece, I_end)
    r = _residual(shot, state.R, state.M)
    return TendonRodSolution(
        X=jnp.asarray(X), positions=out.positions, rotations=out.rotations, strains=out.strains,
        wrench=out.wrench, piece_strains=jnp.asarray(piece_I / np.diff(bounds)[:, None]),
        tip_position=jnp.asarray(_starts(shot)[-1] + np.asarray(shot.positions[-1, -1])),
        tip_rotation=shot.rotations[-1, -1],
        base_wrench=jnp.asarray(np.concatenate([state.M[0], np.asarray(_force(problem, 1.0, 0.0))])),
        residual=float(np.max(np.abs(r[-3:]))), matching=float(np.max(np.abs(r[:-3]), initial=0.0)),
        newton_steps=int(iterations), load_steps=int(load_steps),
        interval_rotations=jnp.asarray(state.R), interval_moments=jnp.asarray(state.M),
        arm=arm, tendons=tendons, intervals_per_piece=int(intervals_per_piece),
        points_per_interval=int(points_per_interval), rtol=float(rtol), atol=float(atol))


def _starts(shot):
    """Positions of the interval starts: the sums of the earlier intervals' displacements."""
    d = np.asarray(shot.positions[:, -1])
    return np.concatenate([np.zeros((1, 3)), np.cumsum(d[:-1], 0)])


def _assemble(problem, shot, X, i, col):
    """The profile at ``X``, saved in interval ``i`` at column ``col``."""
    p = _starts(shot)[i] + np.asarray(shot.positions)[i, col]
    M = np.asarray(shot.moments)[i, col]
    N = np.asarray(jax.vmap(lambda X: _force(problem, 1.0, X))(jnp.asarray(X)))
    return RodSample(X=jnp.asarray(X), positions=jnp.asarray(p),
                     rotations=jnp.asarray(np.asarray(shot.rotations)[i, col]),
                     strains=jnp.asarray(np.asarray(shot.strains)[i, col]),
                     wrench=jnp.asarray(np.concatenate([M, N], -1)))


def _check_abscissae(X, L):
    """``X`` as a (P,) float array in ``[0, L]`` (values within ``1e-12 L`` outside are clipped)."""
    X = np.asarray(X, dtype=float)
    if X.ndim != 1 or X.size == 0:
        raise ValueError(f"X must be a non-empty (P,) array, got shape {X.shape}")
    slack = 1e-12 * L
    if not np.all(np.isfinite(X)) or np.min(X) < -slack or np.max(X) > L + slack:
        raise ValueError(f"X must lie in [0, {L}], got values in [{np.min(X)}, {np.max(X)}]")
    return np.clip(X, 0.0, L)


def sample(solution: TendonRodSolution, X, side: str = "right") -> RodSample:
    """The solved rod at the abscissae ``X`` (a (P,) array in ``[0, L]``).

    At a piece boundary the strains jump: ``side="right"`` gives the piece that starts
    there, ``"left"`` the one that ends there (``X = 0`` and ``X = L`` always lie in the
    first and last piece). Re-integrates the shooting intervals from the solved interval
    starts, at the solution's tolerances (no new compilation while no interval holds more
    than ``points_per_interval + 1`` of the ``X``).
    """
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    problem = _problem(solution.arm, solution.tendons, solution.rtol, solution.atol)
    bounds = np.asarray(problem.bounds)
    X = _check_abscissae(X, float(bounds[-1]))
    iv = _intervals(bounds, solution.intervals_per_piece)
    saves, i, col = _saves_for(iv, X, side, solution.points_per_interval + 1)
    shot = _shoot(problem, jnp.asarray(1.0, dtype=jnp.float64), jnp.asarray(iv.a), jnp.asarray(iv.b),
                  jnp.asarray(iv.piece), solution.interval_rotations, solution.interval_moments,
                  saves)
    if not bool(np.all(np.asarray(shot.ok))):
        raise RuntimeError("tendon_rod.sample: the integration failed")
    return _assemble(problem, shot, X, i, col)


def strains_at(solution: TendonRodSolution, X, side: str = "right") -> jax.Array:
    """Strains ``(omega, nu)`` (P, 6) at the abscissae ``X`` (:func:`sample`)."""
    return sample(solution, X, side).strains
