r"""Gains: a scalar, a ``(d,)`` diagonal or a ``(d, d)`` SPD matrix, as array leaves.

Shapes are checked always; values (finite, SPD or PSD) only when concrete (not
under ``jit``/``vmap``), so batches of gains can be built with ``eqx.filter_vmap``.
"""

from __future__ import annotations

import jax.scipy.linalg as jsl
import numpy as np

from ..arm import concrete

__all__ = ["check_gain", "check_gain_dim", "apply_gain", "solve_gain", "quadratic"]


def check_gain(owner: str, name: str, K, *, semidefinite: bool = False):
    """Shape always; value (finite, SPD or PSD) only when ``K`` is concrete."""
    what = "positive semi-definite" if semidefinite else "positive definite"
    if K.ndim > 2 or (K.ndim == 2 and K.shape[0] != K.shape[1]):
        raise ValueError(f"{owner}.{name} must be a scalar, a (d,) diagonal or a (d, d) matrix, "
                         f"got shape {K.shape}")
    v = concrete(K)
    if v is None:
        return
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{owner}.{name} must be finite, got {v.tolist()}")
    if v.ndim <= 1:
        ok = np.all(v >= 0) if semidefinite else np.all(v > 0)
        if not ok:
            raise ValueError(f"{owner}.{name} must be {what} (every entry "
                             f"{'>= 0' if semidefinite else '> 0'}), got {v.tolist()}")
        return
    if not np.allclose(v, v.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(v).max())):
        raise ValueError(f"{owner}.{name} must be symmetric ({what}), got {v.tolist()}")
    lo = np.linalg.eigvalsh(v).min() if v.size else 1.0
    if lo < 0 or (lo == 0 and not semidefinite):
        raise ValueError(f"{owner}.{name} must be {what}, but its smallest eigenvalue is {lo:g}")


def check_gain_dim(owner: str, name: str, K, d: int):
    if K.ndim >= 1 and K.shape[0] != d:
        raise ValueError(f"{owner}.{name} must be a scalar, ({d},) or ({d}, {d}) for {d} "
                         f"strains, got shape {K.shape}")


def apply_gain(K, x):
    """``K x`` for a scalar, diagonal or matrix gain."""
    return K @ x if K.ndim == 2 else K * x


def solve_gain(K, x):
    """``K^{-1} x`` (Cholesky for a matrix gain)."""
    return jsl.cho_solve(jsl.cho_factor(K), x) if K.ndim == 2 else x / K


def quadratic(K, x):
    """``x^T K x``."""
    return x @ apply_gain(K, x)
