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
from jax.flatten_util import ravel_pytree

from .analysis.gradients import compare, parameter_names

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


def log_value_and_grad(cost_fn: Callable[[dict], jax.Array], mode: str = "reverse", *,
                       has_aux: bool = False):
    """``theta -> (J(exp theta), dJ/dtheta)``; ``dJ/dgains = dJ/dtheta / gains``.

    ``mode="forward"`` computes the same gradient by forward mode (``jax.jacfwd``: the
    cost once, one tangent per gain), so no reverse pass is traced or compiled.
    ``has_aux``: ``cost_fn`` returns ``(J, aux)`` and so does the first output."""
    if mode not in MODES:
        raise ValueError(f"mode must be 'reverse' or 'forward', got {mode!r}")
    loss = log_cost(cost_fn)
    if mode == "reverse":
        return jax.value_and_grad(loss, has_aux=has_aux)

    def value_and_grad(theta):
        def J(th):  # the value to differentiate and, as aux, everything the cost returns
            out = loss(th)
            return (out[0] if has_aux else out), out

        grad, out = jax.jacfwd(J, has_aux=True)(theta)
        return out, grad

    return value_and_grad


def _check_first(step, theta, state, grad_gains, J, has_aux, mode, h, tolerance):
    """``tune(check=True)``: the first iterate's gradient in log gains against central
    differences, each cost from the tuning's own program."""
    flat, unravel = ravel_pytree(theta)
    g_theta = ravel_pytree(jax.tree_util.tree_map(lambda g, th: g * jnp.exp(th), grad_gains,
                                                  theta))[0]
    names = parameter_names(theta)
    fd = []
    for i, name in enumerate(names):
        values = []
        for sign in (1.0, -1.0):
            out = step(unravel(flat.at[i].add(sign * h)), state)[2]
            values.append(float(out[0] if has_aux else out))
        if not np.all(np.isfinite(values)):
            raise ValueError(f"tune(check=True): the cost is not finite at log{name} "
                             f"{'+-'[int(not np.isfinite(values[0]))]} {h:g} (J(+) = "
                             f"{values[0]}, J(-) = {values[1]}, J = {J})")
        fd.append((values[0] - values[1]) / (2 * h))
    gains = {k: np.asarray(jnp.exp(v)).tolist() for k, v in theta.items()}
    compare(J, [f"log{n}" for n in names], fd, {mode: np.asarray(g_theta)}, h, tolerance,
            who=f"tune(check=True) at gains {gains}, mode {mode!r}")


class TuneResult(eqx.Module):
    """History of a tuning run: ``costs[i] = J(gains[i])``; ``gains`` per iteration
    (dict of arrays, leading axis = iteration, initial gains first); ``grads[i]`` =
    ``dJ/dgains`` at ``gains[i]`` (every iterate, the last included); ``aux[i]``: what
    a ``has_aux`` cost returned beside ``J`` at ``gains[i]`` (leaves stacked per
    iteration; ``None`` without ``has_aux``); ``final_gains`` (lowest cost seen) and
    ``best`` (its iteration), ``wall_time`` (s, compilation included) and
    ``compile_time``."""

    costs: np.ndarray
    gains: dict
    grads: dict
    aux: object
    final_gains: dict
    best: int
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
    has_aux: bool = False,
    check: bool = False,
    check_tolerance: float = 1e-4,
    check_step: float = 1e-5,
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
    - ``has_aux``: ``cost_fn`` returns ``(J, aux)``, ``aux`` a pytree of arrays (e.g. the
      run's settling time and peak torque) recorded at every iterate
      (:attr:`TuneResult.aux`), computed by the same program as ``J``.
    - ``check``: at the first iterate, compare ``dJ/dlog(gain)`` with central differences
      of step ``check_step`` in each log gain (through the same compiled program: no
      other compilation) and raise :class:`~soro_spt.analysis.GradientMismatch`, with
      both numbers, when a relative error exceeds ``check_tolerance``
      (:func:`soro_spt.analysis.check_gradient`; docs/tuning.md, "Gradients you can
      trust"). Costs two evaluations per scalar gain.

    Every iterate, the last included, is evaluated by one compiled program (the cost
    and its gradient; the update is discarded at the last), so the run compiles once.

    **Returns:** :class:`TuneResult`.
    """
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    gains0 = _check_gains(initial_gains)
    for name, v in (("check_tolerance", check_tolerance), ("check_step", check_step)):
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
            raise ValueError(f"tune: {name} must be a positive number, got {v!r}")
    opt = optax.adam(learning_rate) if optimizer is None else optimizer
    vg = log_value_and_grad(cost_fn, mode, has_aux=has_aux)

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def step(theta, state):
        out, g = vg(theta)
        updates, state = opt.update(g, state, theta)
        grad_gains = jax.tree_util.tree_map(lambda gt, th: gt / jnp.exp(th), g, theta)
        return optax.apply_updates(theta, updates), state, out, grad_gains

    theta = jax.tree_util.tree_map(jnp.log, gains0)
    state = opt.init(theta)
    t0 = time.perf_counter()
    compile_time = 0.0
    costs, history, grads, auxes = [], [], [], []
    for i in range(int(steps) + 1):
        ti = time.perf_counter()
        try:
            new_theta, new_state, out, grad = step(theta, state)
        except TypeError as err:
            if mode == "forward" and "forward-mode" in str(err):
                raise TypeError(
                    "mode='forward' needs a cost_fn whose closed loop is simulated with "
                    "soro_spt.simulate(..., differentiation='forward') (a solve with "
                    f"diffrax's default, reverse-mode adjoint cannot be forward-"
                    f"differentiated): {err}") from None
            raise
        J = float(out[0] if has_aux else out)
        if i == 0:
            compile_time = time.perf_counter() - ti
            if check:
                _check_first(step, theta, state, grad, J, has_aux, mode, check_step,
                             check_tolerance)
        grads.append({k: np.asarray(v) for k, v in grad.items()})
        if has_aux:
            auxes.append(jax.tree_util.tree_map(np.asarray, out[1]))
        gains = {k: np.asarray(jnp.exp(v)) for k, v in theta.items()}
        costs.append(J)
        history.append(gains)
        if callback is not None:
            callback(i, J, gains)
        theta, state = new_theta, new_state  # at the last iterate: not used
    costs = np.asarray(costs)
    best = int(np.nanargmin(costs)) if np.any(np.isfinite(costs)) else 0
    return TuneResult(
        costs=costs,
        gains={k: np.stack([h[k] for h in history]) for k in history[0]},
        grads={k: np.stack([g[k] for g in grads]) for k in grads[0]},
        aux=jax.tree_util.tree_map(lambda *x: np.stack(x), *auxes) if has_aux else None,
        final_gains=history[best],
        best=best,
        wall_time=time.perf_counter() - t0,
        compile_time=compile_time,
    )
