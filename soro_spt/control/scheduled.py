r"""The robust regulator along a path: the set point approached over a ramp, the
stiffness gain scheduled on the path's inertia.

:class:`~soro_spt.control.robust.RobustStrainRegulator` shapes a constant
``Kp = omega^2 M_m(q^d) + c |dG_m/dq|`` at the set point, so its bandwidth
``sqrt(eig(M(q)^{-1} Kp))`` is ``omega`` at the target only. On a long, strongly bent
arm (the paper's experiment 2) the straight rod's inertia is far smaller than the set
point's in some directions, and a torque held for 10 ms cannot stabilise the bandwidth
that gives there. This law keeps everything of the robust regulator (two rates, the
plant's elastic and viscous forces uncancelled, the static feedforward, integral action)
and changes two things for ``t < t_0 + T``:

- it regulates towards the path ``r(t) = q_0 + s((t - t_0) / T) (q^d - q_0)`` from the
  strains ``q_0`` of its first sample (``s`` the quintic smoothstep: ``r``, ``r'``,
  ``r''`` continuous, ``r' = 0`` at both ends) instead of the set point;
- its stiffness gain is re-shaped at every sample on the path's inertia,
  ``Kp(t) = omega^2 M_m(r(t)) + c |dG_m/dq (q^d)|``, so the bandwidth is ``omega`` where
  the arm is meant to be (the held torque depends on the reference, not on the measured
  inertia).

From ``t_0 + T`` on, ``r = q^d`` and ``Kp(t) = Kp``: the law is the robust regulator
with its gains at the set point, and its Lyapunov argument holds from the state the ramp
leaves (docs/controllers.md, "The robust regulator along a path").
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp

from ..arm import Arm, as_float_array, concrete
from ..dynamics import mass_matrix
from ..partition import Partition
from .robust import RobustHeld, RobustStrainRegulator
from .shaping import check_design, shaping_terms

__all__ = ["ScheduledStrainRegulator", "ScheduledHeld", "smoothstep"]


def smoothstep(x):
    """The quintic ``s(x) = 10 x^3 - 15 x^4 + 6 x^5`` on ``[0, 1]`` (constant outside)
    and its first two derivatives: ``(s, s', s'')``, ``s'`` and ``s''`` zero at both ends."""
    x = jnp.clip(x, 0.0, 1.0)
    return (x**3 * (10.0 - 15.0 * x + 6.0 * x**2), 30.0 * x**2 * (1.0 - x) ** 2,
            60.0 * x * (1.0 - x) * (1.0 - 2.0 * x))


class ScheduledHeld(RobustHeld):
    """:class:`RobustHeld` plus the path: ``q_from`` and ``t_from``, the strains and the
    time of the first sample (where the ramp starts), and ``kp_t``, the stiffness gain
    scheduled at the last sample."""

    q_from: jax.Array
    t_from: jax.Array
    kp_t: jax.Array

    def restarted(self, t1) -> "ScheduledHeld":
        """The same memory for a run that restarts its clock at 0 after ``t1`` seconds."""
        shifted = RobustHeld.restarted(self, t1)
        return eqx.tree_at(lambda h: h.t_from, shifted, self.t_from - t1)


def _sym(A):
    return 0.5 * (A + A.T)


def _robust_fields(reg: RobustStrainRegulator) -> dict:
    """The fields :class:`RobustStrainRegulator` declares, as ``reg`` has them."""
    return {f.name: getattr(reg, f.name) for f in dataclasses.fields(RobustStrainRegulator)}


class ScheduledStrainRegulator(RobustStrainRegulator):
    r"""The robust regulator with a ramped set point and a path-scheduled ``Kp``.

    **Arguments** (beyond :class:`RobustStrainRegulator`'s; build it with :meth:`shaped`):

    - ``ramp``: ``T`` (s, > 0), the duration of the path to the set point.
    - ``omega2``: ``omega^2`` (1/s^2), the inertia-proportional part of ``Kp(t)``.
    - ``kp_static``: the constant part of ``Kp(t)``, ``c |dG_m/dq (q^d)|``.

    ``kp`` is the gain at the set point, ``omega2 M_m(q^d) + kp_static``: what the law uses
    from ``t_0 + T`` on, and in :meth:`lyapunov`.
    """

    ramp: jax.Array = eqx.field(converter=as_float_array, default=1.0)
    omega2: jax.Array = eqx.field(converter=as_float_array, default=0.0)
    kp_static: jax.Array = eqx.field(converter=as_float_array, default=0.0)

    def __check_init__(self):
        for name in ("ramp", "omega2"):
            k = getattr(self, name)
            if k.shape != ():
                raise ValueError(f"ScheduledStrainRegulator.{name} must be a scalar, "
                                 f"got shape {k.shape}")
        v = concrete(self.ramp)
        if v is not None and not float(v) > 0:
            raise ValueError(f"ScheduledStrainRegulator.ramp must be > 0 s, got {float(v)}")
        v = concrete(self.omega2)
        if v is not None and not float(v) > 0:
            raise ValueError(f"ScheduledStrainRegulator.omega2 must be > 0, got {float(v)}")

    @classmethod
    def shaped(cls, partition: Partition, model: Arm, q_d, *, ramp, omega=6.0, zeta=1.0,
               gravity_margin=0.5, ki_fast=1.0, ki_slow=1.0, feedforward_rate="fast",
               coupled=True):
        r"""The gains of :meth:`RobustStrainRegulator.shaped` at the set point (damping
        ``2 zeta omega M_m(q)`` at each sample), ``Kp`` split into its scheduled part
        ``omega^2 M_m`` and its constant part ``c |dG_m/dq (q^d)|``, and the ramp ``T``."""
        check_design(omega=omega, zeta=zeta, gravity_margin=gravity_margin)
        M, abs_dG = shaping_terms(model, as_float_array(q_d))
        base = RobustStrainRegulator.from_shaping_terms(
            partition, M, abs_dG, omega=omega, zeta=zeta, gravity_margin=gravity_margin,
            ki_fast=ki_fast, ki_slow=ki_slow, feedforward_rate=feedforward_rate,
            damping="sample", coupled=coupled)
        omega2 = as_float_array(omega) ** 2
        kp_static = base.kp - omega2 * _sym(M)
        return cls(**_robust_fields(base), ramp=ramp, omega2=omega2, kp_static=_sym(kp_static))

    # -- the path and the schedule
    def path(self, t, ref, q_from, t_from):
        """``(r, r', r'')`` at time ``t``: the ramp from ``q_from`` (at ``t_from``) to the
        set point ``ref[0]``."""
        s, ds, dds = smoothstep((t - t_from) / self.ramp)
        d = ref[0] - q_from
        return (q_from + s * d, (ds / self.ramp) * d, (dds / self.ramp**2) * d)

    def scheduled_kp(self, model: Arm, r):
        """``Kp(r) = omega^2 M_m(r) + c |dG_m/dq (q^d)|`` (symmetric)."""
        return self.omega2 * _sym(mass_matrix(model, r)) + self.kp_static

    def _with_kp(self, kp) -> RobustStrainRegulator:
        """The robust regulator with stiffness gain ``kp``."""
        return RobustStrainRegulator(**dict(_robust_fields(self), kp=kp))

    def _at(self, terms, t, ref, held):
        r = self.path(t, ref, held.q_from, held.t_from)
        return r, self.scheduled_kp(terms.arm, r[0])

    # -- the sampled-controller protocol
    def init(self, terms, t, q, qd, ref):
        base = RobustStrainRegulator.init(self, terms, t, q, qd, ref)
        t = jnp.asarray(t, q.dtype)
        r = self.path(t, ref, q, t)
        return ScheduledHeld(ref=r, xi_f=base.xi_f, xi_s=base.xi_s, t_f=base.t_f,
                             t_s=base.t_s, u_s=base.u_s, fb_s=base.fb_s, q_from=q, t_from=t,
                             kp_t=self.scheduled_kp(terms.arm, r[0]))

    def sample_slow(self, terms, t, q, qd, ref, held):
        """The robust slow layer towards ``r(t)`` with ``Kp(t)``."""
        r, kp = self._at(terms, t, ref, held)
        out = self._with_kp(kp).sample_slow(terms, t, q, qd, r, held)
        return eqx.tree_at(lambda h: h.kp_t, out, kp)

    def sample_fast(self, terms, t, q, qd, ref, held):
        """The robust fast layer towards ``r(t)`` with ``Kp(t)`` (both held)."""
        r, kp = self._at(terms, t, ref, held)
        out = self._with_kp(kp).sample_fast(terms, t, q, qd, r, held)
        return eqx.tree_at(lambda h: h.kp_t, out, kp)

    def torque(self, terms, q, qd, held):
        return self._with_kp(held.kp_t).torque(terms, q, qd, held)

    def held_torque(self, terms, q, qd, held):
        return self._with_kp(held.kp_t).held_torque(terms, q, qd, held)
