r"""The sampled-controller protocol: what every controller implements.

A digital controller acts at sample instants and holds something in between. The
simulator (:func:`soro_spt.simulate`) runs every controller through the same
calls, at two rates (a fast period ``h_f`` and a slow period ``h_s = m h_f``):

- ``init(terms, t, q, qd, ref) -> held``: the held pytree before the first sample
  (its structure and shapes; values are replaced at the first sample);
- ``sample_slow(terms, t, q, qd, ref, held) -> held``: at every slow instant
  (default: nothing; single-rate controllers act at the fast rate only; a controller
  that implements it declares ``has_slow_layer = True``, and the simulator calls it
  only then). The class attribute ``slow_terms`` lists the
  :class:`~soro_spt.terms.ModelTerms` methods it shares with the fast layer (e.g.
  ``(ModelTerms.mass_matrix,)``; a misspelt one fails at import): the simulator
  forms them before the slow layer's branch, at every fast sample, so name only
  terms the fast layer reads too. Any other term the slow layer reads is formed
  inside its branch, from what is already formed (e.g. ``s`` from the shared
  per-piece terms): at slow instants only;
- ``sample_fast(terms, t, q, qd, ref, held) -> held``: at every fast instant
  (after ``sample_slow`` when both tick);
- ``torque(terms, q, qd, held) -> u``: the law between samples, re-formed from the
  model at the current state (``hold="acceleration"``);
- ``held_torque(terms, q, qd, held) -> u``: what is written to the actuators at a
  fast sample and held until the next (``hold="torque"``; default ``torque``);
- ``diagnostics(terms, q, qd, ref, held) -> dict``: scalars recorded at every
  sample (Lyapunov functions, time scales; default none);
- ``check(arm)``: ``ValueError`` unless the controller fits the arm.

What the law returns is declared by the class attribute ``commands``: ``"force"``
(default), a generalised force ``u`` (6N,) on every strain, or ``"efforts"``, the
efforts ``a`` (m,) of the arm's actuators; ``terms.actuation`` is then the
controller's model of them (:class:`~soro_spt.actuation.Actuation`) and
``terms.actuator_paths()`` their lengths and matrix ``B(q)`` at the sample.

``terms`` is a :class:`~soro_spt.terms.ModelTerms`: the controller's own model of the
arm evaluated at the state it sampled. ``ref = (q^d, qd^d, qdd^d)`` is the reference
at the sample time.

Controllers that split the arm into fast and slow pieces can also run on the
paper's decomposed plant: they declare ``decomposable = True``, have a field
``partition`` (a :class:`~soro_spt.partition.Partition`) and implement
``coupling(held) -> (qdd_s, qdd_f)``, the held accelerations each subsystem assumes
for the other.
"""

from __future__ import annotations

import abc
import inspect
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx


__all__ = ["Controller", "LinearFeedback"]


class Controller(eqx.Module):
    """Base class of sampled controllers (module docstring)."""

    #: The ``ModelTerms`` methods :meth:`sample_slow` shares with the fast layer's sample
    #: at the same instant (formed before its branch, at every fast sample).
    slow_terms: ClassVar[tuple[Callable, ...]] = ()

    #: What :meth:`torque` / :meth:`held_torque` return: ``"force"``, a generalised force
    #: (6N,) on every strain (full actuation), or ``"efforts"``, the efforts (m,) of the
    #: actuators in ``terms.actuation`` (:mod:`soro_spt.actuation`).
    commands: ClassVar[str] = "force"

    #: Whether :meth:`sample_slow` does anything (declared by the law; a wrapper
    #: forwards its inner law's as a property).
    has_slow_layer: ClassVar[bool] = False

    #: Whether ``plant="decomposed"`` applies: a fast/slow ``partition`` and a
    #: :meth:`coupling` of its own.
    decomposable: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # a slow layer the simulator would never call is an error, not a silent no-op
        declared = inspect.getattr_static(cls, "has_slow_layer")
        if "sample_slow" in cls.__dict__ and declared is False:
            raise TypeError(f"{cls.__name__} defines sample_slow: declare "
                            f"has_slow_layer = True (the simulator calls sample_slow only then)")

    @abc.abstractmethod
    def check(self, arm) -> None:
        """``ValueError`` unless the controller's gains and topology fit ``arm``."""

    def check_actuation(self, actuation) -> None:
        """``ValueError`` unless the controller fits the actuators it commands (only
        called for ``commands = "efforts"``; default: nothing to check)."""

    @abc.abstractmethod
    def init(self, terms, t, q, qd, ref):
        """The held pytree before the first sample."""

    def sample_slow(self, terms, t, q, qd, ref, held):
        """Decisions at a slow instant (default: none)."""
        return held

    @abc.abstractmethod
    def sample_fast(self, terms, t, q, qd, ref, held):
        """Decisions at a fast instant."""

    @abc.abstractmethod
    def torque(self, terms, q, qd, held):
        """The generalised force ``u`` (6N,) re-formed at the current state."""

    def held_torque(self, terms, q, qd, held):
        """The generalised force written to the actuators at a fast sample."""
        return self.torque(terms, q, qd, held)

    def diagnostics(self, terms, q, qd, ref, held) -> dict:
        """Scalars recorded at every sample (e.g. Lyapunov functions)."""
        return {}

    def coupling(self, held):
        """``(qdd_s, qdd_f)``: held accelerations each subsystem assumes for the other."""
        raise NotImplementedError(f"{type(self).__name__} has no fast/slow coupling")


class LinearFeedback(Controller):
    """A controller whose law holds a linear state feedback that the stiff solver may
    treat implicitly (:class:`soro_spt.ViscoelasticSplit`), apart from the sampled
    protocol above: only the solver reads it."""

    @abc.abstractmethod
    def feedback_gains(self, terms):
        """``(Kq, Kqd)`` (6N, 6N) or ``None``: the linear state feedback inside
        :meth:`torque`, ``u = -Kq q - Kqd qd + (the rest)``, at the state of ``terms``
        (the solver treats ``-M^{-1} (Kq q + Kqd qd)`` implicitly with the arm's own
        ``K``, ``Y``); ``None``: none at this state."""
