r"""A gradient check a user can run: directional central differences against forward and
reverse mode.

The derivative of a closed-loop cost through an adaptive solver can be wrong while the
cost is right (docs/tuning.md, "Gradients you can trust"): :func:`check_gradient`
measures it. Along each direction ``d`` (by default every scalar parameter, one at a
time) it compares

    (f(p + h d) - f(p - h d)) / (2 h)     with     jvp(f, p, d)   and   grad f(p) . d,

and reports the relative error ``|AD - FD| / max(|AD|, |FD|, floor)``
(``floor = 1e-9 max(|f(p)|, 1e-300)``: a derivative of zero is compared in absolute
terms, at the differences' round-off). The differences are exact to ``O(h^2)`` and
round-off ``~1e-16 |f| / h``: at the default ``h = 1e-5`` about 1e-10 relative for a
smooth cost. Through an adaptive solver they are right only where no step is accepted
at ``p + h d`` and rejected at ``p - h d``; a mismatch is therefore worth reading
beside both numbers, which the result and the error keep.
"""

from __future__ import annotations

import typing
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

__all__ = ["GradientCheck", "GradientMismatch", "check_gradient", "compare", "parameter_names", "MODES"]

#: The modes :func:`check_gradient` can compare with the differences.
MODES = ("forward", "reverse")


class GradientMismatch(ValueError):
    """A derivative that disagrees with the central differences (:func:`check_gradient`
    with a ``tolerance``)."""


class GradientCheck(typing.NamedTuple):
    """The result of :func:`check_gradient`: ``value``, the largest ``|f(params)|``; per
    direction (and output, for a vector ``f``; names in ``directions``) the central
    differences ``differences`` and, per mode in ``derivatives``, the derivative along
    it and its relative ``errors``; ``max_error`` over every mode and direction."""

    value: float
    directions: tuple
    differences: np.ndarray
    derivatives: dict
    errors: dict
    step: float

    @property
    def max_error(self) -> float:
        return max(float(np.max(e)) for e in self.errors.values())

    def report(self) -> str:
        """One line per direction: the differences and each mode's derivative and error."""
        lines = []
        for i, name in enumerate(self.directions):
            parts = [f"{name}: differences {self.differences[i]:.10g}"]
            for mode in self.derivatives:
                parts.append(f"{mode} {self.derivatives[mode][i]:.10g} "
                             f"(rel. error {self.errors[mode][i]:.2e})")
            lines.append(", ".join(parts))
        return "\n".join(lines)


def parameter_names(params) -> list[str]:
    """One name per scalar of ``params``, in ``ravel_pytree`` order: its place in the
    pytree (``['kp']``), indexed for an array leaf (``['kp'][2]``)."""
    names = []
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        key = jax.tree_util.keystr(path)
        size = int(np.size(leaf))
        names += [key] if size == 1 else [f"{key}[{i}]" for i in range(size)]
    return names


def _directions(params, directions):
    flat, unravel = ravel_pytree(params)
    n = flat.shape[0]
    if directions is None:  # every scalar parameter, named by its place in the pytree
        return parameter_names(params), np.eye(n), unravel, flat
    d = np.asarray(directions, dtype=float)
    if d.ndim != 2 or d.shape[1] != n or d.shape[0] < 1 or not np.all(np.isfinite(d)):
        raise ValueError(f"check_gradient: directions must be a finite (k, {n}) array, one "
                         f"row per direction in the flattened parameters, got shape "
                         f"{d.shape}")
    norms = np.linalg.norm(d, axis=1)
    if np.any(norms == 0):
        raise ValueError("check_gradient: every direction must be non-zero")
    return [f"direction {i}" for i in range(d.shape[0])], d / norms[:, None], unravel, flat


def check_gradient(f: typing.Callable, params, *, modes=MODES, step: float = 1e-5,
                   directions=None, tolerance: float | None = None) -> GradientCheck:
    r"""Compare ``f``'s derivatives with central differences (module docstring).

    **Arguments:**

    - ``f``: a JAX function of ``params`` returning a scalar or a vector (each output
      checked; e.g. a closed-loop cost, or the costs over two horizons of one run), or a
      mapping ``mode -> function`` (a closed loop is simulated with
      ``differentiation="forward"`` for ``jax.jvp`` and ``"reverse"`` for ``jax.grad``,
      so a cost checked in both modes is two functions).
    - ``params``: a pytree of float arrays (e.g. ``{"kp": 5.0, "kd": 0.5}``, or log gains).
    - ``modes``: which of ``"forward"`` (``jax.jvp``) and ``"reverse"`` (``jax.grad``)
      to check.
    - ``step``: ``h``, in the units of the (flattened) parameters.
    - ``directions``: ``None`` (each scalar parameter) or a ``(k, n)`` array of
      directions in the flattened parameters (normalised here).
    - ``tolerance``: if given, raise :class:`GradientMismatch` when any relative error
      exceeds it, with the derivative, the differences and the direction.

    **Returns:** :class:`GradientCheck`.

    ``ValueError`` when ``f`` is not finite at ``params`` or at a displaced point (which
    parameter, which side, the values), or a derivative is not finite.
    """
    modes = tuple(modes)
    if isinstance(f, Mapping):
        if set(f) != set(modes) or not all(callable(v) for v in f.values()):
            raise ValueError(f"check_gradient: f as a mapping must give one function per mode "
                             f"in {modes!r}, got keys {sorted(f)!r}")
        fs = dict(f)
    elif callable(f):
        fs = {m: f for m in modes}
    else:
        raise TypeError(f"check_gradient: f must be a function or a mapping mode -> "
                        f"function, got {type(f).__name__}")
    if not modes or any(m not in MODES for m in modes):
        raise ValueError(f"check_gradient: modes must be a non-empty subset of {MODES}, "
                         f"got {modes!r}")
    try:
        h = float(step)
    except (TypeError, ValueError):
        raise ValueError(f"check_gradient: step must be a positive number, got {step!r}") from None
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"check_gradient: step must be a positive number, got {step!r}")
    if tolerance is not None and not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"check_gradient: tolerance must be a positive number or None, got "
                         f"{tolerance!r}")
    leaves = jax.tree_util.tree_leaves(params)
    if not leaves or not all(jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) for x in leaves):
        raise ValueError("check_gradient: params must be a non-empty pytree of float arrays")
    names, D, unravel, flat = _directions(params, directions)
    flat = np.asarray(flat)

    g = {m: (lambda x, fm=fm: jnp.ravel(jnp.asarray(fm(unravel(x))))) for m, fm in fs.items()}

    def reverse(x):  # the value and the Jacobian: one forward pass, a pullback per output
        y, pull = jax.vjp(g["reverse"], x)
        return y, jax.vmap(lambda c: pull(c)[0])(jnp.eye(y.shape[0], dtype=y.dtype))

    # One compiled program per mode; the differences reuse the first one's value output.
    programs = {}
    if "forward" in modes:
        programs["forward"] = jax.jit(lambda x, d: jax.jvp(g["forward"], (x,), (d,)))
    if "reverse" in modes:
        programs["reverse"] = jax.jit(reverse)

    def value(x, d):
        if "forward" in programs:
            return np.asarray(programs["forward"](x, d)[0])
        return np.asarray(programs["reverse"](x)[0])

    x0 = jnp.asarray(flat)
    f0 = value(x0, jnp.asarray(D[0]))
    outputs = [""] if f0.shape[0] == 1 else [f"f[{j}] " for j in range(f0.shape[0])]
    if not np.all(np.isfinite(f0)):
        raise ValueError(f"check_gradient: f is not finite at params (f = {f0.tolist()}): "
                         f"nothing to differentiate")
    fd = np.empty((len(names), f0.shape[0]))
    for i, (name, d) in enumerate(zip(names, D)):
        up, dn = value(x0 + h * d, jnp.asarray(d)), value(x0 - h * d, jnp.asarray(d))
        for side, v in (("+", up), ("-", dn)):
            if not np.all(np.isfinite(v)):
                raise ValueError(f"check_gradient: f is not finite at params {side} {h:g} "
                                 f"along {name} (f({side}) = {v.tolist()}, f = {f0.tolist()}): "
                                 f"take a smaller step or a point inside the domain")
        fd[i] = (up - dn) / (2 * h)
    derivatives = {}
    if "forward" in programs:
        derivatives["forward"] = np.stack([np.asarray(programs["forward"](x0, jnp.asarray(d))[1])
                                           for d in D])
    if "reverse" in programs:
        derivatives["reverse"] = D @ np.asarray(programs["reverse"](x0)[1]).T
    labels = [f"{o}along {n}" if o else n for n in names for o in outputs]
    return compare(float(np.max(np.abs(f0))), labels, fd.ravel(),
                   {m: a.ravel() for m, a in derivatives.items()}, h, tolerance)


def compare(value, directions, differences, derivatives: dict, step, tolerance=None,
            who: str = "check_gradient") -> GradientCheck:
    """The :class:`GradientCheck` of derivatives (``{mode: (k,)}``) against central
    differences ``(k,)`` along the named ``directions``, raising
    :class:`GradientMismatch` (from ``who``) above ``tolerance``; ``ValueError`` for a
    derivative that is not finite."""
    fd = np.asarray(differences, float)
    floor = 1e-9 * max(abs(value), 1e-300)
    errors = {}
    for mode, ad in derivatives.items():
        ad = np.asarray(ad, float)
        bad = [n for n, a in zip(directions, ad) if not np.isfinite(a)]
        if bad:
            raise ValueError(f"{who}: the {mode}-mode derivative is not finite along "
                             f"{', '.join(bad)} (differences {fd.tolist()})")
        errors[mode] = np.abs(ad - fd) / np.maximum(np.maximum(np.abs(ad), np.abs(fd)), floor)
    out = GradientCheck(value=float(value), directions=tuple(directions), differences=fd,
                        derivatives={m: np.asarray(a, float) for m, a in derivatives.items()},
                        errors=errors, step=float(step))
    if tolerance is not None and out.max_error > tolerance:
        mode = max(errors, key=lambda m: float(np.max(errors[m])))
        i = int(np.argmax(errors[mode]))
        raise GradientMismatch(
            f"{who}: the {mode}-mode derivative along {out.directions[i]} is "
            f"{out.derivatives[mode][i]:.10g}, central differences (h = {step:g}) give "
            f"{fd[i]:.10g}: relative error {errors[mode][i]:.2e} > {tolerance:g}\n"
            f"{out.report()}")
    return out
