r"""References: callables ``t -> (q^d, qd^d, qdd^d)``, each of shape ``(6N,)``.

:class:`SetPoint` (constant) and :class:`Trajectory` (``q^d(t)`` with its
derivatives by forward-mode AD); :func:`check_reference` validates any callable.
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from ..arm import Arm, as_float_array

__all__ = ["SetPoint", "Trajectory", "check_reference", "tracking_errors"]


class SetPoint(eqx.Module):
    """Constant reference ``q^d`` (``qd^d = qdd^d = 0``); ``q`` has shape ``(6N,)``."""

    q: jax.Array = eqx.field(converter=as_float_array)

    def __check_init__(self):
        if self.q.ndim != 1 or self.q.shape[0] % 6 or self.q.shape[0] == 0:
            raise ValueError(f"SetPoint.q must have shape (6N,) (six strains per piece), got "
                             f"shape {self.q.shape}")

    @classmethod
    def uniform(cls, num_pieces: int, strain) -> "SetPoint":
        """The same 6-strain ``[kx, ky, kz, ex, ey, ez]`` on every piece."""
        strain = as_float_array(strain)
        if strain.shape != (6,):
            raise ValueError(f"SetPoint.uniform: strain must have shape (6,), got {strain.shape}")
        return cls(jnp.tile(strain, num_pieces))

    @classmethod
    def from_efforts(cls, arm: Arm, actuation, efforts, **equilibrium_options) -> "SetPoint":
        """The equilibrium of constant ``efforts`` of ``actuation`` on ``arm``: a target the
        actuators can hold (:func:`~soro_spt.equilibrium`; options passed on)."""
        from ..statics import equilibrium

        return cls(equilibrium(arm, actuation=actuation, efforts=efforts, **equilibrium_options))

    @classmethod
    def from_tip(cls, arm: Arm, actuation, tip, *, tol: float = 1e-6, **options) -> "SetPoint":
        """The equilibrium of the admissible efforts that put the tip at ``tip`` (3,), base
        frame (:func:`~soro_spt.actuation.efforts_for_tip`; options passed on).
        ``ValueError`` when the tip reached misses ``tip`` by more than ``tol`` (m): the
        target is out of the actuators' reach; the message gives the distance reached."""
        from ..actuation import efforts_for_tip

        found = efforts_for_tip(arm, actuation, tip, **options)
        if not found.tip_error <= tol:
            raise ValueError(f"tip must be reachable by the actuation's admissible efforts: the "
                             f"closest tip found is {found.tip_error:.3e} m from "
                             f"{jnp.asarray(tip).tolist()} (tol={tol:g} m)")
        return cls(found.q)

    def __call__(self, t):
        z = jnp.zeros_like(self.q)
        return self.q, z, z


class Trajectory(eqx.Module):
    """Time-varying reference from ``position: t -> q^d(t)`` (shape ``(6N,)``).

    ``qd^d`` and ``qdd^d`` are forward-mode derivatives of ``position``. Pass an
    ``eqx.Module`` as ``position`` if its parameters should be differentiable leaves.
    """

    position: Callable

    def __call__(self, t):
        t = jnp.asarray(t, jnp.result_type(float))

        def first(t):
            return jax.jvp(self.position, (t,), (jnp.ones_like(t),))

        (q, qd), (_, qdd) = jax.jvp(first, (t,), (jnp.ones_like(t),))
        return q, qd, qdd


def check_reference(arm: Arm, reference) -> None:
    """``ValueError`` unless ``reference(t)`` returns three ``(6N,)`` arrays."""
    if not callable(reference):
        raise ValueError(f"reference must be callable t -> (q_d, qd_d, qdd_d) (e.g. SetPoint), "
                         f"got {type(reference).__name__}")
    try:
        out = jax.eval_shape(reference, jnp.zeros((), jnp.result_type(float)))
    except Exception as err:  # pragma: no cover - depends on the user's function
        raise ValueError(f"reference(t) failed for a scalar t: {err}") from err
    shapes = [getattr(o, "shape", None) for o in out] if isinstance(out, tuple) else None
    if shapes is None or len(shapes) != 3 or any(s != (arm.dof,) for s in shapes):
        raise ValueError(f"reference(t) must return (q_d, qd_d, qdd_d), each of shape "
                         f"({arm.dof},) for a {arm.num_pieces}-piece arm, got "
                         f"{shapes if shapes is not None else out}")


def tracking_errors(q, qd, ref):
    """``(e, e_dot, qdd^d) = (q - q^d, qd - qd^d, qdd^d)`` for ``ref = (q^d, qd^d, qdd^d)``."""
    q_d, qd_d, qdd_d = ref
    return q - q_d, qd - qd_d, qdd_d
