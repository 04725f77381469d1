r"""Closed-loop measures (docs/controllers.md): settling time, final error, cost ``J``.

All are pure ``jax.numpy`` functions of a :class:`~soro_spt.simulate.Solution`
(jit-able, vmap-able over batched solutions when wrapped in ``jax.vmap``;
:func:`cost` is differentiable).

A failed run (``sol.status != 0``: the integrator stopped, the trajectory is
frozen at the failure) has no settling time and no final error (``nan``) and
infinite cost (``+inf``, with a zero gradient): finite numbers computed from
the frozen samples would look as if the run had worked.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .arm import as_float_array as _array
from .control.gains import check_gain as _check_gain, quadratic as _quad

__all__ = ["strain_error", "settling_time", "final_error", "cost"]


def _failed(sol) -> jax.Array:
    return jnp.asarray(sol.status) != 0


def _reference_samples(sol, reference):
    return jax.vmap(reference)(sol.ts)


def strain_error(sol, reference) -> jax.Array:
    """``max_i |q_i(t) - q^d_i(t)|`` at every sample, ``(n+1,)``."""
    q_d = _reference_samples(sol, reference)[0]
    return jnp.max(jnp.abs(sol.q - q_d), -1)


def settling_time(sol, reference, band: float = 0.02, min_dwell: float = 0.0,
                  floor=0.0) -> jax.Array:
    r"""First sample time after which ``max_i |q_i - q^d_i|`` stays below
    ``max(band * max_i |q^d_i(0) - q_i(0)|, floor)`` until the end of the run (``floor``:
    the error level that noise alone keeps, e.g. three times the predicted noise floor:
    :func:`soro_spt.analysis.settling_time`; 0 without noise); ``nan`` if the last
    sample is outside, if the run stays inside for less than ``min_dwell`` seconds
    after that time (an oscillation passing through the band near the end of the
    horizon is not settling), or if the run failed (``sol.status != 0``).

    The band is relative to the initial error (2 % by default); an initial error
    of zero gives settling time 0.
    """
    err = strain_error(sol, reference)
    q_d0 = reference(sol.ts[0])[0]
    threshold = jnp.maximum(band * jnp.max(jnp.abs(q_d0 - sol.q[0])), floor)
    outside = err > threshold
    idx = jnp.arange(err.shape[0])
    last = jnp.max(jnp.where(outside, idx, -1))
    t = sol.ts[jnp.minimum(last + 1, err.shape[0] - 1)]
    settled = (last < err.shape[0] - 1) & (sol.ts[-1] - t >= min_dwell) & ~_failed(sol)
    return jnp.where(settled, t, jnp.nan)


def final_error(sol, reference) -> jax.Array:
    """``max_i |q_i(T) - q^d_i(T)|`` at the last sample; ``nan`` for a failed run."""
    q_d = reference(sol.ts[-1])[0]
    return jnp.where(_failed(sol), jnp.nan, jnp.max(jnp.abs(sol.q[-1] - q_d)))


def cost(sol, reference, Q=1.0, R=0.0, r=0.0) -> jax.Array:
    r"""``J = int_0^T (e^T Q e + e_dot^T R e_dot + r u^T u) dt``.

    ``e = q - q^d`` and ``e_dot = qd - qd^d`` by the trapezoid rule on the sample
    grid; ``u`` is piecewise constant over the periods (exact for a held torque;
    the value at the period's start otherwise). ``Q``, ``R``: scalar, ``(6N,)`` or
    ``(6N, 6N)`` PSD weights; ``r >= 0`` scalar. Differentiable in everything.
    ``+inf`` for a failed run (``sol.status != 0``), whose gradient is zero.
    """
    Q, R, r = _array(Q), _array(R), _array(r)
    _check_gain("cost", "Q", Q, semidefinite=True)
    _check_gain("cost", "R", R, semidefinite=True)
    _check_gain("cost", "r", r, semidefinite=True)
    q_d, qd_d, _ = _reference_samples(sol, reference)
    e, e_dot = sol.q - q_d, sol.qd - qd_d
    running = jax.vmap(lambda a, b: _quad(Q, a) + _quad(R, b))(e, e_dot)
    dt = jnp.diff(sol.ts)
    state = jnp.sum(0.5 * dt * (running[1:] + running[:-1]))
    effort = r * jnp.sum(dt * jnp.sum(sol.u * sol.u, -1))
    return jnp.where(_failed(sol), jnp.inf, state + effort)
