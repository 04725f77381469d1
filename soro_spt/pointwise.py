r"""Pointwise SE(3) algebra for the fast dynamics path: components first, points last.

Arrays carry their *components* before a trailing *points* axis: a 3-vector
field is ``(..., 3, P)``, a 3x3 matrix field ``(..., 3, 3, P)``, a scalar field
``(..., P)``. Products are unrolled into sums of broadcast multiplies.

Why this layout (measured with XLA:CPU, jax 0.10, see docs/performance.md):

- the innermost loop of every fused kernel then runs over the points, which
  vectorises (3-5x faster than a trailing ``(3, 3)`` axis);
- a product written as ``sum_k a[:, k] * b[k]`` fuses with its neighbours,
  whereas a batched ``dot`` of 3x3 or 6x6 matrices costs ~0.2 us per matrix
  on CPU (one library call each).
"""

from __future__ import annotations

import jax.numpy as jnp


def cross(a, b):
    """Pointwise ``a x b``; (..., 3, P)."""
    a0, a1, a2 = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    b0, b1, b2 = b[..., 0, :], b[..., 1, :], b[..., 2, :]
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -2)


def dot(a, b):
    """Pointwise ``a . b`` of 3-vectors: (..., 3, P) -> (..., P)."""
    return a[..., 0, :] * b[..., 0, :] + a[..., 1, :] * b[..., 1, :] + a[..., 2, :] * b[..., 2, :]


def matmul(a, b):
    """Pointwise ``a @ b``: (..., m, k, P), (..., k, n, P) -> (..., m, n, P)."""
    out = a[..., :, 0:1, :] * b[..., 0:1, :, :]
    for k in range(1, a.shape[-2]):
        out = out + a[..., :, k:k + 1, :] * b[..., k:k + 1, :, :]
    return out


def matvec(a, v):
    """Pointwise ``a @ v``: (..., m, n, P), (..., n, P) -> (..., m, P)."""
    out = a[..., :, 0, :] * v[..., 0:1, :]
    for k in range(1, a.shape[-2]):
        out = out + a[..., :, k, :] * v[..., k:k + 1, :]
    return out


def matvec_t(a, v):
    """Pointwise ``a^T @ v``: (..., m, n, P), (..., m, P) -> (..., n, P)."""
    out = a[..., 0, :, :] * v[..., 0:1, :]
    for k in range(1, a.shape[-3]):
        out = out + a[..., k, :, :] * v[..., k:k + 1, :]
    return out


def transpose(a):
    """Pointwise transpose of a matrix field."""
    return jnp.swapaxes(a, -3, -2)


def skew(v):
    """``skew(v) w = v x w``: (..., 3, P) -> (..., 3, 3, P)."""
    z = jnp.zeros_like(v[..., 0, :])
    x, y, w = v[..., 0, :], v[..., 1, :], v[..., 2, :]
    return jnp.stack([jnp.stack([z, -w, y], -2), jnp.stack([w, z, -x], -2),
                      jnp.stack([-y, x, z], -2)], -3)


def outer(a, b):
    """Pointwise ``a b^T``: (..., m, P), (..., n, P) -> (..., m, n, P)."""
    return a[..., :, None, :] * b[..., None, :, :]


def eye3(dtype):
    """Identity matrix field, broadcastable to (..., 3, 3, P)."""
    return jnp.eye(3, dtype=dtype)[:, :, None]


def matrix_factor(c):
    """Scalar field (..., P) as a factor of a matrix field (..., 3, 3, P)."""
    return c[..., None, None, :]


def vector_factor(c):
    """Scalar field (..., P) as a factor of a vector field (..., n, P)."""
    return c[..., None, :]


def block_matrix(a, b, c, d):
    """``[[a, b], [c, d]]`` from four matrix fields."""
    return jnp.concatenate([jnp.concatenate([a, b], -2), jnp.concatenate([c, d], -2)], -3)


def vstack(a, b):
    """Stack two vector fields: ``[a; b]``."""
    return jnp.concatenate([a, b], -2)


def bracket(y, u):
    """``ad_y u = [y, u]`` of twist fields (..., 6, P)."""
    y0, y1, u0, u1 = y[..., :3, :], y[..., 3:, :], u[..., :3, :], u[..., 3:, :]
    return vstack(cross(y0, u0), cross(y1, u0) + cross(y0, u1))


def ad_transpose(y, h):
    """``ad_y^T h`` of a twist field ``y`` and a wrench field ``h``, (..., 6, P)."""
    y0, y1, h0, h1 = y[..., :3, :], y[..., 3:, :], h[..., :3, :], h[..., 3:, :]
    return -vstack(cross(y0, h0) + cross(y1, h1), cross(y0, h1))


def twist_to_child(R, p, V):
    """``Ad_g^{-1} V`` for ``g = (R, p)``: the twist ``V`` seen from frame ``g``."""
    w = V[..., :3, :]
    return vstack(matvec_t(R, w), matvec_t(R, V[..., 3:, :] - cross(p, w)))


def twist_to_parent(R, p, V):
    """``Ad_g V`` for ``g = (R, p)``: a twist given in frame ``g`` expressed in the parent frame."""
    w = matvec(R, V[..., :3, :])
    return vstack(w, matvec(R, V[..., 3:, :]) + cross(p, w))


def wrench_to_parent(R, p, F):
    """``Ad_g^{-T} F``: a wrench given in frame ``g`` expressed in the parent frame."""
    Rf = matvec(R, F[..., 3:, :])
    return vstack(matvec(R, F[..., :3, :]) + cross(p, Rf), Rf)
