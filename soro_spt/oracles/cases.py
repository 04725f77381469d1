r"""Reference cases shared by the validation experiment and the tests: a bent moving
state and the small-load cantilever with its closed forms."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..arm import Arm, dcm_arm

__all__ = ["bent_state", "cantilever_arm", "timoshenko", "pcs_prediction"]


def bent_state(arm: Arm, bend: float, seed: int = 0):
    """A bent, sheared, moving state: every piece turns by ``bend`` rad about a random axis.

    Strain ``k = bend u / l`` (``|u| = 1`` random), ``e = [1, 0, 0] + U(-0.1, 0.1)^3``,
    ``qd ~ N(0, 0.5^2)`` (rad/(m s) and 1/s).
    """
    rng = np.random.default_rng(seed)
    N = arm.num_pieces
    u = rng.normal(size=(N, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    k = bend * u / np.asarray(arm.lengths)[:, None]
    e = np.array([1.0, 0.0, 0.0]) + rng.uniform(-0.1, 0.1, size=(N, 3))
    q = np.concatenate([k, e], 1).reshape(-1)
    qd = 0.5 * rng.normal(size=6 * N)
    return jnp.asarray(q), jnp.asarray(qd)


def cantilever_arm(num_pieces, length=2.0, force=1e-3):
    """``dcm`` material, gravity off, ``length`` split into equal pieces, tip load ``force`` along +y."""
    return dcm_arm(num_pieces, piece_length=length / num_pieces, tip_force=(0.0, force, 0.0))


def timoshenko(arm):
    """Linear Timoshenko tip deflection ``F L^3/(3 E J) + F L/(G A)`` (no shear correction)."""
    F, L = float(arm.tip_force[1]), float(arm.length)
    EJ = float(arm.young * arm.second_moment)
    GA = float(arm.shear_modulus * arm.area)
    return F * L**3 / (3 * EJ) + F * L / GA


def pcs_prediction(arm):
    """Linear PCS deflection: midpoint-rule bending ``F/(EJ) (L^3/3 - L^3/(12 N^2))`` + exact shear."""
    F, L, N = float(arm.tip_force[1]), float(arm.length), arm.num_pieces
    EJ = float(arm.young * arm.second_moment)
    GA = float(arm.shear_modulus * arm.area)
    return F / EJ * (L**3 / 3 - L**3 / (12 * N**2)) + F * L / GA
