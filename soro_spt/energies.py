r"""Energies of the PCS arm (J): kinetic ``T = 1/2 qd^T M(q) qd``, and the elastic,
gravity/buoyancy and tip-load potential. Along any motion
``dE/dt = qd^T (u - Y qd - D qd)`` (``tests/test_energy.py``)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from . import pointwise as pw
from .arm import Arm, rest_strain
from .dynamics import mass_matrix, point_weights
from .kinematics import chain, check_strain, local_kinematics

__all__ = ["potential_energy", "kinetic_energy", "energy"]


@eqx.filter_jit
def potential_energy(arm: Arm, q) -> jax.Array:
    """Elastic + gravity/buoyancy + tip-load potential energy (J)."""
    q = check_strain(arm, q)
    local = local_kinematics(arm, q)
    frames = chain(local)
    dq = q - rest_strain(arm)
    elastic = 0.5 * jnp.sum(arm.stiffness * dq * dq)
    # Gauss-point positions in the base frame, (N, 3, K).
    p = frames.pG + pw.matvec(frames.RG, local.p[..., :-1])
    gravity = -arm.net_weight_density * jnp.sum(point_weights(arm) * pw.dot(p, arm.gravity_base[:, None]))
    tip = -arm.tip_force @ frames.tip[1][:, 0]
    return elastic + gravity + tip


@eqx.filter_jit
def kinetic_energy(arm: Arm, q, qd) -> jax.Array:
    """``T = 1/2 qd^T M(q) qd`` (J)."""
    qd = check_strain(arm, qd, "qd")
    return 0.5 * qd @ mass_matrix(arm, q) @ qd


@eqx.filter_jit
def energy(arm: Arm, q, qd) -> jax.Array:
    """Total energy ``T + V_elastic + V_g + V_tip`` (J); ``dE/dt = qd^T (u - Y qd - D qd)``."""
    return kinetic_energy(arm, q, qd) + potential_energy(arm, q)
