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
   held: ``x_k^-`` from ``x_{k-1}`` by ``substeps`` classical Runge-Kutta steps of the
   model's field ``f_m = (qd, M_m^{-1} (s_m + u) + a)`` at the estimate, the
   disturbance held (``predictor="rk4"``, default; its steps must resolve the model's
   stiff viscoelastic modes, ``|lambda| h / substeps < 2.78``: :meth:`Estimated.design`
   checks it at the design point), or by exponential Euler steps
   ``x + Psi f_m(x, u, a)``, ``Psi = tau phi_1(tau J)`` (``phi_1(z) = (e^z - 1) / z``)
   with ``J`` the model's Jacobian at the design point (``predictor="exponential"``:
   exact for the model linearised there and stable on its stiff modes at any step,
   but first-order away from it);
2. *correction* of every entry of ``X`` by the innovation ``y_k - x_{k-d}^-``,
   through the steady-state Kalman gain ``L`` of the model linearised at the design
   point (:func:`soro_spt.control.kalman.kalman_gain`: the filter's Riccati equation,
   solved by doubling);
3. the inner controller samples at ``x_k`` (the current state: the delay is
   predicted away), and the torque it writes is kept for the next prediction.

An inner controller that commands actuator efforts (``commands = "efforts"``, e.g.
:class:`~soro_spt.control.ActuatorLQR`) is estimated the same way: the prediction
applies its efforts, clipped to the actuators' bounds as the drive clips them, through
the model's actuators at the estimate (``B(x) a``; the simulator's ``model_actuation``,
else the plant's).

**A gain along a path** (``q_design`` ``(K, 6N)``, ``t_design`` ``(K,)``): a constant gain
holds the filter only near its design point (experiment 2's path: docs/sampled_data.md).
:meth:`design` then designs the gain at each of ``K`` configurations (e.g. points of
:meth:`ScheduledStrainRegulator.path`) and a sample ``t`` s after the first (counted in
fast periods) uses the gains interpolated in time, constant outside ``t_design``: gain
scheduling, computed before the run; not an extended Kalman filter.

**Tuning** (:meth:`Estimated.design`; docs/sampled_data.md, "The estimator"):
``q_std``, ``qd_std``, the sensor's noise; ``acceleration_std``, ``disturbance_std``,
the process noise (less trusts the model more: less noise, more lag and bias).

:class:`Reader` is the base of a controller that substitutes what its inner
controller reads (also the analysis's model of the sensor:
:func:`soro_spt.analysis.period_map` with ``delay=``).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp

from ..arm import Arm, as_float_array
from .kalman import (check_path, delayed_filter, design_substeps, interpolated_gain,
                     rk4_substeps)
from .protocol import Controller
from .reader import Reader, check_noise_levels, delay_periods

__all__ = ["Estimated", "EstimatorState", "PREDICTORS"]

#: How :class:`Estimated` predicts over a period: classical Runge-Kutta steps of the
#: model's field, or exponential Euler steps with its Jacobian at the design point.
PREDICTORS = ("rk4", "exponential")


class EstimatorState(eqx.Module):
    """The estimator's state in the held pytree: ``x`` ``(d + 1, 2n)``, the estimated
    ``(q, qd)`` at the last ``d + 1`` samples, newest first; ``a`` ``(n,)``, the estimated
    acceleration disturbance; ``u`` ``(n,)``, the torque written at the last sample (after
    the estimator's saturation); ``started``: whether a sample was taken (the first one
    predicts nothing); ``elapsed``: the time of the last sample after the first, held at
    the last time of a scheduled gain once it is reached (so a run's clock, and a
    linearisation over a period once the schedule is over, do not see it; 0 for a
    constant gain)."""

    x: jax.Array
    a: jax.Array
    u: jax.Array
    started: jax.Array
    elapsed: jax.Array


def _saturate(u, u_max):
    return u if u_max is None else jnp.clip(u, -u_max, u_max)


class Estimated(Reader):
    r"""``inner`` sampling an estimate of the current state (module docstring).

    Build it with :meth:`design` (the gain from the controller's model). Fields:
    ``inner``; ``gain`` ``((d + 1) 2n + n, 2n)``, the Kalman gain ``L`` (or ``(K, ...)``,
    one per time of ``gain_times`` ``(K,)``, increasing: the gain along a path, module
    docstring); ``step``
    ``(2n, 2n)``, ``Psi = tau phi_1(tau J)`` of one substep ``tau = h / substeps`` of
    the exponential predictor; ``h_fast``: the fast period (s); ``u_max``: the
    saturation the estimator assumes for the torque it predicts with (``None``: none;
    pass the simulator's ``u_max``); ``delay``: the measurement delay in fast periods
    (static; the simulator's ``delay / h_fast``); ``substeps``: prediction steps per
    period, ``predictor``: ``"rk4"`` or ``"exponential"`` (static; module docstring).
    """

    gain: jax.Array
    step: jax.Array
    h_fast: jax.Array = eqx.field(converter=as_float_array)
    u_max: jax.Array | None = None
    gain_times: jax.Array | None = None
    delay: int = eqx.field(static=True, default=0)
    substeps: int = eqx.field(static=True, default=1)
    predictor: str = eqx.field(static=True, default="rk4")

    def __check_init__(self):
        if not (isinstance(self.delay, int) and self.delay >= 0):
            raise ValueError(f"Estimated: delay must be a whole number >= 0 of fast periods, "
                             f"got {self.delay!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"Estimated: substeps must be an integer >= 1, got "
                             f"{self.substeps!r}")
        if self.predictor not in PREDICTORS:
            raise ValueError(f"Estimated: predictor must be one of {PREDICTORS}, got "
                             f"{self.predictor!r}")
        nx = self.step.shape[-1]
        if self.step.shape != (nx, nx) or nx % 12:
            raise ValueError(f"Estimated: step must be a (2n, 2n) matrix for n = 6N strains, "
                             f"got shape {self.step.shape}")
        n = nx // 2
        want = (nx * (self.delay + 1) + n, nx)
        if self.gain_times is not None:
            k = self.gain_times.shape
            if len(k) != 1 or k[0] < 2:
                raise ValueError(f"Estimated: gain_times must be a (K,) array, K >= 2, got "
                                 f"shape {k}")
            want = k + want
            if self.predictor != "rk4":
                raise ValueError("Estimated: a gain along a path (gain_times) needs "
                                 "predictor='rk4' (the exponential one is linearised at one "
                                 "point)")
        if self.gain.shape != want:
            raise ValueError(f"Estimated: gain must have shape {want} for delay = {self.delay} "
                             f"and {n} strains, got shape {self.gain.shape}")

    @classmethod
    def design(cls, inner: Controller, model: Arm, reference, *, h_fast: float,
               q_std, qd_std, delay: float = 0.0, acceleration_std=10.0,
               disturbance_std=1.0, u_max=None, q_design=None, t_design=None,
               predictor: str = "rk4", substeps: int | None = None, iterations: int = 64):
        r"""The estimator of ``inner`` on ``model`` (the controller's arm), linearised at
        ``q_design`` (default the reference at 0, a set point) at rest under the torque
        that holds the model there; with ``q_design`` of shape ``(K, 6N)`` and
        ``t_design`` ``(K,)`` (s after the first sample, increasing), a gain at each
        point, interpolated in time (module docstring, "A gain along a path").

        **Arguments:**

        - ``h_fast``: the fast period (s); ``delay``: the measurement delay (s, a whole
          number of fast periods, the simulator's).
        - ``q_std``, ``qd_std``: the measurement noise the filter assumes (scalars or
          ``(6N,)``, > 0).
        - ``acceleration_std``: the white acceleration (strain/s^2) the model misses over
          a period; ``disturbance_std``: the random walk of the estimated disturbance
          (strain/s^2 per sample). Both > 0; module docstring, "Tuning".
        - ``u_max``: the simulator's saturation, if any.
        - ``predictor``: ``"rk4"`` or ``"exponential"`` (module docstring); ``substeps``:
          its steps per period (each RK4 step four evaluations of the model's forward
          dynamics at the estimate, an exponential one one), default: for RK4 the
          fewest that resolve the model's stiffest mode at the design point
          (``ceil(|lambda_max| h / 2.5)``; a model given as a traced value needs them
          given), for the exponential predictor 4.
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
        if predictor not in PREDICTORS:
            raise ValueError(f"Estimated.design: predictor must be one of {PREDICTORS}, got "
                             f"{predictor!r}")
        for name, k in (("iterations", iterations), ("substeps", substeps)):
            if k is None and name == "substeps":
                continue
            if isinstance(k, bool) or not (isinstance(k, int) and k >= 1):
                raise ValueError(f"Estimated.design: {name} must be an integer >= 1, got {k!r}")
        q0 = as_float_array(reference(0.0)[0] if q_design is None else q_design)
        times = None
        if q0.ndim == 2 or t_design is not None:
            times = check_path(q0, t_design, n, "Estimated.design")
            if predictor != "rk4":
                raise ValueError("Estimated.design: a gain along a path needs "
                                 "predictor='rk4'")
        elif q0.shape != (n,):
            raise ValueError(f"Estimated.design: q_design must have shape ({n},), got shape "
                             f"{q0.shape}")
        if u_max is not None:
            if inner.commands == "efforts":
                raise ValueError("Estimated.design: u_max is a torque saturation; an inner "
                                 "controller that commands actuator efforts has the "
                                 "actuators' bounds (the estimator clips to them)")
            u_max = jnp.broadcast_to(as_float_array(u_max), (n,))
        h = jnp.asarray(float(h_fast), q0.dtype)
        substeps = design_substeps(model, q0, h_fast, substeps, predictor, "Estimated.design")
        if times is None:
            L, Psi = delayed_filter(model, q0, h, q_std, qd_std, acc, dist, d, iterations,
                                    substeps)
        else:
            # One point at a time: the one-point program, compiled once for all of them.
            designs = [delayed_filter(model, q, h, q_std, qd_std, acc, dist, d, iterations,
                                      substeps) for q in q0]
            L = jnp.stack([g for g, _ in designs])
            Psi = designs[-1][1]  # unused by the RK4 predictor
        return cls(inner, gain=L, step=Psi, h_fast=h, u_max=u_max, gain_times=times, delay=d,
                   substeps=substeps, predictor=predictor)

    @staticmethod
    def substeps_for(model: Arm, q_design, h_fast: float) -> int:
        """The fewest RK4 steps per fast period that resolve the stiffest mode of
        ``model`` at rest at ``q_design`` (strains, or a set point): ``ceil(|lambda_max|
        h_fast / 2.5)`` (the method's limit is 2.78). Concrete arguments only."""
        q = as_float_array(q_design(0.0)[0] if callable(q_design) else q_design)
        return rk4_substeps(model, q, h_fast)

    def gain_at(self, t):
        """The filter's gain ``t`` s after its first sample: ``gain``, or along a path the
        gains of ``gain_times`` interpolated linearly (constant outside)."""
        if self.gain_times is None:
            return self.gain
        return interpolated_gain(self.gain, self.gain_times, t)

    # -- the Reader hooks
    def start(self, terms, t, q, qd, ref):
        x = jnp.concatenate([q, qd])
        return EstimatorState(x=jnp.tile(x, (self.delay + 1, 1)), a=jnp.zeros_like(q),
                              u=self.command_zeros(terms, q), started=jnp.asarray(False),
                              elapsed=jnp.zeros((), q.dtype))

    def predict(self, terms, state):
        """``x_k^-``: the last estimate advanced over one period under the torque written
        there, the disturbance added (``substeps`` steps of the ``predictor``)."""
        n = state.a.shape[0]

        efforts = self.commands == "efforts"

        def field(x):
            at = self.terms_at(terms, x[:n], x[n:])
            # efforts: the model's actuators at the estimate, the efforts clipped to their
            # bounds as the drive clips them
            u = at.actuator_paths()[1] @ terms.actuation.clip(state.u) if efforts else state.u
            return jnp.concatenate([x[n:], at.accelerations(u) + state.a])

        tau = self.h_fast / self.substeps

        def substep(_, x):
            if self.predictor == "exponential":
                return x + self.step @ field(x)
            k1 = field(x)
            k2 = field(x + 0.5 * tau * k1)
            k3 = field(x + 0.5 * tau * k2)
            k4 = field(x + tau * k3)
            return x + tau / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

        x = state.x[0]
        moved = jax.lax.fori_loop(0, self.substeps, substep, x)
        return jnp.where(state.started, moved, x)

    def read(self, terms, t, q, qd, state):
        n = q.shape[0]
        d = self.delay
        history = jnp.concatenate([self.predict(terms, state)[None], state.x[:d]], 0)
        innovation = jnp.concatenate([q, qd]) - history[d]
        end = 0.0 if self.gain_times is None else self.gain_times[-1]
        elapsed = jnp.minimum(jnp.where(state.started, state.elapsed + self.h_fast, 0.0), end)
        dx = self.gain_at(elapsed) @ innovation
        history = history + dx[:2 * n * (d + 1)].reshape(history.shape)
        a = state.a + dx[2 * n * (d + 1):]
        x = history[0]
        return x[:n], x[n:], EstimatorState(x=history, a=a, u=state.u,
                                            started=jnp.asarray(True), elapsed=elapsed)

    def written(self, state, u):
        return dataclasses.replace(state, u=_saturate(u, self.u_max))

    def diagnostics(self, terms, q, qd, ref, held) -> dict:
        """The inner controller's diagnostics at the estimate; ``estimate_q``,
        ``estimate_qd``: the estimate the inner controller read at the last sample (compare
        with ``Solution.q``, ``qd``: the plant's true state there); ``estimate_gap``:
        ``max |x_k - y_k|``, the estimate's distance to the (noisy, delayed) measurement."""
        out = super().diagnostics(terms, q, qd, ref, held)
        gap = jnp.max(jnp.abs(jnp.concatenate([held.q - q, held.qd - qd])))
        return dict(out, estimate_q=held.q, estimate_qd=held.qd, estimate_gap=gap)
