r"""Inverse statics with bounded actuators: the efforts that hold a shape or reach a tip.

- :func:`efforts_for_shape`: at a target strain ``q_t``, the efforts inside the bounds
  that minimise the weighted equilibrium residual ``|W (s(q_t, 0) + B(q_t) a)|`` (a
  bounded linear least-squares problem, :func:`~soro_spt.actuation.bounded_lsq.bounded_lstsq`),
  and that residual: the part of the shape no admissible effort can hold. The default
  weight ``W = K^{-1}`` measures it in strain units, as :func:`~soro_spt.equilibrium`
  does.
- :func:`efforts_for_tip`: efforts inside the bounds whose equilibrium puts the tip at
  ``p`` (base frame): projected Levenberg-Marquardt on ``e(a) = p_tip(q(a)) - p``, with
  ``q(a)`` the differentiable equilibrium (:func:`~soro_spt.equilibrium`, implicit
  derivatives) and each step a bounded least-squares problem. With more efforts than
  the tip's 3 coordinates the problem has many solutions; a small penalty
  ``regularisation |a / a_scale|^2`` picks the one with the smallest efforts.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..arm import Arm, concrete
from ..dynamics import noncontrol_forces
from ..kinematics import check_strain, tip_pose
from ..statics import EquilibriumError, equilibrium
from .actuation import Actuation
from .bounded_lsq import bounded_lstsq

__all__ = ["efforts_for_shape", "efforts_for_tip", "holding_efforts", "ShapeEfforts",
           "TipEfforts"]


class ShapeEfforts(NamedTuple):
    """What :func:`efforts_for_shape` returns.

    - ``efforts`` (m,): inside the bounds;
    - ``force_residual`` (6N,): ``s(q_t, 0) + B(q_t) a``, the generalised force still
      missing (N m, N);
    - ``strain_residual`` (6N,): ``K^{-1}`` of it, the strain the arm would give up;
    - ``residual``: ``max |strain_residual|``.
    """

    efforts: jax.Array
    force_residual: jax.Array
    strain_residual: jax.Array
    residual: jax.Array


class TipEfforts(NamedTuple):
    """What :func:`efforts_for_tip` returns: ``efforts`` (m,), the equilibrium ``q`` (6N,),
    the tip reached ``tip`` (3,), ``tip_error`` (m, the distance to the target), and
    ``iterations``."""

    efforts: jax.Array
    q: jax.Array
    tip: jax.Array
    tip_error: float
    iterations: int


def _check(arm, actuation):
    if not isinstance(arm, Arm):
        raise ValueError(f"arm must be a soro_spt.Arm, got {type(arm).__name__}")
    if not isinstance(actuation, Actuation):
        raise ValueError(f"actuation must be a soro_spt.actuation.Actuation, got "
                         f"{type(actuation).__name__}")
    actuation.check(arm)


def holding_efforts(arm, actuation, q, weights=None) -> ShapeEfforts:
    """:func:`efforts_for_shape` without its checks, traceable (for controllers that
    re-solve it inside the loop); ``weights`` default ``1 / K``."""
    if weights is None:
        weights = 1.0 / arm.stiffness
    s = noncontrol_forces(arm, q, jnp.zeros_like(q))
    B = actuation.matrix(arm, q)
    fit = bounded_lstsq(weights[:, None] * B, -weights * s, actuation.lower, actuation.upper)
    force = s + B @ fit.x
    strain = force / arm.stiffness
    return ShapeEfforts(fit.x, force, strain, jnp.max(jnp.abs(strain)))


def efforts_for_shape(arm: Arm, actuation: Actuation, q_target, *, weights=None) -> ShapeEfforts:
    r"""The admissible efforts that best hold ``q_target`` in equilibrium (module docstring).

    ``weights`` (6N,): ``W``, default ``1 / K`` (strain units). Works under ``jit``/``vmap``.
    """
    _check(arm, actuation)
    q = check_strain(arm, q_target, "q_target")
    w = 1.0 / arm.stiffness if weights is None else check_strain(arm, weights, "weights")
    c = concrete(w)
    if c is not None and not (np.all(np.isfinite(c)) and np.all(c > 0)):
        raise ValueError(f"weights must be finite and > 0, got {c.tolist()}")
    return _holding_efforts(arm, actuation, q.astype(jnp.result_type(float)), w)


_holding_efforts = eqx.filter_jit(holding_efforts)


def _tip_of(arm, actuation, a, q0):
    q = equilibrium(arm, actuation=actuation, efforts=a, q0=q0, throw=False)
    return tip_pose(arm, q)[:3, 3], q


@eqx.filter_jit
def _tip_and_jacobian(arm, actuation, a, q0):
    (tip, q), (J, _) = (_tip_of(arm, actuation, a, q0),
                        jax.jacfwd(lambda a: _tip_of(arm, actuation, a, q0))(a))
    return tip, q, J


def efforts_for_tip(arm: Arm, actuation: Actuation, p_target, *, a0=None, a_scale=None,
                    tol: float = 1e-9, max_iterations: int = 50,
                    regularisation: float = 1e-10) -> TipEfforts:
    r"""Admissible efforts whose equilibrium puts the tip at ``p_target`` (module docstring).

    - ``p_target`` (3,): the tip position in the base frame, m.
    - ``a0`` (m,): the first guess, default the middle of the bounds where they are finite
      and ``a_scale`` where not.
    - ``a_scale``: a typical effort per actuator (scalar or (m,)), default from the arm:
      the tension (pressure) whose moment on a straight rod bends it by one radian over its
      length.
    - ``tol``: stop when the tip error is below ``tol`` (m) or a step moves it less.
    - ``max_iterations``: Levenberg-Marquardt iterations; a target out of reach ends there,
      returning the efforts, equilibrium and tip error reached (not an error).

    Runs eagerly (a Python loop over jitted steps).
    """
    _check(arm, actuation)
    p = jnp.asarray(p_target, jnp.result_type(float))
    if p.shape != (3,):
        raise ValueError(f"p_target must have shape (3,), the tip position in the base frame, "
                         f"got shape {p.shape}")
    if not np.all(np.isfinite(np.asarray(p))):
        raise ValueError(f"p_target must be finite, got {np.asarray(p).tolist()}")
    for name, value in (("tol", tol), ("regularisation", regularisation)):
        if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be a number >= 0, got {value!r}")
    if not isinstance(max_iterations, int) or isinstance(max_iterations, bool) or max_iterations < 1:
        raise ValueError(f"max_iterations must be an integer >= 1, got {max_iterations!r}")
    m = actuation.size
    lo, hi = np.asarray(actuation.lower), np.asarray(actuation.upper)
    if a_scale is None:
        a_scale = np.asarray(typical_efforts(arm, actuation))
    a_scale = np.broadcast_to(np.asarray(a_scale, float), (m,))
    if a0 is None:
        a0 = np.where(np.isfinite(hi), 0.5 * (lo + np.where(np.isfinite(hi), hi, 0)),
                      np.maximum(lo, 0) + 0.1 * a_scale)
    a = np.clip(np.asarray(actuation.check_efforts(a0, "a0")), lo, hi)
    q0 = None
    mu = 1e-3
    tip, q, J = _tip_and_jacobian(arm, actuation, jnp.asarray(a), q0)
    err = np.asarray(tip) - np.asarray(p)
    reg = math.sqrt(regularisation)
    it = 0
    for it in range(1, max_iterations + 1):
        if not np.all(np.isfinite(err)):
            raise EquilibriumError("efforts_for_tip: the equilibrium of the efforts "
                                   f"{a.tolist()} did not converge")
        if np.linalg.norm(err) < tol:
            break
        Js = np.asarray(J) * a_scale[None, :]
        # min |J d + e|^2 + mu |d|^2 + reg^2 |a + d|^2 (scaled), inside the bounds
        A = np.concatenate([Js, math.sqrt(mu) * np.eye(m), reg * np.eye(m)])
        rhs = np.concatenate([-err, np.zeros(m), -reg * a / a_scale])
        step = bounded_lstsq(jnp.asarray(A), jnp.asarray(rhs), jnp.asarray((lo - a) / a_scale),
                             jnp.asarray((hi - a) / a_scale)).x
        a_new = np.clip(a + np.asarray(step) * a_scale, lo, hi)
        tip_n, q_n, J_n = _tip_and_jacobian(arm, actuation, jnp.asarray(a_new), q)
        err_n = np.asarray(tip_n) - np.asarray(p)
        if np.all(np.isfinite(err_n)) and np.linalg.norm(err_n) <= np.linalg.norm(err):
            moved = np.linalg.norm(err) - np.linalg.norm(err_n)
            a, tip, q, J, err = a_new, tip_n, q_n, J_n, err_n
            mu = max(mu / 3, 1e-12)
            if moved < 1e-3 * tol:
                break
        else:
            mu *= 10
            if mu > 1e8:
                break
    return TipEfforts(jnp.asarray(a), q, tip, float(np.linalg.norm(err)), it)


def typical_efforts(arm: Arm, actuation: Actuation) -> jax.Array:
    """Per actuator, the effort whose moment on the straight rod bends the arm by one
    radian over its length: ``E J / (L |c| |d|)`` (``|d|`` the mean offset)."""
    efforts = []
    EJ = arm.young * arm.second_moment
    for act in actuation.actuators:
        d = jnp.mean(jnp.sqrt(jnp.sum(act.offset.reshape(-1, 2) ** 2, -1)))
        efforts.append(EJ / (arm.length * jnp.abs(act.scale()) * d))
    return jnp.stack(efforts)
