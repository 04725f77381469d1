r"""Strain-regulation controllers (CONTROL.md): backstepping on the fast and slow
subsystems, their composite, and the single-layer PD baseline.

**Backstepping template.** For a subsystem with error ``e = q - q^d``, SPD gains
``Kp, Kq`` and a time scale ``tau > 0`` (``'`` is ``d/dT``, ``T = t / tau``):

    nu   = qd^d - e / tau                          (virtual velocity)
    z    = tau (qd - nu) = tau e_dot + e           (scaled velocity error)
    qdd* = qdd^d - (2 / tau) e_dot - (1 / tau^2) (I + Kq^{-1} Kp) e
    V    = 1/2 e^T Kp e + 1/2 z^T Kq z,   V' = -e^T Kp e - z^T Kq z

(``qdd = qdd*`` gives ``e' = z - e`` and ``z' = -z - Kq^{-1} Kp e``).

- :class:`FastBackstepping` (paper Thm 2): ``tau = eps``, ``Kq = Kd``;
  ``u_f = H_f qdd_f* - s_f + H_fs qdd_s^hold``.
- :class:`SlowBackstepping` (paper Thm 3, corrected): ``tau = 1``, ``Kp = 0``,
  ``Kq = Kr`` by default; ``u_s = H_s qdd_s* - s_s + H_sf qdd_f^hold``.
- :class:`SPTController`: ``u = [u_f on F; u_s on S]``; with exact coupling
  (``qdd^hold = qdd*``) this is computed torque ``u = M qdd* - s``.
- :class:`PDController` (Molu, Chen, Sedal 2023):
  ``u = -Kp e - Kd e_dot + K (q^d - q*) - Q_g(q) - Q_tip(q)``.

**Gains** are array leaves (so ``jax.vmap``/``jax.grad`` reach them): a scalar,
a ``(d,)`` diagonal or a ``(d, d)`` SPD matrix. They are validated when concrete
(not under ``jit``/``vmap``); build batches with ``eqx.filter_vmap`` over the
constructor, or ``eqx.tree_at``.

**References** are callables ``t -> (q^d, qd^d, qdd^d)``: :class:`SetPoint`
(constant) or :class:`Trajectory` (``q^d(t)`` with derivatives by forward-mode AD).
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from .arm import Arm, _array, _concrete, rest_strain
from .dynamics import noncontrol_forces
from .partition import Partition, blocks, merge, perturbation_ratio, split

__all__ = [
    "SetPoint", "Trajectory", "check_reference",
    "FastBackstepping", "SlowBackstepping", "SPTController", "PDController",
    "backstepping_acceleration", "backstepping_lyapunov", "backstepping_dissipation",
    "gravity_and_tip",
]


# ---------------------------------------------------------------- gains

def _check_gain(owner: str, name: str, K, *, semidefinite: bool = False):
    """Shape always; value (finite, SPD or PSD) only when ``K`` is concrete."""
    what = "positive semi-definite" if semidefinite else "positive definite"
    if K.ndim > 2 or (K.ndim == 2 and K.shape[0] != K.shape[1]):
        raise ValueError(f"{owner}.{name} must be a scalar, a (d,) diagonal or a (d, d) matrix, "
                         f"got shape {K.shape}")
    v = _concrete(K)
    if v is None:
        return
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{owner}.{name} must be finite, got {v.tolist()}")
    if v.ndim <= 1:
        ok = np.all(v >= 0) if semidefinite else np.all(v > 0)
        if not ok:
            raise ValueError(f"{owner}.{name} must be {what} (every entry "
                             f"{'>= 0' if semidefinite else '> 0'}), got {v.tolist()}")
        return
    if not np.allclose(v, v.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(v).max())):
        raise ValueError(f"{owner}.{name} must be symmetric ({what}), got {v.tolist()}")
    lo = np.linalg.eigvalsh(v).min() if v.size else 1.0
    if lo < 0 or (lo == 0 and not semidefinite):
        raise ValueError(f"{owner}.{name} must be {what}, but its smallest eigenvalue is {lo:g}")


def _check_gain_dim(owner: str, name: str, K, d: int):
    if K.ndim >= 1 and K.shape[0] != d:
        raise ValueError(f"{owner}.{name} must be a scalar, ({d},) or ({d}, {d}) for {d} "
                         f"strains, got shape {K.shape}")


def _apply(K, x):
    """``K x`` for a scalar, diagonal or matrix gain."""
    return K @ x if K.ndim == 2 else K * x


def _solve(K, x):
    """``K^{-1} x`` (Cholesky for a matrix gain)."""
    return jsl.cho_solve(jsl.cho_factor(K), x) if K.ndim == 2 else x / K


def _quad(K, x):
    """``x^T K x``."""
    return x @ _apply(K, x)


# ---------------------------------------------------------------- template

def backstepping_acceleration(e, e_dot, qdd_d, kp, kq, tau):
    r"""``qdd* = qdd^d - (2/tau) e_dot - (1/tau^2) (e + Kq^{-1} Kp e)``."""
    return qdd_d - (2.0 / tau) * e_dot - (e + _solve(kq, _apply(kp, e))) / tau**2


def backstepping_lyapunov(e, e_dot, kp, kq, tau):
    r"""``V = 1/2 e^T Kp e + 1/2 z^T Kq z``, ``z = tau e_dot + e``."""
    z = tau * e_dot + e
    return 0.5 * _quad(kp, e) + 0.5 * _quad(kq, z)


def backstepping_dissipation(e, e_dot, kp, kq, tau):
    r"""``-dV/dT = e^T Kp e + z^T Kq z`` (so ``dV/dt = -(...) / tau`` under ``qdd = qdd*``)."""
    z = tau * e_dot + e
    return _quad(kp, e) + _quad(kq, z)


# ---------------------------------------------------------------- references

class SetPoint(eqx.Module):
    """Constant reference ``q^d`` (``qd^d = qdd^d = 0``); ``q`` has shape ``(6N,)``."""

    q: jax.Array = eqx.field(converter=_array)

    def __check_init__(self):
        if self.q.ndim != 1 or self.q.shape[0] % 6 or self.q.shape[0] == 0:
            raise ValueError(f"SetPoint.q must have shape (6N,) (six strains per piece), got "
                             f"shape {self.q.shape}")

    @classmethod
    def uniform(cls, num_pieces: int, strain) -> "SetPoint":
        """The same 6-strain ``[kx, ky, kz, ex, ey, ez]`` on every piece."""
        strain = _array(strain)
        if strain.shape != (6,):
            raise ValueError(f"SetPoint.uniform: strain must have shape (6,), got {strain.shape}")
        return cls(jnp.tile(strain, num_pieces))

    def __call__(self, t):
        z = jnp.zeros_like(self.q)
        return self.q, z, z


class Trajectory(eqx.Module):
    """Time-varying reference from ``position: t -> q^d(t)`` (shape ``(6N,)``).

    ``qd^d`` and ``qdd^d`` are forward-mode derivatives of ``position``. Pass an
    ``eqx.Module`` as ``position`` if its parameters should be differentiable leaves.
    """

    position: Callable

    def __call__(self, t):
        t = jnp.asarray(t, jnp.result_type(float))

        def first(t):
            return jax.jvp(self.position, (t,), (jnp.ones_like(t),))

        (q, qd), (_, qdd) = jax.jvp(first, (t,), (jnp.ones_like(t),))
        return q, qd, qdd


def check_reference(arm: Arm, reference) -> None:
    """``ValueError`` unless ``reference(t)`` returns three ``(6N,)`` arrays."""
    if not callable(reference):
        raise ValueError(f"reference must be callable t -> (q_d, qd_d, qdd_d) (e.g. SetPoint), "
                         f"got {type(reference).__name__}")
    try:
        out = jax.eval_shape(reference, jnp.zeros((), jnp.result_type(float)))
    except Exception as err:  # pragma: no cover - depends on the user's function
        raise ValueError(f"reference(t) failed for a scalar t: {err}") from err
    shapes = [getattr(o, "shape", None) for o in out] if isinstance(out, tuple) else None
    if shapes is None or len(shapes) != 3 or any(s != (arm.dof,) for s in shapes):
        raise ValueError(f"reference(t) must return (q_d, qd_d, qdd_d), each of shape "
                         f"({arm.dof},) for a {arm.num_pieces}-piece arm, got "
                         f"{shapes if shapes is not None else out}")


# ---------------------------------------------------------------- backstepping

class FastBackstepping(eqx.Module):
    """Fast-subsystem gains (paper Thm 2): ``Kp`` and ``Kd`` (``= Kq``), SPD."""

    kp: jax.Array = eqx.field(converter=_array)
    kd: jax.Array = eqx.field(converter=_array)

    def __check_init__(self):
        _check_gain("FastBackstepping", "kp", self.kp)
        _check_gain("FastBackstepping", "kd", self.kd)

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

    kr: jax.Array = eqx.field(converter=_array, default=1.0)
    kp: jax.Array = eqx.field(converter=_array, default=0.0)
    tau: jax.Array = eqx.field(converter=_array, default=1.0)

    def __check_init__(self):
        _check_gain("SlowBackstepping", "kr", self.kr)
        _check_gain("SlowBackstepping", "kp", self.kp, semidefinite=True)
        if self.tau.shape != ():
            raise ValueError(f"SlowBackstepping.tau must be a scalar, got shape {self.tau.shape}")
        _check_gain("SlowBackstepping", "tau", self.tau)

    def acceleration(self, e, e_dot, qdd_d):
        """``qdd_s*``."""
        return backstepping_acceleration(e, e_dot, qdd_d, self.kp, self.kr, self.tau)

    def lyapunov(self, e, e_dot):
        """``V_3``."""
        return backstepping_lyapunov(e, e_dot, self.kp, self.kr, self.tau)


def _errors(q, qd, ref):
    q_d, qd_d, qdd_d = ref
    return q - q_d, qd - qd_d, qdd_d


class SPTController(eqx.Module):
    r"""The composite singular-perturbation controller ``u = [u_f on F; u_s on S]``.

    ``lam`` in (0, 1) weighs the composite Lyapunov function
    ``Sigma = (1 - lam) V_2 + lam V_3`` (it does not mix the torques; see CONTROL.md).

    All methods take the sampled mass matrix ``M`` and forces ``s`` (from
    :func:`soro_spt.mass_and_forces`) and the evaluated reference
    ``ref = (q^d, qd^d, qdd^d)``; vectors are full ``(6N,)`` unless named ``_f``/``_s``.
    """

    partition: Partition
    fast: FastBackstepping
    slow: SlowBackstepping = eqx.field(default_factory=SlowBackstepping)
    lam: jax.Array = eqx.field(converter=_array, default=0.5)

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
        _check_gain_dim("SPTController.fast", "kp", self.fast.kp, df)
        _check_gain_dim("SPTController.fast", "kd", self.fast.kd, df)
        _check_gain_dim("SPTController.slow", "kr", self.slow.kr, ds)
        _check_gain_dim("SPTController.slow", "kp", self.slow.kp, ds)
        if self.lam.shape != ():
            raise ValueError(f"SPTController.lam must be a scalar, got shape {self.lam.shape}")
        v = _concrete(self.lam)
        if v is not None and not 0 < float(v) < 1:
            raise ValueError(f"SPTController.lam must lie in (0, 1), got {float(v)}")

    # -- the pieces of the multi-rate law
    def eps(self, M):
        """``eps = ||M^p||_F / ||M^c||_F`` (the fast time scale)."""
        return perturbation_ratio(self.partition, M)

    def fast_acceleration(self, q, qd, ref, eps):
        """``qdd_f*`` ``(6 n_f,)`` at time scale ``eps``."""
        e, e_dot, qdd_d = (split(self.partition, x)[0] for x in _errors(q, qd, ref))
        return self.fast.acceleration(e, e_dot, qdd_d, eps)

    def slow_acceleration(self, q, qd, ref):
        """``qdd_s*`` ``(6 n_s,)``."""
        e, e_dot, qdd_d = (split(self.partition, x)[1] for x in _errors(q, qd, ref))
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
        (e_f, e_s), (ed_f, ed_s) = (split(self.partition, x) for x in _errors(q, qd, ref)[:2])
        V2 = self.fast.lyapunov(e_f, ed_f, self.eps(M))
        V3 = self.slow.lyapunov(e_s, ed_s)
        return V2, V3, (1 - self.lam) * V2 + self.lam * V3


# ---------------------------------------------------------------- PD baseline

def gravity_and_tip(arm: Arm, q):
    """``Q_g(q) + Q_tip(q) = s(q, 0) + K (q - q*)`` (gravity, buoyancy and tip load)."""
    return noncontrol_forces(arm, q, jnp.zeros_like(q)) + arm.stiffness * (q - rest_strain(arm))


class PDController(eqx.Module):
    r"""Single-layer PD with compensation (CONTROL.md):
    ``u = -Kp (q - q^d) - Kd (qd - qd^d) + K (q^d - q*) - Q_g(q) - Q_tip(q)``.

    For a set point ``qd^d = 0`` and ``V = 1/2 qd^T M qd + 1/2 e^T (Kp + K) e`` is a
    Lyapunov function. Gains: scalar, ``(6N,)`` or ``(6N, 6N)``, SPD.
    """

    kp: jax.Array = eqx.field(converter=_array)
    kd: jax.Array = eqx.field(converter=_array)

    def __check_init__(self):
        _check_gain("PDController", "kp", self.kp)
        _check_gain("PDController", "kd", self.kd)

    def check_arm(self, arm: Arm) -> None:
        _check_gain_dim("PDController", "kp", self.kp, arm.dof)
        _check_gain_dim("PDController", "kd", self.kd, arm.dof)

    def control(self, arm: Arm, q, qd, ref):
        e, e_dot, _ = _errors(q, qd, ref)
        q_d = ref[0]
        return (-_apply(self.kp, e) - _apply(self.kd, e_dot)
                + arm.stiffness * (q_d - rest_strain(arm)) - gravity_and_tip(arm, q))

    def lyapunov(self, arm: Arm, M, q, qd, ref):
        """``V = 1/2 e_dot^T M e_dot + 1/2 e^T (Kp + K) e``."""
        e, e_dot, _ = _errors(q, qd, ref)
        return 0.5 * e_dot @ M @ e_dot + 0.5 * (_quad(self.kp, e) + e @ (arm.stiffness * e))
