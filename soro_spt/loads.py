r"""The static load of an equilibrium problem, scaled by the continuation parameter.

``s_lambda(q, 0) + lambda u(q)``: the arm's weight, buoyancy and tip load (scaled by
``lambda`` through ``arm.gravity`` and ``arm.tip_force``), a constant generalised force
``u`` and, with an actuation, the force ``B(q) a`` of constant efforts ``a``, which
depends on the shape (:mod:`soro_spt.actuation`). :func:`soro_spt.equilibrium` solves
``static_force = 0``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .arm import Arm
from .dynamics import noncontrol_forces

__all__ = ["StaticLoad", "scaled_arm", "static_force", "checked_load"]


def scaled_arm(arm: Arm, lam):
    """``arm`` with gravity (hence weight and buoyancy) and the tip load scaled by ``lam``."""
    return eqx.tree_at(lambda a: (a.gravity, a.tip_force), arm,
                       (lam * arm.gravity, lam * arm.tip_force))


class StaticLoad(eqx.Module):
    """A constant generalised force ``u`` (6N,) plus, with an ``actuation`` (anything with
    ``forces(arm, q, a)``, e.g. :class:`~soro_spt.actuation.Actuation`), the force
    ``B(q) a`` of constant ``efforts`` ``a``."""

    u: jax.Array
    actuation: object = None
    efforts: jax.Array | None = None

    def force(self, arm: Arm, q) -> jax.Array:
        if self.actuation is None:
            return self.u
        return self.u + self.actuation.forces(arm, q, self.efforts)


def static_force(arm: Arm, load: StaticLoad, lam, q) -> jax.Array:
    """``s_lambda(q, 0) + lambda (u + B(q) a)`` (6N,)."""
    return noncontrol_forces(scaled_arm(arm, lam), q, jnp.zeros_like(q)) + lam * load.force(arm, q)


def checked_load(arm: Arm, u, actuation, efforts, who: str) -> StaticLoad:
    """The :class:`StaticLoad` of ``who``'s arguments: ``actuation`` and ``efforts`` both or
    neither, the actuation fitting ``arm`` and ``efforts`` of its size (``ValueError``
    naming the argument otherwise). The actuation is duck-typed: :mod:`soro_spt.actuation`
    sits above this module."""
    if (actuation is None) != (efforts is None):
        given = "actuation" if efforts is None else "efforts"
        raise ValueError(f"{who} takes actuation and efforts together, got {given} only")
    if actuation is None:
        return StaticLoad(u)
    if not all(callable(getattr(actuation, k, None)) for k in ("forces", "check", "check_efforts")):
        raise ValueError(f"actuation must be a soro_spt.actuation.Actuation, got "
                         f"{type(actuation).__name__}")
    actuation.check(arm)
    efforts = actuation.check_efforts(efforts, "efforts")
    return StaticLoad(u, actuation, efforts.astype(jnp.result_type(float)))
