r"""Regulation with few bounded actuators, in the actuators' own coordinates.

With actuators of scales ``c_k`` (``-1`` for a tendon, ``+area`` for a chamber;
:mod:`soro_spt.actuation`) the collocated outputs are ``y_k = sign(c_k) l_k(q)`` (m):
the generalised force of efforts ``a`` is ``B(q) a = sum_k |c_k| (dy_k/dq)^T a_k``, so
``qd^T B a = sum_k |c_k| yd_k a_k`` (the efforts and the output rates are power
conjugate). The laws here (Pustina et al., IEEE T-RO 2024, regulation in collocated
actuation coordinates with constant potential compensation):

    a = clip(a* - Kp (y - y*) - Ki int (y - y*) dt - Kd yd, lower, upper),

``y* = y(q*)``, and ``a*`` the admissible efforts that best hold the target ``q*`` in
equilibrium on the controller's model (:func:`~soro_spt.actuation.efforts_for_shape`,
re-solved at every slow sample, so a two-rate law: statics at the slow rate, PID at the
fast rate). ``Kp``, ``Ki``, ``Kd`` (scalars or ``(m,)``, ``>= 0``) are in efforts per m,
per m s and per m/s (N/m for tendons, Pa/m for chambers).

**Lyapunov argument** (:class:`EnergyShaping`, ``Ki = 0``). If the target is statically
feasible (``s(q*, 0) + B(q*) a* = 0`` with ``a*`` inside the bounds) and the efforts are
not clipped, then along the continuous-time loop on the exact model

    V = T(q, qd) + U(q) - sum_k |c_k| a*_k y_k + 1/2 sum_k |c_k| Kp_k (y_k - y*_k)^2

(``T`` kinetic, ``U`` elastic, gravity and tip-load potential) has
``dV/dt = -qd^T (Y + D) qd - sum_k |c_k| Kd_k yd_k^2 <= 0``; ``q*`` is a critical point of
the shaped potential, and where its Hessian there is positive definite (the elastic
stiffness in the directions no actuator reaches: the zero dynamics are stable) it is a
strict minimum, so ``q*`` is locally asymptotically stable (LaSalle: the viscous damping
``Y`` is positive definite on every strain rate). What breaks the argument: a target no
admissible effort holds (``efforts_for_shape``'s residual is not zero), clipping (a
tension that would have to push), the zero-order hold (efforts held over ``h_f``), and
model error (``a*`` from the wrong model; the integral action of :class:`ActuatorPID`
removes the steady error in ``y``, not in the unactuated directions).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..arm import as_float_array, concrete
from ..actuation.inverse_statics import holding_efforts
from ..energies import potential_energy
from .protocol import Controller

__all__ = ["ActuatorPID", "EnergyShaping", "ActuatorHeld"]


class ActuatorHeld(eqx.Module):
    """What the actuator laws hold: the feedforward ``a*`` (m,) and ``y*`` (m,) of the last
    slow sample, the integral of ``y - y*`` (m,), the last sample time, and the efforts
    written at the last fast sample (m,)."""

    feedforward: jax.Array
    target_output: jax.Array
    integral: jax.Array
    time: jax.Array
    efforts: jax.Array


def _check_gain(owner, name, value):
    v = concrete(value)
    if value.ndim > 1:
        raise ValueError(f"{owner}.{name} must be a scalar or (m,), one gain per actuator, got "
                         f"shape {value.shape}")
    if v is not None and not (np.all(np.isfinite(v)) and np.all(v >= 0)):
        raise ValueError(f"{owner}.{name} must be finite and >= 0, got {v.tolist()}")


def target_efforts(arm, actuation, q_target):
    """``(a*, y*)``: the admissible efforts that best hold ``q_target`` on ``arm``
    (weighted by ``1/K``, :func:`~soro_spt.actuation.efforts_for_shape`) and the collocated
    outputs there."""
    a = holding_efforts(arm, actuation, q_target).efforts
    return a, _signs(actuation) * actuation.lengths(arm, q_target)


def _signs(actuation):
    return jnp.sign(jnp.stack([act.scale() for act in actuation.actuators]))


def _scales(actuation):
    return jnp.abs(jnp.stack([act.scale() for act in actuation.actuators]))


class ActuatorPID(Controller):
    r"""Collocated PID on the actuators' lengths with feedforward from inverse statics
    (module docstring). Commands the efforts of ``terms.actuation``.

    Integral action is conditional: an actuator's integral stops while its command is
    clipped and its error would push it further out (anti-windup).
    """

    kp: jax.Array = eqx.field(converter=as_float_array)
    kd: jax.Array = eqx.field(converter=as_float_array)
    ki: jax.Array = eqx.field(converter=as_float_array, default=0.0)

    commands = "efforts"
    has_slow_layer = True

    def __check_init__(self):
        for name in ("kp", "kd", "ki"):
            _check_gain(type(self).__name__, name, getattr(self, name))

    def check(self, arm) -> None:
        return None

    def check_actuation(self, actuation) -> None:
        """``ValueError`` unless the gains fit ``actuation``'s ``m`` efforts."""
        for name in ("kp", "kd", "ki"):
            g = getattr(self, name)
            if g.ndim == 1 and g.shape[0] != actuation.size:
                raise ValueError(f"{type(self).__name__}.{name} has {g.shape[0]} gains, the "
                                 f"actuation {actuation.size} efforts")

    def _outputs(self, terms):
        act = terms.actuation
        lengths, B = terms.actuator_paths()
        y = _signs(act) * lengths
        yd = (B.T @ terms.qd) / _scales(act)
        return y, yd

    def _command(self, terms, held, integral):
        y, yd = self._outputs(terms)
        e = y - held.target_output
        return held.feedforward - self.kp * e - self.ki * integral - self.kd * yd

    def init(self, terms, t, q, qd, ref):
        m = terms.actuation.size
        z = jnp.zeros((m,), q.dtype)
        return ActuatorHeld(z, z, z, jnp.asarray(t, q.dtype), z)

    def sample_slow(self, terms, t, q, qd, ref, held):
        a, y = target_efforts(terms.arm, terms.actuation, ref[0])
        return eqx.tree_at(lambda h: (h.feedforward, h.target_output), held, (a, y))

    def sample_fast(self, terms, t, q, qd, ref, held):
        act = terms.actuation
        y, _ = self._outputs(terms)
        e = y - held.target_output
        dt = jnp.asarray(t, q.dtype) - held.time
        trial = self._command(terms, held, held.integral)
        # a positive e lowers the command: stop integrating it at the lower bound, and a
        # negative one at the upper bound
        stuck = ((trial <= act.lower) & (e > 0)) | ((trial >= act.upper) & (e < 0))
        integral = held.integral + jnp.where(stuck, 0.0, e * dt)
        held = eqx.tree_at(lambda h: (h.integral, h.time), held,
                           (integral, jnp.asarray(t, q.dtype)))
        return eqx.tree_at(lambda h: h.efforts, held, self._command(terms, held, integral))

    def held_torque(self, terms, q, qd, held):
        return held.efforts

    def torque(self, terms, q, qd, held):
        return self._command(terms, held, held.integral)


class EnergyShaping(ActuatorPID):
    r"""The collocated PD with constant potential compensation (``Ki = 0``) whose energy
    ``V`` (module docstring) is recorded at every sample as ``records["V"]``: it does not
    increase along the loop where the argument's assumptions hold."""

    def __init__(self, kp, kd):
        self.kp, self.kd, self.ki = as_float_array(kp), as_float_array(kd), as_float_array(0.0)

    def energy(self, terms, held):
        """``V`` at the state of ``terms`` (J)."""
        act = terms.actuation
        y, _ = self._outputs(terms)
        c = _scales(act)
        e = y - held.target_output
        kinetic = 0.5 * terms.qd @ terms.mass_matrix() @ terms.qd
        return (kinetic + potential_energy(terms.arm, terms.q) - jnp.sum(c * held.feedforward * y)
                + 0.5 * jnp.sum(c * self.kp * e * e))

    def diagnostics(self, terms, q, qd, ref, held) -> dict:
        return dict(V=self.energy(terms, held))
