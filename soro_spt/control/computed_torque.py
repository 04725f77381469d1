r"""Single-rate computed torque with SPT's closed-loop poles: what the two rates buy.

At every fast sample the target acceleration of every piece comes from the same
backstepping template as SPT's (:mod:`~soro_spt.control.backstepping`): the fast pieces
at time scale ``eps = ||M^p||_F / ||M^c||_F`` of the sample (or a fixed ``tau``), the
slow pieces with the slow law (``tau = 1`` by default). The torque is computed torque
from the model,

    u = M(q) qdd* - s(q, qd),

re-formed at the current state between samples (``hold="acceleration"``: the plant
follows ``qdd = qdd*`` exactly with the exact model) or written once per fast sample
and held (``hold="torque"``). With ``hold="acceleration"`` the closed loop is the
single-rate sampled double integrator of the design; SPT's differs only in re-sampling
its slow targets every ``h_s`` instead of every ``h_f``. Docs: docs/controllers.md.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..arm import as_float_array, concrete
from ..partition import Partition, merge, perturbation_ratio, split
from .backstepping import FastBackstepping, SlowBackstepping, layered_lyapunov
from .gains import check_gain_dim
from .protocol import Controller
from .references import tracking_errors

__all__ = ["ComputedTorqueController", "ComputedTorqueHeld"]


def _optional_float(x):
    return None if x is None else as_float_array(x)


class ComputedTorqueHeld(eqx.Module):
    """What computed torque holds: the target acceleration ``qdd*`` ``(6N,)`` of the last
    fast sample."""

    a: jax.Array


class ComputedTorqueController(Controller):
    r"""``u = M qdd* - s``, ``qdd* = [qdd_f*; qdd_s*]`` re-sampled every fast period.

    **Arguments:**

    - ``partition``: which pieces follow the fast template and which the slow law.
    - ``fast``: :class:`FastBackstepping` gains ``(Kp, Kd)`` of the fast pieces.
    - ``slow``: :class:`SlowBackstepping` gains of the slow pieces (default: the paper's
      Thm 3 law, ``qdd_s* = qdd^d - 2 e_dot - e``).
    - ``tau``: fixed time scale of the fast template (s, scalar > 0); ``None`` (default):
      ``eps`` of the sampled mass matrix, as in SPT.
    - ``lam``: weight of ``Sigma = (1 - lam) V_2 + lam V_3`` (recorded only).
    """

    partition: Partition
    fast: FastBackstepping
    slow: SlowBackstepping = eqx.field(default_factory=SlowBackstepping)
    tau: jax.Array | None = eqx.field(converter=_optional_float, default=None)
    lam: jax.Array = eqx.field(converter=as_float_array, default=0.5)

    decomposable = True

    def __check_init__(self):
        who = "ComputedTorqueController"
        if not isinstance(self.partition, Partition):
            raise ValueError(f"{who}.partition must be a Partition, got "
                             f"{type(self.partition).__name__}")
        if not isinstance(self.fast, FastBackstepping):
            raise ValueError(f"{who}.fast must be FastBackstepping, got {type(self.fast).__name__}")
        if not isinstance(self.slow, SlowBackstepping):
            raise ValueError(f"{who}.slow must be SlowBackstepping, got {type(self.slow).__name__}")
        df, ds = self.partition.fast_dof, self.partition.slow_dof
        check_gain_dim(f"{who}.fast", "kp", self.fast.kp, df)
        check_gain_dim(f"{who}.fast", "kd", self.fast.kd, df)
        check_gain_dim(f"{who}.slow", "kr", self.slow.kr, ds)
        check_gain_dim(f"{who}.slow", "kp", self.slow.kp, ds)
        if self.tau is not None:
            if self.tau.shape != ():
                raise ValueError(f"{who}.tau must be a scalar (s) or None, got shape "
                                 f"{self.tau.shape}")
            v = concrete(self.tau)
            if v is not None and not float(v) > 0:
                raise ValueError(f"{who}.tau must be > 0 (s), got {float(v)}")
        if self.lam.shape != ():
            raise ValueError(f"{who}.lam must be a scalar, got shape {self.lam.shape}")
        v = concrete(self.lam)
        if v is not None and not 0 < float(v) < 1:
            raise ValueError(f"{who}.lam must lie in (0, 1), got {float(v)}")

    def time_scale(self, M):
        """The fast template's ``tau``: the fixed one, or ``eps`` of ``M``."""
        return perturbation_ratio(self.partition, M) if self.tau is None else self.tau

    def target_acceleration(self, M, q, qd, ref):
        """``qdd* = [qdd_f*; qdd_s*]`` ``(6N,)`` at the state (fast time scale from ``M``)."""
        e, e_dot, qdd_d = tracking_errors(q, qd, ref)
        (e_f, e_s), (ed_f, ed_s), (a_f, a_s) = (split(self.partition, x) for x in (e, e_dot, qdd_d))
        return merge(self.partition, self.fast.acceleration(e_f, ed_f, a_f, self.time_scale(M)),
                     self.slow.acceleration(e_s, ed_s, a_s))

    def control(self, M, s, q, qd, ref):
        """Continuous sampling: ``u = M qdd* - s``."""
        return M @ self.target_acceleration(M, q, qd, ref) - s

    def lyapunov(self, M, q, qd, ref):
        """``(V_2, V_3, Sigma)``: the fast template's function at its time scale, the slow
        law's, and their weighted sum."""
        return layered_lyapunov(self.partition, self.fast, self.slow, self.lam, q, qd, ref,
                                self.time_scale(M))

    # -- the sampled-controller protocol (soro_spt.control.protocol)
    def check(self, arm) -> None:
        self.partition.check_arm(arm)

    def init(self, terms, t, q, qd, ref):
        return ComputedTorqueHeld(a=jnp.zeros(self.partition.dof, q.dtype))

    def sample_fast(self, terms, t, q, qd, ref, held):
        """All targets, fast and slow pieces, at this fast sample."""
        return ComputedTorqueHeld(a=self.target_acceleration(terms.mass_matrix(), q, qd, ref))

    def torque(self, terms, q, qd, held):
        """``M qdd^hold - s`` at the current state (the held torque at a sample), by the
        inverse dynamics."""
        return terms.inverse_dynamics(held.a)

    def diagnostics(self, terms, q, qd, ref, held) -> dict:
        M = terms.mass_matrix()
        V2, V3, Sigma = self.lyapunov(M, q, qd, ref)
        return dict(V2=V2, V3=V3, Sigma=Sigma, eps=perturbation_ratio(self.partition, M))

    def coupling(self, held):
        a_f, a_s = split(self.partition, held.a)
        return a_s, a_f
