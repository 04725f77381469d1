r"""The single-layer PD baseline with compensation (Molu, Chen, Sedal 2023).

    u = -Kp (q - q^d) - Kd (qd - qd^d) + K (q^d - q*) - Q_g(q) - Q_tip(q)

(gravity, buoyancy, tip load and the elastic force at the target compensated from the
controller's model). For a set point, ``V = 1/2 e_dot^T M e_dot + 1/2 e^T (Kp + K) e``
is a Lyapunov function: ``dV/dt = -qd^T (Y + Kd + D) qd`` (docs/controllers.md).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..arm import Arm, as_float_array, rest_strain
from ..terms import ModelTerms
from .gains import apply_gain, check_gain, check_gain_dim, quadratic
from .protocol import LinearFeedback
from .references import tracking_errors

__all__ = ["PDController", "gravity_and_tip"]


def gravity_and_tip(arm: Arm, q):
    """``Q_g(q) + Q_tip(q) = s(q, 0) + K (q - q*)`` (gravity, buoyancy and tip load)."""
    return ModelTerms(arm, q, None).gravity_and_tip()


class PDController(LinearFeedback):
    r"""Single-layer PD with compensation (module docstring). Gains: scalar, ``(6N,)``
    or ``(6N, 6N)``, SPD. It holds the sampled reference ``(q^d, qd^d)``; the law is
    re-formed at the current state between samples (``hold="acceleration"``) or held
    (``hold="torque"``)."""

    kp: jax.Array = eqx.field(converter=as_float_array)
    kd: jax.Array = eqx.field(converter=as_float_array)

    def __check_init__(self):
        check_gain("PDController", "kp", self.kp)
        check_gain("PDController", "kd", self.kd)

    def check(self, arm: Arm) -> None:
        check_gain_dim("PDController", "kp", self.kp, arm.dof)
        check_gain_dim("PDController", "kd", self.kd, arm.dof)

    check_arm = check

    def law(self, terms, q, qd, ref):
        """``u`` for the reference sample ``ref`` at the state of ``terms``."""
        e, e_dot, _ = tracking_errors(q, qd, ref)
        arm = terms.arm
        return (-apply_gain(self.kp, e) - apply_gain(self.kd, e_dot)
                + arm.stiffness * (ref[0] - rest_strain(arm)) - terms.gravity_and_tip())

    def control(self, arm: Arm, q, qd, ref):
        """The law with ``arm`` as the model, at ``(q, qd)``."""
        return self.law(ModelTerms(arm, q, qd), q, qd, ref)

    def lyapunov(self, arm: Arm, M, q, qd, ref):
        """``V = 1/2 e_dot^T M e_dot + 1/2 e^T (Kp + K) e``."""
        e, e_dot, _ = tracking_errors(q, qd, ref)
        return 0.5 * e_dot @ M @ e_dot + 0.5 * (quadratic(self.kp, e) + e @ (arm.stiffness * e))

    # -- the sampled-controller protocol (soro_spt.control.protocol)
    def init(self, terms, t, q, qd, ref):
        return ref

    def sample_fast(self, terms, t, q, qd, ref, held):
        return ref

    def torque(self, terms, q, qd, held):
        return self.law(terms, q, qd, held)

    def feedback_gains(self, terms):
        eye = jnp.eye(terms.arm.dof, dtype=terms.q.dtype)
        return apply_gain(self.kp, eye), apply_gain(self.kd, eye)

    def diagnostics(self, terms, q, qd, ref, held) -> dict:
        return dict(Sigma=self.lyapunov(terms.arm, terms.mass_matrix(), q, qd, ref))
