r"""What the controller sees and when it decides: the sampling schedule.

At every fast instant ``k h_f`` the sensor reads the plant's state (``delay`` fast
periods old, with seeded noise if any) and the controller samples its fast layer;
at every slow instant ``k m h_f`` it samples its slow layer first, in the same fast
period (a ``lax.cond`` on the period's index), so that both layers read one
evaluation of the model (the terms the controller names in ``slow_terms``). A
layer is evaluated only when its rate ticks: nothing is computed and discarded.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..terms import ModelTerms

__all__ = ["Sensor", "Sample", "sample", "sample_slow_if", "output"]


class Sensor:
    """Delay line and noise of the measurement (static ``delay`` in fast periods)."""

    def __init__(self, delay: int, noise):
        self.delay, self.noise = delay, noise

    def init(self, y):
        """The delay line before the first sample: filled with the initial state."""
        if not self.delay:
            return None
        return tuple(jnp.repeat(x[None], self.delay + 1, 0) for x in y)

    def read(self, k, y, past):
        """``((q_meas, qd_meas), past')`` at sample index ``k`` of the plant state ``y``."""
        if self.delay:
            past = tuple(jnp.concatenate([p[1:], x[None]], 0) for p, x in zip(past, y))
            y = (past[0][0], past[1][0])
        if self.noise is not None:
            y = self.noise.sample(k, *y)
        return y, past


class Sample:
    """One sample instant: the controller's model terms at what it measured."""

    def __init__(self, model, t, measured, ref, actuation=None):
        self.t, self.ref = t, ref
        self.q, self.qd = measured
        self.terms = ModelTerms(model, self.q, self.qd, actuation)

    def args(self):
        return self.terms, self.t, self.q, self.qd, self.ref

    def copy(self) -> "Sample":
        """The same sample with a copy of its terms (:meth:`ModelTerms.copy`)."""
        out = object.__new__(Sample)
        out.t, out.ref, out.q, out.qd = self.t, self.ref, self.q, self.qd
        out.terms = self.terms.copy()
        return out


def sample(controller, point: Sample, held, layer: str):
    """The controller's decisions at ``point`` for ``layer`` ("slow" or "fast")."""
    step = controller.sample_slow if layer == "slow" else controller.sample_fast
    return step(*point.args(), held)


def sample_slow_if(controller, point: Sample, held, tick):
    """The slow layer's sample where ``tick`` (a traced bool: the period starts a slow
    one), else ``held``; the terms the controller names in ``slow_terms`` are formed
    first, outside the branch, and shared with the fast layer's sample."""
    if not controller.has_slow_layer:
        return held
    for form in controller.slow_terms:
        form(point.terms)
    inside = point.copy()
    return jax.lax.cond(tick, lambda h: sample(controller, inside, h, "slow"), lambda h: h, held)


def output(controller, point: Sample, held, torque_hold: bool, drive):
    """``(command, written)`` at the sample: the controller's command (held with
    ``hold="torque"``, else re-formed at the period's start) and what the drive makes
    of it (saturated, or clipped to the actuators' bounds)."""
    law = controller.held_torque if torque_hold else controller.torque
    command = law(point.terms, point.q, point.qd, held)
    return command, drive.limit(command)
