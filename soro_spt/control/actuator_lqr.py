r"""A digital linear-quadratic regulator for a few bounded actuators.

Collocated PD on the actuators (:mod:`~soro_spt.control.actuator_pid`) damps only what
the actuators' lengths see, at the rate the sampled loop allows; on the paper's heavy
arm under water the sway of the whole arm (a period of about 2 s) is left with the
material's damping and decays over tens of seconds. :class:`ActuatorLQR` designs the
feedback on the sampled loop itself: at the target ``q*`` with its admissible efforts
``a*`` (:func:`~soro_spt.actuation.efforts_for_shape`), the plant linearised in
``x = (q - q*, qd)`` with the efforts held over a period ``h`` (zero-order hold),

    x_{k+1} = A_d x_k + B_d (a_k - a*),
    A_d = exp(A h),  B_d = int_0^h exp(A s) ds B_c,
    A = [[0, I], [-M^{-1} H, -M^{-1} Y]],   B_c = [[0], [M^{-1} B(q*)]],

``H = -d(s(q, 0) + B(q) a*)/dq`` at ``q*`` (elastic, gravity, tip load and the
actuators' own stiffness), ``Y`` the viscous damping (drag is quadratic: nothing at
rest), and the gain minimising ``sum_k x_k^T Q x_k + (a_k - a*)^T R (a_k - a*)`` (the
discrete algebraic Riccati equation, SciPy),

    a_k = clip(a* - K x_k, lower, upper),   K = (R + B_d^T P B_d)^{-1} B_d^T P A_d.

``Q = blkdiag(H_s, M) / 2`` (twice the energy of the error, ``H_s`` the symmetric part of
``H``) and ``R = rho diag(a_typ)^-2 E_typ``: ``rho`` (default 1) trades efforts for
settling; ``a_typ`` the efforts that bend the arm by a radian
(:func:`~soro_spt.actuation.typical_efforts`) and ``E_typ`` the elastic energy of that
bend. The design is a NumPy/SciPy computation at a concrete target (not traced);
the law itself is an array leaf like every gain (batches stack designs). Local: the
linearisation holds near the target, and clipped efforts leave it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..arm import as_float_array
from .protocol import Controller

__all__ = ["ActuatorLQR", "sampled_linearisation"]


@eqx.filter_jit
def _linearisation(arm, actuation, q, a):
    from ..dynamics import mass_matrix, noncontrol_forces

    def static_force(q):
        return noncontrol_forces(arm, q, jnp.zeros_like(q)) + actuation.forces(arm, q, a)

    H = -jax.jacfwd(static_force)(q)
    Y = -jax.jacfwd(lambda qd: noncontrol_forces(arm, q, qd))(jnp.zeros_like(q))
    return mass_matrix(arm, q), H, Y, actuation.matrix(arm, q)


def sampled_linearisation(arm, actuation, q_target, efforts, h: float):
    """``(A_d, B_d, M, H)``: the plant at ``q_target`` with ``efforts`` linearised in
    ``x = (q - q*, qd)`` with the efforts' deviation held over ``h`` (module docstring);
    NumPy arrays."""
    import scipy.linalg as sla

    M, H, Y, B = (np.asarray(x) for x in _linearisation(
        arm, actuation, jnp.asarray(q_target, jnp.result_type(float)), jnp.asarray(efforts)))
    n, m = M.shape[0], B.shape[1]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ H, -Minv @ Y]])
    Bc = np.vstack([np.zeros((n, m)), Minv @ B])
    aug = np.zeros((2 * n + m, 2 * n + m))
    aug[:2 * n, :2 * n], aug[:2 * n, 2 * n:] = A * h, Bc * h
    E = sla.expm(aug)
    return E[:2 * n, :2 * n], E[:2 * n, 2 * n:], M, H


class ActuatorLQR(Controller):
    """``a = clip(a* - K (q - q*, qd))`` (module docstring); build with :meth:`design`.

    ``gain`` (m, 12N), ``feedforward`` ``a*`` (m,), ``target`` ``q*`` (6N,)."""

    gain: jax.Array = eqx.field(converter=as_float_array)
    feedforward: jax.Array = eqx.field(converter=as_float_array)
    target: jax.Array = eqx.field(converter=as_float_array)

    commands = "efforts"

    @classmethod
    def design(cls, arm, actuation, q_target, h: float, *, rho: float = 1.0) -> "ActuatorLQR":
        """The regulator of ``q_target`` for efforts held ``h`` s (module docstring)."""
        import scipy.linalg as sla

        from ..actuation import efforts_for_shape, typical_efforts

        if not (isinstance(h, (int, float)) and h > 0):
            raise ValueError(f"h must be a number > 0 (the hold, s), got {h!r}")
        if not (isinstance(rho, (int, float)) and rho > 0):
            raise ValueError(f"rho must be a number > 0, got {rho!r}")
        q_t = jnp.asarray(q_target, jnp.result_type(float))
        a_star = efforts_for_shape(arm, actuation, q_t).efforts
        Ad, Bd, M, H = sampled_linearisation(arm, actuation, q_t, a_star, h)
        n = M.shape[0]
        Hs = 0.5 * (H + H.T)
        Q = 0.5 * np.block([[Hs, np.zeros((n, n))], [np.zeros((n, n)), M]])
        a_typ = np.asarray(typical_efforts(arm, actuation))
        bend = float(arm.young * arm.second_moment / arm.length)  # energy of 1 rad over L, x2
        R = rho * 0.5 * bend * np.diag(a_typ ** -2.0)
        P = sla.solve_discrete_are(Ad, Bd, Q, R)
        K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        return cls(gain=K, feedforward=np.asarray(a_star), target=np.asarray(q_t))

    def closed_loop(self, arm, actuation, h: float) -> np.ndarray:
        """``A_d - B_d K``: the designed sampled loop's matrix (its spectral radius < 1)."""
        Ad, Bd, _, _ = sampled_linearisation(arm, actuation, self.target, self.feedforward, h)
        return Ad - Bd @ np.asarray(self.gain)

    def check(self, arm) -> None:
        if self.target.shape != (arm.dof,) or self.gain.shape[-1] != 2 * arm.dof:
            raise ValueError(f"ActuatorLQR was designed for another arm: target shape "
                             f"{self.target.shape}, gain shape {self.gain.shape}, the arm has "
                             f"{arm.dof} strains")

    def check_actuation(self, actuation) -> None:
        if self.gain.shape[-2] != actuation.size:
            raise ValueError(f"ActuatorLQR.gain has {self.gain.shape[-2]} rows, the actuation "
                             f"{actuation.size} efforts")

    def init(self, terms, t, q, qd, ref):
        return None

    def sample_fast(self, terms, t, q, qd, ref, held):
        return None

    def torque(self, terms, q, qd, held):
        x = jnp.concatenate([q - self.target, qd])
        return self.feedforward - self.gain @ x
