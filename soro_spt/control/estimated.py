r"""A state estimate for a sampled controller: what it reads, filtered and predicted.

A digital controller measures the arm with noise and acts on a sample that is
``d`` fast periods old (``simulate(..., noise=, delay=)``). :class:`Estimated` wraps
any :class:`~soro_spt.control.Controller` and passes it, at every sample, an
estimate of the *current* state instead of the raw measurement; nothing in the
simulator changes. Its estimator state travels in the held pytree, so the loop
vmaps and differentiates as before.

**The estimator** (docs/sampled_data.md, "Noise and delay"): a constant-gain
Kalman filter on the controller's model, with the delay in its state. Its state
is ``X_k = (x_k, x_{k-1}, ..., x_{k-d}, a_k)``: the arm's ``x = (q, qd)`` at the
last ``d + 1`` samples and an acceleration disturbance ``a`` (what the model gets
wrong, e.g. a wrong stiffness or weight, as a slowly varying acceleration). At
every fast sample ``k``, with the measurement ``y_k`` of ``x_{k-d}``:

1. *prediction* over the last fast period, the torque ``u_{k-1}`` written there
   held: ``x_k^- = x_{k-1} + Psi f_m(x_{k-1}, u_{k-1}, a_{k-1})``, ``f_m = (qd,
   M_m^{-1} (s_m + u) + a)`` the model's field at the estimate and
   ``Psi = h phi_1(h J)`` (``phi_1(z) = (e^z - 1) / z``) with ``J`` the model's
   Jacobian at the design point: an exponential Euler step, exact for the model
   linearised there and stable on its stiff viscoelastic modes (``|lambda| h`` ~ 11
   on experiment 1's arm at 10 ms, where an explicit step is not);
2. *correction* of every entry of ``X`` by the innovation ``y_k - x_{k-d}^-``,
   through the steady-state Kalman gain ``L`` of the model linearised at the design
   point (:func:`kalman_gain`: the filter's Riccati equation, solved by doubling);
3. the inner controller samples at ``x_k`` (the current state: the delay is
   predicted away), and the torque it writes is kept for the next prediction.

**Tuning** (:meth:`Estimated.design`): ``q_std``, ``qd_std`` are the measurement
noise the filter assumes (the sensor's); ``acceleration_std`` (strain/s^2) is the
white acceleration the model misses between two samples (its inaccuracy away from
the design point); ``disturbance_std`` (strain/s^2 per sample) is how fast the
estimated disturbance may move (the model error changes with the configuration).
Smaller process noise trusts the model more: less noise in the estimate, more
lag and bias under model error.

:class:`Reader` is the base of a controller that substitutes what its inner
controller reads (also the analysis's model of the sensor:
:func:`soro_spt.analysis.period_map` with ``delay=``).
"""

from __future__ import annotations

import abc
import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from ..arm import Arm, as_float_array, concrete
from ..terms import ModelTerms
from .protocol import Controller

__all__ = ["Reader", "ReadingHeld", "Estimated", "EstimatorState", "kalman_gain",
           "filter_riccati", "delay_periods", "check_noise_levels"]


def delay_periods(delay, h_fast, who: str) -> int:
    """``delay`` (s) as a whole number of fast periods ``h_fast`` (s); ``ValueError``
    naming ``who``'s argument otherwise."""
    try:
        d, h = float(delay), float(h_fast)
    except (TypeError, ValueError):
        raise ValueError(f"{who}: delay must be a number of seconds (a whole number of fast "
                         f"periods), got {delay!r}") from None
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"{who}: h_fast must be a number > 0 (s), got {h_fast!r}")
    if not math.isfinite(d) or d < 0:
        raise ValueError(f"{who}: delay must be a finite number >= 0 s, got {delay!r}")
    k = round(d / h)
    if abs(d / h - k) > 1e-9 * max(1.0, d / h):
        raise ValueError(f"{who}: delay must be a whole number of fast periods (h_fast = "
                         f"{h:g} s), got delay = {d:g} s ({d / h:.6g} periods)")
    return int(k)


def check_noise_levels(who: str, n: int, *, positive: bool = False, **levels):
    """Each of ``levels`` (e.g. ``q_std=``, ``qd_std=``) as a ``(n,)`` float array:
    a scalar or ``(n,)``, finite and ``>= 0`` (``> 0`` with ``positive``), checked when
    concrete; ``ValueError`` naming the argument, what it must be and what it is."""
    out = []
    for name, value in levels.items():
        try:
            v = as_float_array(value)
        except (TypeError, ValueError):
            raise ValueError(f"{who}: {name} must be a number or a ({n},) array of standard "
                             f"deviations, got {value!r}") from None
        if v.shape not in ((), (n,)):
            raise ValueError(f"{who}: {name} must be a scalar or have shape ({n},), got shape "
                             f"{v.shape}")
        c = concrete(v)
        if c is not None:
            bad = ~np.isfinite(c) | ((c <= 0) if positive else (c < 0))
            if np.any(bad):
                raise ValueError(f"{who}: {name} must be finite and {'> 0' if positive else '>= 0'}"
                                 f", got {c.tolist()}")
        out.append(jnp.broadcast_to(v, (n,)))
    return out


class ReadingHeld(eqx.Module):
    """What a :class:`Reader` holds: the inner controller's held pytree ``inner``, the
    reader's own ``state``, the state ``q``, ``qd`` the inner controller read at the last
    fast sample and the torque ``u`` it wrote there (before saturation)."""

    inner: object
    state: object
    q: jax.Array
    qd: jax.Array
    u: jax.Array

    def restarted(self, t1) -> "ReadingHeld":
        """The same memory for a run that restarts its clock at 0 after ``t1`` s (the inner
        controller's held times shifted)."""
        shift = getattr(self.inner, "restarted", None)
        return self if shift is None else dataclasses.replace(self, inner=shift(t1))


class Reader(Controller):
    """A controller around ``inner`` that passes it another state than the one sampled.

    Subclasses say what the inner controller reads (:meth:`read`) from the sampled
    ``(q, qd)`` and their own state (:meth:`start`; after the torque is written,
    :meth:`written`). The inner controller's layers sample at what was read, on the
    model terms there; the torque it writes at a fast sample is formed once there and
    held (``hold="torque"``). With ``hold="acceleration"`` the law between samples is
    the inner one re-formed at the plant's state, as the simulator does for any
    controller. Full plant only (no fast/slow coupling of its own).
    """

    inner: Controller

    slow_terms = ()

    def __check_init__(self):
        if not isinstance(self.inner, Controller):
            raise TypeError(f"{type(self).__name__}: inner must be a soro_spt.control."
                            f"Controller, got {type(self.inner).__name__}")

    @property
    def has_slow_layer(self) -> bool:
        return self.inner.has_slow_layer

    @abc.abstractmethod
    def start(self, terms, t, q, qd, ref):
        """The reader's state before the first sample."""

    @abc.abstractmethod
    def read(self, terms, t, q, qd, state):
        """``(q_read, qd_read, state')`` at a sample of ``(q, qd)`` (pure: the slow and the
        fast layer of one instant read the same)."""

    def written(self, state, u):
        """The reader's state after the inner controller wrote ``u`` (default: as is)."""
        return state

    @staticmethod
    def terms_at(terms, q, qd):
        """The model of ``terms`` at ``(q, qd)``."""
        return ModelTerms(terms.arm, q, qd, terms.actuation)

    def check(self, arm) -> None:
        self.inner.check(arm)

    def init(self, terms, t, q, qd, ref):
        return ReadingHeld(inner=self.inner.init(terms, t, q, qd, ref),
                           state=self.start(terms, t, q, qd, ref), q=q, qd=qd,
                           u=jnp.zeros_like(q))

    def sample_slow(self, terms, t, q, qd, ref, held):
        q_r, qd_r, _ = self.read(terms, t, q, qd, held.state)
        inner = self.inner.sample_slow(self.terms_at(terms, q_r, qd_r), t, q_r, qd_r, ref,
                                       held.inner)
        return dataclasses.replace(held, inner=inner)

    def sample_fast(self, terms, t, q, qd, ref, held):
        q_r, qd_r, state = self.read(terms, t, q, qd, held.state)
        at = self.terms_at(terms, q_r, qd_r)
        inner = self.inner.sample_fast(at, t, q_r, qd_r, ref, held.inner)
        u = self.inner.held_torque(at, q_r, qd_r, inner)
        return ReadingHeld(inner=inner, state=self.written(state, u), q=q_r, qd=qd_r, u=u)

    def held_torque(self, terms, q, qd, held):
        return held.u

    def torque(self, terms, q, qd, held):
        return self.inner.torque(terms, q, qd, held.inner)

    def feedback_gains(self, terms):
        return self.inner.feedback_gains(terms)

    def diagnostics(self, terms, q, qd, ref, held) -> dict:
        return self.inner.diagnostics(self.terms_at(terms, held.q, held.qd), held.q, held.qd,
                                      ref, held.inner)


# ---------------------------------------------------------------- the filter's design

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


def _exponential_step(J, h):
    """``(e^{hJ}, h phi_1(hJ))`` from one matrix exponential of ``[[hJ, hI], [0, 0]]``."""
    m = J.shape[0]
    top = jnp.concatenate([h * J, h * jnp.eye(m, dtype=J.dtype)], 1)
    E = jsl.expm(jnp.concatenate([top, jnp.zeros_like(top)], 0))
    return E[:m, :m], E[:m, m:]


def _augmented(Phi, Psi, n, d):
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


@eqx.filter_jit
def _design(model, q0, h, q_std, qd_std, acc, dist, d: int, iterations: int, substeps: int):
    """``(L, Psi)`` of :meth:`Estimated.design`, ``Psi`` of one substep (one compiled
    program per arm shape, delay and substeps; the model, the noise levels and ``h``
    traced)."""
    n = model.dof
    y0 = jnp.concatenate([q0, jnp.zeros_like(q0)])
    u0 = -ModelTerms(model, q0, jnp.zeros_like(q0)).s  # holds the model at q_design
    J = jax.jacfwd(_model_field(model, u0))(y0)
    # The filter's model over the period: substeps of the frozen exponential Euler are
    # exact for the linearised model, so their product is the one-period step.
    Phi, Psi = _exponential_step(J, h)
    _, Psi_sub = _exponential_step(J, h / substeps)
    A, C, B_w = _augmented(Phi, Psi, n, d)
    nx = 2 * n
    Q = B_w @ jnp.diag(acc**2) @ B_w.T
    Q = Q.at[nx * (d + 1):, nx * (d + 1):].add(jnp.diag(dist**2))
    R = jnp.diag(jnp.concatenate([q_std**2, qd_std**2]))
    return kalman_gain(A, C, Q, R, iterations), Psi_sub


class EstimatorState(eqx.Module):
    """The estimator's state in the held pytree: ``x`` ``(d + 1, 2n)``, the estimated
    ``(q, qd)`` at the last ``d + 1`` samples, newest first; ``a`` ``(n,)``, the estimated
    acceleration disturbance; ``u`` ``(n,)``, the torque written at the last sample (after
    the estimator's saturation); ``started``: whether a sample was taken (the first one
    predicts nothing)."""

    x: jax.Array
    a: jax.Array
    u: jax.Array
    started: jax.Array


def _saturate(u, u_max):
    return u if u_max is None else jnp.clip(u, -u_max, u_max)


class Estimated(Reader):
    r"""``inner`` sampling an estimate of the current state (module docstring).

    Build it with :meth:`design` (the gain from the controller's model). Fields:
    ``inner``; ``gain`` ``((d + 1) 2n + n, 2n)``, the Kalman gain ``L``; ``step``
    ``(2n, 2n)``, ``Psi = tau phi_1(tau J)`` of one substep ``tau = h / substeps`` of
    the prediction; ``u_max``: the saturation the estimator assumes for the torque it
    predicts with (``None``: none; pass the simulator's ``u_max``); ``delay``: the
    measurement delay in fast periods (static; the simulator's ``delay / h_fast``);
    ``substeps``: exponential Euler steps per period of the prediction (static).
    """

    gain: jax.Array
    step: jax.Array
    u_max: jax.Array | None = None
    delay: int = eqx.field(static=True, default=0)
    substeps: int = eqx.field(static=True, default=1)

    def __check_init__(self):
        if not (isinstance(self.delay, int) and self.delay >= 0):
            raise ValueError(f"Estimated: delay must be a whole number >= 0 of fast periods, "
                             f"got {self.delay!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"Estimated: substeps must be an integer >= 1, got "
                             f"{self.substeps!r}")
        nx = self.step.shape[-1]
        if self.step.shape != (nx, nx) or nx % 12:
            raise ValueError(f"Estimated: step must be a (2n, 2n) matrix for n = 6N strains, "
                             f"got shape {self.step.shape}")
        n = nx // 2
        want = (nx * (self.delay + 1) + n, nx)
        if self.gain.shape != want:
            raise ValueError(f"Estimated: gain must have shape {want} for delay = {self.delay} "
                             f"and {n} strains, got shape {self.gain.shape}")

    @classmethod
    def design(cls, inner: Controller, model: Arm, reference, *, h_fast: float,
               q_std, qd_std, delay: float = 0.0, acceleration_std=1.0,
               disturbance_std=0.1, u_max=None, q_design=None, substeps: int = 4,
               iterations: int = 64):
        r"""The estimator of ``inner`` on ``model`` (the controller's arm), linearised at
        ``q_design`` (default the reference at 0, a set point) at rest under the torque
        that holds the model there.

        **Arguments:**

        - ``h_fast``: the fast period (s); ``delay``: the measurement delay (s, a whole
          number of fast periods, the simulator's).
        - ``q_std``, ``qd_std``: the measurement noise the filter assumes (scalars or
          ``(6N,)``, > 0).
        - ``acceleration_std``: the white acceleration (strain/s^2) the model misses over
          a period; ``disturbance_std``: the random walk of the estimated disturbance
          (strain/s^2 per sample). Both > 0; module docstring, "Tuning".
        - ``u_max``: the simulator's saturation, if any.
        - ``substeps``: exponential Euler steps of the prediction per period (each one
          evaluation of the model's forward dynamics at the estimate).
        - ``iterations``: doubling steps of the Riccati equation.

        Traceable in ``model`` and the noise levels (e.g. under ``eqx.filter_vmap`` over
        models); the shapes and ``delay`` are static.
        """
        if not isinstance(inner, Controller):
            raise TypeError(f"Estimated.design: inner must be a soro_spt.control.Controller, "
                            f"got {type(inner).__name__}")
        if not isinstance(model, Arm):
            raise TypeError(f"Estimated.design: model must be a soro_spt.Arm, got "
                            f"{type(model).__name__}")
        d = delay_periods(delay, h_fast, "Estimated.design")
        n = model.dof
        q_std, qd_std = check_noise_levels("Estimated.design", n, positive=True,
                                           q_std=q_std, qd_std=qd_std)
        acc, dist = check_noise_levels("Estimated.design", n, positive=True,
                                       acceleration_std=acceleration_std,
                                       disturbance_std=disturbance_std)
        for name, k in (("iterations", iterations), ("substeps", substeps)):
            if isinstance(k, bool) or not (isinstance(k, int) and k >= 1):
                raise ValueError(f"Estimated.design: {name} must be an integer >= 1, got {k!r}")
        q0 = as_float_array(reference(0.0)[0] if q_design is None else q_design)
        if q0.shape != (n,):
            raise ValueError(f"Estimated.design: q_design must have shape ({n},), got shape "
                             f"{q0.shape}")
        if u_max is not None:
            u_max = jnp.broadcast_to(as_float_array(u_max), (n,))
        L, Psi = _design(model, q0, jnp.asarray(float(h_fast), q0.dtype), q_std, qd_std, acc,
                         dist, d, iterations, substeps)
        return cls(inner, gain=L, step=Psi, u_max=u_max, delay=d, substeps=substeps)

    # -- the Reader hooks
    def start(self, terms, t, q, qd, ref):
        x = jnp.concatenate([q, qd])
        return EstimatorState(x=jnp.tile(x, (self.delay + 1, 1)), a=jnp.zeros_like(q),
                              u=jnp.zeros_like(q), started=jnp.asarray(False))

    def predict(self, terms, state):
        """``x_k^-``: the last estimate advanced over one period under the torque written
        there (``substeps`` exponential Euler steps on the model's field, the disturbance
        added)."""
        n = state.a.shape[0]

        def substep(_, x):
            acc = self.terms_at(terms, x[:n], x[n:]).accelerations(state.u) + state.a
            return x + self.step @ jnp.concatenate([x[n:], acc])

        x = state.x[0]
        moved = jax.lax.fori_loop(0, self.substeps, substep, x)
        return jnp.where(state.started, moved, x)

    def read(self, terms, t, q, qd, state):
        n = q.shape[0]
        d = self.delay
        history = jnp.concatenate([self.predict(terms, state)[None], state.x[:d]], 0)
        innovation = jnp.concatenate([q, qd]) - history[d]
        dx = self.gain @ innovation
        history = history + dx[:2 * n * (d + 1)].reshape(history.shape)
        a = state.a + dx[2 * n * (d + 1):]
        x = history[0]
        return x[:n], x[n:], EstimatorState(x=history, a=a, u=state.u,
                                            started=jnp.asarray(True))

    def written(self, state, u):
        return dataclasses.replace(state, u=_saturate(u, self.u_max))

    def diagnostics(self, terms, q, qd, ref, held) -> dict:
        """The inner controller's diagnostics at the estimate, and ``estimate_gap``:
        ``max |x_k - y_k|``, the estimate's distance to the (noisy, delayed) measurement."""
        out = super().diagnostics(terms, q, qd, ref, held)
        gap = jnp.max(jnp.abs(jnp.concatenate([held.q - q, held.qd - qd])))
        return dict(out, estimate_gap=gap)
