r"""Gradient-based gain tuning.

Gains are positive, so they are optimised in log space: ``theta = log(gains)``,
``gains = exp(theta)``; the closed-loop cost ``J(gains)`` is differentiated by
reverse mode through the simulation (see docs/tuning.md for the adjoint), and
``theta`` is updated by an ``optax`` optimiser (Adam by default).
"""

from __future__ import annotations

import time
from typing import Callable, Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

__all__ = ["DEFAULT_COST_WEIGHTS", "MODES", "TuneResult", "log_cost", "log_value_and_grad", "tune"]

#: Weights of the closed-loop cost ``J = int e^T Q e + e_dot^T R e_dot + r u^T u dt``
#: used by the sweep and tuning experiments (one definition, so their costs compare).
#: ``r`` is small because ``u`` carries the (gain-independent) gravity, buoyancy
#: and elastic compensation, hundreds of N; it still penalises aggressive transients.
DEFAULT_COST_WEIGHTS = {"Q": 1.0, "R": 0.01, "r": 1e-8}


def _check_gains(gains: Mapping) -> dict:
    out = {}
    for k, v in gains.items():
        a = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(a)) or np.any(a <= 0):
            raise ValueError(f"gain {k!r} must be positive and finite to be log-parametrised, "
                             f"got {a.tolist()}")
        out[k] = jnp.asarray(a)
    if not out:
        raise ValueError("gains must name at least one gain to tune, got an empty mapping")
    return out


def log_cost(cost_fn: Callable[[dict], jax.Array]):
    """``theta -> J(exp theta)``: the cost in log-gains (gains stay positive)."""

    def loss(theta):
        return cost_fn(jax.tree_util.tree_map(jnp.exp, theta))

    return loss


#: How :func:`tune` differentiates: ``"reverse"`` (``jax.value_and_grad``) or ``"forward"``
#: (``jax.jacfwd``, one tangent per gain; the closed loop must then be simulated with
#: ``differentiation="forward"``).
MODES = ("reverse", "forward")


def log_value_and_grad(cost_fn: Callable[[dict], jax.Array], mode: str = "reverse"):
    """``theta -> (J(exp theta), dJ/dtheta)``; ``dJ/dgains = dJ/dtheta / gains``.

    ``mode="forward"`` computes the same gradient by forward mode (``jax.jacfwd``: the
    cost once, one tangent per gain), so no reverse pass is traced or compiled."""
    if mode not in MODES:
        raise ValueError(f"mode must be 'reverse' or 'forward', got {mode!r}")
    loss = log_cost(cost_fn)
    if mode == "reverse":
        return jax.value_and_grad(loss)

    def value_and_grad(theta):
        J = lambda th: (loss(th),) * 2  # noqa: E731  (value and, as aux, the same value)
        grad, value = jax.jacfwd(J, has_aux=True)(theta)
        return value, grad

    return value_and_grad


class TuneResult(eqx.Module):
    """History of a tuning run: ``costs[i] = J(gains[i])``; ``gains`` per iteration
    (dict of arrays, leading axis = iteration, initial gains first); ``grads[i]`` =
    ``dJ/dgains`` at ``gains[i]`` (``steps`` entries: none at the last iterate);
    ``final_gains`` (lowest cost seen), ``wall_time`` (s, compilation included) and
    ``compile_time``."""

    costs: np.ndarray
    gains: dict
    grads: dict
    final_gains: dict
    wall_time: float
    compile_time: float


def tune(
    cost_fn: Callable[[dict], jax.Array],
    initial_gains: Mapping,
    *,
    steps: int = 50,
    learning_rate: float = 0.05,
    optimizer: optax.GradientTransformation | None = None,
    callback: Callable[[int, float, dict], None] | None = None,
    mode: str = "reverse",
) -> TuneResult:
    r"""Minimise ``cost_fn(gains)`` over positive gains from ``initial_gains``.

    **Arguments:**

    - ``cost_fn``: differentiable JAX function of a dict of gains returning a scalar.
    - ``initial_gains``: dict name -> positive array.
    - ``steps``: optimiser iterations; ``learning_rate``: Adam's step in log space
      (0.05 = about 5 % relative change per step); ``optimizer``: any optax
      transformation instead of Adam.
    - ``callback(i, J, gains)``: called after each evaluation (e.g. to print).
    - ``mode``: ``"reverse"`` (default) or ``"forward"`` differentiation
      (:func:`log_value_and_grad`). Forward mode needs a ``cost_fn`` whose closed loop is
      simulated with ``soro_spt.simulate(..., differentiation="forward")``; for a few
      gains it compiles in well under half the time of reverse mode (docs/tuning.md).

    **Returns:** :class:`TuneResult`.
    """
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    gains0 = _check_gains(initial_gains)
    opt = optax.adam(learning_rate) if optimizer is None else optimizer
    vg = log_value_and_grad(cost_fn, mode)

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def step(theta, state):
        J, g = vg(theta)
        updates, state = opt.update(g, state, theta)
        grad_gains = jax.tree_util.tree_map(lambda gt, th: gt / jnp.exp(th), g, theta)
        return optax.apply_updates(theta, updates), state, J, grad_gains

    theta = jax.tree_util.tree_map(jnp.log, gains0)
    state = opt.init(theta)
    t0 = time.perf_counter()
    compile_time = 0.0
    costs, history, grads = [], [], []
    for i in range(int(steps) + 1):
        if i < steps:
            ti = time.perf_counter()
            try:
                new_theta, new_state, J, grad = step(theta, state)
            except TypeError as err:
                if mode == "forward" and "forward-mode" in str(err):
                    raise TypeError(
                        "mode='forward' needs a cost_fn whose closed loop is simulated with "
                        "soro_spt.simulate(..., differentiation='forward') (a solve with "
                        f"diffrax's default, reverse-mode adjoint cannot be forward-"
                        f"differentiated): {err}") from None
                raise
            J = float(J)
            grads.append({k: np.asarray(v) for k, v in grad.items()})
            if i == 0:
                compile_time = time.perf_counter() - ti
        else:  # cost at the last iterate: the forward run only, no reverse pass traced
            J = float(jax.jit(log_cost(cost_fn))(theta))
        gains = {k: np.asarray(jnp.exp(v)) for k, v in theta.items()}
        costs.append(J)
        history.append(gains)
        if callback is not None:
            callback(i, J, gains)
        if i < steps:
            theta, state = new_theta, new_state
    costs = np.asarray(costs)
    best = int(np.nanargmin(costs)) if np.any(np.isfinite(costs)) else 0
    return TuneResult(
        costs=costs,
        gains={k: np.stack([h[k] for h in history]) for k in history[0]},
        grads={k: np.stack([g[k] for g in grads]) for k in grads[0]},
        final_gains=history[best],
        wall_time=time.perf_counter() - t0,
        compile_time=compile_time,
    )
