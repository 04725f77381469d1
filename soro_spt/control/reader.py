"""What a sampled controller reads: the base of a controller that substitutes the
state its inner controller samples (:class:`Reader`), and the checks of the noise
levels and the measurement delay shared by the simulator's sensor model
(:class:`soro_spt.analysis.Sensed`) and the estimator
(:class:`soro_spt.control.Estimated`).
"""

from __future__ import annotations

import abc
import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..arm import as_float_array, concrete
from ..terms import ModelTerms
from .protocol import Controller, LinearFeedback

__all__ = ["Reader", "ReadingHeld", "delay_periods", "check_noise_levels"]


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


class Reader(LinearFeedback):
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

    @property
    def commands(self) -> str:
        """The inner controller's: a reader changes what it reads, not what it writes."""
        return self.inner.commands

    def check_actuation(self, actuation) -> None:
        self.inner.check_actuation(actuation)

    def command_zeros(self, terms, q):
        """A zero command of the inner controller's shape: ``(6N,)`` for a force, ``(m,)``
        for the efforts of ``terms.actuation``."""
        if self.commands != "efforts":
            return jnp.zeros_like(q)
        if terms is None or terms.actuation is None:
            raise ValueError(f"{type(self).__name__}: its inner controller commands actuator "
                             f"efforts; the model terms here have no actuation")
        return jnp.zeros((terms.actuation.size,), q.dtype)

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
                           u=self.command_zeros(terms, q))

    def taking_over(self, inner_held, q, qd) -> ReadingHeld:
        """The held pytree of this reader taking over a run of its inner controller at the
        state ``(q, qd)`` (``simulate(..., q0=q, qd0=qd, held0=...)``): the inner
        controller's memory ``inner_held`` (e.g. :func:`soro_spt.analysis.restarted` of
        that run's ``held``) and the reader's own started at ``(q, qd)``, as at a run's
        first sample."""
        q, qd = jnp.asarray(q), jnp.asarray(qd)
        if self.commands == "efforts":
            raise ValueError(f"{type(self).__name__}.taking_over: a reader of a controller "
                             f"that commands actuator efforts starts with its run (init)")
        if q.ndim != 1 or qd.shape != q.shape:
            raise ValueError(f"{type(self).__name__}.taking_over: q and qd must be (n,) "
                             f"arrays of one shape, got {q.shape} and {qd.shape}")
        return ReadingHeld(inner=inner_held, state=self.start(None, 0.0, q, qd, None), q=q,
                           qd=qd, u=jnp.zeros_like(q))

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
        if isinstance(self.inner, LinearFeedback):
            return self.inner.feedback_gains(terms)
        return None

    def diagnostics(self, terms, q, qd, ref, held) -> dict:
        return self.inner.diagnostics(self.terms_at(terms, held.q, held.qd), held.q, held.qd,
                                      ref, held.inner)
