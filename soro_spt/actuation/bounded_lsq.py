r"""Bounded linear least squares, ``min_a |A a - b|^2`` subject to ``lower <= a <= upper``.

The box-constrained problem is a convex QP, solved by qpax's primal-dual interior
point method (``qpax.solve_qp``: pure JAX, so it runs under ``jit`` and ``vmap``, inside
the closed loop's scans; maintained; a few ms for the sizes here, docs/actuation.md),
then *polished*: the bounds the interior point leaves within ``active_tol`` of their
value are held there and the free efforts solved exactly by least squares (one QR);
the polished point replaces the interior one when it is feasible and no worse. An
interior point method alone stops at ``~1e-9`` relative on an active bound (its
barrier); the polish brings a problem whose active set it found to round-off.

The columns are scaled to unit norm first (efforts of different units, tensions in N
and pressures in Pa, in one problem).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import qpax

__all__ = ["bounded_lstsq", "BoundedLstsq"]


class BoundedLstsq(eqx.Module):
    """``x`` (n,), the residual ``A x - b``, whether the interior point converged, its
    iterations, and how many bounds are active at ``x``."""

    x: jax.Array
    residual: jax.Array
    converged: jax.Array
    iterations: jax.Array
    active: jax.Array


def _finite_rows(lower, upper):
    """Which bounds enter the QP as rows (static): all of them when they are traced."""
    try:
        lo, hi = np.asarray(lower), np.asarray(upper)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
    return np.isfinite(lo), np.isfinite(hi)


def bounded_lstsq(A, b, lower, upper, *, tol: float = 1e-10, max_iter: int = 60,
                  active_tol: float = 1e-7) -> BoundedLstsq:
    r"""``argmin |A x - b|^2`` over ``lower <= x <= upper`` (module docstring).

    ``A`` (k, n), ``b`` (k,), ``lower``/``upper`` (n,) (``-inf``/``inf`` allowed). Works
    under ``jit``/``vmap``; infinite bounds known at trace time are left out of the QP,
    traced ones enter clipped to ``1e12`` times the problem's scale.
    """
    n = A.shape[1]
    dtype = jnp.result_type(A, b, float)
    A, b = A.astype(dtype), b.astype(dtype)
    norms = jnp.sqrt(jnp.sum(A * A, 0))
    scale = jnp.where(norms > 0, 1.0 / jnp.where(norms > 0, norms, 1.0), 1.0)
    As = A * scale[None, :]
    lo, hi = lower / scale, upper / scale
    rows = _finite_rows(lower, upper)
    eye = jnp.eye(n, dtype=dtype)
    if rows is None:
        big = 1e12 * (1.0 + jnp.max(jnp.abs(jnp.linalg.pinv(As) @ b)))
        G = jnp.concatenate([-eye, eye])
        h = jnp.concatenate([-jnp.maximum(lo, -big), jnp.minimum(hi, big)])
    else:
        keep_lo, keep_hi = rows
        G = jnp.concatenate([-eye[keep_lo], eye[keep_hi]])
        h = jnp.concatenate([-lo[keep_lo], hi[keep_hi]])
    Q = As.T @ As
    c = -As.T @ b
    if G.shape[0] == 0:
        y = jnp.linalg.lstsq(As, b)[0]
        converged, iters = jnp.asarray(True), jnp.asarray(0)
    else:
        y, _, _, _, converged, iters = qpax.solve_qp(
            Q, c, jnp.zeros((0, n), dtype), jnp.zeros((0,), dtype), G, h,
            solver_tol=tol, max_iter=max_iter)
        y = jnp.clip(y, lo, hi)
    # Polish on the active set.
    width = jnp.where(jnp.isfinite(hi - lo), hi - lo, 1.0) + jnp.abs(y) + 1.0
    at_lo = (y - lo) <= active_tol * width
    at_hi = (hi - y) <= active_tol * width
    fixed = at_lo | at_hi
    y_fixed = jnp.where(at_lo, lo, jnp.where(at_hi, hi, 0.0))
    A_free = As * (~fixed)[None, :]
    z = jnp.linalg.lstsq(A_free, b - As @ y_fixed)[0]
    polished = jnp.where(fixed, y_fixed, z)
    feasible = jnp.all((polished >= lo - active_tol * width) & (polished <= hi + active_tol * width))
    cost = lambda x: jnp.sum((As @ x - b) ** 2)  # noqa: E731
    better = feasible & (cost(jnp.clip(polished, lo, hi)) <= cost(y) * (1 + 1e-12) + 1e-300)
    y = jnp.where(better, jnp.clip(polished, lo, hi), y)
    x = y * scale
    return BoundedLstsq(x=x, residual=A @ x - b, converged=jnp.asarray(converged, bool),
                        iterations=jnp.asarray(iters), active=jnp.sum(fixed & better))
