r"""A robust two-rate strain regulator: PD+ with integral action, nothing cancelled.

The arm's elastic and viscous forces ``-K (q - q*) - Y qd`` are stabilising; this law
keeps them and compensates from the model only the static forces:

    u = K_m (q^d - q*) - G_m(q) - Kp e - Kd e_dot - xi,      xi' = Ki e

(``G_m = Q_g + Q_tip`` of the controller's model, ``e = q - q^d``). The two layers
share the law and differ in their rates: the fast layer writes the rows of the fast
pieces at every fast sample, the slow layer the rows of the slow pieces at every slow
sample (``hold="torque"``: held for ``m`` fast periods). Each layer integrates its own
rows, ``xi_L += dt_L Ki_L e`` (rectangle rule over the layer's sampling interval), with
``Ki_L = ki_L (K_m + Kp)`` rows: ``ki_fast``, ``ki_slow`` are rates in 1/s.

:meth:`RobustStrainRegulator.shaped` builds the inertia-shaped gains of
docs/controllers.md, ``Kp = omega^2 M_m(q^d) + c |dG_m/dq (q^d)|``,
``Kd = 2 zeta omega M_m(q^d)``, from the controller's model at the set point.

Lyapunov functions (docs/controllers.md): per layer
``V_L = 1/2 e_dot_L^T H_L e_dot_L + 1/2 e_L^T (K_L + Kp_LL) e_L``; the composite
``Sigma = 1/2 e_dot^T M e_dot + 1/2 e^T (K + Kp) e`` (the layers plus their lossless
interconnection) has ``dSigma/dt = -e_dot^T (Y + D + Kd) e_dot`` for a set point with the
exact model, continuous sampling and no integral action.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..arm import Arm, as_float_array, rest_strain
from ..partition import Partition, merge, split
from ..terms import ModelTerms
from .gains import apply_gain, check_gain, check_gain_dim
from .protocol import LinearFeedback
from .references import tracking_errors
from .shaping import check_design, shaping_terms

__all__ = ["RobustStrainRegulator", "RobustHeld", "FEEDFORWARD_RATES", "DAMPING"]

#: Where the slow layer's static feedforward ``K_m (q^d - q*) - G_m(q)`` is formed.
FEEDFORWARD_RATES = ("fast", "slow")
#: Where :meth:`RobustStrainRegulator.shaped` takes the damping's inertia: at each sample
#: or at the set point.
DAMPING = ("sample", "target")


class RobustHeld(eqx.Module):
    """What the regulator holds between samples.

    ``ref``: the reference at the last fast sample; ``xi_f``, ``xi_s``: the integral
    forces of the two layers; ``t_f``, ``t_s``: the times of the last fast and slow
    samples (the integrals' intervals); ``u_s``: the slow layer's torque rows as written
    at the last slow sample; ``fb_s``: its feedback part ``-Kp e - Kd e_dot - xi`` (rows of
    the slow pieces), which is what stays held when the feedforward is re-formed at the
    fast rate.
    """

    ref: tuple
    xi_f: jax.Array
    xi_s: jax.Array
    t_f: jax.Array
    t_s: jax.Array
    u_s: jax.Array
    fb_s: jax.Array

    def restarted(self, t1) -> "RobustHeld":
        """The same memory for a run that restarts its clock at 0 after ``t1`` seconds
        (``simulate(..., held0=sol.held.restarted(t1))`` continues ``sol``)."""
        return eqx.tree_at(lambda h: (h.t_f, h.t_s), self, (self.t_f - t1, self.t_s - t1))


class RobustStrainRegulator(LinearFeedback):
    r"""Two-rate PD+ with integral action (module docstring; docs/controllers.md).

    **Arguments:**

    - ``partition``: the fast and slow pieces (:class:`~soro_spt.partition.Partition`).
    - ``kp``, ``kd``: SPD gains on all ``6N`` strains (scalar, ``(6N,)`` or ``(6N, 6N)``);
      their off-diagonal blocks couple the layers.
    - ``ki_fast``, ``ki_slow``: integral rates (1/s, scalars >= 0) of the layers:
      ``Ki_L = ki_L (K_m + Kp)`` on the layer's rows. Lyapunov condition (exact model,
      continuous sampling): ``ki < lambda_min(M^{-1} (Y + Kd))``.
    - ``feedforward_rate``: ``"fast"`` (default) re-forms the slow layer's static
      feedforward at every fast sample (it depends on the fast pieces' configuration
      through ``G_m``; only the slow feedback is held for ``h_s``), ``"slow"`` holds the
      whole slow torque. Static.
    """

    partition: Partition
    kp: jax.Array = eqx.field(converter=as_float_array)
    kd: jax.Array = eqx.field(converter=as_float_array, default=0.0)
    kd_mass: jax.Array = eqx.field(converter=as_float_array, default=0.0)
    ki_fast: jax.Array = eqx.field(converter=as_float_array, default=0.0)
    ki_slow: jax.Array = eqx.field(converter=as_float_array, default=0.0)
    feedforward_rate: str = eqx.field(static=True, default="fast")
    coupled: bool = eqx.field(static=True, default=True)

    slow_terms = (ModelTerms.mass_matrix, ModelTerms.gravity_and_tip)
    has_slow_layer = True

    def __check_init__(self):
        if not isinstance(self.partition, Partition):
            raise ValueError(f"RobustStrainRegulator.partition must be a Partition, got "
                             f"{type(self.partition).__name__}")
        check_gain("RobustStrainRegulator", "kp", self.kp)
        check_gain("RobustStrainRegulator", "kd", self.kd, semidefinite=True)
        for name in ("kd_mass", "ki_fast", "ki_slow"):
            k = getattr(self, name)
            if k.shape != ():
                raise ValueError(f"RobustStrainRegulator.{name} must be a scalar (1/s), "
                                 f"got shape {k.shape}")
            check_gain("RobustStrainRegulator", name, k, semidefinite=True)
        if self.feedforward_rate not in FEEDFORWARD_RATES:
            raise ValueError(f"RobustStrainRegulator.feedforward_rate must be 'fast' or 'slow', "
                             f"got {self.feedforward_rate!r}")
        dof = self.partition.dof
        check_gain_dim("RobustStrainRegulator", "kp", self.kp, dof)
        check_gain_dim("RobustStrainRegulator", "kd", self.kd, dof)

    @classmethod
    def shaped(cls, partition: Partition, model: Arm, q_d, *, omega=6.0, zeta=1.0,
               gravity_margin=0.5, ki_fast=1.0, ki_slow=1.0, feedforward_rate="fast",
               damping="sample", coupled=True, q_from=None):
        r"""Inertia-shaped gains from the controller's model at the set point ``q_d``:

            Kp = omega^2 M_m(q^d) + c |dG_m/dq (q^d)|,   Kd = 2 zeta omega M_m(q^d)

        ``c = gravity_margin``: the closed loop's stiffness ``K + Kp - dG`` stays positive
        for relative gravity/buoyancy/tip-load model errors below ``c`` (docs).

        ``q_from`` (e.g. the strains the arm starts from): shape with the inertia of both
        ends, ``M_path = 2 (M_m(q_from)^{-1} + M_m(q^d)^{-1})^{-1}`` (twice the parallel
        sum: below ``2 M`` at either end in the Loewner order) in place of ``M_m(q^d)``, so
        that ``omega`` bounds the feedback's bandwidth ``sqrt(eig(M^{-1} omega^2 M_path))``
        by ``sqrt(2) omega`` at both ends, not only at the target (docs/controllers.md,
        "Experiment 2"). ``Kp`` stays a constant matrix.

        Traceable: under ``eqx.filter_vmap`` over models each member gets its own gains.
        """
        check_design(omega=omega, zeta=zeta, gravity_margin=gravity_margin)
        if damping not in DAMPING:
            raise ValueError(f"damping must be 'sample' (Kd = 2 zeta omega M_m(q) at each "
                             f"sample) or 'target' (M_m(q^d)), got {damping!r}")
        q_from = None if q_from is None else as_float_array(q_from)
        M, abs_dG = shaping_terms(model, as_float_array(q_d), q_from)
        return cls.from_shaping_terms(partition, M, abs_dG, omega=omega, zeta=zeta,
                                      gravity_margin=gravity_margin, ki_fast=ki_fast,
                                      ki_slow=ki_slow, feedforward_rate=feedforward_rate,
                                      damping=damping, coupled=coupled)

    @classmethod
    def from_shaping_terms(cls, partition: Partition, M, abs_dG, *, omega, zeta,
                           gravity_margin, ki_fast, ki_slow, feedforward_rate, damping,
                           coupled):
        """:meth:`shaped`'s gains from its :func:`shaping_terms` ``(M, |dG_m/dq|)``."""
        omega, zeta = as_float_array(omega), as_float_array(zeta)
        kp = omega**2 * M + gravity_margin * abs_dG
        d = 2 * zeta * omega
        kd, kd_mass = (0.0, d) if damping == "sample" else (d * 0.5 * (M + M.T), 0.0)
        return cls(partition, 0.5 * (kp + kp.T), kd=kd, kd_mass=kd_mass, ki_fast=ki_fast,
                   ki_slow=ki_slow, feedforward_rate=feedforward_rate, coupled=coupled)

    # -- the law
    def feedforward(self, terms, ref):
        r"""``K_m (q^d - q*) - G_m(q)`` at the state of ``terms`` ``(6N,)``."""
        arm = terms.arm
        return arm.stiffness * (ref[0] - rest_strain(arm)) - terms.gravity_and_tip()

    def _layered(self, gain, x):
        """``G x`` for the linear map ``gain``; block-diagonal (each layer's rows from its
        own pieces' entries only) when ``coupled`` is false."""
        if self.coupled:
            return gain(x)
        part = self.partition
        x_f, x_s = split(part, x)
        zf, zs = jnp.zeros_like(x_f), jnp.zeros_like(x_s)
        return merge(part, split(part, gain(merge(part, x_f, zs)))[0],
                     split(part, gain(merge(part, zf, x_s)))[1])

    def stiffness_times(self, e):
        """``Kp e`` (block-diagonal ``Kp`` when not ``coupled``)."""
        return self._layered(lambda x: apply_gain(self.kp, x), e)

    def damping_times(self, M, x):
        """``(Kd + kd_mass M) x`` (block-diagonal when not ``coupled``), ``M`` the model's
        mass matrix at the state."""
        return self._layered(lambda v: apply_gain(self.kd, v) + self.kd_mass * (M @ v), x)

    def feedback(self, terms, q, qd, ref):
        r"""``-Kp e - (Kd + kd_mass M_m(q)) e_dot`` ``(6N,)``, ``M_m`` at the state of ``terms``."""
        e, e_dot, _ = tracking_errors(q, qd, ref)
        return -self.stiffness_times(e) - self.damping_times(terms.mass_matrix(), e_dot)

    def integrand(self, terms, q, ref):
        r"""``(K_m + Kp) e`` ``(6N,)``: the integral's rate before the layer's ``ki``."""
        e = q - ref[0]
        return terms.arm.stiffness * e + self.stiffness_times(e)

    def lyapunov(self, terms, q, qd, ref):
        r"""``(V_f, V_s, Sigma)`` with the model's ``M`` and ``K``: each layer's
        ``V_L = 1/2 e_dot_L^T H_L e_dot_L + 1/2 e_L^T (K_L + Kp_LL) e_L`` and the composite
        ``Sigma = 1/2 e_dot^T M e_dot + 1/2 e^T (K + Kp) e`` (``V_f + V_s`` plus the
        interconnection terms ``e_dot_f^T H_fs e_dot_s + e_f^T Kp_fs e_s``)."""
        e, e_dot, _ = tracking_errors(q, qd, ref)
        M, K = terms.mass_matrix(), terms.arm.stiffness
        potential = lambda x: x @ (K * x + self.stiffness_times(x))  # noqa: E731
        kinetic = lambda x: x @ M @ x  # noqa: E731
        part = self.partition
        (e_f, e_s), (ed_f, ed_s) = split(part, e), split(part, e_dot)
        only_f = lambda x: merge(part, x, jnp.zeros(part.slow_dof, x.dtype))  # noqa: E731
        only_s = lambda x: merge(part, jnp.zeros(part.fast_dof, x.dtype), x)  # noqa: E731
        V_f = 0.5 * (kinetic(only_f(ed_f)) + potential(only_f(e_f)))
        V_s = 0.5 * (kinetic(only_s(ed_s)) + potential(only_s(e_s)))
        return V_f, V_s, 0.5 * (kinetic(e_dot) + potential(e))

    def _integrate(self, terms, t, q, ref, xi, t_last, layer: int):
        """``xi_L + (t - t_last) ki_L [(K_m + Kp) e]_L`` (rectangle rule, current error)."""
        rate = (self.ki_fast, self.ki_slow)[layer]
        dt = jnp.maximum(t - t_last, 0.0)
        return xi + dt * rate * split(self.partition, self.integrand(terms, q, ref))[layer]

    def _slow_feedback(self, terms, q, qd, ref, xi_s):
        return split(self.partition, self.feedback(terms, q, qd, ref))[1] - xi_s

    # -- the sampled-controller protocol (soro_spt.control.protocol)
    def check(self, arm) -> None:
        self.partition.check_arm(arm)
        check_gain_dim("RobustStrainRegulator", "kp", self.kp, arm.dof)
        check_gain_dim("RobustStrainRegulator", "kd", self.kd, arm.dof)

    def init(self, terms, t, q, qd, ref):
        zf = jnp.zeros(self.partition.fast_dof, q.dtype)
        zs = jnp.zeros(self.partition.slow_dof, q.dtype)
        t = jnp.asarray(t, q.dtype)
        return RobustHeld(ref=ref, xi_f=zf, xi_s=zs, t_f=t, t_s=t, u_s=zs, fb_s=zs)

    def sample_slow(self, terms, t, q, qd, ref, held):
        """The slow layer: its integral over ``[t_s, t]`` and its torque rows."""
        xi_s = self._integrate(terms, t, q, ref, held.xi_s, held.t_s, 1)
        fb_s = self._slow_feedback(terms, q, qd, ref, xi_s)
        u_s = split(self.partition, self.feedforward(terms, ref))[1] + fb_s
        return eqx.tree_at(lambda h: (h.xi_s, h.t_s, h.u_s, h.fb_s), held,
                           (xi_s, jnp.asarray(t, q.dtype), u_s, fb_s))

    def sample_fast(self, terms, t, q, qd, ref, held):
        """The fast layer: its integral over ``[t_f, t]``; the reference is sampled."""
        xi_f = self._integrate(terms, t, q, ref, held.xi_f, held.t_f, 0)
        return eqx.tree_at(lambda h: (h.ref, h.xi_f, h.t_f), held,
                           (ref, xi_f, jnp.asarray(t, q.dtype)))

    def torque(self, terms, q, qd, held):
        """The whole law re-formed at the current state (integrals and reference held)."""
        xi = merge(self.partition, held.xi_f, held.xi_s)
        return self.feedforward(terms, held.ref) + self.feedback(terms, q, qd, held.ref) - xi

    def held_torque(self, terms, q, qd, held):
        """Fast rows formed at this sample; slow rows as held (feedforward re-formed here
        when ``feedforward_rate="fast"``)."""
        ff = self.feedforward(terms, held.ref)
        u_f = split(self.partition, ff + self.feedback(terms, q, qd, held.ref))[0] - held.xi_f
        u_s = (split(self.partition, ff)[1] + held.fb_s if self.feedforward_rate == "fast"
               else held.u_s)
        return merge(self.partition, u_f, u_s)

    def feedback_gains(self, terms):
        """``Kp`` and ``Kd + kd_mass M_m(q)`` (the layered blocks when not ``coupled``)."""
        eye = jnp.eye(terms.arm.dof, dtype=terms.q.dtype)
        M = terms.mass_matrix()
        return (jax.vmap(self.stiffness_times, 1, 1)(eye),
                jax.vmap(lambda x: self.damping_times(M, x), 1, 1)(eye))

    def diagnostics(self, terms, q, qd, ref, held) -> dict:
        V_f, V_s, Sigma = self.lyapunov(terms, q, qd, ref)
        return dict(V_f=V_f, V_s=V_s, Sigma=Sigma)
