r"""The estimator's filter: the steady-state Kalman gain of the controller's model
linearised at a design point, with the measurement delay in the filter's state.

The model over one fast period ``h`` at rest at ``q_design`` under the torque that
holds it there: ``x+ = Phi x + Gamma (u + a)``, ``Phi = e^{hJ}``, ``[Phi | Psi]`` from
one matrix exponential (``Psi = h phi_1(hJ)``, ``Gamma`` its acceleration columns).
The filter's state ``X_k = (x_k, x_{k-1}, ..., x_{k-d}, a_k)``: the last ``d + 1``
states (a shift register) and a random-walk acceleration disturbance ``a``; the
measurement reads ``x_{k-d}`` (:func:`augmented`). Pure JAX: traces, vmaps and
differentiates in the model and the noise levels.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from ..arm import Arm, as_float_array, concrete
from ..terms import ModelTerms

__all__ = ["filter_riccati", "kalman_gain", "exponential_step", "augmented",
           "jacobian_at_rest", "stiffest_rate", "rk4_substeps", "design_substeps",
           "delayed_filter", "check_path", "interpolated_gain"]


def filter_riccati(A, C, Q, R, iterations: int = 64):
    r"""The prior covariance ``P`` of the steady-state Kalman filter of
    ``x+ = A x + w``, ``y = C x + v`` (``w ~ N(0, Q)``, ``v ~ N(0, R)``):

        P = A P A^T - A P C^T (C P C^T + R)^{-1} C P A^T + Q

    by the structure-preserving doubling algorithm (quadratic convergence; a fixed
    number of iterations, so it traces, vmaps and differentiates). Pure JAX.
    """
    A, C, Q, R = (jnp.asarray(x) for x in (A, C, Q, R))
    G = C.T @ jnp.linalg.solve(R, C)
    eye = jnp.eye(A.shape[0], dtype=A.dtype)

    def step(_, carry):
        Ak, Gk, Hk = carry
        W = eye + Gk @ Hk
        WA = jnp.linalg.solve(W, Ak)          # W^{-1} A_k
        WG = jnp.linalg.solve(W, Gk)          # W^{-1} G_k
        return Ak @ WA, Gk + Ak @ WG @ Ak.T, Hk + Ak.T @ Hk @ WA

    # The filter's equation is the control one for (A^T, C^T).
    _, _, P = jax.lax.fori_loop(0, iterations, step, (A.T, G, Q))
    return 0.5 * (P + P.T)


def kalman_gain(A, C, Q, R, iterations: int = 64):
    """The steady-state measurement-update gain ``L = P C^T (C P C^T + R)^{-1}``
    (``P``: :func:`filter_riccati`), so that ``x_k = x_k^- + L (y_k - C x_k^-)``."""
    P = filter_riccati(A, C, Q, R, iterations)
    S = C @ P @ C.T + jnp.asarray(R)
    return jnp.linalg.solve(S, C @ P).T


def _model_field(model: Arm, u):
    n = model.dof

    def field(y):
        return jnp.concatenate([y[n:], ModelTerms(model, y[:n], y[n:]).accelerations(u)])

    return field


def exponential_step(J, h):
    """``(e^{hJ}, h phi_1(hJ))`` from one matrix exponential of ``[[hJ, hI], [0, 0]]``."""
    m = J.shape[0]
    top = jnp.concatenate([h * J, h * jnp.eye(m, dtype=J.dtype)], 1)
    E = jsl.expm(jnp.concatenate([top, jnp.zeros_like(top)], 0))
    return E[:m, :m], E[:m, m:]


def augmented(Phi, Psi, n, d):
    """The filter's linear model in ``X = (x_k, ..., x_{k-d}, a_k)``: ``(A, C, B_w)``,
    ``B_w`` the acceleration-noise input of ``x_k``."""
    nx = 2 * n
    N = nx * (d + 1) + n
    Gamma = Psi[:, n:]  # acceleration -> state over one period
    A = jnp.zeros((N, N), Phi.dtype)
    A = A.at[:nx, :nx].set(Phi).at[:nx, nx * (d + 1):].set(Gamma)
    for j in range(d):  # the shift register of past states
        A = A.at[nx * (j + 1):nx * (j + 2), nx * j:nx * (j + 1)].set(jnp.eye(nx, dtype=Phi.dtype))
    A = A.at[nx * (d + 1):, nx * (d + 1):].set(jnp.eye(n, dtype=Phi.dtype))
    C = jnp.zeros((nx, N), Phi.dtype).at[:, nx * d:nx * (d + 1)].set(jnp.eye(nx, dtype=Phi.dtype))
    B_w = jnp.zeros((N, n), Phi.dtype).at[:nx].set(Gamma)
    return A, C, B_w


def jacobian_at_rest(model, q0):
    """The model's field's Jacobian at ``(q0, 0)`` under the torque that holds it there."""
    y0 = jnp.concatenate([q0, jnp.zeros_like(q0)])
    u0 = -ModelTerms(model, q0, jnp.zeros_like(q0)).s
    return jax.jacfwd(_model_field(model, u0))(y0)


@eqx.filter_jit
def stiffest_rate(model, q0):
    """``max |lambda|`` of the model's field at rest at ``q0``."""
    return jnp.max(jnp.abs(jnp.linalg.eigvals(jacobian_at_rest(model, q0))))


@eqx.filter_jit
def delayed_filter(model, q0, h, q_std, qd_std, acc, dist, d: int, iterations: int, substeps: int):
    """``(L, Psi)`` of :meth:`Estimated.design`, ``Psi`` of one substep (one compiled
    program per arm shape, delay and substeps; the model, the noise levels and ``h``
    traced)."""
    n = model.dof
    J = jacobian_at_rest(model, q0)
    # The filter's model over the period: substeps of the frozen exponential Euler are
    # exact for the linearised model, so their product is the one-period step.
    Phi, Psi = exponential_step(J, h)
    _, Psi_sub = exponential_step(J, h / substeps)
    A, C, B_w = augmented(Phi, Psi, n, d)
    nx = 2 * n
    Q = B_w @ jnp.diag(acc**2) @ B_w.T
    Q = Q.at[nx * (d + 1):, nx * (d + 1):].add(jnp.diag(dist**2))
    R = jnp.diag(jnp.concatenate([q_std**2, qd_std**2]))
    return kalman_gain(A, C, Q, R, iterations), Psi_sub


def rk4_substeps(model, q, h_fast: float) -> int:
    """The fewest RK4 steps per period ``h_fast`` that resolve the stiffest mode of
    ``model`` at rest at ``q`` (``(6N,)``, or ``(K, 6N)``: the stiffest of the points):
    ``ceil(|lambda_max| h_fast / 2.5)`` (the method's limit is 2.78). Concrete only."""
    q = as_float_array(q)
    lam = max(float(stiffest_rate(model, p)) for p in (q[None] if q.ndim == 1 else q))
    return max(1, math.ceil(lam * float(h_fast) / 2.5))


def check_path(q_design, t_design, n: int, who: str):
    """The times of a gain along a path: ``q_design`` ``(K, n)``, ``K >= 2``, and
    ``t_design`` ``(K,)``, finite and increasing (checked when concrete); ``ValueError``
    naming ``who`` otherwise."""
    times = None if t_design is None else as_float_array(t_design)
    q = jnp.asarray(q_design)
    if times is None or q.ndim != 2 or q.shape[1:] != (n,) or times.shape != (
            q.shape[0],) or q.shape[0] < 2:
        raise ValueError(f"{who}: a gain along a path takes q_design of shape (K, {n}), "
                         f"K >= 2, and t_design of shape (K,), got {q.shape} and "
                         f"{None if times is None else times.shape}")
    tc = concrete(times)
    if tc is not None and not (np.all(np.isfinite(tc)) and np.all(np.diff(tc) > 0)):
        raise ValueError(f"{who}: t_design must be finite and increasing, got {tc.tolist()}")
    return times


def interpolated_gain(gains, times, t):
    """``gains`` ``(K, ...)`` at the increasing ``times`` ``(K,)``, linearly interpolated
    at ``t`` (constant outside ``[times[0], times[-1]]``)."""
    eye = jnp.eye(times.shape[0], dtype=gains.dtype)
    w = jax.vmap(lambda e: jnp.interp(t, times, e))(eye)  # hat functions
    return jnp.tensordot(w, gains, 1)


def design_substeps(model, q, h_fast: float, substeps, predictor: str, who: str) -> int:
    """The predictor's steps per period: given, or for RK4 the fewest that resolve the
    model's stiffest mode at ``q`` (:func:`rk4_substeps`; a given count below it is an
    error, a traced model needs it given), for the exponential predictor 4."""
    if predictor == "exponential":
        return 4 if substeps is None else substeps
    if concrete(model.young) is None or concrete(q) is None:
        if substeps is None:
            raise ValueError(f"{who}: substeps must be given for a traced model (the RK4 "
                             f"predictor's steps resolve its stiffest mode: "
                             f"Estimated.substeps_for of the stiffest member)")
        return substeps
    need = rk4_substeps(model, q, h_fast)
    if substeps is not None and substeps < need:
        raise ValueError(f"{who}: substeps = {substeps} RK4 steps of "
                         f"{float(h_fast) / substeps:g} s do not resolve the model's stiffest "
                         f"mode at the design point: at least {need} needed "
                         f"(Estimated.substeps_for)")
    return need if substeps is None else substeps
