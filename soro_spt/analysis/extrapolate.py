r"""A slow loop's settling time extrapolated from its linearisation at the target.

A loop that settles on a scale of minutes is simulated for a short horizon and then
continued by its linearisation. For a controller whose law is continuous (re-formed at
the current state: ``control(arm, q, qd, ref)``, e.g. the PD baseline under
``hold="acceleration"``), the closed loop is the vector field ``(q, qd) -> (qd,
qdd(q, qd, u(q, qd)))``; :func:`continuous_modes` differentiates it at the target by
``jax.jacfwd`` (exact, no step) and gives its eigenvalues and eigenvectors.
:func:`linear_settling` continues an error ``y_T`` at ``t_T`` along those modes to the
last time it leaves the band.

(The sampled loop's map, :func:`~soro_spt.analysis.period_map`, has the same modes for
such a law, ``mu = exp(lambda h)``, but differentiates every solver step of a period:
on the 6-piece paper arm under PD it took minutes where this takes seconds, and its
perturbation of ``qd`` (``step`` times ``max(1, |z|)``) moves the slowest decay rate
by 0.2 % through the quadratic drag, whose derivative is zero only at rest.)
"""

from __future__ import annotations

import typing

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..forward_inverse import forward_dynamics

__all__ = ["LinearModes", "continuous_modes", "linear_settling", "wall_per_simulated_second"]


class LinearModes(typing.NamedTuple):
    """A loop linearised at its target ``y_d = (q^d, 0)``: ``y(tau) - y_d =
    Re(V diag(exp(lam tau)) V^-1 (y(0) - y_d))`` for the state ``y = (q, qd)``.

    ``lam``: the continuous-time eigenvalues (1/s); ``V``: the eigenvectors (columns);
    ``y_d``: the target's ``(q, qd)``.
    """

    lam: np.ndarray
    V: np.ndarray
    y_d: np.ndarray

    @property
    def slowest(self) -> dict:
        """The slowest mode: ``{"decay_rate": -Re lambda (1/s), "frequency": |Im lambda|
        (rad/s)}``."""
        rate = -self.lam.real
        k = int(np.argmin(rate))
        return dict(decay_rate=float(rate[k]), frequency=float(abs(self.lam[k].imag)))


@eqx.filter_jit
def _field_jacobian(arm, controller, reference, y):
    n = arm.dof

    def field(y):
        q, qd = y[:n], y[n:]
        u = controller.control(arm, q, qd, reference(0.0))
        return jnp.concatenate([qd, forward_dynamics(arm, q, qd, u)])

    return jax.jacfwd(field)(y)


def continuous_modes(arm, controller, reference) -> LinearModes:
    """The modes of a continuous closed loop linearised at the target ``(q^d, 0)``.

    **Arguments:** ``arm`` (plant and model), ``controller`` (a continuous law,
    ``controller.control(arm, q, qd, ref)``), ``reference`` (a set point). One compiled
    program per controller structure and arm shape (gains, arm parameters traced).

    **Returns:** :class:`LinearModes` (``y_d = (q^d, 0)``).
    """
    if not callable(getattr(controller, "control", None)):
        raise TypeError(f"continuous_modes: the controller must have a continuous law "
                        f"control(arm, q, qd, ref), got {type(controller).__name__}")
    q_d = np.asarray(reference(0.0)[0])
    y_d = np.concatenate([q_d, np.zeros_like(q_d)])
    J = np.asarray(_field_jacobian(arm, controller, reference, jnp.asarray(y_d)))
    lam, V = np.linalg.eig(J)
    return LinearModes(lam=lam, V=V, y_d=y_d)


def linear_settling(modes: LinearModes, y_T, t_T: float, threshold: float):
    """When the linearised loop, continued from ``y_T = (q, qd)`` at ``t_T``, settles.

    **Arguments:** ``modes``: :func:`continuous_modes`; ``y_T``: the state (``(2n,)``);
    ``t_T``: its time (s); ``threshold``: the band of ``max_i |q_i - q^d_i|``.

    **Returns:** ``(t, slowest)``: the last time the error exceeds ``threshold`` (``t_T``
    if it never does; ``None`` when a mode does not decay) and
    :attr:`LinearModes.slowest`.
    """
    lam, V, y_d = modes.lam, modes.V, modes.y_d
    n = y_d.size // 2
    c = np.linalg.solve(V, np.asarray(y_T) - y_d)
    W = V[:n] * c  # e(tau) = Re(W @ exp(lam tau))
    rate = -lam.real
    if rate.min() <= 0:
        return None, modes.slowest
    amp = np.abs(W)
    hi = 1.0
    while float(np.max(amp @ np.exp(-rate * hi))) > threshold and hi < 1e7:
        hi *= 2
    taus = np.linspace(0.0, hi, 20001)
    err = np.zeros_like(taus)
    for i in range(0, taus.size, 2000):
        block = taus[i:i + 2000]
        err[i:i + 2000] = np.max(np.abs((W @ np.exp(np.outer(lam, block))).real), 0)
    above = np.flatnonzero(err > threshold)
    tau = 0.0 if above.size == 0 else taus[min(above[-1] + 1, taus.size - 1)]
    return float(t_T + tau), modes.slowest


def wall_per_simulated_second(sol, wall: float) -> float:
    """A run's wall time per simulated second over its second half (after the start's
    transient), by the share of dynamics evaluations
    (:func:`~soro_spt.analysis.evaluation_weights`) there.

    **Arguments:** ``sol``: a concrete run; ``wall``: its wall time (s).
    """
    from .metrics import evaluation_weights

    w = evaluation_weights(sol)
    half = w.size // 2
    span = float(sol.ts[-1]) - float(sol.ts[half])
    return float(wall * w[half:].sum() / w.sum() / span)
