r"""Actuators a real arm has: tendons and pneumatic chambers (docs/actuation.md).

- :class:`Tendon`, :class:`Chamber`: routed paths with a body-frame offset through a span
  of pieces; their generalised force is ``c (dl/dq)^T`` times the effort
  (:mod:`~soro_spt.actuation.actuators`, :mod:`~soro_spt.actuation.routing`);
- :class:`Actuation`: the arm's ``m`` efforts, their bounds, ``B(q)``, lengths, forces;
- :func:`tendon_arm`, :func:`chamber_arm`: the paper's arm with tendons or chambers;
- :func:`efforts_for_shape`, :func:`efforts_for_tip`: inverse statics inside the bounds
  (:mod:`~soro_spt.actuation.inverse_statics`, on
  :func:`~soro_spt.actuation.bounded_lsq.bounded_lstsq`).
"""

from .actuation import Actuation
from .actuators import Chamber, Tendon
from .bounded_lsq import bounded_lstsq
from .inverse_statics import (ShapeEfforts, TipEfforts, efforts_for_shape, efforts_for_tip,
                              typical_efforts)
from .presets import chamber_arm, section_ends, tendon_arm

__all__ = ["Actuation", "Chamber", "Tendon", "chamber_arm", "section_ends", "tendon_arm",
           "bounded_lstsq", "efforts_for_shape", "efforts_for_tip", "typical_efforts",
           "ShapeEfforts", "TipEfforts"]
