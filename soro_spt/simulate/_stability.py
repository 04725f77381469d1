r"""Steps inside the explicit method's stability region, so that derivatives are right.

An adaptive explicit Runge-Kutta method controls the error of the solution it computes,
not of its derivatives. On a stiff closed loop (strongly damped modes, ``lambda`` of
1e3 s^-1 and more: the arm's viscosity and a damping gain acting between samples) the
step-size controller settles where ``h |lambda|`` crosses the edge of the method's
stability region: the stiff components of the solution are of the size of the
tolerance, so the error estimate lets steps through whose amplification ``|R(h
lambda)|`` exceeds one. The solution stays accurate. Its sensitivities do not: a
tangent (forward mode) or cotangent (reverse mode) has stiff components of order one,
propagated by the same steps, and they grow instead of decaying
(docs/tuning.md, "Gradients you can trust").

A differentiated run therefore caps every step at

    dt_max = safety * r / rho(J),

``r`` the method's stability limit on the negative real axis (from its Butcher
tableau: 3.31 for Dopri5, 3.51 for Tsit5, 2.51 for Bosh3) and ``rho(J)`` the spectral
radius of the field's Jacobian in ``y`` at the period's start, estimated by power
iteration on Jacobian-vector products (warm-started from the last period's vector:
one product per period after 25 at the first). The estimate is not differentiated
(``stop_gradient``): the cap shapes the discretisation; it is not part of the model.
Implicit solvers have no cap (their stability regions hold the left half-plane).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["real_stability_limit", "StabilityCap"]

#: Fraction of the stability limit a capped step may use (the spectral radius is
#: estimated at the period's start and changes with the state over the period).
SAFETY = 0.75
#: Power iterations at the first period (from a fixed start vector) and at every later
#: one (from the last period's vector).
FIRST_ITERATIONS, ITERATIONS = 25, 1


def _stability_function(a_lower, b, z):
    s = b.shape[0]
    A = np.zeros((s, s))
    for i, row in enumerate(a_lower):
        A[i + 1, : len(row)] = row
    return 1.0 + z * b @ np.linalg.solve(np.eye(s) - z * A, np.ones(s))


@functools.lru_cache(maxsize=None)
def _limit(a_lower: tuple, b: tuple) -> float:
    a_lower = [np.asarray(r, float) for r in a_lower]
    b = np.asarray(b, float)
    R = lambda x: abs(_stability_function(a_lower, b, -x))  # noqa: E731
    xs = np.linspace(1e-3, 50.0, 50001)
    bad = next((x for x in xs if R(x) > 1.0 + 1e-12), None)
    if bad is None:
        return np.inf
    lo, hi = bad - (xs[1] - xs[0]), bad
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if R(mid) <= 1.0 + 1e-12 else (lo, mid)
    return float(lo)


def real_stability_limit(tableau) -> float:
    """The largest ``r`` with ``|R(-x)| <= 1`` on ``[0, r]``, ``R`` the stability function
    of the explicit Butcher tableau (diffrax's ``ButcherTableau``: ``a_lower``,
    ``b_sol``)."""
    return _limit(tuple(tuple(np.asarray(r, float).tolist()) for r in tableau.a_lower),
                  tuple(np.asarray(tableau.b_sol, float).tolist()))


def _norm(tree):
    return jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree_util.tree_leaves(tree)))


class StabilityCap(eqx.Module):
    """The step cap of a differentiated run with an explicit method (module docstring):
    ``limit`` is the method's real-axis stability limit."""

    limit: float = eqx.field(static=True)
    safety: float = eqx.field(static=True, default=SAFETY)

    def start(self, y):
        """The power iteration's start vector (fixed, generic: no zero components)."""
        leaves, tree = jax.tree_util.tree_flatten(y)
        sizes = np.cumsum([0] + [x.size for x in leaves])
        v = [jnp.cos(1.0 + jnp.arange(a, b, dtype=x.dtype)).reshape(x.shape)
             for a, b, x in zip(sizes[:-1], sizes[1:], leaves)]
        v = jax.tree_util.tree_unflatten(tree, v)
        return jax.tree_util.tree_map(lambda x: x / _norm(v), v)

    def bound(self, field, t, y, args, v, first):
        """``(dt_max, v')``: the cap for a period from ``y`` and the next start vector.
        ``first``: the run's first period (more iterations from ``v``)."""
        dyn, static = eqx.partition((t, y, args), eqx.is_array)
        t, y, args = eqx.combine(jax.lax.stop_gradient(dyn), static)
        v = jax.lax.stop_gradient(v)
        jv = lambda w: jax.jvp(lambda z: field(t, z, args), (y,), (w,))[1]  # noqa: E731

        def iterate(_, carry):
            w, _rho = carry
            u = jv(w)
            rho = _norm(u)
            return jax.tree_util.tree_map(lambda x: x / jnp.maximum(rho, 1e-300), u), rho

        n = jnp.where(first, FIRST_ITERATIONS, ITERATIONS)
        v, rho = jax.lax.fori_loop(0, n, iterate, (v, jnp.zeros((), y[0].dtype)))
        dt_max = self.safety * self.limit / jnp.maximum(rho, 1e-300)
        return jax.lax.stop_gradient(dt_max), jax.lax.stop_gradient(v)
