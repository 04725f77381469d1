r"""The backstepping template and the fast and slow subsystem laws' gains.

For a subsystem with error ``e = q - q^d``, SPD gains ``Kp, Kq`` and a time scale
``tau > 0`` (``'`` is ``d/dT``, ``T = t / tau``):

    nu   = qd^d - e / tau                          (virtual velocity)
    z    = tau (qd - nu) = tau e_dot + e           (scaled velocity error)
    qdd* = qdd^d - (2 / tau) e_dot - (1 / tau^2) (I + Kq^{-1} Kp) e
    V    = 1/2 e^T Kp e + 1/2 z^T Kq z,   V' = -e^T Kp e - z^T Kq z

(``qdd = qdd*`` gives ``e' = z - e`` and ``z' = -z - Kq^{-1} Kp e``).
Derivation: docs/controllers.md.
"""

from __future__ import annotations

import equinox as eqx
import jax

from ..arm import as_float_array
from ..partition import split
from .gains import apply_gain, check_gain, quadratic, solve_gain
from .references import tracking_errors

__all__ = ["backstepping_acceleration", "backstepping_lyapunov", "backstepping_dissipation",
           "layered_lyapunov",
           "FastBackstepping", "SlowBackstepping"]


def backstepping_acceleration(e, e_dot, qdd_d, kp, kq, tau):
    r"""``qdd* = qdd^d - (2/tau) e_dot - (1/tau^2) (e + Kq^{-1} Kp e)``."""
    return qdd_d - (2.0 / tau) * e_dot - (e + solve_gain(kq, apply_gain(kp, e))) / tau**2


def backstepping_lyapunov(e, e_dot, kp, kq, tau):
    r"""``V = 1/2 e^T Kp e + 1/2 z^T Kq z``, ``z = tau e_dot + e``."""
    z = tau * e_dot + e
    return 0.5 * quadratic(kp, e) + 0.5 * quadratic(kq, z)


def backstepping_dissipation(e, e_dot, kp, kq, tau):
    r"""``-dV/dT = e^T Kp e + z^T Kq z`` (so ``dV/dt = -(...) / tau`` under ``qdd = qdd*``)."""
    z = tau * e_dot + e
    return quadratic(kp, e) + quadratic(kq, z)


# ---------------------------------------------------------------- subsystem gains

class FastBackstepping(eqx.Module):
    """Fast-subsystem gains (paper Thm 2): ``Kp`` and ``Kd`` (``= Kq``), SPD."""

    kp: jax.Array = eqx.field(converter=as_float_array)
    kd: jax.Array = eqx.field(converter=as_float_array)

    def __check_init__(self):
        check_gain("FastBackstepping", "kp", self.kp)
        check_gain("FastBackstepping", "kd", self.kd)

    def acceleration(self, e, e_dot, qdd_d, eps):
        """``qdd_f*`` with ``tau = eps``."""
        return backstepping_acceleration(e, e_dot, qdd_d, self.kp, self.kd, eps)

    def lyapunov(self, e, e_dot, eps):
        """``V_2``."""
        return backstepping_lyapunov(e, e_dot, self.kp, self.kd, eps)


class SlowBackstepping(eqx.Module):
    """Slow-subsystem gains: ``Kr`` (``= Kq``, SPD), ``Kp`` (PSD, default 0), ``tau`` > 0.

    The defaults are the paper's Thm 3 law (corrected): ``qdd_s* = qdd^d - 2 e_dot - e``.
    """

    kr: jax.Array = eqx.field(converter=as_float_array, default=1.0)
    kp: jax.Array = eqx.field(converter=as_float_array, default=0.0)
    tau: jax.Array = eqx.field(converter=as_float_array, default=1.0)

    def __check_init__(self):
        check_gain("SlowBackstepping", "kr", self.kr)
        check_gain("SlowBackstepping", "kp", self.kp, semidefinite=True)
        if self.tau.shape != ():
            raise ValueError(f"SlowBackstepping.tau must be a scalar, got shape {self.tau.shape}")
        check_gain("SlowBackstepping", "tau", self.tau)

    def acceleration(self, e, e_dot, qdd_d):
        """``qdd_s*``."""
        return backstepping_acceleration(e, e_dot, qdd_d, self.kp, self.kr, self.tau)

    def lyapunov(self, e, e_dot):
        """``V_3``."""
        return backstepping_lyapunov(e, e_dot, self.kp, self.kr, self.tau)


def layered_lyapunov(partition, fast, slow, lam, q, qd, ref, tau):
    """``(V_2, V_3, Sigma)``: the fast template's function at time scale ``tau`` on the
    fast pieces' errors, the slow law's on the slow pieces', and
    ``Sigma = (1 - lam) V_2 + lam V_3`` (SPT and single-rate computed torque)."""
    (e_f, e_s), (ed_f, ed_s) = (split(partition, x) for x in tracking_errors(q, qd, ref)[:2])
    V2 = fast.lyapunov(e_f, ed_f, tau)
    V3 = slow.lyapunov(e_s, ed_s)
    return V2, V3, (1 - lam) * V2 + lam * V3
