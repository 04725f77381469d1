r"""The paper's composite singular-perturbation controller (SPT), two rates.

``u = [u_f on F; u_s on S]`` with

- fast law (paper Thm 2): ``u_f = H_f qdd_f* - s_f + H_fs qdd_s^hold``, ``qdd_f*`` the
  backstepping target at time scale ``eps`` (re-sampled every fast period);
- slow law (paper Thm 3, corrected): ``u_s = H_s qdd_s* - s_s + H_sf qdd_f^hold``,
  ``qdd_f^hold`` the fast target predicted at the slow sample (re-sampled every
  slow period).

With exact coupling this is computed torque ``u = M qdd* - s``. Derivation and the
deviations from the printed paper: docs/controllers.md.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..arm import as_float_array, concrete
from ..partition import Partition, blocks, merge, perturbation_ratio, split
from ..terms import ModelTerms
from .backstepping import FastBackstepping, SlowBackstepping, layered_lyapunov
from .gains import check_gain_dim
from .protocol import Controller
from .references import tracking_errors

__all__ = ["SPTController", "SPTHeld"]


class SPTHeld(eqx.Module):
    """What SPT holds: the fast target ``a_f``, the slow target ``a_s``, the coupling
    prediction ``a_f_hold`` and the slow torque ``u_s`` (both from the last slow sample)."""

    a_f: jax.Array
    a_s: jax.Array
    a_f_hold: jax.Array
    u_s: jax.Array


class SPTController(Controller):
    r"""The composite singular-perturbation controller ``u = [u_f on F; u_s on S]``.

    ``lam`` in (0, 1) weighs the composite Lyapunov function
    ``Sigma = (1 - lam) V_2 + lam V_3`` (it does not mix the torques; docs/controllers.md).

    All methods take the sampled mass matrix ``M`` and forces ``s`` (from
    :func:`soro_spt.mass_and_forces`) and the evaluated reference
    ``ref = (q^d, qd^d, qdd^d)``; vectors are full ``(6N,)`` unless named ``_f``/``_s``.
    """

    partition: Partition
    fast: FastBackstepping
    slow: SlowBackstepping = eqx.field(default_factory=SlowBackstepping)
    lam: jax.Array = eqx.field(converter=as_float_array, default=0.5)

    #: ``M`` is shared with the fast layer's sample; ``s``, read by the slow layer only,
    #: is formed inside its branch (from the shared per-piece terms).
    slow_terms = (ModelTerms.mass_matrix,)
    has_slow_layer = True
    decomposable = True

    def __check_init__(self):
        if not isinstance(self.partition, Partition):
            raise ValueError(f"SPTController.partition must be a Partition, got "
                             f"{type(self.partition).__name__}")
        if not isinstance(self.fast, FastBackstepping):
            raise ValueError(f"SPTController.fast must be FastBackstepping, got "
                             f"{type(self.fast).__name__}")
        if not isinstance(self.slow, SlowBackstepping):
            raise ValueError(f"SPTController.slow must be SlowBackstepping, got "
                             f"{type(self.slow).__name__}")
        df, ds = self.partition.fast_dof, self.partition.slow_dof
        check_gain_dim("SPTController.fast", "kp", self.fast.kp, df)
        check_gain_dim("SPTController.fast", "kd", self.fast.kd, df)
        check_gain_dim("SPTController.slow", "kr", self.slow.kr, ds)
        check_gain_dim("SPTController.slow", "kp", self.slow.kp, ds)
        if self.lam.shape != ():
            raise ValueError(f"SPTController.lam must be a scalar, got shape {self.lam.shape}")
        v = concrete(self.lam)
        if v is not None and not 0 < float(v) < 1:
            raise ValueError(f"SPTController.lam must lie in (0, 1), got {float(v)}")

    # -- the pieces of the multi-rate law
    def eps(self, M):
        """``eps = ||M^p||_F / ||M^c||_F`` (the fast time scale)."""
        return perturbation_ratio(self.partition, M)

    def fast_acceleration(self, q, qd, ref, eps):
        """``qdd_f*`` ``(6 n_f,)`` at time scale ``eps``."""
        e, e_dot, qdd_d = (split(self.partition, x)[0] for x in tracking_errors(q, qd, ref))
        return self.fast.acceleration(e, e_dot, qdd_d, eps)

    def slow_acceleration(self, q, qd, ref):
        """``qdd_s*`` ``(6 n_s,)``."""
        e, e_dot, qdd_d = (split(self.partition, x)[1] for x in tracking_errors(q, qd, ref))
        return self.slow.acceleration(e, e_dot, qdd_d)

    def fast_control(self, M, s, qdd_f, qdd_s_hold):
        """``u_f = H_f qdd_f* - s_f + H_fs qdd_s^hold``."""
        b = blocks(self.partition, M)
        return b.H_f @ qdd_f + b.H_fs @ qdd_s_hold - split(self.partition, s)[0]

    def slow_control(self, M, s, qdd_s, qdd_f_hold):
        """``u_s = H_s qdd_s* - s_s + H_sf qdd_f^hold``."""
        b = blocks(self.partition, M)
        return b.H_s @ qdd_s + b.H_sf @ qdd_f_hold - split(self.partition, s)[1]

    def target_acceleration(self, M, q, qd, ref):
        """``qdd* = [qdd_f*; qdd_s*]`` ``(6N,)``, ``eps`` from ``M``."""
        a_f = self.fast_acceleration(q, qd, ref, self.eps(M))
        return merge(self.partition, a_f, self.slow_acceleration(q, qd, ref))

    def control(self, M, s, q, qd, ref):
        """Continuous sampling, exact coupling: ``u = M qdd* - s`` (computed torque)."""
        eps = self.eps(M)
        a_f = self.fast_acceleration(q, qd, ref, eps)
        a_s = self.slow_acceleration(q, qd, ref)
        return merge(self.partition, self.fast_control(M, s, a_f, a_s),
                     self.slow_control(M, s, a_s, a_f))

    def lyapunov(self, M, q, qd, ref):
        """``(V_2, V_3, Sigma)`` at the state, ``eps`` from ``M``."""
        return layered_lyapunov(self.partition, self.fast, self.slow, self.lam, q, qd, ref,
                                self.eps(M))

    # -- the sampled-controller protocol (soro_spt.control.protocol)
    def check(self, arm) -> None:
        self.partition.check_arm(arm)

    def init(self, terms, t, q, qd, ref):
        zf, zs = jnp.zeros(self.partition.fast_dof, q.dtype), jnp.zeros(self.partition.slow_dof, q.dtype)
        return SPTHeld(a_f=zf, a_s=zs, a_f_hold=zf, u_s=zs)

    def sample_slow(self, terms, t, q, qd, ref, held):
        """The slow law and the coupling prediction ``qdd_f^hold = qdd_f*`` at this sample."""
        M, s = terms.mass_and_forces()
        a_f = self.fast_acceleration(q, qd, ref, self.eps(M))
        a_s = self.slow_acceleration(q, qd, ref)
        return SPTHeld(a_f=held.a_f, a_s=a_s, a_f_hold=a_f, u_s=self.slow_control(M, s, a_s, a_f))

    def sample_fast(self, terms, t, q, qd, ref, held):
        """The fast target ``qdd_f*`` at time scale ``eps`` of this sample."""
        a_f = self.fast_acceleration(q, qd, ref, self.eps(terms.mass_matrix()))
        return SPTHeld(a_f=a_f, a_s=held.a_s, a_f_hold=held.a_f_hold, u_s=held.u_s)

    def torque(self, terms, q, qd, held):
        """Targets held, torque re-formed: ``[u_f(a_f, a_s); u_s(a_s, a_f)]`` at the state.

        The two block rows together are ``M a - s`` with ``a = [a_f; a_s]``: the inverse
        dynamics at the held targets (:meth:`~soro_spt.ModelTerms.inverse_dynamics`,
        O(N), no mass matrix)."""
        return terms.inverse_dynamics(merge(self.partition, held.a_f, held.a_s))

    def held_torque(self, terms, q, qd, held):
        """``u_f`` formed at this fast sample, ``u_s`` as formed at the last slow sample."""
        u = terms.inverse_dynamics(merge(self.partition, held.a_f, held.a_s))
        return merge(self.partition, split(self.partition, u)[0], held.u_s)

    def diagnostics(self, terms, q, qd, ref, held) -> dict:
        M = terms.mass_matrix()
        V2, V3, Sigma = self.lyapunov(M, q, qd, ref)
        return dict(V2=V2, V3=V3, Sigma=Sigma, eps=self.eps(M))

    def coupling(self, held):
        return held.a_s, held.a_f_hold
