r"""Inertia-shaped gains: the model terms they are shaped from, and the checks of their
design parameters (:meth:`~soro_spt.control.robust.RobustStrainRegulator.shaped`,
:meth:`~soro_spt.control.scheduled.ScheduledStrainRegulator.shaped`;
docs/controllers.md)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..arm import Arm, as_float_array
from ..dynamics import mass_matrix
from ..terms import ModelTerms
from .gains import check_gain

__all__ = ["parallel_sum", "shaping_terms", "check_design"]


def parallel_sum(A, B):
    """``(A^{-1} + B^{-1})^{-1} = A (A + B)^{-1} B`` of SPD matrices (symmetrised): SPD and
    below both ``A`` and ``B`` in the Loewner order."""
    P = A @ jnp.linalg.solve(A + B, B)
    return 0.5 * (P + P.T)


def _abs_symmetric(A):
    """``|A| = V |Lambda| V^T`` of the symmetric part of ``A``."""
    lam, V = jnp.linalg.eigh(0.5 * (A + A.T))
    return (V * jnp.abs(lam)) @ V.T


def check_design(**values):
    """``ValueError`` unless each design parameter is a scalar, and, when concrete,
    finite and in range (``omega > 0``: ``Kp`` positive definite; ``zeta``,
    ``gravity_margin >= 0``: damping and stiffness not lowered)."""
    for name, value in values.items():
        v = as_float_array(value)
        if v.shape != ():
            raise ValueError(f"RobustStrainRegulator.shaped: {name} must be a scalar, "
                             f"got shape {v.shape}")
        check_gain("RobustStrainRegulator.shaped", name, v, semidefinite=name != "omega")


@eqx.filter_jit
def shaping_terms(model: Arm, q_d, q_from=None):
    """``(M, |dG_m/dq (q^d)|)`` of :meth:`RobustStrainRegulator.shaped`: ``M = M_m(q^d)``,
    or ``2 (M_m(q_from)^{-1} + M_m(q^d)^{-1})^{-1}`` with ``q_from``. One compiled program
    (evaluated op by op, the first call spends seconds compiling each operation)."""
    M = mass_matrix(model, q_d)
    if q_from is not None:
        M = 2.0 * parallel_sum(mass_matrix(model, q_from), M)
    dG = jax.jacfwd(lambda q: ModelTerms(model, q, None).gravity_and_tip())(q_d)
    return M, _abs_symmetric(dG)
