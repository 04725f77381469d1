r"""An arm's actuators: ``m`` efforts ``a`` (tensions, pressures) and their bounds.

The generalised force of efforts ``a`` (m,) at the strain ``q`` (6N,) is

    u = B(q) a,   B(q)[:, k] = c_k (dl_k/dq)^T,

``l_k`` the length of actuator ``k``'s path and ``c_k`` its scale (``-1`` for a
tendon, ``+area`` for a chamber; :mod:`soro_spt.actuation.actuators`). Efforts are
bounded per actuator, ``lower <= a <= upper`` (default ``[0, inf)``: tendons only
pull, chambers only inflate).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..arm import Arm, concrete
from ..kinematics import check_strain
from .actuators import RoutedPath
from .routing import path_lengths_and_gradients, span_mask

__all__ = ["Actuation"]


def _bound(name, value, m, default):
    if value is None:
        return jnp.full((m,), default, jnp.result_type(float))
    v = jnp.asarray(value, jnp.result_type(float))
    if v.shape == ():
        v = jnp.full((m,), v)
    if v.shape != (m,):
        raise ValueError(f"Actuation.{name} must be a scalar or have shape ({m},), one bound per "
                         f"actuator, got shape {v.shape}")
    c = concrete(v)
    if c is not None and np.any(np.isnan(c)):
        raise ValueError(f"Actuation.{name} must not be NaN, got {c.tolist()}")
    return v


class Actuation(eqx.Module):
    r"""The arm's actuators, ``m = len(actuators)`` efforts (module docstring).

    - ``actuators``: a sequence of :class:`~soro_spt.actuation.Tendon` and
      :class:`~soro_spt.actuation.Chamber`.
    - ``lower``, ``upper``: scalars or ``(m,)``, the effort bounds (N for tensions, Pa for
      pressures); default ``0`` and ``inf``.
    """

    actuators: tuple
    lower: jax.Array
    upper: jax.Array

    def __init__(self, actuators, *, lower=None, upper=None):
        actuators = tuple(actuators)
        if not actuators:
            raise ValueError("Actuation.actuators must hold at least one Tendon or Chamber, got none")
        for k, act in enumerate(actuators):
            if not isinstance(act, RoutedPath):
                raise ValueError(f"Actuation.actuators[{k}] must be a Tendon or a Chamber, got "
                                 f"{type(act).__name__}")
        m = len(actuators)
        self.actuators = actuators
        self.lower = _bound("lower", lower, m, 0.0)
        self.upper = _bound("upper", upper, m, np.inf)
        lo, hi = concrete(self.lower), concrete(self.upper)
        if lo is not None and hi is not None and np.any(lo > hi):
            k = int(np.argmax(lo > hi))
            raise ValueError(f"Actuation.lower must be <= upper for every actuator, got lower[{k}]="
                             f"{lo[k]:g} > upper[{k}]={hi[k]:g}")

    @property
    def size(self) -> int:
        """``m``, the number of efforts."""
        return len(self.actuators)

    @property
    def names(self) -> tuple[str, ...]:
        """``"tension 0"``, ``"pressure 1"``, ...: what each effort is."""
        return tuple(f"{a.effort_name} {k}" for k, a in enumerate(self.actuators))

    def check(self, arm: Arm) -> None:
        """``ValueError`` unless every actuator's span fits ``arm``."""
        for act in self.actuators:
            act.span(arm.num_pieces)

    def check_efforts(self, a, name: str = "efforts") -> jax.Array:
        """``a`` as an ``(m,)`` float array; ``ValueError`` naming ``name`` otherwise."""
        a = jnp.asarray(a)
        if a.shape != (self.size,):
            raise ValueError(f"{name} must have shape ({self.size},), one effort per actuator, "
                             f"got shape {a.shape}")
        c = concrete(a)
        if c is not None and not np.all(np.isfinite(c)):
            raise ValueError(f"{name} must be finite, got {c.tolist()}")
        return a.astype(jnp.result_type(float))

    def _paths(self, arm: Arm):
        N = arm.num_pieces
        offsets = jnp.stack([a.piece_offsets(N) for a in self.actuators])
        mask = np.stack([span_mask(N, *a.span(N)) for a in self.actuators])
        scale = jnp.stack([a.scale() for a in self.actuators])
        return offsets, jnp.asarray(mask, offsets.dtype), scale

    def lengths_and_matrix(self, arm: Arm, q):
        """``(l(q) (m,), B(q) (6N, m))`` from one evaluation of the paths."""
        offsets, mask, scale = self._paths(arm)
        lengths, grad = path_lengths_and_gradients(arm, q, offsets, mask, self._constant)
        return lengths, grad.T * scale[None, :]

    @property
    def _constant(self) -> bool:
        """Every offset constant within each piece (static, from the shapes)."""
        return all(a.offset.ndim < 3 for a in self.actuators)

    def lengths(self, arm: Arm, q) -> jax.Array:
        """The actuators' path lengths ``l(q)`` (m,), in m."""
        return self.lengths_and_matrix(arm, check_strain(arm, q))[0]

    def matrix(self, arm: Arm, q) -> jax.Array:
        """``B(q)`` (6N, m): the generalised force of unit efforts."""
        return self.lengths_and_matrix(arm, check_strain(arm, q))[1]

    def forces(self, arm: Arm, q, a) -> jax.Array:
        """``u = B(q) a`` (6N,)."""
        return self.matrix(arm, q) @ a

    def clip(self, a) -> jax.Array:
        """``a`` clipped to ``[lower, upper]``."""
        return jnp.clip(a, self.lower, self.upper)

    def potential(self, arm: Arm, q, a) -> jax.Array:
        """``-sum_k c_k a_k l_k(q)``: with constant efforts, ``u = -dW/dq``, so
        ``KE + PE + W`` is conserved without dissipation (tendons: ``+sum T_k l_k``)."""
        offsets, mask, scale = self._paths(arm)
        lengths, _ = path_lengths_and_gradients(arm, check_strain(arm, q), offsets, mask,
                                                self._constant)
        return -jnp.sum(scale * a * lengths)
