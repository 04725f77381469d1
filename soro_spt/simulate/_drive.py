r"""What the controller's output drives: a generalised force on every strain, or the
efforts of an arm's actuators.

A drive says what the written command becomes (``limit``: saturation, or the clip to
the actuators' bounds), what generalised force it applies to the plant at a state
(``force``), and what the run records about the limit (``records``).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..actuation import Actuation

__all__ = ["ForceDrive", "ActuatorDrive"]


class ForceDrive(eqx.Module):
    """The command is the generalised force ``u`` (6N,), saturated at ``u_max``
    (``None``: no limit)."""

    u_max: jax.Array | None

    def limit(self, u):
        return u if self.u_max is None else jnp.clip(u, -self.u_max, self.u_max)

    def force(self, arm, q, u):
        return u

    def records(self, command, u) -> dict:
        return {}


class ActuatorDrive(eqx.Module):
    """The command is the efforts ``a`` (m,) of the plant's ``actuation``, clipped to its
    bounds; the plant feels ``B(q) a`` at its current shape."""

    actuation: Actuation

    def limit(self, a):
        return self.actuation.clip(a)

    def force(self, arm, q, a):
        return self.actuation.forces(arm, q, a)

    def records(self, command, a) -> dict:
        """How many efforts the bounds clipped at this sample, and by how much (largest)."""
        excess = jnp.abs(command - a)
        return dict(clipped_efforts=jnp.sum(excess > 0).astype(a.dtype), clip=jnp.max(excess))
