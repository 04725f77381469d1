r"""The geometry of a routed path (a tendon or a chamber) through a PCS arm.

A path runs through pieces ``first..last`` (inclusive) at a body-frame offset
``d(X) = (0, y(X), z(X))`` from the centreline, constant or linear in ``X`` inside each
piece. At a point of piece ``i`` (constant strain ``xi_i = (omega, nu)``) the path's
tangent in the body frame is ``v = nu + omega x d + d'`` (``' = d/dX``), so its length
and the length's gradient with respect to the strains are

    l(q) = sum_i int_{piece i} |v| dX,
    dl/dxi_i = int_{piece i} [d x t ; t] dX,   t = v / |v|,

(zero outside the span), both by the arm's Gauss-Legendre rule (exact when ``d`` is
constant in the piece: ``t`` is then constant). Where the offset jumps at a piece
boundary (a guide), the radial segment ``|d_{i+1}(0) - d_i(l_i)|`` does not depend
on ``q`` and is left out of ``l``: only ``dl/dq`` acts.

Arrays here carry every piece of the arm, with a mask for the span, and every path of
an :class:`~soro_spt.actuation.Actuation` at once: offsets ``(m, N, 2, 2)`` (path,
piece, start/end of the piece, ``(y, z)``), mask ``(m, N)``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..arm import Arm
from ..quadrature import gauss_legendre

__all__ = ["path_lengths_and_gradients", "span_mask"]


def _cross(a, b):
    return jnp.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                      a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                      a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], -1)


def path_lengths_and_gradients(arm: Arm, q, offsets, mask, constant: bool = False):
    """Lengths ``(m,)`` and gradients ``dl/dq`` ``(m, 6N)`` of ``m`` paths (module docstring).

    ``offsets`` ``(m, N, 2, 2)``: per path and piece, ``(y, z)`` at the piece's start and
    end; ``mask`` ``(m, N)``: 1 on the pieces the path runs through, 0 elsewhere.
    ``constant`` (static): every offset is constant within each piece, so the integrands
    are constant along it and one point is exact (the cost of an actuated forward
    dynamics evaluation: docs/actuation.md).
    """
    N = arm.num_pieces
    s, w = (np.array([0.5]), np.array([1.0])) if constant else gauss_legendre(arm.quadrature_points)
    s = jnp.asarray(s, offsets.dtype)
    lengths = arm.lengths  # (N,)
    xi = q.reshape(N, 6)
    omega, nu = xi[:, None, :3], xi[:, None, 3:]  # (N, 1, 3)
    start, end = offsets[..., 0, :], offsets[..., 1, :]  # (m, N, 2)
    # d and d' at the Gauss points, (m, N, K, 3), the axial component 0
    yz = start[..., None, :] + (end - start)[..., None, :] * s[:, None]
    dyz = jnp.broadcast_to(((end - start) / lengths[:, None])[..., None, :], yz.shape)
    zero = jnp.zeros(yz.shape[:-1] + (1,), yz.dtype)
    d = jnp.concatenate([zero, yz], -1)
    dprime = jnp.concatenate([zero, dyz], -1)
    v = nu + _cross(omega, d) + dprime
    speed = jnp.sqrt(jnp.sum(v * v, -1))  # (m, N, K)
    t = v / speed[..., None]
    weights = jnp.asarray(w, offsets.dtype) * lengths[:, None]  # (N, K)
    m_ = mask[..., None] * weights  # (m, N, K)
    total = jnp.sum(m_ * speed, (-1, -2))
    grad_w = jnp.sum(m_[..., None] * _cross(d, t), -2)  # (m, N, 3)
    grad_v = jnp.sum(m_[..., None] * t, -2)
    grad = jnp.concatenate([grad_w, grad_v], -1).reshape(offsets.shape[0], 6 * N)
    return total, grad


def span_mask(num_pieces: int, first: int, last: int) -> np.ndarray:
    """``(N,)`` with 1 on pieces ``first..last``."""
    out = np.zeros(num_pieces)
    out[first:last + 1] = 1.0
    return out
